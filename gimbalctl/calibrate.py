"""``gimbalctl calibrate``: each joint's direction, zero and range, the servo settings that go with them,
and a config whose limits sit a margin inside the measured hard stops.

The flow, per joint (base → payload), on any :class:`~gimbalctl.bus.ServoBus`:

1. **A clean servo state first** (torque off; EEPROM): Operating Mode 4 (extended position: no
   position limits, and a continuous, multi-turn, *signed* Present Position — decoded signed, so a
   negative angle never reads as 4 billion), Drive Mode 0 (no reverse bit: the direction is the
   config's ``direction``, never a second sign that an offset would have to follow) and Homing Offset 0.
   Nothing measured later depends on what a previous set-up left.
2. **Direction and zero.** Interactive: torque off, the user puts the gimbal in the reference pose
   (level, looking forward: every geometric angle 0), then turns each joint by hand the positive
   way. ``--non-interactive``: a payload attitude reference (the simulator's payload IMU) gives the
   geometric angles (the config's Euler sequence), and a small servo step on each joint its sign:
   ``θ = direction·(q − zero)`` → ``zero = q − direction·θ``.
3. **Range.** Interactive: the user moves each joint slowly to both hard stops by hand (torque off)
   while its angle is sampled. ``--non-interactive``: the servo sweeps slowly (a low Goal PWM) each way
   until the position stops following (a stall ≥ ``stall`` behind the goal): the hard stop.
4. **Settings for the travel.** A travel under a turn (minus margins) gets position mode 3 and the
   Homing Offset that puts its centre at the centre tick, so the encoder's wrap (0 ↔ 4095) falls
   outside it — chosen *after* the sweep, from the measured travel (an offset chosen before the sweep
   can put the wrap inside the travel); a longer travel gets extended mode 4 and no offset. They are
   written with torque off, the servo rebooted, and its Present Position read again at the same pose:
   the offset (and the whole turns the reboot drops, which the reading shows) moves the zero and the stops.
5. **The config.** ``zero_deg``, ``direction``, ``mode``, ``homing_offset`` and ``min_deg``/``max_deg`` =
   the stops ∓ ``margin``, written into a copy of the config's text (everything else kept).

On every later connect (:func:`check_calibration`, called by :func:`gimbalctl.connect`) each servo's
Homing Offset is compared with the config's ``homing_offset``: a servo replaced or reset since is
refused before anything moves. A ``sim://`` simulator starts with the config's offsets in its EEPROM
(as a real servo keeps them), so a config calibrated there works on the next ``sim://`` command; the
file's ``[bus] url`` is set to the ``sim://`` URL it was calibrated on (its mounting and payload).
"""
from __future__ import annotations

import json
import math
import re
import select
import sys
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from . import control_table as ct
from .bus import CENTER_TICK, RAD_PER_TICK
from .config import GimbalConfig
from .errors import ConfigError, GimbalError, InputError
from .so3 import scalar as so3s

__all__ = ["JointCalibration", "calibrate", "check_calibration", "rewrite_config", "rewrite_bus_url", "imu_of", "stdin_enter"]

Quat = tuple[float, float, float, float]
_DT = 0.01


@dataclass
class JointCalibration:
    """One joint's result. Angles are servo angles q (rad from the centre tick) with the new settings."""

    name: str
    direction: int
    zero: float
    stop_lo: float
    stop_hi: float
    min: float
    max: float
    mode: int
    homing_offset: int

    def summary(self) -> str:
        d = math.degrees
        return (f"{self.name:6s} direction {self.direction:+d}  zero {d(self.zero):8.2f}°  stops "
                f"{d(self.stop_lo):8.2f} .. {d(self.stop_hi):8.2f}°  limits {d(self.min):8.2f} .. {d(self.max):8.2f}°  "
                f"mode {self.mode}  homing offset {self.homing_offset}")


def imu_of(bus: Any) -> Callable[[], Quat] | None:
    """The payload attitude reference of ``bus``: the simulated payload IMU on sim://, else None."""
    world = getattr(bus, "world", None)
    if world is None or not hasattr(world, "payload_quat"):
        return None
    return lambda: tuple(float(x) for x in world.payload_quat())  # type: ignore[return-value]


class _Servos:
    """Raw register access to the joints (no configure, no limit checks: the calibration's own)."""

    def __init__(self, bus: Any, config: GimbalConfig):
        self.bus, self.cfg = bus, config
        self.clock = bus.clock

    def w(self, i: int, item: ct.Item, v: int) -> None:
        self.bus.write_register(i, item, int(v))

    def r(self, i: int, item: ct.Item) -> int:
        return self.bus.read_register(i, item)

    def q(self) -> list[float]:
        """Present servo angles (rad), signed 32-bit Present Position."""
        return [(self.r(i, ct.PRESENT_POSITION) - CENTER_TICK) * RAD_PER_TICK for i in range(3)]

    def qi(self, i: int) -> float:
        return (self.r(i, ct.PRESENT_POSITION) - CENTER_TICK) * RAD_PER_TICK

    def goal(self, i: int, q: float) -> None:
        self.w(i, ct.GOAL_POSITION, int(round(CENTER_TICK + q / RAD_PER_TICK)))

    def wait(self, s: float) -> None:
        self.clock.sleep_until(self.clock.now() + s)

    def torque(self, i: int, on: bool) -> None:
        self.w(i, ct.TORQUE_ENABLE, 1 if on else 0)


def _geometric(imu: Callable[[], Quat], seq: str) -> tuple[float, float, float]:
    """The payload's geometric joint angles from its attitude (the config's intrinsic sequence)."""
    return so3s.quat_to_euler(imu(), seq)


def _wrap(x: float) -> float:
    return (x + math.pi) % (2 * math.pi) - math.pi


def _clean(sv: _Servos, say: Callable[[str], None]) -> None:
    for i, j in enumerate(sv.cfg.joints):
        sv.torque(i, False)
        changed = []
        for item, v in ((ct.OPERATING_MODE, 4), (ct.DRIVE_MODE, 0), (ct.HOMING_OFFSET, 0)):
            if sv.r(i, item) != v:
                sv.w(i, item, v)
                changed.append(f"{item.name} {v}")
        if changed:
            say(f"{j.name}: EEPROM for calibrating: {', '.join(changed)}")


def _sweep(sv: _Servos, i: int, q0: Sequence[float], sign: int, speed: float, stall: float,
           reach: float) -> float | None:
    """Drive joint ``i`` from ``q0`` the ``sign`` way at ``speed`` (rad/s) until it stalls ``stall`` (rad)
    behind its goal; the stop's angle, or None within ``reach`` (rad). Backs off and returns to q0."""
    g = q0[i]
    stop = None
    while abs(g - q0[i]) < reach:
        g += sign * speed * _DT
        sv.goal(i, g)
        sv.wait(_DT)
        q = sv.qi(i)
        if abs(g - q) > stall:
            sv.wait(0.2)
            stop = sv.qi(i)
            break
    # back to where it started, at the same speed (from where it is, not from the goal)
    g = sv.qi(i)
    while abs(g - q0[i]) > speed * _DT:
        g -= sign * speed * _DT
        sv.goal(i, g)
        sv.wait(_DT)
    sv.goal(i, q0[i])
    sv.wait(0.5)
    return stop


def stdin_enter(timeout: float = 0.02) -> bool:
    """True (the line consumed) when a line arrived on standard input within ``timeout`` s."""
    ready, _, _ = select.select([sys.stdin], [], [], timeout)
    if ready:
        sys.stdin.readline()
        return True
    return False


def _sample_until(sv: _Servos, i: int, entered: Callable[[], bool]) -> tuple[float, float]:
    """Sample joint ``i`` (torque off, moved by hand) until ``entered()``: its (min, max) angle, rad."""
    lo = hi = sv.qi(i)
    while True:
        done = entered()
        q = sv.qi(i)
        lo, hi = min(lo, q), max(hi, q)
        if done:
            return lo, hi


def calibrate(bus: Any, config: GimbalConfig, *, interactive: bool = False, margin: float = math.radians(3.0),
              speed: float = math.radians(20.0), stall: float = math.radians(3.0), pwm: float = 0.3,
              reach: float = math.radians(900.0), say: Callable[[str], None] = print,
              ask: Callable[[str], Any] | None = None, entered: Callable[[], bool] = stdin_enter
              ) -> list[JointCalibration]:
    """Calibrate the joints of ``config`` on the open ``bus`` (see the module doc). ``interactive``: text
    prompts (``ask(text)`` returns once the user pressed Enter; ``entered()`` is polled while the user
    moves a joint to its stops, True once Enter was pressed); else a payload attitude reference
    (:func:`imu_of`) is needed. ``pwm``: Goal PWM fraction while sweeping. Torque is off at the end.
    Returns one :class:`JointCalibration` per joint."""
    sv = _Servos(bus, config)
    imu = imu_of(bus)
    if not interactive and imu is None:
        raise InputError("calibrate --non-interactive needs a payload attitude reference (the simulator's "
                         "IMU on sim://); on real servos run it interactively (it asks you to move the gimbal)")
    ask = ask or (lambda text: input(text))
    cfg = config
    try:
        _clean(sv, say)
        dirs: list[int] = []
        if interactive:
            ask("Torque is off. Put the gimbal in the reference pose (level, camera forward), then press Enter: ")
            ref = sv.q()
            for i, j in enumerate(cfg.joints):
                ask(f"Turn {j.name} by hand about 20° the positive way (right-hand rule about +{j.axis}), "
                    "hold it there and press Enter: ")
                d = sv.q()[i] - ref[i]
                if abs(d) < math.radians(3):
                    raise GimbalError(f"{j.name} moved only {math.degrees(d):.1f}°: turn it further (20°)")
                dirs.append(1 if d > 0 else -1)
                ask(f"Put {j.name} back in the reference pose and press Enter: ")
            q_ref = sv.q()
            theta = (0.0, 0.0, 0.0)
        else:
            q_start = sv.q()
            for i in range(3):
                sv.goal(i, q_start[i])
                sv.w(i, ct.GOAL_PWM, int(pwm * ct.PWM_MAX))
                sv.torque(i, True)
            sv.wait(0.3)
            q_start = sv.q()
            for i, j in enumerate(cfg.joints):
                before = _geometric(imu, cfg.sequence)  # type: ignore[arg-type]
                step = math.radians(5.0)
                sv.goal(i, q_start[i] + step)
                sv.wait(0.6)
                after = _geometric(imu, cfg.sequence)   # type: ignore[arg-type]
                moved = _wrap(after[i] - before[i])
                if abs(moved) < 0.5 * step:
                    raise GimbalError(f"{j.name}: a 5° servo step turned the payload {math.degrees(moved):.1f}° "
                                      "about its axis (a blocked joint, or the joint order is not the config's)")
                dirs.append(1 if moved > 0 else -1)
                sv.goal(i, q_start[i])
                sv.wait(0.6)
            q_ref = sv.q()
            theta = _geometric(imu, cfg.sequence)       # type: ignore[arg-type]
        zero = [q_ref[i] - dirs[i] * theta[i] for i in range(3)]
        stops = []
        for i, j in enumerate(cfg.joints):
            if interactive:
                say(f"Move {j.name} slowly by hand to both of its hard stops, then back; press Enter when done")
                lo, hi = _sample_until(sv, i, entered)
            else:
                say(f"{j.name}: sweeping to its stops at {math.degrees(speed):.0f}°/s")
                here = sv.q()
                hi = _sweep(sv, i, here, +1, speed, stall, reach)
                lo = _sweep(sv, i, here, -1, speed, stall, reach)
                if lo is None or hi is None:
                    raise GimbalError(f"{j.name}: no hard stop within ±{math.degrees(reach):.0f}°; a continuous "
                                      "joint needs its limits set by hand")
            if hi - lo < math.radians(10):
                raise GimbalError(f"{j.name}: a travel of {math.degrees(hi - lo):.1f}° is too short: "
                                  "was it moved to both stops?")
            stops.append((lo, hi))
        for i in range(3):
            sv.torque(i, False)
        out = []
        for i, j in enumerate(cfg.joints):
            lo, hi = stops[i]
            span = hi - lo
            mode = 3 if span <= math.radians(350.0) else 4
            homing = -int(round((0.5 * (lo + hi)) / RAD_PER_TICK)) if mode == 3 else 0
            before = sv.q()[i]
            sv.w(i, ct.OPERATING_MODE, mode)
            sv.w(i, ct.HOMING_OFFSET, homing)
            bus.reboot([i])
            sv.wait(0.1)
            after = sv.q()[i]
            # the offset moves every reading by exactly H pulses, modulo the whole turns the reboot drops;
            # the readings (the joint is free and may sag a little) only tell which turn
            turns = round((after - before - homing * RAD_PER_TICK) / (2 * math.pi))
            shift = homing * RAD_PER_TICK + turns * 2 * math.pi
            if abs(after - before - shift) > math.radians(20.0):
                raise GimbalError(f"{j.name}: after writing Homing Offset {homing} it reads "
                                  f"{math.degrees(after - before):.1f}° shifted, not {homing} pulses modulo "
                                  "turns (did it move?)")
            lo, hi, z = lo + shift, hi + shift, zero[i] + shift
            if mode == 3 and not (-math.pi <= lo and hi < math.pi):
                raise GimbalError(f"{j.name}: its travel {math.degrees(lo):.1f} .. {math.degrees(hi):.1f}° does "
                                  "not fit one turn after the offset (the wrap would be inside it)")
            z = _wrap(z - 0.5 * (lo + hi)) + 0.5 * (lo + hi)    # the zero turn nearest the travel
            out.append(JointCalibration(j.name, dirs[i], z, lo, hi, lo + margin, hi - margin, mode, homing))
        return out
    finally:
        for i in range(3):
            try:
                sv.torque(i, False)
            except GimbalError:
                pass


# --------------------------------------------------------------------------- the config file

def rewrite_config(text: str, cals: Sequence[JointCalibration]) -> str:
    """The config ``text`` with each ``[[joints]]`` table's calibrated keys replaced (or added after
    its ``name``): direction, zero_deg, min_deg, max_deg, mode, homing_offset."""
    parts = re.split(r"(?m)^(?=\s*\[)", text)
    k = 0
    out = []
    for part in parts:
        if re.match(r"\s*\[\[joints\]\]", part) and k < len(cals):
            c = cals[k]
            k += 1
            vals = {"direction": str(c.direction), "zero_deg": f"{math.degrees(c.zero):.3f}",
                    "min_deg": f"{math.degrees(c.min):.3f}", "max_deg": f"{math.degrees(c.max):.3f}",
                    "mode": '"position"' if c.mode == 3 else '"extended"', "homing_offset": str(c.homing_offset)}
            lines = part.split("\n")
            seen = set()
            for n, line in enumerate(lines):
                m = re.match(r"\s*([A-Za-z_]+)\s*=", line)
                if m and m.group(1) in vals:
                    lines[n] = f"{m.group(1)} = {vals[m.group(1)]}"
                    seen.add(m.group(1))
            at = next((n for n, line in enumerate(lines) if re.match(r"\s*name\s*=", line)), 0)
            extra = [f"{key} = {v}" for key, v in vals.items() if key not in seen]
            lines[at + 1:at + 1] = extra
            part = "\n".join(lines)
        out.append(part)
    if k != len(cals):
        raise ConfigError(f"expected {len(cals)} [[joints]] tables, found {k}")
    return "".join(out)


def rewrite_bus_url(text: str, url: str) -> str:
    """The config ``text`` with its ``[bus]`` table's ``url`` set to ``url`` (the table added if missing).
    For a calibration on ``sim://``: the options there (a mounting, a payload) are the gimbal the file
    was measured on, so the file must bring the same simulated gimbal back."""
    value = json.dumps(url)       # a TOML basic string: the same escapes as JSON for these characters
    parts = re.split(r"(?m)^(?=\s*\[)", text)
    for n, part in enumerate(parts):
        if re.match(r"\s*\[bus\]", part):
            if re.search(r"(?m)^\s*url\s*=.*$", part):
                parts[n] = re.sub(r"(?m)^\s*url\s*=.*$", lambda m: f"url = {value}", part, count=1)
            else:
                head, _, rest = part.partition("\n")
                parts[n] = f"{head}\nurl = {value}\n{rest}"
            return "".join(parts)
    return text.rstrip("\n") + f"\n\n[bus]\nurl = {value}\n"


def check_calibration(bus: Any, config: GimbalConfig) -> None:
    """Refuse (ConfigError) a servo whose Homing Offset is not the one the config was calibrated with."""
    for i, j in enumerate(config.joints):
        if j.homing_offset is None:
            continue
        got = bus.read_register(i, ct.HOMING_OFFSET)
        if got != j.homing_offset:
            raise ConfigError(f"servo {j.id} (joint {j.name}) has Homing Offset {got}, the config was calibrated "
                              f"with {j.homing_offset}: its zero and limits no longer match (servo replaced or "
                              "reset?); run gimbalctl calibrate again; nothing was moved",
                              file=config.source, key=f"joints[{i}].homing_offset")
