"""The Python API: a gimbal session, the one place where sources, controller and bus are put together.

```python
import gimbalctl

with gimbalctl.connect(bus="sim://", config="yaw-pitch-roll", record="shoot.csv") as g:
    g.point(euler=(30, 60, 0), seq="ZYX", degrees=True)
    print(g.read().euler_deg)
    g.play("trajectories/lock-pass.csv", rate_scale=2)
    g.home()
```

Conventions are the project's: radians unless ``degrees=True``, quaternions scalar first
``(w, x, y, z)`` in the base frame, Euler sequences with scipy's letters, joints base → payload.

Safety is the CLI's: every move starts smoothly from the present pose and stays inside the limits;
between moves the gimbal holds its pose (torque on). Leaving the ``with`` block — normally, through
an exception or Ctrl-C — performs the config's stop action (``torque_off``, ``hold`` or ``park``;
override with ``stop=``); a bus or servo fault switches torque off at once. A Ctrl-C (or SIGTERM)
during a move brakes within the limits and raises :class:`Interrupted` (a ``KeyboardInterrupt``)
carrying the move's result. The recording, when asked for, is flushed on every exit path.

Live control: ``with g.live(timeout=0.5) as h:`` runs the tracking loop in a background thread while
the caller's own loop gives targets (``h.set(quat)``, ``h.set_euler(...)``, ``h.look_at(...)``); see
:class:`LiveHandle` for how it ends and what signals do. The CLI's moving commands are one-move
sessions of this module.

MuJoCo is imported only when ``sim://`` is used.
"""
from __future__ import annotations

import math
import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from . import so3
from .bus import ServoBus, open_bus
from .config import GimbalConfig
from . import control_table as ct
from .controller import Controller, ControllerOptions, LiveTarget, PacedClock, RunResult, Source, track
from .errors import (BusError, BusTimeoutError, GimbalError, InfeasibleError, InputError, ProtocolError,
                     ServoFault)
from .kinematics import Gimbal, Report, load_gimbal
from .sources import SplineSource, check_playback, point_source, retimed_source
from .telemetry import Tee, open_recorder

__all__ = ["connect", "Session", "LiveHandle", "State", "Move", "Plan", "Cycle", "Interrupted", "plan_play",
           "read_play", "check", "check_move", "left_to_watchdog", "STOP_ACTIONS"]

Quat = tuple[float, float, float, float]
Joints = tuple[float, float, float]
STOP_ACTIONS = ("torque_off", "hold", "park")


# --------------------------------------------------------------------------- plain data

@dataclass(frozen=True)
class State:
    """One read of the gimbal. Angles in rad (``*_deg`` properties in degrees), velocities rad/s,
    ``errors`` the Hardware Error Status bits per servo (0 = healthy), ``time`` the bus clock (s)."""

    time: float
    joints: Joints
    velocities: Joints
    errors: tuple[int, int, int]
    quat: Quat
    euler: Joints
    sequence: str

    @property
    def joints_deg(self) -> Joints:
        return tuple(math.degrees(x) for x in self.joints)  # type: ignore[return-value]

    @property
    def euler_deg(self) -> Joints:
        return tuple(math.degrees(x) for x in self.euler)  # type: ignore[return-value]


@dataclass(frozen=True)
class Move:
    """What one move did. ``stopped_by``: end | interrupt | terminated | fault | error; ``reached`` the
    measured state after it; errors in degrees (over the trajectory part), times in seconds."""

    what: str
    stopped_by: str
    duration: float
    cycles: int
    overruns: int
    missed_reads: int
    rms_error_deg: float
    max_error_deg: float
    fault: str | None
    note: str
    reached: State | None
    result: RunResult = field(repr=False)

    @property
    def ok(self) -> bool:
        return self.stopped_by == "end"


@dataclass(frozen=True)
class Cycle:
    """One control cycle, as handed to ``on_cycle``: times in s, angles in rad, ``err`` in rad."""

    t: float
    traj_t: float | None
    target: Quat
    commanded: Joints
    measured: Joints
    velocities: Joints
    err: float
    cycle_s: float
    overrun: bool
    fault: str


@dataclass(frozen=True)
class Plan:
    """A checked playback, ready to run: the source, where to start (source time), its speed, the check
    report and a note (e.g. how much retiming added). Made by :func:`plan_play`, needs no bus."""

    what: str
    source: Source
    start_at: float
    rate_scale: float
    report: Report
    note: str = ""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (``signal == "interrupt"``) or SIGTERM (``"terminated"``) during a move, after braking.
    ``move`` holds what the move did up to there."""

    def __init__(self, move: Move):
        super().__init__(move.stopped_by)
        self.move = move
        self.signal = move.stopped_by


# --------------------------------------------------------------------------- planning (no bus)

def _trajectory(trajectory: Any, euler: str | None, degrees: bool | None) -> Any:
    from .trajectory import Trajectory, read_trajectory

    if isinstance(trajectory, Trajectory):
        return trajectory
    if isinstance(trajectory, (str, os.PathLike)):
        return read_trajectory(trajectory, euler=euler, degrees=degrees)
    raise InputError(f"trajectory: expected a path or a Trajectory, got {type(trajectory).__name__}")


def check(gimbal: Gimbal, trajectory: Any, *, rate_hz: float, rate_scale: float = 1.0, winding: str = "short",
          euler: str | None = None, degrees: bool | None = None) -> Report:
    """The feasibility report of playing ``trajectory`` (a path or a :class:`Trajectory`) on ``gimbal``."""
    traj = _trajectory(trajectory, euler, degrees)
    return check_playback(gimbal, traj, rate_hz, rate_scale, traj.source, winding)


def read_play(trajectory: Any, *, rate_scale: float = 1.0, start_at: float = 0.0, euler: str | None = None,
              degrees: bool | None = None) -> Any:
    """The checks of a playback's options and the trajectory they apply to: ``rate_scale`` in range, the
    trajectory read (a path or a :class:`Trajectory`), ``start_at`` inside it. Returns the trajectory."""
    if not (math.isfinite(rate_scale) and 0.01 <= rate_scale <= 100):
        raise InputError(f"--rate-scale: expected 0.01 to 100, got {rate_scale}")
    traj = _trajectory(trajectory, euler, degrees)
    if not (0.0 <= start_at <= traj.duration):
        raise InputError(f"--start-at: expected 0 to {traj.duration:.3f} s (the trajectory's duration), "
                         f"got {start_at}")
    return traj


def plan_play(gimbal: Gimbal, trajectory: Any, *, rate_hz: float, rate_scale: float = 1.0,
              start_at: float = 0.0, winding: str = "short", retime: bool = False, euler: str | None = None,
              degrees: bool | None = None, config_name: str = "the gimbal", name: str | None = None) -> Plan:
    """Read and check a trajectory and make it playable: refuses (``InfeasibleError``, with the report)
    an infeasible one unless ``retime``, which slows it down where needed. Touches no bus. ``name``
    names the trajectory in messages (default: its source)."""
    traj = read_play(trajectory, rate_scale=rate_scale, start_at=start_at, euler=euler, degrees=degrees)
    name = name or str(traj.source or "trajectory")
    rep = check_playback(gimbal, traj, rate_hz, rate_scale, name, winding)
    spline = traj.spline(boundary="rest", winding=winding)
    if rep.ok:
        return Plan(f"play {name}", SplineSource(spline, traj.start, traj.duration), start_at, rate_scale, rep)
    if retime:
        # retimed in playback time (trajectory time / rate-scale); the source then runs at scale 1
        src, r = retimed_source(gimbal, spline, traj.start, traj.duration, rate_hz, scale=rate_scale)
        note = f"{name}: retimed from {r.original_duration:.3f} s to {r.duration:.3f} s (+{r.time_added:.3f} s)"
        return Plan(f"play {name}", src, float(np.interp(start_at / rate_scale, r.tau, r.times)), 1.0, rep, note)
    hint = ("(a joint limit forces a jump: no time law fixes that; change the path or the limits)"
            if rep.jumps else "(use --retime to slow it down where needed)")
    raise InfeasibleError(f"{name}: not playable on {config_name} as it is:\n{rep.summary()}\n{hint}", report=rep)


def check_move(duration: float | None, max_speed_deg: float | None) -> None:
    """The time law of a point move: a positive ``duration`` (s), or else a peak speed in (0, 1000] deg/s."""
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise InputError(f"--duration: expected a positive number of seconds, got {duration:g}")
    if duration is None and not (max_speed_deg is not None and 0 < max_speed_deg <= 1000):
        raise InputError(f"--max-speed: expected more than 0 and at most 1000 deg/s, got {max_speed_deg}")


def _target(quat: Sequence[float] | None, euler: Sequence[float] | None, seq: str | None, degrees: bool,
            look_at: Sequence[float] | None, current: Quat) -> Quat:
    from .targets import look_at as _look_at

    given = [k for k, v in (("quat", quat), ("euler", euler), ("look_at", look_at)) if v is not None]
    if len(given) != 1:
        raise InputError("point: give exactly one of quat=, euler= (with seq=), look_at= or joints=")
    if quat is not None:
        q = so3.quat_normalize(np.asarray(quat, dtype=float))
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    if euler is not None:
        if seq is None:
            raise InputError("point: euler= needs seq=, e.g. seq=\"ZYX\"")
        a = [math.radians(x) for x in euler] if degrees else [float(x) for x in euler]
        return so3.scalar.euler_to_quat((a[0], a[1], a[2]), so3.check_seq(seq))
    assert look_at is not None
    return _look_at(tuple(float(x) for x in look_at), current)


# --------------------------------------------------------------------------- the session

class _CallbackSink:
    """The controller's recorder interface calling ``on_cycle(Cycle)`` every cycle."""

    def __init__(self, on_cycle: Callable[[Cycle], None]):
        self.on_cycle = on_cycle

    def record(self, t: float, target: Sequence[float], cmd: Sequence[float], meas: Sequence[float],
               vel: Sequence[float], err: float, cyc: float, overrun: bool, fault: str = "",
               traj_t: float | None = None) -> None:
        self.on_cycle(Cycle(t, traj_t, tuple(target), tuple(cmd), tuple(meas), tuple(vel),  # type: ignore[arg-type]
                            err, cyc, bool(overrun), fault))

    def note(self, text: str) -> None:
        pass

    def close(self) -> None:
        pass


class Session:
    """An open gimbal: moves, state, checks, live control. Make one with :func:`connect`; close it (or
    leave its ``with`` block) to run the stop action.

    A lost bus or servo ends the move with torque off and raises a ``BusError``; when a servo does not
    answer the torque-off, the error says so (see :func:`left_to_watchdog`)."""

    def __init__(self, bus: ServoBus, config: GimbalConfig, gimbal: Gimbal, url: str, *,
                 options: ControllerOptions, stop: str, sinks: Sequence[Any] = (), paced: bool = False):
        self.bus, self.config, self.gimbal, self.url = bus, config, gimbal, url
        self.stop = stop
        self._sinks = list(sinks)
        sink = None if not sinks else sinks[0] if len(sinks) == 1 else Tee(*sinks)
        self._ctl = Controller(bus, gimbal, options, sink)   # type: ignore[arg-type]
        if paced and not self._ctl.clock.realtime:
            self._ctl.clock = PacedClock(self._ctl.clock)    # a live view of sim:// runs in real time
        self._ctl.close_recorder = False          # one recording for the whole session
        self._ctl.time_base = self._ctl.clock.now()   # its t_s counts from the session's start
        self._closed = False
        self._guarding = False
        self._live: LiveHandle | None = None

    # ----------------------------------------------------------- context
    def __enter__(self) -> "Session":
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        self.close(exc)

    @property
    def rate_hz(self) -> float:
        return self._ctl.rate

    @property
    def view_url(self) -> str | None:
        """The live view's ``ws://`` address, when ``view=`` was given."""
        return next((s.url for s in self._sinks if hasattr(s, "url")), None)

    @property
    def controller(self) -> Controller:
        """The loop this session drives (for telemetry users; moves go through the session)."""
        return self._ctl

    # ----------------------------------------------------------- state
    def read(self) -> State:
        """Read the servos now: joints, velocities, errors, orientation (quaternion and Euler angles in
        the gimbal's own sequence)."""
        self._open()
        with self._faults():
            return self._state(self.bus.read_state())

    @property
    def state(self) -> State:
        """Same as :meth:`read`."""
        return self.read()

    def check(self, trajectory: Any, *, rate_scale: float = 1.0, winding: str = "short",
              euler: str | None = None, degrees: bool | None = None) -> Report:
        """The feasibility report of ``trajectory`` on this gimbal (``report.to_dict()`` is what
        ``gimbalctl check --json`` prints). Moves nothing."""
        return check(self.gimbal, trajectory, rate_hz=self.rate_hz, rate_scale=rate_scale, winding=winding,
                     euler=euler, degrees=degrees)

    # ----------------------------------------------------------- moves (blocking)
    def run(self, plan: Plan, *, loop: bool = False) -> Move:
        """Play a :class:`Plan` (from :func:`plan_play`)."""
        self._open()
        self._ctl.opt.rate_scale = plan.rate_scale
        with self._faults():
            return self._moved(plan.what, self._ctl.run(plan.source, start_at=plan.start_at, loop=loop), plan.note)

    def play(self, trajectory: Any, *, retime: bool = False, rate_scale: float = 1.0, start_at: float = 0.0,
             winding: str = "short", euler: str | None = None, degrees: bool | None = None,
             loop: bool = False) -> Move:
        """Check, then play a trajectory (a file path or a :class:`~gimbalctl.trajectory.Trajectory`):
        a smooth start from the present pose, the trajectory, a stop at rest (holding). Raises
        ``InfeasibleError`` (with the report) for an infeasible one unless ``retime``."""
        plan = plan_play(self.gimbal, trajectory, rate_hz=self.rate_hz, rate_scale=rate_scale,
                         start_at=start_at, winding=winding, retime=retime, euler=euler, degrees=degrees,
                         config_name=self.config.name)
        return self.run(plan, loop=loop)

    def point(self, quat: Sequence[float] | None = None, *, euler: Sequence[float] | None = None,
              seq: str | None = None, degrees: bool = False, look_at: Sequence[float] | None = None,
              joints: Sequence[float] | None = None, duration: float | None = None,
              max_speed_deg: float | None = 60.0, what: str = "point") -> Move:
        """A smooth move to one orientation — ``quat`` (w, x, y, z), ``euler`` angles with ``seq``
        (radians unless ``degrees``), a ``look_at`` direction (base frame), or ``joints`` (rad, or
        degrees with ``degrees``) — along the geodesic with a minimum-jerk time law over ``duration`` s
        or at ``max_speed_deg``; in joint space where a limit blocks the geodesic. ``Move.note`` says
        when the move was slowed down or went through joint space."""
        check_move(duration, max_speed_deg)
        self._open()
        with self._faults():
            present = self.bus.read_state().positions
            if joints is not None:
                q1 = tuple(math.radians(x) if degrees else float(x) for x in joints)
                for j, x in zip(self.config.joints, q1):
                    if not j.min <= x <= j.max:
                        raise InputError(f"joints: {j.name} {math.degrees(x):.2f} deg is outside its limits "
                                         f"[{math.degrees(j.min):.2f}, {math.degrees(j.max):.2f}] deg")
                return self._moved(what, self._ctl.run_joints(q1), "")
            target = _target(quat, euler, seq, degrees, look_at, self.gimbal.fk_quat_scalar(present))
            source, note = point_source(self.gimbal, present, target, self.rate_hz, duration, max_speed_deg)
            res = (self._ctl.run_joints(self.gimbal.solve_quat(target, present)) if source is None
                   else self._ctl.run(source))
            return self._moved(what, res, note)

    def home(self) -> Move:
        """Move to the config's ``home`` orientation."""
        home = self.config.orientations.get("home")
        if home is None:
            raise InputError(f"{self.config.source}: no [orientations.home] in the config")
        if home.joints is not None:
            return self.point(joints=home.joints, what="home")
        return self.point(home.quat, what="home")

    def park(self) -> Move:
        """Move to the park pose and switch torque off (also when interrupted: a Ctrl-C parks too). The
        session stays open: the next move switches torque on again."""
        if "park" not in self.config.orientations:
            raise InputError(f"{self.config.source}: no [orientations.park] in the config")
        self._open()
        ctl = self._ctl
        ctl.stop_action = "park"               # guarded's stop: brake, park, torque off
        try:
            with self._faults():
                res = ctl.guarded(lambda res, t0: ctl.start())
        finally:
            ctl.stop_action = "hold"
            self.bus.keep_torque_on_close = False
        return self._moved("park", res, "")

    def torque(self, on: bool) -> None:
        """Torque on (holding the present position) or off."""
        self._open()
        with self._faults():
            if on:
                self._ctl.start()
            else:
                self.bus.torque(False)

    # ----------------------------------------------------------- live control (non-blocking)
    def live(self, *, timeout: float = 0.5, max_time: float = math.inf,
             on_unreachable: Callable[[Exception, str], None] | None = None) -> "LiveHandle":
        """Start following live targets in a background thread and return the :class:`LiveHandle` that
        takes them (``h.set(quat)``, ``h.set_euler(...)``, ``h.look_at(...)``); use it as a ``with``
        block. The loop is :func:`gimbalctl.controller.track`: within the velocity and acceleration
        limits, a target older than ``timeout`` s (wall clock) brakes the gimbal to a stop, holding,
        until a new one comes. See :class:`LiveHandle` for how it ends."""
        check_live(timeout, max_time)
        self._open()
        h = LiveHandle(self, timeout, max_time, on_unreachable)
        self._live = h
        h._start()
        return h

    # ----------------------------------------------------------- closing
    def close(self, exc: BaseException | None = None) -> None:
        """Perform the stop action (the config's, or ``stop=`` given to :func:`connect`), close the
        bus and the recording. Idempotent. After a bus fault torque is already off: nothing moves.
        A live loop still running is stopped (braked) first."""
        if self._closed:
            return
        live_error = None
        if self._live is not None:
            try:
                self._live.stop()
            except BaseException as e:       # noqa: BLE001 - raised below, after the stop action
                live_error = e
                exc = exc or e
        self._closed = True
        try:
            if self.bus.is_open and not isinstance(exc, BusError):
                res = RunResult()
                try:
                    with self._faults():
                        self._stop_now(self.stop, res)
                except BaseException:
                    self.bus.keep_torque_on_close = False      # the bus's close switches torque off
                    raise
        finally:
            try:
                self.bus.close()
            finally:
                _close_all(self._sinks)
        if live_error is not None and exc is live_error:
            raise live_error        # the live loop's fault, not seen by anyone yet

    # ----------------------------------------------------------- internals
    def _open(self) -> None:
        if self._closed:
            raise InputError("this gimbal session is closed; connect() again")
        if self._live is not None:
            raise InputError("live control is running: give targets through its handle, or stop it first")
        self._ctl.stop_action = "hold"     # between moves the gimbal holds; the stop action is for close()

    @contextmanager
    def _faults(self) -> Iterator[None]:
        """A lost bus or servo inside: say which servos do not answer a torque-off (once, outermost)."""
        if self._guarding:
            yield
            return
        self._guarding = True
        try:
            yield
        except ServoFault:      # the servo answers: the safe stop switched it off
            raise
        except BusError as e:
            if not self.bus.is_open:
                raise
            new = left_to_watchdog(self.bus, self.config, e)
            if new is e:
                raise
            raise new from e
        finally:
            self._guarding = False

    def _state(self, st: Any) -> State:
        q = self.gimbal.fk_quat_scalar(st.positions)
        e = so3.scalar.quat_to_euler(q, self.gimbal.sequence)
        return State(st.time, tuple(st.positions), tuple(st.velocities), tuple(st.errors),  # type: ignore[arg-type]
                     tuple(q), tuple(e), self.gimbal.sequence)   # type: ignore[arg-type]

    def _stop_now(self, action: str, res: RunResult) -> None:
        ctl = self._ctl
        if action == "hold":
            ctl.stop_action = "hold"
            ctl.finish(res)
            return
        if action == "park" and not self.bus.torque_enabled:
            ctl.start()
        if self.bus.torque_enabled or action == "park":
            ctl.stop_action = action
            ctl.finish(res)
        self.bus.keep_torque_on_close = False
        ctl.stop_action = "hold"

    def _moved(self, what: str, res: RunResult, note: str) -> Move:
        reached = None
        if self.bus.is_open and res.stopped_by in ("end", "interrupt", "terminated"):
            try:
                reached = self._state(self.bus.read_state())
            except Exception:       # noqa: BLE001 - the move's result matters more than this read
                reached = None
        mv = Move(what, res.stopped_by, res.duration, res.cycles, res.overruns, res.missed_reads,
                  res.rms_error_deg, res.max_error_deg, res.fault, note, reached, res)
        if res.stopped_by in ("interrupt", "terminated"):
            raise Interrupted(mv)
        return mv


def check_live(timeout: float, max_time: float) -> None:
    """The options of live control: ``timeout`` 0.01 to 60 s, ``max_time`` positive (``math.inf``: none)."""
    if not (0.01 <= timeout <= 60):
        raise InputError(f"--timeout: expected 0.01 to 60 s, got {timeout}")
    if not max_time > 0:
        raise InputError(f"--max-time: expected a positive number of seconds, got {max_time}")


class LiveHandle:
    """Live control of a session: the control loop runs in a background thread; this handle, used from
    the caller's own loop, thread or coroutine, gives it targets. Made by :meth:`Session.live`.

    * :meth:`set` (a quaternion), :meth:`set_euler`, :meth:`look_at`: a new target, followed within the
      limits. Reachability is judged as the target arrives: an unreachable one raises
      ``UnreachableError`` here and the last good target stays. They return at once (a solve, µs).
    * A target older than the session's ``timeout`` brakes the gimbal to a stop; it holds there.
    * :meth:`read` — the state measured at the loop's latest cycle (no bus access from this thread).
    * :meth:`end` — no more targets: the loop reaches the last one, holds it ``settle_s`` and ends;
      :meth:`wait` blocks until the loop ends (also ``max_time``) and returns its :class:`Move`.
    * :meth:`stop` — brake now and return the :class:`Move`; leaving the ``with`` block does this.

    Leaving the block through an exception stops the loop (braking) before the exception goes on, so
    the session's stop action and the recording's flush follow as for any move; Ctrl-C (or SIGTERM)
    there raises :class:`Interrupted` carrying the live run's move. A bus fault in the loop switches
    torque off at once; the next call of the handle raises it.

    Signals: Python runs signal handlers in the main thread only. When the handle is made in the main
    thread it makes SIGTERM raise there (as Ctrl-C does) while the loop runs, so ``kill`` stops the
    gimbal safely as Ctrl-C does; the waits for the loop to brake hold a second Ctrl-C until it is done.
    When it is made in another thread, no handler is touched: Ctrl-C and SIGTERM reach the main thread
    only, and it is that thread's code which must end the block (or call :meth:`stop`). If the thread
    that made the handle ends without stopping it, the loop notices, brakes and stops by itself.
    """

    def __init__(self, session: Session, timeout: float, max_time: float,
                 on_unreachable: Callable[[Exception, str], None] | None):
        self._session, self._ctl = session, session._ctl
        self.timeout, self.max_time = timeout, max_time
        self._on_unreachable = on_unreachable
        #: what the loop follows (the readers of :mod:`gimbalctl.live` feed it directly)
        self.target = LiveTarget(accept=lambda q: session.gimbal.solve_quat(q))
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._result: RunResult | None = None
        self._error: BaseException | None = None
        self._restore: Callable[[], bool] = lambda: True
        self.move: Move | None = None

    # ----------------------------------------------------------- context
    def __enter__(self) -> "LiveHandle":
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        if exc is None:
            self.stop()
            return
        self.target.stop()
        self._join()
        if self._result is not None and self.move is None:
            res = self._result
            if isinstance(exc, KeyboardInterrupt) and not isinstance(exc, Interrupted):
                from .signals import Terminated
                res.stopped_by = "terminated" if isinstance(exc, Terminated) else "interrupt"
                rec = self._ctl.recorder
                if rec is not None:
                    rec.note(f"stopped: {'SIGTERM' if res.stopped_by == 'terminated' else 'interrupted'}")
                self._release()
                self._session._moved("live", res, "")       # raises Interrupted(move)
            res.stopped_by = "error"
            res.fault = f"{type(exc).__name__}: {exc}"
        self._release()
        # any other exception goes on (the loop is stopped and braked; the session's stop action follows)

    # ----------------------------------------------------------- targets
    def set(self, quat: Sequence[float], where: str = "") -> None:
        """A new target orientation, ``(w, x, y, z)`` in the base frame; ``where`` names it in messages."""
        self._check_running()
        q = so3.quat_normalize(np.asarray(quat, dtype=float))
        self.target.set((float(q[0]), float(q[1]), float(q[2]), float(q[3])), where)

    def set_euler(self, angles: Sequence[float], seq: str, *, degrees: bool = False) -> None:
        """A new target from Euler angles (scipy's letters: ``"ZYX"`` intrinsic, ``"zyx"`` extrinsic)."""
        self.set(_target(None, angles, seq, degrees, None, self.commanded))

    def look_at(self, direction: Sequence[float]) -> None:
        """A new target pointing the optical (x) axis along ``direction`` (base frame), the roll kept
        nearest the present command."""
        self.set(_target(None, None, None, False, direction, self.commanded))

    def end(self) -> None:
        """No more targets: the loop reaches the last one, holds it ``settle_s`` and ends (:meth:`wait`)."""
        self.target.close()

    # ----------------------------------------------------------- state
    @property
    def running(self) -> bool:
        return not self._done.is_set()

    @property
    def received(self) -> int:
        """How many targets were accepted."""
        return self.target.received

    @property
    def commanded(self) -> Quat:
        """The orientation of the joints commanded last (the follower's, without the lead)."""
        return self._session.gimbal.fk_quat_scalar(tuple(self._ctl.q_cmd))

    def read(self) -> State:
        """The state measured at the loop's latest cycle."""
        st = self._ctl.last_state
        if st is None:
            raise InputError("live: no state measured yet")
        return self._session._state(st)

    # ----------------------------------------------------------- ending
    def wait(self, timeout: float | None = None) -> Move | None:
        """Block until the loop ends (:meth:`end` and the last target reached, ``max_time``, a fault) and
        return its :class:`Move` (raise its error); None if ``timeout`` s passed first. Ctrl-C here
        interrupts the wait (leave the ``with`` block to stop the loop)."""
        import time

        limit = math.inf if timeout is None else time.monotonic() + timeout
        while not self._done.wait(min(0.1, max(limit - time.monotonic(), 0.0))):
            if time.monotonic() >= limit:
                return None
        return self._finish()

    def stop(self) -> Move:
        """Brake now, hold, and return the live run's :class:`Move` (raise its error). Idempotent."""
        self.target.stop()
        self._join()
        return self._finish()

    # ----------------------------------------------------------- internals
    def _start(self) -> None:
        from .signals import interrupt_on

        owner = threading.current_thread()
        self.target.owner = owner
        self._restore = interrupt_on()      # main thread: SIGTERM raises here while the loop runs
        ctl, clock = self._ctl, self._ctl.clock

        def body() -> None:
            try:
                with self._session._faults():
                    self._result = track(ctl, self.target, timeout=self.timeout, max_time=self.max_time,
                                         on_unreachable=self._on_unreachable)
            except BaseException as e:      # noqa: BLE001 - handed to the handle's user
                self._error = e
            finally:
                ctl.clock = clock               # track paces a sim clock for the run only
                self._done.set()

        self._thread = threading.Thread(target=body, name="gimbalctl-live", daemon=False)
        try:
            self._thread.start()
        except BaseException:
            self._release()
            raise

    def _join(self) -> None:
        """Wait for the loop to end, holding Ctrl-C/SIGTERM (main thread) until it has braked."""
        from .signals import DeferSignals

        if self._thread is None:
            return
        with DeferSignals():
            self._done.wait()
            self._thread.join()

    def _release(self) -> None:
        if self._restore():
            self._restore = lambda: True
        if self._session._live is self:
            self._session._live = None

    def _finish(self) -> Move:
        self._release()
        if self._error is not None:
            raise self._error
        if self.move is None:
            assert self._result is not None
            self.move = self._session._moved("live", self._result, "")
        return self.move

    def _check_running(self) -> None:
        if self._done.is_set():
            if self._error is not None:
                raise self._error
            raise InputError("live: the control loop has ended; start another with session.live()")


def left_to_watchdog(bus: Any, cfg: GimbalConfig, err: BusError) -> BusError:
    """``err`` (a lost bus or servo), saying which servos do not answer a torque-off afterwards: an
    unreachable servo is left to its bus watchdog, which stops it with torque on, holding its position."""
    lost = []
    for j in cfg.joints:
        try:
            bus.write_register(j.name, ct.TORQUE_ENABLE, 0)
        except (ProtocolError, ServoFault):
            pass                # it answered (garbled, or with an error status): it heard the write
        except BusError:
            lost.append(f"servo {j.id} ({j.name})")
    if not lost:
        return err
    watchdog = getattr(bus, "watchdog_ms", cfg.bus.watchdog_ms)
    one = len(lost) == 1
    who = f"{', '.join(lost)} {'does' if one else 'do'} not answer"
    it, its = ("it", "its") if one else ("them", "their")
    how = (f"left to {its} bus watchdog, which stops {it} within {watchdog} ms with torque on, holding {its} "
           "position" if watchdog else f"left holding {its} last goal with torque on (the bus watchdog is off)")
    msg = (f"{err}; {who}, so torque off cannot be confirmed there: "
           f"{'an unreachable servo is' if one else 'unreachable servos are'} {how}; "
           f"switch torque off (gimbalctl torque off) or power down once {'it answers' if one else 'they answer'} "
           "again")
    return BusTimeoutError(msg, servo_id=getattr(err, "servo_id", None))


def _close_all(sinks: Sequence[Any]) -> None:
    """Close every sink, the later ones even when an earlier one fails."""
    errors = []
    for s in sinks:
        try:
            s.close()
        except Exception as e:      # noqa: BLE001 - re-raised below, after the others are closed
            errors.append(e)
    if errors:
        raise errors[0]


def connect(bus: str | None = None, config: str | Path | GimbalConfig | None = None, *,
            record: str | Path | None = None, view: Any = False, stop: str | None = None,
            lead: str | float = "auto", rate_hz: float | None = None,
            on_cycle: Callable[[Cycle], None] | None = None, meta: dict[str, str] | None = None,
            progress: Callable[[float, float, float], None] | None = None,
            record_options: dict[str, object] | None = None, say: Callable[[str], None] | None = None) -> Session:
    """Open a gimbal: ``bus`` a URL (default: the config's, ``sim://``), ``config`` a path, a shipped
    config's name or a loaded config (default: the shipped default).

    ``record`` writes one row per control cycle for the whole session (CSV, or MCAP for ``.mcap``;
    ``record_options`` go into an MCAP's metadata); it is created once the bus is open, so a bad URL
    never creates or truncates it. ``view`` serves the live Foxglove view (``True``: 127.0.0.1:8765, a
    port number, or a :class:`gimbalctl.view.ViewOptions`, whose ``wait`` holds until a client
    subscribes); it keeps a ``sim://`` session to real time. ``on_cycle(Cycle)`` is called every cycle
    from the control loop (keep it short); ``progress(t, fraction, err_deg)`` during playback. ``stop``
    overrides the config's stop action on close; ``lead`` ("auto", "off" or seconds) and ``rate_hz`` as
    the CLI's ``--lead`` and ``--rate``; ``say(text)`` gets the view's address and waiting lines.
    Nothing moves until the first move; reading the state needs no torque. Bad options raise before
    the bus opens."""
    cfg, gimbal = load_gimbal(config)
    stop = stop or cfg.stop
    if stop not in STOP_ACTIONS:
        raise InputError(f"stop: expected one of {', '.join(STOP_ACTIONS)}, got {stop!r}")
    if stop == "park" and "park" not in cfg.orientations:
        raise InputError(f"stop: park needs [orientations.park] in {cfg.source}")
    url = bus or cfg.bus.url
    options = ControllerOptions(rate_hz=rate_hz, lead=lead, progress=progress)
    rate = rate_hz or cfg.bus.rate_hz
    view_opt = None
    if view is not False and view is not None:
        from .view import DEFAULT_PORT, ViewOptions, view_settings
        view_opt = view if isinstance(view, ViewOptions) else \
            view_settings("127.0.0.1", DEFAULT_PORT if view is True else int(view), False)
    info = {"config": cfg.name, **(meta or {})}
    info.setdefault("bus", url)
    sinks: list[Any] = []
    b = None
    try:
        if view_opt is not None:            # its port is taken before the bus opens
            from .view import LiveView
            live_view = LiveView(cfg, view_opt, rate_hz=rate, meta=info)
            sinks.append(live_view)
            if say is not None:
                say(f"view: {live_view.url} (Foxglove: Open connection → Foxglove WebSocket)")
        b = open_bus(url, cfg)
        if record is not None:
            try:
                sinks.insert(0, open_recorder(record, cfg, rate_hz=rate, meta=info, options=record_options))
            except OSError as e:      # e.g. the header does not fit on the device
                raise InputError(f"--record {record}: cannot write recording: {e.strerror or e}") from None
        if view_opt is not None and view_opt.wait:
            if say is not None:
                say("view: waiting for a client before moving (Ctrl-C to give up)")
            live_view.wait_for_client()
        if on_cycle is not None:
            sinks.append(_CallbackSink(on_cycle))
    except BaseException:
        try:
            if b is not None:
                b.close()
        finally:
            _close_all(sinks)
        raise
    return Session(b, cfg, gimbal, url, options=options, stop=stop, sinks=sinks, paced=view_opt is not None)
