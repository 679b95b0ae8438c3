"""Rotation-vector coordinates on SO(3): exp and log of quaternions (with a winding policy),
the right Jacobian and its inverse and derivative, slerp.

Conventions as in :mod:`gimbalctl.interpolate`: quaternions (w, x, y, z), Hamilton
product, rotation vectors in radians. The exp/log formulas are :mod:`gimbalctl.so3`'s
kernels; what is added here is the winding (``"follow"`` keeps the sign of ``w`` and turns
of more than π).
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..so3 import _kernels as _K

__all__ = ["quat_exp", "quat_log", "relative_rotvec", "right_jacobian", "right_jacobian_inverse",
           "slerp", "Winding"]

Array = NDArray[np.float64]
Winding = Literal["short", "follow"]

_NORM_TOL = 1e-3          # keyframe quaternion norms within this of 1 are normalised
_SERIES = 0.2             # below this angle (rad) the Jacobian coefficients use series


# --------------------------------------------------------------------------- helpers

def _as_quats(q: ArrayLike, name: str) -> Array:
    try:
        a = np.array(q, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected quaternions (w, x, y, z), got {type(q).__name__}") from None
    if a.ndim == 0 or a.shape[-1] != 4:
        raise InputError(f"{name}: expected shape (..., 4) scalar-first quaternions, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{name}: contains NaN or infinite values")
    n = np.sqrt(np.einsum("...i,...i->...", a, a))
    bad = np.abs(n - 1.0) > _NORM_TOL
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[0]
        where = f" at index {int(idx[0])}" if a.ndim > 1 else ""
        nv = float(np.atleast_1d(n)[tuple(idx)])
        raise InputError(f"{name}: quaternion norm {nv:.6g}{where} is not within {_NORM_TOL:g} of 1")
    return a / n[..., None]


def _cross(a: Array, b: Array) -> Array:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _dot(a: Array, b: Array) -> Array:
    return np.einsum("...i,...i->...", a, b)


def _rotate(q: Array, v: Array) -> Array:
    """``R(q)·v`` for unit quaternions (..., 4) and vectors (..., 3)."""
    out = np.empty(np.broadcast_shapes(q.shape[:-1], v.shape[:-1]) + (3,))
    out[..., 0], out[..., 1], out[..., 2] = _K.rotate(np.moveaxis(q, -1, 0), np.moveaxis(v, -1, 0))
    return out


def quat_exp(r: ArrayLike) -> Array:
    """Unit quaternion(s) ``exp(r)`` of rotation vector(s) ``r`` (rad), any length.

    Unlike :func:`gimbalctl.so3.rotvec_to_quat` the sign is not canonicalised:
    for ``|r| > π`` the result has ``w < 0``, which keeps winding information.
    """
    v = np.asarray(r, dtype=np.float64)
    flat = v.reshape(-1, 3)
    w, k = _K.exp_coeffs_block(_dot(flat, flat))
    out = np.empty((flat.shape[0], 4))
    out[:, 0] = w
    np.multiply(flat, k[:, None], out=out[:, 1:])
    return out.reshape(v.shape[:-1] + (4,))


def quat_log(q: ArrayLike, winding: Winding = "short") -> Array:
    """Rotation vector(s) (rad) of unit quaternion(s).

    ``winding="short"``: ``|r| <= π`` (q and −q alike). ``"follow"``: the sign
    is taken literally, ``|r| = 2·atan2(|v|, w)`` in ``[0, 2π]``; ``w < 0``
    gives a turn of more than π.
    """
    _check_winding(winding)
    u = np.asarray(q, dtype=np.float64)
    if winding == "short":
        u = u * np.where(u[..., 0] < 0, -1.0, 1.0)[..., None]
    flat = u.reshape(-1, 4)
    v = flat[:, 1:]
    k = _K.log_coeff_block(flat[:, 0], np.sqrt(_dot(v, v)))
    return (v * k[:, None]).reshape(u.shape[:-1] + (3,))


def relative_rotvec(q0: ArrayLike, q1: ArrayLike, winding: Winding = "short") -> Array:
    """Step ``r = log(q0⁻¹ q1)`` (rad, in the frame of ``q0``) under the winding policy."""
    a = _as_quats(q0, "q0")
    b = _as_quats(q1, "q1")
    return quat_log(_K.hamilton_rows(_K.conj_rows(a), b), winding)


def _check_winding(winding: str) -> None:
    if winding not in ("short", "follow"):
        raise InputError(f"winding: expected 'short' or 'follow', got {winding!r}")


# --- SO(3) Jacobian coefficients --------------------------------------------------------
# J_r(p) = I − a(θ)[p]× + b(θ)[p]×²,  J_l(p) = J_r(−p) = I + a[p]× + b[p]×²
# a = (1 − cos θ)/θ²,  b = (θ − sin θ)/θ³,  A2 = a'(θ)/θ,  B2 = b'(θ)/θ
# J_r⁻¹(p) = I + ½[p]× + c(θ)[p]×²,  c = 1/θ² − cot(θ/2)/(2θ)

def _coef(th: Array, second: bool = True) -> tuple[Array, ...]:
    """a, b (and A2, B2 with ``second``) of the Jacobian, vectorised; series below 0.2 rad."""
    th = np.asarray(th, dtype=np.float64)
    shape = th.shape
    th = th.reshape(-1)
    small = th < _SERIES
    any_small = bool(small.any())
    ts = np.where(small, 1.0, th) if any_small else th
    hs = np.sin(0.5 * ts)
    hc = np.cos(0.5 * ts)
    s = 2.0 * hs * hc                      # sin θ
    one_m_cos = 2.0 * hs * hs              # 1 − cos θ, without cancellation
    inv = 1.0 / ts
    inv2 = inv * inv
    a = one_m_cos * inv2
    ts_m_s = ts - s
    b = ts_m_s * inv2 * inv
    out: list[Array] = [a, b]
    if second:
        inv4 = inv2 * inv2
        out.append((ts * s - 2.0 * one_m_cos) * inv4)
        out.append((one_m_cos * ts - 3.0 * ts_m_s) * inv4 * inv)
    if any_small:
        t2 = th[small] ** 2
        t4 = t2 * t2
        t6, t8 = t4 * t2, t4 * t4
        a[small] = 0.5 - t2 / 24 + t4 / 720 - t6 / 40320 + t8 / 3628800
        b[small] = 1 / 6 - t2 / 120 + t4 / 5040 - t6 / 362880 + t8 / 39916800
        if second:
            out[2][small] = -1 / 12 + t2 / 180 - t4 / 6720 + t6 / 453600 - t8 / 47900160
            out[3][small] = -1 / 60 + t2 / 1260 - t4 / 60480 + t6 / 4989600 - t8 / 622702080
    return tuple(o.reshape(shape) for o in out)


def _coef_inv(th: Array) -> Array:
    """c(θ) of J_r⁻¹ (finite for θ < 2π)."""
    t2 = th * th
    small = th < _SERIES
    ts = np.where(small, 1.0, th)
    half = 0.5 * ts
    c_d = (1.0 - half * np.cos(half) / np.sin(half)) / (ts * ts)
    c_s = 1 / 12 + t2 / 720 + t2 * t2 / 30240 + t2 ** 3 / 1209600 + t2 ** 4 / 47900160
    return np.where(small, c_s, c_d)


def _jr_apply(p: Array, v: Array, sign: float = -1.0) -> Array:
    """``J_r(p)·v`` (sign −1) or ``J_l(p)·v`` (sign +1)."""
    th = np.sqrt(_dot(p, p))
    a, b = _coef(th, second=False)
    pv = _cross(p, v)
    return v + (sign * a)[..., None] * pv + b[..., None] * _cross(p, pv)


def _jr_inv_apply(p: Array, v: Array) -> Array:
    """``J_r(p)⁻¹·v``."""
    th = np.sqrt(_dot(p, p))
    c = _coef_inv(th)
    pv = _cross(p, v)
    return v + 0.5 * pv + c[..., None] * _cross(p, pv)


def _jdot_v(p: Array, pd: Array, sign: float = -1.0) -> Array:
    """``J̇_r(p, ṗ)·ṗ`` (sign −1) or ``J̇_l(p, ṗ)·ṗ`` (sign +1)."""
    th = np.sqrt(_dot(p, p))
    _, b, A2, B2 = _coef(th)
    pp = _dot(p, pd)
    x = _cross(p, pd)
    return ((sign * A2 * pp)[..., None] * x + (B2 * pp)[..., None] * _cross(p, x)
            + b[..., None] * _cross(pd, x))


def right_jacobian(p: ArrayLike) -> Array:
    """Right Jacobian ``J_r(p)`` (..., 3, 3) of SO(3): body ω of ``exp(p(t))`` is ``J_r(p)·ṗ``."""
    v = np.asarray(p, dtype=np.float64)
    eye = np.broadcast_to(np.eye(3), v.shape[:-1] + (3, 3))
    return np.moveaxis(_jr_apply(v[..., None, :], np.swapaxes(eye, -1, -2)), -2, -1)


def right_jacobian_inverse(p: ArrayLike) -> Array:
    """``J_r(p)⁻¹`` (..., 3, 3), defined for ``|p| < 2π``."""
    v = np.asarray(p, dtype=np.float64)
    eye = np.broadcast_to(np.eye(3), v.shape[:-1] + (3, 3))
    return np.moveaxis(_jr_inv_apply(v[..., None, :], np.swapaxes(eye, -1, -2)), -2, -1)


# --------------------------------------------------------------------------- slerp

def slerp(q0: ArrayLike, q1: ArrayLike, s: ArrayLike) -> Array:
    """Geodesic interpolation ``R(s) = A·exp(s·log(A⁻¹B))`` (short way), vectorised over ``s``.

    ``q0``, ``q1``: unit quaternions (w, x, y, z); ``s``: fraction(s), 0 → q0,
    1 → q1 (values outside [0, 1] extrapolate along the geodesic). Returns
    ``s.shape + (4,)``; the angular speed ``|log(A⁻¹B)|`` per unit of ``s`` is constant.
    """
    a = _as_quats(q0, "q0")
    b = _as_quats(q1, "q1")
    if a.ndim != 1 or b.ndim != 1:
        raise InputError("slerp: q0 and q1 must each be one quaternion (w, x, y, z)")
    r = quat_log(_K.hamilton_rows(_K.conj_rows(a), b))
    ss = np.asarray(s, dtype=np.float64)
    if not np.isfinite(ss).all():
        raise InputError("slerp: s contains NaN or infinite values")
    out = _K.hamilton_rows(a, quat_exp(ss[..., None] * r))
    return out
