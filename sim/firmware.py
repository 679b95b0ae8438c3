"""One Dynamixel X-series servo's firmware, its state held as control-table registers.

The firmware owns the control table (``regs``: address → byte, little-endian)
and does every check the real servo does (access, range, EEPROM lock), so a
protocol layer (the Protocol 2.0 emulator, ``sim://``) can serve it as it is.

Conventions
-----------
* The shaft angle ``q`` (rad, counter-clockwise positive seen from the horn)
  is the servo angle from the centre: Present Position = 2048 + q·4096/2π
  (+ Homing Offset; Drive Mode bit 0 reverses the sign). Multi-turn counts
  are tracked; a reboot (or Clear) brings Present Position back into one turn.
* Times ``t`` are the simulation clock in seconds (the same clock everywhere:
  ``tick``, ``note_instruction``, the sampler a :class:`~gimbalctl_sim.world.World`
  attaches).
* The controller (position modes 3 and 4)::

      e    = Position Trajectory − Present Position              [pulse]
      ė    = Velocity Trajectory − Present Velocity              [pulse/ms]
      Σe  += e every 1 ms                                        [pulse·ms]
      u    = P/128·e + I/65536·Σe + D/16·ė + FF1/4·v_traj + FF2/4·a_traj
      u    = clip(u, ±min(Goal PWM, PWM Limit))                  [885 = 100 %]
      τ    = τ_stall·u/885 − (τ_stall/ω0)·q̇                      [N·m]

  with v_traj in 0.229 rpm units and a_traj in 214.577 rev/min² units. The
  time units of I, D and feedforward are not published; these are the
  documented assumptions (D uses the measured velocity, not a differentiated
  quantised error). :meth:`Firmware.tick` returns the drive torque
  ``τ_stall·u/885``; the back-EMF term ``−b·q̇`` (:attr:`back_emf_damping`) is
  applied by the world as joint damping while torque is on (implicit, exact).
* Overload (Hardware Error bit 5): the output is saturated at its PWM limit
  while the motor load (|duty − q̇/ω0|) is at least ``overload_load`` for
  ``overload_time`` seconds in a row. A stalled or blocked servo trips it; a
  free-running full-speed move does not.
"""
from __future__ import annotations

import math
import struct
from typing import Callable

from gimbalctl.errors import InputError

from .control_table import (BY_NUMBER, EEPROM_END, INDIRECT_ADDRESS_BASE, INDIRECT_COUNT,
                            INDIRECT_DATA_BASE, MODELS, TABLE_SIZE, Item, ModelTable)

__all__ = ["Firmware", "PHYSICS", "SIMULATED_MODES", "ERR_OK", "ERR_RESULT_FAIL",
           "ERR_INSTRUCTION", "ERR_DATA_RANGE", "ERR_DATA_LENGTH", "ERR_ACCESS",
           "HWERR_INPUT_VOLTAGE", "HWERR_OVERHEATING", "HWERR_ENCODER", "HWERR_SHOCK",
           "HWERR_OVERLOAD", "PULSES_PER_RAD", "VELOCITY_UNIT", "ACCEL_UNIT"]

# Protocol 2.0 status error numbers
ERR_OK = 0
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_ACCESS = 7

# Hardware Error Status bits (address 70)
HWERR_INPUT_VOLTAGE = 0x01
HWERR_OVERHEATING = 0x04
HWERR_ENCODER = 0x08
HWERR_SHOCK = 0x10
HWERR_OVERLOAD = 0x20

SIMULATED_MODES = (3, 4)
MODE_NAMES = {0: "current", 1: "velocity", 3: "position", 4: "extended position",
              5: "current-based position", 16: "PWM"}

PULSES_PER_RAD = 4096 / (2 * math.pi)
RAD_PER_PULSE = 2 * math.pi / 4096
VELOCITY_UNIT = 0.229 * 2 * math.pi / 60           # rad/s per 0.229 rpm
ACCEL_UNIT = 214.577 * 2 * math.pi / 3600          # rad/s² per 214.577 rev/min²
VEL_UNIT_PULSES = 0.229 / 60 * 4096                # pulse/s per velocity unit
ACC_UNIT_PULSES = 214.577 / 3600 * 4096            # pulse/s² per acceleration unit
CURRENT_UNIT = 0.00269                             # A per Present Current unit
MULTITURN_MAX = 1_048_575
INF = math.inf

#: Physics parameters per model (SI): stall torque N·m, no-load speed rad/s, stall current A,
#: input voltage in 0.1 V. Override any of them with Firmware(..., **physics).
PHYSICS: dict[str, dict[str, float]] = {
    "XM430-W350": dict(stall_torque=4.1, no_load_speed=46 * 2 * math.pi / 60, stall_current=2.3,
                       voltage=120),
    "XL430-W250": dict(stall_torque=1.4, no_load_speed=57 * 2 * math.pi / 60, stall_current=1.3,
                       voltage=111),
    "XM540-W270": dict(stall_torque=10.6, no_load_speed=30 * 2 * math.pi / 60, stall_current=4.4,
                       voltage=120),
}
_COMMON_PHYSICS: dict[str, float] = dict(
    p_divisor=128.0,          # Position P Gain divisor (BAM found 256 on one XL330)
    overload_time=1.0,        # s of saturated, loaded output before the overload latch
    overload_load=0.5,        # load fraction (|duty − q̇/ω0|) counted as overloaded
    in_position_pulses=10,    # Moving Status bit 0 threshold, pulses
    following_error_pulses=128,  # Moving Status bit 3 threshold, pulses
    temperature=30,           # °C reported
)

_GAIN_ADDRS = (76, 78, 80, 82, 84, 88, 90)
_LIVE_LO, _LIVE_HI = 120, 147       # registers computed from the physics on read
_GOAL_ADDRS = (100, 102, 104, 116)
_FREE_LAW = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_PACK_II = struct.Struct("<ii").pack_into
_PACK_I = struct.Struct("<i").pack_into
_PACK_H = struct.Struct("<H").pack_into
_RELOAD_ADDRS = frozenset((10, 11, 20, 36, 44, 48, 52, 64, 80, 82, 84, 88, 90, 98, 100, 108, 112))


def _sign(x: float) -> float:
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


class Firmware:
    """One X-series servo: control-table memory, profile generator, PID → PWM, errors.

    ``model`` names a table in :data:`gimbalctl_sim.control_table.MODELS`;
    ``physics`` overrides :data:`PHYSICS` / the common parameters (see the
    module docstring). The servo starts powered on, torque off, at shaft angle 0.
    """

    def __init__(self, model: str, servo_id: int, *, firmware_version: int = 52,
                 **physics: float):
        if model not in MODELS:
            raise InputError(f"unknown servo model {model!r}; simulated models: {', '.join(MODELS)}")
        if not (isinstance(servo_id, int) and 0 <= servo_id <= 252):
            raise InputError(f"servo id must be an integer 0..252, got {servo_id!r}")
        if not 0 <= int(firmware_version) <= 255:
            raise InputError(f"firmware_version must be 0..255, got {firmware_version!r}")
        params = {**PHYSICS[model], **_COMMON_PHYSICS}
        unknown = sorted(set(physics) - set(params))
        if unknown:
            raise InputError(f"unknown firmware physics parameter(s) {', '.join(unknown)}; "
                             f"allowed: {', '.join(sorted(params))}")
        for k, v in physics.items():
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise InputError(f"firmware physics parameter {k}={v!r}: expected a number") from None
            if not math.isfinite(fv) or fv < 0 or (fv == 0 and k in ("stall_torque", "no_load_speed",
                                                                        "p_divisor")):
                raise InputError(f"firmware physics parameter {k}={v!r}: expected a positive number")
            params[k] = fv
        self.table: ModelTable = MODELS[model]
        self.model = model
        self.physics = params
        self.firmware_version = int(firmware_version)
        self.stall_torque = params["stall_torque"]
        self.no_load_speed = params["no_load_speed"]
        self.stall_current = params["stall_current"]
        self.regs = bytearray(TABLE_SIZE)
        self._has_current = self.table.has("Present Current")
        self._goal_item = self.table.item_at(116)
        self._gaps = [0]                         # prefix count of addresses holding no item
        for o in self.table.owner:
            self._gaps.append(self._gaps[-1] + (o < 0))
        #: human-readable reason of the last non-zero error number (for logs and exceptions)
        self.last_error_message = ""
        # physics/time state
        self._t = 0.0
        self._q = 0.0
        self._qdot = 0.0
        self._sampler: Callable[[], tuple[float, float, float]] | None = None
        self._clock: Callable[[], float] | None = None
        self._turn_base = 0           # pulses subtracted from the absolute shaft count (multi-turn reset)
        self._last_instruction = 0.0
        self._sat_time = 0.0
        self._integ = 0.0
        self._u = 0.0
        self.version = 0              # bumped on every state change the world's fast path must see
        self.config_version = 0       # bumped when torque, gains, limits or modes may have changed
        self._chunk_cache: tuple | None = None
        self._overload_load = params["overload_load"]
        for it in self.table.items.values():
            if it.default is not None:
                self._set(it, it.default)
        self._set(self.table.item_at(6), self.firmware_version)  # type: ignore[arg-type]
        self._set(self.table.item_at(7), servo_id)  # type: ignore[arg-type]
        self._set(self.table.item_at(144), int(params["voltage"]))  # type: ignore[arg-type]
        self._set(self.table.item_at(146), int(params["temperature"]))  # type: ignore[arg-type]
        self._power_on(0.0)

    # ------------------------------------------------------------------ raw register helpers
    def _get(self, address: int, size: int, signed: bool = False) -> int:
        return int.from_bytes(self.regs[address:address + size], "little", signed=signed)

    def _set(self, item: Item, value: int) -> None:
        self.regs[item.address:item.address + item.size] = item.encode(int(value))

    def _setv(self, address: int, size: int, value: int) -> None:
        self.regs[address:address + size] = (int(value) & ((1 << (8 * size)) - 1)).to_bytes(size, "little")

    def reg(self, name: str) -> int:
        """Value of the item called ``name`` (refreshed from the physics if it is live)."""
        it = self.table.item(name)
        if _LIVE_LO <= it.address <= _LIVE_HI:
            self._refresh()
        return it.decode(bytes(self.regs[it.address:it.address + it.size]))

    @property
    def id(self) -> int:
        """Current ID register (address 7): the emulator addresses the servo by it."""
        return self.regs[7]

    @property
    def hardware_error(self) -> int:
        """Hardware Error Status (address 70) bits."""
        return self.regs[70]

    @property
    def alert(self) -> bool:
        """True while a hardware error is latched: the Alert bit (0x80) of every status packet."""
        return self.regs[70] != 0

    @property
    def torque_enabled(self) -> bool:
        return self.regs[64] == 1

    @property
    def operating_mode(self) -> int:
        return self.regs[11]

    @property
    def back_emf_damping(self) -> float:
        """b = τ_stall/ω0 (N·m·s/rad): the motor's back-EMF line, applied while torque is on."""
        return self.stall_torque / self.no_load_speed

    # ------------------------------------------------------------------ cached derived values
    def _reload(self) -> None:
        """Recompute the cached controller values from the registers."""
        r = self.regs
        self._rev = -1.0 if r[10] & 1 else 1.0
        self._time_based = bool(r[10] & 4) and self.firmware_version >= 42
        self._kpp = self._get(84, 2) / self.physics["p_divisor"]
        self._kpi = self._get(82, 2) / 65536.0
        self._kpd = self._get(80, 2) / 16.0
        self._kff1 = self._get(90, 2) / 4.0
        self._kff2 = self._get(88, 2) / 4.0
        self._homing = self._get(20, 4, True)
        self._ulim = float(min(abs(self._get(100, 2, True)), self._get(36, 2)))
        self._torque = r[64] == 1
        c = self.stall_torque / 885.0
        self._law_kp = c * self._kpp * PULSES_PER_RAD
        self._law_kd = c * self._kpd * 0.001 * PULSES_PER_RAD
        self._law_F = c * self._ulim
        self._pv = self._get(112, 4)
        self._pa = self._get(108, 4)
        self._vl = self._get(44, 4)
        self._mode = r[11]
        self._pos_lo = self._get(52, 4)
        self._pos_hi = self._get(48, 4)
        self.config_version += 1
        wd = self._get(98, 1, True)
        self._wd_tripped = wd < 0
        self._wd_period = wd * 0.020 if wd > 0 else 0.0
        self.version += 1

    # ------------------------------------------------------------------ time and state
    def attach(self, sampler: Callable[[], tuple[float, float, float]] | None,
               clock: Callable[[], float] | None = None) -> None:
        """Let the world tell the firmware ``(t, q, q̇)`` now (used by reads and writes between ticks);
        ``clock`` (optional) returns just ``t``."""
        self._sampler = sampler
        self._clock = clock

    def _now(self) -> float:
        if self._sampler is not None:
            t, q, qd = self._sampler()
            self._t, self._q, self._qdot = t, q, qd
        return self._t

    def _present_f(self, q: float) -> float:
        """Present Position (float pulses, before rounding) at shaft angle ``q``."""
        return 2048.0 + self._rev * q * PULSES_PER_RAD - self._turn_base + self._homing

    def _present(self, q: float) -> int:
        return int(math.floor(self._present_f(q) + 0.5))

    def shaft_angle(self, pulses: float) -> float:
        """Shaft angle (rad) at which Present Position reads ``pulses``."""
        return self._rev * (pulses - 2048.0 + self._turn_base - self._homing) * RAD_PER_PULSE

    # ------------------------------------------------------------------ profile generator
    def _hold(self, t: float, p: float) -> None:
        """No motion: trajectory at ``p`` pulses, velocity 0."""
        self._plan_t0 = t
        self._plan_end = t
        self._segs: list[tuple[float, float, float, float]] = []   # (t_start, p_start, v_start, a)
        self._goal = p
        self._ptype = 0
        self.version += 1

    def _traj(self, t: float) -> tuple[float, float, float]:
        """(position pulses, velocity pulse/s, acceleration pulse/s²) of the profile at ``t``."""
        if t >= self._plan_end or not self._segs:
            return self._goal, 0.0, 0.0
        segs = self._segs
        k = len(segs) - 1
        while k > 0 and segs[k][0] > t:
            k -= 1
        ts, ps, vs, a = segs[k]
        dt = t - ts
        if dt < 0:
            dt = 0.0
        return ps + vs * dt + 0.5 * a * dt * dt, vs + a * dt, a

    def _plan(self, t: float, goal: float) -> None:
        """Plan a profile from the current trajectory state (position, velocity) to ``goal``."""
        pv = self._pv
        if pv == 0:                               # no profile: a step (both profile modes)
            self._hold(t, goal)
            return
        p0, v0, _ = self._traj(t)
        d = goal - p0
        pa = self._pa
        segs: list[tuple[float, float]] = []      # (duration s, acceleration pulse/s²) from v0
        vjump: float | None = None                # rectangular profile: velocity jumps to this
        if self._time_based:
            if pv == 0:
                self._hold(t, goal)
                return
            T = pv / 1000.0
            ta = min(pa, pv // 2) / 1000.0
            if ta <= 0:
                vjump = d / T
                segs = [(T, 0.0)]
                self._ptype = 0x10
            else:
                vp = (d - v0 * ta / 2) / (T - ta)
                segs = [(ta, (vp - v0) / ta), (T - 2 * ta, 0.0), (ta, -vp / ta)]
                self._ptype = 0x20 if 2 * ta >= T - 1e-12 else 0x30
        else:
            if pv == 0:
                self._hold(t, goal)
                return
            vl = self._vl
            vm = (min(pv, vl) if vl > 0 else pv) * VEL_UNIT_PULSES
            if pa == 0:
                vjump = _sign(d) * vm
                segs = [(abs(d) / vm, 0.0)] if d else []
                self._ptype = 0x10
            else:
                am = pa * ACC_UNIT_PULSES
                segs, reached = _trapezoid(d, v0, vm, am)
                self._ptype = 0x30 if reached else 0x20
        t0 = t
        p, v = p0, (vjump if vjump is not None else v0)
        out = []
        for dur, a in segs:
            if dur <= 0:
                continue
            out.append((t0, p, v, a))
            p += v * dur + 0.5 * a * dur * dur
            v += a * dur
            t0 += dur
        self._segs = out
        self._plan_t0 = t
        self._plan_end = t0
        self._goal = goal
        if not out:
            self._ptype = 0
        self.version += 1

    # ------------------------------------------------------------------ controller
    def _pwm(self, t: float, q: float, qdot: float) -> tuple[float, float, bool]:
        """(clipped PWM u, error e pulses, saturated) of the controller at state (t, q, q̇)."""
        p, v, a = self._traj(t)
        e = p - self._present(q)
        ed = (v - self._rev * qdot * PULSES_PER_RAD) * 0.001
        u = (self._kpp * e + self._kpi * self._integ + self._kpd * ed
             + self._kff1 * v / VEL_UNIT_PULSES + self._kff2 * a / ACC_UNIT_PULSES)
        lim = self._ulim
        if u >= lim:
            return lim, e, True
        if u <= -lim:
            return -lim, e, True
        return u, e, False

    def _overload_check(self, dt: float, u: float, sat: bool, qdot: float) -> None:
        load = abs(u / 885.0 - self._rev * qdot / self.no_load_speed)
        if sat and load >= self._overload_load:
            if self._sat_time == 0.0:
                self.version += 1
            self._sat_time += dt
            if self._sat_time >= self.physics["overload_time"] - 1e-9:
                self.latch_error(HWERR_OVERLOAD)
        elif self._sat_time:
            self._sat_time = 0.0
            self.version += 1

    def tick(self, t: float, dt: float, q: float, qdot: float) -> float:
        """One firmware control step at time ``t`` (s) with the shaft at ``q`` (rad), ``q̇`` (rad/s).

        Returns the drive torque τ_stall·u/885 (N·m, shaft direction); the
        back-EMF −b·q̇ is the world's joint damping while torque is on.
        """
        self._t, self._q, self._qdot = t, q, qdot
        if self._wd_period and self._torque and t - self._last_instruction >= self._wd_period - 1e-9:
            self._watchdog_trip(t)
        if not self._torque:
            self._u = 0.0
            return 0.0
        u, e, sat = self._pwm(t, q, qdot)
        if self._kpi:
            self._integ += e * dt * 1000.0
        self._u = u
        self._overload_check(dt, u, sat, qdot)
        if not self._torque:     # the overload latch just switched it off
            self._u = 0.0
            return 0.0
        return self._rev * self.stall_torque * u / 885.0

    # ------------------------------------------------------------------ fast path (used by World)
    def python_only(self) -> bool:
        """True when the controller needs per-step Python (an I term)."""
        return self._torque and self._kpi != 0.0

    def horizon(self, t: float, dt: float) -> float:
        """Latest time ≥ t + dt until which :meth:`law` stays exact to 0.25 pulse (and ~0.5 % PWM)."""
        if not self._torque or (not self._wd_period and not self._segs and not self._sat_time):
            return INF
        h = INF
        if self._torque:
            if self._wd_period:
                h = self._last_instruction + self._wd_period
            if self._sat_time > 0.0:
                return t + dt
            if self._segs and t < self._plan_end:
                segs = self._segs
                k = len(segs) - 1
                while k > 0 and segs[k][0] > t:
                    k -= 1
                end = segs[k + 1][0] if k + 1 < len(segs) else self._plan_end
                a = abs(segs[k][3])
                if a > 0:
                    lim = math.sqrt(2.0 / a)              # a·L²/8 ≤ 0.25 pulse
                    kv = self._kpd * 0.001 + self._kff1 / VEL_UNIT_PULSES
                    if kv > 0:
                        lim = min(lim, 8.8 / (kv * a))    # velocity-term PWM error ≤ 4.4 (0.5 %)
                    end = min(end, t + lim)
                h = min(h, end)
        return max(h, t + dt)

    def law(self, t0: float, t1: float) -> tuple[float, float, float, float, float, float]:
        """The controller as a P-D law over [t0, t1] in shaft space.

        Returns ``(kp N·m/rad, kd N·m·s/rad, bias N·m, F N·m, q*(t0) rad, q̇* rad/s)`` with
        τ = clip(kp·(q* + q̇*·(t−t0) − q) + kd·(q̇* − q̇) + bias, ±F); q̇* is the chord rate of the
        profile over the interval. Zero gains with torque off.
        """
        if not self._torque:
            return _FREE_LAW
        r = self._rev
        if not self._segs or t0 >= self._plan_end:          # holding: the common case
            qs = r * (self._goal - 2048.0 + self._turn_base - self._homing) * RAD_PER_PULSE
            return self._law_kp, self._law_kd, 0.0, self._law_F, qs, 0.0
        c = self.stall_torque / 885.0
        p0, _, a = self._traj(t0)
        if t1 > t0:
            p1 = self._traj(t1)[0]
            vp = (p1 - p0) / (t1 - t0)
        else:
            vp = 0.0
        qs = self.shaft_angle(p0)
        qds = r * vp * RAD_PER_PULSE
        bias = c * r * (self._kff1 * vp / VEL_UNIT_PULSES + self._kff2 * a / ACC_UNIT_PULSES)
        return self._law_kp, self._law_kd, bias, self._law_F, qs, qds

    def chunk_law(self, t0: float, dt: float) -> tuple[tuple[float, float, float, float, float, float], float]:
        """(:meth:`law` from ``t0`` up to its :meth:`horizon`, the horizon). The same tuple object is
        returned while nothing changes (no profile running, no write), so the world can skip updates."""
        c = self._chunk_cache
        if c is not None and c[0] == self.version and t0 < c[1]:
            return c[2], c[1]
        if self._torque and not self._segs and not self._wd_period and not self._sat_time:
            # holding a step goal, nothing timed: the common case, inlined (same as law())
            qs = self._rev * (self._goal - 2048.0 + self._turn_base - self._homing) * RAD_PER_PULSE
            law = (self._law_kp, self._law_kd, 0.0, self._law_F, qs, 0.0)
            self._chunk_cache = (self.version, INF, law)
            return law, INF
        h = self.horizon(t0, dt)
        law = self.law(t0, h if h < INF else t0)
        if law[5] == 0.0 and self._sat_time == 0.0 and not (self._segs and t0 < self._plan_end):
            self._chunk_cache = (self.version, h, law)
        else:
            self._chunk_cache = None
        return law, h

    @property
    def overloading(self) -> bool:
        """True while the overload timer runs (output saturated under load)."""
        return self._sat_time > 0.0

    def after_chunk(self, t: float, dt: float, q: float, qdot: float,
                    law: tuple[float, float, float, float, float, float], t0: float) -> None:
        """Book-keeping after the world stepped ``dt`` s in C under :meth:`law` (ends at ``t``)."""
        self._t, self._q, self._qdot = t, q, qdot
        if self._torque:
            kp, kd, bias, F, qs, qds = law
            f = kp * (qs + qds * (t - t0) - q) + kd * (qds - qdot) + bias
            sat = abs(f) >= F
            f = max(-F, min(F, f))
            u = self._rev * f / (self.stall_torque / 885.0)
            self._u = u
            self._overload_check(dt, u, sat, qdot)
        if self._wd_period and self._torque and t - self._last_instruction >= self._wd_period - 1e-9:
            self._watchdog_trip(t)

    # ------------------------------------------------------------------ errors, watchdog
    def latch_error(self, bits: int) -> None:
        """Latch Hardware Error Status bits (e.g. an injected fault); Shutdown bits switch torque off."""
        bits &= 0xFF
        if not bits:
            return
        self.regs[70] |= bits
        if bits & self.regs[63] and self.regs[64]:
            self.regs[64] = 0
            self._torque_off()
        self._reload()

    def _torque_off(self) -> None:
        self._integ = 0.0
        self._sat_time = 0.0
        self._u = 0.0

    def _watchdog_trip(self, t: float) -> None:
        self._setv(98, 1, -1)
        self._hold(t, float(self._present(self._q)))
        self._reload()

    def note_instruction(self, now: float) -> None:
        """Any instruction packet addressed to this servo at time ``now`` (s) feeds the bus watchdog."""
        if self._wd_period and self._torque and now - self._last_instruction >= self._wd_period - 1e-9:
            self._watchdog_trip(now)     # it expired before this packet arrived
        self._last_instruction = now

    # ------------------------------------------------------------------ live registers
    def _refresh(self, lo: int = _LIVE_LO, hi: int = _LIVE_HI) -> None:
        """Write the physics-derived registers overlapping addresses lo..hi (within 120..147) for now."""
        t = self._now()
        q, qdot = self._q, self._qdot
        r = self.regs
        pres = self._present(q)
        vel = int(round(self._rev * qdot / VELOCITY_UNIT))
        _PACK_II(r, 128, vel, pres)
        if lo >= 128 and hi <= 135:
            return
        _PACK_H(r, 120, int(t * 1000.0 + 1e-6) % 32768)
        p, v, _ = self._traj(t)
        if self._torque:
            u, _, _ = self._pwm(t, q, qdot)
        else:
            u = 0.0
        duty = u / 885.0
        load = (duty - self._rev * qdot / self.no_load_speed) if self._torque else 0.0
        self._setv(124, 2, int(round(u)))
        if self._has_current:
            self._setv(126, 2, int(round(load * self.stall_current / CURRENT_UNIT)))
        else:
            self._setv(126, 2, int(round(load * 1000)))
        self._setv(136, 4, int(round(v / VEL_UNIT_PULSES)))
        self._setv(140, 4, int(round(p)))
        ongoing = bool(self._segs) and t < self._plan_end
        moving = ongoing or abs(vel) > self._get(24, 4)
        r[122] = 1 if moving else 0
        status = self._ptype if ongoing else 0
        if ongoing:
            status |= 0x02
        if self._torque and abs(p - pres) > self.physics["following_error_pulses"]:
            status |= 0x08
        if not ongoing and abs(self._get(116, 4, True) - pres) <= self.physics["in_position_pulses"]:
            status |= 0x01
        r[123] = status

    # ------------------------------------------------------------------ register access
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """Read ``length`` bytes at ``address``: (error number, data).

        Access Error (7) when the range leaves the table or touches no item;
        gaps between items read as 0. Indirect Data reads through its address.
        """
        if length <= 0 or address < 0 or address + length > TABLE_SIZE:
            self.last_error_message = f"read of {length} byte(s) at address {address} is outside the control table"
            return ERR_ACCESS, b""
        end = address + length
        if address == 128 and length == 8:      # the hot path: Present Velocity + Present Position
            self._refresh(128, 135)
            return ERR_OK, bytes(self.regs[128:136])
        gaps = self._gaps[end] - self._gaps[address]
        if gaps == length:
            self.last_error_message = f"no control-table item at addresses {address}..{end - 1}"
            return ERR_ACCESS, b""
        if address <= _LIVE_HI and end > _LIVE_LO:
            self._refresh(address, end - 1)
        if end <= INDIRECT_DATA_BASE and not gaps:
            return ERR_OK, bytes(self.regs[address:end])
        data = bytearray(self.regs[address:end])
        for a in range(max(address, INDIRECT_DATA_BASE), min(end, INDIRECT_DATA_BASE + INDIRECT_COUNT)):
            n = a - INDIRECT_DATA_BASE
            target = self._get(INDIRECT_ADDRESS_BASE + 2 * n, 2)
            if _LIVE_LO <= target <= _LIVE_HI:
                self._refresh()
            data[a - address] = self.regs[target] if 0 <= target < TABLE_SIZE else 0
        owner = self.table.owner
        for i in range(length):
            if owner[address + i] < 0:
                data[i] = 0
        return ERR_OK, bytes(data)

    def write(self, address: int, data: bytes) -> int:
        """Write ``data`` at ``address``: error number (0 ok, 4 Data Range, 5 Data Length, 7 Access).

        Checks every item first (whole items only, writable, EEPROM unlocked
        — Torque Enable 0 —, in range), then applies all of them in address
        order with their side effects; a refused write changes nothing.
        """
        n = len(data)
        if n == 0 or address < 0 or address + n > TABLE_SIZE:
            self.last_error_message = f"write of {n} byte(s) at address {address} is outside the control table"
            return ERR_ACCESS
        pairs: list[tuple[Item, int]] = []
        items = self.table.items
        owner = self.table.owner
        a = address
        end = address + n
        indirect: dict[int, int] = {}
        while a < end:
            o = owner[a]
            if o < 0:
                self.last_error_message = f"no control-table item at address {a}"
                return ERR_ACCESS
            it = items[o]
            if o != a or a + it.size > end:
                self.last_error_message = (f"write covers part of {it.name!r} (address {it.address}, "
                                           f"{it.size} bytes); write whole items")
                return ERR_DATA_LENGTH
            if INDIRECT_DATA_BASE <= a < INDIRECT_DATA_BASE + INDIRECT_COUNT:
                tgt = self._get(INDIRECT_ADDRESS_BASE + 2 * (a - INDIRECT_DATA_BASE), 2)
                indirect[tgt] = data[a - address]
            else:
                pairs.append((it, it.decode(bytes(data[a - address:a - address + it.size]))))
            a += it.size
        if indirect:
            err = self._resolve_indirect(indirect, pairs)
            if err:
                return err
        return self._write_items(pairs)

    def _resolve_indirect(self, indirect: dict[int, int], pairs: list[tuple[Item, int]]) -> int:
        done: set[int] = set()
        for tgt in sorted(indirect):
            it = self.table.item_covering(tgt)
            if it is None:
                self.last_error_message = f"indirect data maps to address {tgt}, which holds no item"
                return ERR_ACCESS
            if it.address in done:
                continue
            raw = bytearray(self.regs[it.address:it.address + it.size])
            for b in range(it.size):
                if it.address + b not in indirect:
                    self.last_error_message = (f"indirect write covers part of {it.name!r}; map all "
                                               f"{it.size} bytes")
                    return ERR_DATA_LENGTH
                raw[b] = indirect[it.address + b]
            pairs.append((it, it.decode(bytes(raw))))
            done.add(it.address)
        return ERR_OK

    def _check(self, it: Item, v: int) -> int:
        if not it.writable:
            self.last_error_message = f"{it.name!r} (address {it.address}) is read-only"
            return ERR_ACCESS
        if it.eeprom and self.regs[64]:
            self.last_error_message = (f"{it.name!r} (address {it.address}) is EEPROM, locked while "
                                       "Torque Enable is 1")
            return ERR_ACCESS
        lo, hi = it.lo, it.hi
        a = it.address
        if a == 116:
            if self._wd_tripped:
                self.last_error_message = ("'Goal Position' refused: the Bus Watchdog expired; write 0 to "
                                           "Bus Watchdog (98) to accept goals again")
                return ERR_DATA_RANGE
            if self._mode == 3:
                lo, hi = self._pos_lo, self._pos_hi
            else:
                lo, hi = -MULTITURN_MAX, MULTITURN_MAX
            if v < lo or v > hi:
                self.last_error_message = f"'Goal Position' = {v} is outside {lo}..{hi}"
                return ERR_DATA_RANGE
            return ERR_OK
        elif a == 100:
            lim = self._get(36, 2)
            lo, hi = -lim, lim
        elif a == 102 and self.table.has("Current Limit"):
            lim = self._get(38, 2)
            lo, hi = -lim, lim
        elif a == 104:
            lim = self._get(44, 4)
            lo, hi = -lim, lim
        elif a == 11:
            if v not in self.table.modes:
                self.last_error_message = (f"operating mode {v} does not exist on the {self.model} "
                                           f"(modes {', '.join(map(str, self.table.modes))})")
                return ERR_DATA_RANGE
            if v not in SIMULATED_MODES:
                self.last_error_message = (f"operating mode {v} ({MODE_NAMES.get(v, '?')}) is not simulated; "
                                           "the simulated firmware runs modes 3 (position) and 4 "
                                           "(extended position)")
                return ERR_DATA_RANGE
        elif a == 12 and 252 < v < 255:
            self.last_error_message = f"Secondary ID must be 0..252 or 255 (off), got {v}"
            return ERR_DATA_RANGE
        elif a == 10:
            allowed = 0b1111 if self.model.startswith("XM540") else 0b1101
            if v & ~allowed:
                self.last_error_message = f"Drive Mode 0x{v:02X} sets bits the {self.model} does not have"
                return ERR_DATA_RANGE
        elif a == 98:
            if self._get(98, 1, True) < 0 and v != 0:
                self.last_error_message = "Bus Watchdog has expired (-1): write 0 to clear it first"
                return ERR_DATA_RANGE
        if a in _GOAL_ADDRS and self._get(98, 1, True) < 0:
            self.last_error_message = (f"{it.name!r} refused: the Bus Watchdog expired; write 0 to "
                                       "Bus Watchdog (98) to accept goals again")
            return ERR_DATA_RANGE
        if a == 64 and v == 1 and self.regs[70] & self.regs[63]:
            self.last_error_message = (f"torque cannot be enabled: Hardware Error Status 0x{self.regs[70]:02X} "
                                       "is latched (Shutdown); only a reboot clears it")
            return ERR_RESULT_FAIL
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            self.last_error_message = f"{it.name!r} = {v} is outside {lo}..{hi}"
            return ERR_DATA_RANGE
        return ERR_OK

    def _write_items(self, pairs: list[tuple[Item, int]]) -> int:
        for it, v in pairs:
            err = self._check(it, v)
            if err:
                return err
        now = self._now()
        reload = False
        for it, v in pairs:
            self._apply(it, v, now)
            reload = reload or it.address in _RELOAD_ADDRS
        if reload:
            self._reload()
        return ERR_OK

    def write_value(self, address: int, value: int) -> int:
        """Write one whole item starting at ``address`` as an integer: same checks and effects as
        :meth:`write` (the value wraps to the item's size, as the bytes on the wire would)."""
        if address == 116:                      # the hot path: Goal Position
            v = int(value) & 0xFFFFFFFF
            if v >= 0x80000000:
                v -= 0x100000000
            if self._wd_tripped or not (
                    (self._pos_lo <= v <= self._pos_hi) if self._mode == 3 else (-MULTITURN_MAX <= v <= MULTITURN_MAX)):
                err = self._check(self._goal_item, v)     # the general path says why
                if err:
                    return err
            now = self._clock() if self._clock is not None else self._now()
            _PACK_I(self.regs, 116, v)
            if self._torque and self._pv == 0:    # no profile: a step to the goal (= _hold)
                self._plan_t0 = self._plan_end = now
                self._segs = []
                self._goal = float(v)
                self._ptype = 0
                self.version += 1
            else:
                self._goal_written(v, now)
            return ERR_OK
        it = self.table.items.get(address)
        if it is None or INDIRECT_DATA_BASE <= address < INDIRECT_DATA_BASE + INDIRECT_COUNT:
            size = it.size if it is not None else 1
            return self.write(address, (int(value) & ((1 << (8 * size)) - 1)).to_bytes(size, "little"))
        return self._write_items([(it, it.decode(it.encode(int(value))))])

    def _apply(self, it: Item, v: int, now: float) -> None:
        a = it.address
        old = it.decode(bytes(self.regs[a:a + it.size]))
        self._set(it, v)
        if a == 64:
            if v and not old:
                self._reload()
                self._torque_on(now)
            elif not v and old:
                self._torque_off()
                self._hold(now, float(self._present(self._q)))
        elif a == 116:
            self._goal_written(v, now)
        elif a == 11 and v != old:
            for ga in _GAIN_ADDRS:
                gi = self.table.item_at(ga)
                self._set(gi, gi.default)  # type: ignore[arg-type]
            self._setv(108, 4, 0)
            self._setv(112, 4, 0)
        elif a == 98:
            self._last_instruction = now
        elif a in (20, 10):
            # homing offset / direction change the present-position scale: hold where the shaft is
            self._reload()
            self._hold(now, float(self._present(self._q)))

    def _goal_written(self, v: int, now: float) -> None:
        """Goal Position became ``v``: re-plan (torque on), or torque on by goal update (Drive Mode bit 3)."""
        if not self._torque and self.regs[10] & 8 and self.firmware_version >= 45 \
                and not (self.regs[70] & self.regs[63]):
            self._now()
            self.regs[64] = 1
            self._reload()
            self._hold(now, float(self._present(self._q)))
            self._integ = 0.0
        if self._torque:
            self._plan(now, float(v))

    def _torque_on(self, now: float) -> None:
        """Torque on: the profile starts at the present position, at rest, towards Goal Position.

        (Goal Position is set to Present Position at power-on and reboot, so a servo switched on
        without a goal write holds where it is.)
        """
        pres = self._present(self._q)
        self._integ = 0.0
        self._sat_time = 0.0
        self._hold(now, float(pres))
        self._plan(now, float(self._get(116, 4, True)))
        self._last_instruction = now

    # ------------------------------------------------------------------ instructions
    def _power_on(self, now: float) -> None:
        self._turn_base = 0
        self._reload()
        raw = self._present(self._q)
        # the absolute encoder knows one turn only: Present Position comes back within 0..4095
        self._turn_base = ((raw - self._homing) // 4096) * 4096
        self._reload()
        pres = self._present(self._q)
        self._setv(116, 4, pres)
        self._integ = 0.0
        self._sat_time = 0.0
        self._u = 0.0
        self._hold(now, float(pres))
        if self.regs[60] & 1:        # Startup Configuration: torque on at startup
            self.regs[64] = 1
            self._reload()
            self._torque_on(now)
        self._last_instruction = now

    def reboot(self) -> None:
        """Reboot: RAM back to defaults, Hardware Error Status cleared, torque off, one-turn position."""
        now = self._now()
        for it in self.table.items.values():
            if not it.eeprom and it.default is not None and it.access == "RW":
                self._set(it, it.default)
        self.regs[70] = 0
        self.regs[64] = 0
        self._setv(100, 2, self._get(36, 2))        # Goal PWM = PWM Limit
        if self.table.has("Goal Current"):
            self._setv(102, 2, self._get(38, 2))
        self._power_on(now)

    def factory_reset(self, level: int) -> None:
        """Factory Reset: 0xFF everything, 0x01 all but ID, 0x02 all but ID and Baud Rate; then reboot."""
        if level not in (0xFF, 0x01, 0x02):
            raise InputError(f"factory reset level must be 0xFF, 0x01 or 0x02, got {level!r}")
        keep_id, keep_baud = self.regs[7], self.regs[8]
        for it in self.table.items.values():
            if it.eeprom and it.access == "RW" and it.default is not None:
                self._set(it, it.default)
        if level in (0x01, 0x02):
            self.regs[7] = keep_id
        if level == 0x02:
            self.regs[8] = keep_baud
        self.regs[64] = 0
        self.reboot()

    def clear_multiturn(self) -> int:
        """Clear instruction: bring Present Position back into one turn. Result Fail (1) while moving."""
        if self.firmware_version < 42:
            self.last_error_message = "Clear needs firmware 42 or newer"
            return ERR_INSTRUCTION
        now = self._now()
        moving = (self._segs and now < self._plan_end) or \
            abs(self._qdot / VELOCITY_UNIT) > self._get(24, 4)
        if moving:
            self.last_error_message = "Clear refused while the servo is moving"
            return ERR_RESULT_FAIL
        pres = self._present(self._q)
        shift = ((pres - self._homing) // 4096) * 4096
        if shift:
            self._turn_base += shift
            self._setv(116, 4, self._get(116, 4, True) - shift)
            self._goal -= shift
            self._segs = [(ts, ps - shift, vs, a) for ts, ps, vs, a in self._segs]
            self.version += 1
        return ERR_OK


def _trapezoid(d: float, v0: float, vm: float, am: float) -> tuple[list[tuple[float, float]], bool]:
    """Velocity-based profile from velocity ``v0`` covering ``d`` pulses and stopping.

    Returns ([(duration s, acceleration)], reached cruise velocity). Brakes first when moving
    away from the goal or when it cannot stop in time (overshoot, then comes back).
    """
    segs: list[tuple[float, float]] = []
    reached = False
    for _ in range(3):
        s = _sign(d) if d != 0 else -_sign(v0)
        if s == 0:
            return segs, reached
        D, V = s * d, s * v0                     # frame where the goal is ahead
        if V < 0:                                # moving away: brake to 0 first
            tb = -V / am
            segs.append((tb, s * am))
            d -= s * (-V * V / (2 * am))         # displacement (negative in frame) shifts remaining
            v0 = 0.0
            continue
        ds = V * V / (2 * am)
        if ds > D + 1e-9:                        # cannot stop before the goal: brake, come back
            tb = V / am
            segs.append((tb, -s * am))
            d -= s * ds
            v0 = 0.0
            continue
        vp = math.sqrt(am * D + V * V / 2)
        if vp >= vm:
            vp = vm
            reached = True
        a1 = am if vp >= V else -am
        t1 = abs(vp - V) / am
        d1 = (vp * vp - V * V) / (2 * a1) if t1 > 0 else 0.0
        t3 = vp / am
        d3 = vp * vp / (2 * am)
        d2 = max(D - d1 - d3, 0.0)
        t2 = d2 / vp if vp > 0 else 0.0
        segs += [(t1, s * a1), (t2, 0.0), (t3, -s * am)]
        return segs, reached
    return segs, reached  # pragma: no cover - at most two braking phases are ever needed


# a lookup helper for protocol layers
def table_for_model_number(number: int) -> ModelTable | None:
    """The control table of a model number (e.g. 1020), or None."""
    return BY_NUMBER.get(number)
