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

import dataclasses
import math
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from . import so3
from . import control_table as ct
from .config import GimbalConfig
from .bus import PacedClock, ServoBus, default_bus, open_bus
from .controller import Controller, ControllerOptions, RunResult, loop_count, playback_for
from .playback import Playback
from .errors import BusError, BusTimeoutError, InputError, ProtocolError, ServoFault, decode_hardware_error
from .kinematics import Gimbal, Report, load_gimbal
from .calibrate import check_calibration
from .servo_model import servo_model_of
from .sources import point_source
from .telemetry import Tee, open_recorder

__all__ = ["connect", "Session", "LiveHandle", "State", "Move", "Plan", "Cycle", "Interrupted", "plan_play",
           "read_play", "check", "check_move", "left_to_watchdog", "STOP_ACTIONS"]

# the plain data and the planning live in .plan, live control in .live_control; this module puts them
# together with the bus, the controller and the sinks, and re-exports them as one API
from .plan import (STOP_ACTIONS, Cycle, Interrupted, Move, Plan, ServoHealth, State, _target, check,  # noqa: F401
                   check_move, plan_play, read_play)
from .live_control import LiveHandle, check_live  # noqa: F401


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
                 options: ControllerOptions, stop: str, sinks: Sequence[Any] = (), paced: bool = False,
                 base: Any = None):
        self.bus, self.config, self.gimbal, self.url = bus, config, gimbal, url
        self._base = base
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

    def health(self) -> tuple[ServoHealth, ...]:
        """Each joint's servo health (temperature, voltage, torque, hardware errors), read now: a few
        register reads per servo, so not for every cycle (``gimbalctl status`` prints the same)."""
        self._open()
        out = []
        with self._faults():
            for k, j in enumerate(self.config.joints):
                bits = self.bus.read_register(k, ct.HARDWARE_ERROR_STATUS)
                out.append(ServoHealth(j.name, j.id, ct.model_name(self.bus.read_register(k, ct.MODEL_NUMBER)),
                                       self.bus.read_register(k, ct.PRESENT_TEMPERATURE),
                                       self.bus.read_register(k, ct.PRESENT_INPUT_VOLTAGE) / 10.0,
                                       bool(self.bus.read_register(k, ct.TORQUE_ENABLE)), bits,
                                       tuple(decode_hardware_error(bits))))
        return tuple(out)

    @property
    def state(self) -> State:
        """Same as :meth:`read`."""
        return self.read()

    def check(self, trajectory: Any, *, rate_scale: float = 1.0, winding: str = "short",
              euler: str | None = None, degrees: bool | None = None) -> Report:
        """The feasibility report of ``trajectory`` on this gimbal (``report.to_dict()`` is what
        ``gimbalctl check --json`` prints). Moves nothing."""
        return check(self.gimbal, trajectory, self._playback(rate_scale), winding=winding, euler=euler,
                     degrees=degrees)

    def _playback(self, rate_scale: float, start_at: float = 0.0) -> Playback:
        """How this session's controller plays a source at ``rate_scale`` from ``start_at``: what the
        checks judge (:func:`gimbalctl.controller.playback_for`)."""
        return playback_for(self.config, dataclasses.replace(self._ctl.opt, rate_scale=rate_scale), start_at)

    # ----------------------------------------------------------- moves (blocking)
    def run(self, plan: Plan, *, loop: bool | int = False, pause: threading.Event | None = None) -> Move:
        """Play a :class:`Plan` (from :func:`plan_play`); ``loop`` and ``pause`` as in :meth:`play`."""
        times = loop_count(loop)
        self._open()
        for s in self._sinks:                 # a CSV recording's src_t_s: the file's time of each pose
            if hasattr(s, "source_time"):
                s.source_time = plan.source_time
        self._ctl.opt.rate_scale = plan.rate_scale
        ctl, clock = self._ctl, self._ctl.clock
        if times == math.inf and not clock.realtime:
            ctl.clock = PacedClock(clock)     # until Ctrl-C means in real time, also on sim://
        try:
            with self._faults():
                return self._moved(plan.what, ctl.run(plan.source, start_at=plan.start_at, loop=loop,
                                                      pause=pause), plan.note)
        finally:
            ctl.clock = clock

    def play(self, trajectory: Any, *, retime: bool = False, rate_scale: float = 1.0, start_at: float = 0.0,
             winding: str = "short", euler: str | None = None, degrees: bool | None = None,
             loop: bool | int = False, pause: threading.Event | None = None) -> Move:
        """Check, then play a trajectory (a file path or a :class:`~gimbalctl.trajectory.Trajectory`):
        a smooth start from the present pose, the trajectory, a stop at rest (holding). Raises
        ``InfeasibleError`` (with the report) for an infeasible one unless ``retime``.

        ``loop``: an int N plays it N times (back to the start smoothly in between); True plays it
        until Ctrl-C — in real time also on ``sim://``, whose sim time would otherwise run hundreds of
        trajectory seconds per wall second with nobody watching.

        ``pause``: while this event is set (by another thread) the playback brakes and holds; cleared,
        it resumes where it paused, as a playback started there (a smooth move back onto the path and
        a run-up, within the limits)."""
        plan = plan_play(self.gimbal, trajectory, self._playback(rate_scale, start_at), winding=winding,
                         retime=retime, euler=euler, degrees=degrees, config_name=self.config.name)
        return self.run(plan, loop=loop, pause=pause)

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
            source, note = point_source(self.gimbal, present, target, self.rate_hz, duration, max_speed_deg,
                                        playback=self._playback(1.0))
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

    # ----------------------------------------------------------- stabilised pointing
    @property
    def base(self) -> Any:
        """The base attitude source: the one given to :func:`connect`, else the bus's own (the moving
        base's IMU of ``sim://?base=FILE``), else None (a fixed base)."""
        if self._base is not None:
            return self._base
        own = getattr(self.bus, "base_source", None)
        return own() if own is not None else None

    def stabilise(self, quat: Sequence[float] | None = None, *, euler: Sequence[float] | None = None,
                  seq: str | None = None, degrees: bool = False, target: Callable[[float], Any] | None = None,
                  duration: float = math.inf, base: Any = None, options: Any = None, modes: Any = None,
                  stats: Any = None, say: Callable[[str], None] | None = None,
                  frame: Callable[[], str] | None = None, halted: Callable[[], bool] | None = None) -> Move:
        """Hold an earth-frame orientation while the base moves (:mod:`gimbalctl.stabilise`): ``quat``
        (w, x, y, z) or ``euler`` with ``seq`` in the earth frame (E: NWU), ``target(t)`` (t: s since
        the start) for a moving one; none: level, with the base's heading at the start. For
        ``duration`` s (default: until Ctrl-C). ``base``: a :class:`~gimbalctl.base_attitude.BaseSource`
        (default :attr:`base`); ``options``: :class:`~gimbalctl.stabilise.StabiliseOptions` (default: the
        config's ``[stabilise]``); ``modes``: :class:`~gimbalctl.stabilise_modes.Modes`, per-axis lock /
        follow (default: the config's; all locked unless it says otherwise); ``stats`` (a
        :class:`~gimbalctl.stabilise.StabiliseStats`) is filled in; ``say(text)`` gets the messages (a stale
        base attitude, its return; the last two are also the move's ``note``).
        The move's error figures are the payload's earth-frame error (true on ``sim://``). ``frame()``,
        called every cycle, may say ``base`` to take ``target`` in the base frame for that cycle (the
        MAVLink device's fallback); ``halted()`` True ends the move (braking), e.g. from another thread."""
        from .stabilise import StabiliseOptions, check_source, run_stabilised

        if not duration > 0:
            raise InputError(f"stabilise: duration must be positive seconds, got {duration!r}")
        src = base if base is not None else self.base
        if src is None:
            raise InputError("stabilise: no base attitude source: give base= (a BaseSource), connect(base=...), "
                             "or use sim://?base=FILE (a moving simulated base with its IMU)")
        src = check_source(src)
        if quat is not None or euler is not None:
            fixed = _target(quat, euler, seq, degrees, None, (1.0, 0.0, 0.0, 0.0))
            target = lambda t: fixed  # noqa: E731
        self._open()
        ctl, clock = self._ctl, self._ctl.clock
        own = getattr(self.bus, "base_source", None)
        if not clock.realtime and not (own is not None and src is own()):
            ctl.clock = PacedClock(clock)     # a source outside the simulation runs on the wall clock
        from .stabilise_modes import Modes
        opt = options if options is not None else StabiliseOptions.from_config(self.config.stabilise)
        if modes is None:
            modes = Modes.from_config(self.config.stabilise)
        notes: list[str] = []

        def tell(text: str) -> None:
            notes.append(text)
            if say is not None:
                say(text)
        try:
            with self._faults():
                res = run_stabilised(ctl, src, target, options=opt, max_time=duration, modes=modes,
                                     say=tell, stats=stats, frame=frame, halted=halted)
        finally:
            ctl.clock = clock
        return self._moved("stabilise", res, "; ".join(notes[-2:]))

    # ----------------------------------------------------------- live control (non-blocking)
    def live(self, *, timeout: float = 0.5, max_time: float = math.inf,
             on_unreachable: Callable[[Exception, str], None] | None = None, base: Any = None,
             options: Any = None, modes: Any = None, say: Callable[[str], None] | None = None) -> "LiveHandle":
        """Start following live targets in a background thread and return the :class:`LiveHandle` that
        takes them (``h.set(quat)``, ``h.set_euler(...)``, ``h.look_at(...)``); use it as a ``with``
        block. The loop is :func:`gimbalctl.tracking.track`: within the velocity and acceleration
        limits, a target older than ``timeout`` s (wall clock) brakes the gimbal to a stop, holding,
        until a new one comes. See :class:`LiveHandle` for how it ends.

        ``base`` makes it stabilised: a :class:`~gimbalctl.base_attitude.BaseSource` (e.g. a
        :class:`~gimbalctl.base_attitude.PushedBase` fed by MAVLink) or True (:attr:`base`, e.g. the
        ``sim://?base=FILE`` IMU); targets are then earth-frame unless ``frame="base"``; ``options`` and
        ``modes`` as :meth:`stabilise` (default: the config's ``[stabilise]``); ``say(text)`` gets its
        messages (a stale base attitude, its return)."""
        from .stabilise import StabiliseOptions, check_source
        from .stabilise_modes import Modes

        check_live(timeout, max_time)
        if base is True:
            base = self.base
            if base is None:
                raise InputError("live(base=True): this session has no base attitude source")
        if base is not None:
            base = check_source(base)
            options = options if options is not None else StabiliseOptions.from_config(self.config.stabilise)
            modes = modes if modes is not None else Modes.from_config(self.config.stabilise)
        self._open()
        h = LiveHandle(self, timeout, max_time, on_unreachable, base, options, modes, say)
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
            record_options: dict[str, object] | None = None, say: Callable[[str], None] | None = None,
            camera: float | None = None, base: Any = None, earth: bool = False, servo_model: Any = None,
            correction: bool = False, realtime: int | None = None, realtime_option: str = "realtime") -> Session:
    """Open a gimbal: ``bus`` a URL (default: ``$GIMBALCTL_BUS`` if set, else the config's, ``sim://``), ``config`` a path, a shipped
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
    the bus opens. ``camera`` (Hz, sim:// only): the payload camera rendered on /gimbal/camera of the
    view and of an MCAP recording (:mod:`gimbalctl.camera_feed`); it keeps the run to real time too.
    ``base``: the base attitude source of stabilised moves (:meth:`Session.stabilise`; default: the
    bus's own, ``sim://?base=FILE``); with it (or ``earth=True``) a CSV recording has the earth-frame
    columns (:data:`gimbalctl.telemetry.EARTH_COLUMNS`).
    ``servo_model``: a ``servo-model.toml`` path (``gimbalctl identify``) or a
    :class:`gimbalctl.servo_model.ResponseModel` — the lead and feedforward use it (default: the file the
    config's ``[gimbal] servo_model`` names, else the datasheet); ``correction`` switches on the
    closed-loop correction (:mod:`gimbalctl.servo_model`). ``realtime``: the control loop's SCHED_FIFO
    priority (1–99) while it runs on a bus that keeps to real time (:mod:`gimbalctl.realtime`; default:
    the config's ``[bus] realtime_priority``; 0 = off); whether this process may take it is checked
    once the bus is open, before anything moves or a recording is made, and only where it applies (not
    on a sim:// run as fast as it can); ``realtime_option`` is its name in that error (the CLI's
    ``--realtime``)."""
    cfg, gimbal = load_gimbal(config)
    from .realtime import check_priority
    if realtime is None and cfg.bus.realtime_priority:
        realtime, realtime_option = cfg.bus.realtime_priority, f"{cfg.source}: bus.realtime_priority"
    elif realtime == 0:
        realtime = None                 # off, whatever the config says
    elif realtime is not None:
        check_priority(realtime, realtime_option, permission=False)     # its range, before anything opens
    stop = stop or cfg.stop
    if stop not in STOP_ACTIONS:
        raise InputError(f"stop: expected one of {', '.join(STOP_ACTIONS)}, got {stop!r}")
    if stop == "park" and "park" not in cfg.orientations:
        raise InputError(f"stop: park needs [orientations.park] in {cfg.source}")
    url = default_bus(bus, cfg, where="bus")
    options = ControllerOptions(rate_hz=rate_hz, lead=lead, progress=progress, say=say,
                                servo_model=servo_model_of(servo_model, cfg), correction=bool(correction),
                                realtime_priority=realtime)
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
    if camera is not None:
        from .camera_feed import camera_settings
        camera = camera_settings(camera, url, view=view_opt is not None,
                                 record=None if record is None else str(record))
    try:
        if view_opt is not None:            # its port is taken before the bus opens
            from .view import LiveView
            live_view = LiveView(cfg, view_opt, rate_hz=rate, meta=info, camera=camera is not None)
            sinks.append(live_view)
            if say is not None:
                say(f"view: {live_view.url} (Foxglove: Open connection → Foxglove WebSocket)")
        b = open_bus(url, cfg)
        if realtime is not None and (b.clock.realtime or view_opt is not None or camera is not None):
            check_priority(realtime, realtime_option)    # allowed? (a loop that keeps to real time takes it)
        check_calibration(b, cfg)       # the servos still match what calibrate left (Homing Offset)
        if record is not None:
            try:
                from .telemetry import EARTH_COLUMNS
                own = getattr(b, "base_source", None)
                moving = own is not None and own() is not None
                extra = EARTH_COLUMNS if earth or base is not None or moving else ()
                sinks.insert(0, open_recorder(record, cfg, rate_hz=rate, meta=info, options=record_options,
                                              extra=extra))
            except OSError as e:      # e.g. the header does not fit on the device
                raise InputError(f"--record {record}: cannot write recording: {e.strerror or e}") from None
        if camera is not None:
            sinks.insert(0, _camera_feed(b, sinks, camera))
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
    return Session(b, cfg, gimbal, url, options=options, stop=stop, sinks=sinks,
                   paced=view_opt is not None or camera is not None, base=base)


def _camera_feed(bus: Any, sinks: Sequence[Any], hz: float) -> Any:
    """The camera feed of a sim:// bus, publishing into the view's and the MCAP recording's contexts."""
    import foxglove

    from .camera_feed import CameraFeed, camera_channel

    world = getattr(bus, "world", None)
    if world is None:
        raise InputError("--view-camera: this bus has no simulated world to render (only sim://)")
    channels = [getattr(s, "camera_channel", None) or camera_channel(foxglove, s.context)
                for s in sinks if getattr(s, "context", None) is not None]
    return CameraFeed(world, channels, hz=hz)
