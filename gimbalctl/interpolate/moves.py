"""Point-to-point moves on SO(3) with smooth time laws (conventions: :mod:`gimbalctl.interpolate`).

Point-to-point moves (:func:`point_to_point`)
---------------------------------------------
The geodesic (short way) from ``q0`` to ``q1`` with a rest-to-rest time law
``s(t)`` along it: ``R(t) = R0 · exp(s(t)·u)``, ``ω = R0·u·ṡ``, ``α = R0·u·s̈``.
Laws: ``"min_jerk"`` (quintic ``10τ³ − 15τ⁴ + 6τ⁵``), ``"trapezoid"`` (limits on
velocity and acceleration), ``"scurve"`` (7-phase double-S with limits on
velocity, acceleration and jerk). Without ``duration`` the move takes the
shortest time the limits allow; with a longer ``duration`` the profile is
slowed uniformly (all limits still hold); a shorter one raises
:class:`~gimbalctl.errors.LimitError`.
"""
from __future__ import annotations

import math
from bisect import bisect_right
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError, LimitError
from ..so3 import _kernels as _K
from .tangent import _as_quats, _dot, _rotate, quat_exp, quat_log

__all__ = ["PointToPoint", "point_to_point", "Law"]

Array = NDArray[np.float64]
Law = Literal["min_jerk", "trapezoid", "scurve"]

_exp, _hamilton = _K.exp_quat, _K.hamilton


# --------------------------------------------------------------------------- time laws

class _Phases(NamedTuple):
    t: tuple[float, ...]   # phase start times (s), last entry = duration
    s: tuple[float, ...]   # position at each phase start (rad)
    v: tuple[float, ...]
    a: tuple[float, ...]
    j: tuple[float, ...]   # jerk during each phase


def _build_phases(durs: list[float], accs: list[float | None], jerks: list[float]) -> _Phases:
    """Integrate piecewise-constant-jerk phases; ``accs[i]`` (if not None) resets a at phase i."""
    t, s, v, a = 0.0, 0.0, 0.0, 0.0
    T, S, V, A, J = [], [], [], [], []
    for d, a_set, j in zip(durs, accs, jerks):
        if a_set is not None:
            a = a_set
        T.append(t); S.append(s); V.append(v); A.append(a); J.append(j)
        s += v * d + a * d * d / 2 + j * d ** 3 / 6
        v += a * d + j * d * d / 2
        a += j * d
        t += d
    T.append(t)
    return _Phases(tuple(T), tuple(S), tuple(V), tuple(A), tuple(J))


class _TimeLaw:
    """Rest-to-rest progress s(t) from 0 to ``angle`` (rad) in ``duration`` (s)."""

    def __init__(self, law: str, angle: float, duration: float | None, vmax: float | None,
                 amax: float | None, jmax: float | None):
        self.law = law
        self.angle = angle
        for name, val in (("duration", duration), ("max_velocity", vmax),
                          ("max_acceleration", amax), ("max_jerk", jmax)):
            if val is not None and not (math.isfinite(val) and val > 0):
                raise InputError(f"{name}: expected a positive finite number, got {val!r}")
        self.phases: _Phases | None = None
        if law == "min_jerk":
            if duration is None and vmax is None and amax is None and jmax is None:
                raise InputError("point_to_point: min_jerk needs a duration or at least one of "
                                 "max_velocity, max_acceleration, max_jerk")
            cand = [0.0]
            if vmax is not None:
                cand.append(1.875 * angle / vmax)
            if amax is not None:
                cand.append(math.sqrt(10.0 / math.sqrt(3.0) * angle / amax))
            if jmax is not None:
                cand.append((60.0 * angle / jmax) ** (1.0 / 3.0))
            tmin = max(cand)
        elif law == "trapezoid":
            if vmax is None or amax is None:
                raise InputError("point_to_point: the trapezoid law needs max_velocity and max_acceleration")
            ta = vmax / amax
            if angle >= vmax * ta:
                tv = angle / vmax - ta
            else:
                ta = math.sqrt(angle / amax)
                tv = 0.0
            self.phases = _build_phases([ta, tv, ta], [amax, 0.0, -amax], [0.0, 0.0, 0.0])
            tmin = 2 * ta + tv
        elif law == "scurve":
            if vmax is None or amax is None or jmax is None:
                raise InputError("point_to_point: the scurve law needs max_velocity, max_acceleration "
                                 "and max_jerk")
            # Biagiotti & Melchiorri, double-S, rest to rest
            if vmax * jmax >= amax * amax:
                tj = amax / jmax
                ta = tj + vmax / amax
            else:
                tj = math.sqrt(vmax / jmax)
                ta = 2 * tj
            tv = angle / vmax - ta
            if tv < 0:
                tv = 0.0
                tj = amax / jmax
                delta = amax ** 4 / jmax ** 2 + 4 * angle * amax
                ta = (amax * amax / jmax + math.sqrt(delta)) / (2 * amax)
                if ta < 2 * tj:
                    tj = (angle / (2 * jmax)) ** (1.0 / 3.0)
                    ta = 2 * tj
            tc = ta - 2 * tj  # constant-acceleration time
            if tc < 0:
                tc = 0.0
            j = jmax
            self.phases = _build_phases([tj, tc, tj, tv, tj, tc, tj],
                                        [0.0, None, None, None, None, None, None],
                                        [j, 0.0, -j, 0.0, -j, 0.0, j])
            tmin = self.phases.t[-1]
        else:
            raise InputError(f"law: expected 'min_jerk', 'trapezoid' or 'scurve', got {law!r}")
        if angle == 0.0:
            tmin = 0.0
        if duration is None:
            duration = tmin
        elif duration < tmin * (1 - 1e-12):
            raise LimitError(f"point_to_point: duration {duration:g} s is shorter than the "
                             f"{tmin:.6g} s the {law} law needs within the given limits")
        self.tmin = tmin
        self.duration = float(duration)
        # time scale k: s(t) = s_min(k·t), k = tmin/duration (1 when no stretching)
        self.k = (tmin / duration) if (self.phases is not None and duration > 0) else 1.0

    def eval(self, t: Array) -> tuple[Array, Array, Array]:
        """s (rad), ṡ (rad/s), s̈ (rad/s²) at times t (clamped to [0, duration])."""
        T, th = self.duration, self.angle
        if T == 0.0 or th == 0.0:
            z = np.zeros_like(t)
            return z + (th if T == 0.0 else 0.0), z, z
        tc = np.clip(t, 0.0, T)
        if self.phases is None:
            x = tc / T
            s = th * x ** 3 * (10 + x * (-15 + 6 * x))
            sd = th / T * 30 * x * x * (1 - x) ** 2
            sdd = th / (T * T) * 60 * x * (1 - x) * (1 - 2 * x)
        else:
            ph = self.phases
            u = tc * self.k
            i = np.clip(np.searchsorted(np.array(ph.t), u, side="right") - 1, 0, len(ph.j) - 1)
            d = u - np.array(ph.t)[i]
            S, V, A, J = (np.array(x)[i] for x in (ph.s, ph.v, ph.a, ph.j))
            s = S + V * d + A * d * d / 2 + J * d ** 3 / 6
            sd = (V + A * d + J * d * d / 2) * self.k
            sdd = (A + J * d) * self.k ** 2
            s = np.minimum(s, th)
        outside = (t <= 0) | (t >= T)
        sd = np.where(outside, 0.0, sd)
        sdd = np.where(outside, 0.0, sdd)
        s = np.where(t >= T, th, s)
        return s, sd, sdd

    def s_scalar(self, t: float) -> float:
        T, th = self.duration, self.angle
        if t >= T:
            return th
        if t <= 0:
            return 0.0
        if self.phases is None:
            x = t / T
            return th * x * x * x * (10 + x * (-15 + 6 * x))
        ph = self.phases
        u = t * self.k
        i = bisect_right(ph.t, u) - 1
        if i >= len(ph.j):
            i = len(ph.j) - 1
        d = u - ph.t[i]
        s = ph.s[i] + ph.v[i] * d + ph.a[i] * d * d / 2 + ph.j[i] * d * d * d / 6
        return s if s < th else th


class PointToPoint:
    """A rest-to-rest move along the geodesic (short way) from ``q0`` to ``q1``.

    Times are seconds from the start of the move (0 … ``duration``); before 0
    the orientation is ``q0``, after ``duration`` exactly ``q1``; ω and α are 0
    outside (0, duration). Build it with :func:`point_to_point`.
    """

    def __init__(self, q0: ArrayLike, q1: ArrayLike, *, duration: float | None = None,
                 max_velocity: float | None = None, max_acceleration: float | None = None,
                 max_jerk: float | None = None, law: Law = "min_jerk"):
        a = _as_quats(q0, "q0")
        b = _as_quats(q1, "q1")
        if a.shape != (4,) or b.shape != (4,):
            raise InputError("point_to_point: q0 and q1 must each be one quaternion (w, x, y, z)")
        r = quat_log(_K.hamilton_rows(_K.conj_rows(a), b))
        angle = float(np.sqrt(_dot(r, r)))
        self.q0: Array = a
        self.q1: Array = b
        #: rotation angle of the move (rad) and its unit axis in the frame of q0
        self.angle: float = angle
        self.axis: Array = r / angle if angle > 0 else np.array([1.0, 0.0, 0.0])
        self.law: str = law
        self._law = _TimeLaw(law, angle, duration, max_velocity, max_acceleration, max_jerk)
        self.duration: float = self._law.duration
        self._axis_base = _rotate(a, self.axis)
        self._q0t = tuple(float(x) for x in a)
        self._q1t = tuple(float(x) for x in b)
        self._axt = tuple(float(x) for x in self.axis)

    def progress(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        """Angle travelled s (rad), ṡ (rad/s), s̈ (rad/s²) at times ``t`` (s)."""
        tt = np.asarray(t, dtype=np.float64)
        if not np.isfinite(tt).all():
            raise InputError("t: contains NaN or infinite values")
        return self._law.eval(tt)

    def orientation(self, t: ArrayLike) -> Array:
        """Quaternions ``t.shape + (4,)`` (w, x, y, z) at times ``t`` (s)."""
        tt = np.asarray(t, dtype=np.float64)
        s, _, _ = self.progress(tt)
        out = _K.hamilton_rows(self.q0, quat_exp(s[..., None] * self.axis))
        out[tt >= self.duration] = self.q1
        return out

    def angular_velocity(self, t: ArrayLike) -> Array:
        """Angular velocity ``t.shape + (3,)``, rad/s, base frame."""
        _, sd, _ = self.progress(t)
        return sd[..., None] * self._axis_base

    def angular_acceleration(self, t: ArrayLike) -> Array:
        """Angular acceleration ``t.shape + (3,)``, rad/s², base frame."""
        _, _, sdd = self.progress(t)
        return sdd[..., None] * self._axis_base

    def orientation_scalar(self, t: float) -> tuple[float, float, float, float]:
        """One orientation (w, x, y, z) at time ``t`` (s), plain ``math``."""
        t = float(t)
        if t >= self.duration:
            return self._q1t  # type: ignore[return-value]
        s = self._law.s_scalar(t)
        ax, ay, az = self._axt
        return _hamilton(self._q0t, _exp(s * ax, s * ay, s * az))  # type: ignore[no-any-return]

    def __call__(self, t: ArrayLike) -> Array:
        return self.orientation(t)


def point_to_point(q0: ArrayLike, q1: ArrayLike, *, duration: float | None = None,
                   max_velocity: float | None = None, max_acceleration: float | None = None,
                   max_jerk: float | None = None, law: Law = "min_jerk") -> PointToPoint:
    """Rest-to-rest geodesic move from ``q0`` to ``q1`` (see :class:`PointToPoint`).

    Limits are on the angular speed along the path: rad/s, rad/s², rad/s³.
    ``min_jerk`` needs ``duration`` or some limit; ``trapezoid`` needs
    velocity and acceleration; ``scurve`` needs all three. Without
    ``duration`` the move takes the least time the limits allow
    (``.duration``); a longer ``duration`` slows the profile uniformly; a
    shorter one raises :class:`~gimbalctl.errors.LimitError`.
    """
    return PointToPoint(q0, q1, duration=duration, max_velocity=max_velocity,
                        max_acceleration=max_acceleration, max_jerk=max_jerk, law=law)
