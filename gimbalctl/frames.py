"""The frames of ``DESIGN.md`` ("Frames"), written once: their names, and the conversions.

* E, earth: NWU (x north or the heading reference, y west/left, z up).
* B, base: the gimbal's mount, FLU (x forward, y left, z up); ``R_EB(t)`` is the base attitude.
* P, payload: FLU; the decomposition solves ``R_BP = fk(joints)``.
* C, camera: a fixed mount rotation ``R_PC`` from P (e.g. the optical convention).

A rotation ``R_XY`` maps Y-frame vectors to X-frame vectors (its columns are Y's axes in X), so
``R_XZ = R_XY · R_YZ``; quaternions ``(w, x, y, z)`` compose the same way. A target in E becomes
the joints' ``R_BP = R_EB⁻¹ · R_EP``.

World conventions other sources use are converted here at their boundary: ``WORLDS[name]`` is
``q_E_W`` (the source's world axes in E), ``BODIES[name]`` is ``q_P_X`` (the source body's axes
in FLU). A pose ``q_W_X`` from such a source is ``q_E_P = q_E_W · q_W_X · q_P_X⁻¹``.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from numpy.typing import NDArray

from . import so3
from .errors import InputError
from .so3 import scalar

Quat = tuple[float, float, float, float]

_H = math.sqrt(0.5)

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)

#: ``q_E_W`` for the world conventions sources use. NED → E is diag(1, −1, −1) (a half turn
#: about x); ENU → E is a −90° turn about z (east is −y in NWU, north is +x).
WORLDS: Mapping[str, Quat] = {
    "nwu": IDENTITY,
    "ned": (0.0, 1.0, 0.0, 0.0),
    "enu": (_H, 0.0, 0.0, -_H),
}

#: ``q_P_X``: a body convention's axes in the payload's FLU frame. ``optical``: z forward,
#: x right, y down (RGB-D, SLAM, ROS ``*_optical`` frames), ``R_PC = [[0,0,1],[-1,0,0],[0,-1,0]]``;
#: ``frd``: x forward, y right, z down (aircraft, MAVLink, NED bodies); ``flu`` and ``payload``:
#: the payload frame itself (ROS bodies).
BODIES: Mapping[str, Quat] = {
    "payload": IDENTITY,
    "flu": IDENTITY,
    "frd": (0.0, 1.0, 0.0, 0.0),
    "optical": (0.5, -0.5, 0.5, -0.5),
}


def world(name: str) -> Quat:
    """``q_E_W`` of world convention ``name`` (``nwu``, ``ned``, ``enu``)."""
    try:
        return WORLDS[name.lower()]
    except KeyError:
        raise InputError(f"unknown world frame {name!r}: expected one of {', '.join(WORLDS)}") from None


def body(name: str) -> Quat:
    """``q_P_X`` of body convention ``name`` (``payload``, ``flu``, ``frd``, ``optical``)."""
    try:
        return BODIES[name.lower()]
    except KeyError:
        raise InputError(f"unknown body frame {name!r}: expected one of {', '.join(BODIES)}") from None


def conjugate(q: Quat) -> Quat:
    """The inverse rotation of the unit quaternion ``q``."""
    return (q[0], -q[1], -q[2], -q[3])


def payload_in_base(q_EB: Quat, q_EP: Quat) -> Quat:
    """``q_BP = q_EB⁻¹ · q_EP``: an earth-frame payload target seen from the base."""
    return scalar.quat_multiply(conjugate(q_EB), q_EP)


def payload_in_earth(q_EB: Quat, q_BP: Quat) -> Quat:
    """``q_EP = q_EB · q_BP``: the payload's earth-frame orientation from base attitude and joints."""
    return scalar.quat_multiply(q_EB, q_BP)


def to_project(q_W_X: NDArray[np.float64], world_name: str = "nwu", body_name: str = "flu",
               ) -> NDArray[np.float64]:
    """Poses ``q_W_X`` (``(..., 4)``) of a source in world convention ``world_name`` with body
    convention ``body_name``, as ``q_E_P`` (earth NWU, payload FLU)."""
    q = np.asarray(q_W_X, dtype=np.float64)
    q_EW = np.array(world(world_name))
    q_XP = np.array(conjugate(body(body_name)))
    return so3.quat_multiply(so3.quat_multiply(q_EW, q), q_XP)


def from_ned(q_NED_FRD: Quat) -> Quat:
    """A vehicle attitude as MAVLink gives it (body FRD in NED) as ``q_E_B`` (FLU in NWU)."""
    q = scalar.quat_multiply(WORLDS["ned"], q_NED_FRD)
    return scalar.quat_multiply(q, conjugate(BODIES["frd"]))


def to_ned(q_E_B: Quat) -> Quat:
    """``q_E_B`` (FLU in NWU) as MAVLink wants it: body FRD in NED (``w >= 0``)."""
    q = scalar.quat_multiply(conjugate(WORLDS["ned"]), scalar.quat_multiply(q_E_B, BODIES["frd"]))
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


#: within this angle (rad) of straight down/up the forward axis has no horizontal direction to read
#: a heading from (its projection is rounding noise): the heading is read from the left axis instead
HEADING_VERTICAL = 1e-9


def axis_headings(q: Quat) -> tuple[float, float]:
    """The headings (rad, about earth z, counter-clockwise from x) of pose ``q``'s (w, x, y, z) forward
    (x) axis projected on the horizon, and of its left (y) axis turned 90° clockwise (the direction of
    the image's top at nadir); either is atan2(0, 0) = 0 where its axis is vertical."""
    w, x, y, z = (float(v) for v in q)
    n = w * w + x * x + y * y + z * z
    return (math.atan2(2.0 * (x * y + w * z), n - 2.0 * (y * y + z * z)),
            math.atan2(-2.0 * (x * y - w * z), n - 2.0 * (x * x + z * z)))


def heading(q: Quat) -> float:
    """The heading (rad, about earth z, counter-clockwise from x) of an earth-frame pose ``q``
    (w, x, y, z): the direction of its forward (x) axis projected on the horizon — its ZYX yaw.

    Where the forward axis is vertical (within :data:`HEADING_VERTICAL` rad of nadir or zenith, the
    gimbal lock of ZYX) it has no horizontal direction; the heading is then that of the left (y)
    axis, horizontal there, turned 90° clockwise: the direction the image's top (z) points at nadir,
    its bottom at zenith, as a camera operator reads the heading of a nadir image. For a pose
    without roll this is the limit of the forward-axis heading as pitch → ±90° (continuous up to
    the lock); at the lock yaw and roll are one angle, so a pose given as yaw ψ, pitch ±90°, roll φ
    has heading ψ − φ at nadir (pitch +90°) and ψ + φ at zenith (pitch −90°)."""
    w, x, y, z = (float(v) for v in q)
    n = w * w + x * x + y * y + z * z
    view, top = axis_headings(q)
    horizontal = math.hypot(n - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z))   # of the x axis, × |q|²
    return view if horizontal > HEADING_VERTICAL * n else top


def vector_from(world_name: str, v: tuple[float, float, float]) -> tuple[float, float, float]:
    """A vector (e.g. an angular velocity) in a world or body convention, in the project's axes
    (NED/FRD → NWU/FLU: y and z negated; ENU → NWU: (x, y) → (y, −x))."""
    name = world_name.lower()
    if name in ("ned", "frd"):
        return (v[0], -v[1], -v[2])
    if name == "enu":
        return (v[1], -v[0], v[2])
    if name in ("nwu", "flu", "payload"):
        return (v[0], v[1], v[2])
    raise InputError(f"unknown frame {world_name!r}: expected nwu, ned, enu, flu, frd or payload")
