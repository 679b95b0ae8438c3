"""The streaming loop: target orientation → joint angles → one write → one read → telemetry.

One :class:`Controller` serves every use — trajectory playback, point moves,
live tracking — on any :class:`~gimbalctl.bus.ServoBus` (``sim://`` in sim
time, ``dxl://`` on the wall clock). It paces itself with the bus's clock and
never imports the simulator.

A *source* is anything with ``duration`` (s; ``math.inf`` for a live stream)
and ``target(t) -> (w, x, y, z)`` giving the orientation to hold at source
time ``t``; optionally ``q0``, the joint state its decomposition starts from
(absent or None: the rest state, as the feasibility check assumes). Live targets
are followed by :func:`gimbalctl.tracking.track` on a controller.

What a playback writes — the run-up that joins the trajectory at its velocity,
one goal per cycle on a fixed grid of source time including the end sample, the
lead, the settle — is defined once in :mod:`gimbalctl.playback`:
:func:`gimbalctl.sources.check_playback` judges exactly that sequence before
anything moves, so within the limits on the check means within them here.

Safety, on every exit path (the end, Ctrl-C/SIGTERM, an exception, a lost bus):
* every goal is clamped to the joint limits before it is written (and the bus
  refuses anything outside them); its velocity and acceleration are bounded by
  what was checked (:mod:`gimbalctl.playback`), and the moves the controller
  makes itself (start, run-up, braking, parking) stay within the limits by
  construction;
* on a normal end or an interrupt the joints decelerate within their
  acceleration limits, then the configured stop action runs (``torque_off``,
  ``hold`` or ``park``); on a bus or servo fault torque goes off at once,
  best effort;
* the recording is flushed and closed.

Tracking: a P-only X-series servo against its back-EMF line behaves like a
first-order lag with time constant ``T = b/kp = 885·128·2π / (P·4096·ω0)``
(45 ms for an XM430 at P = 800). With ``lead="auto"`` the goal is
``q(τ) + (T + dt/2)·q̇(τ)``: the lag's inverse plus half a control period for
the zero-order hold; ``q̇`` is a central difference of the decomposed path. The
lead is part of the goal the feasibility check judges (velocity and
acceleration of the goal, lead included).
"""
from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

from .bus import ServoBus, ServoState
from .config import GimbalConfig
from .errors import (BusError, BusTimeoutError, GimbalError, InputError, LimitError, PoseLimitError,
                     ProtocolError, ServoFault, decode_hardware_error)
from .playback import Goals, Limits, Playback, lead_time, servo_lag_time
from .realtime import loop_priority
from .servo_model import Compensator, ResponseModel, datasheet_model
from .signals import Terminated, interrupt_on
from .so3 import _kernels as _k
from .telemetry import Recorder

__all__ = ["Controller", "RunResult", "Source", "JointMove", "min_jerk_duration", "servo_lag_time",
           "quat_angle_scalar", "ControllerOptions", "playback_for", "loop_count"]

Quat = tuple[float, float, float, float]
Joints = tuple[float, float, float]


class Source(Protocol):
    duration: float

    def target(self, t: float) -> Quat: ...


START_SLACK = math.radians(10.0)   # rad a joint may start outside its limits (see Controller.start)


# --------------------------------------------------------------------------- small math

def quat_angle_scalar(a: Quat, b: Quat) -> float:
    """Angle (rad) between two unit quaternions, sign-agnostic, accurate for small angles."""
    aw, ax, ay, az = a
    return _k.quat_angle(*_k.hamilton((aw, -ax, -ay, -az), b))   # angle of conj(a) ⊗ b


def min_jerk_duration(delta: Sequence[float], vmax: Sequence[float], amax: Sequence[float],
                      minimum: float = 0.05) -> float:
    """Shortest duration (s) of a synchronised minimum-jerk joint move within velocity/acceleration limits.

    A quintic over T moves Δ with peak speed 1.875·Δ/T and peak acceleration 5.7735·Δ/T².
    """
    T = minimum
    for d, v, a in zip(delta, vmax, amax):
        d = abs(d)
        T = max(T, 1.875 * d / v, math.sqrt(5.7735 * d / a))
    return T


class JointMove:
    """A synchronised minimum-jerk move in joint space (used for the smooth start and parking)."""

    def __init__(self, q0: Sequence[float], q1: Sequence[float], duration: float):
        self.q0 = tuple(q0)
        self.q1 = tuple(q1)
        self.duration = max(duration, 1e-9)

    def at(self, t: float) -> Joints:
        s = min(max(t / self.duration, 0.0), 1.0)
        h = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
        return tuple(a + (b - a) * h for a, b in zip(self.q0, self.q1))  # type: ignore[return-value]


# --------------------------------------------------------------------------- results

@dataclass
class RunResult:
    """What a run did. Angles in degrees, times in seconds."""

    cycles: int = 0
    overruns: int = 0
    duration: float = 0.0           # bus-clock time the loop ran
    wall_time: float = 0.0
    rms_error_deg: float = 0.0      # orientation tracking error over the trajectory part
    max_error_deg: float = 0.0
    max_cycle_us: float = 0.0
    stopped_by: str = "end"         # end | interrupt (Ctrl-C) | terminated (SIGTERM) | fault | error
    fault: str | None = None
    start_move_s: float = 0.0
    missed_reads: int = 0           # replies lost or corrupted (and ridden out) during the run
    pauses: int = 0                 # times the playback was paused (and resumed)
    errors: list[float] = field(default_factory=list, repr=False)

    @property
    def ok(self) -> bool:
        return self.stopped_by == "end"


@dataclass
class ControllerOptions:
    """Loop settings. ``rate_hz`` None → the config's; ``stop`` None → the config's."""

    rate_hz: float | None = None
    rate_scale: float = 1.0          # trajectory time per bus-clock second
    lead: str | float = "auto"       # "auto", "off" or a lead time in s
    start_speed_scale: float = 0.5   # fraction of the joint limits used for the smooth start
    stop: str | None = None          # torque_off | hold | park
    settle_s: float = 0.3            # hold the final target this long before stopping
    max_missed_reads: int = 3        # consecutive lost/corrupt replies tolerated before the run stops
    progress: Callable[[float, float, float], None] | None = None   # (t, fraction, err_deg)
    say: Callable[[str], None] | None = None     # what the run tells its user as it happens (a pause)
    servo_model: ResponseModel | None = None   # the identified response (None: the datasheet lag)
    correction: bool = False         # the closed-loop correction beside the feedforward (servo_model.py)
    realtime_priority: int | None = None   # SCHED_FIFO priority of the loop on a paced clock (realtime.py)


def playback_for(config: GimbalConfig, options: ControllerOptions | None = None, start_at: float = 0.0
                 ) -> Playback:
    """How a :class:`Controller` on ``config`` with ``options`` plays a source from ``start_at``: what
    :func:`gimbalctl.sources.check_playback` must judge to judge that playback."""
    opt = options or ControllerOptions()
    rate = float(opt.rate_hz or config.bus.rate_hz)
    return Playback(rate=rate, lead=lead_time(opt.lead, config, 1.0 / rate, opt.servo_model), scale=opt.rate_scale,
                    start_at=float(start_at), settle=opt.settle_s > 0, start_scale=opt.start_speed_scale)


# --------------------------------------------------------------------------- the loop

def loop_count(loop: bool | int) -> float:
    """How many times ``loop`` plays: False → 1, True → ∞ (until Ctrl-C), an int N ≥ 1 → N."""
    if isinstance(loop, bool):
        return math.inf if loop else 1
    try:
        n = int(loop)
    except (TypeError, ValueError):
        raise InputError(f"loop: expected True, False or a number of plays ≥ 1, got {loop!r}") from None
    if n != loop or n < 1:
        raise InputError(f"loop: expected a number of plays ≥ 1, got {loop!r}")
    return n


class Controller:
    """A fixed-rate loop on one bus. ``solve_quat(q, previous)`` decomposes orientations."""

    def __init__(self, bus: ServoBus, gimbal, options: ControllerOptions | None = None,
                 recorder: Recorder | None = None):
        self.bus = bus
        self.gimbal = gimbal
        self.config: GimbalConfig = bus.config
        self.opt = options or ControllerOptions()
        self.recorder = recorder
        self.rate = float(self.opt.rate_hz or self.config.bus.rate_hz)
        self.dt = 1.0 / self.rate
        self.clock = bus.clock
        self.stop_action = self.opt.stop or self.config.stop
        self.lead = lead_time(self.opt.lead, self.config, self.dt, self.opt.servo_model)
        self.limits = Limits.of(self.config)
        self.lo = tuple(j.min for j in self.config.joints)
        self.hi = tuple(j.max for j in self.config.joints)
        self.q_cmd: list[float] = [0.0, 0.0, 0.0]
        self.v_cmd: list[float] = [0.0, 0.0, 0.0]
        self.last_state: ServoState | None = None
        self._t_run = 0.0          # bus-clock time the current run began (recording time base)
        self.time_base: float | None = None   # a fixed recording time base (a session of several runs)
        self.close_recorder = True            # False: the recording outlives each run (a session's)
        self._missed = 0           # consecutive missed reads
        self._fk: Callable[[Sequence[float]], Quat] = gimbal.fk_quat_scalar
        #: called with each cycle's state before it is recorded (a stabilised run adds its columns)
        self.on_state: Callable[[ServoState], None] | None = None
        self.comp = self._compensator()
        self._told_priority = False

    def _compensator(self) -> Compensator | None:
        """The servo-model feedforward and correction (None when the lead alone is the model)."""
        opt, cfg = self.opt, self.config
        model = opt.servo_model or datasheet_model(cfg)
        ff = opt.lead != "off" and (opt.servo_model is not None and model.feedforward)
        if not ff and not opt.correction:
            return None
        return Compensator(model, self.lead, self.dt, self.lo, self.hi, [j.max_acceleration for j in cfg.joints],
                           feedforward=ff, correction=opt.correction)

    # ----------------------------------------------------------- helpers
    def _clamp(self, q: Sequence[float]) -> Joints:
        lo, hi = self.lo, self.hi
        return (min(max(q[0], lo[0]), hi[0]), min(max(q[1], lo[1]), hi[1]), min(max(q[2], lo[2]), hi[2]))

    def _check_faults(self, st: ServoState) -> None:
        e = st.errors
        if e[0] or e[1] or e[2]:
            for j, bits in zip(self.config.joints, e):
                if bits:
                    raise ServoFault(servo_id=j.id, bits=bits, joint=j.name)

    def _cycle(self, traj_t: float | None, q_goal: Sequence[float], target: Quat | None, deadline: float,
               res: RunResult, track: bool, ref: tuple[Sequence[float], Sequence[float]] | None = None,
               learn: bool = False) -> ServoState:
        """Write, read, record. ``traj_t``: source time of this cycle (None outside the trajectory:
        start move, settling, braking, parking); the recording's ``t_s`` is bus-clock time since the
        run began, so it always increases. The goal is clamped to the limits here, once, and becomes
        the commanded state (``q_cmd``, and ``v_cmd`` from the step since the last command).
        With a servo model's compensator: ``ref`` is this cycle's path without lead (position,
        velocity), ``learn`` whether its error feeds the correction."""
        t0 = time.perf_counter()
        comp = self.comp
        if comp is not None:
            q_goal = comp.shape(q_goal, ref, learn)
        q_goal = self._clamp(q_goal)
        self.bus.write_goals(q_goal)
        qc, r = self.q_cmd, self.rate
        self.v_cmd = [(q_goal[0] - qc[0]) * r, (q_goal[1] - qc[1]) * r, (q_goal[2] - qc[2]) * r]
        self.q_cmd = list(q_goal)
        missed = ""
        try:
            st = self.bus.read_state()
            self._missed = 0
        except (BusTimeoutError, ProtocolError) as e:
            # One lost or corrupted reply is noise on a real bus: hold on for a few cycles with the
            # last state (the goals still go out), then give up and stop safely.
            self._missed += 1
            res.missed_reads += 1
            if self.last_state is None or self._missed > self.opt.max_missed_reads:
                raise
            st = self.last_state
            missed = f"missed read ({e})"
        self.last_state = st
        if comp is not None and not missed:
            comp.observe(st.positions, q_goal)
        meas_q = self._fk(st.positions)
        tgt = target if target is not None else self._fk(q_goal)
        err = quat_angle_scalar(tgt, meas_q)
        if track:
            res.errors.append(err)
        cyc = time.perf_counter() - t0
        overrun = self.clock.overran(deadline)
        res.cycles += 1
        res.overruns += overrun
        res.max_cycle_us = max(res.max_cycle_us, cyc * 1e6)
        e = st.errors
        fault = missed
        if e[0] or e[1] or e[2]:
            fault = "; ".join(f"servo {j.id} ({j.name}) 0x{b:02X} {'+'.join(decode_hardware_error(b))}"
                              for j, b in zip(self.config.joints, e) if b)
        if self.on_state is not None:
            self.on_state(st)
        if self.recorder is not None:
            self.recorder.record(self.clock.now() - self._t_run, tgt, q_goal, st.positions, st.velocities,
                                 err, cyc, overrun, fault, traj_t)
        if fault and not missed:
            self._check_faults(st)
        return st

    def _priority(self) -> int | None:
        """The loop's real-time priority: only on a clock that keeps to the wall clock (a sim:// run
        as fast as it can never sleeps: a real-time priority would only starve the machine)."""
        prio = self.opt.realtime_priority
        if not prio:
            return None
        told, self._told_priority = self._told_priority, True
        if not self.clock.realtime:
            if not told:
                self._tell(f"real-time priority {prio}: not applied, this sim:// run does not keep to real "
                           "time (sim://?realtime=1 does)")
            return None
        if not told:
            self._tell(f"loop at real-time priority {prio} (SCHED_FIFO)")
        return prio

    def _pace(self, deadline: float) -> float:
        """Sleep until ``deadline``; returns the next deadline (no catch-up burst after an overrun)."""
        now = self.clock.now()
        if now < deadline:
            self.clock.sleep_until(deadline)
            return deadline + self.dt
        return now + self.dt

    # ----------------------------------------------------------- phases
    def start(self) -> Joints:
        """Read the present joints, hold them as the goal and switch torque on. Returns them."""
        if not self.bus.torque_enabled:
            self.bus.configure()        # operating modes, limits (EEPROM: only with torque off)
        st = self.bus.read_state()
        self._check_faults(st)
        # A joint left free (torque off) may have sagged a little past a soft limit, e.g. onto a
        # hard stop: take it back inside (the goal is clamped). Far outside means the gimbal was
        # moved by hand or the config is wrong: refuse rather than swing a long way blind.
        for j, x in zip(self.config.joints, st.positions):
            if not (j.min - START_SLACK <= x <= j.max + START_SLACK):
                raise PoseLimitError(f"joint {j.name} is at {math.degrees(x):.1f} deg, outside its limits "
                                     f"[{math.degrees(j.min):.1f}, {math.degrees(j.max):.1f}] deg: move it "
                                     "inside by hand (torque is off) before starting", joint=j.name, position=x)
        q = self._clamp(st.positions)
        self.bus.write_goals(q)
        if self.comp is not None:
            self.comp.reset()
        if not self.bus.torque_enabled:
            self.bus.torque(True)
        self.q_cmd = list(q)
        self.v_cmd = [0.0, 0.0, 0.0]
        return q

    def move_joints(self, q1: Sequence[float], res: RunResult, *, speed_scale: float | None = None) -> None:
        """A smooth synchronised joint-space move from the last command to ``q1``."""
        s = self.opt.start_speed_scale if speed_scale is None else speed_scale
        q0 = list(self.q_cmd)
        T = min_jerk_duration([b - a for a, b in zip(q0, q1)],
                              [j.max_velocity * s for j in self.config.joints],
                              [j.max_acceleration * s for j in self.config.joints])
        mv = JointMove(q0, self._clamp(q1), T)
        t_start = self.clock.now()
        deadline = t_start + self.dt
        while True:
            tau = self.clock.now() - t_start
            self._cycle(None, mv.at(tau), None, deadline, res, track=False)
            deadline = self._pace(deadline)    # also after the last cycle: the next phase starts dt later
            if tau >= mv.duration:
                break

    def decelerate(self, res: RunResult) -> None:
        """Bring the commanded joints to rest within the acceleration limits."""
        q, v = list(self.q_cmd), list(self.v_cmd)
        amax = [j.max_acceleration for j in self.config.joints]
        deadline = self.clock.now() + self.dt
        for _ in range(int(5.0 * self.rate)):       # bounded: at most 5 s of braking
            if all(abs(x) < 1e-9 for x in v):
                break
            for i in range(3):
                dv = min(abs(v[i]), amax[i] * self.dt)
                v[i] -= math.copysign(dv, v[i])
                q[i] = min(max(q[i] + v[i] * self.dt, self.lo[i]), self.hi[i])
            self._cycle(None, q, None, deadline, res, track=False)
            deadline = self._pace(deadline)

    def finish(self, res: RunResult) -> None:
        """The configured stop action after the joints are at rest."""
        if self.stop_action == "park":
            park = self.config.orientations.get("park")
            if park is not None and park.joints is not None:
                self.move_joints(park.joints, res)
            elif park is not None and park.quat is not None:
                self.move_joints(self.gimbal.solve_quat(park.quat, tuple(self.q_cmd)), res)
            self.bus.torque(False)
        elif self.stop_action == "torque_off":
            self.bus.torque(False)
        else:   # "hold": torque stays on at the last goal, also after the bus is closed
            self.bus.keep_torque_on_close = True

    # ----------------------------------------------------------- the main entries
    def playback(self, start_at: float = 0.0) -> Playback:
        """How this controller plays a source from ``start_at`` (see :func:`playback_for`)."""
        return playback_for(self.config, self.opt, start_at)

    def run(self, source: Source, *, start_at: float = 0.0, loop: bool | int = False,
            pause: threading.Event | None = None) -> RunResult:
        """Play ``source`` from ``start_at`` (s): smooth start and run-up, the loop, a safe stop. Never leaves
        torque on after a fault; returns a :class:`RunResult` (``stopped_by`` says how it ended). The goals
        are those of :mod:`gimbalctl.playback` (what ``check_playback`` judges); a start that cannot be
        joined within the limits raises :class:`LimitError` before anything moves. ``loop``: False (once),
        an int N ≥ 1 (N times, back to the start smoothly between them) or True (until Ctrl-C).

        ``pause``: while this event is set (from another thread, e.g. a key reader) the playback pauses:
        it brakes to rest within the acceleration limits and holds; once cleared it resumes where it
        paused exactly as a playback started there (``--start-at`` τ): a smooth move back onto the path
        and the run-up at the path's velocity — so a pause adds only moves that are within the limits
        by construction."""
        pb = self.playback(start_at)
        times = loop_count(loop)

        def play_once(goals: Goals, res: RunResult) -> Goals:
            while (tau := self._play(goals, res, pause)) is not None:
                assert pause is not None
                self._hold_paused(tau, pause, res)
                try:
                    goals = self._approach(source, self.playback(tau), res)
                except LimitError as e:     # at run time, not bad input: the gimbal is holding
                    raise PoseLimitError(f"cannot resume: {e}") from e
            return goals

        def body(res: RunResult, t_begin: float) -> None:
            self.start()
            goals = self._approach(source, pb, res)
            res.start_move_s = self.clock.now() - t_begin
            goals = play_once(goals, res)
            played = 1
            while played < times:     # hold the end, back to the start smoothly, then again
                self._settle(source, goals, res)
                goals = play_once(self._approach(source, pb, res), res)
                played += 1
            self._settle(source, goals, res)

        return self.guarded(body)

    def _hold_paused(self, tau: float, pause: threading.Event, res: RunResult) -> None:
        """Brake, then hold the pose while ``pause`` is set. On a clock that is not real time (sim://)
        each held cycle also waits one period of wall time, so a pause does not run sim time away."""
        self._tell(f"paused at {tau:.3f} s")
        self.decelerate(res)
        res.pauses += 1
        q = tuple(self.q_cmd)
        deadline = self.clock.now() + self.dt
        wall = not self.clock.realtime
        while pause.is_set():
            self._cycle(None, q, None, deadline, res, track=False)
            deadline = self._pace(deadline)
            if wall:
                time.sleep(self.dt)
        self._tell(f"resumed at {tau:.3f} s")

    def _tell(self, text: str) -> None:
        """A note in the recording and, with ``say``, to the user."""
        if self.recorder is not None:
            self.recorder.note(text)
        if self.opt.say is not None:
            self.opt.say(text)

    def _approach(self, source: Source, pb: Playback, res: RunResult) -> Goals:
        """The start of a playback: a smooth joint move from the present command to the run-up's first
        point, then the run-up, which arrives at the first goal at the trajectory's velocity."""
        goals = Goals(source, pb, self.gimbal.solve_quat, self.limits, self.gimbal.start_state)
        path, problem = goals.runup()
        if problem is not None:
            raise LimitError(problem)
        self.move_joints(path[0], res)
        deadline = self.clock.now() + self.dt
        for q in path[1:]:
            self._cycle(None, q, None, deadline, res, track=False)
            deadline = self._pace(deadline)
        return goals

    def run_joints(self, q1: Sequence[float], *, speed_scale: float = 0.5) -> RunResult:
        """A smooth joint-space move to ``q1`` (rad) from the present pose, then the stop action."""

        def body(res: RunResult, t_begin: float) -> None:
            self.start()
            self.move_joints(self._clamp(q1), res, speed_scale=speed_scale)

        return self.guarded(body)

    def guarded(self, body: Callable[[RunResult, float], None]) -> RunResult:
        """Run ``body(res, t_begin)`` then brake and stop; on every exit path leave the servos safe
        (brake + stop action on Ctrl-C/SIGTERM, torque off at once on a bus fault or an error)
        and close the recording."""
        res = RunResult()
        wall0 = time.perf_counter()
        t_begin = self.clock.now()
        self._t_run = t_begin if self.time_base is None else self.time_base
        restore = interrupt_on()            # SIGTERM → Terminated, the same safe stop as Ctrl-C
        try:
            try:
                with loop_priority(self._priority()):
                    body(res, t_begin)
                self.decelerate(res)
                self.finish(res)
            except KeyboardInterrupt as e:
                res.stopped_by = "terminated" if isinstance(e, Terminated) else "interrupt"
                self._safe_stop(res, decelerate=True)
                if self.recorder is not None:
                    self.recorder.note(f"stopped: {'SIGTERM' if isinstance(e, Terminated) else 'interrupted'}")
            except (BusError, GimbalError) as e:
                res.stopped_by = "fault" if isinstance(e, BusError) else "error"
                res.fault = str(e)
                e.run_result = res   # type: ignore[attr-defined]  # the run up to the fault, for its report
                if self.recorder is not None:
                    self.recorder.note(f"stopped: {e}")
                self._safe_stop(res, decelerate=not isinstance(e, BusError))
                raise
            except BaseException as e:
                res.stopped_by = "error"
                res.fault = f"{type(e).__name__}: {e}"
                if self.recorder is not None:
                    self.recorder.note(f"stopped: {res.fault}")
                self._safe_stop(res, decelerate=False)
                raise
        finally:
            restore()
            if self.recorder is not None and self.close_recorder:
                self.recorder.close()
            res.duration = self.clock.now() - t_begin
            res.wall_time = time.perf_counter() - wall0
            if res.errors:
                res.rms_error_deg = math.degrees(math.sqrt(sum(e * e for e in res.errors) / len(res.errors)))
                res.max_error_deg = math.degrees(max(res.errors))
        return res

    def _play(self, goals: Goals, res: RunResult, pause: threading.Event | None = None) -> float | None:
        """The trajectory part: cycle k writes :meth:`Goals.at` (k) — the grid sample τ_k of source time,
        one look-ahead solve, the lead — and reads, records. The end sample (τ = duration) is always
        written. When the bus clock runs past a deadline (an overrun on a wall clock), the next cycle
        plays the grid sample of its time: grid samples are skipped, never invented. Returns None at
        the end, or the source time of the last cycle written when ``pause`` was set."""
        dur = goals.duration
        last = goals.last
        t0 = self.clock.now()
        deadline = t0 + self.dt
        progress = self.opt.progress
        k = 0
        sc = self.opt.rate_scale
        comp = self.comp
        while True:
            tau, g, tgt = goals.at(k)
            ref = goals.ref if comp is not None else None      # the path without lead, in real time
            if ref is not None:
                ref = (ref[0], (ref[1][0] * sc, ref[1][1] * sc, ref[1][2] * sc))
            self._cycle(tau, g, tgt, deadline, res, track=True, ref=ref, learn=True)
            if progress is not None and res.errors:
                progress(tau, tau / dur if dur and math.isfinite(dur) else 0.0, math.degrees(res.errors[-1]))
            deadline = self._pace(deadline)
            if k == last:
                return None
            if pause is not None and pause.is_set():
                return tau
            k = max(k + 1, int((self.clock.now() - t0) * self.rate + 0.5))
            if last is not None and k > last:
                k = last

    def _settle(self, source: Source, goals: Goals, res: RunResult) -> None:
        """Hold the path's end (without lead) briefly so the servos arrive."""
        if self.opt.settle_s <= 0 or not math.isfinite(source.duration) or goals.end is None:
            return
        tgt = source.target(source.duration)
        q = goals.end
        t0 = self.clock.now()
        deadline = t0 + self.dt
        while self.clock.now() - t0 < self.opt.settle_s:
            self._cycle(None, q, tgt, deadline, res, track=False, learn=True)   # the hold's error feeds the correction too
            deadline = self._pace(deadline)

    def _safe_stop(self, res: RunResult, decelerate: bool) -> None:
        """Best effort: brake (if the bus works), then the stop action; torque off if anything fails."""
        try:
            if decelerate and self.bus.is_open:
                self.decelerate(res)
                self.finish(res)
                return
        except BaseException:
            pass
        try:
            if self.bus.is_open:
                self.bus.torque(False)
        except BaseException:
            pass


def print_progress(stream=sys.stderr) -> Callable[[float, float, float], None]:
    """A one-line progress bar: time, percent, tracking error (refreshed ~10×/s of wall time)."""
    last = [0.0]

    def show(t: float, frac: float, err: float) -> None:
        now = time.perf_counter()
        if now - last[0] < 0.1 and frac < 1.0:
            return
        last[0] = now
        n = int(30 * min(max(frac, 0.0), 1.0))
        stream.write(f"\r[{'#' * n}{'.' * (30 - n)}] t={t:7.2f}s {100 * frac:5.1f}%  err {err:5.2f}°")
        stream.flush()

    return show
