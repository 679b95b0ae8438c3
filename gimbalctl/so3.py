"""The rotation group SO(3): quaternions, matrices, rotation vectors and Euler angles.

Conventions (the same everywhere in gimbalctl):

* Quaternions are scalar first ``(w, x, y, z)``, Hamilton product, unit norm.
  ``q`` and ``-q`` are the same rotation; functions that return quaternions
  return ``w >= 0``.
* A rotation matrix ``R`` maps payload-frame vectors to base-frame vectors.
* Rotation vectors ``r = θ·v`` (radians, unit axis ``v``), ``|r| <= π``.
* Euler sequences use scipy's letters: upper case is intrinsic (``"ZYX"``:
  ``R = Rz(a)·Ry'(b)·Rx''(c)``), lower case extrinsic (``"xyz"``: first about
  fixed x, then y, then z, ``R = Rz(c)·Ry(b)·Rx(a)``). All 12 sequences.
  Angles in radians; the first and third are returned in ``[-π, π]``, the
  middle one in ``[-π/2, π/2]`` (Tait-Bryan) or ``[0, π]`` (proper Euler).

Every array function takes float arrays of shape ``(..., 4)``, ``(..., 3, 3)``
or ``(..., 3)`` and broadcasts over the leading dimensions. The ``*_scalar``
functions are plain-``math`` fast paths for one rotation in the control loop.

Euler decomposition follows Bernardes & Viollet (2022), "Quaternion to Euler
angles conversion: a direct, general and computationally efficient method",
without the zeroing of the third angle near gimbal lock that scipy applies
(which costs scipy up to 2.7e-8 rad of round-trip error): the half-difference
angle multiplies only terms that vanish at lock, so keeping it exact makes the
round trip exact everywhere.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError

__all__ = [
    "quat_to_matrix", "matrix_to_quat", "quat_multiply", "quat_conjugate", "quat_normalize",
    "rotvec_to_matrix", "matrix_to_rotvec", "rotvec_to_quat", "quat_to_rotvec",
    "euler_to_matrix", "matrix_to_euler", "euler_to_quat", "quat_to_euler",
    "geodesic_distance", "quat_distance", "compose", "inverse", "apply", "is_rotation", "check_seq",
    "axis_rotation", "SEQUENCES", "quat_to_matrix_scalar", "matrix_to_quat_scalar",
    "quat_to_euler_scalar", "matrix_to_euler_scalar", "euler_to_quat_scalar",
    "quat_multiply_scalar",
]

Array = NDArray[np.float64]
PI = math.pi
TWO_PI = 2.0 * math.pi
ROTATION_TOL = 1e-6

#: All 24 sequence names: 12 intrinsic (upper case) and 12 extrinsic (lower case).
SEQUENCES: tuple[str, ...] = tuple(
    s for s in (a + b + c for a in "XYZ" for b in "XYZ" for c in "XYZ") if s[0] != s[1] != s[2]
) + tuple(
    s for s in (a + b + c for a in "xyz" for b in "xyz" for c in "xyz") if s[0] != s[1] != s[2]
)


# --------------------------------------------------------------------------- validation

def _array(x: ArrayLike, name: str, tail: tuple[int, ...]) -> Array:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected an array of numbers with shape (..., "
                         f"{', '.join(map(str, tail))}), got {type(x).__name__}") from None
    if a.shape[a.ndim - len(tail):] != tail or a.ndim < len(tail):
        raise InputError(f"{name}: expected shape (..., {', '.join(map(str, tail))}), got {a.shape}")
    return a


def _finite(a: Array, name: str) -> None:
    if not np.isfinite(a).all():
        raise InputError(f"{name}: contains NaN or infinite values")


def _quat(q: ArrayLike, name: str = "q") -> Array:
    a = _array(q, name, (4,))
    _finite(a, name)
    return a


class _Seq(NamedTuple):
    i: int           # first extrinsic axis (after reversing an intrinsic sequence)
    j: int
    k: int           # for proper sequences: the third, unused axis
    symmetric: bool  # proper Euler (first == last axis)
    sign: int        # parity of (i, j, k)
    intrinsic: bool
    axes: tuple[int, int, int]  # the sequence's axes in its own order


@lru_cache(maxsize=None)
def _parse_seq(seq: str) -> _Seq:
    if not isinstance(seq, str) or len(seq) != 3 or not (seq.isupper() or seq.islower()) \
            or any(c not in "xyzXYZ" for c in seq) or seq[0].lower() == seq[1].lower() \
            or seq[1].lower() == seq[2].lower():
        raise InputError(
            f"seq: unknown Euler sequence {seq!r}; expected 3 axis letters from x, y, z with no "
            "axis twice in a row, all upper case (intrinsic, e.g. 'ZYX') or all lower case "
            "(extrinsic, e.g. 'xyz')")
    intrinsic = seq.isupper()
    axes = tuple("xyz".index(c) for c in seq.lower())
    ext = axes[::-1] if intrinsic else axes
    i, j, k = ext
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2
    return _Seq(i, j, k, symmetric, sign, intrinsic, axes)  # type: ignore[arg-type]


def check_seq(seq: str) -> str:
    """Validate an Euler sequence name; returns it. Raises ``InputError`` (a ValueError)."""
    _parse_seq(seq)
    return seq


def is_rotation(R: ArrayLike, tol: float = ROTATION_TOL) -> NDArray[np.bool_]:
    """True where ``R`` is orthonormal with determinant +1 (to ``tol``)."""
    R = _array(R, "R", (3, 3))
    E = np.einsum("...ji,...jk->...ik", R, R) - np.eye(3)
    ok = np.abs(E).max(axis=(-2, -1)) <= tol
    return ok & (np.linalg.det(R) > 0) & np.isfinite(R).all(axis=(-2, -1))


def _rot(R: ArrayLike, name: str = "R", validate: bool = True) -> Array:
    a = _array(R, name, (3, 3))
    if validate:
        ok = is_rotation(a)
        if not np.all(ok):
            bad = np.argwhere(~np.atleast_1d(ok))[0]
            where = f" at index {tuple(int(x) for x in bad)}" if a.ndim > 2 else ""
            raise InputError(f"{name}: not a rotation matrix{where} (expected RᵀR = I within "
                             f"{ROTATION_TOL:g} and det R = +1)")
    return a


# --------------------------------------------------------------------------- quaternions

def quat_normalize(q: ArrayLike) -> Array:
    """Unit quaternion(s) ``q/|q|``. A zero or non-finite quaternion is refused."""
    a = _quat(q)
    n = np.sqrt(np.einsum("...i,...i->...", a, a))
    if np.any(n < 1e-12):
        raise InputError("q: zero quaternion has no rotation (expected a non-zero (w, x, y, z))")
    return a / n[..., None]


def quat_conjugate(q: ArrayLike) -> Array:
    """Conjugate ``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion."""
    a = _quat(q)
    return a * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``, as for matrices)."""
    p, q = _quat(a, "a"), _quat(b, "b")
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def quat_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (normalised first)."""
    u = quat_normalize(q)
    w, x, y, z = np.moveaxis(u, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    R = np.empty(u.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (yy + zz)
    R[..., 0, 1] = 2 * (xy - wz)
    R[..., 0, 2] = 2 * (xz + wy)
    R[..., 1, 0] = 2 * (xy + wz)
    R[..., 1, 1] = 1 - 2 * (xx + zz)
    R[..., 1, 2] = 2 * (yz - wx)
    R[..., 2, 0] = 2 * (xz - wy)
    R[..., 2, 1] = 2 * (yz + wx)
    R[..., 2, 2] = 1 - 2 * (xx + yy)
    return R


def matrix_to_quat(R: ArrayLike, validate: bool = True) -> Array:
    """Unit quaternions ``(..., 4)`` with ``w >= 0`` of rotation matrices.

    Shepperd's method: the branch with the largest of (trace, R00, R11, R22)
    avoids any division by a small number. ``validate`` refuses non-rotations.
    """
    m = _rot(R, validate=validate)
    r00, r01, r02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    r10, r11, r12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    r20, r21, r22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    tr = r00 + r11 + r22
    choice = np.argmax(np.stack([r00, r11, r22, tr], axis=-1), axis=-1)
    s21, s02, s10 = r21 - r12, r02 - r20, r10 - r01
    a01, a02, a12 = r01 + r10, r02 + r20, r12 + r21
    cand = np.empty(m.shape[:-2] + (4, 4))
    cand[..., 0, :] = np.stack([s21, 1 + r00 - r11 - r22, a01, a02], axis=-1)
    cand[..., 1, :] = np.stack([s02, a01, 1 - r00 + r11 - r22, a12], axis=-1)
    cand[..., 2, :] = np.stack([s10, a02, a12, 1 - r00 - r11 + r22], axis=-1)
    cand[..., 3, :] = np.stack([1 + tr, s21, s02, s10], axis=-1)
    q = np.take_along_axis(cand, choice[..., None, None], axis=-2)[..., 0, :]
    q /= np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]
    q *= np.where(q[..., 0] < 0, -1.0, 1.0)[..., None]
    return q


# --------------------------------------------------------------------------- rotation vectors

def rotvec_to_quat(r: ArrayLike) -> Array:
    """Unit quaternions (w >= 0 for |r| <= π) of rotation vectors (exp map), exact near θ = 0."""
    v = _array(r, "r", (3,))
    _finite(v, "r")
    th = np.sqrt(np.einsum("...i,...i->...", v, v))
    small = th < 1e-3
    t2 = th * th
    safe = np.where(small, 1.0, th)
    # sin(θ/2)/θ, with its Taylor series near 0 (error < 1e-19 for θ < 1e-3)
    k = np.where(small, 0.5 - t2 / 48.0 + t2 * t2 / 3840.0, np.sin(0.5 * th) / safe)
    q = np.empty(v.shape[:-1] + (4,))
    q[..., 0] = np.cos(0.5 * th)
    q[..., 1:] = v * k[..., None]
    return q


def quat_to_rotvec(q: ArrayLike) -> Array:
    """Rotation vectors (log map), ``|r| <= π``; exact near θ = 0 and at θ = π."""
    u = quat_normalize(q)
    u = u * np.where(u[..., 0] < 0, -1.0, 1.0)[..., None]
    w = u[..., 0]
    s = np.sqrt(np.einsum("...i,...i->...", u[..., 1:], u[..., 1:]))
    small = s < 1e-3
    # θ/s = 2·atan2(s, w)/s; near s = 0: (2/w)(1 − x²/3 + x⁴/5 − x⁶/7), x = s/w
    x2 = (s / np.where(small, w, 1.0)) ** 2
    series = (2.0 / np.where(small, w, 1.0)) * (1 - x2 / 3 + x2 * x2 / 5 - x2 * x2 * x2 / 7)
    k = np.where(small, series, 2.0 * np.arctan2(s, w) / np.where(small, 1.0, s))
    return u[..., 1:] * k[..., None]


def rotvec_to_matrix(r: ArrayLike) -> Array:
    """Rotation matrices of rotation vectors (exp map)."""
    return quat_to_matrix(rotvec_to_quat(r))


def matrix_to_rotvec(R: ArrayLike, validate: bool = True) -> Array:
    """Rotation vectors of rotation matrices (log map), ``|r| <= π``."""
    return quat_to_rotvec(matrix_to_quat(R, validate=validate))


# --------------------------------------------------------------------------- Euler angles

def axis_rotation(axis: int, angle: ArrayLike) -> Array:
    """Rotation matrices about coordinate axis 0 (x), 1 (y) or 2 (z) by ``angle`` (rad)."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def euler_to_quat(angles: ArrayLike, seq: str) -> Array:
    """Unit quaternions (w >= 0) of Euler angles ``(..., 3)`` (rad) in sequence ``seq``."""
    p = _parse_seq(seq)
    a = _array(angles, "angles", (3,))
    _finite(a, "angles")
    half = 0.5 * a
    c, s = np.cos(half), np.sin(half)
    # q = q(axis0, a0) ⊗ q(axis1, a1) ⊗ q(axis2, a2) for intrinsic; reversed product for extrinsic
    order = (0, 1, 2) if p.intrinsic else (2, 1, 0)
    q = np.zeros(a.shape[:-1] + (4,))
    q[..., 0] = 1.0
    for n in order:
        e = np.zeros(a.shape[:-1] + (4,))
        e[..., 0] = c[..., n]
        e[..., 1 + p.axes[n]] = s[..., n]
        q = quat_multiply(q, e)
    return q * np.where(q[..., 0] < 0, -1.0, 1.0)[..., None]


def euler_to_matrix(angles: ArrayLike, seq: str) -> Array:
    """Rotation matrices of Euler angles ``(..., 3)`` (rad) in sequence ``seq``."""
    p = _parse_seq(seq)
    a = _array(angles, "angles", (3,))
    _finite(a, "angles")
    m = [axis_rotation(p.axes[n], a[..., n]) for n in range(3)]
    return m[0] @ m[1] @ m[2] if p.intrinsic else m[2] @ m[1] @ m[0]


def _wrap(x: Array) -> Array:
    x = np.where(x > PI, x - TWO_PI, x)
    return np.where(x < -PI, x + TWO_PI, x)


def quat_to_euler(q: ArrayLike, seq: str) -> Array:
    """Euler angles ``(..., 3)`` (rad) of quaternions in sequence ``seq``; never NaN.

    At gimbal lock only the sum (or difference) of the outer angles is
    determined; the returned split is one valid solution whose round trip is
    exact. Choosing the split from a previous joint state is kinematics' job.
    """
    p = _parse_seq(seq)
    u = _quat(q)
    w = u[..., 0]
    qi, qj, qk = u[..., 1 + p.i], u[..., 1 + p.j], u[..., 1 + p.k]
    if p.symmetric:
        a, b, c, d = w, qi, qj, qk * p.sign
    else:
        ks = qk * p.sign
        a, b, c, d = w - qj, qi + ks, qj + w, ks - qi
    if np.any(np.abs(a) + np.abs(b) + np.abs(c) + np.abs(d) < 1e-12):
        raise InputError("q: zero quaternion has no rotation (expected a non-zero (w, x, y, z))")
    out = np.empty(u.shape[:-1] + (3,))
    mid = 2.0 * np.arctan2(np.hypot(c, d), np.hypot(a, b))
    hs = np.arctan2(b, a)
    hd = np.arctan2(d, c)
    first, third = hs - hd, hs + hd
    if not p.symmetric:
        third = third * p.sign
        mid = mid - 0.5 * PI
    if p.intrinsic:
        first, third = third, first
    out[..., 0] = _wrap(first)
    out[..., 1] = mid
    out[..., 2] = _wrap(third)
    return out


def matrix_to_euler(R: ArrayLike, seq: str, validate: bool = True) -> Array:
    """Euler angles ``(..., 3)`` (rad) of rotation matrices in sequence ``seq``; never NaN."""
    _parse_seq(seq)
    return quat_to_euler(matrix_to_quat(R, validate=validate), seq)


# --------------------------------------------------------------------------- group operations

def compose(Ra: ArrayLike, Rb: ArrayLike) -> Array:
    """``Ra · Rb``: apply ``Rb`` first, then ``Ra``."""
    return _rot(Ra, "Ra", validate=False) @ _rot(Rb, "Rb", validate=False)


def inverse(R: ArrayLike) -> Array:
    """``Rᵀ``, the inverse rotation."""
    return np.swapaxes(_rot(R, validate=False), -1, -2).copy()


def apply(R: ArrayLike, v: ArrayLike) -> Array:
    """``R · v`` for vectors ``(..., 3)``: payload-frame vectors to base frame."""
    m = _rot(R, validate=False)
    x = _array(v, "v", (3,))
    return np.einsum("...ij,...j->...i", m, x)


def geodesic_distance(Ra: ArrayLike, Rb: ArrayLike) -> Array:
    """Angle (rad, in [0, π]) of ``Raᵀ·Rb``; accurate for tiny angles and near π.

    Uses ``atan2(|axial(M − Mᵀ)|/2, (tr M − 1)/2)`` rather than ``acos`` of the
    trace, which loses half the digits near 0.
    """
    a = _rot(Ra, "Ra", validate=False)
    b = _rot(Rb, "Rb", validate=False)
    M = np.einsum("...ji,...jk->...ik", a, b)
    sx = M[..., 2, 1] - M[..., 1, 2]
    sy = M[..., 0, 2] - M[..., 2, 0]
    sz = M[..., 1, 0] - M[..., 0, 1]
    s = 0.5 * np.sqrt(sx * sx + sy * sy + sz * sz)
    c = 0.5 * (M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2] - 1.0)
    # near π the skew part loses its digits; the quaternion form does not
    near_pi = c < -0.9
    if np.any(near_pi):
        qa = matrix_to_quat(a, validate=False)
        qb = matrix_to_quat(b, validate=False)
        return np.where(near_pi, quat_distance(qa, qb), np.arctan2(s, c))
    return np.arctan2(s, c)


def quat_distance(qa: ArrayLike, qb: ArrayLike) -> Array:
    """Angle (rad, in [0, π]) between unit quaternions, sign-agnostic, accurate everywhere."""
    a, b = quat_normalize(qa), quat_normalize(qb)
    d = quat_multiply(quat_conjugate(a), b)
    return 2.0 * np.arctan2(np.sqrt(np.einsum("...i,...i->...", d[..., 1:], d[..., 1:])),
                            np.abs(d[..., 0]))


# --------------------------------------------------------------------------- scalar fast path

_atan2, _hypot, _sqrt = math.atan2, math.hypot, math.sqrt


def quat_multiply_scalar(a: tuple[float, float, float, float],
                         b: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """Hamilton product of two (w, x, y, z) tuples."""
    pw, px, py, pz = a
    qw, qx, qy, qz = b
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


def quat_to_matrix_scalar(q: tuple[float, float, float, float]) -> tuple[tuple[float, ...], ...]:
    """Row-major 3×3 tuple of one quaternion (normalised first)."""
    w, x, y, z = q
    n = w * w + x * x + y * y + z * z
    if not n > 1e-24 or n == math.inf:
        raise InputError(f"q: expected a non-zero finite quaternion, got {q!r}")
    s = 2.0 / n
    xx, yy, zz = x * x * s, y * y * s, z * z * s
    xy, xz, yz = x * y * s, x * z * s, y * z * s
    wx, wy, wz = w * x * s, w * y * s, w * z * s
    return ((1 - yy - zz, xy - wz, xz + wy),
            (xy + wz, 1 - xx - zz, yz - wx),
            (xz - wy, yz + wx, 1 - xx - yy))


def matrix_to_quat_scalar(R: tuple[tuple[float, ...], ...] | Array) -> tuple[float, float, float, float]:
    """Unit quaternion (w >= 0) of one rotation matrix (not validated: the fast path)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    tr = r00 + r11 + r22
    if tr >= r00 and tr >= r11 and tr >= r22:
        q = (1 + tr, r21 - r12, r02 - r20, r10 - r01)
    elif r00 >= r11 and r00 >= r22:
        q = (r21 - r12, 1 + r00 - r11 - r22, r01 + r10, r02 + r20)
    elif r11 >= r22:
        q = (r02 - r20, r01 + r10, 1 - r00 + r11 - r22, r12 + r21)
    else:
        q = (r10 - r01, r02 + r20, r12 + r21, 1 - r00 - r11 + r22)
    n = _sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0:
        n = -n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_to_euler_scalar(q: tuple[float, float, float, float] | Array, seq: str) -> tuple[float, float, float]:
    """Euler angles (rad) of one quaternion; same results as :func:`quat_to_euler`."""
    p = _parse_seq(seq)
    w = q[0]
    qi, qj, qk = q[1 + p.i], q[1 + p.j], q[1 + p.k]
    if p.symmetric:
        a, b, c, d = w, qi, qj, qk * p.sign
    else:
        ks = qk * p.sign
        a, b, c, d = w - qj, qi + ks, qj + w, ks - qi
    mid = 2.0 * _atan2(_hypot(c, d), _hypot(a, b))
    hs = _atan2(b, a)
    hd = _atan2(d, c)
    first, third = hs - hd, hs + hd
    if not p.symmetric:
        third *= p.sign
        mid -= 0.5 * PI
    if p.intrinsic:
        first, third = third, first
    if first > PI:
        first -= TWO_PI
    elif first < -PI:
        first += TWO_PI
    if third > PI:
        third -= TWO_PI
    elif third < -PI:
        third += TWO_PI
    return (first, mid, third)


def matrix_to_euler_scalar(R: tuple[tuple[float, ...], ...] | Array, seq: str) -> tuple[float, float, float]:
    """Euler angles (rad) of one rotation matrix (not validated: the fast path)."""
    return quat_to_euler_scalar(matrix_to_quat_scalar(R), seq)


def euler_to_quat_scalar(angles: tuple[float, float, float], seq: str) -> tuple[float, float, float, float]:
    """Unit quaternion (w >= 0) of Euler angles (rad)."""
    p = _parse_seq(seq)
    q = (1.0, 0.0, 0.0, 0.0)
    order = (0, 1, 2) if p.intrinsic else (2, 1, 0)
    for n in order:
        h = 0.5 * angles[n]
        e = [math.cos(h), 0.0, 0.0, 0.0]
        e[1 + p.axes[n]] = math.sin(h)
        q = quat_multiply_scalar(q, tuple(e))  # type: ignore[arg-type]
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])
