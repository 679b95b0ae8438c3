"""One rotation at a time in plain ``math``: the control loop's fast path.

The same operations, conventions, checks and numbers as the array functions of
:mod:`gimbalctl.so3` (which use these for a single rotation), with tuples in and tuples
out and none of numpy's per-call overhead::

    from gimbalctl.so3 import scalar
    yaw, pitch, roll = scalar.quat_to_euler(q, "ZYX")

Quaternions ``(w, x, y, z)``; matrices as three row tuples; angles in radians. Conversions
to quaternions return ``w >= 0``; bad input raises :class:`~gimbalctl.errors.InputError`
naming the argument.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from . import _kernels as K
from ..errors import InputError
from ._checks import TINY2, seq_fast, unpack_matrix, unpack_quat

__all__ = ["Quat", "Matrix", "quat_multiply", "quat_to_matrix", "matrix_to_quat", "quat_to_euler",
           "matrix_to_euler", "euler_to_quat"]

Quat = tuple[float, float, float, float]
Matrix = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Angles = tuple[float, float, float]

_sqrt = math.sqrt
_isfinite = math.isfinite
_INF = math.inf
_NAN = math.nan


#: Hamilton product ``a ⊗ b`` of two (w, x, y, z) tuples (``b`` applied first); as given,
#: neither normalised nor checked. (The kernel itself: this is the control loop's hot path.)
quat_multiply = K.hamilton


def quat_to_matrix(q: Quat) -> Matrix:
    """Rotation matrix (row tuples) of one quaternion (normalised first)."""
    try:
        w, x, y, z = q  # type: ignore[misc]
        n = w * w + x * x + y * y + z * z
    except (TypeError, ValueError):
        n = _NAN
    if not TINY2 <= n < _INF:
        w, x, y, z, n = unpack_quat(q)  # raises, or rescales a huge quaternion
    return K.quat_to_matrix(w, x, y, z, n)  # type: ignore[return-value]


def matrix_to_quat(R: Matrix | NDArray[np.float64], validate: bool = True) -> Quat:
    """Unit quaternion (w >= 0) of one rotation matrix (rows); refuses non-rotations
    (within 1e-6) unless ``validate`` is False."""
    w, x, y, z = K.shepperd(*unpack_matrix(R, validate))
    f = K.unit_factor(w, w * w + x * x + y * y + z * z)
    return (w * f, x * f, y * f, z * f)


def quat_to_euler(q: Quat | NDArray[np.float64], seq: str) -> Angles:
    """Euler angles (rad) of one quaternion in sequence ``seq``; never NaN.

    First and third in [-π, π], the middle one in [-π/2, π/2] (Tait-Bryan) or [0, π]
    (proper Euler); at gimbal lock one valid split whose round trip is exact.
    """
    bv = seq_fast(seq).bv
    if type(q) is not tuple:
        q = q.tolist() if isinstance(q, np.ndarray) else q
    try:   # the fast path computes first and judges the result: see _kernels.quat_to_euler
        w, x, y, z = q  # type: ignore[misc]
        a0, a1, a2, hab, hcd = K.quat_to_euler(q, bv)  # type: ignore[arg-type]
        if 2e-12 <= hab + hcd < _INF:   # then |q|² >= 1e-24, all finite: a usable quaternion
            return (a0, a1, a2)
    except (TypeError, ValueError):
        pass
    # refuses a malformed, non-finite or zero quaternion, or rescales a huge one
    a0, a1, a2, _, _ = K.quat_to_euler(unpack_quat(q), bv)
    return (a0, a1, a2)


def matrix_to_euler(R: Matrix | NDArray[np.float64], seq: str, validate: bool = True) -> Angles:
    """Euler angles (rad) of one rotation matrix (rows); refuses non-rotations unless
    ``validate`` is False. Same ranges as :func:`quat_to_euler`."""
    # Shepperd's unnormalised quaternion: the Euler formulas only use ratios
    return quat_to_euler(K.shepperd(*unpack_matrix(R, validate)), seq)


def euler_to_quat(angles: Angles, seq: str) -> Quat:
    """Unit quaternion (w >= 0) of Euler angles (rad) in sequence ``seq``.

    Intrinsic ``ABC``: ``q = q_A(a0) ⊗ q_B(a1) ⊗ q_C(a2)``; extrinsic: the reverse product.
    """
    p = seq_fast(seq)
    try:
        a0, a1, a2 = float(angles[0]), float(angles[1]), float(angles[2])  # type: ignore[index]
        if len(angles) != 3:  # type: ignore[arg-type]
            raise ValueError
    except (TypeError, ValueError, IndexError):
        raise InputError(f"angles: expected 3 Euler angles (rad), got {angles!r}") from None
    if not (_isfinite(a0) and _isfinite(a1) and _isfinite(a2)):
        raise InputError(f"angles: contains NaN or infinite values: {angles!r}")
    return K.euler_to_quat(a0, a1, a2, p)


# --------------------------------------------------------------------------- for so3's array API
# (one rotation given to an array function takes these paths; the array function has
# checked the input already)

def _rotvec_to_quat(x: float, y: float, z: float) -> Quat:
    q = K.exp_quat(x, y, z)
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def _quat_to_rotvec(q: object) -> Angles:
    w, x, y, z, n = unpack_quat(q)
    f = K.unit_factor(w, n)
    w, x, y, z = w * f, x * f, y * f, z * f
    k = K.log_coeff(w, _sqrt(x * x + y * y + z * z))
    return (x * k, y * k, z * k)


def _geodesic(A: list[list[float]], B: list[list[float]]) -> float:
    """Angle (rad) of Aᵀ·B, computing only the entries needed."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return K.matrix_angle(
        a00 * b00 + a10 * b10 + a20 * b20, a00 * b01 + a10 * b11 + a20 * b21,
        a00 * b02 + a10 * b12 + a20 * b22, a01 * b00 + a11 * b10 + a21 * b20,
        a01 * b01 + a11 * b11 + a21 * b21, a01 * b02 + a11 * b12 + a21 * b22,
        a02 * b00 + a12 * b10 + a22 * b20, a02 * b01 + a12 * b11 + a22 * b21,
        a02 * b02 + a12 * b12 + a22 * b22)
