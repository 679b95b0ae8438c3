"""The array functions of :mod:`gimbalctl.so3` (see there for the conventions).

Each takes float arrays ``(..., 4)``, ``(..., 3, 3)`` or ``(..., 3)`` and broadcasts over the
leading dimensions; exactly one rotation takes the plain-float path of
:mod:`gimbalctl.so3.scalar`, so both give the same numbers. Bulk work runs in blocks of
``_CHUNK`` rows through the block kernels of ``_kernels``, so that the temporaries stay in
cache.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from . import _kernels as K
from . import scalar as S
from ._checks import (ROTATION_TOL, array, block_norm2, finite, parse_seq, quat, rotation_block,
                      unpack_matrix, zero_in_block, zero_quat)

Array = NDArray[np.float64]

#: Rows processed per block by the vectorized kernels: small enough that the
#: temporaries of one block stay in the L2 cache, large enough that numpy's
#: per-call overhead is amortised.
_CHUNK = 4096


def _cols(block: Array) -> Array:
    return np.ascontiguousarray(block.T)


def _rot(R: ArrayLike, name: str = "R", validate: bool = True) -> Array:
    a = array(R, name, (3, 3))
    if validate and a.ndim == 2:
        unpack_matrix(a.tolist(), True, name)
    elif validate:
        flat = a.reshape(-1, 9)
        for s in range(0, flat.shape[0], _CHUNK):
            rotation_block(_cols(flat[s:s + _CHUNK]), name, a, s)
    return a


def is_rotation(R: ArrayLike, tol: float = ROTATION_TOL) -> NDArray[np.bool_]:
    """True where ``R`` is orthonormal (every entry of R·Rᵀ − I within ``tol``) with det R > 0."""
    a = array(R, "R", (3, 3))
    e, det = K.rotation_error_block(a.reshape(-1, 9).T)
    return ((e <= tol) & (det > 0)).reshape(a.shape[:-2])


def check_seq(seq: str) -> str:
    """Validate an Euler sequence name; returns it. Raises ``InputError`` (a ValueError)."""
    parse_seq(seq)
    return seq


# --------------------------------------------------------------------------- quaternions

def quat_normalize(q: ArrayLike) -> Array:
    """Unit quaternion(s) ``q/|q|``. A zero or non-finite quaternion is refused."""
    a = quat(q)
    with np.errstate(over="ignore"):
        n = np.sqrt(np.einsum("...i,...i->...", a, a))
    if not n.min(initial=math.inf) >= 1e-12:
        zero_quat(a, "q")
    if not n.max(initial=0.0) < math.inf:  # finite entries, overflowing norm
        a = a / np.abs(a).max(axis=-1, keepdims=True)
        n = np.sqrt(np.einsum("...i,...i->...", a, a))
    return a / n[..., None]


def quat_conjugate(q: ArrayLike) -> Array:
    """Conjugate ``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion."""
    return K.conj_rows(quat(q))


def quat_multiply(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``, as for matrices)."""
    p, q = quat(a, "a"), quat(b, "b")
    if p.ndim == 1 and q.ndim == 1:
        return np.array(K.hamilton(p.tolist(), q.tolist()))
    return K.hamilton_rows(p, q)


def _quat_to_matrix_block(u: Array, out: Array, name: str, a: Array, offset: int) -> None:
    cols = block_norm2(u, name, a, offset)
    if cols is None:
        _quat_to_matrix_block(u / np.abs(u).max(axis=-1, keepdims=True), out, name, a, offset)
        return
    K.quat_to_matrix_block(*cols, out.reshape(-1, 9))


def quat_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (normalised first)."""
    a = array(q, "q", (4,))
    if a.ndim == 1:  # one rotation: the scalar path checks it, with the same messages
        return np.array(S.quat_to_matrix(a.tolist()))  # type: ignore[arg-type]
    finite(a, "q")
    flat = a.reshape(-1, 4)
    out = np.empty((flat.shape[0], 3, 3))
    for s in range(0, flat.shape[0], _CHUNK):
        _quat_to_matrix_block(flat[s:s + _CHUNK], out[s:s + _CHUNK], "q", a, s)
    return out.reshape(a.shape[:-1] + (3, 3))


def _matrix_to_quat_block(m: Array, out: Array, validate: bool, name: str, a: Array,
                          offset: int) -> None:
    c = _cols(m.reshape(-1, 9))
    if validate:
        rotation_block(c, name, a, offset)
    w, x, y, z = K.shepperd_block(c)
    f = K.unit_factor_block(w, K.sumsq_block(w, x, y, z))  # to w >= 0
    np.multiply(w, f, out=out[:, 0])
    np.multiply(x, f, out=out[:, 1])
    np.multiply(y, f, out=out[:, 2])
    np.multiply(z, f, out=out[:, 3])


def matrix_to_quat(R: ArrayLike, validate: bool = True) -> Array:
    """Unit quaternions ``(..., 4)`` with ``w >= 0`` of rotation matrices.

    Shepperd's method (no division by a small number). ``validate`` refuses
    anything that is not a rotation within 1e-6 (see :func:`is_rotation`).
    """
    a = array(R, "R", (3, 3))
    if a.ndim == 2:
        return np.array(S.matrix_to_quat(a.tolist(), validate))  # type: ignore[arg-type]
    flat = a.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for s in range(0, flat.shape[0], _CHUNK):
        _matrix_to_quat_block(flat[s:s + _CHUNK], out[s:s + _CHUNK], validate, "R", a, s)
    return out.reshape(a.shape[:-2] + (4,))


# --------------------------------------------------------------------------- rotation vectors

def _rotvec_block(v: Array, out: Array) -> None:
    """Unit quaternions (w >= 0) of a block of rotation vectors ``v`` (n, 3) into ``out`` (n, 4)."""
    x, y, z = _cols(v)
    w, k = K.exp_coeffs_block(K.sumsq_block(x, y, z))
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
    v = array(r, "r", (3,))
    finite(v, "r")
    if v.ndim == 1:
        return np.array(S._rotvec_to_quat(*v.tolist()))
    flat = v.reshape(-1, 3)
    out = np.empty((flat.shape[0], 4))
    for s in range(0, flat.shape[0], _CHUNK):
        _rotvec_block(flat[s:s + _CHUNK], out[s:s + _CHUNK])
    return out.reshape(v.shape[:-1] + (4,))


def _log_block(u: Array, out: Array, name: str, a: Array, offset: int) -> None:
    """Rotation vectors of a block of quaternions ``u`` (n, 4) into ``out`` (n, 3)."""
    cols = block_norm2(u, name, a, offset)
    if cols is None:
        _log_block(u / np.abs(u).max(axis=-1, keepdims=True), out, name, a, offset)
        return
    w, x, y, z, n2 = cols
    f = K.unit_factor_block(w, n2)  # to w >= 0
    w *= f
    x *= f
    y *= f
    z *= f
    sn = K.sumsq_block(x, y, z)
    k = K.log_coeff_block(w, np.sqrt(sn, out=sn))
    np.multiply(x, k, out=out[:, 0])
    np.multiply(y, k, out=out[:, 1])
    np.multiply(z, k, out=out[:, 2])


def quat_to_rotvec(q: ArrayLike) -> Array:
    """Rotation vectors (rad; log map), ``|r| <= π``; exact near θ = 0 and at θ = π."""
    a = array(q, "q", (4,))
    if a.ndim == 1:  # one rotation: the scalar path checks it, with the same messages
        return np.array(S._quat_to_rotvec(a.tolist()))
    finite(a, "q")
    flat = a.reshape(-1, 4)
    out = np.empty((flat.shape[0], 3))
    for s in range(0, flat.shape[0], _CHUNK):
        _log_block(flat[s:s + _CHUNK], out[s:s + _CHUNK], "q", a, s)
    return out.reshape(a.shape[:-1] + (3,))


def rotvec_to_matrix(r: ArrayLike) -> Array:
    """Rotation matrices of rotation vectors ``(..., 3)`` (rad; exp map)."""
    v = array(r, "r", (3,))
    finite(v, "r")
    if v.ndim == 1:
        return np.array(S.quat_to_matrix(S._rotvec_to_quat(*v.tolist())))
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


def euler_to_quat(angles: ArrayLike, seq: str) -> Array:
    """Unit quaternions (w >= 0) of Euler angles ``(..., 3)`` (rad) in sequence ``seq``.

    Intrinsic ``"ABC"``: ``q = q_A(a0) ⊗ q_B(a1) ⊗ q_C(a2)``; extrinsic: the reverse product.
    """
    p = parse_seq(seq)
    a = array(angles, "angles", (3,))
    finite(a, "angles")
    if a.ndim == 1:
        return np.array(K.euler_to_quat(*a.tolist(), p))
    return K.euler_to_quat_block(a, p)


def euler_to_matrix(angles: ArrayLike, seq: str) -> Array:
    """Rotation matrices of Euler angles ``(..., 3)`` (rad) in sequence ``seq``.

    Intrinsic ``"ABC"``: ``R = R_A(a0)·R_B(a1)·R_C(a2)``; extrinsic ``"abc"``:
    ``R = R_c(a2)·R_b(a1)·R_a(a0)``. Computed through the quaternion.
    """
    q = euler_to_quat(angles, seq)
    if q.ndim == 1:
        return np.array(S.quat_to_matrix(q.tolist()))  # type: ignore[arg-type]
    return quat_to_matrix(q)


def _euler_block(w: Array, x: Array, y: Array, z: Array, p: K.SeqPlan, out: Array,
                 name: str | None, a: Array | None = None, offset: int = 0) -> None:
    """Euler angles of a block of (any scale, either sign) quaternions into ``out`` (n, 3)."""
    check = None if name is None else (lambda tot: zero_in_block(tot, name, a, offset))  # type: ignore[arg-type]
    first, mid, third = K.quat_to_euler_block(w, x, y, z, p, check)
    out[:, 0] = first
    out[:, 1] = mid
    out[:, 2] = third


def quat_to_euler(q: ArrayLike, seq: str) -> Array:
    """Euler angles ``(..., 3)`` (rad) of quaternions in sequence ``seq``; never NaN.

    First and third angle in [-π, π]; the middle one in [-π/2, π/2]
    (Tait-Bryan) or [0, π] (proper Euler). At gimbal lock only the sum (or
    difference) of the outer angles is determined; the returned split is one
    valid solution whose round trip is exact. Choosing the split from a
    previous joint state is the kinematics' job.
    """
    p = parse_seq(seq)
    a = array(q, "q", (4,))
    if a.ndim == 1:  # one rotation: the scalar path checks it, with the same messages
        return np.array(S.quat_to_euler(a.tolist(), seq))  # type: ignore[arg-type]
    finite(a, "q")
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
    p = parse_seq(seq)
    a = array(R, "R", (3, 3))
    if a.ndim == 2:
        return np.array(S.matrix_to_euler(a.tolist(), seq, validate=validate))  # type: ignore[arg-type]
    flat = a.reshape(-1, 9)
    out = np.empty((flat.shape[0], 3))
    for s in range(0, flat.shape[0], _CHUNK):
        c = _cols(flat[s:s + _CHUNK])
        if validate:
            rotation_block(c, "R", a, s)
        _euler_block(*K.shepperd_block(c), p, out[s:s + _CHUNK], None)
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
    x = array(v, "v", (3,))
    finite(x, "v")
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
        return np.float64(S._geodesic(a.tolist(), b.tolist()))
    return K.matrix_angle_block(np.matmul(np.swapaxes(a, -1, -2), b))


def quat_distance(qa: ArrayLike, qb: ArrayLike) -> Array:
    """Angle (rad, in [0, π]) between the rotations of two quaternions; sign-agnostic."""
    a, b = quat_normalize(qa), quat_normalize(qb)
    return K.quat_angle_block(*K.hamilton(np.moveaxis(K.conj_rows(a), -1, 0), np.moveaxis(b, -1, 0)))
