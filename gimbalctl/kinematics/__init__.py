"""Gimbal kinematics: geometry, a decomposition that never jumps, and path feasibility.

* :mod:`.geometry` — :class:`Gimbal` (axes, directions, zero offsets, limits; forward
  kinematics, Jacobian, joint rates) and :func:`load_gimbal` (config → gimbal, with the
  named orientations checked reachable);
* :mod:`.decompose` — the nearest-solution decomposition behind ``Gimbal.solve_quat``,
  ``solve``, ``solve_path_quat`` and ``solve_path`` (conventions and the choice of
  solution are documented there);
* :mod:`.feasibility` — :func:`check_path` (:class:`Report`), :func:`find_jumps`,
  :func:`retime`.

Angles in radians, joints base → payload, ``R = Rot(a0, θ0)·Rot(a1, θ1)·Rot(a2, θ2)`` with
``θ_i = s_i·(q_i − z_i)``; ``R`` maps payload-frame vectors to base-frame vectors.
"""
from __future__ import annotations

from .decompose import FREE_TOL, LIMIT_SLACK, LOCK_START, NEAR_LOCK
from .feasibility import (JUMP, KEYHOLE_DELTA, REFINE_STEP, Jump, JointPeak, Keyhole, Report,
                          Retimed, Violation, check_path, find_jumps, path_speed, retime)
from .geometry import Gimbal, load_gimbal

__all__ = [
    "Gimbal", "NEAR_LOCK", "FREE_TOL", "LIMIT_SLACK", "LOCK_START", "Report", "JointPeak", "Violation", "Keyhole", "Jump",
    "check_path", "retime", "Retimed", "path_speed", "KEYHOLE_DELTA", "find_jumps", "load_gimbal",
    "JUMP", "REFINE_STEP",
]
