"""The rotation formulas of gimbalctl, each written once.

Private to gimbalctl: :mod:`gimbalctl.so3` (its array functions and :mod:`~gimbalctl.so3.scalar`),
:mod:`gimbalctl.interpolate`, :mod:`gimbalctl.kinematics` and :mod:`gimbalctl.controller` call
these. Nothing here checks its input; the public functions do (``so3._checks``).

Each formula comes in two forms, side by side:

* plain float (``math``; scalars in, a tuple out): the control loop's path, where numpy's
  per-call overhead would dominate;
* numpy block form (``*_block``): the same arithmetic on component arrays (1-D columns of
  one block of rows; see ``so3._array`` for the blocking), written with in-place operations
  so that the temporaries of a block stay in cache.

A formula that is plain arithmetic (the Hamilton product, rotating a vector) is a single
function serving both: numpy arrays take the same operators, so floats and arrays get the
same numbers.

Conventions as everywhere in gimbalctl: quaternions ``(w, x, y, z)``, Hamilton product; a
rotation matrix maps payload-frame vectors to base-frame vectors, entries row-major
``r00 … r22``; angles in radians; Euler sequences in scipy's letters.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Callable, NamedTuple, Sequence, TypeVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
#: a component: a float (the plain form) or an array (the block form)
F = TypeVar("F", float, Array)

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi
#: squared norm below which a quaternion counts as zero
TINY2 = 1e-24
#: rad: below this rotation angle exp uses the series of sin(θ/2)/θ (error < 1e-19)
EXP_SERIES = 1e-3
#: below this |v| (sine of half the angle) log uses the series of θ/|v|
LOG_SERIES = 1e-3

_atan2, _hypot, _sqrt, _sin, _cos = math.atan2, math.hypot, math.sqrt, math.sin, math.cos
_INF = math.inf
CONJ = np.array([1.0, -1.0, -1.0, -1.0])


# --------------------------------------------------------------------------- Euler sequences

class SeqPlan(NamedTuple):
    """Constants of one Euler sequence, for the Euler formulas below."""

    i: int           # first extrinsic axis (after reversing an intrinsic sequence)
    j: int
    k: int           # for proper sequences: the third, unused axis
    symmetric: bool  # proper Euler (first == last axis)
    sign: int        # parity of (i, j, k)
    intrinsic: bool
    axes: tuple[int, int, int]  # the sequence's axes in its own order
    #: (I, J, K, sign, symmetric, intrinsic) for the float Bernardes–Viollet kernel, I, J, K
    #: indexing (w, x, y, z)
    bv: tuple[int, int, int, int, bool, bool]
    #: Euler → quaternion: angle index and axis of each factor in product order, the axis of
    #: ax0 × ax1 with its parity, and the two axes after ax2 (cyclic)
    n: tuple[int, int, int]
    ax: tuple[int, int, int, int]
    parity: float
    b1: int
    b2: int


@lru_cache(maxsize=None)
def seq_plan(seq: str) -> SeqPlan:
    """The plan of a valid sequence name (checked by the caller: ``so3._checks.parse_seq``)."""
    intrinsic = seq.isupper()
    axes = tuple("xyz".index(c) for c in seq.lower())
    i, j, k = axes[::-1] if intrinsic else axes
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2
    n = (0, 1, 2) if intrinsic else (2, 1, 0)
    ax0, ax1, ax2 = axes[n[0]], axes[n[1]], axes[n[2]]
    return SeqPlan(i, j, k, symmetric, sign, intrinsic, axes,  # type: ignore[arg-type]
                   (1 + i, 1 + j, 1 + k, sign, symmetric, intrinsic), n,  # type: ignore[arg-type]
                   (ax0, ax1, ax2, 3 - ax0 - ax1), 1.0 if (ax1 - ax0) % 3 == 1 else -1.0,
                   (ax2 + 1) % 3, (ax2 + 2) % 3)


# --------------------------------------------------------------------------- quaternion algebra

def hamilton(p: Sequence[F], q: Sequence[F]) -> tuple[F, F, F, F]:
    """Hamilton product ``p ⊗ q`` (apply ``q`` first, then ``p``) of two quaternions given as
    (w, x, y, z) sequences: tuples of floats, or of arrays (an array (4, ...) unpacks so)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


def hamilton_rows(p: Array, q: Array) -> Array:
    """:func:`hamilton` of quaternion arrays ``(..., 4)``, broadcast."""
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    out[..., 0], out[..., 1], out[..., 2], out[..., 3] = hamilton(np.moveaxis(p, -1, 0),
                                                                   np.moveaxis(q, -1, 0))
    return out


def conj_rows(q: Array) -> Array:
    """Conjugates ``(w, −x, −y, −z)`` of quaternion arrays ``(..., 4)``."""
    return q * CONJ


def rotate(q: Sequence[F], v: Sequence[F]) -> tuple[F, F, F]:
    """``R(q)·v`` for a unit quaternion ``q`` = (w, x, y, z) and a vector ``v`` = (x, y, z)
    (tuples of floats or of arrays): ``v + w·t + u×t`` with ``t = 2·u×v``, ``u = (x, y, z)``."""
    qw, qx, qy, qz = q
    vx, vy, vz = v
    tx, ty, tz = 2 * (qy * vz - qz * vy), 2 * (qz * vx - qx * vz), 2 * (qx * vy - qy * vx)
    return (vx + qw * tx + (qy * tz - qz * ty),
            vy + qw * ty + (qz * tx - qx * tz),
            vz + qw * tz + (qx * ty - qy * tx))


def quat_angle(w: float, x: float, y: float, z: float) -> float:
    """Rotation angle (rad, [0, π]) of a quaternion of any scale and sign: ``2·atan2(|v|, |w|)``."""
    return 2.0 * _atan2(_sqrt(x * x + y * y + z * z), abs(w))


def quat_angle_block(w: Array, x: Array, y: Array, z: Array) -> Array:
    """Block form of :func:`quat_angle`."""
    return 2.0 * np.arctan2(np.sqrt(x * x + y * y + z * z), np.abs(w))


def sumsq_block(*cols: Array) -> Array:
    """Σ c² of component arrays (a new array): |q|² of (w, x, y, z), |r|² of (x, y, z)."""
    n2 = cols[0] * cols[0]
    for c in cols[1:]:
        n2 += c * c
    return n2


def unit_factor(w: float, n2: float) -> float:
    """The factor ±1/|q| that makes a quaternion of squared norm ``n2`` unit with w >= 0."""
    f = 1.0 / _sqrt(n2)
    return -f if w < 0 else f


def unit_factor_block(w: Array, n2: Array) -> Array:
    """Block form of :func:`unit_factor` (in ``n2``'s memory; w = −0.0 counts as negative)."""
    f = np.sqrt(n2, out=n2)
    np.divide(1.0, f, out=f)
    return np.copysign(f, w, out=f)


# --------------------------------------------------------------------------- quaternion → matrix

def quat_to_matrix(w: float, x: float, y: float, z: float, n: float
                   ) -> tuple[tuple[float, float, float], ...]:
    """Rotation matrix (row tuples) of a quaternion with squared norm ``n`` (> 0)."""
    s = 2.0 / n
    xs, ys, zs = x * s, y * s, z * s
    xx, yy, zz = x * xs, y * ys, z * zs
    xy, xz, yz = x * ys, x * zs, y * zs
    wx, wy, wz = w * xs, w * ys, w * zs
    return ((1.0 - (yy + zz), xy - wz, xz + wy),
            (xy + wz, 1.0 - (xx + zz), yz - wx),
            (xz - wy, yz + wx, 1.0 - (xx + yy)))


def quat_to_matrix_block(w: Array, x: Array, y: Array, z: Array, n2: Array, o: Array) -> None:
    """Block form of :func:`quat_to_matrix` into ``o`` (n, 9) row-major; consumes ``n2``."""
    s = np.divide(2.0, n2, out=n2)
    xs, ys, zs = x * s, y * s, z * s
    xx, yy, zz = x * xs, y * ys, z * zs
    xy, xz, yz = x * ys, x * zs, y * zs
    wx, wy, wz = w * xs, w * ys, w * zs
    np.subtract(1.0, yy + zz, out=o[:, 0])
    np.subtract(xy, wz, out=o[:, 1])
    np.add(xz, wy, out=o[:, 2])
    np.add(xy, wz, out=o[:, 3])
    np.subtract(1.0, xx + zz, out=o[:, 4])
    np.subtract(yz, wx, out=o[:, 5])
    np.subtract(xz, wy, out=o[:, 6])
    np.add(yz, wx, out=o[:, 7])
    np.subtract(1.0, xx + yy, out=o[:, 8])


# --------------------------------------------------------------------------- matrix → quaternion

def shepperd(r00: float, r01: float, r02: float, r10: float, r11: float, r12: float,
             r20: float, r21: float, r22: float) -> tuple[float, float, float, float]:
    """Unnormalised quaternion (w, x, y, z) of a rotation matrix, either sign (Shepperd).

    Of the four candidates ``4·q_b·q`` the one whose b-th component ``4·q_b²`` is largest
    (ties: w, then x, then y), so no small number is ever divided by.
    """
    tr = r00 + r11 + r22
    omt = 1.0 - tr
    dw, dx, dy, dz = 1.0 + tr, omt + 2.0 * r00, omt + 2.0 * r11, omt + 2.0 * r22
    if dw >= dx and dw >= dy and dw >= dz:
        return (dw, r21 - r12, r02 - r20, r10 - r01)
    if dx >= dy and dx >= dz:
        return (r21 - r12, dx, r01 + r10, r02 + r20)
    if dy >= dz:
        return (r02 - r20, r01 + r10, dy, r12 + r21)
    return (r10 - r01, r02 + r20, r12 + r21, dz)


def shepperd_block(c: Array) -> tuple[Array, Array, Array, Array]:
    """Block form of :func:`shepperd`: matrices as nine entry arrays ``c`` (9, n), row-major."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = c
    tr = r00 + r11 + r22
    omt = 1.0 - tr
    dw = 1.0 + tr
    dx = omt + 2.0 * r00
    dy = omt + 2.0 * r11
    dz = omt + 2.0 * r22
    s21, s02, s10 = r21 - r12, r02 - r20, r10 - r01
    a01, a02, a12 = r01 + r10, r02 + r20, r12 + r21
    mw = (dw >= dx) & (dw >= dy) & (dw >= dz)
    mx = (dx >= dy) & (dx >= dz)
    my = dy >= dz
    w = np.where(mw, dw, np.where(mx, s21, np.where(my, s02, s10)))
    x = np.where(mw, s21, np.where(mx, dx, np.where(my, a01, a02)))
    y = np.where(mw, s02, np.where(mx, a01, np.where(my, dy, a12)))
    z = np.where(mw, s10, np.where(mx, a02, np.where(my, a12, dz)))
    return w, x, y, z


# --------------------------------------------------------------------------- rotation test

def is_rotation(r00: float, r01: float, r02: float, r10: float, r11: float, r12: float,
                r20: float, r21: float, r22: float, tol: float) -> bool:
    """Every entry of ``R·Rᵀ − I`` within ``tol`` and ``det R > 0`` (False for NaN)."""
    return (abs(r00 * r00 + r01 * r01 + r02 * r02 - 1.0) <= tol
            and abs(r10 * r10 + r11 * r11 + r12 * r12 - 1.0) <= tol
            and abs(r20 * r20 + r21 * r21 + r22 * r22 - 1.0) <= tol
            and abs(r00 * r10 + r01 * r11 + r02 * r12) <= tol
            and abs(r00 * r20 + r01 * r21 + r02 * r22) <= tol
            and abs(r10 * r20 + r11 * r21 + r12 * r22) <= tol
            and r20 * (r01 * r12 - r02 * r11) + r21 * (r02 * r10 - r00 * r12)
            + r22 * (r00 * r11 - r01 * r10) > 0)


def rotation_error_block(c: Array) -> tuple[Array, Array]:
    """Block form of :func:`is_rotation`: per matrix the largest ``|R·Rᵀ − I|`` entry and
    ``det R``, from the nine entry arrays ``c`` (9, n); NaN where an entry is not finite."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = c
    with np.errstate(over="ignore", invalid="ignore"):  # NaN/inf fail the caller's test
        e = r00 * r00 + r01 * r01 + r02 * r02 - 1.0
        np.abs(e, out=e)
        for g in (r10 * r10 + r11 * r11 + r12 * r12 - 1.0,
                  r20 * r20 + r21 * r21 + r22 * r22 - 1.0,
                  r00 * r10 + r01 * r11 + r02 * r12,
                  r00 * r20 + r01 * r21 + r02 * r22,
                  r10 * r20 + r11 * r21 + r12 * r22):
            np.abs(g, out=g)
            np.maximum(e, g, out=e)
        det = (r20 * (r01 * r12 - r02 * r11) + r21 * (r02 * r10 - r00 * r12)
               + r22 * (r00 * r11 - r01 * r10))
    return e, det


def matrix_angle(m00: float, m01: float, m02: float, m10: float, m11: float, m12: float,
                 m20: float, m21: float, m22: float) -> float:
    """Rotation angle (rad, [0, π]) of a rotation matrix:
    ``atan2(|axial(M − Mᵀ)|/2, (tr M − 1)/2)``, accurate near 0 and near π."""
    sx, sy, sz = m21 - m12, m02 - m20, m10 - m01
    return _atan2(0.5 * _sqrt(sx * sx + sy * sy + sz * sz), 0.5 * (m00 + m11 + m22 - 1.0))


def matrix_angle_block(M: Array) -> Array:
    """Block form of :func:`matrix_angle` for matrices ``(..., 3, 3)``."""
    sx = M[..., 2, 1] - M[..., 1, 2]
    sy = M[..., 0, 2] - M[..., 2, 0]
    sz = M[..., 1, 0] - M[..., 0, 1]
    return np.arctan2(0.5 * np.sqrt(sx * sx + sy * sy + sz * sz),
                      0.5 * (M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2] - 1.0))


# --------------------------------------------------------------------------- quaternion → Euler
#
# Bernardes & Viollet (2022), "Quaternion to Euler angles conversion: a direct, general and
# computationally efficient method", without the zeroing of the third angle near gimbal lock
# that scipy applies: the half-difference angle multiplies only terms that vanish at lock, so
# keeping it exact keeps the round trip exact everywhere. The angles depend only on ratios of
# the components: neither the scale nor the sign of the quaternion matters.

def quat_to_euler(q: Sequence[float], bv: tuple[int, int, int, int, bool, bool]
                  ) -> tuple[float, float, float, float, float]:
    """Euler angles ``(a0, a1, a2)`` of quaternion ``q`` = (w, x, y, z, …) (only the first four
    are read) for the sequence whose ``SeqPlan.bv`` is ``bv``, then ``|(a, b)|`` and
    ``|(c, d)|`` (the lock is where one of them vanishes).

    Outer angles in [-π, π]; the middle one in [-π/2, π/2] (Tait-Bryan) or [0, π]
    (proper Euler). A zero quaternion gives ``|(a, b)| + |(c, d)| = 0``, NaN or inf entries
    a non-finite sum: a caller may check that sum instead of the input.
    """
    I, J, K, sign, symmetric, intrinsic = bv
    w = q[0]
    qi, qj, qk = q[I], q[J], q[K]
    if sign < 0:
        qk = -qk
    if symmetric:
        a, b, c, d = w, qi, qj, qk
    else:
        a, b, c, d = w - qj, qi + qk, qj + w, qk - qi
    hab = _hypot(a, b)
    hcd = _hypot(c, d)
    mid = 2.0 * _atan2(hcd, hab)
    hs = _atan2(b, a)
    hd = _atan2(d, c)
    first, third = hs - hd, hs + hd
    if not symmetric:
        mid -= HALF_PI
        if sign < 0:
            third = -third
    if intrinsic:
        first, third = third, first
    # hs, hd ∈ [-π, π]: wrap the outer angles from [-2π, 2π] into [-π, π]
    if first > PI:
        first -= TWO_PI
    elif first < -PI:
        first += TWO_PI
    if third > PI:
        third -= TWO_PI
    elif third < -PI:
        third += TWO_PI
    return first, mid, third, hab, hcd


def quat_to_euler_block(w: Array, x: Array, y: Array, z: Array, p: SeqPlan,
                        degenerate: Callable[[Array], None] | None = None
                        ) -> tuple[Array, Array, Array]:
    """Block form of :func:`quat_to_euler` (angles only). Where the squares overflow or
    vanish it falls back to ``hypot`` and passes ``|(a, b)| + |(c, d)|`` to ``degenerate``
    (which may raise for a zero quaternion)."""
    comps = (x, y, z)
    qi, qj, qk = comps[p.i], comps[p.j], comps[p.k]
    ks = qk if p.sign > 0 else -qk
    if p.symmetric:
        qa, qb, qc, qd = w, qi, qj, ks
    else:
        qa, qb, qc, qd = w - qj, qi + ks, qj + w, ks - qi
    # |(qa, qb)| and |(qc, qd)|: sqrt of squares is 3× faster than np.hypot;
    # hypot only where the squares overflow (or vanish: a zero quaternion)
    with np.errstate(over="ignore"):
        hab = qa * qa
        hab += qb * qb
        hcd = qc * qc
        hcd += qd * qd
        tot = hab + hcd
    if tot.min() >= TINY2 and tot.max() < _INF:
        np.sqrt(hab, out=hab)
        np.sqrt(hcd, out=hcd)
    else:
        hab = np.hypot(qa, qb)
        hcd = np.hypot(qc, qd)
        if degenerate is not None:
            degenerate(hab + hcd)
    mid = np.arctan2(hcd, hab, out=hab)
    mid *= 2.0
    if not p.symmetric:
        mid -= HALF_PI
    hs = np.arctan2(qb, qa)
    hd = np.arctan2(qd, qc, out=hcd)
    first = hs - hd
    third = np.add(hs, hd, out=hs)
    if not p.symmetric and p.sign < 0:
        np.negative(third, out=third)
    for a in (first, third):   # from [-2π, 2π] into [-π, π]
        np.subtract(a, TWO_PI, out=a, where=a > PI)
        np.add(a, TWO_PI, out=a, where=a < -PI)
    if p.intrinsic:
        return third, mid, first
    return first, mid, third


# --------------------------------------------------------------------------- Euler → quaternion
#
# Intrinsic "ABC": q = q_A(a0) ⊗ q_B(a1) ⊗ q_C(a2); extrinsic "abc": the reverse product.
# The first two factors: e0 ⊗ e1 = (c0·c1, s0·c1 on ax0, c0·s1 on ax1, ±s0·s1 on ax0 × ax1);
# times e2 = (c2, s2 on ax2): q ⊗ e2 = (c2·w − s2·v[ax2], c2·v + s2·w·e_ax2 + s2·(v × e_ax2)).

def euler_to_quat(a0: float, a1: float, a2: float, p: SeqPlan) -> tuple[float, float, float, float]:
    """Unit quaternion (w >= 0) of Euler angles (rad) in the sequence of plan ``p``."""
    n0, n1, n2 = p.n
    ax0, ax1, ax2, ax3 = p.ax
    a = (a0, a1, a2)
    h0, h1, h2 = 0.5 * a[n0], 0.5 * a[n1], 0.5 * a[n2]
    c0, s0, c1, s1 = _cos(h0), _sin(h0), _cos(h1), _sin(h1)
    c2, s2 = _cos(h2), _sin(h2)
    v = [0.0, 0.0, 0.0]
    w = c0 * c1
    v[ax0] = s0 * c1
    v[ax1] = c0 * s1
    v[ax3] = p.parity * s0 * s1
    o = [c2 * v[0], c2 * v[1], c2 * v[2]]
    o[ax2] += s2 * w
    o[p.b1] += s2 * v[p.b2]
    o[p.b2] -= s2 * v[p.b1]
    w2 = c2 * w - s2 * v[ax2]
    if w2 < 0:
        return (-w2, -o[0], -o[1], -o[2])
    return (w2, o[0], o[1], o[2])


def euler_to_quat_block(angles: Array, p: SeqPlan) -> Array:
    """Block form of :func:`euler_to_quat`: angles ``(..., 3)`` → quaternions ``(..., 4)``."""
    n0, n1, n2 = p.n
    ax0, ax1, ax2, ax3 = p.ax
    half = 0.5 * angles
    c, s = np.cos(half), np.sin(half)
    c0, s0, c1, s1 = c[..., n0], s[..., n0], c[..., n1], s[..., n1]
    q = np.zeros(angles.shape[:-1] + (4,))
    q[..., 0] = c0 * c1
    q[..., 1 + ax0] = s0 * c1
    q[..., 1 + ax1] = c0 * s1
    q[..., 1 + ax3] = p.parity * s0 * s1
    c2, s2 = c[..., n2], s[..., n2]
    w, v = q[..., 0], q[..., 1:]
    out = np.empty_like(q)
    out[..., 0] = c2 * w - s2 * v[..., ax2]
    out[..., 1:] = c2[..., None] * v
    out[..., 1 + ax2] += s2 * w
    out[..., 1 + p.b1] += s2 * v[..., p.b2]
    out[..., 1 + p.b2] -= s2 * v[..., p.b1]
    out *= np.where(out[..., 0] < 0, -1.0, 1.0)[..., None]
    return out


# --------------------------------------------------------------------------- exp and log
#
# exp(r) = (cos(θ/2), k·r) with k = sin(θ/2)/θ, θ = |r|: the sign is not canonicalised (w < 0
# beyond π keeps winding information). log of a unit quaternion (w, v), s = |v|: r = k·v with
# k = θ/s = 2·atan2(s, w)/s, near s = 0 (w > 0) (2/w)(1 − t²/3 + t⁴/5 − t⁶/7), t = s/w.

def exp_quat(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """``exp(r)`` of rotation vector ``r = (x, y, z)`` (rad): the quaternion ``(w, k·r)``."""
    th2 = x * x + y * y + z * z
    th = _sqrt(th2)
    if th < EXP_SERIES:
        k = 0.5 - th2 / 48.0 + th2 * th2 / 3840.0
    else:
        k = _sin(0.5 * th) / th
    return (_cos(0.5 * th), x * k, y * k, z * k)


def exp_coeffs_block(th2: Array) -> tuple[Array, Array]:
    """Block form of :func:`exp_quat` for squared lengths ``th2``: the coefficients ``(w, k)``
    (callers write ``k·r`` where they need it)."""
    th = np.sqrt(th2)
    h = 0.5 * th
    w = np.cos(h)
    k = np.sin(h, out=h)
    small = th < EXP_SERIES
    if small.any():
        np.divide(k, np.where(small, 1.0, th), out=k)
        t2 = np.where(small, th2, 0.0)       # the series only where it is used (th2² overflows past ~1e154)
        k = np.where(small, 0.5 - t2 / 48.0 + t2 * t2 / 3840.0, k)
    else:
        np.divide(k, th, out=k)
    return w, k


def log_coeff(w: float, s: float) -> float:
    """``k`` of ``log(q) = k·v`` for a unit quaternion ``(w, v)``, ``s = |v|``; any sign of w
    (``w < 0``: a turn of more than π)."""
    if s < LOG_SERIES and w > 0:
        t2 = (s / w) ** 2
        return (2.0 / w) * (1.0 - t2 / 3.0 + t2 * t2 / 5.0 - t2 * t2 * t2 / 7.0)
    return 2.0 * _atan2(s, w) / (s if s != 0.0 else 1.0)


def log_coeff_block(w: Array, s: Array) -> Array:
    """Block form of :func:`log_coeff`."""
    k = np.arctan2(s, w)
    k *= 2.0
    small = s < LOG_SERIES
    if small.any():
        series = small & (w > 0)
        np.divide(k, np.where(series | (s == 0.0), 1.0, s), out=k)
        wi = np.where(series, w, 1.0)
        t2 = s / wi
        t2 *= t2
        k = np.where(series, (2.0 / wi) * (1.0 - t2 / 3.0 + t2 * t2 / 5.0 - t2 * t2 * t2 / 7.0), k)
    else:
        np.divide(k, s, out=k)
    return k
