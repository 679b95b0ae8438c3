"""Euler angles of keyframes: sign-continuous quaternions from angles, and angles that keep winding.

:func:`euler_to_quat_continuous` builds quaternions whose signs carry the winding of the
angles (0°, 190°, 380° of yaw stay three distinct turns); :func:`euler_angles` goes back,
tracking the angles along the path so Euler keyframes come back as they went in. Sequences
use scipy's letters (upper case intrinsic, lower case extrinsic), angles are in radians.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import so3
from ..interpolate import _check_winding, quat_exp, quat_log

__all__ = ["euler_to_quat_continuous", "euler_angles", "TB_AXIS_NAME"]

Array = NDArray[np.float64]
#: axis index -> Tait-Bryan name (the angle about z is the yaw, about y the pitch, about x the roll)
TB_AXIS_NAME = {2: "yaw", 1: "pitch", 0: "roll"}


def euler_to_quat_continuous(angles: ArrayLike, seq: str) -> Array:
    """Quaternions (..., 4) of Euler angles (rad) *without* sign canonicalisation.

    The product of the three half-angle quaternions is a continuous function
    of the angles, so angles that wind (0°, 190°, 380° of yaw) give
    quaternions whose signs carry the winding.
    """
    so3.check_seq(seq)
    a = np.asarray(angles, dtype=np.float64)
    intrinsic = seq.isupper()
    axes = ["xyz".index(c) for c in seq.lower()]
    order = (0, 1, 2) if intrinsic else (2, 1, 0)
    q = np.zeros(a.shape[:-1] + (4,))
    q[..., 0] = 1.0
    for n in order:
        e = np.zeros(a.shape[:-1] + (4,))
        e[..., 0] = np.cos(0.5 * a[..., n])
        e[..., 1 + axes[n]] = np.sin(0.5 * a[..., n])
        q = so3.quat_multiply(q, e)
    return q


def _nearest_euler(prev: tuple[float, float, float] | None, q: Sequence[float], seq: str,
                   proper: bool) -> tuple[float, float, float]:
    """The Euler triple of ``q`` nearest ``prev`` (both branches, 2π shifts, lock split)."""
    a, b, c = so3.scalar.quat_to_euler(tuple(float(x) for x in q), seq)  # type: ignore[arg-type]
    if prev is None:
        return (a, b, c)
    pi, two_pi = math.pi, 2.0 * math.pi
    cands = [(a, b, c), (a + pi, (-b if proper else pi - b), c + pi)]
    locks = (0.0, pi) if proper else (-0.5 * pi, 0.5 * pi)
    if min(abs(b - m) for m in locks) < 1e-9:
        # at gimbal lock only a ± c is fixed: keep the previous first angle if that reproduces q
        qn = tuple(float(x) for x in q)
        for sgn in (1.0, -1.0):
            trial = (prev[0], b, c + sgn * (prev[0] - a))
            qt = so3.scalar.euler_to_quat(trial, seq)
            dot = abs(qt[0] * qn[0] + qt[1] * qn[1] + qt[2] * qn[2] + qt[3] * qn[3])
            if dot > 1.0 - 1e-15:
                cands.insert(0, trial)
                break
    best: tuple[float, float, float] = cands[0]
    best_d = math.inf
    for ca, cb, cc in cands:
        sa = ca + two_pi * round((prev[0] - ca) / two_pi)
        sb = cb + two_pi * round((prev[1] - cb) / two_pi)
        sc = cc + two_pi * round((prev[2] - cc) / two_pi)
        dd = (sa - prev[0]) ** 2 + (sb - prev[1]) ** 2 + (sc - prev[2]) ** 2
        if dd < best_d - 1e-12:
            best, best_d = (sa, sb, sc), dd
    return best


def euler_angles(quats: ArrayLike, seq: str, *, continuous: bool = True,
                 winding: str = "short") -> Array:
    """Euler angles (N, 3) in radians of keyframe quaternions (N, 4) in sequence ``seq``.

    With ``continuous`` (default) the angles are tracked along the geodesic
    from each keyframe to the next (in steps under 60°; ``winding`` "short" or
    "follow" as in :class:`~gimbalctl.interpolate.Spline`): each keyframe gets,
    among the triples that give its rotation (both branches, any multiple of
    2π per angle), the one nearest the tracked angles; at gimbal lock the free
    split keeps the previous first angle. So Euler keyframes that wind (0°,
    190°, 380° of yaw) come back as they went in. The first row has the
    principal values of :func:`gimbalctl.so3.quat_to_euler`. Without
    ``continuous``: principal values only.
    """
    _check_winding(winding)
    so3.check_seq(seq)
    q = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    if not continuous or len(q) < 2:
        return so3.quat_to_euler(q, seq)
    proper = seq[0].lower() == seq[2].lower()
    steps = quat_log(so3.quat_multiply(so3.quat_conjugate(q[:-1]), q[1:]), winding)  # type: ignore[arg-type]
    out = np.empty((len(q), 3))
    prev = _nearest_euler(None, q[0], seq, proper)
    out[0] = prev
    for n in range(1, len(q)):
        r = steps[n - 1]
        ang = float(np.sqrt(r @ r))
        m = int(math.ceil(ang / (math.pi / 3)))
        if m > 1:
            sub = so3.quat_multiply(q[n - 1], quat_exp(np.outer(np.arange(1, m) / m, r)))
            for qs in sub:
                prev = _nearest_euler(prev, qs, seq, proper)
        prev = _nearest_euler(prev, q[n], seq, proper)
        out[n] = prev
    return out
