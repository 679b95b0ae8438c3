"""``gimbalctl doctor``: check what the field keeps tripping over on a Dynamixel bus, say how to fix each.

Checks (each a :class:`Finding`: ``ok``, ``warn`` or ``problem``, what is wrong and how to fix it):

* the USB latency timer of an FTDI adapter (16 ms by default: every read may wait that long);
* per servo: that it answers, its model against the config, its firmware (features it gates),
  Return Delay Time (250 × 2 µs by default, added to every reply), the baud rate against the
  config, Operating Mode, Drive Mode (the reverse bit flips every position; gimbalctl uses the
  config's ``direction`` instead), Homing Offset, the EEPROM position limits against the config's
  joint limits, input voltage and temperature against their limits, a latched hardware error;
* the measured round trip of one read and of the control cycle's group read, and the loop rate
  that allows, against the config's ``rate_hz``.

``fix`` (``--fix``) changes only what a finding names: torque off on that servo first; an EEPROM
value only when ``confirm(question)`` says yes (``--yes``: always). Nothing moves. The Homing Offset
is never changed (it moves the joint's zero: a calibrated value must stay, and an unknown one is
the user's to clear with ``gimbalctl calibrate``). A wrong servo model is reported and the items
both models have are still checked.
The bus is opened at a low level (ping, item reads) so a wrong model or mode is reported, not
refused; nothing is configured on open, and the latency timer is left as it is unless fixed.
"""
from __future__ import annotations

import math
import os
import statistics
import time
from dataclasses import dataclass
from typing import Any, Callable

from . import control_table as ct
from .bus import CENTER_TICK, RAD_PER_TICK, parse_bus_url
from .config import GimbalConfig
from .errors import BusError, InputError

__all__ = ["Finding", "Doctor", "latency_finding", "scheduling_finding"]

_ORDER = {"ok": 0, "warn": 1, "problem": 2}


@dataclass
class Finding:
    """One check's result. ``fix`` None: nothing ``--fix`` can change (``how`` says what to do)."""

    check: str
    status: str                  # ok | warn | problem
    what: str
    how: str = ""
    servo_id: int | None = None
    fix: Callable[[], str] | None = None
    eeprom: bool = False
    fixed: str | None = None     # what --fix did

    def line(self) -> str:
        tag = {"ok": "ok     ", "warn": "warn   ", "problem": "PROBLEM"}[self.status]
        out = f"{tag} {self.check}: {self.what}"
        if self.status != "ok" and self.how:
            out += f"\n          fix: {self.how}"
        if self.fixed:
            out += f"\n          fixed: {self.fixed}"
        return out


def scheduling_finding(config: GimbalConfig) -> Finding:
    """Whether the loop may run at real-time priority (:mod:`gimbalctl.realtime`): a problem if the
    config asks for it and this process may not take it; a warning at 500 Hz and more when it is
    neither asked for nor available (a loaded host then makes the loop miss periods)."""
    from .realtime import DEFAULT_PRIORITY, check_priority
    prio = config.bus.realtime_priority
    try:
        check_priority(prio or DEFAULT_PRIORITY, "real-time priority")
        allowed, why = True, ""
    except InputError as e:
        allowed, why = False, str(e)
    key = f"[bus] realtime_priority = {prio}" if prio else "not asked for"
    if prio:
        if allowed:
            return Finding("scheduling", "ok", f"{key}: the control loop runs at SCHED_FIFO {prio}")
        return Finding("scheduling", "problem", f"{key}, and this process may not take it: every moving "
                       "command will refuse to start", why.split("; ", 1)[-1])
    if allowed:
        return Finding("scheduling", "ok", f"real-time priority {key} (allowed here: --realtime "
                       f"{DEFAULT_PRIORITY} or [bus] realtime_priority keeps a loaded host from making the "
                       "loop miss periods)")
    if config.bus.rate_hz < 500:
        return Finding("scheduling", "ok", f"real-time priority {key} (not allowed for this process; rarely "
                       f"needed at {config.bus.rate_hz:g} Hz)", why.split("; ", 1)[-1])
    return Finding("scheduling", "warn", f"real-time priority {key} and not allowed for this process: at "
                   f"{config.bus.rate_hz:g} Hz a loaded host makes the loop miss periods", why.split("; ", 1)[-1])


def latency_finding(port: str) -> tuple[Finding, int | None]:
    """The USB latency timer of ``port`` (sysfs, :mod:`gimbalctl.dxl.usb`): the finding and the value (ms)."""
    from .dxl import usb
    path = usb.latency_timer_path(port)
    name = os.path.basename(os.path.realpath(port))
    if path is None:
        if name.startswith("ttyUSB"):
            return Finding("USB latency timer", "warn", f"{port}: no latency_timer in sysfs to read",
                           "if this is an FTDI adapter (U2D2), make sure its latency timer is 1 ms"), None
        return Finding("USB latency timer", "ok", f"{port}: not a USB serial adapter (nothing to set)"), None
    try:
        ms = int(path.read_text().strip())
    except (OSError, ValueError) as e:
        return Finding("USB latency timer", "warn", f"cannot read {path}: {e}"), None
    if ms <= 1:
        return Finding("USB latency timer", "ok", f"{ms} ms ({path})"), ms
    how = (f"echo 1 | sudo tee {path}; for good: a udev rule ACTION==\"add\", SUBSYSTEM==\"usb-serial\", "
           "DRIVER==\"ftdi_sio\", ATTR{latency_timer}=\"1\"")

    def fix() -> str:
        eff, note = usb.set_latency_timer(port, 1)
        if eff != 1:
            raise BusError(note or f"the latency timer is still {eff} ms")
        return "latency timer set to 1 ms (until the adapter is replugged: add the udev rule)"
    return Finding("USB latency timer", "problem", f"{ms} ms: every read may wait up to {ms} ms ({path})", how,
                   fix=fix), ms


class Doctor:
    """The checks of one config on one ``dxl://`` bus (a serial port or the emulator's pty)."""

    def __init__(self, config: GimbalConfig, url: str, origin: str = "--bus"):
        """``origin``: where ``url`` came from, for the errors (``--bus``, ``$GIMBALCTL_BUS``, the config)."""
        scheme, path, query = parse_bus_url(url)
        if scheme != "dxl":
            raise InputError(f"doctor checks real servos: the bus {url!r} (from {origin}) is {scheme}://; pass "
                             "--bus dxl:///dev/ttyUSB0?baud=... (or the pty `gimbalctl emulate` prints)")
        self.config = config
        self.url = url
        self.path = path
        self.query = dict(query)
        self.findings: list[Finding] = []
        self.fixed: list[str] = []       # what --fix did, in order
        self.port: Any = None
        self.latency_ms: int | None = None
        self.round_trip_ms: float | None = None
        self.cycle_ms: float | None = None

    # ------------------------------------------------------------------ running
    def run(self, *, fix: bool = False, confirm: Callable[[str], bool] | None = None, repeats: int = 30
            ) -> list[Finding]:
        """Open, check, optionally fix (then check again), close. Returns the findings (last check)."""
        from .dxl.bus import DynamixelBus
        lat, self.latency_ms = latency_finding(self.path)
        # the port's own latency setting: what sysfs says now, so opening changes nothing
        q = {**self.query, "configure": "0", "latency_ms": str(self.latency_ms or 1)}
        bus = DynamixelBus(self.config, path=self.path, **q)
        self.port = bus.port
        self.port.open()
        try:
            self.findings = [lat] + self._check_servos() + self._timing(repeats) + [scheduling_finding(self.config)]
            if fix:
                self._fix(confirm)
                self.fixed = [f.fixed for f in self.findings if f.fixed]
                lat2, self.latency_ms = latency_finding(self.path)
                self.findings = [lat2] + self._check_servos() + self._timing(repeats) + [scheduling_finding(self.config)]
        finally:
            self.port.close()
        return self.findings

    @property
    def worst(self) -> str:
        return max((f.status for f in self.findings), key=_ORDER.__getitem__, default="ok")

    def _fix(self, confirm: Callable[[str], bool] | None) -> None:
        for f in self.findings:
            if f.status == "ok" or f.fix is None:
                continue
            if f.eeprom:
                q = f"{f.check}: {f.what}. Write the EEPROM value ({f.how})?"
                if confirm is None or not confirm(q):
                    f.fixed = None
                    continue
            if f.servo_id is not None and self._read(f.servo_id, ct.TORQUE_ENABLE):
                self.port.write_item(f.servo_id, ct.TORQUE_ENABLE, 0)
            f.fixed = f.fix()

    # ------------------------------------------------------------------ per servo
    def _read(self, sid: int, item: ct.Item) -> int:
        return self.port.read_item(sid, item)[0]

    def _writer(self, sid: int, item: ct.Item, value: int, what: str) -> Callable[[], str]:
        def fix() -> str:
            self.port.write_item(sid, item, value)
            return f"servo {sid}: {item.name} = {value}{what}"
        return fix

    def _check_servos(self) -> list[Finding]:
        out: list[Finding] = []
        cfg = self.config
        for i, j in enumerate(cfg.joints):
            sid, who = j.id, f"{j.name} (id {j.id})"
            r = self.port.ping(sid)
            if r is None:
                out.append(Finding(f"{who} answers", "problem",
                                   f"no answer at {self.port.baud} baud on {self.path}",
                                   "check power, cabling, id and baud: gimbalctl scan --all-bauds", sid))
                continue
            model, fwv, _ = r
            actual = ct.BY_NUMBER.get(model)
            if model != j.model.model_number:
                out.append(Finding(f"{who} model", "problem",
                                   f"a {ct.model_name(model)} (model {model}), the config says {j.servo} "
                                   f"(model {j.model.model_number})",
                                   f"wire the right servo, or set joints[{i}].servo = \"{ct.model_name(model)}\" "
                                   f"in {cfg.source or 'the config'}", sid))
                if actual is None:
                    continue        # an unknown control table: reading items could misread anything
            else:
                out.append(Finding(f"{who} model", "ok", f"{j.servo}, firmware {fwv}"))
            if fwv < ct.FAST_READ_MIN_FIRMWARE:
                older = fwv < ct.WATCHDOG_MIN_FIRMWARE
                out.append(Finding(f"{who} firmware", "warn",
                                   f"{fwv}: no Fast Sync Read (each cycle reads slower)"
                                   + ("; no Drive Mode or Bus Watchdog" if older else ""),
                                   "update it with DYNAMIXEL Wizard 2.0 (firmware recovery)", sid))
            out += self._servo_items(i, j, sid, who, fwv, actual or j.model)
        return out

    def _servo_items(self, i: int, j: Any, sid: int, who: str, fwv: int, actual: ct.ServoModel
                     ) -> list[Finding]:
        """The item checks of one servo. ``actual``: the model that answered (the config's, or another
        one when the model is wrong: then only the items both models have are checked, with the
        answering model's facts — its voltage — so a wrong model hides none of its other findings)."""
        out: list[Finding] = []
        cfg = self.config

        def has(*items: ct.Item) -> bool:
            return all(it.name in actual.by_name and it.name in j.model.by_name for it in items)
        rd = self._read(sid, ct.RETURN_DELAY_TIME) if has(ct.RETURN_DELAY_TIME) else 0
        if rd:
            us = rd * ct.RETURN_DELAY_UNIT * 1e6
            out.append(Finding(f"{who} return delay time", "problem",
                               f"{rd} × 2 µs = {us:.0f} µs added before every reply (250 is the factory value)",
                               "write Return Delay Time = 0 (EEPROM)", sid,
                               self._writer(sid, ct.RETURN_DELAY_TIME, 0, " (no delay before replies)"), True))
        else:
            out.append(Finding(f"{who} return delay time", "ok", "0 µs"))
        code = self._read(sid, ct.BAUD_RATE) if has(ct.BAUD_RATE) else None
        baud = {v: k for k, v in ct.BAUD_CODES.items()}.get(code)
        if baud is not None and baud != cfg.bus.baud:
            out.append(Finding(f"{who} baud rate", "warn",
                               f"{baud} baud, the config's [bus] baud is {cfg.bus.baud}",
                               f"set [bus] baud = {baud} in the config (or change the servo's baud with "
                               "DYNAMIXEL Wizard and reconnect at the new one)", sid))
        else:
            out.append(Finding(f"{who} baud rate", "ok", f"{baud} baud"))
        mode = self._read(sid, ct.OPERATING_MODE) if has(ct.OPERATING_MODE) else j.mode
        if mode != j.mode:
            names = ct.OPERATING_MODES
            out.append(Finding(f"{who} operating mode", "problem",
                               f"{mode} ({names.get(mode, '?')}), the config's joint needs {j.mode} "
                               f"({names.get(j.mode, '?')})",
                               f"write Operating Mode = {j.mode} (EEPROM; it also resets the gains)", sid,
                               self._writer(sid, ct.OPERATING_MODE, j.mode, ""), True))
        else:
            out.append(Finding(f"{who} operating mode", "ok", f"{mode}"))
        if fwv >= ct.WATCHDOG_MIN_FIRMWARE and has(ct.DRIVE_MODE):
            dm = self._read(sid, ct.DRIVE_MODE)
            if dm & 1:
                out.append(Finding(f"{who} drive mode", "problem",
                                   f"{dm}: the reverse bit is set, every position reads mirrored; gimbalctl "
                                   "takes the direction from the config (joints[].direction) and clears the bit "
                                   "when it configures, which mirrors a zero set with the bit on",
                                   "clear bit 0 of Drive Mode (EEPROM), then set the joint's direction = -1 "
                                   "in the config if the axis turns the wrong way (gimbalctl calibrate)", sid,
                                   self._writer(sid, ct.DRIVE_MODE, dm & ~1, " (reverse bit cleared)"), True))
            else:
                out.append(Finding(f"{who} drive mode", "ok", f"{dm}"))
        if has(ct.HOMING_OFFSET):
            out.append(self._homing_finding(i, j, sid, who))
        if j.mode == 3 and has(ct.MIN_POSITION_LIMIT, ct.MAX_POSITION_LIMIT):
            lo = math.ceil(CENTER_TICK + j.min / RAD_PER_TICK - 1e-9)
            hi = math.floor(CENTER_TICK + j.max / RAD_PER_TICK + 1e-9)
            mn, mx = self._read(sid, ct.MIN_POSITION_LIMIT), self._read(sid, ct.MAX_POSITION_LIMIT)
            if (mn, mx) != (lo, hi):
                deg = math.degrees(RAD_PER_TICK)
                narrower = mn > lo or mx < hi

                def fix(sid: int = sid, lo: int = lo, hi: int = hi) -> str:
                    self.port.write_item(sid, ct.MIN_POSITION_LIMIT, lo)
                    self.port.write_item(sid, ct.MAX_POSITION_LIMIT, hi)
                    return f"servo {sid}: position limits = {lo}..{hi}"
                out.append(Finding(f"{who} EEPROM position limits", "problem" if narrower else "warn",
                                   f"{mn}..{mx} ({(mn - CENTER_TICK) * deg:.1f}..{(mx - CENTER_TICK) * deg:.1f}°), "
                                   f"the config's limits are {lo}..{hi} ({math.degrees(j.min):.1f}.."
                                   f"{math.degrees(j.max):.1f}°)"
                                   + ("; goals outside the servo's range are refused" if narrower else ""),
                                   f"write Min/Max Position Limit = {lo}/{hi} (EEPROM)", sid, fix, True))
            else:
                out.append(Finding(f"{who} EEPROM position limits", "ok", f"{mn}..{mx} (the config's)"))
        v = self._read(sid, ct.PRESENT_INPUT_VOLTAGE)
        vmin, vmax = self._read(sid, ct.MIN_VOLTAGE_LIMIT), self._read(sid, ct.MAX_VOLTAGE_LIMIT)
        rated = actual.rated_voltage
        if not vmin <= v <= vmax:
            out.append(Finding(f"{who} input voltage", "problem", f"{v / 10:.1f} V, outside its limits "
                               f"{vmin / 10:.1f}..{vmax / 10:.1f} V (the servo latches an input-voltage error)",
                               f"use a {rated / 10:.1f} V supply that holds under load", sid))
        elif v < 0.9 * rated:
            out.append(Finding(f"{who} input voltage", "warn", f"{v / 10:.1f} V, below 90 % of the rated "
                               f"{rated / 10:.1f} V: less torque and speed, more lag than the model",
                               "a stronger supply or shorter/thicker power wiring", sid))
        else:
            out.append(Finding(f"{who} input voltage", "ok", f"{v / 10:.1f} V"))
        temp, tlim = self._read(sid, ct.PRESENT_TEMPERATURE), self._read(sid, ct.TEMPERATURE_LIMIT)
        out.append(Finding(f"{who} temperature", "warn" if temp >= tlim - 10 else "ok",
                           f"{temp} °C (limit {tlim} °C)", "let it cool; check for a stalled or unbalanced joint",
                           sid))
        hw = self._read(sid, ct.HARDWARE_ERROR_STATUS)
        if hw:
            def reboot(sid: int = sid) -> str:
                self.port.reboot(sid)
                time.sleep(0.5)
                return f"servo {sid} rebooted"
            out.append(Finding(f"{who} hardware error", "problem",
                               f"0x{hw:02X} {'+'.join(ct.decode_hardware_error(hw))}",
                               f"find the cause, then reboot it (gimbalctl reboot, or --fix)", sid, reboot))
        return out

    def _homing_finding(self, i: int, j: Any, sid: int, who: str) -> Finding:
        """The Homing Offset against the config's ``homing_offset``. Never fixable by ``--fix``: the
        offset moves the zero and the limits, so a value a calibrated config was measured with must stay,
        and one the config does not record is the user's call (``gimbalctl calibrate`` measures again)."""
        ho = self._read(sid, ct.HOMING_OFFSET)
        deg = f"{ho} pulses ({ho * math.degrees(RAD_PER_TICK):.1f}°)"
        src = self.config.source or "the config"
        cal = j.homing_offset
        if cal is not None and ho == cal:
            return Finding(f"{who} homing offset", "ok",
                           f"{deg}, the config's calibrated joints[{i}].homing_offset (kept: zero_deg and "
                           "the limits were measured with it)")
        if cal is not None:
            return Finding(f"{who} homing offset", "problem",
                           f"{deg}, the config was calibrated with {cal}: its zero_deg and limits no longer "
                           "match (servo replaced or reset?); connect refuses it",
                           f"the same servo reset: write Homing Offset = {cal} back (DYNAMIXEL Wizard, torque "
                           f"off); another servo: gimbalctl calibrate --config {src} -o NEW.toml. --fix does "
                           "not change a Homing Offset", sid)
        if ho:
            return Finding(f"{who} homing offset", "warn",
                           f"{deg} shift every position; {src} does not record it (no joints[{i}].homing_offset): "
                           "if its zero_deg was measured with this offset, it must stay",
                           "keep it if the config's zero was measured with it; else gimbalctl calibrate (it "
                           "clears the offset and measures zero and range again). --fix does not change a "
                           "Homing Offset: it would move the zero", sid)
        return Finding(f"{who} homing offset", "ok", "0")

    # ------------------------------------------------------------------ timing
    def _timing(self, repeats: int) -> list[Finding]:
        from .dxl.cycle import GroupReader
        ids = [j.id for j in self.config.joints]
        alive = [sid for sid in ids if self.port.ping(sid) is not None]
        if len(alive) < len(ids):
            return [Finding("round trip", "warn", "not measured: not every servo answers")]
        one, group = [], []
        fast = all(self._read(sid, ct.FIRMWARE_VERSION) >= ct.FAST_READ_MIN_FIRMWARE for sid in ids)
        reader = GroupReader(self.port, (ct.PRESENT_VELOCITY, ct.PRESENT_POSITION), ids, fast=fast)
        for _ in range(repeats):
            t = time.perf_counter()
            self.port.read_item(ids[0], ct.PRESENT_POSITION)
            one.append(time.perf_counter() - t)
            t = time.perf_counter()
            reader.read()
            group.append(time.perf_counter() - t)
        self.round_trip_ms = 1e3 * statistics.median(one)
        self.cycle_ms = 1e3 * statistics.median(group)
        # a cycle is the group read plus the Sync Write (no reply: its bytes on the wire)
        write_s = self.port.wire_s(14 + 5 * len(ids))
        rate = 1.0 / (self.cycle_ms * 1e-3 + write_s)
        want = self.config.bus.rate_hz
        what = (f"one read {self.round_trip_ms:.2f} ms, the cycle's {'fast ' if fast else ''}group read "
                f"{self.cycle_ms:.2f} ms (median of {repeats}): up to ~{rate:.0f} Hz, the config asks {want:g} Hz")
        if rate < want:
            return [Finding("round trip", "problem", what,
                            "lower [bus] rate_hz, raise the baud, set the latency timer and Return Delay Time "
                            "as above")]
        return [Finding("round trip", "ok", what)]
