"""The rotation group SO(3): quaternions, matrices, rotation vectors and Euler angles.

Conventions (the same everywhere in gimbalctl):

* Quaternions are scalar first ``(w, x, y, z)``, Hamilton product, unit norm.
  ``q`` and ``-q`` are the same rotation; conversions to quaternions
  (``matrix_to_quat``, ``rotvec_to_quat``, ``euler_to_quat`` and their scalar
  forms) return ``w >= 0``; the algebra (multiply, conjugate, normalize)
  keeps the sign it is given. Functions that read a quaternion as a
  rotation normalise it first.
* A rotation matrix ``R`` maps payload-frame vectors to base-frame vectors.
* Rotation vectors ``r = θ·v`` (radians, unit axis ``v``), ``|r| <= π``.
* Euler sequences use scipy's letters: upper case is intrinsic (``"ZYX"``:
  ``R = Rz(a)·Ry'(b)·Rx''(c)``), lower case extrinsic (``"xyz"``: first about
  fixed x, then y, then z, ``R = Rz(c)·Ry(b)·Rx(a)``). All 12 sequences.
  Angles in radians; the first and third are returned in ``[-π, π]``, the
  middle one in ``[-π/2, π/2]`` (Tait-Bryan) or ``[0, π]`` (proper Euler).

Every array function takes float arrays of shape ``(..., 4)``, ``(..., 3, 3)``
or ``(..., 3)`` and broadcasts over the leading dimensions. The ``*_scalar``
functions are plain-``math`` fast paths for one rotation in the control loop
(tuples in, tuples out); an array function given exactly one rotation uses
the same code, so both give the same numbers.

Bad input raises :class:`gimbalctl.errors.InputError` (a ``ValueError``)
naming the argument: wrong shape, NaN/inf, a zero quaternion, an unknown
sequence, or a matrix that is not a rotation (every entry of ``R·Rᵀ − I``
within 1e-6 and ``det R > 0``; ``validate=False`` skips that check where the
caller knows better). In a batch the message gives the index of the first
offender.

Bulk work runs in blocks of ``_CHUNK`` rows so that the temporaries stay in
cache: 1.3–3.4× scipy's ``as_euler`` throughput and 4–6× its
``from_matrix(R).as_euler`` on a shared 2-core machine (see
``benchmarks/bench_so3.py``, which measures both in one run).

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
    "quat_to_matrix", "matrix_to_quat", "quat_multiply", "hamilton", "quat_conjugate", "quat_normalize",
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


#: Rows processed per block by the vectorized kernels: small enough that the
#: temporaries of one block stay in the L2 cache, large enough that numpy's
#: per-call overhead is amortised.
_CHUNK = 4096
_TINY2 = 1e-24  # squared norm below which a quaternion counts as zero

_ZERO_QUAT_MSG = "zero quaternion has no rotation (expected a non-zero (w, x, y, z))"


# --------------------------------------------------------------------------- validation

def _array(x: ArrayLike, name: str, tail: tuple[int, ...]) -> Array:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected an array of numbers with shape (..., "
                         f"{', '.join(map(str, tail))}), got {type(x).__name__}") from None
    if a.ndim < len(tail) or a.shape[a.ndim - len(tail):] != tail:
        raise InputError(f"{name}: expected shape (..., {', '.join(map(str, tail))}), got {a.shape}")
    return a


def _where(a: Array, flat_index: int, tail: int) -> str:
    lead = a.shape[:a.ndim - tail]
    if not lead:
        return ""
    return f" at index {tuple(int(x) for x in np.unravel_index(flat_index, lead))}"


def _finite(a: Array, name: str) -> None:
    """Raise for the first non-finite row of ``a`` (shape (..., k))."""
    if not np.isfinite(a).all():
        bad = int(np.argmin(np.isfinite(a.reshape(-1, a.shape[-1])).all(axis=-1)))
        raise InputError(f"{name}: contains NaN or infinite values{_where(a, bad, 1)}")


def _quat(q: ArrayLike, name: str = "q") -> Array:
    a = _array(q, name, (4,))
    _finite(a, name)
    return a


def _zero_quat(a: Array, name: str) -> None:
    """Raise for the first zero quaternion in ``a`` (finite, shape (..., 4))."""
    with np.errstate(over="ignore"):
        n2 = np.einsum("...i,...i->...", a, a).reshape(-1)
    bad = np.flatnonzero(~(n2 >= _TINY2))
    if bad.size:
        raise InputError(f"{name}: {_ZERO_QUAT_MSG}{_where(a, int(bad[0]), 1)}")


class _Seq(NamedTuple):
    i: int           # first extrinsic axis (after reversing an intrinsic sequence)
    j: int
    k: int           # for proper sequences: the third, unused axis
    symmetric: bool  # proper Euler (first == last axis)
    sign: int        # parity of (i, j, k)
    intrinsic: bool
    axes: tuple[int, int, int]  # the sequence's axes in its own order


@lru_cache(maxsize=None)
def _parse_seq_cached(seq: str) -> _Seq:
    if len(seq) != 3 or not (seq.isupper() or seq.islower()) \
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


def _parse_seq(seq: str) -> _Seq:
    if not isinstance(seq, str):
        raise InputError(f"seq: expected an Euler sequence name such as 'ZYX' or 'xyz', "
                         f"got {type(seq).__name__} {seq!r}")
    return _parse_seq_cached(seq)


def check_seq(seq: str) -> str:
    """Validate an Euler sequence name; returns it. Raises ``InputError`` (a ValueError)."""
    _parse_seq(seq)
    return seq


def _rotation_error(c: Array) -> tuple[Array, Array]:
    """Per rotation: max |R·Rᵀ − I| entry and det R, from the 9 entries ``c`` (9, n) row-major."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = c
    with np.errstate(over="ignore", invalid="ignore"):  # NaN/inf fail the test below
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


def _check_rot_block(c: Array, tol: float, name: str, a: Array, offset: int) -> None:
    """Raise unless every matrix of the block ``c`` (9, n) is a rotation."""
    e, det = _rotation_error(c)
    if e.max() <= tol and det.min() > 0:  # NaN fails both
        return
    bad = offset + int(np.flatnonzero(~((e <= tol) & (det > 0)))[0])
    what = "contains NaN or infinite values" if not np.isfinite(c).all() else "not a rotation matrix"
    raise InputError(f"{name}: {what}{_where(a, bad, 2)} (expected RᵀR = I within "
                     f"{tol:g} and det R = +1)")


def is_rotation(R: ArrayLike, tol: float = ROTATION_TOL) -> NDArray[np.bool_]:
    """True where ``R`` is orthonormal (every entry of R·Rᵀ − I within ``tol``) with det R > 0."""
    a = _array(R, "R", (3, 3))
    c = a.reshape(-1, 9).T
    e, det = _rotation_error(c)
    return ((e <= tol) & (det > 0)).reshape(a.shape[:-2])


def _rot(R: ArrayLike, name: str = "R", validate: bool = True) -> Array:
    a = _array(R, name, (3, 3))
    if validate and a.ndim == 2:
        _unpack_matrix(a.tolist(), True, name)
    elif validate:
        flat = a.reshape(-1, 9)
        for s in range(0, flat.shape[0], _CHUNK):
            _check_rot_block(flat[s:s + _CHUNK].T, ROTATION_TOL, name, a, s)
    return a


# --------------------------------------------------------------------------- block kernels
#
# Each kernel works on one block of rows, given as component arrays (contiguous
# copies of the block's columns), and writes into a block of the output.

def _cols(block: Array) -> Array:
    return np.ascontiguousarray(block.T)


def _block_norm2(u: Array, name: str, a: Array, offset: int) -> tuple[Array, ...] | None:
    """Columns w, x, y, z and |q|² of a block; InputError on a zero quaternion; None when |q|²
    overflows (finite but huge entries: the caller rescales the block and starts again)."""
    w, x, y, z = _cols(u)
    with np.errstate(over="ignore"):
        n2 = w * w
        n2 += x * x
        n2 += y * y
        n2 += z * z
    if not n2.min() >= _TINY2 or not n2.max() < math.inf:
        bad = np.flatnonzero(~(n2 >= _TINY2))
        if bad.size:
            raise InputError(f"{name}: {_ZERO_QUAT_MSG}{_where(a, offset + int(bad[0]), 1)}")
        return None
    return w, x, y, z, n2


def _quat_to_matrix_block(u: Array, out: Array, name: str, a: Array, offset: int) -> None:
    cols = _block_norm2(u, name, a, offset)
    if cols is None:
        _quat_to_matrix_block(u / np.abs(u).max(axis=-1, keepdims=True), out, name, a, offset)
        return
    w, x, y, z, n2 = cols
    s = np.divide(2.0, n2, out=n2)
    xs, ys, zs = x * s, y * s, z * s
    xx, yy, zz = x * xs, y * ys, z * zs
    xy, xz, yz = x * ys, x * zs, y * zs
    wx, wy, wz = w * xs, w * ys, w * zs
    o = out.reshape(-1, 9)
    np.subtract(1.0, yy + zz, out=o[:, 0])
    np.subtract(xy, wz, out=o[:, 1])
    np.add(xz, wy, out=o[:, 2])
    np.add(xy, wz, out=o[:, 3])
    np.subtract(1.0, xx + zz, out=o[:, 4])
    np.subtract(yz, wx, out=o[:, 5])
    np.subtract(xz, wy, out=o[:, 6])
    np.add(yz, wx, out=o[:, 7])
    np.subtract(1.0, xx + yy, out=o[:, 8])


def _shepperd(c: Array) -> tuple[Array, Array, Array, Array]:
    """Unnormalised quaternion (w, x, y, z) of rotation matrices, entries ``c`` (9, n).

    Shepperd's method: of the four candidates 4·q_b·q, take the one whose
    b-th component (4·q_b²) is largest, so no small number is ever divided by.
    """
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


def _matrix_to_quat_block(m: Array, out: Array, validate: bool, name: str, a: Array,
                          offset: int) -> None:
    c = _cols(m.reshape(-1, 9))
    if validate:
        _check_rot_block(c, ROTATION_TOL, name, a, offset)
    w, x, y, z = _shepperd(c)
    n2 = w * w
    n2 += x * x
    n2 += y * y
    n2 += z * z
    f = np.sqrt(n2, out=n2)
    np.divide(1.0, f, out=f)
    np.copysign(f, w, out=f)  # w >= 0
    np.multiply(w, f, out=out[:, 0])
    np.multiply(x, f, out=out[:, 1])
    np.multiply(y, f, out=out[:, 2])
    np.multiply(z, f, out=out[:, 3])


def _wrap_inplace(x: Array) -> None:
    """Wrap angles in [-2π, 2π] into [-π, π] (in place)."""
    np.subtract(x, TWO_PI, out=x, where=x > PI)
    np.add(x, TWO_PI, out=x, where=x < -PI)


def _euler_block(w: Array, x: Array, y: Array, z: Array, p: _Seq, out: Array,
                 check_zero: str | None, a: Array | None = None, offset: int = 0) -> None:
    """Euler angles of (not necessarily unit, either sign) quaternions into ``out`` (n, 3).

    Bernardes & Viollet (2022). The angles depend only on ratios, so neither
    the scale nor the sign of the quaternion matters.
    """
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
    if tot.min() >= _TINY2 and tot.max() < math.inf:
        np.sqrt(hab, out=hab)
        np.sqrt(hcd, out=hcd)
    else:
        hab = np.hypot(qa, qb)
        hcd = np.hypot(qc, qd)
        if check_zero is not None:
            tot = hab + hcd
            if not tot.min() >= 1e-12:
                assert a is not None
                bad = offset + int(np.flatnonzero(~(tot >= 1e-12))[0])
                raise InputError(f"{check_zero}: {_ZERO_QUAT_MSG}{_where(a, bad, 1)}")
    mid = np.arctan2(hcd, hab, out=hab)
    mid *= 2.0
    if not p.symmetric:
        mid -= 0.5 * PI
    out[:, 1] = mid
    hs = np.arctan2(qb, qa)
    hd = np.arctan2(qd, qc, out=hcd)
    first = hs - hd
    third = np.add(hs, hd, out=hs)
    if not p.symmetric and p.sign < 0:
        np.negative(third, out=third)
    if p.intrinsic:
        first, third = third, first
    _wrap_inplace(first)
    _wrap_inplace(third)
    out[:, 0] = first
    out[:, 2] = third


# --------------------------------------------------------------------------- quaternions

def quat_normalize(q: ArrayLike) -> Array:
    """Unit quaternion(s) ``q/|q|``. A zero or non-finite quaternion is refused."""
    a = _quat(q)
    with np.errstate(over="ignore"):
        n = np.sqrt(np.einsum("...i,...i->...", a, a))
    if not n.min(initial=math.inf) >= 1e-12:
        _zero_quat(a, "q")
    if not n.max(initial=0.0) < math.inf:  # finite entries, overflowing norm
        a = a / np.abs(a).max(axis=-1, keepdims=True)
        n = np.sqrt(np.einsum("...i,...i->...", a, a))
    return a / n[..., None]


def quat_conjugate(q: ArrayLike) -> Array:
    """Conjugate ``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion."""
    a = _quat(q)
    return a * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``, as for matrices)."""
    p, q = _quat(a, "a"), _quat(b, "b")
    if p.ndim == 1 and q.ndim == 1:
        return np.array(quat_multiply_scalar(p.tolist(), q.tolist()))
    return hamilton(p, q)


def hamilton(p: Array, q: Array) -> Array:
    """Hamilton product of float arrays (..., 4) without any checks: for callers whose
    quaternions are already validated (interpolation kernels)."""
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    out[..., 0] = pw * qw - px * qx - py * qy - pz * qz
    out[..., 1] = pw * qx + px * qw + py * qz - pz * qy
    out[..., 2] = pw * qy - px * qz + py * qw + pz * qx
    out[..., 3] = pw * qz + px * qy - py * qx + pz * qw
    return out


def quat_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (normalised first)."""
    a = _array(q, "q", (4,))
    if a.ndim == 1:  # one rotation: the scalar path checks it, with the same messages
        return np.array(quat_to_matrix_scalar(a.tolist()))
    _finite(a, "q")
    flat = a.reshape(-1, 4)
    out = np.empty((flat.shape[0], 3, 3))
    for s in range(0, flat.shape[0], _CHUNK):
        _quat_to_matrix_block(flat[s:s + _CHUNK], out[s:s + _CHUNK], "q", a, s)
    return out.reshape(a.shape[:-1] + (3, 3))


def matrix_to_quat(R: ArrayLike, validate: bool = True) -> Array:
    """Unit quaternions ``(..., 4)`` with ``w >= 0`` of rotation matrices.

    Shepperd's method (no division by a small number). ``validate`` refuses
    anything that is not a rotation within 1e-6 (see :func:`is_rotation`).
    """
    a = _array(R, "R", (3, 3))
    if a.ndim == 2:
        return np.array(matrix_to_quat_scalar(a.tolist(), validate))
    flat = a.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for s in range(0, flat.shape[0], _CHUNK):
        _matrix_to_quat_block(flat[s:s + _CHUNK], out[s:s + _CHUNK], validate, "R", a, s)
    return out.reshape(a.shape[:-2] + (4,))


# --------------------------------------------------------------------------- rotation vectors

def _rotvec_block(v: Array, out: Array) -> None:
    """Unit quaternions (w >= 0) of a block of rotation vectors ``v`` (n, 3) into ``out`` (n, 4)."""
    x, y, z = _cols(v)
    th = x * x
    th += y * y
    th += z * z
    np.sqrt(th, out=th)
    h = 0.5 * th
    w = np.cos(h)
    k = np.sin(h, out=h)
    small = th < 1e-3
    if small.any():
        # sin(θ/2)/θ by its Taylor series near 0 (error < 1e-19 for θ < 1e-3)
        t2 = th * th
        series = 0.5 - t2 / 48.0 + t2 * t2 / 3840.0
        np.divide(k, np.where(small, 1.0, th), out=k)
        k = np.where(small, series, k)
    else:
        np.divide(k, th, out=k)
    # cos(θ/2) < 0 beyond π (and by rounding at |r| = π): take -q, the same rotation
    neg = w < 0
    if neg.any():
        np.negative(k, out=k, where=neg)
        np.abs(w, out=w)
    out[:, 0] = w
    np.multiply(x, k, out=out[:, 1])
    np.multiply(y, k, out=out[:, 2])
    np.multiply(z, k, out=out[:, 3])


def rotvec_to_quat(r: ArrayLike) -> Array:
    """Unit quaternions with w >= 0 of rotation vectors (exp map), exact near θ = 0.

    ``θ = |r|`` (rad) may exceed π: the result is the same rotation, sign-flipped to w >= 0.
    """
    v = _array(r, "r", (3,))
    _finite(v, "r")
    if v.ndim == 1:
        return np.array(_rotvec_to_quat_scalar(*v.tolist()))
    flat = v.reshape(-1, 3)
    out = np.empty((flat.shape[0], 4))
    for s in range(0, flat.shape[0], _CHUNK):
        _rotvec_block(flat[s:s + _CHUNK], out[s:s + _CHUNK])
    return out.reshape(v.shape[:-1] + (4,))


def _rotvec_to_quat_scalar(x: float, y: float, z: float) -> Quat:
    th = _sqrt(x * x + y * y + z * z)
    if th < 1e-3:
        t2 = th * th
        k = 0.5 - t2 / 48.0 + t2 * t2 / 3840.0
    else:
        k = math.sin(0.5 * th) / th
    w = math.cos(0.5 * th)
    if w < 0:
        w, k = -w, -k
    return (w, x * k, y * k, z * k)


def _log_block(u: Array, out: Array, name: str, a: Array, offset: int) -> None:
    """Rotation vectors of a block of quaternions ``u`` (n, 4) into ``out`` (n, 3)."""
    cols = _block_norm2(u, name, a, offset)
    if cols is None:
        _log_block(u / np.abs(u).max(axis=-1, keepdims=True), out, name, a, offset)
        return
    w, x, y, z, n2 = cols
    f = np.sqrt(n2, out=n2)
    np.divide(1.0, f, out=f)
    np.copysign(f, w, out=f)  # to w >= 0
    w *= f
    x *= f
    y *= f
    z *= f
    sn = x * x
    sn += y * y
    sn += z * z
    np.sqrt(sn, out=sn)
    # k = θ/s = 2·atan2(s, w)/s; near s = 0: (2/w)(1 − t²/3 + t⁴/5 − t⁶/7), t = s/w
    small = sn < 1e-3
    k = np.arctan2(sn, w)
    k *= 2.0
    if small.any():
        np.divide(k, np.where(small, 1.0, sn), out=k)
        wi = np.where(small, w, 1.0)
        t2 = sn / wi
        t2 *= t2
        series = (2.0 / wi) * (1.0 - t2 / 3.0 + t2 * t2 / 5.0 - t2 * t2 * t2 / 7.0)
        k = np.where(small, series, k)
    else:
        np.divide(k, sn, out=k)
    np.multiply(x, k, out=out[:, 0])
    np.multiply(y, k, out=out[:, 1])
    np.multiply(z, k, out=out[:, 2])


def quat_to_rotvec(q: ArrayLike) -> Array:
    """Rotation vectors (rad; log map), ``|r| <= π``; exact near θ = 0 and at θ = π."""
    a = _array(q, "q", (4,))
    if a.ndim == 1:  # one rotation: the scalar path checks it, with the same messages
        return np.array(_quat_to_rotvec_scalar(a.tolist()))
    _finite(a, "q")
    flat = a.reshape(-1, 4)
    out = np.empty((flat.shape[0], 3))
    for s in range(0, flat.shape[0], _CHUNK):
        _log_block(flat[s:s + _CHUNK], out[s:s + _CHUNK], "q", a, s)
    return out.reshape(a.shape[:-1] + (3,))


def _quat_to_rotvec_scalar(q: list[float]) -> tuple[float, float, float]:
    w, x, y, z, n = _unpack_quat(q)
    f = 1.0 / _sqrt(n)
    if w < 0:
        f = -f
    w, x, y, z = w * f, x * f, y * f, z * f
    s = _sqrt(x * x + y * y + z * z)
    if s < 1e-3:
        t2 = (s / w) ** 2
        k = (2.0 / w) * (1.0 - t2 / 3.0 + t2 * t2 / 5.0 - t2 * t2 * t2 / 7.0)
    else:
        k = 2.0 * _atan2(s, w) / s
    return (x * k, y * k, z * k)


def rotvec_to_matrix(r: ArrayLike) -> Array:
    """Rotation matrices of rotation vectors ``(..., 3)`` (rad; exp map)."""
    v = _array(r, "r", (3,))
    _finite(v, "r")
    if v.ndim == 1:
        return np.array(quat_to_matrix_scalar(_rotvec_to_quat_scalar(*v.tolist())))
    flat = v.reshape(-1, 3)
    out = np.empty((flat.shape[0], 3, 3))
    q = np.empty((min(_CHUNK, flat.shape[0]), 4))
    for s in range(0, flat.shape[0], _CHUNK):
        blk = flat[s:s + _CHUNK]
        qb = q[:blk.shape[0]]
        _rotvec_block(blk, qb)
        _quat_to_matrix_block(qb, out[s:s + _CHUNK], "r", v, s)
    return out.reshape(v.shape[:-1] + (3, 3))


def matrix_to_rotvec(R: ArrayLike, validate: bool = True) -> Array:
    """Rotation vectors (rad) of rotation matrices (log map), ``|r| <= π``."""
    return quat_to_rotvec(matrix_to_quat(R, validate=validate))


# --------------------------------------------------------------------------- Euler angles

def axis_rotation(axis: int, angle: ArrayLike) -> Array:
    """Rotation matrices about coordinate axis 0 (x), 1 (y) or 2 (z) by ``angle`` (rad)."""
    if axis not in (0, 1, 2):
        raise InputError(f"axis: expected 0 (x), 1 (y) or 2 (z), got {axis!r}")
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


def _angles(angles: ArrayLike) -> Array:
    a = _array(angles, "angles", (3,))
    _finite(a, "angles")
    return a


def euler_to_quat(angles: ArrayLike, seq: str) -> Array:
    """Unit quaternions (w >= 0) of Euler angles ``(..., 3)`` (rad) in sequence ``seq``."""
    p = _parse_seq(seq)
    a = _angles(angles)
    if a.ndim == 1:
        return np.array(euler_to_quat_scalar(a.tolist(), seq))
    half = 0.5 * a
    c, s = np.cos(half), np.sin(half)
    # intrinsic: q = q(ax0, a0) ⊗ q(ax1, a1) ⊗ q(ax2, a2); extrinsic: the reverse product
    n0, n1, n2 = (0, 1, 2) if p.intrinsic else (2, 1, 0)
    ax0, ax1, ax2 = p.axes[n0], p.axes[n1], p.axes[n2]
    # first two factors: e0 ⊗ e1 with e = (c, s·unit axis)
    c0, s0, c1, s1 = c[..., n0], s[..., n0], c[..., n1], s[..., n1]
    q = np.zeros(a.shape[:-1] + (4,))
    q[..., 0] = c0 * c1
    q[..., 1 + ax0] = s0 * c1
    q[..., 1 + ax1] = c0 * s1
    # cross term s0·s1·(ax0 × ax1): ax0 ≠ ax1, so it lies along the third axis
    ax3 = 3 - ax0 - ax1
    parity = 1.0 if (ax1 - ax0) % 3 == 1 else -1.0
    q[..., 1 + ax3] = parity * s0 * s1
    # times e2 = (c2, s2·unit ax2): q ⊗ e2 = (c2·w − s2·v[ax2], c2·v + s2·w·e_ax2 + s2·(v × e_ax2))
    c2, s2 = c[..., n2], s[..., n2]
    w, v = q[..., 0], q[..., 1:]
    out = np.empty_like(q)
    out[..., 0] = c2 * w - s2 * v[..., ax2]
    out[..., 1:] = c2[..., None] * v
    out[..., 1 + ax2] += s2 * w
    b1, b2 = (ax2 + 1) % 3, (ax2 + 2) % 3
    # v × e_ax2: component b1 gets +v[b2], component b2 gets −v[b1]
    out[..., 1 + b1] += s2 * v[..., b2]
    out[..., 1 + b2] -= s2 * v[..., b1]
    out *= np.where(out[..., 0] < 0, -1.0, 1.0)[..., None]
    return out


def euler_to_matrix(angles: ArrayLike, seq: str) -> Array:
    """Rotation matrices of Euler angles ``(..., 3)`` (rad) in sequence ``seq``.

    Intrinsic ``"ABC"``: ``R = R_A(a0)·R_B(a1)·R_C(a2)``; extrinsic ``"abc"``:
    ``R = R_c(a2)·R_b(a1)·R_a(a0)``. Computed through the quaternion.
    """
    q = euler_to_quat(angles, seq)
    if q.ndim == 1:
        return np.array(quat_to_matrix_scalar(q.tolist()))
    return quat_to_matrix(q)


def quat_to_euler(q: ArrayLike, seq: str) -> Array:
    """Euler angles ``(..., 3)`` (rad) of quaternions in sequence ``seq``; never NaN.

    First and third angle in [-π, π]; the middle one in [-π/2, π/2]
    (Tait-Bryan) or [0, π] (proper Euler). At gimbal lock only the sum (or
    difference) of the outer angles is determined; the returned split is one
    valid solution whose round trip is exact. Choosing the split from a
    previous joint state is the kinematics' job.
    """
    p = _parse_seq(seq)
    a = _array(q, "q", (4,))
    if a.ndim == 1:  # one rotation: the scalar path checks it, with the same messages
        return np.array(quat_to_euler_scalar(a.tolist(), seq))
    _finite(a, "q")
    flat = a.reshape(-1, 4)
    out = np.empty((flat.shape[0], 3))
    for s in range(0, flat.shape[0], _CHUNK):
        w, x, y, z = _cols(flat[s:s + _CHUNK])
        _euler_block(w, x, y, z, p, out[s:s + _CHUNK], "q", a, s)
    return out.reshape(a.shape[:-1] + (3,))


def matrix_to_euler(R: ArrayLike, seq: str, validate: bool = True) -> Array:
    """Euler angles ``(..., 3)`` (rad) of rotation matrices in sequence ``seq``; never NaN.

    Same ranges and lock handling as :func:`quat_to_euler`.
    """
    p = _parse_seq(seq)
    a = _array(R, "R", (3, 3))
    if a.ndim == 2:
        return np.array(matrix_to_euler_scalar(a.tolist(), seq, validate=validate))
    flat = a.reshape(-1, 9)
    out = np.empty((flat.shape[0], 3))
    for s in range(0, flat.shape[0], _CHUNK):
        c = _cols(flat[s:s + _CHUNK])
        if validate:
            _check_rot_block(c, ROTATION_TOL, "R", a, s)
        w, x, y, z = _shepperd(c)
        _euler_block(w, x, y, z, p, out[s:s + _CHUNK], None)
    return out.reshape(a.shape[:-2] + (3,))


# --------------------------------------------------------------------------- group operations

def compose(Ra: ArrayLike, Rb: ArrayLike, validate: bool = True) -> Array:
    """``Ra · Rb``: apply ``Rb`` first, then ``Ra``."""
    return _rot(Ra, "Ra", validate) @ _rot(Rb, "Rb", validate)


def inverse(R: ArrayLike, validate: bool = True) -> Array:
    """``Rᵀ``, the inverse rotation."""
    return np.swapaxes(_rot(R, "R", validate), -1, -2).copy()


def apply(R: ArrayLike, v: ArrayLike, validate: bool = True) -> Array:
    """``R · v`` for vectors ``(..., 3)``: payload-frame vectors to base frame."""
    m = _rot(R, "R", validate)
    x = _array(v, "v", (3,))
    _finite(x, "v")
    return np.matmul(m, x[..., None])[..., 0]


def geodesic_distance(Ra: ArrayLike, Rb: ArrayLike, validate: bool = True) -> Array:
    """Angle (rad, in [0, π]) of ``Raᵀ·Rb``; accurate for tiny angles and near π.

    Uses ``atan2(|axial(M − Mᵀ)|/2, (tr M − 1)/2)`` = ``atan2(sin θ, cos θ)``
    rather than ``acos`` of the trace, which loses half the digits near 0 and
    near π: both parts carry ~1e-16 absolute error, so θ does too.
    """
    a = _rot(Ra, "Ra", validate)
    b = _rot(Rb, "Rb", validate)
    if a.ndim == 2 and b.ndim == 2:
        return np.float64(_geodesic_scalar(a.tolist(), b.tolist()))
    M = np.matmul(np.swapaxes(a, -1, -2), b)
    sx = M[..., 2, 1] - M[..., 1, 2]
    sy = M[..., 0, 2] - M[..., 2, 0]
    sz = M[..., 1, 0] - M[..., 0, 1]
    s = 0.5 * np.sqrt(sx * sx + sy * sy + sz * sz)
    c = 0.5 * (M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2] - 1.0)
    return np.arctan2(s, c)


def _geodesic_scalar(A: list[list[float]], B: list[list[float]]) -> float:
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    # M = Aᵀ·B, only the entries needed
    m00 = a00 * b00 + a10 * b10 + a20 * b20
    m11 = a01 * b01 + a11 * b11 + a21 * b21
    m22 = a02 * b02 + a12 * b12 + a22 * b22
    m01 = a00 * b01 + a10 * b11 + a20 * b21
    m10 = a01 * b00 + a11 * b10 + a21 * b20
    m02 = a00 * b02 + a10 * b12 + a20 * b22
    m20 = a02 * b00 + a12 * b10 + a22 * b20
    m12 = a01 * b02 + a11 * b12 + a21 * b22
    m21 = a02 * b01 + a12 * b11 + a22 * b21
    c = 0.5 * (m00 + m11 + m22 - 1.0)
    sx, sy, sz = m21 - m12, m02 - m20, m10 - m01
    return _atan2(0.5 * _sqrt(sx * sx + sy * sy + sz * sz), c)


def quat_distance(qa: ArrayLike, qb: ArrayLike) -> Array:
    """Angle (rad, in [0, π]) between the rotations of two quaternions; sign-agnostic."""
    a, b = quat_normalize(qa), quat_normalize(qb)
    d = quat_multiply(quat_conjugate(a), b)
    return 2.0 * np.arctan2(np.sqrt(np.einsum("...i,...i->...", d[..., 1:], d[..., 1:])),
                            np.abs(d[..., 0]))


# --------------------------------------------------------------------------- scalar fast path
#
# One rotation at a time with plain floats: tuples in, tuples out. Same
# conventions, checks and formulas as the array functions.

_atan2, _hypot, _sqrt, _isfinite = math.atan2, math.hypot, math.sqrt, math.isfinite
_INF = math.inf

Quat = tuple[float, float, float, float]
Matrix = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def quat_multiply_scalar(a: Quat, b: Quat) -> Quat:
    """Hamilton product of two (w, x, y, z) tuples (``b`` applied first)."""
    pw, px, py, pz = a
    qw, qx, qy, qz = b
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


def _unpack_quat(q: object, name: str = "q") -> tuple[float, float, float, float, float]:
    """(w, x, y, z, |q|²) of one quaternion, refusing a zero, non-finite or malformed one."""
    try:
        w, x, y, z = map(float, q)  # type: ignore[call-overload]
        n = w * w + x * x + y * y + z * z
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected one quaternion (w, x, y, z) of 4 numbers, "
                         f"got {q!r}") from None
    if not _TINY2 <= n < _INF:
        if not (_isfinite(w) and _isfinite(x) and _isfinite(y) and _isfinite(z)):
            raise InputError(f"{name}: contains NaN or infinite values: {q!r}")
        if n < _TINY2:
            raise InputError(f"{name}: {_ZERO_QUAT_MSG}")
        # finite, but |q|² overflows: rescale
        m = max(abs(w), abs(x), abs(y), abs(z))
        w, x, y, z = w / m, x / m, y / m, z / m
        n = w * w + x * x + y * y + z * z
    return w, x, y, z, n


def quat_to_matrix_scalar(q: Quat) -> Matrix:
    """Row-major 3×3 tuple of one quaternion (normalised first)."""
    try:
        w, x, y, z = q  # type: ignore[misc]
        n = w * w + x * x + y * y + z * z
    except (TypeError, ValueError):
        n = math.nan
    if not _TINY2 <= n < _INF:
        w, x, y, z, n = _unpack_quat(q)  # raises, or rescales a huge quaternion
    s = 2.0 / n
    xs, ys, zs = x * s, y * s, z * s
    xx, yy, zz = x * xs, y * ys, z * zs
    xy, xz, yz = x * ys, x * zs, y * zs
    wx, wy, wz = w * xs, w * ys, w * zs
    return ((1.0 - (yy + zz), xy - wz, xz + wy),
            (xy + wz, 1.0 - (xx + zz), yz - wx),
            (xz - wy, yz + wx, 1.0 - (xx + yy)))


def _unpack_matrix(R: object, validate: bool, name: str = "R") -> tuple[float, ...]:
    if isinstance(R, np.ndarray):
        R = R.tolist()
    try:
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R  # type: ignore[misc]
        if validate:
            tol = ROTATION_TOL
            ok = (abs(r00 * r00 + r01 * r01 + r02 * r02 - 1.0) <= tol
                  and abs(r10 * r10 + r11 * r11 + r12 * r12 - 1.0) <= tol
                  and abs(r20 * r20 + r21 * r21 + r22 * r22 - 1.0) <= tol
                  and abs(r00 * r10 + r01 * r11 + r02 * r12) <= tol
                  and abs(r00 * r20 + r01 * r21 + r02 * r22) <= tol
                  and abs(r10 * r20 + r11 * r21 + r12 * r22) <= tol
                  and r20 * (r01 * r12 - r02 * r11) + r21 * (r02 * r10 - r00 * r12)
                  + r22 * (r00 * r11 - r01 * r10) > 0)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected one 3×3 rotation matrix (3 rows of 3 numbers), "
                         f"got {R!r}") from None
    if validate and not ok:
        what = ("contains NaN or infinite values"
                if not all(_isfinite(v) for v in (r00, r01, r02, r10, r11, r12, r20, r21, r22))
                else "not a rotation matrix")
        raise InputError(f"{name}: {what} (expected RᵀR = I within {ROTATION_TOL:g} and "
                         f"det R = +1), got {R!r}")
    return r00, r01, r02, r10, r11, r12, r20, r21, r22


def _shepperd_scalar(r00: float, r01: float, r02: float, r10: float, r11: float, r12: float,
                     r20: float, r21: float, r22: float) -> Quat:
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


def matrix_to_quat_scalar(R: Matrix | Array, validate: bool = True) -> Quat:
    """Unit quaternion (w >= 0) of one rotation matrix (rows); refuses non-rotations."""
    w, x, y, z = _shepperd_scalar(*_unpack_matrix(R, validate))
    f = 1.0 / _sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        f = -f
    return (w * f, x * f, y * f, z * f)


def _seq_scalar(seq: str) -> _Seq:
    try:
        return _SEQ_TABLE[seq]
    except (KeyError, TypeError):
        return _parse_seq(seq)  # raises for anything not in the table


def quat_to_euler_scalar(q: Quat | Array, seq: str) -> tuple[float, float, float]:
    """Euler angles (rad) of one quaternion; the same numbers as :func:`quat_to_euler`."""
    p = _seq_scalar(seq)
    if type(q) is not tuple:
        q = q.tolist() if isinstance(q, np.ndarray) else q
    try:
        w, x, y, z = q  # type: ignore[misc]
        n = w * w + x * x + y * y + z * z
    except (TypeError, ValueError):
        n = math.nan
    if not _TINY2 <= n < _INF:
        w, x, y, z, n = _unpack_quat(q)  # raises, or rescales a huge quaternion
    # Bernardes & Viollet, written out inline: this is the control loop's hot path
    if p.i == 0:
        qi = x
        qj, qk = (y, z) if p.j == 1 else (z, y)
    elif p.i == 1:
        qi = y
        qj, qk = (x, z) if p.j == 0 else (z, x)
    else:
        qi = z
        qj, qk = (x, y) if p.j == 0 else (y, x)
    if p.sign < 0:
        qk = -qk
    if p.symmetric:
        a, b, c, d = w, qi, qj, qk
        mid = 2.0 * _atan2(_hypot(c, d), _hypot(a, b))
        hs = _atan2(b, a)
        hd = _atan2(d, c)
        first, third = hs - hd, hs + hd
    else:
        a, b, c, d = w - qj, qi + qk, qj + w, qk - qi
        mid = 2.0 * _atan2(_hypot(c, d), _hypot(a, b)) - 0.5 * PI
        hs = _atan2(b, a)
        hd = _atan2(d, c)
        first, third = hs - hd, hs + hd
        if p.sign < 0:
            third = -third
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


def matrix_to_euler_scalar(R: Matrix | Array, seq: str, validate: bool = True) -> tuple[float, float, float]:
    """Euler angles (rad) of one rotation matrix (rows); refuses non-rotations."""
    # Shepperd's unnormalised quaternion: the Euler formulas only use ratios
    return quat_to_euler_scalar(_shepperd_scalar(*_unpack_matrix(R, validate)), seq)


class _EulerQuatPlan(NamedTuple):
    n0: int    # index of the angle of the first factor of the quaternion product
    n1: int
    n2: int
    ax0: int   # its axis
    ax1: int
    ax2: int
    ax3: int   # the axis of ax0 × ax1
    parity: float
    b1: int    # the other two axes of ax2, cyclic
    b2: int


@lru_cache(maxsize=None)
def _euler_quat_plan(seq: str) -> _EulerQuatPlan:
    p = _parse_seq(seq)
    n0, n1, n2 = (0, 1, 2) if p.intrinsic else (2, 1, 0)
    ax0, ax1, ax2 = p.axes[n0], p.axes[n1], p.axes[n2]
    return _EulerQuatPlan(n0, n1, n2, ax0, ax1, ax2, 3 - ax0 - ax1,
                          1.0 if (ax1 - ax0) % 3 == 1 else -1.0, (ax2 + 1) % 3, (ax2 + 2) % 3)


def euler_to_quat_scalar(angles: tuple[float, float, float], seq: str) -> Quat:
    """Unit quaternion (w >= 0) of Euler angles (rad) in sequence ``seq``.

    Intrinsic ``ABC``: ``q = q_A(a0) ⊗ q_B(a1) ⊗ q_C(a2)``; extrinsic: the reverse product.
    """
    _seq_scalar(seq)
    pl = _euler_quat_plan(seq)
    try:
        a = (float(angles[0]), float(angles[1]), float(angles[2]))  # type: ignore[index]
        if len(angles) != 3:  # type: ignore[arg-type]
            raise ValueError
    except (TypeError, ValueError, IndexError):
        raise InputError(f"angles: expected 3 Euler angles (rad), got {angles!r}") from None
    if not (_isfinite(a[0]) and _isfinite(a[1]) and _isfinite(a[2])):
        raise InputError(f"angles: contains NaN or infinite values: {angles!r}")
    h0, h1, h2 = 0.5 * a[pl.n0], 0.5 * a[pl.n1], 0.5 * a[pl.n2]
    c0, s0, c1, s1 = math.cos(h0), math.sin(h0), math.cos(h1), math.sin(h1)
    c2, s2 = math.cos(h2), math.sin(h2)
    v = [0.0, 0.0, 0.0]
    w = c0 * c1
    v[pl.ax0] = s0 * c1
    v[pl.ax1] = c0 * s1
    v[pl.ax3] = pl.parity * s0 * s1
    # ⊗ (c2, s2·e_ax2)
    o = [c2 * v[0], c2 * v[1], c2 * v[2]]
    o[pl.ax2] += s2 * w
    o[pl.b1] += s2 * v[pl.b2]
    o[pl.b2] -= s2 * v[pl.b1]
    w2 = c2 * w - s2 * v[pl.ax2]
    if w2 < 0:
        return (-w2, -o[0], -o[1], -o[2])
    return (w2, o[0], o[1], o[2])


#: Parsed form of every valid sequence name, for the scalar fast path.
_SEQ_TABLE: dict[str, _Seq] = {s: _parse_seq(s) for s in SEQUENCES}
