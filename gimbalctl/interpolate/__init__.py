"""Interpolation on SO(3): slerp, a local C2 spline through timed keyframes, and
point-to-point moves with smooth time laws.

Conventions (as everywhere in gimbalctl): quaternions are scalar first
``(w, x, y, z)``, Hamilton product; times in seconds; angular velocity ``ω``
(rad/s) and angular acceleration ``α`` (rad/s²) are expressed in the **base
frame** (``Ṙ = [ω]× R``, ``α = dω/dt``).

The spline, :class:`Spline` (:mod:`.spline`): a local C2 spline through timed keyframes,
``R(t) = R_k · exp(p_k(τ))`` per segment, passing through every keyframe exactly, with a
winding policy for steps of more than 180°. Point-to-point moves, :func:`point_to_point`
(:mod:`.moves`): the geodesic from ``q0`` to ``q1`` with a rest-to-rest time law.
Rotation-vector coordinates (:mod:`.tangent`): ``quat_exp``/``quat_log`` with a winding
policy, the right Jacobian of SO(3), ``slerp``.
"""
from __future__ import annotations

from .moves import Law, PointToPoint, point_to_point
from .spline import Boundary, Spline
from .tangent import (Winding, quat_exp, quat_log, relative_rotvec, right_jacobian,
                      right_jacobian_inverse, slerp)
from .tangent import _check_winding  # noqa: F401  (trajectory's readers share the winding check)

__all__ = [
    "slerp", "Spline", "point_to_point", "PointToPoint", "quat_log", "quat_exp",
    "relative_rotvec", "right_jacobian", "right_jacobian_inverse", "Boundary", "Winding", "Law",
]
