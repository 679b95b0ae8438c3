"""Trajectory writers: the text of a trajectory in each format, and writing text to a path.

One writer per format, each ``write_<fmt>(traj, *, euler, degrees, rotvec, winding) -> str``
(the signature :class:`~.formats.Format` names); the format registry (:mod:`.formats`) picks
one and checks the options they share first. CSV and JSON hold quaternions ``(w, x, y, z)``,
Euler angles (made continuous from row to row, see :func:`~.euler.euler_angles`) or rotation
vectors; TUM holds quaternions only. Numbers are written with full precision (``repr``), so
a round trip is exact (degrees: to 1e-12°).
"""
from __future__ import annotations

import io
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..interpolate import quat_log
from .euler import TB_AXIS_NAME, euler_angles
from .jsonfmt import FORMAT_NAME
from .model import Trajectory

__all__ = ["write_csv", "write_tum", "write_json", "write_output"]

Array = NDArray[np.float64]


def _f(x: float) -> str:
    r = repr(float(x))
    return "0.0" if r == "-0.0" else r


def _euler_columns(seq: str, degrees: bool) -> list[str]:
    axes = ["xyz".index(c) for c in seq.lower()]
    unit = "deg" if degrees else "rad"
    if len(set(axes)) == 3:
        return [f"{TB_AXIS_NAME[a]}_{unit}" for a in axes]
    return [f"e{n}_{unit}" for n in (1, 2, 3)]


def _unwrapped_rotvec(q: Array) -> Array:
    """Rotation vectors of quaternions, signs as stored (|r| may exceed π: winding kept)."""
    return quat_log(q, "follow")


def _values(traj: Trajectory, euler: str | None, degrees: bool, rotvec: bool, winding: str) -> Array:
    """The rows to write: Euler angles in ``euler``, rotation vectors, or the quaternions."""
    q = traj.quats
    if euler is not None:
        ang = euler_angles(q, euler, winding=winding)
        # degrees are rounded to 1e-12° (2e-14 rad) so a spreadsheet shows 45.0, not 45.00000000000003
        return np.round(np.rad2deg(ang), 12) + 0.0 if degrees else ang
    if rotvec:
        return np.rad2deg(_unwrapped_rotvec(q)) if degrees else _unwrapped_rotvec(q)
    return q


def file_times(traj: Trajectory) -> Array:
    """The file's own times (s) of the keyframes: absolute again where exact integer stamps were made
    to count from the first one (:func:`gimbalctl.trajectory.model.file_start`)."""
    prov = getattr(traj, "provenance", {}) or {}
    if "file_start_stamp" in prov:
        return float(prov["file_start_s"]) + np.asarray(traj.times, dtype=float)
    return np.asarray(traj.times, dtype=float)


def write_tum(traj: Trajectory, *, euler: str | None = None, degrees: bool = False,
              rotvec: bool = False, winding: str = "short") -> str:
    """TUM text: ``timestamp tx ty tz qx qy qz qw`` a line, positions 0 (quaternions only)."""
    if euler is not None or rotvec:
        raise InputError("TUM files hold quaternions only (timestamp tx ty tz qx qy qz qw); "
                         "drop --out-euler/--out-rotvec or write csv/json")
    out = io.StringIO()
    out.write("# timestamp tx ty tz qx qy qz qw (gimbalctl: orientation only, positions 0)\n")
    for ti, (w, x, y, z) in zip(file_times(traj), traj.quats):
        out.write(f"{_f(ti)} 0 0 0 {_f(x)} {_f(y)} {_f(z)} {_f(w)}\n")
    return out.getvalue()


def write_csv(traj: Trajectory, *, euler: str | None = None, degrees: bool = False,
              rotvec: bool = False, winding: str = "short") -> str:
    """CSV text: a ``# euler:`` line for Euler angles, the header, one keyframe a row."""
    vals = _values(traj, euler, degrees, rotvec, winding)
    out = io.StringIO()
    if euler is not None:
        out.write(f"# euler: {euler}\n")
        cols = _euler_columns(euler, degrees)
    elif rotvec:
        cols = ["rx_deg", "ry_deg", "rz_deg"] if degrees else ["rx", "ry", "rz"]
    else:
        cols = ["qw", "qx", "qy", "qz"]
    out.write(",".join(["t"] + cols) + "\n")
    for ti, row in zip(file_times(traj), vals):
        out.write(",".join([_f(ti)] + [_f(v) for v in row]) + "\n")
    return out.getvalue()


def write_json(traj: Trajectory, *, euler: str | None = None, degrees: bool = False,
               rotvec: bool = False, winding: str = "short") -> str:
    """JSON text: the ``gimbalctl-trajectory`` object, one keyframe a line."""
    t = file_times(traj)
    vals = _values(traj, euler, degrees, rotvec, winding)
    out = io.StringIO()
    key = "angles" if euler is not None else ("rotvec" if rotvec else "q")
    head: dict[str, Any] = {"format": FORMAT_NAME, "version": 1}
    if euler is not None:
        head["euler"] = euler
        head["degrees"] = bool(degrees)
    out.write("{\n")
    for k, v in head.items():
        out.write(f"  {json.dumps(k)}: {json.dumps(v)},\n")
    if rotvec and degrees:
        raise InputError("JSON rotation vectors are in radians; drop --out-units deg")
    out.write('  "keyframes": [\n')
    for n, (ti, row) in enumerate(zip(t, vals)):
        sep = "," if n < len(t) - 1 else ""
        out.write(f'    {{"t": {_f(ti)}, "{key}": [{", ".join(_f(v) for v in row)}]}}{sep}\n')
    out.write("  ]\n}\n")
    return out.getvalue()


def write_output(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` ('-' = standard output); a failure is an InputError naming the path."""
    name = os.fspath(path)
    if name == "-":
        sys.stdout.write(text)
        return
    try:
        Path(name).write_text(text, encoding="utf-8")
    except OSError as e:
        raise InputError(f"{name}: cannot write: {e.strerror or e}") from None
