"""The MAVLink Gimbal Protocol v2 gimbal device: the protocol's state machine on top of a session's
live control (:meth:`gimbalctl.api.Session.live`) and its stabilised pointing
(:meth:`gimbalctl.api.Session.stabilise`), see :mod:`.motion`.

One thread (the caller's) does all MAVLink I/O: it receives, acts on a message as it arrives (a
SET_ATTITUDE reaches the control loop's target at once, so the loop writes it at its next cycle), and
sends on its own schedule: HEARTBEAT (1 Hz), GIMBAL_DEVICE_ATTITUDE_STATUS (``status_hz``, or what
SET_MESSAGE_INTERVAL asks), and every ``1/tick_hz`` s it integrates rate commands, applies the
command timeout and refreshes the target (so the live loop's own staleness guard only fires when
this thread stops). The control loop hands each cycle to :meth:`GimbalDevice.on_cycle`: the status
reports what was measured there.

Frames of a command (:func:`_frame_of`): B, relative to the vehicle's body (no lock bits: live
control); V, roll and pitch locked to the horizon with yaw relative to the vehicle's heading; E, yaw
in the earth frame. V and E use the autopilot's AUTOPILOT_STATE_FOR_GIMBAL_DEVICE (:mod:`.vehicle`)
as the stabilisation's base attitude; the first such command with a fresh state switches from live
control to stabilised pointing (a brake in between), which then serves every frame, falling back to B
for a cycle whose vehicle state is stale. Per axis (:func:`.attitude.modes_of`): a roll or pitch without its
LOCK bit follows the vehicle's (the stabilisation's ``follow`` mode with the config's ``[stabilise]``
follow settings for that axis), with the target's angle as an offset; a locked one is held to the
horizon. Yaw is E (held in the earth frame) or V (the vehicle's heading plus the target's).

Status conventions: q is the payload's FRD axes in a z-down frame — NED while an earth-frame lock
holds (``YAW_IN_EARTH_FRAME``), else the vehicle frame (``YAW_IN_VEHICLE_FRAME``: the earth frame
turned to the vehicle's heading; the body when the vehicle's attitude is unknown); angular velocity
in the same axes, rad/s; ``time_boot_ms`` counts from the device's start on the monotonic clock (its
own clock: tests count status messages by it).

A fault that ends the control loop (a servo hardware error, a lost bus) leaves torque off (the
controller's safe stop); the device goes on answering and reports it (failure flags, heartbeat
EMERGENCY) until it is stopped, then :attr:`GimbalDevice.fault` is that error.
"""
from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable

from .. import __version__, frames
from ..errors import BusError, GimbalError, InputError, LinkError, ServoFault
from ..plan import Cycle
from ..so3 import scalar
from ..stabilise import StabiliseOptions, heading_of
from ..stabilise_modes import Modes
from . import status as st
from .attitude import Command, Refused, clip_to_reachable, modes_of, narrowed, read_set_attitude
from .link import Link, mavlink
from .motion import EarthMotion, LiveMotion
from .vehicle import VehicleState, rotate

__all__ = ["DeviceOptions", "GimbalDevice", "ON_TIMEOUT"]

Quat = tuple[float, float, float, float]
ON_TIMEOUT = ("hold", "neutral")
_NAN = math.nan

MSG_INFORMATION = 283
MSG_STATUS = 285
CMD_REQUEST_MESSAGE = 512
CMD_SET_MESSAGE_INTERVAL = 511
MIN_INTERVAL_S = 0.005          # SET_MESSAGE_INTERVAL faster than 200 Hz is denied
COMMS_MEMORY_S = 1.0            # a missed read keeps COMMS_ERROR up this long
#: an earth target is clipped this far (rad) inside the limits, through the newest vehicle attitude:
#: room for the stabilisation's prediction of the base, which moves the joints after the clip
EARTH_MARGIN = math.radians(2.0)
MAX_BURST = 200                 # messages handled per wake-up before the periodic work
FALLBACK_SAY_S = 1.0            # a lock without the vehicle's attitude this long is said (not a start-up gap)


@dataclass
class DeviceOptions:
    """How the device behaves. Times in s, rates in Hz."""

    status_hz: float = 20.0           #: GIMBAL_DEVICE_ATTITUDE_STATUS rate until SET_MESSAGE_INTERVAL
    heartbeat_hz: float = 1.0
    command_timeout: float = 2.0      #: no SET_ATTITUDE for this long → ``on_timeout``
    on_timeout: str = "hold"          #: ``hold`` (stay, rates stop) or ``neutral`` (home)
    manager_timeout: float = 3.0      #: no autopilot heartbeat for this long → NO_MANAGER
    sysid: int | None = None          #: fixed system id; None: the autopilot's once heard
    tick_hz: float = 50.0             #: rate integration, timeout checks, target refresh
    live_timeout: float = 0.5         #: the control loop brakes if this thread stops refreshing
    vehicle_timeout: float = 0.3      #: AUTOPILOT_STATE older than this: a lock falls back to the vehicle frame

    def check(self) -> None:
        """InputError naming the option that is out of range."""
        if not 1.0 <= self.status_hz <= 200.0:
            raise InputError(f"--status-rate: expected 1 to 200 Hz, got {self.status_hz:g}")
        if not 0.05 <= self.command_timeout <= 600.0:
            raise InputError(f"--command-timeout: expected 0.05 to 600 s, got {self.command_timeout:g}")
        if self.on_timeout not in ON_TIMEOUT:
            raise InputError(f"--on-timeout: expected one of {', '.join(ON_TIMEOUT)}, got {self.on_timeout!r}")
        if self.sysid is not None and not 1 <= self.sysid <= 255:
            raise InputError(f"--sysid: expected 1 to 255, got {self.sysid}")


@dataclass
class Counts:
    """What the device received and what it did not act on (by reason)."""

    received: Counter = field(default_factory=Counter)
    refused: Counter = field(default_factory=Counter)
    status_sent: int = 0              #: status messages sent to a peer (udpin: one heard)
    status_unsent: int = 0            #: status slots with nobody to send to (udpin before a peer was heard)
    status_late: int = 0              #: status slots skipped because the loop woke too late

    def summary(self, peers: str | None, spec: str, manager: tuple[int, int] | None) -> str:
        """One line: what came in, from whom, and what was really sent to whom (``peers``, None when
        nobody was heard on the listening link ``spec``)."""
        got = ", ".join(f"{n} {k}" for k, n in sorted(self.received.items())) or "nothing"
        who = (f"autopilot {manager[0]}/{manager[1]}" if manager is not None
               else "no autopilot or gimbal manager heard")
        if peers is None:
            sent = f"0 status sent (no peer heard on {spec} to send to)"
        else:
            sent = (f"sent {self.status_sent} status to {peers} ({self.status_late} late slots"
                    + (f", {self.status_unsent} before a peer was heard" if self.status_unsent else "") + ")")
        bad = ", ".join(f"{n} {k}" for k, n in sorted(self.refused.items()))
        return f"received {got}; {who}; {sent}" + (f"; ignored {bad}" if bad else "")


class GimbalDevice:
    """The device on ``link`` for the gimbal of ``config``/``gimbal``. Give :meth:`on_cycle` to
    :func:`gimbalctl.api.connect` (``on_cycle=``), then :meth:`run` with the session."""

    def __init__(self, config: Any, gimbal: Any, link: Link, options: DeviceOptions | None = None, *,
                 say: Callable[[str], None] | None = None, clock: Callable[[], float] = time.perf_counter):
        self.config, self.gimbal, self.link = config, gimbal, link
        self.opt = options or DeviceOptions()
        self.opt.check()
        self.say = say or (lambda text: None)
        self.clock = clock
        self.counts = Counts()
        self.fault: BaseException | None = None
        self.health = st.Health()
        self._t0 = clock()
        self._cycle: Cycle | None = None
        self._comms_t = -math.inf             # last missed read (clock of on_cycle)
        self._status_interval: float | None = 1.0 / self.opt.status_hz
        self._manager: tuple[int, int] | None = None
        self._manager_t = -math.inf
        self._mode = "hold"                   # hold | attitude | rate | retract | neutral
        self._target: Quat | None = None      # q_BP the live loop follows (a lock without earth data: as if B)
        self._ref: Quat | None = None         # the commanded orientation in its own frame:
        self._ref_frame = "B"                 # B the vehicle body, V its heading (roll/pitch locked), E earth
        self._frame_now = "base"              # what the earth motion's loop uses this cycle
        self._fallback = False                # a lock asked for, no vehicle attitude: said once an episode
        self._fallback_since: float | None = None
        self.vehicle: VehicleState | None = None
        self._session: Any = None
        self._rates: tuple[float, float, float] | None = None
        self._clipped = (False, False, False)
        self._last_cmd_t: float | None = None
        self._timed_out = False
        self._last_tick = self._t0
        self._motion: Any = None              # LiveMotion | EarthMotion | None (stopped)
        self.move: Any = None                 # the last motion's Move once it stopped normally
        self.on_set_attitude: Callable[[float], None] | None = None   # benchmarks: a command's arrival time
        self._narrow = narrowed(gimbal, EARTH_MARGIN)
        self._follow = Modes.from_config(config.stabilise).axes    # how a followed axis follows
        self.modes = Modes()                  # the earth loop's per-axis modes (updated in place)
        self._earth_clipped = (False, False, False)

    # ----------------------------------------------------------- the control loop's side
    def on_cycle(self, c: Cycle) -> None:
        """Called by the control loop every cycle (its thread): keep the newest measurement."""
        self._cycle = c
        if c.fault.startswith("missed read"):
            self._comms_t = self.clock()

    # ----------------------------------------------------------- running
    def run(self, session: Any, stop: threading.Event | None = None, max_time: float = math.inf) -> None:
        """Serve MAVLink with ``session``'s live control until ``stop`` is set, ``max_time`` s passed, or
        Ctrl-C/SIGTERM (which brake and raise, as live control does). The live loop is stopped
        (braked) on every way out; the session's stop action follows when it closes."""
        stop = stop or threading.Event()
        self._t0 = self._last_tick = self.clock()
        self._session = session
        self.vehicle = VehicleState(session.controller.clock.now)
        self._motion = LiveMotion(session, self.opt.live_timeout)
        try:
            try:
                self._serve(stop, max_time)
            except OSError as e:          # a send on a failed serial port or socket
                if isinstance(e, GimbalError):
                    raise
                raise LinkError(f"--connect {self.link.spec}: the link failed: {e.strerror or e}") from e
        except BaseException as e:
            if self._motion is not None:
                self._motion.abort(e)            # brakes; Ctrl-C becomes Interrupted(move)
            raise
        if self._motion is not None:
            self.move = self._motion.stop()
        self._motion = None

    def _serve(self, stop: threading.Event, max_time: float) -> None:
        opt = self.opt
        now = self.clock()
        t_hb = t_status = t_tick = now
        tick, hb = 1.0 / opt.tick_hz, 1.0 / opt.heartbeat_hz
        while not stop.is_set() and now - self._t0 < max_time:
            due = min(t_hb, t_tick, t_status if self._status_interval else math.inf)
            msg = self.link.recv(max(0.0, min(due - now, 0.05)))
            for _ in range(MAX_BURST):         # a flood never starves the status and the heartbeat
                if msg is None:
                    break
                self._handle(msg)
                msg = self.link.next()
            if msg is not None:
                self._handle(msg)
            now = self.clock()
            if self._motion is not None and not self._motion.running:
                self._loop_ended()
            if now >= t_tick:
                self._tick(now)
                t_tick = max(t_tick + tick, now)
            if self._status_interval and now >= t_status:
                self.send_status(now)
                t_status += self._status_interval
                if t_status <= now:             # woke too late: skip the slots missed, never burst
                    late = int((now - t_status) / self._status_interval) + 1
                    self.counts.status_late += late
                    t_status += late * self._status_interval
            if now >= t_hb:
                self.send_heartbeat()
                t_hb = max(t_hb + hb, now)

    def summary(self) -> str:
        """What the device received, who it heard, what it sent to whom (:meth:`Counts.summary`)."""
        return self.counts.summary(self.link.peers(), self.link.spec, self._manager)

    def _loop_ended(self) -> None:
        """The control loop stopped by itself (a fault): record it; torque is already off."""
        m, self._motion = self._motion, None
        try:
            m.stop()
            e: BaseException = GimbalError("the control loop ended")
        except BaseException as err:     # noqa: BLE001 - reported over MAVLink, re-raised at the end
            e = err
        self.fault = e
        hw = st.hardware_flags([e.bits]) if isinstance(e, ServoFault) else 0
        comms = isinstance(e, BusError) and not isinstance(e, ServoFault)
        self.health = st.Health(hardware=hw, comms=comms, stopped=True,
                                software=not isinstance(e, BusError))
        self.say(f"mavlink: the gimbal stopped (torque off): {e}; reporting it until stopped")

    # ----------------------------------------------------------- receiving
    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.link.sysid) and target_component in (0, self.link.compid)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        self.counts.received[kind] += 1
        try:
            self._dispatch(kind, msg)
        except (TypeError, ValueError, ArithmeticError, AttributeError) as e:
            # what a peer sends never takes the device down: a field pymavlink decoded but we cannot use
            self.counts.refused[f"malformed {kind} ({type(e).__name__})"] += 1

    def _dispatch(self, kind: str, msg: Any) -> None:
        if kind == "BAD_DATA":
            self.counts.refused["bad data"] += 1
        elif kind == "HEARTBEAT":
            self._heartbeat(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg)
        elif kind == "GIMBAL_DEVICE_SET_ATTITUDE":
            self._set_attitude(msg)
        elif kind == "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE":
            self._vehicle_state(msg)

    def _heartbeat(self, msg: Any) -> None:
        if msg.autopilot == st.MAV_AUTOPILOT_INVALID or msg.type in (st.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_GCS):
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.opt.sysid is not None and src[0] != self.opt.sysid:
            return
        if self._manager != src:
            self._manager = src
            if self.link.sysid != src[0]:
                self.link.sysid = src[0]
            self.say(f"mavlink: autopilot heard (system {src[0]}, component {src[1]}); "
                     f"this gimbal is {src[0]}/{self.link.compid}")
            self.send_heartbeat()             # discovery at once, not at the next second
        self._manager_t = self.clock()

    def _command(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        cmd = msg.command
        if cmd == CMD_REQUEST_MESSAGE:
            which = int(msg.param1) if math.isfinite(msg.param1) else -1
            if which == MSG_INFORMATION:
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
                self.send_information()
            elif which == MSG_STATUS:
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
                self.send_status(self.clock())
            else:
                self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            which = int(msg.param1) if math.isfinite(msg.param1) else -1
            us = msg.param2
            if which != MSG_STATUS or not math.isfinite(us):
                self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED if which != MSG_STATUS else mavlink.MAV_RESULT_DENIED)
            elif us == -1:
                self._status_interval = None
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
            elif us == 0:
                self._status_interval = 1.0 / self.opt.status_hz
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
            elif us * 1e-6 < MIN_INTERVAL_S or us < 0:
                self._ack(msg, mavlink.MAV_RESULT_DENIED)
            else:
                self._status_interval = us * 1e-6
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        elif msg.target_component == self.link.compid:
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)     # broadcasts we do not serve: no answer

    def _ack(self, msg: Any, result: int) -> None:
        self.link.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _set_attitude(self, msg: Any) -> None:
        t = self.clock()
        if self.on_set_attitude is not None:
            self.on_set_attitude(t)
        if not self._for_us(msg.target_system, msg.target_component):
            self.counts.refused["not addressed to this gimbal"] += 1
            return
        if msg.get_srcSystem() != self.link.sysid:
            self.counts.refused["not from this vehicle"] += 1
            return
        cmd = read_set_attitude(msg.flags, msg.q, (msg.angular_velocity_x, msg.angular_velocity_y,
                                                   msg.angular_velocity_z))
        if isinstance(cmd, Refused):
            self.counts.refused[cmd.reason] += 1
            return
        if self._motion is None:                 # stopped on a fault: nothing moves any more
            self.counts.refused["gimbal stopped"] += 1
            return
        self._last_cmd_t, self._timed_out = t, False
        self._apply(cmd, t)

    def _vehicle_state(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component) or msg.get_srcSystem() != self.link.sysid:
            self.counts.refused["vehicle state not for this gimbal"] += 1
            return
        assert self.vehicle is not None
        why = self.vehicle.push(msg)
        if why is not None:
            self.counts.refused[why] += 1

    # ----------------------------------------------------------- acting
    def _apply(self, cmd: Command, t: float) -> None:
        if cmd.kind == "retract":
            self._pose("retract", "park")
        elif cmd.kind == "neutral":
            self._pose("neutral", "home")
        elif cmd.kind == "attitude":
            assert cmd.q is not None
            self._mode, self._rates = "attitude", None
            self._ref, self._ref_frame = cmd.q, _frame_of(cmd)
            self._set_modes(cmd)
            self._update_target()
        else:
            assert cmd.rates is not None
            frame = _frame_of(cmd)
            if self._mode != "rate":
                self._last_tick = t
            if self._mode != "rate" or frame != self._ref_frame or self._ref is None:
                self._ref, self._ref_frame = self._present_in(frame), frame    # integrate from here
            self._mode = "rate"
            self._rates = tuple(0.0 if w is None else w for w in cmd.rates)  # type: ignore[assignment]
            self._set_modes(cmd)
            self._update_target()

    def _set_modes(self, cmd: Command) -> None:
        """The per-axis modes of ``cmd``'s lock bits, handed to the earth loop when they change (its
        followers then start again at the vehicle's angles)."""
        new = modes_of(cmd.locks, self._follow)
        if tuple(a.mode for a in new.axes) != tuple(a.mode for a in self.modes.axes):
            self.modes.update(new)

    def _pose(self, mode: str, name: str) -> None:
        """Go to the config's ``park`` (retract) or ``home`` (neutral) pose; without one, hold."""
        pose = self.config.orientations.get(name)
        self._rates = None
        if pose is None:
            self.counts.refused[f"{mode} without [orientations.{name}]"] += 1
            return
        self._mode = mode
        q = pose.quat if pose.quat is not None else self.gimbal.fk_quat_scalar(pose.joints)
        self._ref, self._ref_frame = q, "B"
        self._update_target()

    def _joints(self) -> tuple[float, float, float]:
        c = self._cycle
        return c.commanded if c is not None else self.gimbal.rest

    def _earth(self) -> Any:
        """The fresh vehicle attitude sample, or None."""
        return self.vehicle.fresh(self.opt.vehicle_timeout) if self.vehicle is not None else None

    def _present_in(self, frame: str) -> Quat:
        """The commanded orientation, in ``frame`` (B; V and E with a fresh vehicle attitude, else as B)."""
        q_BP = self.gimbal.fk_quat_scalar(self._joints())
        s = self._earth() if frame != "B" else None
        if s is None:
            return q_BP
        q_EP = frames.payload_in_earth(s.q_EB, q_BP)
        return q_EP if frame == "E" else scalar.quat_multiply(_yaw(-_heading(s.q_EB)), q_EP)

    def _update_target(self) -> None:
        """After a new reference: the base-frame target (what the live loop follows, and the earth
        loop's fallback), and the earth loop started once a lock can use the vehicle's attitude."""
        if self._ref is None:
            return
        earth = self._ref_frame != "B" and self._earth() is not None
        if earth and isinstance(self._motion, LiveMotion):
            self._start_earth()
        if self._ref_frame != "B" and not earth:
            now = self.clock()
            if self._fallback_since is None:
                self._fallback_since = now
            elif not self._fallback and now - self._fallback_since > FALLBACK_SAY_S:
                self._fallback = True
                self.say("mavlink: a lock needs the vehicle's attitude (no fresh AUTOPILOT_STATE_FOR_GIMBAL_DEVICE): "
                         "following in the vehicle frame")
        else:
            self._fallback, self._fallback_since = False, None
        q, self._clipped = clip_to_reachable(self.gimbal, self._ref, self._joints())
        self._target = q
        self._push()

    def _start_earth(self) -> None:
        """From live control to stabilised pointing: brake, then follow through the vehicle's attitude."""
        live, self._motion = self._motion, None
        try:
            self.move = live.stop()
        except BaseException as e:       # noqa: BLE001 - the loop's fault: reported like any other
            self._motion = live
            self.fault = e
            return
        assert self.vehicle is not None
        opt = StabiliseOptions(timeout=self.opt.vehicle_timeout + 0.05)
        self._motion = EarthMotion(self._session, self.vehicle.base, self._earth_target, self._earth_frame, opt,
                                   self.modes)
        self.say("mavlink: earth-frame lock on the autopilot's attitude")

    def _earth_frame(self) -> str:
        """The earth loop's frame this cycle (its thread): ``earth`` while a lock has a fresh attitude."""
        self._frame_now = "earth" if self._ref_frame != "B" and self._earth() is not None else "base"
        return self._frame_now

    def _earth_target(self, t: float) -> Quat:
        """The earth loop's target (its thread), in the frame :meth:`_earth_frame` chose."""
        ref, target = self._ref, self._target
        s = self._earth()
        if self._frame_now == "earth" and ref is not None and s is not None:
            q_EP = scalar.quat_multiply(_yaw(_heading(s.q_EB)), ref) if self._ref_frame == "V" else ref
            if not self.modes.locked:
                # a followed axis moves the target after this (the loop's modes): clipping here would
                # clip the wrong orientation; the loop keeps the joints within their limits, and the
                # limit flags come from the measured joints
                self._earth_clipped = (False, False, False)
                return q_EP
            q_BP, clipped = clip_to_reachable(self._narrow, frames.payload_in_base(s.q_EB, q_EP), self._joints())
            self._earth_clipped = clipped
            return frames.payload_in_earth(s.q_EB, q_BP) if any(clipped) else q_EP
        return target if target is not None else self.gimbal.fk_quat_scalar(self._joints())

    def _push(self) -> None:
        m = self._motion
        if m is None or self._target is None or not m.running:
            return
        try:
            m.set(self._target)
        except GimbalError as e:             # e.g. the loop ended between the check and the set
            if m.running:
                self.counts.refused[f"unreachable ({type(e).__name__})"] += 1

    def _tick(self, now: float) -> None:
        dt, self._last_tick = min(now - self._last_tick, 0.1), now
        if self._last_cmd_t is not None and not self._timed_out and now - self._last_cmd_t > self.opt.command_timeout:
            self._timed_out = True
            self._rates = None
            if self.opt.on_timeout == "neutral" and self._motion is not None:
                self._pose("neutral", "home")
            elif self._mode == "rate":
                self._mode = "hold"
            self.say(f"mavlink: no SET_ATTITUDE for {self.opt.command_timeout:g} s: {self.opt.on_timeout}")
        if self._mode == "rate" and self._rates is not None and self._ref is not None and dt > 0:
            wx, wy, wz = self._rates
            a = math.sqrt(wx * wx + wy * wy + wz * wz) * dt
            if a > 0:
                s = math.sin(a / 2) / (a / dt)
                dq = (math.cos(a / 2), wx * s, wy * s, wz * s)
                self._ref = scalar.quat_multiply(dq, self._ref)      # rates in the reference frame
        self._update_target()

    # ----------------------------------------------------------- sending
    def _time_boot_ms(self, now: float | None = None) -> int:
        return int(((self.clock() if now is None else now) - self._t0) * 1000.0) & 0xFFFFFFFF

    def send_heartbeat(self) -> None:
        """HEARTBEAT: STANDBY before the first cycle; EMERGENCY once a fault stopped the gimbal; CRITICAL
        while a failure ArduPilot counts as unhealthy is reported (e.g. servo replies lost); else ACTIVE."""
        if self.fault is not None or self.health.stopped:
            state = st.MAV_STATE_EMERGENCY
        elif self._cycle is None:
            state = st.MAV_STATE_STANDBY
        elif self.failure_flags(self.clock()) & st.UNHEALTHY:
            state = st.MAV_STATE_CRITICAL
        else:
            state = st.MAV_STATE_ACTIVE
        self.link.mav.heartbeat_send(st.MAV_TYPE_GIMBAL, st.MAV_AUTOPILOT_INVALID, 0, 0, state)

    def cap_flags(self) -> int:
        return st.cap_flags(self.config, earth_frame=True)

    def send_information(self) -> None:
        major, minor, patch = (int(x) for x in (__version__.split(".") + ["0", "0"])[:3])
        lim = st.axis_limits(self.config)
        self.link.mav.gimbal_device_information_send(
            self._time_boot_ms(), b"gimbalctl", self.config.name.encode()[:32],
            b"", major | minor << 8 | patch << 16, 0, 0,
            self.cap_flags(), 0, *lim["roll"], *lim["pitch"], *lim["yaw"], 0)

    def failure_flags(self, now: float) -> int:
        c = self._cycle
        comms = self.health.comms or (now - self._comms_t) < COMMS_MEMORY_S
        flags = self.health.failure_flags() | (st.COMMS_ERROR if comms else 0)
        if c is not None:
            locked = isinstance(self._motion, EarthMotion) and self._frame_now == "earth"
            clipped = self._earth_clipped if locked else self._clipped
            flags |= st.limit_flags(self.config, c.measured, clipped if self._mode != "hold" else (False,) * 3)
        if now - self._manager_t > self.opt.manager_timeout:
            flags |= st.NO_MANAGER
        return flags

    def _report(self, c: Cycle) -> tuple[int, Quat, tuple[float, float, float], float, float]:
        """What the status says now: flags, q (FRD payload, z-down frame), angular velocity (rad/s, the
        payload relative to the vehicle, in that frame's axes), delta_yaw and its rate (NaN: unknown)."""
        q_BP = self.gimbal.fk_quat_scalar(c.measured)
        wb = self.gimbal.jacobian(c.measured) @ c.velocities
        w = (float(wb[0]), float(wb[1]), float(wb[2]))
        flags = 0
        if self._mode == "retract":
            flags |= st.RETRACT
        elif self._mode == "neutral":
            flags |= st.NEUTRAL
        s = self._earth()
        if s is None:
            yaw = yaw_rate = _NAN
            q, flags = q_BP, flags | st.YAW_IN_VEHICLE_FRAME
        else:
            heading = _heading(s.q_EB)
            yaw, yaw_rate = -heading, self.vehicle.yaw_rate if self.vehicle is not None else _NAN
            locked = isinstance(self._motion, EarthMotion) and self._frame_now == "earth"
            q_EP = frames.payload_in_earth(s.q_EB, q_BP)
            w = rotate(s.q_EB, w)
            axes = self.modes.axes
            held = ((st.PITCH_LOCK if axes[1].mode == "lock" else 0)
                    | (st.ROLL_LOCK if axes[2].mode == "lock" else 0)) if locked else 0
            if locked and self._ref_frame == "E":
                q, flags = q_EP, flags | st.YAW_IN_EARTH_FRAME | st.YAW_LOCK | held
            else:
                q = scalar.quat_multiply(_yaw(-heading), q_EP)
                w = rotate(_yaw(-heading), w)
                flags |= st.YAW_IN_VEHICLE_FRAME | held
            flags |= st.ACCEPTS_YAW_IN_EARTH_FRAME
        # project (z up, FLU) → MAVLink (z down, FRD): the same flip for the earth and the vehicle frame
        return flags, frames.to_ned(q), (w[0], -w[1], -w[2]), yaw, yaw_rate

    def send_status(self, now: float) -> None:
        """One GIMBAL_DEVICE_ATTITUDE_STATUS, broadcast (target 0/0), from the newest measured cycle."""
        c = self._cycle
        if c is None:
            flags, q, w, yaw, yaw_rate = (st.YAW_IN_VEHICLE_FRAME, (_NAN,) * 4, (_NAN,) * 3, _NAN, _NAN)
        else:
            flags, q, w, yaw, yaw_rate = self._report(c)
        if not self.link.can_send():           # udpin before a peer was heard: it would go nowhere
            self.counts.status_unsent += 1
            return
        self.link.mav.gimbal_device_attitude_status_send(
            0, 0, self._time_boot_ms(now), flags, q, w[0], w[1], w[2], self.failure_flags(now),
            yaw, yaw_rate, 0)
        self.counts.status_sent += 1


def _frame_of(cmd: Command) -> str:
    """The reference frame of a command: E (yaw in earth), V (the vehicle's heading, roll and pitch
    locked to the horizon) or B (the vehicle body: everything follows)."""
    if cmd.earth:
        return "E"
    return "V" if cmd.locks[0] or cmd.locks[1] else "B"


def _yaw(angle: float) -> Quat:
    """A turn of ``angle`` rad about z (up)."""
    return (math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle))


def _heading(q_EB: Quat) -> float:
    """The vehicle's heading in E (rad, counter-clockwise from north: minus the NED yaw)."""
    return heading_of(q_EB)

