"""Gimbal geometry, forward kinematics and a decomposition that never jumps.

Conventions
-----------
* Joints are ordered base → payload; joint ``i`` turns about coordinate axis
  ``a_i`` (x, y or z of the previous link's frame). The joint angle ``q_i``
  (radians) is the servo's own angle from its centre tick; its geometric angle
  is ``θ_i = s_i·(q_i − z_i)`` with direction ``s_i = ±1`` and zero offset
  ``z_i``. Forward kinematics::

      R = Rot(a0, θ0) · Rot(a1, θ1) · Rot(a2, θ2)

  i.e. θ are the intrinsic Euler angles of the sequence ``gimbal.sequence``
  (e.g. ``"ZYX"``). ``R`` maps payload-frame vectors to base-frame vectors.
* An *extrinsic* sequence (lower case, ``"xyz"``: about fixed x, then y, then
  z) is the same product read backwards, so ``Gimbal.from_sequence("xyz")`` is
  the gimbal whose joints, base → payload, turn about z, y, x (``"ZYX"``);
  its Euler angles ``(a, b, c)`` are the joint angles ``(c, b, a)``.

Which solution is chosen
------------------------
Every non-singular orientation has two solution branches (Tait-Bryan:
``(θ0+π, π−θ1, θ2+π)``, proper Euler: ``(θ0+π, −θ1, θ2+π)``), each repeated
every 2π in every joint. Of those inside the joint limits, :meth:`Gimbal.solve`
returns the one nearest the previous joint state in the Euclidean metric of
joint space, ``‖q − q_prev‖₂`` (radians). Per joint this is the short way
round unless a limit blocks it, then the long way.

At gimbal lock (middle joint at ±90° for Tait-Bryan, 0°/180° for proper Euler)
only ``S = θ0 + σθ2`` is determined (σ = ±1 depends on the sequence and the
side of the lock); ``F = θ0 − σθ2`` is free. The Euclidean-nearest solution
keeps F at its previous value, so the outer joints move no more than the
orientation does (a limit in the way moves F the least needed). Within
:data:`NEAR_LOCK` rad of the lock the solver does the same with a tolerance: F
is the value nearest the previous one among those that reproduce R to
:data:`FREE_TOL` rad (the window ``FREE_TOL / sin(δ/2)``), which also removes
the round-off of the stateless split (it grows as 1/δ).

The stateless decomposition is Bernardes–Viollet (as :func:`gimbalctl.so3.quat_to_euler`).
``solve_quat`` is the plain-``math`` path for the control loop; ``solve_path`` /
``solve_path_quat`` give exactly the results of calling it sample after sample
(from ``q0``, default :attr:`Gimbal.rest`), vectorised: branch flips and 2π
offsets between consecutive samples do not depend on the state, so they are
decided for all samples at once; samples near the lock or where a limit
interferes are solved one at a time.

No clipping: an orientation without a solution inside the limits raises
:class:`~gimbalctl.errors.UnreachableError` naming the joint whose limit blocks it.

The keyhole
-----------
A path passing at δ from the singular direction makes the outer joints turn at
(path angular speed)/sin δ. :func:`check_path` (times (N,), joints (N, 3) →
:class:`Report`) measures it (:class:`Keyhole`), every joint's velocity and
acceleration against its limits (:class:`JointPeak`, :class:`Violation`: where
and by how much) and discontinuities forced by limits (:class:`Jump`; with the
continuous path at hand :func:`find_jumps` bisects them). :func:`retime`
(orientation(τ), duration, rate → :class:`Retimed`) slows the time law down
locally until the sampled path respects every limit and reports the time added;
a jump cannot be retimed away and raises ``InfeasibleError``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import so3
from .config import GimbalConfig, load_config, resolve_config
from .errors import GimbalError, InfeasibleError, InputError, UnreachableError

__all__ = [
    "Gimbal", "NEAR_LOCK", "FREE_TOL", "LIMIT_SLACK", "Report", "JointPeak", "Violation", "Keyhole", "Jump",
    "check_path", "retime", "Retimed", "path_speed", "KEYHOLE_DELTA", "find_jumps", "load_gimbal",
]

Array = NDArray[np.float64]
PI = math.pi
TWO_PI = 2.0 * math.pi
INV_TWO_PI = 1.0 / TWO_PI
HALF_PI = 0.5 * math.pi
INF = math.inf

#: rad: within this distance δ of gimbal lock the free combination of the outer joints is
#: taken from the previous state (within the FREE_TOL window).
NEAR_LOCK = 2e-3
#: rad: orientation error accepted when the free combination is held near the lock.
FREE_TOL = 1e-13
#: rad: windows narrower than this slide F from the per-joint nearest solution; wider ones
#: (within ~1e-12 rad of the lock) search all 2π combinations of S and F
WIDE_WINDOW = 0.1
#: rad: a solution this close beyond a limit (round-off of an angle exactly at the limit)
#: counts as inside and is returned exactly at the limit.
LIMIT_SLACK = 1e-12

_floor = math.floor
_atan2 = math.atan2
_hypot = math.hypot
_sin = math.sin


def _rep_out(y: float, lo: float, hi: float) -> float | None:
    """y is the repetition nearest the previous angle but outside [lo, hi] (limits already
    widened by LIMIT_SLACK): the nearest repetition inside — the long way — or None."""
    if y > hi:
        y -= TWO_PI * math.ceil((y - hi) * INV_TWO_PI)
        if y > hi:
            y -= TWO_PI
        return y if y >= lo else None
    y += TWO_PI * math.ceil((lo - y) * INV_TWO_PI)
    if y < lo:
        y += TWO_PI
    return y if y <= hi else None


def _deg(x: float) -> str:
    return f"{math.degrees(x):.2f}°"


class Gimbal:
    """A three-joint gimbal: geometry, limits, forward kinematics and the decomposition.

    Angles in radians. ``lower``/``upper`` bound the servo angle ``q`` of each joint;
    ``max_velocity`` (rad/s) and ``max_acceleration`` (rad/s²) are used by
    :func:`check_path` and :func:`retime`. Build one with :meth:`from_config` or
    :meth:`from_sequence`.
    """

    def __init__(self, axes: Sequence[int], directions: Sequence[int] = (1, 1, 1),
                 zeros: Sequence[float] = (0.0, 0.0, 0.0),
                 lower: Sequence[float] = (-INF, -INF, -INF),
                 upper: Sequence[float] = (INF, INF, INF),
                 names: Sequence[str] = ("joint0", "joint1", "joint2"),
                 max_velocity: Sequence[float] = (INF, INF, INF),
                 max_acceleration: Sequence[float] = (INF, INF, INF),
                 config: GimbalConfig | None = None):
        axes = tuple(int(a) for a in axes)
        if len(axes) != 3 or any(a not in (0, 1, 2) for a in axes) or axes[0] == axes[1] \
                or axes[1] == axes[2]:
            raise InputError(f"axes: expected three of 0 (x), 1 (y), 2 (z) with no axis twice in a "
                             f"row, got {axes!r}")
        for what, v in (("directions", directions), ("zeros", zeros), ("lower", lower),
                        ("upper", upper), ("names", names), ("max_velocity", max_velocity),
                        ("max_acceleration", max_acceleration)):
            if len(v) != 3:
                raise InputError(f"{what}: expected 3 values (one per joint, base → payload), got {len(v)}")
        if any(d not in (1, -1) for d in directions):
            raise InputError(f"directions: expected +1 or -1 per joint, got {tuple(directions)!r}")
        for n in range(3):
            if not (lower[n] < upper[n]) or math.isnan(lower[n]) or math.isnan(upper[n]):
                raise InputError(f"limits of joint {n} ({names[n]}): min ({lower[n]}) must be below "
                                 f"max ({upper[n]})")
            if not (max_velocity[n] > 0 and max_acceleration[n] > 0):
                raise InputError(f"joint {n} ({names[n]}): max velocity and acceleration must be > 0")
        self.axes: tuple[int, int, int] = axes  # type: ignore[assignment]
        self.sequence: str = "".join("XYZ"[a] for a in axes)
        self.directions: tuple[int, int, int] = tuple(int(d) for d in directions)  # type: ignore
        self.zeros: tuple[float, float, float] = tuple(float(z) for z in zeros)  # type: ignore
        self.lower: tuple[float, float, float] = tuple(float(x) for x in lower)  # type: ignore
        self.upper: tuple[float, float, float] = tuple(float(x) for x in upper)  # type: ignore
        self.names: tuple[str, str, str] = tuple(str(x) for x in names)  # type: ignore
        self.max_velocity: Array = np.array(max_velocity, dtype=float)
        self.max_acceleration: Array = np.array(max_acceleration, dtype=float)
        self.config = config
        self.symmetric: bool = axes[0] == axes[2]
        # geometric limits on θ = s (q − z)
        glo, ghi = [], []
        for n in range(3):
            s, z = self.directions[n], self.zeros[n]
            if s > 0:
                glo.append(self.lower[n] - z)
                ghi.append(self.upper[n] - z)
            else:
                glo.append(z - self.upper[n])
                ghi.append(z - self.lower[n])
        self._glo: tuple[float, float, float] = tuple(glo)  # type: ignore[assignment]
        self._ghi: tuple[float, float, float] = tuple(ghi)  # type: ignore[assignment]
        # Bernardes–Viollet constants (extrinsic order = reversed intrinsic axes)
        i, j = axes[2], axes[1]
        k = 3 - i - j if self.symmetric else axes[0]
        self._I, self._J, self._K = 1 + i, 1 + j, 1 + k
        self._bv_sign = (i - j) * (j - k) * (k - i) // 2
        a0, a1, a2 = axes
        # parity a0·(a1 × a2) of a Tait-Bryan sequence
        self._eps = (a0 - a1) * (a1 - a2) * (a2 - a0) // 2 if not self.symmetric else 0
        self._rest = tuple(min(max(0.0, self.lower[n]), self.upper[n]) for n in range(3))
        self._fast = self._make_fast()
        # the control loop calls solve_quat every cycle: skip the method layer
        self.solve_quat = self._fast  # type: ignore[method-assign]

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_config(cls, config: str | Path | GimbalConfig) -> "Gimbal":
        """A gimbal from a :class:`GimbalConfig` or the path of a TOML config."""
        cfg = config if isinstance(config, GimbalConfig) else load_config(config)
        js = cfg.joints
        return cls(tuple(j.axis_index for j in js), tuple(j.direction for j in js),
                   tuple(j.zero for j in js), tuple(j.min for j in js), tuple(j.max for j in js),
                   tuple(j.name for j in js), tuple(j.max_velocity for j in js),
                   tuple(j.max_acceleration for j in js), config=cfg)

    @classmethod
    def from_sequence(cls, seq: str, limits_deg: Sequence[tuple[float, float]] | None = None,
                      directions: Sequence[int] | None = None,
                      offsets_deg: Sequence[float] | None = None,
                      names: Sequence[str] | None = None,
                      max_velocity_deg_s: Sequence[float] | None = None,
                      max_acceleration_deg_s2: Sequence[float] | None = None) -> "Gimbal":
        """A gimbal whose joints turn about the axes of Euler sequence ``seq``.

        ``seq`` intrinsic (``"ZYX"``) names the joint axes base → payload; an
        extrinsic one (``"xyz"``) is taken as the reversed intrinsic sequence
        (``"ZYX"``). ``limits_deg`` are ``(min, max)`` per joint in degrees of the
        servo angle (None: unlimited); ``offsets_deg`` are zero offsets; all per
        joint base → payload.
        """
        so3.check_seq(seq)
        s = seq if seq.isupper() else seq[::-1].upper()
        axes = tuple("XYZ".index(c) for c in s)
        d = math.pi / 180.0
        if limits_deg is None:
            lo, hi = (-INF,) * 3, (INF,) * 3
        else:
            if len(limits_deg) != 3 or any(len(x) != 2 for x in limits_deg):
                raise InputError("limits_deg: expected three (min, max) pairs in degrees")
            lo = tuple(float(x[0]) * d for x in limits_deg)
            hi = tuple(float(x[1]) * d for x in limits_deg)
        zeros = (0.0,) * 3 if offsets_deg is None else tuple(float(x) * d for x in offsets_deg)
        names = tuple(names) if names is not None else tuple(f"{c.lower()}{n}" for n, c in enumerate(s))
        vel = (INF,) * 3 if max_velocity_deg_s is None else tuple(float(x) * d for x in max_velocity_deg_s)
        acc = (INF,) * 3 if max_acceleration_deg_s2 is None else \
            tuple(float(x) * d for x in max_acceleration_deg_s2)
        return cls(axes, directions if directions is not None else (1, 1, 1), zeros, lo, hi, names,
                   vel, acc)

    def __repr__(self) -> str:
        lim = ", ".join(f"{n}[{_deg(a)}, {_deg(b)}]" for n, a, b in zip(self.names, self.lower, self.upper))
        return f"Gimbal({self.sequence}: {lim})"

    @property
    def rest(self) -> tuple[float, float, float]:
        """Joint state assumed when no previous one is given: q = 0 (servo centre) clipped to limits."""
        return self._rest  # type: ignore[return-value]

    @property
    def limits(self) -> Array:
        """(3, 2) array of (min, max) servo angles, rad."""
        return np.array([self.lower, self.upper])

    # ------------------------------------------------------------------ forward kinematics

    def _theta(self, q: ArrayLike) -> Array:
        a = np.asarray(q, dtype=np.float64)
        if a.shape[-1:] != (3,):
            raise InputError(f"q: expected joint angles of shape (..., 3), got {a.shape}")
        if not np.isfinite(a).all():
            raise InputError("q: joint angles contain NaN or infinite values")
        return (a - np.array(self.zeros)) * np.array(self.directions, dtype=float)

    def fk(self, q: ArrayLike) -> Array:
        """Rotation matrices ``(..., 3, 3)`` of joint angles ``(..., 3)`` (rad)."""
        th = self._theta(q)
        m = [so3.axis_rotation(self.axes[n], th[..., n]) for n in range(3)]
        return m[0] @ m[1] @ m[2]

    def fk_quat(self, q: ArrayLike) -> Array:
        """Unit quaternions ``(..., 4)`` (w, x, y, z; w ≥ 0) of joint angles ``(..., 3)`` (rad)."""
        th = self._theta(q)
        h = 0.5 * th
        c, s = np.cos(h), np.sin(h)
        out = np.zeros(th.shape[:-1] + (4,))
        out[..., 0] = c[..., 0]
        out[..., 1 + self.axes[0]] = s[..., 0]
        for n in (1, 2):
            e = np.zeros_like(out)
            e[..., 0] = c[..., n]
            e[..., 1 + self.axes[n]] = s[..., n]
            out = so3.quat_multiply(out, e)
        return out * np.where(out[..., 0] < 0, -1.0, 1.0)[..., None]

    def fk_quat_scalar(self, q: Sequence[float]) -> tuple[float, float, float, float]:
        """One quaternion (w, x, y, z; w ≥ 0) of one joint state (rad), plain ``math``."""
        out = [1.0, 0.0, 0.0, 0.0]
        for n in range(3):
            h = 0.5 * self.directions[n] * (q[n] - self.zeros[n])
            e = [math.cos(h), 0.0, 0.0, 0.0]
            e[1 + self.axes[n]] = math.sin(h)
            out = list(so3.scalar.quat_multiply(tuple(out), tuple(e)))  # type: ignore[arg-type]
        if out[0] < 0:
            out = [-x for x in out]
        return tuple(out)  # type: ignore[return-value]

    def singularity_distance(self, q: ArrayLike) -> Array:
        """δ (rad, in [0, π/2]): angle between the first and the (moved) third joint axis
        lines of joint states ``(..., 3)``; 0 at gimbal lock."""
        th1 = self._theta(q)[..., 1]
        x = np.abs(np.cos(th1)) if not self.symmetric else np.abs(np.sin(th1))
        return np.arcsin(np.minimum(x, 1.0))

    def jacobian(self, q: ArrayLike) -> Array:
        """Spatial Jacobian (3, 3) at one joint state: column i is the base-frame axis of
        joint i times its direction, so ω = J · q̇ (rad/s)."""
        th = self._theta(q).reshape(3)
        cols = []
        R = np.eye(3)
        for n in range(3):
            e = np.zeros(3)
            e[self.axes[n]] = 1.0
            cols.append(R @ e * self.directions[n])
            R = R @ so3.axis_rotation(self.axes[n], th[n])
        return np.stack(cols, axis=1)

    def joint_rates(self, q: ArrayLike, omega: ArrayLike) -> Array:
        """Joint velocities (3,) rad/s producing base-frame angular velocity ``omega`` at
        state ``q`` (least squares at exact lock)."""
        return np.linalg.lstsq(self.jacobian(q), np.asarray(omega, dtype=float), rcond=1e-15)[0]

    # ------------------------------------------------------------------ decomposition (scalar)

    def _stateless(self, w: float, x: float, y: float, z: float
                   ) -> tuple[float, float, float, float, int]:
        """(θ0, θ1, θ2, δ, σ): one solution (Bernardes–Viollet), lock distance δ, lock sign σ."""
        q = (w, x, y, z)
        qi, qj, qk = q[self._I], q[self._J], q[self._K]
        if self.symmetric:
            a, b, c, d = w, qi, qj, qk * self._bv_sign
        else:
            ks = qk * self._bv_sign
            a, b, c, d = w - qj, qi + ks, qj + w, ks - qi
        hab = _hypot(a, b)
        hcd = _hypot(c, d)
        mid = 2.0 * _atan2(hcd, hab)
        hs = _atan2(b, a)
        hd = _atan2(d, c)
        if hab < hcd:
            delta = 2.0 * _atan2(hab, hcd)
        else:
            delta = 2.0 * _atan2(hcd, hab)
        if self.symmetric:
            sigma = 1 if hcd < hab else -1
            return hs + hd, mid, hs - hd, delta, sigma
        sigma = self._eps if hcd > hab else -self._eps
        return (hs + hd) * self._bv_sign, mid - HALF_PI, hs - hd, delta, sigma

    @staticmethod
    def _rep(x: float, p: float, lo: float, hi: float) -> float | None:
        """The 2π repetition of angle x inside [lo, hi] nearest p (None if there is none);
        within LIMIT_SLACK beyond a limit counts as on it."""
        y = x + TWO_PI * _floor((p - x) * INV_TWO_PI + 0.5)
        if y > hi:
            y -= TWO_PI * math.ceil((y - hi - LIMIT_SLACK) * INV_TWO_PI)
            if y > hi + LIMIT_SLACK:
                y -= TWO_PI
            if y > hi:
                y = hi
            return y if y >= lo - LIMIT_SLACK else None
        if y < lo:
            y += TWO_PI * math.ceil((lo - LIMIT_SLACK - y) * INV_TWO_PI)
            if y < lo - LIMIT_SLACK:
                y += TWO_PI
            if y < lo:
                y = lo
            return y if y <= hi + LIMIT_SLACK else None
        return y

    def _branches(self, e0: float, e1: float, e2: float) -> tuple[tuple[float, float, float], ...]:
        b1 = -e1 if self.symmetric else PI - e1
        return ((e0, e1, e2), (e0 + PI, b1, e2 + PI))

    def _solve_theta(self, w: float, x: float, y: float, z: float,
                     p0: float, p1: float, p2: float, index: int | None = None
                     ) -> tuple[float, float, float]:
        """Geometric angles θ nearest the previous θ (p0, p1, p2) inside the limits."""
        e0, e1, e2, delta, sigma = self._stateless(w, x, y, z)
        if delta < NEAR_LOCK:
            return self._solve_near(e0, e1, e2, delta, sigma, p0, p1, p2, index)
        lo, hi = self._glo, self._ghi
        rep = self._rep
        best = None
        best_cost = INF
        for x0, x1, x2 in self._branches(e0, e1, e2):
            m = rep(x1, p1, lo[1], hi[1])
            if m is None:
                continue
            a = rep(x0, p0, lo[0], hi[0])
            if a is None:
                continue
            c = rep(x2, p2, lo[2], hi[2])
            if c is None:
                continue
            cost = (a - p0) ** 2 + (m - p1) ** 2 + (c - p2) ** 2
            if cost < best_cost:
                best_cost, best = cost, (a, m, c)
        if best is None:
            raise self._unreachable(e0, e1, e2, (p0, p1, p2), index)
        return best

    def _solve_near(self, e0: float, e1: float, e2: float, delta: float, sigma: int,
                    p0: float, p1: float, p2: float, index: int | None) -> tuple[float, float, float]:
        """Near/at the lock: choose S = θ0 + σθ2 (2π repetitions) and F = θ0 − σθ2 within the
        window allowed by FREE_TOL, nearest the previous state, inside the limits."""
        kappa = _sin(0.5 * delta)
        wdw = FREE_TOL / kappa if kappa > 0.0 else INF
        lo, hi = self._glo, self._ghi
        if wdw < WIDE_WINDOW:
            # a narrow window: the per-joint nearest repetitions, then F slid towards F_prev
            # by at most the window (and not past a limit)
            rep = self._rep
            best_cost = INF
            best = None
            for x0, x1, x2 in self._branches(e0, e1, e2):
                m1 = rep(x1, p1, lo[1], hi[1])
                a0 = rep(x0, p0, lo[0], hi[0])
                a2 = rep(x2, p2, lo[2], hi[2])
                if m1 is None or a0 is None or a2 is None:
                    continue
                tlo = max(-wdw, 2.0 * (lo[0] - a0))
                thi = min(wdw, 2.0 * (hi[0] - a0))
                if sigma > 0:
                    tlo, thi = max(tlo, 2.0 * (a2 - hi[2])), min(thi, 2.0 * (a2 - lo[2]))
                else:
                    tlo, thi = max(tlo, 2.0 * (lo[2] - a2)), min(thi, 2.0 * (hi[2] - a2))
                t = (p0 - sigma * p2) - (a0 - sigma * a2)
                t = 0.0 if tlo > thi else min(max(t, tlo), thi)
                b0 = a0 + 0.5 * t
                b2 = a2 - 0.5 * sigma * t
                cost = (b0 - p0) ** 2 + (m1 - p1) ** 2 + (b2 - p2) ** 2
                if cost < best_cost:
                    best_cost = cost
                    best = (min(max(b0, lo[0]), hi[0]), m1, min(max(b2, lo[2]), hi[2]))
            if best is not None:
                return best
        l0, l2, h0, h2 = lo[0], lo[2], hi[0], hi[2]
        Sp = p0 + sigma * p2
        Fp = p0 - sigma * p2
        if sigma > 0:
            Smin, Smax = l0 + l2, h0 + h2
        else:
            Smin, Smax = l0 - h2, h0 - l2
        best: tuple[float, float, float] | None = None
        best_cost = INF
        for x0, x1, x2 in self._branches(e0, e1, e2):
            m1 = self._rep(x1, p1, lo[1], hi[1])
            if m1 is None:
                continue
            c1 = (m1 - p1) ** 2
            s = x0 + sigma * x2
            f = x0 - sigma * x2
            m0 = _floor((Sp - s) * INV_TWO_PI + 0.5)
            d = 0
            while True:
                dist = max(0.0, TWO_PI * (d - 0.5))
                if 0.5 * dist * dist + c1 >= best_cost:
                    break
                ms = (m0,) if d == 0 else (m0 + d, m0 - d)
                inside = False
                for m in ms:
                    S = s + TWO_PI * m
                    if S < Smin or S > Smax:
                        continue
                    inside = True
                    # F range from the box: θ0 = (S+F)/2 ∈ [l0,h0], θ2 = σ(S−F)/2 ∈ [l2,h2]
                    if sigma > 0:
                        Flo, Fhi = max(2 * l0 - S, S - 2 * h2), min(2 * h0 - S, S - 2 * l2)
                    else:
                        Flo, Fhi = max(2 * l0 - S, S + 2 * l2), min(2 * h0 - S, S + 2 * h2)
                    if Flo > Fhi:
                        continue
                    F = self._best_free(f, wdw, m, Flo, Fhi, Fp)
                    if F is None:
                        continue
                    cost = 0.5 * ((S - Sp) ** 2 + (F - Fp) ** 2) + c1
                    if cost < best_cost:
                        t0 = 0.5 * (S + F)
                        t2 = 0.5 * sigma * (S - F)
                        best_cost = cost
                        best = (min(max(t0, lo[0]), hi[0]), m1, min(max(t2, lo[2]), hi[2]))
                if not inside and (s + TWO_PI * (m0 - d) < Smin) and (s + TWO_PI * (m0 + d) > Smax):
                    break
                d += 1
                if d > 100_000:  # unbounded limits: the cost test ends the loop long before this
                    break
        if best is None:
            raise self._unreachable(e0, e1, e2, (p0, p1, p2), index)
        return best

    @staticmethod
    def _best_free(f: float, wdw: float, m: int, Flo: float, Fhi: float, Fp: float) -> float | None:
        """F in [Flo, Fhi] ∩ ⋃_{n ≡ m (mod 2)} [f + 2πn − wdw, f + 2πn + wdw], nearest Fp."""
        if wdw >= TWO_PI:
            return min(max(Fp, Flo), Fhi)
        Fc = min(max(Fp, Flo), Fhi)
        n = m + 2 * _floor(((Fc - f) * INV_TWO_PI - m) * 0.5 + 0.5)
        best, bc = None, INF
        for nn in (n - 2, n, n + 2):
            c = f + TWO_PI * nn
            a, b = max(c - wdw, Flo), min(c + wdw, Fhi)
            if a <= b:
                F = min(max(Fp, a), b)
                if (F - Fp) ** 2 < bc:
                    best, bc = F, (F - Fp) ** 2
        return best

    def _unreachable(self, e0: float, e1: float, e2: float, p: Sequence[float],
                     index: int | None) -> UnreachableError:
        """An UnreachableError naming the joint limit that blocks the nearer solution branch."""
        lo, hi = self._glo, self._ghi
        blocks = []
        for x in self._branches(e0, e1, e2):
            worst = None
            for n in range(3):
                if self._rep(x[n], p[n], lo[n], hi[n]) is not None:
                    continue
                # needed servo angle: the repetition nearest the limit interval
                th = x[n] + TWO_PI * _floor((0.5 * (lo[n] + hi[n]) - x[n]) * INV_TWO_PI + 0.5) \
                    if math.isfinite(lo[n] + hi[n]) else x[n]
                qv = self.zeros[n] + self.directions[n] * th
                excess = max(self.lower[n] - qv, qv - self.upper[n])
                if worst is None or excess > worst[0]:
                    worst = (excess, n, qv)
            if worst is None:  # blocked only jointly (outer joints at the lock)
                worst = (0.0, 0, self.zeros[0] + self.directions[0] * x[0])
            blocks.append(worst)
        blocks.sort(key=lambda b: b[0])
        parts = []
        for excess, n, qv in blocks:
            parts.append(f"{self.names[n]} would need {_deg(qv)} (limits {_deg(self.lower[n])} .. "
                         f"{_deg(self.upper[n])})")
        where = f"sample {index}: " if index is not None else ""
        joint = self.names[blocks[0][1]]
        ang = ", ".join(_deg(v) for v in (e0, e1, e2))
        return UnreachableError(
            f"{where}orientation out of reach ({self.sequence} angles {ang}): joint limit of "
            f"{joint} blocks it; {parts[0]}; the other solution branch: {parts[1]}",
            joint=joint, index=index)

    # ------------------------------------------------------------------ public single step

    def _prev_theta(self, previous: Sequence[float] | None) -> tuple[float, float, float]:
        if previous is None:
            previous = self._rest
        try:
            p0, p1, p2 = previous
            p0, p1, p2 = float(p0), float(p1), float(p2)
        except (TypeError, ValueError):
            raise InputError(f"previous: expected 3 joint angles (rad), got {previous!r}") from None
        if not (math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)):
            raise InputError(f"previous: joint angles must be finite, got {previous!r}")
        s, z = self.directions, self.zeros
        return s[0] * (p0 - z[0]), s[1] * (p1 - z[1]), s[2] * (p2 - z[2])

    def _to_q(self, t: tuple[float, float, float]) -> tuple[float, float, float]:
        s, z, lo, hi = self.directions, self.zeros, self.lower, self.upper
        # θ is inside its limits; the clamp only removes the last-bit rounding of z + sθ
        return (min(max(z[0] + s[0] * t[0], lo[0]), hi[0]),
                min(max(z[1] + s[1] * t[1], lo[1]), hi[1]),
                min(max(z[2] + s[2] * t[2], lo[2]), hi[2]))

    def solve_quat(self, q: Sequence[float], previous: Sequence[float] | None = None
                   ) -> tuple[float, float, float]:
        """Joint angles (rad) for orientation ``q`` = (w, x, y, z), nearest ``previous`` (rad).

        The control-loop fast path (plain ``math``). ``q`` need not be exactly unit
        (it is normalised implicitly); ``previous`` None means :attr:`rest`.
        Raises ``UnreachableError`` when no solution lies inside the limits.
        """
        return self._fast(q, previous)

    def _make_fast(self) -> Callable[[Sequence[float], Sequence[float] | None], tuple[float, float, float]]:
        """The scalar solver with every constant bound in a closure (no attribute look-ups)."""
        I, J, K, sg, eps, symmetric = self._I, self._J, self._K, self._bv_sign, self._eps, self.symmetric
        s0, s1, s2 = (float(x) for x in self.directions)
        z0, z1, z2 = self.zeros
        L0, L1, L2 = (x - LIMIT_SLACK for x in self._glo)
        H0, H1, H2 = (x + LIMIT_SLACK for x in self._ghi)
        ql0, ql1, ql2 = self.lower
        qh0, qh1, qh2 = self.upper
        rest = self._rest
        near = self._solve_near
        unreachable = self._unreachable
        atan2, hypot, floor = math.atan2, math.hypot, math.floor
        tp, itp, pi, hp = TWO_PI, INV_TWO_PI, PI, HALF_PI
        near_lock = NEAR_LOCK

        def fast(q: Sequence[float], previous: Sequence[float] | None = None) -> tuple[float, float, float]:
            w, x, y, z = q
            n = w * w + x * x + y * y + z * z
            if not 1e-12 < n < 1e12:
                raise InputError(f"q: expected a non-zero finite quaternion (w, x, y, z), got {tuple(q)!r}")
            p0, p1, p2 = rest if previous is None else previous
            p0 = s0 * (p0 - z0)
            p1 = s1 * (p1 - z1)
            p2 = s2 * (p2 - z2)
            qq = (w, x, y, z)
            qi, qj, qk = qq[I], qq[J], qq[K]
            if symmetric:
                a, b, c, d = w, qi, qj, qk * sg
            else:
                ks = qk * sg
                a, b, c, d = w - qj, qi + ks, qj + w, ks - qi
            hab = hypot(a, b)
            hcd = hypot(c, d)
            mid = 2.0 * atan2(hcd, hab)
            hs = atan2(b, a)
            hd = atan2(d, c)
            if symmetric:
                e0, e1, e2 = hs + hd, mid, hs - hd
                e1b = -mid
                delta = e1 if e1 < hp else pi - e1
            else:
                e0, e1, e2 = (hs + hd) * sg, mid - hp, hs - hd
                e1b = pi - e1
                delta = hp - (e1 if e1 >= 0.0 else -e1)
            if delta < near_lock:
                if hab < hcd:
                    delta = 2.0 * atan2(hab, hcd)
                else:
                    delta = 2.0 * atan2(hcd, hab)
                sigma = (1 if hcd < hab else -1) if symmetric else (eps if hcd > hab else -eps)
                t = near(e0, e1, e2, delta, sigma, p0, p1, p2, None)
                t0, t1, t2 = t
            else:
                # branch A
                best = None
                m = e1 + tp * floor((p1 - e1) * itp + 0.5)
                if not (L1 <= m <= H1):
                    m = _rep_out(m, L1, H1)
                if m is not None:
                    a0 = e0 + tp * floor((p0 - e0) * itp + 0.5)
                    if not (L0 <= a0 <= H0):
                        a0 = _rep_out(a0, L0, H0)
                    if a0 is not None:
                        a2 = e2 + tp * floor((p2 - e2) * itp + 0.5)
                        if not (L2 <= a2 <= H2):
                            a2 = _rep_out(a2, L2, H2)
                        if a2 is not None:
                            best = (a0, m, a2)
                            cost = (a0 - p0) ** 2 + (m - p1) ** 2 + (a2 - p2) ** 2
                # branch B
                m = e1b + tp * floor((p1 - e1b) * itp + 0.5)
                if not (L1 <= m <= H1):
                    m = _rep_out(m, L1, H1)
                if m is not None and (best is None or (m - p1) ** 2 < cost):
                    b0 = e0 + pi
                    b0 += tp * floor((p0 - b0) * itp + 0.5)
                    if not (L0 <= b0 <= H0):
                        b0 = _rep_out(b0, L0, H0)
                    if b0 is not None:
                        b2 = e2 + pi
                        b2 += tp * floor((p2 - b2) * itp + 0.5)
                        if not (L2 <= b2 <= H2):
                            b2 = _rep_out(b2, L2, H2)
                        if b2 is not None:
                            if best is None or (b0 - p0) ** 2 + (m - p1) ** 2 + (b2 - p2) ** 2 < cost:
                                best = (b0, m, b2)
                if best is None:
                    raise unreachable(e0, e1, e2, (p0, p1, p2), None)
                t0, t1, t2 = best
            r0 = z0 + s0 * t0
            r1 = z1 + s1 * t1
            r2 = z2 + s2 * t2
            return (ql0 if r0 < ql0 else qh0 if r0 > qh0 else r0,
                    ql1 if r1 < ql1 else qh1 if r1 > qh1 else r1,
                    ql2 if r2 < ql2 else qh2 if r2 > qh2 else r2)

        def checked(q: Sequence[float], previous: Sequence[float] | None = None) -> tuple[float, float, float]:
            try:
                return fast(q, previous)
            except GimbalError:
                raise
            except (TypeError, ValueError, OverflowError):   # NaN/inf/short previous or q
                raise InputError(f"solve_quat: expected q = (w, x, y, z) and previous = 3 finite joint "
                                 f"angles (rad), got {q!r}, {previous!r}") from None

        checked.__doc__ = Gimbal.solve_quat.__doc__
        return checked

    def solve(self, R: ArrayLike, previous: Sequence[float] | None = None, validate: bool = True
              ) -> Array:
        """Joint angles (3,) rad for rotation matrix ``R`` (3, 3), nearest ``previous``.

        ``R`` is validated (orthonormal within 1e-6, det +1) unless ``validate`` is
        False; ``previous`` None means :attr:`rest`. Raises ``UnreachableError``
        (naming the blocking joint) when no solution lies inside the limits.
        """
        try:
            if isinstance(R, np.ndarray) and R.dtype == np.float64:
                (a, b, c), (d, e, f), (g, h, i) = R.tolist()
            else:
                (a, b, c), (d, e, f), (g, h, i) = [[float(x) for x in r] for r in R]  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise InputError(f"R: expected one rotation matrix of shape (3, 3), got "
                             f"{np.shape(R)}") from None
        tol = so3.ROTATION_TOL
        err = max(abs(a * a + d * d + g * g - 1.0), abs(b * b + e * e + h * h - 1.0),
                  abs(c * c + f * f + i * i - 1.0), abs(a * b + d * e + g * h),
                  abs(a * c + d * f + g * i), abs(b * c + e * f + h * i))
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        if validate and not (err <= tol and det > 0):   # also refuses NaN
            raise InputError(f"R: not a rotation matrix (expected RᵀR = I within {tol:g} and det R = +1)")
        q = so3.scalar.matrix_to_quat(((a, b, c), (d, e, f), (g, h, i)))
        if previous is not None and validate:
            p = self._prev_theta(previous)   # validates
            previous = tuple(self.zeros[n] + self.directions[n] * p[n] for n in range(3))
        return np.array(self._fast(q, previous))

    # ------------------------------------------------------------------ paths (vectorised)

    def _stateless_array(self, Q: Array) -> tuple[list[Array], list[Array], Array]:
        """Vectorised :meth:`_stateless`: A-branch θ columns, B-branch θ columns, δ (N,).

        δ is computed from the middle angle here (absolute error ~1e-16 rad: enough to
        decide which samples are near the lock; those are redone by the scalar path).
        """
        Qt = np.ascontiguousarray(Q.T)
        w = Qt[0]
        qi, qj, qk = Qt[self._I], Qt[self._J], Qt[self._K]
        sg = self._bv_sign
        if self.symmetric:
            a, b, c, d = w, qi, qj, qk * sg if sg != 1 else qk
        else:
            ks = qk * sg
            a, b, c, d = w - qj, qi + ks, qj + w, ks - qi
        hab = np.sqrt(a * a + b * b)
        hcd = np.sqrt(c * c + d * d)
        mid = np.arctan2(hcd, hab)
        mid *= 2.0
        hs = np.arctan2(b, a)
        hd = np.arctan2(d, c)
        e0 = hs + hd
        e2 = hs - hd
        if self.symmetric:
            delta = np.minimum(mid, PI - mid)
            b1 = -mid
        else:
            if sg != 1:
                e0 *= sg
            mid -= HALF_PI
            delta = HALF_PI - np.abs(mid)
            b1 = PI - mid
        return [e0, mid, e2], [e0 + PI, b1, e2 + PI], delta

    def solve_path_quat(self, qs: ArrayLike, q0: Sequence[float] | None = None) -> Array:
        """Joint angles (N, 3) rad for a sampled path of quaternions (N, 4) (w, x, y, z).

        The result of calling :meth:`solve_quat` on every sample in turn, starting
        from ``q0`` (None: :attr:`rest`), computed with vectorised numpy: the branch
        and 2π choices between consecutive samples are decided for all samples at
        once (they do not depend on the state), and only samples within
        :data:`NEAR_LOCK` of the lock or where a limit interferes are solved one by
        one. An ``UnreachableError`` carries the sample ``index``.
        """
        Q = np.asarray(qs, dtype=np.float64)
        if Q.ndim != 2 or Q.shape[1] != 4:
            raise InputError(f"qs: expected quaternions of shape (N, 4), got {Q.shape}")
        n2 = Q[:, 0] * Q[:, 0] + Q[:, 1] * Q[:, 1] + Q[:, 2] * Q[:, 2] + Q[:, 3] * Q[:, 3]
        bad = ~((n2 > 1e-12) & (n2 < 1e12))
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"qs: sample {i} is not a non-zero finite quaternion: {Q[i].tolist()!r}")
        N = Q.shape[0]
        out = [np.empty(N), np.empty(N), np.empty(N)]
        if N == 0:
            return np.empty((0, 3))
        A, B, delta = self._stateless_array(Q)
        P = self._prev_theta(q0)
        near = np.flatnonzero(delta < NEAR_LOCK).tolist()
        lo = [x - LIMIT_SLACK for x in self._glo]
        hi = [x + LIMIT_SLACK for x in self._ghi]
        # branch flips between consecutive samples do not depend on the state
        cost_same = np.zeros(N - 1)
        for n in range(3):
            d = A[n][1:] - A[n][:-1]
            d -= TWO_PI * np.rint(d * INV_TWO_PI)
            d *= d
            cost_same += d
        # wrap(x)² + wrap(x − π)² ≥ π²/2 for each outer joint, so cost_flip + cost_same ≥ π²:
        # a flip is possible only where cost_same ≥ π²/2
        flip = np.zeros(N - 1, dtype=bool)
        cand = np.flatnonzero(cost_same >= 0.5 * PI * PI)
        if cand.size:
            cost_flip = np.zeros(cand.size)
            for n in range(3):
                d = A[n][cand + 1] - B[n][cand]
                d -= TWO_PI * np.rint(d * INV_TWO_PI)
                cost_flip += d * d
            flip[cand] = cost_flip < cost_same[cand]
        del cost_same
        stops = near + [N]
        si = 0
        a = 0
        chunk = 256

        def step(i: int, P: tuple[float, float, float]) -> tuple[float, float, float]:
            w, x, y, z = Q[i].tolist()
            t = self._solve_theta(w, x, y, z, *P, index=i)
            out[0][i], out[1][i], out[2][i] = t
            return t

        while a < N:
            while stops[si] < a:
                si += 1
            b = stops[si]
            if a == b:  # a near-lock sample: one sequential step
                P = step(a, P)
                a += 1
                continue
            # chains grow 256, 1024, 4096 … after each sequential step, so that a path that
            # keeps meeting a limit costs O(N), not O(N²)
            b = min(b, a + chunk)
            # chain [a, b): first element nearest P among all candidates, then by continuity
            ca = cb = 0.0
            for n in range(3):
                d = A[n][a] - P[n]
                d -= TWO_PI * round(d * INV_TWO_PI)
                ca += d * d
                d = B[n][a] - P[n]
                d -= TWO_PI * round(d * INV_TWO_PI)
                cb += d * d
            start_b = cb < ca
            L = b - a
            uniform = L == 1 or not flip[a:b - 1].any()
            if not uniform:
                beta = np.empty(L, dtype=bool)
                beta[0] = start_b
                np.bitwise_xor.accumulate(flip[a:b - 1], out=beta[1:])
                if start_b:
                    np.logical_not(beta[1:], out=beta[1:])
            first_bad = L
            segs = []
            for n in range(3):
                if uniform:
                    X = (B if start_b else A)[n][a:b].copy()
                else:
                    X = np.where(beta, B[n][a:b], A[n][a:b])
                K = np.empty(L)
                K[0] = round((P[n] - X[0]) * INV_TWO_PI)
                if L > 1:
                    np.rint((X[:-1] - X[1:]) * INV_TWO_PI, out=K[1:])
                np.cumsum(K, out=K)
                K *= TWO_PI
                X += K
                segs.append(X)
                viol = (X < lo[n]) | (X > hi[n])
                if viol.any():
                    first_bad = min(first_bad, int(np.argmax(viol)))
            for n in range(3):
                out[n][a:a + first_bad] = segs[n][:first_bad]
            if first_bad:
                P = (float(segs[0][first_bad - 1]), float(segs[1][first_bad - 1]),
                     float(segs[2][first_bad - 1]))
            a += first_bad
            if first_bad < L:
                # a limit interferes at sample a: solve it sequentially, then chain again
                P = step(a, P)
                a += 1
                chunk = 256
            else:
                chunk *= 4
        # θ → q, clamped only against last-bit rounding (θ is inside its limits)
        qout = np.empty((N, 3))
        for n in range(3):
            col = out[n]
            if self.directions[n] < 0:
                np.negative(col, out=col)
            if self.zeros[n] != 0.0:
                col += self.zeros[n]
            np.clip(col, self.lower[n], self.upper[n], out=col)
            qout[:, n] = col
        return qout

    def solve_path(self, Rs: ArrayLike, q0: Sequence[float] | None = None, validate: bool = True
                   ) -> Array:
        """Joint angles (N, 3) rad for a sampled path of rotation matrices (N, 3, 3).

        Same as :meth:`solve_path_quat` on the matrices' quaternions. ``validate``
        refuses non-rotations (costs about a third of the time).
        """
        M = np.asarray(Rs, dtype=np.float64)
        if M.ndim != 3 or M.shape[1:] != (3, 3):
            raise InputError(f"Rs: expected rotation matrices of shape (N, 3, 3), got {M.shape}")
        c = np.ascontiguousarray(M.reshape(-1, 9).T)   # nine contiguous columns r00 .. r22
        if validate:
            r = c
            err = np.zeros(c.shape[1])
            for i in range(3):          # RᵀR − I, column by column
                for j in range(i, 3):
                    e = r[i] * r[j] + r[3 + i] * r[3 + j] + r[6 + i] * r[6 + j]
                    if i == j:
                        e -= 1.0
                    np.maximum(err, np.abs(e), out=err)
            det = (r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
                   + r[2] * (r[3] * r[7] - r[4] * r[6]))
            bad = ~((err <= so3.ROTATION_TOL) & (det > 0))
            if bad.any():
                i = int(np.argmax(bad))
                raise InputError(f"Rs: sample {i} is not a rotation matrix (expected RᵀR = I within "
                                 f"{so3.ROTATION_TOL:g} and det R = +1)")
        return self.solve_path_quat(_matrix_to_quat_fast(c), q0)


def _matrix_to_quat_fast(c: Array) -> Array:
    """Quaternions (N, 4) of rotation matrices given as nine columns (9, N) (r00, r01, …, r22).

    Shepperd's method; the sign is not normalised (the decomposition ignores it).
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = c
    tr = r00 + r11 + r22
    s21 = r21 - r12
    s02 = r02 - r20
    s10 = r10 - r01
    Q = np.empty((c.shape[1], 4))
    Q[:, 0] = 1.0 + tr
    Q[:, 1] = s21
    Q[:, 2] = s02
    Q[:, 3] = s10
    m = np.maximum(np.maximum(r00, r11), r22)
    other = np.flatnonzero(m > tr)
    if other.size:
        o = other
        x00, x11, x22 = r00[o], r11[o], r22[o]
        a01, a02, a12 = r01[o] + r10[o], r02[o] + r20[o], r12[o] + r21[o]
        c0 = (x00 >= x11) & (x00 >= x22)
        c1 = ~c0 & (x11 >= x22)
        c2 = ~c0 & ~c1
        sub = np.empty((o.size, 4))
        sub[c0] = np.stack([s21[o][c0], 1 + x00[c0] - x11[c0] - x22[c0], a01[c0], a02[c0]], axis=1)
        sub[c1] = np.stack([s02[o][c1], a01[c1], 1 - x00[c1] + x11[c1] - x22[c1], a12[c1]], axis=1)
        sub[c2] = np.stack([s10[o][c2], a02[c2], a12[c2], 1 - x00[c2] - x11[c2] + x22[c2]], axis=1)
        Q[o] = sub
    return Q


# --------------------------------------------------------------------------- feasibility

#: a keyhole passage is reported where the path comes within this angle (rad) of the lock
KEYHOLE_DELTA = math.radians(10.0)
_LIMIT_RTOL = 1e-9


@dataclass(frozen=True)
class JointPeak:
    """Peak demand on one joint over a sampled path (rad, rad/s, rad/s², s)."""

    joint: str
    velocity: float
    velocity_time: float
    velocity_limit: float
    acceleration: float
    acceleration_time: float
    acceleration_limit: float
    min_angle: float
    max_angle: float
    angle_limits: tuple[float, float]

    @property
    def velocity_ratio(self) -> float:
        return self.velocity / self.velocity_limit

    @property
    def acceleration_ratio(self) -> float:
        return self.acceleration / self.acceleration_limit


@dataclass(frozen=True)
class Violation:
    """One interval where a joint exceeds a limit: ``kind`` is "velocity",
    "acceleration" or "position"; ``peak`` and ``limit`` in rad/s, rad/s² or rad;
    ``ratio`` = peak / limit (position: peak is the worst angle, ratio the excess in rad)."""

    joint: str
    kind: str
    t_start: float
    t_end: float
    time: float
    peak: float
    limit: float
    ratio: float


@dataclass(frozen=True)
class Keyhole:
    """A passage near gimbal lock: the continuous path's closest approach ``delta`` (rad) at
    ``time`` (s) (quadratic fit through the three samples around the nearest one), the path's
    angular speed there (rad/s), the first joint's speed the continuous path needs there,
    ``predicted_speed`` (rad/s: path speed / sin δ for a path passing by the lock, small for
    one heading straight through it), and the peak outer-joint speed between the samples of
    the passage, ``peak_speed`` (rad/s). ``feasible`` judges the sampled peak (what the
    servos are sent)."""

    time: float
    t_start: float
    t_end: float
    delta: float
    path_speed: float
    predicted_speed: float
    peak_speed: float
    joint: str          # "<first>/<third>": the outer joints that swing
    speed_limit: float

    @property
    def feasible(self) -> bool:
        return self.peak_speed <= self.speed_limit * (1 + _LIMIT_RTOL)


@dataclass(frozen=True)
class Jump:
    """A discontinuity of the joint path between two samples at ``t_from`` and ``t_to`` (s):
    ``joint`` moves ``step`` rad while the orientation moves only ``orientation_step`` rad
    (far more than the keyhole law allows): a limit forced another solution branch."""

    t_from: float
    t_to: float
    joint: str
    step: float
    orientation_step: float


@dataclass(frozen=True)
class Report:
    """Feasibility of a timed joint path (see :func:`check_path`). ``ok``: playable as is."""

    duration: float
    samples: int
    peaks: tuple[JointPeak, ...]
    violations: tuple[Violation, ...]
    keyholes: tuple[Keyhole, ...]
    unreachable: str | None = None
    unreachable_time: float | None = None
    unreachable_joint: str | None = None
    jumps: tuple[Jump, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.unreachable is None and not self.violations and not self.jumps

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; angles in degrees (``*_deg``), times in seconds."""
        d = math.degrees
        return {
            "verdict": "playable" if self.ok else ("unreachable" if self.unreachable else "infeasible"),
            "ok": self.ok,
            "duration_s": self.duration,
            "samples": self.samples,
            "unreachable": None if self.unreachable is None else {
                "message": self.unreachable, "time_s": self.unreachable_time,
                "joint": self.unreachable_joint},
            "joints": [{
                "joint": p.joint,
                "peak_velocity_deg_s": d(p.velocity), "at_s": p.velocity_time,
                "velocity_limit_deg_s": d(p.velocity_limit),
                "peak_acceleration_deg_s2": d(p.acceleration), "acceleration_at_s": p.acceleration_time,
                "acceleration_limit_deg_s2": d(p.acceleration_limit),
                "min_deg": d(p.min_angle), "max_deg": d(p.max_angle),
                "limits_deg": [d(p.angle_limits[0]), d(p.angle_limits[1])],
            } for p in self.peaks],
            "violations": [{
                "joint": v.joint, "kind": v.kind, "from_s": v.t_start, "to_s": v.t_end, "at_s": v.time,
                "peak": d(v.peak), "limit": d(v.limit), "ratio": v.ratio,
                "unit": {"velocity": "deg/s", "acceleration": "deg/s^2", "position": "deg"}[v.kind],
            } for v in self.violations],
            "jumps": [{
                "from_s": j.t_from, "to_s": j.t_to, "joint": j.joint, "step_deg": d(j.step),
                "orientation_step_deg": d(j.orientation_step)} for j in self.jumps],
            "keyholes": [{
                "at_s": k.time, "from_s": k.t_start, "to_s": k.t_end, "delta_deg": d(k.delta),
                "path_speed_deg_s": d(k.path_speed), "predicted_joint_speed_deg_s": d(k.predicted_speed),
                "peak_joint_speed_deg_s": d(k.peak_speed), "joint": k.joint,
                "speed_limit_deg_s": d(k.speed_limit), "feasible": k.feasible,
            } for k in self.keyholes],
            **self.extra,
        }

    def summary(self) -> str:
        """Human-readable lines (degrees)."""
        d = math.degrees
        lines = []
        if self.unreachable:
            lines.append(f"unreachable: {self.unreachable}")
        for p in self.peaks:
            lines.append(
                f"{p.joint:>8}: {d(p.min_angle):8.2f} .. {d(p.max_angle):8.2f} deg "
                f"(limits {d(p.angle_limits[0]):.1f} .. {d(p.angle_limits[1]):.1f}); "
                f"peak velocity {d(p.velocity):9.2f} deg/s at {p.velocity_time:.3f} s "
                f"({100 * p.velocity_ratio:.0f} % of {d(p.velocity_limit):.0f}); "
                f"peak acceleration {d(p.acceleration):10.1f} deg/s² at {p.acceleration_time:.3f} s "
                f"({100 * p.acceleration_ratio:.0f} % of {d(p.acceleration_limit):.0f})")
        for k in self.keyholes:
            lines.append(
                f"keyhole at {k.time:.3f} s: δ = {d(k.delta):.3f} deg from lock, path speed "
                f"{d(k.path_speed):.1f} deg/s → {k.joint} turn at ≈ {d(k.predicted_speed):.0f} deg/s "
                f"(sampled peak {d(k.peak_speed):.0f}, limit {d(k.speed_limit):.0f})"
                + ("" if k.feasible else "  EXCEEDS THE LIMIT"))
        for j in self.jumps:
            lines.append(f"discontinuity between {j.t_from:.3f} and {j.t_to:.3f} s: {j.joint} jumps "
                         f"{d(j.step):.1f} deg for an orientation step of {d(j.orientation_step):.3f} deg "
                         "(a joint limit forces another solution branch; retiming cannot fix this)")
        for v in self.violations:
            unit = {"velocity": "deg/s", "acceleration": "deg/s²", "position": "deg"}[v.kind]
            lines.append(f"infeasible: {v.joint} {v.kind} {d(v.peak):.1f} {unit} > limit "
                         f"{d(v.limit):.1f} from {v.t_start:.3f} to {v.t_end:.3f} s "
                         f"(worst at {v.time:.3f} s, {v.ratio:.2f}×)")
        verdict = "playable as is" if self.ok else \
            ("NOT playable: unreachable" if self.unreachable else "NOT playable: exceeds joint limits")
        lines.append(f"verdict: {verdict}")
        return "\n".join(lines)


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end) index pairs of the True runs of a 1-D mask."""
    if not mask.any():
        return []
    m = np.concatenate(([False], mask, [False]))
    edges = np.flatnonzero(m[1:] != m[:-1])
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def _closest_approach(gimbal: Gimbal, t3: Array, J3: Array) -> tuple[float, float, float]:
    """Closest approach of the continuous path to the lock around three samples.

    The lock is the third joint axis u = R·e(a2) (fixed in the payload) lining up with the
    first, e(a0) (fixed in the base). The components p of u across e(a0) (|p| = sin δ) are
    fitted by a quadratic in t through the three samples; returns the time (s) and angle δ
    (rad) of the smallest |p| between the outer samples, and the first joint's speed there,
    |p × ṗ| / |p|² (rad/s: the azimuth rate of u about e(a0), which the first joint must
    follow; path speed / sin δ for a pass-by, finite for a path straight through).
    """
    a0, a2 = gimbal.axes[0], gimbal.axes[2]
    b, c = [n for n in range(3) if n != a0]
    U = gimbal.fk(J3)[:, :, a2]
    P = U[:, [b, c]]
    ta, tb, tc = (float(x) for x in t3)
    # Lagrange quadratic through (ta, tb, tc), evaluated densely between ta and tc
    ts = np.linspace(ta, tc, 2001)
    la = (ts - tb) * (ts - tc) / ((ta - tb) * (ta - tc))
    lb = (ts - ta) * (ts - tc) / ((tb - ta) * (tb - tc))
    lc = (ts - ta) * (ts - tb) / ((tc - ta) * (tc - tb))
    da = ((ts - tb) + (ts - tc)) / ((ta - tb) * (ta - tc))
    db = ((ts - ta) + (ts - tc)) / ((tb - ta) * (tb - tc))
    dc = ((ts - ta) + (ts - tb)) / ((tc - ta) * (tc - tb))
    p = la[:, None] * P[0] + lb[:, None] * P[1] + lc[:, None] * P[2]
    pd = da[:, None] * P[0] + db[:, None] * P[1] + dc[:, None] * P[2]
    r2 = np.einsum("ij,ij->i", p, p)
    i = int(np.argmin(r2))
    cross = np.abs(p[:, 0] * pd[:, 1] - p[:, 1] * pd[:, 0])
    ok = r2 > 1e-18
    if ok[i]:
        rate = float(cross[i] / r2[i])
    elif ok.any():   # straight through the lock: the limit beside it
        j = np.flatnonzero(ok)
        rate = float((cross[j] / r2[j])[np.argmin(np.abs(j - i))])
    else:
        rate = 0.0
    return float(ts[i]), float(math.asin(min(1.0, math.sqrt(float(r2[i]))))), rate


def _omega(gimbal: Gimbal, qa: Array, qb: Array, dt: float) -> Array:
    """Base-frame angular velocity (rad/s) carrying fk(qa) to fk(qb) in dt."""
    Ra, Rb = gimbal.fk(qa), gimbal.fk(qb)
    return so3.matrix_to_rotvec(Rb @ Ra.T, validate=False) / dt


def path_speed(gimbal: Gimbal, times: ArrayLike, joints: ArrayLike) -> Array:
    """Angular speed (rad/s, (N−1,)) of the orientation between consecutive samples."""
    t = np.asarray(times, dtype=float)
    Q = gimbal.fk_quat(joints)
    return so3.quat_distance(Q[:-1], Q[1:]) / np.diff(t)


def check_path(gimbal: Gimbal, times: ArrayLike, joints: ArrayLike) -> Report:
    """Feasibility of a sampled joint path: times (N,) s, joints (N, 3) rad.

    Velocities are the finite differences between samples (at the midpoints),
    accelerations the differences of those (at the inner samples): the demand at
    the sampled rate, compared with each joint's ``max_velocity`` and
    ``max_acceleration``. Also reports angles against the position limits and
    the keyhole passages (closest approaches within ``KEYHOLE_DELTA`` of the lock).
    """
    t = np.asarray(times, dtype=float).reshape(-1)
    J = np.asarray(joints, dtype=float)
    if J.ndim != 2 or J.shape != (len(t), 3):
        raise InputError(f"joints: expected shape ({len(t)}, 3) for {len(t)} times, got {J.shape}")
    if len(t) and not (np.isfinite(t).all() and np.isfinite(J).all()):
        raise InputError("times/joints: contain NaN or infinite values")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise InputError(f"times: must increase strictly; sample {i} at {t[i]!r} s follows {t[i - 1]!r} s")
    names = gimbal.names
    peaks, viol = [], []
    if len(t) >= 2:
        dt = np.diff(t)
        V = np.diff(J, axis=0) / dt[:, None]
        tv = 0.5 * (t[1:] + t[:-1])
    else:
        V, tv = np.zeros((0, 3)), np.zeros(0)
    if len(t) >= 3:
        Acc = np.diff(V, axis=0) / np.diff(tv)[:, None]
        ta = t[1:-1]
    else:
        Acc, ta = np.zeros((0, 3)), np.zeros(0)
    for n in range(3):
        vlim, alim = float(gimbal.max_velocity[n]), float(gimbal.max_acceleration[n])
        lo, hi = gimbal.lower[n], gimbal.upper[n]
        v = np.abs(V[:, n])
        a = np.abs(Acc[:, n])
        iv = int(np.argmax(v)) if len(v) else 0
        ia = int(np.argmax(a)) if len(a) else 0
        peaks.append(JointPeak(
            names[n], float(v[iv]) if len(v) else 0.0, float(tv[iv]) if len(v) else 0.0, vlim,
            float(a[ia]) if len(a) else 0.0, float(ta[ia]) if len(a) else 0.0, alim,
            float(J[:, n].min()) if len(t) else 0.0, float(J[:, n].max()) if len(t) else 0.0, (lo, hi)))
        for kind, x, tt, lim in (("velocity", v, tv, vlim), ("acceleration", a, ta, alim)):
            for s, e in _runs(x > lim * (1 + _LIMIT_RTOL)):
                k = s + int(np.argmax(x[s:e]))
                viol.append(Violation(names[n], kind, float(tt[s]), float(tt[e - 1]), float(tt[k]),
                                      float(x[k]), lim, float(x[k] / lim)))
        out = (J[:, n] < lo - 1e-12) | (J[:, n] > hi + 1e-12)
        for s, e in _runs(out):
            seg = J[s:e, n]
            k = s + int(np.argmax(np.maximum(lo - seg, seg - hi)))
            ex = max(lo - J[k, n], J[k, n] - hi)
            viol.append(Violation(names[n], "position", float(t[s]), float(t[e - 1]), float(t[k]),
                                  float(J[k, n]), hi if J[k, n] > hi else lo, float(ex)))
    keyholes = []
    delta = gimbal.singularity_distance(J) if len(t) else np.zeros(0)
    if len(t) >= 3:
        w = path_speed(gimbal, t, J)
        outer = np.maximum(np.abs(V[:, 0]), np.abs(V[:, 2]))
        for s, e in _runs(delta < KEYHOLE_DELTA):
            k = min(max(s + int(np.argmin(delta[s:e])), 1), len(t) - 2)
            ws = 0.5 * float(w[k - 1] + w[k])
            tk, dk, need = _closest_approach(gimbal, t[k - 1:k + 2], J[k - 1:k + 2])
            vs, ve = max(s - 1, 0), min(e, len(V))
            pk = float(outer[vs:ve].max()) if ve > vs else 0.0
            keyholes.append(Keyhole(tk, float(t[s]), float(t[e - 1]), dk, ws, need, pk,
                                    f"{names[0]}/{names[2]}",
                                    float(min(gimbal.max_velocity[0], gimbal.max_velocity[2]))))
    viol.sort(key=lambda v: (v.t_start, v.joint))
    jumps = []
    if len(t) >= 2:
        # a keyhole swing obeys joint step ≲ orientation step / sin δ; a jump does not
        steps = np.abs(np.diff(J, axis=0))
        big = steps.max(axis=1) > JUMP
        if big.any():
            Qf = gimbal.fk_quat(J)
            sd = np.sin(np.maximum(np.maximum(delta[:-1], delta[1:]), 1e-300))
            for i in np.flatnonzero(big).tolist():
                ost = float(so3.quat_distance(Qf[i], Qf[i + 1]))
                n = int(np.argmax(steps[i]))
                if steps[i, n] > 4.0 * ost / sd[i] + 1e-9:
                    jumps.append(Jump(float(t[i]), float(t[i + 1]), names[n], float(J[i + 1, n] - J[i, n]),
                                      ost))
    return Report(float(t[-1] - t[0]) if len(t) else 0.0, len(t), tuple(peaks), tuple(viol),
                  tuple(keyholes), jumps=tuple(jumps))


# --------------------------------------------------------------------------- retiming

@dataclass(frozen=True)
class Retimed:
    """A retimed path: new sample ``times`` (s, from 0), the original path times ``tau``
    they map to, ``quats`` and ``joints`` (rad) at those samples, the ``time_added`` (s)
    and the feasibility ``report`` of the result."""

    times: Array
    tau: Array
    quats: Array
    joints: Array
    duration: float
    original_duration: float
    report: Report

    @property
    def time_added(self) -> float:
        return self.duration - self.original_duration


JUMP = 0.5   # rad: a joint step that does not shrink under refinement is a jump
REFINE_STEP = math.radians(0.25)   # rad: largest joint step between retiming grid points


def find_jumps(gimbal: Gimbal, orientation: Callable[[Array], Array], times: ArrayLike,
               joints: ArrayLike) -> tuple[Jump, ...]:
    """Discontinuities of a solved path, found with the continuous path ``orientation(t)``
    (t array in s → quaternions (…, 4)) at the sample ``times`` (N,) of ``joints`` (N, 3).

    A keyhole swing shrinks when its interval is bisected; a jump (a limit forcing another
    solution branch) does not: each step larger than JUMP rad is bisected up to 40 times.
    """
    tau = np.asarray(times, dtype=float)
    J = np.asarray(joints, dtype=float)
    out = []

    def at(x: float) -> tuple[float, ...]:
        return tuple(orientation(np.array([x]))[0].tolist())

    steps = np.abs(np.diff(J, axis=0)).max(axis=1)
    for i in np.flatnonzero(steps > JUMP).tolist():
        a, b = float(tau[i]), float(tau[i + 1])
        qa = tuple(J[i].tolist())
        for _ in range(40):
            m = 0.5 * (a + b)
            qm = gimbal.solve_quat(at(m), qa)
            qb = gimbal.solve_quat(at(b), qm)
            if max(abs(x - y) for x, y in zip(qm, qa)) > max(abs(x - y) for x, y in zip(qb, qm)):
                b = m
            else:
                a, qa = m, qm
            qb = gimbal.solve_quat(at(b), qa)
            if max(abs(x - y) for x, y in zip(qb, qa)) <= JUMP:
                break
        else:
            n = int(np.argmax(np.abs(np.array(qb) - np.array(qa))))
            ost = float(so3.quat_distance(np.array(at(a)), np.array(at(b))))
            out.append(Jump(a, b, gimbal.names[n], float(qb[n] - qa[n]), ost))
    return tuple(out)


def _refuse_jumps(gimbal: Gimbal, orientation: Callable[[Array], Array], tau: Array, J: Array) -> None:
    """Raise InfeasibleError where the joint path is discontinuous (see :func:`find_jumps`)."""
    jumps = find_jumps(gimbal, orientation, tau, J)
    if jumps:
        j = jumps[0]
        raise InfeasibleError(
            f"the joint path jumps at t = {j.t_from:.6f} s: {j.joint} must turn "
            f"{math.degrees(j.step):.1f}° at once because a joint limit blocks the "
            "continuous solution; no time law can fix that"
            + (f" ({len(jumps) - 1} more jumps)" if len(jumps) > 1 else ""))


def retime(gimbal: Gimbal, orientation: Callable[[Array], Array], duration: float, rate_hz: float,
           q0: Sequence[float] | None = None, *, margin: float = 0.97, oversample: int = 8,
           max_iter: int = 12) -> Retimed:
    """Slow the time law of a path down locally so every joint respects its limits.

    ``orientation(τ)`` maps original times τ ∈ [0, duration] (array, s) to unit
    quaternions (…, 4); the result is sampled at ``rate_hz`` in the new time.
    The path itself (the orientations, hence the joint path) is unchanged; only
    the speed along it, ṡ = dτ/dt ≤ 1, is lowered where a joint would exceed
    ``margin`` × its velocity limit (ṡ ≤ v_max/|q'|), its acceleration limit
    (q''ṡ² within half the budget, the slope of ṡ² bounded by the other half:
    |d(ṡ²)/dτ| ≤ a_max/|q'|). The result is checked at the sampled rate and, where
    it still exceeds a limit, slowed further (at most ``max_iter`` passes);
    ``InfeasibleError`` (with the last report) if that does not converge.
    """
    T = float(duration)
    rate = float(rate_hz)
    if not (math.isfinite(T) and T > 0):
        raise InputError(f"duration: expected a positive number of seconds, got {duration!r}")
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"rate_hz: expected a positive number, got {rate_hz!r}")
    # dense grid in original time for the derivatives along the path
    n = max(int(math.ceil(T * rate * oversample)), 16)
    tau = np.linspace(0.0, T, n + 1)
    Jd = gimbal.solve_path_quat(orientation(tau), q0)
    _refuse_jumps(gimbal, orientation, tau, Jd)
    # refine where the joints move fast along the path (keyholes): ≤ REFINE_STEP per interval
    steps = np.abs(np.diff(Jd, axis=0)).max(axis=1)
    sub = np.minimum(np.ceil(steps / REFINE_STEP), 4096).astype(int)
    sub = np.maximum(sub, 1)
    if sub.max() > 1:
        starts = np.repeat(tau[:-1], sub)
        width = np.repeat(np.diff(tau) / sub, sub)
        first = np.repeat(np.cumsum(sub) - sub, sub)
        frac = np.arange(int(sub.sum())) - first
        tau = np.append(starts + frac * width, T)
        Jd = gimbal.solve_path_quat(orientation(tau), q0)
    n = len(tau) - 1
    d1 = np.gradient(Jd, tau, axis=0)
    d2 = np.gradient(d1, tau, axis=0)
    vmax = gimbal.max_velocity * margin
    amax = gimbal.max_acceleration * margin
    with np.errstate(divide="ignore"):
        cap = np.minimum(1.0, np.min((vmax / np.abs(d1)) ** 2, axis=1))
        cap = np.minimum(cap, np.min(0.5 * amax / np.abs(d2), axis=1))
        slope = np.min(amax / np.abs(d1), axis=1)       # bound on |d(ṡ²)/dτ|
    slope = np.minimum(slope[1:], slope[:-1])
    dtau = np.diff(tau)
    scale = np.ones(n + 1)
    last: Report | None = None
    for _ in range(max_iter):
        x = (cap * scale).tolist()
        inc = (slope * dtau).tolist()
        for i in range(1, n + 1):               # forward: ṡ² may rise only at the allowed slope
            v = x[i - 1] + inc[i - 1]
            if v < x[i]:
                x[i] = v
        for i in range(n - 1, -1, -1):          # backward: and must be able to fall in time
            v = x[i + 1] + inc[i]
            if v < x[i]:
                x[i] = v
        sd = np.sqrt(np.maximum(np.array(x), 1e-300))
        # new time: t(τ) = ∫ dτ / ṡ (trapezoid)
        tn = np.concatenate(([0.0], np.cumsum(0.5 * dtau * (1.0 / sd[1:] + 1.0 / sd[:-1]))))
        Tn = float(tn[-1])
        if Tn * rate > 5e7:
            raise InfeasibleError(f"retiming would stretch the path from {T:.3f} s to {Tn:.0f} s; "
                                  "the joint limits are too tight for this path", report=last)
        m = int(math.floor(Tn * rate + 1e-9))
        ts = np.arange(m + 1) / rate
        if ts[-1] < Tn - 1e-9:
            ts = np.append(ts, Tn)
        taus = np.interp(ts, tn, tau)
        taus[-1] = T
        Q = orientation(taus)
        J = gimbal.solve_path_quat(Q, q0)
        rep = check_path(gimbal, ts, J)
        last = rep
        if rep.ok:
            return Retimed(ts, taus, Q, J, Tn, T, rep)
        # slow down further around each violation, by what it exceeds
        for v in rep.violations:
            f = 1.0 / v.ratio ** 2 if v.kind == "velocity" else 1.0 / v.ratio
            f *= 0.95
            a_, b_ = np.interp([v.t_start - 2.0 / rate, v.t_end + 2.0 / rate], tn, tau)
            sel = (tau >= a_) & (tau <= b_)
            scale[sel] *= f
    raise InfeasibleError(f"retiming did not converge in {max_iter} passes; "
                          f"{len(last.violations) if last else 0} violations remain", report=last)


def load_gimbal(spec: str | Path | GimbalConfig | None = None) -> tuple[GimbalConfig, Gimbal]:
    """A config (a path, a shipped config's name, None for the default, or a loaded config) and its
    :class:`Gimbal`, with the named orientations checked reachable. What every command calls."""
    cfg = spec if isinstance(spec, GimbalConfig) else load_config(resolve_config(spec))
    return cfg, Gimbal.from_config(cfg)
