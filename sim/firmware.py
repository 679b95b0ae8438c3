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

from gimbalctl.control_table import (
    BAUD_RATE, BUS_WATCHDOG, CENTER_TICK, CURRENT_LIMIT, DRIVE_MODE,
    FEEDFORWARD_1ST_GAIN, FEEDFORWARD_2ND_GAIN, FIRMWARE_VERSION, GOAL_CURRENT, GOAL_POSITION, GOAL_PWM,
    GOAL_VELOCITY, HARDWARE_ERROR_STATUS, HOMING_OFFSET, ID, INDIRECT_ADDRESSES, INDIRECT_COUNT,
    INDIRECT_DATA_BASE, MAX_POSITION_LIMIT, MIN_POSITION_LIMIT, MOVING, MOVING_STATUS, MOVING_THRESHOLD,
    MULTITURN_MAX, OPERATING_MODE, OPERATING_MODES, POSITION_D_GAIN, POSITION_I_GAIN, POSITION_P_GAIN,
    POSITION_TRAJECTORY, PRESENT_CURRENT, PRESENT_INPUT_VOLTAGE, PRESENT_PWM,
    PRESENT_TEMPERATURE, PRESENT_VELOCITY, PROFILE_ACCELERATION, PROFILE_VELOCITY, PWM_LIMIT, PWM_MAX,
    REALTIME_TICK, SECONDARY_ID, SERVO_MODELS, SHUTDOWN, STARTUP_CONFIGURATION, TABLE_SIZE, TICKS_PER_REV,
    TIME_PROFILE_MIN_FIRMWARE, TORQUE_BY_GOAL_MIN_FIRMWARE, TORQUE_ENABLE, VELOCITY_I_GAIN, VELOCITY_LIMIT,
    VELOCITY_P_GAIN, VELOCITY_TRAJECTORY, VELOCITY_UNIT, WATCHDOG_UNIT, HardwareError,
    Item, ServoModel)
from gimbalctl.errors import InputError
from gimbalctl.protocol2 import Err

from .profile import ACC_UNIT_PULSES, VEL_UNIT_PULSES, plan_profile

__all__ = ["Firmware", "PHYSICS", "SIMULATED_MODES", "PULSES_PER_RAD"]

SIMULATED_MODES = (3, 4)

PULSES_PER_RAD = TICKS_PER_REV / (2 * math.pi)
RAD_PER_PULSE = 2 * math.pi / TICKS_PER_REV
_CENTER = float(CENTER_TICK)
INF = math.inf

#: Physics parameters per model (SI): stall torque N·m, no-load speed rad/s, stall current A,
#: input voltage in 0.1 V — the model's facts (gimbalctl.control_table). Override any of them
#: with Firmware(..., **physics).
PHYSICS: dict[str, dict[str, float]] = {
    name: dict(stall_torque=m.stall_torque, no_load_speed=m.no_load_speed, stall_current=m.stall_current,
               voltage=m.rated_voltage) for name, m in SERVO_MODELS.items()}
_COMMON_PHYSICS: dict[str, float] = dict(
    p_divisor=128.0,          # Position P Gain divisor (BAM found 256 on one XL330)
    overload_time=1.0,        # s of saturated, loaded output before the overload latch
    overload_load=0.5,        # load fraction (|duty − q̇/ω0|) counted as overloaded
    in_position_pulses=10,    # Moving Status bit 0 threshold, pulses
    following_error_pulses=128,  # Moving Status bit 3 threshold, pulses
    temperature=30,           # °C reported
)

# one-byte registers read on hot paths (addresses)
_ID, _DRIVE, _MODE, _STARTUP = ID.address, DRIVE_MODE.address, OPERATING_MODE.address, STARTUP_CONFIGURATION.address
_SHUTDOWN, _TORQUE, _HWERR = SHUTDOWN.address, TORQUE_ENABLE.address, HARDWARE_ERROR_STATUS.address
_GOAL = GOAL_POSITION.address
_VEL_POS = PRESENT_VELOCITY.address                   # Present Velocity + Present Position, 8 bytes
_GAINS = (VELOCITY_I_GAIN, VELOCITY_P_GAIN, POSITION_D_GAIN, POSITION_I_GAIN, POSITION_P_GAIN,
          FEEDFORWARD_2ND_GAIN, FEEDFORWARD_1ST_GAIN)
# registers computed from the physics on read: Realtime Tick .. Present Temperature
_LIVE_LO, _LIVE_HI = REALTIME_TICK.address, PRESENT_TEMPERATURE.address + PRESENT_TEMPERATURE.size
_GOAL_ADDRS = (GOAL_PWM.address, GOAL_CURRENT.address, GOAL_VELOCITY.address, _GOAL)
_FREE_LAW = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_PACK_II = struct.Struct("<ii").pack_into
_PACK_I = struct.Struct("<i").pack_into
_PACK_H = struct.Struct("<H").pack_into
# items whose value the cached controller state (_reload) depends on
_RELOAD_ADDRS = frozenset(it.address for it in (
    DRIVE_MODE, OPERATING_MODE, HOMING_OFFSET, PWM_LIMIT, VELOCITY_LIMIT, MAX_POSITION_LIMIT, MIN_POSITION_LIMIT,
    TORQUE_ENABLE, POSITION_D_GAIN, POSITION_I_GAIN, POSITION_P_GAIN, FEEDFORWARD_2ND_GAIN, FEEDFORWARD_1ST_GAIN,
    BUS_WATCHDOG, GOAL_PWM, PROFILE_ACCELERATION, PROFILE_VELOCITY))


class Firmware:
    """One X-series servo: control-table memory, profile generator, PID → PWM, errors.

    ``model`` names a model of :data:`gimbalctl.control_table.SERVO_MODELS`;
    ``physics`` overrides :data:`PHYSICS` / the common parameters (see the
    module docstring). The servo starts powered on, torque off, at shaft angle 0.
    """

    def __init__(self, model: str, servo_id: int, *, firmware_version: int = 52,
                 **physics: float):
        if model not in SERVO_MODELS:
            raise InputError(f"unknown servo model {model!r}; simulated models: {', '.join(SERVO_MODELS)}")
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
        self.table: ServoModel = SERVO_MODELS[model]     # the model's facts and control table
        self.model = model
        self.physics = params
        self.firmware_version = int(firmware_version)
        self.stall_torque = params["stall_torque"]
        self.no_load_speed = params["no_load_speed"]
        self.stall_current = params["stall_current"]
        self.regs = bytearray(TABLE_SIZE)
        self._has_current = self.table.has_current
        self._goal_item = self.table.item_at(_GOAL)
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
        self._set(FIRMWARE_VERSION, self.firmware_version)
        self._set(ID, servo_id)
        self._set(PRESENT_INPUT_VOLTAGE, int(params["voltage"]))
        self._set(PRESENT_TEMPERATURE, int(params["temperature"]))
        self._power_on(0.0)

    # ------------------------------------------------------------------ raw register helpers
    def _get(self, item: Item) -> int:
        """The register value of ``item`` (as stored: live items are not refreshed)."""
        a = item.address
        return int.from_bytes(self.regs[a:a + item.size], "little", signed=item.signed)

    def _set(self, item: Item, value: int) -> None:
        """Store ``value`` (wrapped to the item's size), no checks, no side effects."""
        self.regs[item.address:item.address + item.size] = item.encode(int(value))

    def reg(self, name: str) -> int:
        """Value of the item called ``name`` (refreshed from the physics if it is live)."""
        it = self.table.item(name)
        if _LIVE_LO <= it.address <= _LIVE_HI:
            self._refresh()
        return it.decode(bytes(self.regs[it.address:it.address + it.size]))

    @property
    def id(self) -> int:
        """Current ID register (address 7): the emulator addresses the servo by it."""
        return self.regs[_ID]

    @property
    def hardware_error(self) -> int:
        """Hardware Error Status (address 70) bits."""
        return self.regs[_HWERR]

    @property
    def alert(self) -> bool:
        """True while a hardware error is latched: the Alert bit (0x80) of every status packet."""
        return self.regs[_HWERR] != 0

    @property
    def torque_enabled(self) -> bool:
        return self.regs[_TORQUE] == 1

    @property
    def operating_mode(self) -> int:
        return self.regs[_MODE]

    @property
    def back_emf_damping(self) -> float:
        """b = τ_stall/ω0 (N·m·s/rad): the motor's back-EMF line, applied while torque is on."""
        return self.stall_torque / self.no_load_speed

    # ------------------------------------------------------------------ cached derived values
    def _reload(self) -> None:
        """Recompute the cached controller values from the registers."""
        r = self.regs
        self._rev = -1.0 if r[_DRIVE] & 1 else 1.0
        self._time_based = bool(r[_DRIVE] & 4) and self.firmware_version >= TIME_PROFILE_MIN_FIRMWARE
        self._kpp = self._get(POSITION_P_GAIN) / self.physics["p_divisor"]
        self._kpi = self._get(POSITION_I_GAIN) / 65536.0
        self._kpd = self._get(POSITION_D_GAIN) / 16.0
        self._kff1 = self._get(FEEDFORWARD_1ST_GAIN) / 4.0
        self._kff2 = self._get(FEEDFORWARD_2ND_GAIN) / 4.0
        self._homing = self._get(HOMING_OFFSET)
        self._ulim = float(min(abs(self._get(GOAL_PWM)), self._get(PWM_LIMIT)))
        self._torque = r[_TORQUE] == 1
        c = self.stall_torque / PWM_MAX
        self._law_kp = c * self._kpp * PULSES_PER_RAD
        self._law_kd = c * self._kpd * 0.001 * PULSES_PER_RAD
        self._law_F = c * self._ulim
        self._pv = self._get(PROFILE_VELOCITY)
        self._pa = self._get(PROFILE_ACCELERATION)
        self._vl = self._get(VELOCITY_LIMIT)
        self._mode = r[_MODE]
        self._pos_lo = self._get(MIN_POSITION_LIMIT)
        self._pos_hi = self._get(MAX_POSITION_LIMIT)
        self.config_version += 1
        wd = self._get(BUS_WATCHDOG)
        self._wd_tripped = wd < 0
        self._wd_period = wd * WATCHDOG_UNIT if wd > 0 else 0.0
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
        return _CENTER + self._rev * q * PULSES_PER_RAD - self._turn_base + self._homing

    def _present(self, q: float) -> int:
        return int(math.floor(self._present_f(q) + 0.5))

    def shaft_angle(self, pulses: float) -> float:
        """Shaft angle (rad) at which Present Position reads ``pulses``."""
        return self._rev * (pulses - _CENTER + self._turn_base - self._homing) * RAD_PER_PULSE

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
        if self._pv == 0:                         # no profile: a step (both profile modes)
            self._hold(t, goal)
            return
        p0, v0, _ = self._traj(t)
        self._segs, self._plan_end, self._ptype = plan_profile(t, p0, v0, goal, self._pv, self._pa, self._vl,
                                                               self._time_based)
        self._plan_t0 = t
        self._goal = goal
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
        load = abs(u / PWM_MAX - self._rev * qdot / self.no_load_speed)
        if sat and load >= self._overload_load:
            if self._sat_time == 0.0:
                self.version += 1
            self._sat_time += dt
            if self._sat_time >= self.physics["overload_time"] - 1e-9:
                self.latch_error(HardwareError.OVERLOAD)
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
        return self._rev * self.stall_torque * u / PWM_MAX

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
            qs = r * (self._goal - _CENTER + self._turn_base - self._homing) * RAD_PER_PULSE
            return self._law_kp, self._law_kd, 0.0, self._law_F, qs, 0.0
        c = self.stall_torque / PWM_MAX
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
            qs = self._rev * (self._goal - _CENTER + self._turn_base - self._homing) * RAD_PER_PULSE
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
            u = self._rev * f / (self.stall_torque / PWM_MAX)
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
        self.regs[_HWERR] |= bits
        if bits & self.regs[_SHUTDOWN] and self.regs[_TORQUE]:
            self.regs[_TORQUE] = 0
            self._torque_off()
        self._reload()

    def _torque_off(self) -> None:
        self._integ = 0.0
        self._sat_time = 0.0
        self._u = 0.0

    def _watchdog_trip(self, t: float) -> None:
        self._set(BUS_WATCHDOG, -1)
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
        _PACK_II(r, _VEL_POS, vel, pres)
        if lo >= 128 and hi <= 135:
            return
        _PACK_H(r, _LIVE_LO, int(t * 1000.0 + 1e-6) % 32768)     # Realtime Tick
        p, v, _ = self._traj(t)
        if self._torque:
            u, _, _ = self._pwm(t, q, qdot)
        else:
            u = 0.0
        duty = u / PWM_MAX
        load = (duty - self._rev * qdot / self.no_load_speed) if self._torque else 0.0
        self._set(PRESENT_PWM, int(round(u)))
        if self._has_current:
            self._set(PRESENT_CURRENT, int(round(load * self.stall_current / self.table.current_unit)))
        else:                                   # Present Load, 0.1 %
            self._set(PRESENT_CURRENT, int(round(load * 1000)))
        self._set(VELOCITY_TRAJECTORY, int(round(v / VEL_UNIT_PULSES)))
        self._set(POSITION_TRAJECTORY, int(round(p)))
        ongoing = bool(self._segs) and t < self._plan_end
        moving = ongoing or abs(vel) > self._get(MOVING_THRESHOLD)
        r[MOVING.address] = 1 if moving else 0
        status = self._ptype if ongoing else 0
        if ongoing:
            status |= 0x02
        if self._torque and abs(p - pres) > self.physics["following_error_pulses"]:
            status |= 0x08
        if not ongoing and abs(self._get(GOAL_POSITION) - pres) <= self.physics["in_position_pulses"]:
            status |= 0x01
        r[MOVING_STATUS.address] = status

    # ------------------------------------------------------------------ register access
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """Read ``length`` bytes at ``address``: (error number, data).

        Access Error (7) when the range leaves the table or touches no item;
        gaps between items read as 0. Indirect Data reads through its address.
        """
        if length <= 0 or address < 0 or address + length > TABLE_SIZE:
            self.last_error_message = f"read of {length} byte(s) at address {address} is outside the control table"
            return Err.ACCESS, b""
        end = address + length
        if address == _VEL_POS and length == 8:  # the hot path: Present Velocity + Present Position
            self._refresh(_VEL_POS, _VEL_POS + 7)
            return Err.NONE, bytes(self.regs[_VEL_POS:_VEL_POS + 8])
        gaps = self._gaps[end] - self._gaps[address]
        if gaps == length:
            self.last_error_message = f"no control-table item at addresses {address}..{end - 1}"
            return Err.ACCESS, b""
        if address <= _LIVE_HI and end > _LIVE_LO:
            self._refresh(address, end - 1)
        if end <= INDIRECT_DATA_BASE and not gaps:
            return Err.NONE, bytes(self.regs[address:end])
        data = bytearray(self.regs[address:end])
        for a in range(max(address, INDIRECT_DATA_BASE), min(end, INDIRECT_DATA_BASE + INDIRECT_COUNT)):
            n = a - INDIRECT_DATA_BASE
            target = self._get(INDIRECT_ADDRESSES[n])
            if _LIVE_LO <= target <= _LIVE_HI:
                self._refresh()
            data[a - address] = self.regs[target] if 0 <= target < TABLE_SIZE else 0
        owner = self.table.owner
        for i in range(length):
            if owner[address + i] < 0:
                data[i] = 0
        return Err.NONE, bytes(data)

    def write(self, address: int, data: bytes) -> int:
        """Write ``data`` at ``address``: error number (0 ok, 4 Data Range, 5 Data Length, 7 Access).

        Checks every item first (whole items only, writable, EEPROM unlocked
        — Torque Enable 0 —, in range), then applies all of them in address
        order with their side effects; a refused write changes nothing.
        """
        n = len(data)
        if n == 0 or address < 0 or address + n > TABLE_SIZE:
            self.last_error_message = f"write of {n} byte(s) at address {address} is outside the control table"
            return Err.ACCESS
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
                return Err.ACCESS
            it = items[o]
            if o != a or a + it.size > end:
                self.last_error_message = (f"write covers part of {it.name!r} (address {it.address}, "
                                           f"{it.size} bytes); write whole items")
                return Err.DATA_LENGTH
            if INDIRECT_DATA_BASE <= a < INDIRECT_DATA_BASE + INDIRECT_COUNT:
                tgt = self._get(INDIRECT_ADDRESSES[a - INDIRECT_DATA_BASE])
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
                return Err.ACCESS
            if it.address in done:
                continue
            raw = bytearray(self.regs[it.address:it.address + it.size])
            for b in range(it.size):
                if it.address + b not in indirect:
                    self.last_error_message = (f"indirect write covers part of {it.name!r}; map all "
                                               f"{it.size} bytes")
                    return Err.DATA_LENGTH
                raw[b] = indirect[it.address + b]
            pairs.append((it, it.decode(bytes(raw))))
            done.add(it.address)
        return Err.NONE

    def _check(self, it: Item, v: int) -> int:
        if not it.writable:
            self.last_error_message = f"{it.name!r} (address {it.address}) is read-only"
            return Err.ACCESS
        if it.eeprom and self.regs[_TORQUE]:
            self.last_error_message = (f"{it.name!r} (address {it.address}) is EEPROM, locked while "
                                       "Torque Enable is 1")
            return Err.ACCESS
        lo, hi = it.lo, it.hi
        a = it.address
        if a == _GOAL:
            if self._wd_tripped:
                self.last_error_message = ("'Goal Position' refused: the Bus Watchdog expired; write 0 to "
                                           "Bus Watchdog (98) to accept goals again")
                return Err.DATA_RANGE
            if self._mode == 3:
                lo, hi = self._pos_lo, self._pos_hi
            else:
                lo, hi = -MULTITURN_MAX, MULTITURN_MAX
            if v < lo or v > hi:
                self.last_error_message = f"'Goal Position' = {v} is outside {lo}..{hi}"
                return Err.DATA_RANGE
            return Err.NONE
        elif a == GOAL_PWM.address:
            lim = self._get(PWM_LIMIT)
            lo, hi = -lim, lim
        elif a == GOAL_CURRENT.address and self._has_current:
            lim = self._get(CURRENT_LIMIT)
            lo, hi = -lim, lim
        elif a == GOAL_VELOCITY.address:
            lim = self._get(VELOCITY_LIMIT)
            lo, hi = -lim, lim
        elif a == _MODE:
            if v not in self.table.modes:
                self.last_error_message = (f"operating mode {v} does not exist on the {self.model} "
                                           f"(modes {', '.join(map(str, self.table.modes))})")
                return Err.DATA_RANGE
            if v not in SIMULATED_MODES:
                self.last_error_message = (f"operating mode {v} ({OPERATING_MODES.get(v, '?')}) is not simulated; "
                                           "the simulated firmware runs modes 3 (position) and 4 "
                                           "(extended position)")
                return Err.DATA_RANGE
        elif a == SECONDARY_ID.address and 252 < v < 255:
            self.last_error_message = f"Secondary ID must be 0..252 or 255 (off), got {v}"
            return Err.DATA_RANGE
        elif a == _DRIVE:
            if v & ~self.table.drive_mode_bits:
                self.last_error_message = f"Drive Mode 0x{v:02X} sets bits the {self.model} does not have"
                return Err.DATA_RANGE
        elif a == BUS_WATCHDOG.address:
            if self._get(BUS_WATCHDOG) < 0 and v != 0:
                self.last_error_message = "Bus Watchdog has expired (-1): write 0 to clear it first"
                return Err.DATA_RANGE
        if a in _GOAL_ADDRS and self._get(BUS_WATCHDOG) < 0:
            self.last_error_message = (f"{it.name!r} refused: the Bus Watchdog expired; write 0 to "
                                       "Bus Watchdog (98) to accept goals again")
            return Err.DATA_RANGE
        if a == _TORQUE and v == 1 and self.regs[_HWERR] & self.regs[_SHUTDOWN]:
            self.last_error_message = (f"torque cannot be enabled: Hardware Error Status 0x{self.regs[_HWERR]:02X} "
                                       "is latched (Shutdown); only a reboot clears it")
            return Err.RESULT_FAIL
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            self.last_error_message = f"{it.name!r} = {v} is outside {lo}..{hi}"
            return Err.DATA_RANGE
        return Err.NONE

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
        return Err.NONE

    def write_value(self, address: int, value: int) -> int:
        """Write one whole item starting at ``address`` as an integer: same checks and effects as
        :meth:`write` (the value wraps to the item's size, as the bytes on the wire would)."""
        if address == _GOAL:                    # the hot path: Goal Position
            v = int(value) & 0xFFFFFFFF
            if v >= 0x80000000:
                v -= 0x100000000
            if self._wd_tripped or not (
                    (self._pos_lo <= v <= self._pos_hi) if self._mode == 3 else (-MULTITURN_MAX <= v <= MULTITURN_MAX)):
                err = self._check(self._goal_item, v)     # the general path says why
                if err:
                    return err
            now = self._clock() if self._clock is not None else self._now()
            _PACK_I(self.regs, _GOAL, v)
            if self._torque and self._pv == 0:    # no profile: a step to the goal (= _hold)
                self._plan_t0 = self._plan_end = now
                self._segs = []
                self._goal = float(v)
                self._ptype = 0
                self.version += 1
            else:
                self._goal_written(v, now)
            return Err.NONE
        it = self.table.items.get(address)
        if it is None or INDIRECT_DATA_BASE <= address < INDIRECT_DATA_BASE + INDIRECT_COUNT:
            size = it.size if it is not None else 1
            return self.write(address, (int(value) & ((1 << (8 * size)) - 1)).to_bytes(size, "little"))
        return self._write_items([(it, it.decode(it.encode(int(value))))])

    def _apply(self, it: Item, v: int, now: float) -> None:
        a = it.address
        old = it.decode(bytes(self.regs[a:a + it.size]))
        self._set(it, v)
        if a == _TORQUE:
            if v and not old:
                self._reload()
                self._torque_on(now)
            elif not v and old:
                self._torque_off()
                self._hold(now, float(self._present(self._q)))
        elif a == _GOAL:
            self._goal_written(v, now)
        elif a == _MODE and v != old:            # a mode change resets the gains and the profile
            for g in _GAINS:
                gi = self.table.items[g.address]
                self._set(gi, gi.default)  # type: ignore[arg-type]
            self._set(PROFILE_ACCELERATION, 0)
            self._set(PROFILE_VELOCITY, 0)
        elif a == BUS_WATCHDOG.address:
            self._last_instruction = now
        elif a in (HOMING_OFFSET.address, _DRIVE):
            # homing offset / direction change the present-position scale: hold where the shaft is
            self._reload()
            self._hold(now, float(self._present(self._q)))

    def _goal_written(self, v: int, now: float) -> None:
        """Goal Position became ``v``: re-plan (torque on), or torque on by goal update (Drive Mode bit 3)."""
        if not self._torque and self.regs[_DRIVE] & 8 and self.firmware_version >= TORQUE_BY_GOAL_MIN_FIRMWARE \
                and not (self.regs[_HWERR] & self.regs[_SHUTDOWN]):
            self._now()
            self.regs[_TORQUE] = 1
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
        self._plan(now, float(self._get(GOAL_POSITION)))
        self._last_instruction = now

    # ------------------------------------------------------------------ instructions
    def _power_on(self, now: float) -> None:
        self._turn_base = 0
        self._reload()
        raw = self._present(self._q)
        # the absolute encoder knows one turn only: Present Position comes back within 0..4095
        self._turn_base = ((raw - self._homing) // TICKS_PER_REV) * TICKS_PER_REV
        self._reload()
        pres = self._present(self._q)
        self._set(GOAL_POSITION, pres)
        self._integ = 0.0
        self._sat_time = 0.0
        self._u = 0.0
        self._hold(now, float(pres))
        if self.regs[_STARTUP] & 1:  # Startup Configuration: torque on at startup
            self.regs[_TORQUE] = 1
            self._reload()
            self._torque_on(now)
        self._last_instruction = now

    def reboot(self) -> None:
        """Reboot: RAM back to defaults, Hardware Error Status cleared, torque off, one-turn position."""
        now = self._now()
        for it in self.table.items.values():
            if not it.eeprom and it.default is not None and it.access == "RW":
                self._set(it, it.default)
        self.regs[_HWERR] = 0
        self.regs[_TORQUE] = 0
        self._set(GOAL_PWM, self._get(PWM_LIMIT))
        if self._has_current:
            self._set(GOAL_CURRENT, self._get(CURRENT_LIMIT))
        self._power_on(now)

    def factory_reset(self, level: int) -> None:
        """Factory Reset: 0xFF everything, 0x01 all but ID, 0x02 all but ID and Baud Rate; then reboot."""
        if level not in (0xFF, 0x01, 0x02):
            raise InputError(f"factory reset level must be 0xFF, 0x01 or 0x02, got {level!r}")
        keep_id, keep_baud = self.regs[_ID], self.regs[BAUD_RATE.address]
        for it in self.table.items.values():
            if it.eeprom and it.access == "RW" and it.default is not None:
                self._set(it, it.default)
        if level in (0x01, 0x02):
            self.regs[_ID] = keep_id
        if level == 0x02:
            self.regs[BAUD_RATE.address] = keep_baud
        self.regs[_TORQUE] = 0
        self.reboot()

    def clear_multiturn(self) -> int:
        """Clear instruction: bring Present Position back into one turn. Result Fail (1) while moving."""
        if self.firmware_version < TIME_PROFILE_MIN_FIRMWARE:
            self.last_error_message = "Clear needs firmware 42 or newer"
            return Err.INSTRUCTION
        now = self._now()
        moving = (self._segs and now < self._plan_end) or \
            abs(self._qdot / VELOCITY_UNIT) > self._get(MOVING_THRESHOLD)
        if moving:
            self.last_error_message = "Clear refused while the servo is moving"
            return Err.RESULT_FAIL
        pres = self._present(self._q)
        shift = ((pres - self._homing) // TICKS_PER_REV) * TICKS_PER_REV
        if shift:
            self._turn_base += shift
            self._set(GOAL_POSITION, self._get(GOAL_POSITION) - shift)
            self._goal -= shift
            self._segs = [(ts, ps - shift, vs, a) for ts, ps, vs, a in self._segs]
            self.version += 1
        return Err.NONE
