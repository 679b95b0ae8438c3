"""The C2 spline on SO(3) through timed keyframes (conventions: :mod:`gimbalctl.interpolate`).

The spline (:class:`Spline`)
----------------------------
Keyframes ``R_k`` at times ``t_k``. On segment ``k`` (``t_k <= t < t_{k+1}``,
``h_k = t_{k+1} - t_k``, ``τ = (t - t_k)/h_k``)::

    R(t) = R_k · exp(p_k(τ))

where ``p_k`` is a quintic (Hermite) in the rotation-vector coordinates of the
segment, ``p_k(0) = 0`` and ``p_k(1) = r_k``, the step from ``R_k`` to
``R_{k+1}`` (see *winding* below). The body angular velocity of
``exp(p)`` is ``J_r(p)·ṗ`` (``J_r``: the right Jacobian of SO(3)) and its
acceleration ``J_r(p)·p̈ + J̇_r(p, ṗ)·ṗ``. Each knot gets an angular velocity
and acceleration chosen *locally* from its neighbouring steps (the derivative
and second derivative of the parabola through the three keyframes in the
knot's tangent space); each segment's quintic then takes, at its start,
``ṗ = Ω_k`` and ``p̈ = A_k`` (``J_r(0) = I``, ``J̇_r(0)ṗ = 0``) and at its end
``ṗ = J_r(r)⁻¹ Ω_{k+1}``, ``p̈ = J_r(r)⁻¹ (A_{k+1} − J̇_r(r, ṗ) ṗ)``.
So the two segments meeting at a knot have the same ω and α there by
construction (to rounding), the spline passes through every keyframe exactly
(``exp(0) = I``: at ``t = t_k`` the result *is* ``R_k``), it is C2, and it
is built in O(K) without any global solve. :meth:`Spline.append` recomputes
only the last two segments.

The knot values are the three-point (Bessel) choice ``Ω_k = (h_k·v_{k-1} + h_{k-1}·v_k)/(h_{k-1}+h_k)``,
``A_k = 2·(v_k − v_{k-1})/(h_{k-1}+h_k)`` with ``v_k = r_k/h_k``. Like Catmull-Rom, the
curve can overshoot where consecutive steps turn sharply (a tilt followed by a pan
makes the pan start slightly backwards); blend the moves or add a keyframe.

Boundary conditions: ``"rest"`` (default) — ω = α = 0 at both ends (a
playback that starts from rest has no velocity step); ``"natural"`` — α = 0 at
both ends, end velocity from the natural-cubic end rule ``ω₀ = (3·v₀ − ω₁)/2``
(two keyframes then give exactly slerp at constant speed).

Winding policy: ``winding="short"`` (default) takes every step the short way,
``|r_k| <= π`` (keyframes ``q`` and ``−q`` are the same). ``winding="follow"``
takes the keyframe quaternions' signs literally, so a step is the rotation
``q_k⁻¹ q_{k+1}`` of angle ``2·atan2(|v|, w)`` in ``[0, 2π)``: a turn of more
than 180° between keyframes goes the way the keyframes wind. Trajectory
readers build sign-continuous quaternions from Euler angles and rotation
vectors, so Euler keyframes 0°, 100°, 190°, 280°, 470° of yaw turn +100°, +90°,
+90°, +190° (the short way would make the last one −170°). Quaternion files carry
their winding only in their signs: with ``follow``, a file whose writer
flipped signs (e.g. to keep ``w >= 0``) makes long turns — use ``short`` for
those. Steps within 1e-6 rad of a full turn are refused (no axis).

Outside ``[t_0, t_{K-1}]`` the orientation holds the end keyframe and ω = α = 0.
"""
from __future__ import annotations

import math
from bisect import bisect_right
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError, TrajectoryError
from ..so3 import _kernels as _K
from .tangent import (Winding, _as_quats, _check_winding, _coef, _dot, _jdot_v, _jr_inv_apply, _rotate,
                      quat_exp, quat_log)

__all__ = ["Spline", "Boundary"]

Array = NDArray[np.float64]
Boundary = Literal["rest", "natural"]

_FULL_TURN_TOL = 1e-6     # "follow" steps this close to 2π have no axis
_CHUNK = 1 << 15          # samples per vectorised chunk (keeps temporaries in cache)
_exp, _hamilton = _K.exp_quat, _K.hamilton


# --------------------------------------------------------------------------- the spline

_FALLING = {1: (1.0, 2.0, 3.0, 4.0, 5.0), 2: (2.0, 6.0, 12.0, 20.0)}   # k!/(k−m)!, k = m … 5


def _dpoly(G: list, c: int, x: Array, m: int, scale: Array) -> Array:
    """m-th derivative (m = 1, 2) of the quintic Σ G[3k+c]·xᵏ at x, times ``scale`` (Horner)."""
    f = _FALLING[m]
    v = G[15 + c] * (f[-1] * x)
    for k in range(4, m, -1):
        v += f[k - m] * G[3 * k + c]
        v *= x
    v += f[0] * G[3 * m + c]
    v *= scale
    return v


class _Buf:
    """A growable float array (amortised O(1) append along axis 0)."""

    def __init__(self, data: Array):
        self._a = np.array(data, dtype=np.float64)
        self.n = len(self._a)

    @property
    def a(self) -> Array:
        return self._a[:self.n]

    def push(self, row: ArrayLike) -> None:
        if self.n == len(self._a):
            grow = np.empty((max(8, 2 * self.n),) + self._a.shape[1:])
            grow[:self.n] = self._a[:self.n]
            self._a = grow
        self._a[self.n] = row
        self.n += 1


class _ColBuf:
    """A growable (rows, n) float array (amortised O(1) append of columns)."""

    def __init__(self, rows: int, n: int):
        self._a = np.zeros((rows, max(8, n)))
        self.n = n

    @property
    def a(self) -> Array:
        return self._a[:, :self.n]

    def push_zero(self) -> None:
        if self.n == self._a.shape[1]:
            grow = np.zeros((self._a.shape[0], 2 * self.n))
            grow[:, :self.n] = self._a[:, :self.n]
            self._a = grow
        self._a[:, self.n] = 0.0
        self.n += 1


class Spline:
    """C2 spline on SO(3) through timed keyframes (the construction: see this module's docstring).

    ``times``: (K,) strictly increasing seconds; ``quats``: (K, 4) unit
    quaternions (w, x, y, z), norms within 1e-3 of 1 are normalised.
    ``boundary``: ``"rest"`` (ω = α = 0 at both ends) or ``"natural"`` (α = 0
    at both ends). ``winding``: ``"short"`` or ``"follow"`` (keyframe signs
    literal). Bad input raises :class:`~gimbalctl.errors.TrajectoryError`
    naming the keyframe index.
    """

    def __init__(self, times: ArrayLike, quats: ArrayLike, boundary: Boundary = "rest",
                 winding: Winding = "short"):
        if boundary not in ("rest", "natural"):
            raise InputError(f"boundary: expected 'rest' or 'natural', got {boundary!r}")
        _check_winding(winding)
        self.boundary: str = boundary
        self.winding: str = winding
        t = np.array(times, dtype=np.float64).reshape(-1)
        try:
            q = _as_quats(quats, "quats")
        except InputError as e:
            raise TrajectoryError(str(e)) from None
        if q.ndim != 2 or len(q) != len(t):
            raise TrajectoryError(f"spline: expected {len(t)} quaternions of shape (K, 4) for "
                                  f"{len(t)} times, got shape {q.shape}")
        if len(t) < 1:
            raise TrajectoryError("spline: needs at least one keyframe")
        if not np.isfinite(t).all():
            raise TrajectoryError(f"spline: time {int(np.argmin(np.isfinite(t)))} is not finite")
        dt = np.diff(t)
        if np.any(dt <= 0):
            k = int(np.argmax(dt <= 0)) + 1
            raise TrajectoryError(f"spline: times must increase strictly; keyframe {k} at "
                                  f"t={t[k]!r} s follows t={t[k - 1]!r} s")
        K = len(t)
        r = self._steps(q[:-1], q[1:])
        h = dt
        self._t = _Buf(t)
        self._q = _Buf(q)
        self._r = _Buf(r.reshape(-1, 3))           # step k in the frame of keyframe k
        self._h = _Buf(h)
        self._Om = _Buf(np.zeros((K, 3)))           # knot ω, body frame of the knot
        self._Al = _Buf(np.zeros((K, 3)))           # knot α, body frame of the knot
        # per segment, column-major for fast vectorised gathers:
        self._C = _ColBuf(18, K - 1)                # quintic coefficients, row 3j+c: τ^j, xyz
        self._Qs = _ColBuf(4, K - 1)                # the segment's start keyframe (w, x, y, z)
        self._ih = _Buf(np.zeros(K - 1))            # 1/h
        self._seg: list[tuple[float, ...]] = []     # scalar path: per segment tuple
        self._tl: list[float] = [float(x) for x in t]
        self._knots(np.arange(K))
        self._segments(np.arange(K - 1))

    # ---------------------------------------------------------------- construction

    def _steps(self, qa: Array, qb: Array) -> Array:
        r = quat_log(_K.hamilton_rows(_K.conj_rows(qa), qb), self.winding)
        if self.winding == "follow" and len(r):
            ang = np.sqrt(_dot(r, r))
            bad = ang > 2 * math.pi - _FULL_TURN_TOL
            if np.any(bad):
                k = int(np.argmax(bad))
                raise TrajectoryError(f"spline: step from keyframe {k} to {k + 1} is a full turn "
                                      "(q and −q with winding='follow'); its axis is undefined")
        return r

    def _knots(self, ks: Array) -> None:
        """(Re)compute the knot velocities/accelerations of knots ``ks`` (body frames)."""
        K = self._t.n
        Om, Al = self._Om.a, self._Al.a
        r, h = self._r.a, self._h.a
        if K == 1:
            Om[:] = 0.0
            Al[:] = 0.0
            return
        ks = np.asarray(ks)
        inner = ks[(ks > 0) & (ks < K - 1)]
        if len(inner):
            hm, hp = h[inner - 1][:, None], h[inner][:, None]
            vm, vp = r[inner - 1] / hm, r[inner] / hp
            Om[inner] = (hp * vm + hm * vp) / (hm + hp)
            Al[inner] = 2.0 * (vp - vm) / (hm + hp)
        ends = [k for k in (0, K - 1) if k in set(ks.tolist())]
        if self.boundary == "rest":
            for k in ends:
                Om[k] = 0.0
                Al[k] = 0.0
            return
        # natural: α = 0, ω = (3·chord − ω_neighbour)/2 in a common frame
        if K == 2:
            Om[0] = Om[1] = r[0] / h[0]
            Al[0] = Al[1] = 0.0
            return
        for k in ends:
            if k == 0:
                v = r[0] / h[0]
                # ω_1 in the frame of keyframe 0: exp(r_0)·Ω_1
                nb = _rotate(quat_exp(r[0]), Om[1])
            else:
                v = r[K - 2] / h[K - 2]
                # ω_{K-2} in the frame of keyframe K-1: exp(−r_{K-2})·Ω_{K-2}
                nb = _rotate(quat_exp(-r[K - 2]), Om[K - 2])
            Om[k] = 1.5 * v - 0.5 * nb
            Al[k] = 0.0

    def _segments(self, ks: Array) -> None:
        """(Re)compute the quintic coefficients of segments ``ks``."""
        ks = np.asarray(ks, dtype=int)
        if len(ks) == 0:
            return
        r, h = self._r.a[ks], self._h.a[ks][:, None]
        Om, Al = self._Om.a, self._Al.a
        P1 = r
        V0 = Om[ks] * h
        A0 = Al[ks] * h * h
        pd1 = _jr_inv_apply(r, Om[ks + 1])
        pdd1 = _jr_inv_apply(r, Al[ks + 1] - _jdot_v(r, pd1))
        V1 = pd1 * h
        A1 = pdd1 * h * h
        c3 = 10 * P1 - 6 * V0 - 4 * V1 - (3 * A0 - A1) / 2
        c4 = -15 * P1 + 8 * V0 + 7 * V1 + (3 * A0 - 2 * A1) / 2
        c5 = 6 * P1 - 3 * (V0 + V1) - (A0 - A1) / 2
        C = np.concatenate([np.zeros_like(P1), V0, A0 / 2, c3, c4, c5], axis=1)
        self._C.a[:, ks] = C.T
        q, t = self._q.a, self._t.a
        self._Qs.a[:, ks] = q[ks].T
        self._ih.a[ks] = 1.0 / self._h.a[ks]
        for j, k in enumerate(ks.tolist()):
            row = (float(t[k]), 1.0 / float(self._h.a[k]), tuple(float(x) for x in q[k])) \
                + tuple(float(x) for x in C[j, 3:])
            if k < len(self._seg):
                self._seg[k] = row
            else:
                self._seg.append(row)

    def append(self, t: float, q: ArrayLike) -> None:
        """Add a keyframe at time ``t`` (s, after the last) with quaternion ``q`` (w, x, y, z).

        Only the last two segments are recomputed (O(1) amortised).
        """
        t = float(t)
        last = self._tl[-1]
        if not math.isfinite(t):
            raise TrajectoryError(f"append: time {t!r} is not finite")
        if not t > last:
            raise TrajectoryError(f"append: time {t!r} s must be after the last keyframe at {last!r} s")
        try:
            qq = _as_quats(q, "q")
        except InputError as e:
            raise TrajectoryError(str(e)) from None
        if qq.shape != (4,):
            raise TrajectoryError(f"append: expected one quaternion (w, x, y, z), got shape {qq.shape}")
        r = self._steps(self._q.a[-1:], qq[None, :])[0]
        self._t.push(t)
        self._q.push(qq)
        self._r.push(r)
        self._h.push(t - last)
        self._Om.push(np.zeros(3))
        self._Al.push(np.zeros(3))
        self._C.push_zero()
        self._Qs.push_zero()
        self._ih.push(0.0)
        self._tl.append(t)
        K = self._t.n
        # the old end knot K-2 is now interior, K-1 is the new end; under "natural"
        # with K == 3 the start knot depends on knot 1 too. Inner knots are computed
        # before end knots inside _knots, so one call suffices.
        knots = {K - 2, K - 1}
        if K <= 3:
            knots.add(0)
        self._knots(np.array(sorted(knots)))
        self._segments(np.arange(max(0, K - 3), K - 1))

    # ---------------------------------------------------------------- properties

    @property
    def times(self) -> Array:
        """Keyframe times (K,), seconds (a copy)."""
        return self._t.a.copy()

    @property
    def quats(self) -> Array:
        """Keyframe quaternions (K, 4), normalised, signs as given (a copy)."""
        return self._q.a.copy()

    @property
    def duration(self) -> float:
        """``t_{K-1} − t_0`` in seconds."""
        return self._tl[-1] - self._tl[0]

    def __len__(self) -> int:
        return self._t.n

    def knot_velocities(self) -> Array:
        """Angular velocity at each keyframe (K, 3), rad/s, base frame."""
        return _rotate(self._q.a, self._Om.a)

    def knot_accelerations(self) -> Array:
        """Angular acceleration at each keyframe (K, 3), rad/s², base frame."""
        return _rotate(self._q.a, self._Al.a)

    # ---------------------------------------------------------------- evaluation

    def _locate(self, t: Array) -> tuple[Array, Array]:
        """Segment index and τ in [0, 1] for times ``t`` (1-D)."""
        T = self._t.a
        k = np.searchsorted(T, t, side="right")
        k -= 1
        np.clip(k, 0, len(T) - 2, out=k)
        tau = t - T[k]
        tau *= self._ih.a.take(k)
        np.clip(tau, 0.0, 1.0, out=tau)
        return k, tau

    def _eval(self, t: ArrayLike, what: int) -> Array:
        tt = np.asarray(t, dtype=np.float64)
        shape = tt.shape
        flat = tt.reshape(-1)
        if not np.isfinite(flat).all():
            raise InputError("t: contains NaN or infinite values")
        K = self._t.n
        width = 4 if what == 0 else 3
        out = np.empty((flat.size, width))
        if K == 1:
            out[:] = self._q.a[0] if what == 0 else 0.0
            return out.reshape(shape + (width,))
        Ct, Qt = self._C.a, self._Qs.a
        t_end, t_start = self._tl[-1], self._tl[0]
        for lo in range(0, flat.size, _CHUNK):
            ts = flat[lo:lo + _CHUNK]
            k, x = self._locate(ts)
            G = Ct.take(k, axis=1)
            qw, qx, qy, qz = Qt.take(k, axis=1)
            # p(τ) by Horner; row 3j + c holds the τ^j coefficient of component c
            p = []
            for c in range(3):
                v = G[15 + c] * x
                for j in (12, 9, 6, 3):
                    v += G[j + c]
                    v *= x
                p.append(v)
            px, py, pz = p
            dst = out[lo:lo + len(ts)]
            if what == 0:   # R_k · exp(p)
                w, k = _K.exp_coeffs_block(px * px + py * py + pz * pz)
                dst[:, 0], dst[:, 1], dst[:, 2], dst[:, 3] = _K.hamilton(
                    (qw, qx, qy, qz), (w, px * k, py * k, pz * k))
                # exactly the end keyframe at and beyond the end
                dst[ts >= t_end] = self._q.a[-1]
                continue
            ih = self._ih.a.take(k)
            dx, dy, dz = (_dpoly(G, c, x, 1, ih) for c in range(3))
            th = np.sqrt(px * px + py * py + pz * pz)
            if what == 1:
                a, b = _coef(th, second=False)
            else:
                a, b, A2, B2 = _coef(th)
            # J_l(p)·v = v + a·(p×v) + b·p×(p×v)
            cx, cy, cz = py * dz - pz * dy, pz * dx - px * dz, px * dy - py * dx        # p×ṗ
            ccx, ccy, ccz = py * cz - pz * cy, pz * cx - px * cz, px * cy - py * cx    # p×(p×ṗ)
            if what == 1:
                vx, vy, vz = dx + a * cx + b * ccx, dy + a * cy + b * ccy, dz + a * cz + b * ccz
            else:
                ih2 = ih * ih
                ax_, ay_, az_ = (_dpoly(G, c, x, 2, ih2) for c in range(3))
                fx, fy, fz = py * az_ - pz * ay_, pz * ax_ - px * az_, px * ay_ - py * ax_   # p×p̈
                ffx, ffy, ffz = py * fz - pz * fy, pz * fx - px * fz, px * fy - py * fx
                pp = px * dx + py * dy + pz * dz
                A2 *= pp
                B2 *= pp
                # J̇_l ṗ = A2(p·ṗ)(p×ṗ) + B2(p·ṗ)p×(p×ṗ) + b·ṗ×(p×ṗ)
                gx, gy, gz = dy * cz - dz * cy, dz * cx - dx * cz, dx * cy - dy * cx
                vx = ax_ + a * fx + b * ffx + A2 * cx + B2 * ccx + b * gx
                vy = ay_ + a * fy + b * ffy + A2 * cy + B2 * ccy + b * gy
                vz = az_ + a * fz + b * ffz + A2 * cz + B2 * ccz + b * gz
            # rotate into the base frame by the segment's start keyframe
            dst[:, 0], dst[:, 1], dst[:, 2] = _K.rotate((qw, qx, qy, qz), (vx, vy, vz))
            dst[(ts < t_start) | (ts > t_end)] = 0.0
            end = ts == t_end
            if np.any(end):  # the knot value itself, not the polynomial's rounding of it
                knot = self.knot_velocities()[-1] if what == 1 else self.knot_accelerations()[-1]
                dst[end] = knot
        return out.reshape(shape + (width,))

    def orientation(self, t: ArrayLike) -> Array:
        """Quaternions ``t.shape + (4,)`` (w, x, y, z) at times ``t`` (s); held outside the range."""
        return self._eval(t, 0)

    def angular_velocity(self, t: ArrayLike) -> Array:
        """Angular velocity ``t.shape + (3,)`` in rad/s, base frame; 0 outside the range."""
        return self._eval(t, 1)

    def angular_acceleration(self, t: ArrayLike) -> Array:
        """Angular acceleration ``t.shape + (3,)`` in rad/s², base frame; 0 outside the range."""
        return self._eval(t, 2)

    def __call__(self, t: ArrayLike) -> Array:
        return self.orientation(t)

    def orientation_scalar(self, t: float) -> tuple[float, float, float, float]:
        """One orientation (w, x, y, z) at time ``t`` (s) in plain ``math`` (the control loop's path)."""
        t = float(t)
        tl = self._tl
        if t >= tl[-1]:
            q = self._q.a[-1]
            return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
        k = bisect_right(tl, t) - 1
        if k < 0:
            k = 0
        (tk, ih, qk, c1x, c1y, c1z, c2x, c2y, c2z, c3x, c3y, c3z,
         c4x, c4y, c4z, c5x, c5y, c5z) = self._seg[k]
        x = (t - tk) * ih
        if x < 0.0:
            x = 0.0
        # R_k · exp(p(τ)), p by Horner
        return _hamilton(qk, _exp(((((c5x * x + c4x) * x + c3x) * x + c2x) * x + c1x) * x,  # type: ignore[no-any-return]
                                  ((((c5y * x + c4y) * x + c3y) * x + c2y) * x + c1y) * x,
                                  ((((c5z * x + c4z) * x + c3z) * x + c2z) * x + c1z) * x))
