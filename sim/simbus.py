"""``sim://`` — the ServoBus backend on the in-process simulated gimbal (sim time).

URL: ``sim://?timestep=0.001&realtime=0&fast=1`` (options also as keywords of
:func:`gimbalctl.bus.open_bus`). The bus talks to each servo's
:class:`~gimbalctl_sim.firmware.Firmware` through its control-table registers,
exactly as the Protocol 2.0 emulator serves them: a goal is a Goal Position
register write, a read is Present Velocity/Position (128..135) and Hardware
Error Status (70). Every transaction feeds the servo's bus watchdog.

Time: :attr:`SimBus.clock` is sim time. ``clock.sleep_until(t)`` advances the
world to ``t`` (as fast as it can, or paced to the wall clock with
``realtime=1``); goals are held between writes; reads return the state at the
transaction, quantised to register units.

Differences from real servos that a user may notice: a goal a firmware refuses
(e.g. after its bus watchdog expired) raises :class:`~gimbalctl.errors.BusError`
here instead of being silently ignored as in a Sync Write; configure() does
not arm the bus watchdog (the host cannot die without the simulation).
"""
from __future__ import annotations

import struct
from typing import Any, Sequence

from gimbalctl.bus import Clock, PacedClock, ServoBus, pop_bool, pop_float
from gimbalctl.config import GimbalConfig
from gimbalctl.control_table import (DRIVE_MODE, GOAL_POSITION, HARDWARE_ERROR_STATUS, ID, MAX_POSITION_LIMIT,
                                     MIN_POSITION_LIMIT, OPERATING_MODE, PRESENT_POSITION, PRESENT_VELOCITY,
                                     TORQUE_ENABLE, Item)
from gimbalctl.errors import BusError, InputError, ProtocolError, ServoFault
from gimbalctl.protocol2 import Err, error_name

from gimbalctl.base_attitude import BaseSource

from .base_motion import BASE_OPTIONS_SAID, pop_base_options
from .firmware import Firmware, PHYSICS, _COMMON_PHYSICS
from .variants import VARIANT_KEYS, Variant
from .world import World

__all__ = ["SimBus", "SimClock"]

_UNPACK_II = struct.Struct("<ii").unpack
_OPTIONS = ("timestep", "realtime", "fast", "world", "firmware_version", "max_chunk")
_ID, _HWERR = ID.address, HARDWARE_ERROR_STATUS.address   # one-byte registers read every cycle


class SimClock(Clock):
    """Sim time of a :class:`World`: ``sleep_until(t)`` steps the world to ``t`` (s), as fast as it can.
    ``sim://?realtime=1`` wraps it in :class:`gimbalctl.bus.PacedClock` to keep pace with the wall clock."""

    def __init__(self, world: World):
        self.world = world

    def now(self) -> float:
        return self.world.time

    def sleep_until(self, t: float) -> None:
        self.world.advance_to(t)

    @property
    def realtime(self) -> bool:
        return False


def _opt_bool(options: dict[str, Any], key: str, default: bool) -> bool:
    return pop_bool(options, key, default, "sim")


def _opt_float(options: dict[str, Any], key: str, default: float) -> float:
    return pop_float(options, key, default, "sim")  # type: ignore[return-value]


class SimBus(ServoBus):
    """The simulated gimbal as a ServoBus. ``world`` (a :class:`World`) is public for tests and renders."""

    scheme = "sim"

    def __init__(self, config: GimbalConfig, path: str = "", **options: Any):
        super().__init__(config, **options)
        opts = {**config.sim, **options}  # the config's [sim] table, the URL's query over it
        opts.pop("config", None)          # sim://?config=... is resolved by the caller
        if path not in ("", "/"):
            raise InputError(f"sim:// takes no path (got {path!r}); options go in the query, "
                             "e.g. sim://?timestep=0.001&realtime=0")
        world = opts.pop("world", None)
        timestep = _opt_float(opts, "timestep", 0.001)
        realtime = _opt_bool(opts, "realtime", False)
        fast = _opt_bool(opts, "fast", True)
        max_chunk = _opt_float(opts, "max_chunk", 0.01)
        fwv = int(_opt_float(opts, "firmware_version", 52))
        base = pop_base_options(opts)
        variant = Variant.pop_from(opts, config.joint_names)
        physics_keys = set(next(iter(PHYSICS.values()))) | set(_COMMON_PHYSICS)
        physics = {k: _opt_float(opts, k, 0.0) for k in list(opts) if k in physics_keys}
        if opts:
            raise InputError(f"sim:// option(s) {', '.join(sorted(opts))} unknown (URL query or the config's "
                             f"[sim] table); known: "
                             f"{', '.join(_OPTIONS)}, a moving base's {', '.join(BASE_OPTIONS_SAID)}, "
                             f"firmware physics {', '.join(sorted(physics_keys))} "
                             f"and variant keys {', '.join(VARIANT_KEYS)} (gimbalctl_sim.variants)")
        if world is None:
            world = World.from_config(config, timestep=timestep, fast=fast, firmware_version=fwv,
                                      max_chunk=max_chunk, base=base, variant=None if variant.empty else variant,
                                      **physics)
        elif not isinstance(world, World):
            raise InputError(f"sim:// option world: expected a gimbalctl_sim.world.World, got {type(world).__name__}")
        elif base is not None:
            raise InputError("sim:// option base= cannot be given with world= (build the World with base=)")
        self.world: World = world
        self._clock: Clock = PacedClock(SimClock(world)) if realtime else SimClock(world)
        self._goal_sent: tuple[int, ...] | None = None
        self._by_id: dict[int, Firmware] = {}
        self._fws: list[Firmware] | None = None
        self._ids = tuple(j.id for j in config.joints)
        self._goal_address = GOAL_POSITION.address
        self._state_address = PRESENT_VELOCITY.address

    @property
    def clock(self) -> Clock:
        return self._clock

    def base_source(self) -> BaseSource | None:
        """The moving base's IMU (``sim://?base=FILE``), or None for a fixed base."""
        drive = self.world.base
        return None if drive is None else drive.imu

    def payload_earth_quat(self) -> tuple[float, float, float, float]:
        """The payload's true earth-frame orientation now (w, x, y, z): the simulator's truth."""
        q = self.world.payload_earth_quat()
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))

    # ------------------------------------------------------------------ helpers
    def _fw(self, servo_id: int) -> Firmware:
        fw = self._by_id.get(servo_id)
        if fw is not None and fw.id == servo_id:
            return fw
        self._by_id = {f.id: f for f in self.world.servos}
        for fw in self.world.servos:
            if fw.id == servo_id:
                return fw
        raise BusError(f"sim://: no servo with id {servo_id} answers "
                       f"(ids on the bus: {', '.join(str(f.id) for f in self.world.servos)})")

    def _joint_fw(self) -> list[Firmware]:
        """The joints' firmware, base → payload (looked up by the ID register, cached)."""
        fws = self._fws
        if fws is not None and fws[0].regs[_ID] == self._ids[0] and fws[1].regs[_ID] == self._ids[1] \
                and fws[2].regs[_ID] == self._ids[2]:
            return fws
        fws = self._fws = [self._fw(i) for i in self._ids]
        return fws

    def _raise(self, fw: Firmware, err: int, what: str) -> None:
        if err == Err.RESULT_FAIL and fw.hardware_error:
            raise ServoFault(f"servo {fw.id}: {what}: {fw.last_error_message}",
                             servo_id=fw.id, bits=fw.hardware_error)
        raise ProtocolError(f"servo {fw.id}: {what}: {error_name(err)} ({fw.last_error_message})",
                            servo_id=fw.id, error=err)

    # ------------------------------------------------------------------ hooks
    def _open(self) -> None:
        for j in self.config.joints:
            fw = self._fw(j.id)
            if fw.table.model_number != j.model.model_number:
                raise BusError(f"servo {j.id} (joint {j.name}) is a {fw.model}, the config expects {j.servo}")
        self._goal_sent = None

    def _close(self) -> None:
        pass

    def _configure(self) -> None:
        now = self.world.time
        for i, j in enumerate(self.config.joints):
            fw = self._fw(j.id)
            want: list[tuple[Item, int]] = [(OPERATING_MODE, j.mode), (DRIVE_MODE, 0)]
            if j.mode == 3:
                want += [(MIN_POSITION_LIMIT, self._tick_lo[i]), (MAX_POSITION_LIMIT, self._tick_hi[i])]
            for it, v in want:
                fw.note_instruction(now)
                if fw.reg(it.name) != v:
                    err = fw.write_value(it.address, v)
                    if err:
                        self._raise(fw, err, f"configure address {it.address}")

    def _set_torque(self, on: bool) -> None:
        now = self.world.time
        fws = self._joint_fw()
        if on and self._goal_sent is None:
            # nobody set a goal yet: hold where the servos are (as the dxl:// backend does)
            pos = [fw.reg(PRESENT_POSITION.name) for fw in fws]
            self._write_goal_ticks([min(max(p, lo), hi) for p, lo, hi in zip(pos, self._tick_lo, self._tick_hi)])
        first: BusError | None = None
        for fw in fws:
            fw.note_instruction(now)
            err = fw.write_value(TORQUE_ENABLE.address, 1 if on else 0)
            if err:
                try:
                    self._raise(fw, err, f"torque {'on' if on else 'off'}")
                except BusError as e:
                    first = first or e
        if first is not None:
            if on:
                for fw in fws:
                    fw.write_value(TORQUE_ENABLE.address, 0)
            raise first

    def _write_goal_ticks(self, ticks: Sequence[int]) -> None:
        now = self.world.time
        goal = self._goal_address
        for fw, tk in zip(self._joint_fw(), ticks):
            fw.note_instruction(now)
            err = fw.write_value(goal, tk)
            if err:
                self._raise(fw, err, f"goal position {tk}")
        self._goal_sent = tuple(ticks)

    def _read_raw(self) -> tuple[Sequence[int], Sequence[int], Sequence[int], float]:
        now = self.world.time
        pos, vel, errs = [], [], []
        at = self._state_address
        for fw in self._joint_fw():
            fw.note_instruction(now)
            err, data = fw.read(at, 8)           # Present Velocity + Present Position
            if err:
                self._raise(fw, err, "read present velocity/position")
            v, p = _UNPACK_II(data)
            vel.append(v)
            pos.append(p)
            errs.append(fw.regs[_HWERR])
        return pos, vel, errs, now

    def _read_reg(self, servo_id: int, item: Item) -> int:
        fw = self._fw(servo_id)
        fw.note_instruction(self.world.time)
        err, data = fw.read(item.address, item.size)
        if err:
            self._raise(fw, err, f"read {item.name} ({item.size} byte(s) at {item.address})")
        return item.decode(data)

    def _write_reg(self, servo_id: int, item: Item, value: int) -> None:
        size = item.size
        if not -(1 << (8 * size - 1)) <= value < (1 << (8 * size)):
            raise InputError(f"value {value} does not fit {item.name} ({size} byte(s))")
        fw = self._fw(servo_id)
        fw.note_instruction(self.world.time)
        err = fw.write(item.address, item.encode(value))
        if err:
            self._raise(fw, err, f"write {value} to {item.name} (address {item.address})")
        if item.address == GOAL_POSITION.address and self._goal_sent is None:
            self._goal_sent = ()          # the user set a goal: torque on must not replace it

    def _reboot(self, servo_id: int) -> None:
        fw = self._fw(servo_id)
        fw.note_instruction(self.world.time)
        fw.reboot()
        self._goal_sent = None
