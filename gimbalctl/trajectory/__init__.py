"""Timed orientation trajectories and their files (CSV, TUM, JSON).

A :class:`Trajectory` is a list of keyframes: times in seconds (strictly
increasing) and unit quaternions ``(w, x, y, z)`` (scalar first, Hamilton).
Quaternion signs are kept as read: with ``winding="follow"`` they decide which
way a turn of more than 180° goes (see :mod:`gimbalctl.interpolate`). Readers
of Euler angles and rotation vectors build sign-continuous quaternions, so
the winding of the angles survives.

File formats
------------
**CSV** — comma separated, one header line naming the columns, ``#`` comments,
blank lines ignored. Columns (any order, each once):

* time: ``t`` (also ``time`` or ``t_s``), seconds;
* and exactly one orientation set:

  - quaternion ``qw,qx,qy,qz`` (named, so ``qx,qy,qz,qw`` is just as clear);
  - rotation vector ``rx,ry,rz`` (radians unless ``degrees=True``; or named
    ``rx_deg,…`` / ``rx_rad,…``);
  - Euler angles, with the sequence declared by a comment line
    ``# euler: ZYX`` or the ``euler=`` argument (scipy's letters: upper case
    intrinsic, lower case extrinsic) and the unit by a ``_deg``/``_rad`` suffix
    on every angle column or the ``degrees=`` argument. Columns are either
    ``yaw,pitch,roll`` — the angles about z, y and x, placed by the sequence's
    axes (Tait-Bryan sequences only) — or ``e1,e2,e3``, the sequence's first,
    second and third angle (any sequence).

  A CSV without a header is refused: its quaternion order cannot be known.

**TUM** — ``timestamp tx ty tz qx qy qz qw`` per line, whitespace separated,
``#`` comments; scalar *last*; positions are read (must be numbers) and ignored.

**JSON** — either a list of keyframes or an object::

    {"format": "gimbalctl-trajectory", "version": 1,
     "description": "optional text",
     "euler": "ZYX", "degrees": true,          # only for "angles" keyframes
     "keyframes": [{"t": 0.0, "q": [w, x, y, z]}, ...]}

  Each keyframe has ``"t"`` (s) and exactly one of ``"q"`` (scalar first),
  ``"rotvec"`` (rad) or ``"angles"`` (Euler, needs ``"euler"`` and the unit).

**EuRoC/ASL and rostopic CSV** (:mod:`.euroc`) — recognised by the header
(``#timestamp, …, q_RS_w [], …`` or ``%time, …``), nanoseconds, the quaternion by name, every other
column ignored. **ROS 2 bags** (:mod:`.rosbag`, ``.mcap``, read only) — one topic of poses.

Validation, for every format: a known header / schema; finite numbers;
quaternion norms within 1e-3 of 1 are normalised, others refused; times
strictly increasing; at least one keyframe — or, for recorded motion, the policies of
:class:`~.clean.Cleaning` (``clean=``: time unit, duplicates, gaps, norm tolerance). Every refusal is a
:class:`~gimbalctl.errors.TrajectoryError` with the file and the 1-based line.

Modules
-------
:mod:`.model` the :class:`Trajectory` type (validation, spline, sampling, peaks);
:mod:`.euler` Euler angles that keep their winding; one reader per format —
:mod:`.csvfmt`, :mod:`.tum`, :mod:`.jsonfmt` — over what they share in :mod:`.reading`
(the keyframe cap, number fields, the line-naming check of norms and times);
:mod:`.writers`; and :mod:`.formats`, the registry (name and suffixes → reader, writer)
behind :func:`read_trajectory`, :func:`parse_trajectory`, :func:`detect_format`,
:func:`format_trajectory` and :func:`write_trajectory`. A new file format is a reader
module (and a writer) and one line in :data:`.formats.REGISTRY`. Recorded motion: :mod:`.clean` (raw keyframes → trajectory
by the user's policies) and :mod:`.recorded` (``prepare=``: end, frames, relative playback, ease,
smoothing by :mod:`gimbalctl.interpolate.smooth`).
"""
from __future__ import annotations

from .clean import Cleaning
from .euler import euler_angles, euler_to_quat_continuous
from .formats import (FORMATS, detect_format, format_trajectory, parse_trajectory, read_trajectory,
                      write_trajectory)
from .jsonfmt import MAX_JSON_DEPTH
from .model import NORM_TOL, Peaks, Trajectory
from .reading import MAX_KEYFRAMES
from .recorded import Preparation
from .writers import write_output

__all__ = [
    "Trajectory", "read_trajectory", "write_trajectory", "parse_trajectory",
    "format_trajectory", "detect_format", "euler_angles", "euler_to_quat_continuous",
    "FORMATS", "NORM_TOL", "Peaks", "write_output", "MAX_KEYFRAMES", "MAX_JSON_DEPTH", "Cleaning", "Preparation",
]
