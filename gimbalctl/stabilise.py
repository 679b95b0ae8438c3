"""Stabilised pointing on a moving base: hold an earth-frame orientation while the base moves.

Each control cycle (frames: :mod:`gimbalctl.frames`):

1. the newest base attitude ``(t_s, q_EB, w_B)`` from a :class:`~gimbalctl.base_attitude.BaseSource`;
   ``w_B`` measured, or differentiated from the last two samples when the source has none;
2. the base attitude *predicted* to the cycle's time ``now`` by its body rate,
   ``q_EB(now) = q_EB(t_s) · exp(w_B · (now − t_s + latency))`` (the sample's own age plus the
   source's extra ``latency``), and to ``now + δ``;
3. the joints ``r(t) = solve(q_EB(t)⁻¹ · q_EP(t))`` at both (nearest the previous: continuous through
   gimbal lock), and the goal ``r + L·ṙ`` with ``L`` the servo-lag lead of playback
   (:func:`gimbalctl.playback.lead_time`) — the feedforward that makes a lagging servo arrive on time;
4. plus a small integral of the measured joint error (the servos' droop under gravity and the
   payload's inertia; bounded, held while saturated);
5. a :class:`TrackingLimiter`: the goal is followed exactly while that stays within the joints'
   speed, acceleration and angle limits; beyond them the command moves towards it at the limits
   (braking in time, no integrator: no windup, no jump) and the cycle is marked *saturated*.

A base attitude older than ``timeout`` is a fault: the gimbal brakes and holds its last joint pose
(or moves to the neutral pose, ``on_stale="neutral"``), says so once per episode and marks the
recording; nothing is predicted from an old sample. Per-axis modes (follow the base's heading or
tilt, or the heading in the vehicle frame) transform the earth target before step 3
(:mod:`gimbalctl.stabilise_modes`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from .base_attitude import BaseSample, BaseSource
from .errors import InputError, UnreachableError
from .frames import IDENTITY, conjugate, heading
from .so3 import _kernels as _K
from .so3 import scalar

__all__ = ["StabiliseOptions", "BasePredictor", "TrackingLimiter", "Stabiliser", "StabiliseStats",
           "run_stabilised", "heading_of", "level_with_heading", "ON_STALE", "STATE_LOCKED",
           "STATE_SATURATED", "STATE_STALE", "STATE_WAITING"]

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
Joints = tuple[float, float, float]

ON_STALE = ("hold", "neutral")
STATE_LOCKED, STATE_SATURATED, STATE_STALE, STATE_WAITING = 0, 1, 2, 3
_DEG = 180.0 / math.pi
_TWO_PI = 2.0 * math.pi
_hamilton, _exp, _angle = _K.hamilton, _K.exp_quat, _K.quat_angle


@dataclass
class StabiliseOptions:
    """How the base attitude is used. ``timeout`` (s): a source silent longer is stale; ``latency``
    (s): the source's delay beyond what its samples' ``t`` says (0 for a source that stamps the
    time the attitude was true); ``on_stale``: ``hold`` (the last joint pose) or ``neutral`` (the
    rest pose); ``feedforward``: predict the base and lead the servos (False: the naive follower,
    joints from the newest sample as it is); ``max_prediction`` (s): the longest prediction made;
    ``integral`` (1/s): the gain of the integral of the measured joint error (0: off; it removes the
    servos' droop under load, bounded by ``integral_max_deg``, held while saturated or stale)."""

    timeout: float = 0.1
    latency: float = 0.0
    on_stale: str = "hold"
    feedforward: bool = True
    max_prediction: float = 0.25
    integral: float = 3.0
    integral_max_deg: float = 2.0

    @classmethod
    def from_config(cls, sc: Any, **overrides: Any) -> "StabiliseOptions":
        """From a config's ``[stabilise]`` (:class:`gimbalctl.config.StabiliseConfig`); ``overrides``
        (None values ignored) win."""
        given = {k: v for k, v in overrides.items() if v is not None}
        return cls(**{"timeout": sc.timeout, "latency": sc.latency, "on_stale": sc.on_stale,
                      "integral": sc.integral, **given}).check()

    def check(self) -> "StabiliseOptions":
        """Validate (raises InputError naming the option)."""
        if not (0.001 <= self.timeout <= 10.0):
            raise InputError(f"stabilise timeout: expected 0.001 to 10 s, got {self.timeout!r}")
        if not (0.0 <= self.latency <= 1.0):
            raise InputError(f"stabilise latency: expected 0 to 1 s, got {self.latency!r}")
        if self.on_stale not in ON_STALE:
            raise InputError(f"stabilise on_stale: expected one of {', '.join(ON_STALE)}, got {self.on_stale!r}")
        if not (0.0 <= self.integral <= 50.0):
            raise InputError(f"stabilise integral: expected 0 to 50 (1/s), got {self.integral!r}")
        if not (0.0 <= self.integral_max_deg <= 10.0):
            raise InputError(f"stabilise integral_max_deg: expected 0 to 10°, got {self.integral_max_deg!r}")
        if not (0.0 <= self.max_prediction <= 1.0):
            raise InputError(f"stabilise max_prediction: expected 0 to 1 s, got {self.max_prediction!r}")
        return self


# --------------------------------------------------------------------------- small frame helpers

#: the heading (rad) of a frame's x axis on the horizon; straight up/down, its image top's
#: (:func:`gimbalctl.frames.heading`)
heading_of = heading


def level_with_heading(heading: float) -> Quat:
    """A level orientation (z up) with ``heading`` rad: the default earth target."""
    return (math.cos(0.5 * heading), 0.0, 0.0, math.sin(0.5 * heading))


# --------------------------------------------------------------------------- the base attitude

class BasePredictor:
    """The base attitude at the controller's times, from a :class:`BaseSource`'s newest sample."""

    def __init__(self, source: BaseSource, options: StabiliseOptions):
        self.source = source
        self.opt = options
        self.sample: BaseSample | None = None
        self.rate: Vec3 = (0.0, 0.0, 0.0)         # body rate used (measured or differentiated), rad/s
        self._prev: BaseSample | None = None
        self.age = math.inf

    def update(self, now: float) -> int:
        """Take the newest sample; the state: locked (fresh), stale or waiting (none yet)."""
        s = self.source.latest()
        if s is not None and s is not self.sample:
            if self.sample is not None and s.t > self.sample.t:
                self._prev = self.sample
            self.sample = s
            if s.w_B is not None:
                self.rate = s.w_B
            elif self._prev is not None:
                self.rate = _body_rate(self._prev.q_EB, s.q_EB, s.t - self._prev.t)
        if self.sample is None:
            self.age = math.inf
            return STATE_WAITING
        self.age = now - self.sample.t + self.opt.latency
        return STATE_STALE if self.age > self.opt.timeout else STATE_LOCKED

    def at(self, t: float) -> Quat:
        """``q_EB`` predicted to controller time ``t`` (the newest sample as it is without feedforward)."""
        s = self.sample
        if s is None:
            return IDENTITY
        if not self.opt.feedforward:
            return s.q_EB
        h = min(max(t - s.t + self.opt.latency, 0.0), self.opt.max_prediction)
        w = self.rate
        return _hamilton(s.q_EB, _exp(w[0] * h, w[1] * h, w[2] * h))


def _body_rate(q0: Quat, q1: Quat, dt: float) -> Vec3:
    """The constant body rate (rad/s) turning ``q0`` into ``q1`` in ``dt`` s."""
    if dt <= 0:
        return (0.0, 0.0, 0.0)
    w, x, y, z = _hamilton(conjugate(q0), q1)
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    k = _K.log_coeff(w, s) / dt
    return (x * k, y * k, z * k)


# --------------------------------------------------------------------------- the limiter

#: the limits a :class:`TrackingLimiter` may clip the motion at, by priority (the name said)
LIMITS = ("position", "velocity", "acceleration")
_POS, _VEL, _ACC = 1, 2, 4
#: rad: a clip leaving the command closer than this to its goal is no saturation: a limit active for
#: a cycle or two because the goal's velocity jitters (a base rate differentiated from samples, moved
#: by the lead; a 50 Hz source without rates leaves the command up to ~0.12° off), half the 0.5° RMS
#: that stabilisation aims at
SAT_TOLERANCE = math.radians(0.25)


class TrackingLimiter:
    """A joint command that follows a moving goal within the joints' limits, without windup.

    Per joint, the velocity wanted is the one that lands on the goal this cycle, ``(g − q)/dt``. When
    that is out of reach (beyond ``±v_max``, a change beyond ``±a_max·dt``, or landing at a velocity
    more than ``a_max·dt`` from the goal's), its part beyond the
    goal's own velocity ``v_ff`` is limited to the braking speed ``√(2·a·|e|)`` (so it never
    overshoots); then the velocity is limited to ``±v_max``, its change to ``±a_max·dt``, and towards
    an angle limit to the speed that still stops there. There is no state but the command itself
    (position and velocity): when the goal comes back within reach the command joins it smoothly.

    A cycle is *saturated* when a limit clipped a joint's motion and left its command more than
    ``tolerance`` rad from its goal: :attr:`limit` then names the limit (``position`` — the joint's
    range, ``velocity`` or ``acceleration``; the first of :data:`LIMITS` among the joints saturated),
    :attr:`deviation` the largest distance (rad) of a command from its goal after the cycle.
    """

    def __init__(self, config: Any, q: Sequence[float], v: Sequence[float] = (0.0, 0.0, 0.0),
                 tolerance: float = SAT_TOLERANCE):
        self.lo = tuple(j.min for j in config.joints)
        self.hi = tuple(j.max for j in config.joints)
        self.vmax = tuple(j.max_velocity for j in config.joints)
        self.amax = tuple(j.max_acceleration for j in config.joints)
        self.q = [float(x) for x in q]
        self.v = [float(x) for x in v]
        self.tolerance = float(tolerance)
        self.limit = ""
        self.deviation = 0.0
        self._dt: float | None = None

    def step(self, goal: Sequence[float], v_ff: Sequence[float], dt: float) -> bool:
        """One cycle of ``dt`` s towards ``goal`` (rad) moving at ``v_ff`` (rad/s); True if a limit
        clipped the motion beyond the tolerance (:attr:`limit` says which)."""
        q, v = self.q, self.v
        # velocities are averages over their cycles: two of them are (dt + dt_prev)/2 apart (cycles of
        # different length, as after an overrun on a wall clock)
        span = dt if self._dt is None else 0.5 * (dt + self._dt)
        self._dt = dt
        hit, worst = 0, 0.0
        for i in range(3):
            a, vm, lo, hi = self.amax[i], self.vmax[i], self.lo[i], self.hi[i]
            g = min(max(goal[i], lo), hi)
            clip = _POS if g != goal[i] else 0       # the goal beyond the range
            bound = 0                                # the clip that acted last: what bound the motion
            e = g - q[i]
            want = e / dt
            ad = a * span * (1.0 + 1e-9)
            # reachable: this cycle's change of velocity, and arriving at a velocity from which the
            # goal's own can be matched next cycle
            if abs(want - v[i]) > ad or abs(want - v_ff[i]) > ad or abs(want) > vm:
                bound = _ACC                         # braking in time
                # out of reach this cycle: close in on the goal (moving at v_ff) no faster than
                # what still brakes in time, so the command never overshoots it
                ff = v_ff[i]
                rel = want - ff
                brake = math.sqrt(2.0 * a * abs(e) + (a * dt) ** 2) - a * dt
                if abs(rel) > brake:
                    rel = math.copysign(brake, rel)
                want = ff + rel
            # towards an angle limit: no faster than what still stops there
            up = math.sqrt(2.0 * a * max(hi - q[i], 0.0))
            dn = -math.sqrt(2.0 * a * max(q[i] - lo, 0.0))
            lim_hi, lim_lo = min(vm, up), max(-vm, dn)
            if want > lim_hi + 1e-12:
                want = lim_hi
                bound = _VEL if lim_hi == vm else _POS
            elif want < lim_lo - 1e-12:
                want = lim_lo
                bound = _VEL if lim_lo == -vm else _POS
            dv = want - v[i]
            if abs(dv) > ad:
                dv = math.copysign(a * span, dv)
                bound = _ACC
            v[i] += dv
            x = q[i] + v[i] * dt
            if x < lo or x > hi:
                x = min(max(x, lo), hi)
                v[i] = (x - q[i]) / dt
                bound = _POS
            q[i] = x
            clip |= bound
            dev = abs(x - goal[i])
            worst = max(worst, dev)
            if clip and dev > self.tolerance:
                hit |= clip
        self.deviation = worst
        self.limit = next((n for n, b in zip(LIMITS, (_POS, _VEL, _ACC)) if hit & b), "")
        return bool(hit)


# --------------------------------------------------------------------------- one cycle

@dataclass
class StabiliseStats:
    """What a stabilised run did: cycles per state (``saturated_by``: the saturated ones by the limit
    that clipped, :data:`LIMITS`), the true or estimated earth-frame error (deg) of the cycles from the
    first one on target (``acquired_at``, s since the run began; None: never), and before it the
    approach (``approach_cycles``, its largest error ``approach_max_deg``); the payload's last earth
    orientation ``last_earth`` (w, x, y, z) and error ``last_error_deg``; ``source_ended``: when
    (s since the run began) the base attitude's input ended (end of stdin), else None."""

    locked: int = 0
    saturated: int = 0
    stale: int = 0
    waiting: int = 0
    stale_episodes: int = 0
    saturated_by: dict[str, int] = field(default_factory=dict)
    earth_errors: list[float] = field(default_factory=list, repr=False)
    acquired_at: float | None = None
    approach_cycles: int = 0
    approach_max_deg: float = 0.0
    last_earth: Quat | None = None
    last_error_deg: float = math.nan
    source_ended: float | None = None

    @property
    def earth_rms_deg(self) -> float:
        e = self.earth_errors
        return math.sqrt(sum(x * x for x in e) / len(e)) if e else 0.0

    @property
    def earth_max_deg(self) -> float:
        return max(self.earth_errors, default=0.0)

    @property
    def received(self) -> bool:
        """Whether any base attitude arrived (a cycle locked, saturated or stale)."""
        return self.locked + self.saturated + self.stale > 0


class Stabiliser:
    """The per-cycle computation (see the module): from the base attitude and an earth-frame target
    to the joint command. ``gimbal`` solves, ``config`` gives the limits, ``dt`` (s) the cycle, ``lead``
    (s) the servo-lag lead; ``neutral`` the joints of ``on_stale="neutral"``."""

    def __init__(self, gimbal: Any, config: Any, source: BaseSource, q0: Sequence[float], *, dt: float,
                 lead: float, options: StabiliseOptions | None = None, neutral: Sequence[float] | None = None,
                 modes: Any = None):
        self.gimbal, self.config, self.dt = gimbal, config, float(dt)
        self.opt = (options or StabiliseOptions()).check()
        self.lead = float(lead) if self.opt.feedforward else 0.0
        self.base = BasePredictor(source, self.opt)
        self.limiter = TrackingLimiter(config, q0)
        self.neutral = tuple(neutral) if neutral is not None else tuple(gimbal.rest)
        self.modes = modes
        self._solve = gimbal.solve_quat
        self._branches = gimbal._solver._branches
        self._seq = gimbal.sequence
        self._dirs, self._zeros = tuple(gimbal.directions), tuple(gimbal.zeros)
        self._lo = tuple(j.min for j in config.joints)
        self._hi = tuple(j.max for j in config.joints)
        self._prev: Joints = tuple(float(x) for x in q0)  # type: ignore[assignment]
        self.state = STATE_WAITING
        self.limit = ""                           # the limit that saturated the last cycle (LIMITS)
        self._hold_from: Joints = self._prev
        self._goal: Joints | None = None          # the last goal (None after a hold: no velocity)
        self._t_last: float | None = None
        self._integ = [0.0, 0.0, 0.0]             # the integral of the measured joint error (rad)
        self._ki = float(self.opt.integral)
        self._imax = math.radians(self.opt.integral_max_deg)
        self.target_earth: Quat = IDENTITY       # the earth target of the last cycle (after the modes)
        self.target_base: Quat = IDENTITY        # the same seen from the base (what the joints realise)
        self.q_EB: Quat = IDENTITY               # the base attitude used for the last cycle (at now)

    def _solve_near(self, q: Quat, prev: Sequence[float]) -> tuple[Joints, bool]:
        """Joints for ``q`` nearest ``prev``; outside the limits, the nearest unlimited Euler solution
        (either branch, each angle's 2π repetition nearest ``prev``) clamped to the limits (True)."""
        try:
            return self._solve(q, prev), False
        except UnreachableError:
            s, z, lo, hi = self._dirs, self._zeros, self._lo, self._hi
            e = scalar.quat_to_euler(q, self._seq)
            p = [s[i] * (prev[i] - z[i]) for i in range(3)]
            best, cost = None, math.inf
            for br in self._branches(e[0], e[1], e[2]):
                th = [b + _TWO_PI * math.floor((p[i] - b) / _TWO_PI + 0.5) for i, b in enumerate(br)]
                jq = [min(max(z[i] + s[i] * th[i], lo[i]), hi[i]) for i in range(3)]
                c = sum((jq[i] - prev[i]) ** 2 for i in range(3))
                if c < cost:
                    best, cost = jq, c
            assert best is not None
            return (best[0], best[1], best[2]), True

    def observe(self, measured: Sequence[float]) -> None:
        """The joints measured after this cycle's command: integrate their error against the target
        (the lead makes them due now), which removes the servos' droop under load (a P-only servo
        against gravity and the payload's inertia); held while saturated or stale (no windup),
        bounded by ``integral_max_deg``."""
        if not self._ki or self.state != STATE_LOCKED:
            return
        r, ig, k, m = self._prev, self._integ, self._ki * self.dt, self._imax
        for i in range(3):
            x = ig[i] + k * (r[i] - measured[i])
            ig[i] = m if x > m else -m if x < -m else x

    def step(self, now: float, target: Callable[[float], Quat], frame: str = "earth") -> tuple[Joints, int]:
        """The joint command for the cycle at controller time ``now`` (s) and its state.
        ``target(t)`` gives the orientation to hold at time ``t``, in ``frame`` ``earth`` or ``base``."""
        st = self.base.update(now)
        lim = self.limiter
        # the time since the last command: the cycle, or more after an overrun on a wall clock (the
        # limiter's speed and acceleration bounds are per elapsed time, not per cycle)
        last, self._t_last = self._t_last, now
        dt = self.dt if last is None else min(max(now - last, 0.5 * self.dt), 4.0 * self.dt)
        if st != STATE_LOCKED and frame == "earth":
            # stale or none yet: brake and hold (or go to neutral); never predict from an old sample
            goal = tuple(lim.q) if self.opt.on_stale == "hold" or st == STATE_WAITING else self.neutral
            if st == STATE_STALE and self.state != STATE_STALE:
                self._hold_from = tuple(lim.q)
            if st == STATE_STALE and self.opt.on_stale == "hold":
                goal = self._hold_from
            lim.step(goal, (0.0, 0.0, 0.0), dt)
            self.limit = ""
            self._goal = None
            self.state = st
            self._prev = tuple(lim.q)  # type: ignore[assignment]
            return self._prev, st
        d = self.dt
        t1 = now + d
        q_EP0, q_EP1 = target(now), target(t1)
        if frame == "earth":
            b0, b1 = self.base.at(now), self.base.at(t1)
            if self.modes is not None:
                q_EP0 = self.modes.apply(q_EP0, b0, now)
                q_EP1 = self.modes.peek(q_EP1, b1, t1)
            r_q0 = _hamilton(conjugate(b0), q_EP0)
            r_q1 = _hamilton(conjugate(b1), q_EP1)
        else:
            b0 = self.base.at(now) if st == STATE_LOCKED else IDENTITY
            q_EP0, r_q0, r_q1 = _hamilton(b0, q_EP0), q_EP0, q_EP1
        self.q_EB, self.target_earth, self.target_base = b0, q_EP0, r_q0
        r0, out0 = self._solve_near(r_q0, self._prev)
        r1, _ = self._solve_near(r_q1, r0)
        self._prev = r0
        L = self.lead
        v = ((r1[0] - r0[0]) / d, (r1[1] - r0[1]) / d, (r1[2] - r0[2]) / d)
        ig = self._integ
        goal = (r0[0] + L * v[0] + ig[0], r0[1] + L * v[1] + ig[1], r0[2] + L * v[2] + ig[2])
        pg = self._goal
        # the goal's own velocity (the lead moves it too); the first cycle has none yet
        vg = v if pg is None else ((goal[0] - pg[0]) / dt, (goal[1] - pg[1]) / dt, (goal[2] - pg[2]) / dt)
        self._goal = goal
        sat = lim.step(goal, vg, dt) or out0
        self.limit = "position" if out0 else lim.limit       # out of the joints' reach: their range
        self.state = STATE_SATURATED if sat else STATE_LOCKED
        return (lim.q[0], lim.q[1], lim.q[2]), self.state


# --------------------------------------------------------------------------- the loop

def run_stabilised(ctl: Any, source: BaseSource, target: Callable[[float], Quat] | None = None, *,
                   options: StabiliseOptions | None = None, max_time: float = math.inf,
                   say: Callable[[str], None] | None = None, frame: Callable[[], str] | None = None,
                   halted: Callable[[], bool] | None = None, modes: Any = None,
                   truth: Callable[[], Quat] | None = None, stats: StabiliseStats | None = None,
                   on_stabiliser: Callable[[Stabiliser], None] | None = None) -> Any:
    """Hold an earth-frame orientation on ``ctl`` (a :class:`~gimbalctl.controller.Controller`) while the
    base moves, for ``max_time`` s of the bus clock (until Ctrl-C or ``halted()`` with ``inf``).

    ``target(t)`` (``t``: bus-clock s since the run began) is the earth-frame orientation (returning
    None, or ``target`` None: level, with the base's heading at the first base sample); a target with
    ``begin(t, q_EP)`` is told the payload's earth orientation at the first cycle with a base attitude
    (where a move starts from), one with ``observe(t, err_deg, state)`` gets each cycle's earth-frame
    error, and one with ``done(t)`` ends the run when that says True (e.g.
    :class:`gimbalctl.stabilise_point.EarthTurn`). ``frame()``, when given, says per cycle whether it is
    ``earth`` or ``base``. ``truth()``: the payload's true earth orientation (default: the simulator's,
    ``payload_earth_quat``, when ``source`` is its own base IMU; else the estimate
    ``q_EB · fk(measured)``). ``say`` gets the stale/back messages (once per episode), also noted in the
    recording; ``on_stabiliser(stab)`` gets the :class:`Stabiliser` once made (its ``state``,
    ``limiter``, ``q_EB``: for a caller integrating rate targets). A source whose input ends (``closed``
    True, as :class:`~gimbalctl.base_sources.LineBase` at the end of stdin) ends the run once its
    attitude is stale and held ``ctl.opt.settle_s``, saying so.

    Returns the :class:`~gimbalctl.controller.RunResult`; its error figures are the earth-frame error,
    from the first cycle on target (not the approach). ``stats`` (a :class:`StabiliseStats`) is filled
    in as it runs."""
    opt = (options or StabiliseOptions()).check()
    st = stats if stats is not None else StabiliseStats()
    own = getattr(ctl.bus, "base_source", None)
    if truth is None and own is not None and own() is source:
        truth = getattr(ctl.bus, "payload_earth_quat", None)     # the simulator's own moving base
    rec = ctl.recorder
    set_extra = getattr(rec, "set_extra", None) if rec is not None else None
    fk = ctl.gimbal.fk_quat_scalar
    begin, observe, done = (getattr(target, k, None) for k in ("begin", "observe", "done"))

    def body(res: Any, t_begin: float) -> None:
        q0 = ctl.start()
        stab = Stabiliser(ctl.gimbal, ctl.config, source, q0, dt=ctl.dt, lead=ctl.lead, options=opt,
                          modes=modes)
        if on_stabiliser is not None:
            on_stabiliser(stab)
        held: list[Quat] = []
        begun = [begin is None]
        clock = [0.0]               # this cycle's time, s since the run began

        def tgt(t: float) -> Quat:
            if not begun[0]:
                # where the payload is in E now: the base predicted to now · fk(the joints commanded)
                begin(t - t_begin, _hamilton(stab.base.at(t), fk(tuple(stab.limiter.q))))
                begun[0] = True
            q = target(t - t_begin) if target is not None else None
            if q is not None:
                return q
            if not held:
                s = stab.base.sample
                # locked heading: the base's at the start; a followed one: no offset from the base's
                follows = modes is not None and modes.axes[0].mode != "lock"
                held.append(level_with_heading(0.0 if follows or s is None else heading_of(s.q_EB)))
            return held[0]

        def on_state(state: Any) -> None:
            stab.observe(state.positions)
            if stab.state in (STATE_STALE, STATE_WAITING):
                q_EB = stab.base.sample.q_EB if stab.base.sample is not None else IDENTITY
            else:
                q_EB = stab.q_EB
            earth = truth() if truth is not None else _K.hamilton(q_EB, fk(state.positions))
            t_e = stab.target_earth
            err = _angle(*_hamilton(conjugate(t_e), earth))
            on = stab.state in (STATE_LOCKED, STATE_SATURATED)
            if stab.state == STATE_LOCKED and st.acquired_at is None:
                st.acquired_at = clock[0]
            if on:
                st.last_earth, st.last_error_deg = tuple(earth), err * _DEG   # type: ignore[assignment]
                if st.acquired_at is not None:
                    st.earth_errors.append(err * _DEG)
                    res.errors.append(err)
                else:
                    st.approach_cycles += 1
                    st.approach_max_deg = max(st.approach_max_deg, err * _DEG)
            if observe is not None and on:
                observe(clock[0], err * _DEG, stab.state)
            if set_extra is not None:
                set_extra((*earth, *t_e, *q_EB, err * _DEG, stab.state))

        ctl.on_state = on_state
        deadline = ctl.clock.now() + ctl.dt
        last_state = STATE_WAITING
        stale_since = 0.0
        ended: float | None = None            # when the source's input ended and its attitude went stale
        what = "the last joint pose" if opt.on_stale == "hold" else "the neutral pose"
        try:
            while ctl.clock.now() - t_begin < max_time and not (halted is not None and halted()):
                now = ctl.clock.now()
                clock[0] = now - t_begin
                if done is not None and done(clock[0]):
                    break
                fr = frame() if frame is not None else "earth"
                q, state = stab.step(now, tgt, fr)
                if state in (STATE_STALE, STATE_WAITING) and getattr(source, "closed", False):
                    if ended is None:
                        ended, st.source_ended = now, clock[0]
                        _tell(f"base attitude: end of input ({'no sample came' if not st.received else 'stale'} "
                              f"at {clock[0]:.2f} s): holding {what} {ctl.opt.settle_s:g} s, then stopping",
                              say, rec)
                    if now - ended >= ctl.opt.settle_s:
                        break
                elif state == STATE_STALE and last_state != STATE_STALE:
                    st.stale_episodes += 1
                    stale_since = now
                    age = stab.base.age
                    _tell(f"base attitude stale (no sample for {age:.3f} s > timeout {opt.timeout:g} s): "
                          f"holding {what}", say, rec)
                elif last_state == STATE_STALE and state != STATE_STALE:
                    _tell(f"base attitude back after {now - stale_since:.2f} s: stabilising again", say, rec)
                last_state = state
                st.locked += state == STATE_LOCKED
                st.saturated += state == STATE_SATURATED
                if state == STATE_SATURATED:
                    st.saturated_by[stab.limit] = st.saturated_by.get(stab.limit, 0) + 1
                st.stale += state == STATE_STALE
                st.waiting += state == STATE_WAITING
                ctl._cycle(None, q, stab.target_base, deadline, res, track=False)
                ctl.v_cmd = list(stab.limiter.v)       # brake from the limiter's velocity
                deadline = ctl._pace(deadline)
        finally:
            ctl.on_state = None

    try:
        return ctl.guarded(body)
    finally:
        ctl.on_state = None


def _tell(text: str, say: Callable[[str], None] | None, rec: Any) -> None:
    if say is not None:
        say(text)
    if rec is not None:
        rec.note(text)


def check_source(source: Any) -> BaseSource:
    """``source`` as a :class:`BaseSource` (anything with ``latest()``), or InputError."""
    if not callable(getattr(source, "latest", None)):
        raise InputError(f"base: expected a BaseSource (with latest()), got {type(source).__name__}")
    return source  # type: ignore[no-any-return]

