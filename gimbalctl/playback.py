"""The goals a playback writes, by one set of rules: the controller writes them cycle by cycle, the
feasibility check computes the whole sequence before anything moves and judges it.

The controller (:meth:`gimbalctl.controller.Controller.run`) takes its goals from :class:`Goals`;
:func:`gimbalctl.sources.playback_goals` computes the same sequence for every cycle at once
(vectorised) and :func:`gimbalctl.sources.check_playback` judges it against the joint limits.
Both follow the rules below and share the pieces written here (:class:`Playback` for the cycle
grid, :func:`runup`); the arithmetic of a cycle is written twice, in plain
``math`` for the loop (:meth:`Goals.at`) and in numpy for the check, in the same order, and
``tests/test_goal_limits.py`` holds the two to equality, so the check and the playback cannot
disagree.

A playback of a source (``duration`` D, source time τ; ``q0`` the joint state its decomposition
starts from, None = the rest state) at control period dt, speed ``scale`` s (source time per
second) from ``start_at`` τ0 writes, one goal per cycle:

1. **the run-up** (:func:`runup`): from rest at x₀ to the first goal G₀, arriving at the velocity
   of the first goal step (G₁ − G₀)/dt, with an acceleration within the limits × ``start_scale``
   (the full limits when the joint range leaves no room for that). The controller reaches x₀ from
   the present pose with a smooth joint move first (at rest at both ends, within the limits ×
   ``start_scale``). A start that cannot be joined inside the joint range is refused;
2. **the trajectory**: cycle k writes G_k for τ_k = τ0 + k·h (h = s·dt) while τ_k < D, and the end
   sample τ_K = D last — always, so a duration shorter than a cycle is one step, never skipped.
   G_k is the path decomposed continuously (each solution nearest the one before, from the start
   state of ``q0``: ``q0`` itself unless the first sample decomposed is on gimbal lock, where the split
   of the outer joints comes from the path's departure — :meth:`Gimbal.start_state`, the rule the
   check's path solve starts from too);
   with a lead L > 0 (real time) it is the chord through the path's solutions at ``ta`` and
   ``tb = min(τ_k + h/2, D)`` (``ta`` = the previous ``tb``; ``max(τ0 − h/2, 0)`` at first),
   extrapolated to τ_k + L·s: q(τ) + L·q̇ to first order, one solve a cycle. Every goal is clamped
   to the joint limits;
3. **the settle**: the path's end q(D) (without lead), held ``settle_s``.

On a bus with a wall clock an overrun skips grid samples (the cycle plays the grid sample its clock
time belongs to): the goals written are still samples of the judged sequence.

Why the limits are enforced by judging this sequence (and retiming it, lead included) rather than
by a rate limiter on the written goal: a limiter sees one cycle, so where the goal would exceed a
limit it can only let the goal fall behind and catch up later — lag, overshoot, lost lead — and the
run deviates from what was checked while it moves; judged beforehand, a playback that would exceed
a limit is refused (exit 2, the report says where) or slowed down so that its goals, lead included,
fit, and the goals written are exactly the ones judged. The moves the controller makes on its own
(the smooth start, the run-up, braking, parking) are within the limits by construction.

Units: rad, rad/s, rad/s², s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Iterator, NamedTuple, Sequence

from .config import SERVO_MODELS, GimbalConfig

__all__ = ["Playback", "Limits", "Goals", "clamp", "lead_time", "runup", "servo_lag_time",
           "RUNUP_PROFILE_SLOPE"]

Quat = tuple[float, float, float, float]
Joints = tuple[float, float, float]

#: peak slope of the run-up's velocity profile σ(u) = 3u² − 2u³ (0 → 1 over the run-up)
RUNUP_PROFILE_SLOPE = 1.5
_RTOL = 1e-9


def servo_lag_time(servo: str, p_gain: int | None = None, d_gain: int | None = None) -> float:
    """First-order lag T (s) of an X-series position loop (PD: P/128 PWM per pulse, D/16 PWM per pulse/ms)
    against its back-EMF line: T = (b + kd)/kp = 885·128·2π/(P·4096·ω0) + (D/16)·1 ms/(P/128).
    ``p_gain``/``d_gain``: register values (default: the model's factory gains; an XL430 ships with
    D = 4000, which adds 50 ms at P = 640 — the D time unit of 1 ms is the e-Manual's pulse/ms velocity
    unit, the one the simulated firmware documents)."""
    m = SERVO_MODELS[servo]
    p = p_gain if p_gain is not None else m.position_p_gain
    d = d_gain if d_gain is not None else m.position_d_gain
    return 885.0 * 128.0 * 2.0 * math.pi / (p * 4096.0 * m.no_load_speed) + (d / 16.0) * 1e-3 / (p / 128.0)


def lead_time(lead: str | float, config: GimbalConfig, dt: float, model: Any = None) -> float:
    """The lead (s of real time) of ``lead`` = "auto" (the slowest servo's lag + half a cycle for the
    zero-order hold: from ``model``, a :class:`gimbalctl.servo_model.ResponseModel`, when given, else the
    datasheet's), "off" (0) or a number of seconds."""
    if lead == "auto":
        if model is not None:
            return float(model.lead(dt))
        return max(servo_lag_time(j.servo) for j in config.joints) + 0.5 * dt
    if lead == "off":
        return 0.0
    return float(lead)


class Limits(NamedTuple):
    """Per-joint limits, base → payload: angles (rad), velocity (rad/s), acceleration (rad/s²)."""

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    vmax: tuple[float, ...]
    amax: tuple[float, ...]

    @classmethod
    def of(cls, config_or_gimbal: Any) -> "Limits":
        """From a :class:`GimbalConfig` or a :class:`~gimbalctl.kinematics.Gimbal`."""
        x = config_or_gimbal
        if isinstance(x, GimbalConfig):
            js = x.joints
            return cls(tuple(j.name for j in js), tuple(j.min for j in js), tuple(j.max for j in js),
                       tuple(j.max_velocity for j in js), tuple(j.max_acceleration for j in js))
        return cls(tuple(x.names), tuple(x.lower), tuple(x.upper),
                   tuple(float(v) for v in x.max_velocity), tuple(float(a) for a in x.max_acceleration))


@dataclass(frozen=True)
class Playback:
    """How a source is played: control ``rate`` (Hz), ``lead`` (s of real time, 0 = off), ``scale``
    (source time per second), ``start_at`` (source time, s), ``settle`` (hold the end after it) and
    ``start_scale`` (fraction of the limits the start may use)."""

    rate: float
    lead: float = 0.0
    scale: float = 1.0
    start_at: float = 0.0
    settle: bool = True
    start_scale: float = 0.5

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    @property
    def step(self) -> float:
        """Source time per cycle, h."""
        return self.dt * self.scale

    def last_index(self, duration: float) -> int | None:
        """K: the index of the end sample (τ_K = D); None for an endless source."""
        if not math.isfinite(duration):
            return None
        x = (duration - self.start_at) / self.step
        return max(0, int(math.ceil(x - _RTOL * max(1.0, x))))

    def time(self, k: int, duration: float, last: int | None) -> float:
        """τ_k: the source time of trajectory cycle k (``last``: :meth:`last_index`)."""
        return duration if k == last else self.start_at + k * self.step

    def first_lookahead(self, duration: float) -> float:
        """``ta`` of the first cycle: half a cycle of source time before the start, within the source."""
        return min(max(self.start_at - 0.5 * self.step, 0.0), duration)


def clamp(q: Sequence[float], lim: Limits) -> Joints:
    """``q`` clamped to the joint limits (what :meth:`Controller._cycle` writes)."""
    lo, hi = lim.lo, lim.hi
    return (min(max(q[0], lo[0]), hi[0]), min(max(q[1], lo[1]), hi[1]), min(max(q[2], lo[2]), hi[2]))


def runup(g0: Sequence[float], g1: Sequence[float], dt: float, lim: Limits, scale: float = 0.5,
          where: str = "the start") -> tuple[list[Joints], str | None]:
    """The run-up from rest to the goal ``g0`` that arrives at the velocity of the next step, ``g1``.

    Returns ``(path, problem)``: ``path`` = x₀ … x_{J−1}, the goals written before ``g0`` (x₀ at
    rest: the controller gets there with a smooth joint move), and ``problem`` None, or a message
    when no run-up within the limits exists (the first step exceeds the velocity limit, or the
    run-up leaves the joint range; ``path`` then shows where it would go).

    The steps are u_j = w·σ(j/N), j = 1 … N (u_N = w = (g1 − g0)/dt, σ(u) = 3u² − 2u³), so every
    acceleration, the join's included, is at most 1.5·|w|/(N·dt) ≤ the limit × ``scale``; ``N``
    is the smallest count for that (the whole limits if the joint range is too short at ``scale``).
    """
    w = [(b - a) / dt for a, b in zip(g0, g1)]
    for i in range(3):
        if abs(w[i]) > lim.vmax[i] * (1 + _RTOL):
            return [tuple(g0)], (f"{where}: the first goal step moves {lim.names[i]} at "  # type: ignore[list-item]
                                 f"{math.degrees(abs(w[i])):.1f} deg/s, over its velocity limit "
                                 f"{math.degrees(lim.vmax[i]):.1f} deg/s")
    path: list[Joints] = [tuple(g0)]  # type: ignore[list-item]
    problem = None
    for s in dict.fromkeys((min(max(scale, 1e-3), 1.0), 1.0)):
        n = max(int(math.ceil(RUNUP_PROFILE_SLOPE * abs(w[i]) / (s * lim.amax[i] * dt) * (1 - _RTOL)))
                for i in range(3))
        if n <= 1:
            return [tuple(g0)], None  # type: ignore[list-item]
        x = list(g0)
        path = []
        for j in range(n - 1, 0, -1):       # x_{j−1} = x_j − u_j·dt, from x_{N−1} = g0 backwards
            u = j / n
            sg = u * u * (3.0 - 2.0 * u)
            x = [x[0] - w[0] * sg * dt, x[1] - w[1] * sg * dt, x[2] - w[2] * sg * dt]
            path.append((x[0], x[1], x[2]))
        path.reverse()
        bad = [(i, p[i]) for p in path for i in range(3)
               if not (lim.lo[i] - 1e-12 <= p[i] <= lim.hi[i] + 1e-12)]
        if not bad:
            return path, None
        i, worst = max(bad, key=lambda b: max(lim.lo[b[0]] - b[1], b[1] - lim.hi[b[0]]))
        problem = (f"{where} joins the trajectory moving {lim.names[i]} at {math.degrees(w[i]):.1f} deg/s: "
                   f"its run-up needs {lim.names[i]} at {math.degrees(worst):.1f} deg, outside its limits "
                   f"[{math.degrees(lim.lo[i]):.1f}, {math.degrees(lim.hi[i]):.1f}] deg; start where the "
                   "trajectory moves slower or away from the limit")
    return path, problem


class Goals:
    """The goals of one playback of ``source`` (see the module doc), computed as the cycles ask.

    :meth:`at` gives cycle k's (τ_k, goal, target) for increasing k (one decomposition a cycle;
    a skipped k is never solved); :meth:`runup` the run-up before it; :attr:`end` the path's
    end q(D) once the end sample has been computed.
    """

    def __init__(self, source: Any, pb: Playback, solve: Callable[..., Joints], lim: Limits,
                 start: Callable[..., Sequence[float] | None]):
        """``solve(q, previous)``: the decomposition (:meth:`Gimbal.solve_quat`); ``start(samples, q0)``:
        the state it starts from (:meth:`Gimbal.start_state`), given :meth:`samples`."""
        self.pb = pb
        self.lim = lim
        self.duration = float(source.duration)
        self.last = pb.last_index(self.duration)
        self._target = source.target
        self._solve = solve
        self._lead = pb.lead * pb.scale         # the servo lag is real time; source time runs `scale`×
        self._start, self._step, self._h2 = pb.start_at, pb.step, 0.5 * pb.step
        self._lo, self._hi = lim.lo, lim.hi
        q0 = start(self.samples(), getattr(source, "q0", None))
        if self._lead > 0:
            self._tb = pb.first_lookahead(self.duration)
            self._qb: Joints = solve(self._target(self._tb), q0)
        else:
            self._qb = solve(self._target(pb.time(0, self.duration, self.last)), q0)
        self._k = -1
        self._cache: dict[int, tuple[float, Joints, Quat]] = {}
        self.end: Joints | None = None
        #: the path at the last cycle asked, without lead: (q(τ), dq/dτ per source second), or None
        #: without lead (for a servo-model feedforward, :mod:`gimbalctl.servo_model`)
        self.ref: tuple[Joints, Joints] | None = None
        self._ref_cache: dict[int, tuple[Joints, Joints] | None] = {}

    def samples(self) -> Iterator[tuple[float, Quat]]:
        """(source time, target) of the samples this playback decomposes, in order: τ_0, τ_1, … (with a
        lead: the first look-ahead ``ta``, then each cycle's ``tb``) up to the end sample — the samples
        :func:`gimbalctl.sources.playback_goals` solves as one path."""
        D, last, pb = self.duration, self.last, self.pb
        if self._lead > 0:
            ta = pb.first_lookahead(D)
            yield ta, self._target(ta)
        k = 0
        while last is None or k <= last:
            t = D if k == last else self._start + k * self._step
            if self._lead > 0:
                t = t + self._h2
                if t > D:
                    t = D
            yield t, self._target(t)
            k += 1

    def at(self, k: int) -> tuple[float, Joints, Quat]:
        """Cycle ``k``'s source time, goal (clamped) and target orientation.

        The control loop's path: :meth:`Playback.time`, the look-ahead ``tb = min(τ + h/2, D)``, the
        chord through (ta, qa), (tb, qb) at τ + L·s and :func:`clamp`, written out."""
        if k <= self._k:
            if k in self._cache:
                self.ref = self._ref_cache.get(k)
                return self._cache[k]
            raise ValueError(f"cycle {k} asked after cycle {self._k}")
        D = self.duration
        tau = D if k == self.last else self._start + k * self._step
        tgt = self._target(tau)
        if self._lead > 0:
            ta, qa = self._tb, self._qb
            tb = tau + self._h2
            if tb > D:
                tb = D
            qb = self._solve(tgt if tb == tau else self._target(tb), qa)
            if tb > ta:
                c = (tau + self._lead - tb) / (tb - ta)
                g0, g1, g2 = qb[0] + c * (qb[0] - qa[0]), qb[1] + c * (qb[1] - qa[1]), qb[2] + c * (qb[2] - qa[2])
                u, w = (tau - tb) / (tb - ta), 1.0 / (tb - ta)
                self.ref = ((qb[0] + u * (qb[0] - qa[0]), qb[1] + u * (qb[1] - qa[1]), qb[2] + u * (qb[2] - qa[2])),
                            ((qb[0] - qa[0]) * w, (qb[1] - qa[1]) * w, (qb[2] - qa[2]) * w))
            else:
                g0, g1, g2 = qb
                self.ref = (qb, (0.0, 0.0, 0.0))
            self._tb, self._qb = tb, qb
        else:
            qb = self._qb if k == 0 else self._solve(tgt, self._qb)
            self._qb = qb
            g0, g1, g2 = qb
        if k == self.last:
            self.end = tuple(qb)  # type: ignore[assignment]
        self._k = k
        lo, hi = self._lo, self._hi
        out = (tau, (min(max(g0, lo[0]), hi[0]), min(max(g1, lo[1]), hi[1]), min(max(g2, lo[2]), hi[2])), tgt)
        if k < 2:                           # the first goals, asked by the run-up and again by the loop
            self._cache[k] = out
            self._ref_cache[k] = self.ref
        return out

    def next_after_first(self) -> Joints:
        """The goal written after G₀: G₁, or the settle's q(D) when G₀ is the end sample."""
        if self.last != 0:
            return self.at(1)[1]
        self.at(0)
        assert self.end is not None
        return clamp(self.end, self.lim) if self.pb.settle else self.at(0)[1]

    def runup(self) -> tuple[list[Joints], str | None]:
        """:func:`runup` into this playback's first goal."""
        where = f"the start at {self.pb.start_at:g} s"
        return runup(self.at(0)[1], self.next_after_first(), self.pb.dt, self.lim, self.pb.start_scale, where)

