"""``dxl://`` — the gimbal's servos through dynamixel-sdk, Protocol 2.0.

URL: ``dxl:///dev/ttyUSB0?baud=4000000`` (or the emulator's pty). Options (URL
query or keyword arguments to :func:`gimbalctl.bus.open_bus`):

=================  ==========================================================
``baud``           bits/s; default ``[bus] baud`` of the config
``latency_ms``     USB latency timer to set and to size timeouts by; default
                   ``[bus] latency_timer_ms`` (1)
``timeout_ms``     per-attempt reply timeout; default: wire time + Return
                   Delay Time + 2 × latency timer + 2 ms (the SDK's rule)
``spin_us``        longest busy-wait for a reply that is due (100); the port
                   spins only where that has proved faster than blocking; 0 = never
``retries``        extra attempts of a transaction before ``BusTimeoutError``
                   (2); a cycle's read retries only within the cycle budget
                   (1 / ``[bus] rate_hz``), but always at least once
``read``           ``auto`` (fast sync read if every firmware ≥ 45), ``fast``
                   or ``sync``
``configure``      write the EEPROM settings at open (``1``) or not (``0``)
``watchdog_ms``    bus watchdog; default ``[bus] watchdog_ms`` (100); 0 = off
``recover``        ``1``: reboot a servo that latches a hardware error, restore
                   its RAM settings and re-enable its torque from where it is,
                   at most once per ``recover_interval_s`` (10) per servo;
                   ``0`` (default): the error bits are reported in
                   ``ServoState.errors`` (the controller raises ``ServoFault``)
=================  ==========================================================

The packets themselves: :mod:`gimbalctl.dxl.port`.

Start-up (:meth:`DynamixelBus.open`): the USB latency timer is set to 1 ms via
sysfs where the adapter exposes it; every configured id is pinged (a missing
servo → :class:`BusTimeoutError` naming id and joint, nothing moves); model
numbers are checked against the config; firmware versions are read; EEPROM
settings (Operating Mode, Drive Mode 0, Return Delay Time 0, Min/Max Position
Limit = the joint limits in mode 3) are written only where they differ and
only with torque off; the bus watchdog (``[bus] watchdog_ms``) is armed;
present positions are read (``initial_positions``) before torque can go on.

Each cycle is one sync write of Goal Position and one fast sync read of
Present Velocity + Present Position (plain sync read for firmware < 45). A
servo whose status carries the Alert bit has its Hardware Error Status (70)
read once and reported until a reboot clears it. Torque on refuses a latched
error (``ServoFault``) and a joint outside its limits (``LimitError``); with
no goal written yet it holds the present position. After the host has been
silent for most of the watchdog window (the servos may have stopped and would
refuse goals), the watchdog is re-armed before the next goal goes out.

Safety: torque goes off on :meth:`close`, when a ``with`` block exits by an
exception, on Ctrl-C, on SIGTERM (turned into :class:`KeyboardInterrupt` when
nobody else handles it: :mod:`gimbalctl.signals`) and at interpreter exit; if the
host dies, the armed bus watchdog stops the servos. Not thread-safe: one thread owns a bus.
"""
from __future__ import annotations

import atexit
import logging
import math
import time
import weakref
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from .. import signals
from ..bus import Clock, ServoBus, WallClock, pop_bool, pop_float
from ..config import GimbalConfig
from ..control_table import (BUS_WATCHDOG, CENTER_TICK, DRIVE_MODE, FAST_READ_MIN_FIRMWARE, FIRMWARE_VERSION,
                             GOAL_POSITION, HARDWARE_ERROR_STATUS, MAX_POSITION_LIMIT, MIN_POSITION_LIMIT,
                             OPERATING_MODE, PRESENT_POSITION, PRESENT_VELOCITY, RETURN_DELAY_TIME,
                             RETURN_DELAY_UNIT, TICKS_PER_REV, TORQUE_ENABLE, WATCHDOG_MIN_FIRMWARE,
                             WATCHDOG_UNIT, Item, NamedModel, decode_hardware_error, model_name)
from ..errors import BusError, BusTimeoutError, ConfigError, InputError, LimitError, ProtocolError, ServoFault
from .cycle import GroupReader, SyncWriter
from .port import DynamixelPort, check_status

__all__ = ["DynamixelBus", "ServoInfo"]

log = logging.getLogger("gimbalctl.dxl")


def _opt_int(options: dict[str, Any], key: str, default: int, lo: int, hi: int) -> int:
    v = options.pop(key, default)
    try:
        x = int(str(v), 0) if isinstance(v, str) else int(v)
    except (TypeError, ValueError):
        raise InputError(f"dxl:// option {key}={v!r}: expected an integer in {lo}..{hi}") from None
    if not lo <= x <= hi:
        raise InputError(f"dxl:// option {key}={x}: expected {lo}..{hi}")
    return x


def _opt_float(options: dict[str, Any], key: str, default: float | None, lo: float,
               hi: float) -> float | None:
    return pop_float(options, key, default, "dxl", lo, hi)


def _opt_bool(options: dict[str, Any], key: str, default: bool) -> bool:
    return pop_bool(options, key, default, "dxl")


@dataclass(frozen=True)
class ServoInfo(NamedModel):
    """What start-up learnt about one servo (``model``: its name)."""

    id: int
    joint: str
    model_number: int
    firmware: int


#: Open buses: closed at interpreter exit; while there is one, SIGTERM raises KeyboardInterrupt.
_OPEN_BUSES: "weakref.WeakSet[DynamixelBus]" = weakref.WeakSet()
_restore_sigterm: Callable[[], bool] | None = None    # from signals.interrupt_on, while a bus is open


@atexit.register
def _close_all() -> None:
    """At interpreter exit: torque off and close every open bus; a Ctrl-C or SIGTERM that comes
    meanwhile is held until all of them are closed (then handled), not let out of the first."""
    with signals.DeferSignals():
        for bus in list(_OPEN_BUSES):
            try:
                bus.close()
            except Exception:  # noqa: BLE001 - best effort at exit
                pass


class DynamixelBus(ServoBus):
    """The gimbal's three X-series servos over dynamixel-sdk (``dxl:///dev/ttyUSB0?baud=4000000``).

    See the module docstring for options and behaviour. Extra attributes after
    open: ``servos`` (:class:`ServoInfo` per joint), ``initial_positions``
    (ticks read before torque can go on), ``eeprom_writes`` (``(id, address,
    value)`` written at configure), ``fast_read`` (bool), ``recoveries``.
    """

    scheme = "dxl"

    def __init__(self, config: GimbalConfig, path: str = "/dev/ttyUSB0", **options: Any):
        super().__init__(config, path=path, **options)
        opts = dict(options)
        baud = _opt_int(opts, "baud", config.bus.baud, 0, 10**8)
        latency = _opt_int(opts, "latency_ms", config.bus.latency_timer_ms, 1, 255)
        timeout_ms = _opt_float(opts, "timeout_ms", None, 0.1, 10_000)
        self.retries = _opt_int(opts, "retries", 2, 0, 100)
        spin_us = _opt_float(opts, "spin_us", 100.0, 0.0, 1000.0)
        self.read_mode = str(opts.pop("read", "auto"))
        if self.read_mode not in ("auto", "fast", "sync"):
            raise InputError(f"dxl:// option read={self.read_mode!r}: expected auto, fast or sync")
        self.auto_configure = _opt_bool(opts, "configure", True)
        self.recover = _opt_bool(opts, "recover", False)
        self.recover_interval = _opt_float(opts, "recover_interval_s", 10.0, 0.0, 3600.0) or 0.0
        self.watchdog_ms = _opt_int(opts, "watchdog_ms", config.bus.watchdog_ms, 0, 2540)
        period_ms = 1000.0 / config.bus.rate_hz
        if self.watchdog_ms and self.watchdog_ms < 3 * period_ms:
            # a watchdog shorter than a few control periods would stop the servos between goals
            wd = min(2540, 20 * math.ceil(3 * period_ms / 20))
            log.warning("bus watchdog %d ms is shorter than 3 control periods at %g Hz: using %d ms",
                        self.watchdog_ms, config.bus.rate_hz, wd)
            self.watchdog_ms = wd
        if opts:
            raise InputError(f"dxl:// options {', '.join(sorted(opts))} are unknown; known: baud, latency_ms, "
                             "timeout_ms, spin_us, retries, read, configure, recover, recover_interval_s, "
                             "watchdog_ms")
        if not path:
            raise InputError("dxl:// URL needs a port path, e.g. dxl:///dev/ttyUSB0?baud=4000000")
        self.path = path
        self.port = DynamixelPort(path, baud, latency_ms=latency, timeout_ms=timeout_ms, retries=self.retries,
                                  spin_us=spin_us or 0.0)
        self._clock = WallClock()
        self._ids = tuple(j.id for j in config.joints)
        self.servos: tuple[ServoInfo, ...] = ()
        self.initial_positions: tuple[int, int, int] | None = None
        self.eeprom_writes: list[tuple[int, int, int]] = []
        self.recoveries: list[tuple[float, int, int]] = []   # (time, servo id, bits)
        self.fast_read = False
        self._configured = False
        self._reader: GroupReader | None = None
        self._goals = SyncWriter(self.port, GOAL_POSITION, self._ids)   # the cycle's Sync Write, prepared
        self._hw_bits: dict[int, int] = {}          # latched Hardware Error Status per id
        self._last_recovery: dict[int, float] = {}
        self._ram: dict[tuple[int, int], tuple[Item, int]] = {}   # RAM settings to restore after reboot
        self._goal_sent: tuple[int, ...] | None = None
        self._maybe_torque = False      # torque may be on somewhere (the base class forgets after reboot)
        self._watchdog_s = 0.8 * self._watchdog_units() * WATCHDOG_UNIT
        self._budget = 1.0 / config.bus.rate_hz

    @property
    def clock(self) -> Clock:
        return self._clock

    # ----------------------------------------------------------- start-up
    def _open(self) -> None:
        self.port.open()
        try:
            self._startup()
        except BaseException:
            self.port.close()
            raise
        global _restore_sigterm
        _OPEN_BUSES.add(self)
        if _restore_sigterm is None:    # SIGTERM → KeyboardInterrupt (unless someone handles it)
            _restore_sigterm = signals.interrupt_on(only_if_default=True)

    def _startup(self) -> None:
        port = self.port
        self._goal_sent = None
        infos = []
        for i, j in enumerate(self.config.joints):
            r = None
            for _ in range(1 + self.retries):
                r = port.ping(j.id)
                if r is not None:
                    break
            if r is None:
                raise BusTimeoutError(f"servo {j.id} (joint {j.name}) does not answer on dxl://{self.path} at "
                                      f"{port.baud} baud; check power, cabling, id and baud "
                                      "(gimbalctl scan --all-bauds); nothing was moved", servo_id=j.id)
            model, fw, _err = r
            want = j.model.model_number
            if model != want:
                raise ConfigError(f"servo {j.id} (joint {j.name}) is a {model_name(model)} (model {model}), "
                                  f"the config expects {j.servo} (model {want}); nothing was moved",
                                  file=self.config.source, key=f"joints[{i}].servo")
            infos.append(ServoInfo(j.id, j.name, model, fw))
        self.servos = tuple(infos)
        old_fw = [s for s in infos if s.firmware < FAST_READ_MIN_FIRMWARE]
        if self.read_mode == "fast" and old_fw:
            raise BusError(f"read=fast: servo {old_fw[0].id} has firmware {old_fw[0].firmware}; "
                           f"Fast Sync Read needs {FAST_READ_MIN_FIRMWARE} or newer")
        self.fast_read = self.read_mode == "fast" or (self.read_mode == "auto" and not old_fw)
        if self.auto_configure:
            self._configure()
        else:
            delays = [port.read_item(sid, RETURN_DELAY_TIME)[0] for sid in self._ids]
            port.return_delay_s = max(delays) * RETURN_DELAY_UNIT
        self._make_reader()
        self._arm_watchdog()
        pos, _vel, _err = self._read_group()
        self.initial_positions = tuple(pos)  # type: ignore[assignment]

    def _make_reader(self) -> None:
        self._reader = GroupReader(self.port, (PRESENT_VELOCITY, PRESENT_POSITION), self._ids, fast=self.fast_read)

    def _configure(self) -> None:
        """EEPROM settings, written only where they differ and only with torque off (then RAM)."""
        port = self.port
        for i, (j, info) in enumerate(zip(self.config.joints, self.servos or [None] * 3)):
            sid = j.id
            fw = info.firmware if info is not None else port.read_item(sid, FIRMWARE_VERSION)[0]
            want: list[tuple[Item, int]] = [(OPERATING_MODE, j.mode)]   # first: a mode change resets other items
            if fw >= WATCHDOG_MIN_FIRMWARE:
                want.append((DRIVE_MODE, 0))
            want.append((RETURN_DELAY_TIME, 0))
            if j.mode == 3:
                want += [(MIN_POSITION_LIMIT, self._tick_lo[i]), (MAX_POSITION_LIMIT, self._tick_hi[i])]
            diff = [(it, v) for it, v in want if port.read_item(sid, it)[0] != v]
            if not diff:
                continue
            if port.read_item(sid, TORQUE_ENABLE)[0]:
                log.warning("servo %d (%s): torque is on; switching it off to write EEPROM settings", sid, j.name)
                port.write_item(sid, TORQUE_ENABLE, 0)
            for it, v in diff:
                port.write_item(sid, it, v)
                self.eeprom_writes.append((sid, it.address, v))
        port.return_delay_s = 0.0
        self._configured = True
        if self._reader is not None:
            self._make_reader()

    def _watchdog_units(self) -> int:
        """The Bus Watchdog value for ``watchdog_ms`` (20 ms units, 1..127)."""
        return max(1, min(127, round(self.watchdog_ms * 1e-3 / WATCHDOG_UNIT)))

    def _arm_watchdog(self) -> None:
        """Bus Watchdog (98) = watchdog_ms / 20 ms; writing 0 first clears a tripped (−1) watchdog."""
        if not self.watchdog_ms:
            return
        units = self._watchdog_units()
        for info in self.servos:
            if info.firmware < WATCHDOG_MIN_FIRMWARE:
                continue
            self.port.write_item(info.id, BUS_WATCHDOG, 0)
            self.port.write_item(info.id, BUS_WATCHDOG, units)

    def _close(self) -> None:
        global _restore_sigterm
        _OPEN_BUSES.discard(self)
        try:
            with signals.DeferSignals():
                self._close_port()
        finally:
            if not _OPEN_BUSES and _restore_sigterm is not None and _restore_sigterm():
                _restore_sigterm = None

    def _close_port(self) -> None:
        try:
            # keep_torque_on_close: `gimbalctl torque on`, stop action "hold" — the servos keep holding
            # their goal after the process ends (the watchdog is disarmed below so it does not trip)
            if self.port.is_open and self._maybe_torque and not self.keep_torque_on_close:
                for sid in self._ids:       # best effort: whatever the base class believes
                    try:
                        self.port.write_item(sid, TORQUE_ENABLE, 0)
                    except BusError:
                        pass
                self._maybe_torque = False
            if self.port.is_open and self.watchdog_ms:
                for sid in self._ids:       # leave the servos with the watchdog off
                    try:
                        self.port.write_item(sid, BUS_WATCHDOG, 0, retries=0)
                    except BusError:
                        pass
        finally:
            self.port.close()

    # ----------------------------------------------------------- torque
    def _set_torque(self, on: bool) -> None:
        port = self.port
        if not on:
            first: BusError | None = None
            with signals.DeferSignals():
                for sid in self._ids:
                    try:
                        port.write_item(sid, TORQUE_ENABLE, 0)
                    except BusError as e:
                        first = first or e
            if first is not None:
                raise first
            self._maybe_torque = False
            return
        if not self._configured and self.auto_configure:
            self._configure()
        pos, _v, err = self._read_group()
        for j, bits in zip(self.config.joints, err):
            if bits:
                raise ServoFault(servo_id=j.id, bits=bits, joint=j.name)
        if self._goal_sent is None:
            # nobody set a goal yet: hold where the servos are — if that is inside the limits
            slack = round(math.radians(1.0) * TICKS_PER_REV / (2 * math.pi))
            for j, p, lo, hi in zip(self.config.joints, pos, self._tick_lo, self._tick_hi):
                if not lo - slack <= p <= hi + slack:
                    raise LimitError(f"joint {j.name} (servo {j.id}) is at {(p - CENTER_TICK) * 360 / TICKS_PER_REV:.1f} deg, "
                                     f"outside its limits [{math.degrees(j.min):.1f}, {math.degrees(j.max):.1f}] "
                                     "deg: move it inside by hand (torque is off) before switching torque on")
            self._arm_watchdog()
            self._write_goal_ticks([min(max(p, lo), hi) for p, lo, hi in zip(pos, self._tick_lo, self._tick_hi)])
        else:
            self._arm_watchdog()
        for sid, want in zip(self._ids, self._goal_sent or ()):
            got = port.read_item(sid, GOAL_POSITION)[0]
            if got != want:
                raise BusError(f"servo {sid}: Goal Position is {got}, expected {want} (the goal write was "
                               "refused?); torque stays off")
        done = []
        self._maybe_torque = True
        try:
            for sid in self._ids:
                port.write_item(sid, TORQUE_ENABLE, 1)
                done.append(sid)
        except BaseException:
            for sid in done:
                try:
                    port.write_item(sid, TORQUE_ENABLE, 0)
                except BusError:
                    pass
            raise

    # ----------------------------------------------------------- the cycle
    def _write_goal_ticks(self, ticks: Sequence[int]) -> None:
        if self._torque and self.watchdog_ms and time.perf_counter() - self.port.last_tx > self._watchdog_s:
            # the host was silent for most of the watchdog window: the servos may have stopped
            # (Bus Watchdog −1, goals refused); re-arm before the goal goes out
            log.info("no instruction for over %.0f ms: re-arming the bus watchdog", self._watchdog_s * 1e3)
            self._arm_watchdog()
        t0, t1, t2 = ticks
        # stuffed where FF FF FD appears (e.g. −131073 = FF FF FD FF); the SDK would not
        self._goals.write(ticks)
        self._goal_sent = (t0, t1, t2)

    def _read_group(self) -> tuple[list[int], list[int], list[int]]:
        """Present position/velocity ticks and Hardware Error bits of all joints."""
        reader = self._reader
        if reader is None:
            self._make_reader()
            reader = self._reader
        # (ERR, velocity, position) per servo, from one prepared read
        e0, v0, p0, e1, v1, p1, e2, v2, p2_ = reader.read_values(   # type: ignore[union-attr]
            retries=self.retries, budget=self._budget)
        if not (e0 or e1 or e2):                # the usual cycle: no error, no Alert
            if self._hw_bits:
                self._hw_bits.clear()
            return [p0, p1, p2_], [v0, v1, v2], [0, 0, 0]
        pos, vel, err = [p0, p1, p2_], [v0, v1, v2], []
        for sid, e in zip(self._ids, (e0, e1, e2)):
            if e & 0x7F:
                check_status(e, sid, "read of present velocity/position")
            if e & 0x80:
                bits = self._hw_bits.get(sid)
                if bits is None:
                    bits = self.port.read_item(sid, HARDWARE_ERROR_STATUS)[0]
                    if bits:
                        self._hw_bits[sid] = bits
                err.append(bits)
            else:
                self._hw_bits.pop(sid, None)
                err.append(0)
        return pos, vel, err

    def _read_raw(self) -> tuple[Sequence[int], Sequence[int], Sequence[int], float]:
        pos, vel, err = self._read_group()
        now = self._clock.now()
        if self.recover and any(err):
            for k, bits in enumerate(err):
                if bits:
                    self._recover(k, bits)
            pos, vel, err = self._read_group()
            now = self._clock.now()
        return pos, vel, err, now

    def _recover(self, k: int, bits: int) -> None:
        """Reboot servo ``k`` (latched ``bits``), restore RAM, torque on from where it is. Rate-limited."""
        j = self.config.joints[k]
        sid = j.id
        now = time.perf_counter()
        last = self._last_recovery.get(sid)
        if last is not None and now - last < self.recover_interval:
            raise ServoFault(f"servo {sid} ({j.name}) latched hardware error 0x{bits:02X} "
                             f"({', '.join(decode_hardware_error(bits))}) again {now - last:.1f} s after "
                             f"its last recovery; not rebooting it again", servo_id=sid, bits=bits, joint=j.name)
        self._last_recovery[sid] = now
        log.warning("servo %d (%s): hardware error 0x%02X (%s): rebooting it", sid, j.name, bits,
                    ", ".join(decode_hardware_error(bits)))
        torque_was = self._torque
        self._reboot(sid)
        info = next(s for s in self.servos if s.id == sid)
        if self.watchdog_ms and info.firmware >= WATCHDOG_MIN_FIRMWARE:
            self.port.write_item(sid, BUS_WATCHDOG, self._watchdog_units())
        left = self.port.read_item(sid, HARDWARE_ERROR_STATUS)[0]
        if left:
            raise ServoFault(servo_id=sid, bits=left, joint=j.name)
        if torque_was:
            p = self.port.read_item(sid, PRESENT_POSITION)[0]
            goal = min(max(p, self._tick_lo[k]), self._tick_hi[k])
            self.port.write_item(sid, GOAL_POSITION, goal)
            self.port.write_item(sid, TORQUE_ENABLE, 1)
        self.recoveries.append((time.time(), sid, bits))

    # ----------------------------------------------------------- registers
    def _read_reg(self, servo_id: int, item: Item) -> int:
        return self.port.read_item(servo_id, item)[0]

    def _write_reg(self, servo_id: int, item: Item, value: int) -> None:
        self.port.write_item(servo_id, item, value)
        if not item.eeprom and item not in (TORQUE_ENABLE, GOAL_POSITION):
            self._ram[(servo_id, item.address)] = (item, value)   # restored after a recovery reboot

    def _reboot(self, servo_id: int) -> None:
        """Reboot one servo, wait (≤ 3 s) until it answers again, restore the RAM settings written
        through this bus. Clears a latched hardware error; torque is off afterwards."""
        self.port.reboot(servo_id)
        self._hw_bits.pop(servo_id, None)
        self._goal_sent = None          # its Goal Position is gone: torque-on must set one again
        deadline = time.perf_counter() + 3.0
        while time.perf_counter() < deadline:
            time.sleep(0.02)
            try:
                if self.port.ping(servo_id, timeout=0.02) is not None:
                    break
            except ProtocolError:
                pass
        else:
            raise BusTimeoutError(f"servo {servo_id} did not come back within 3 s of a reboot", servo_id=servo_id)
        for (rid, _addr), (item, value) in self._ram.items():   # RAM settings written through this bus
            if rid == servo_id:
                self.port.write_item(servo_id, item, value)

