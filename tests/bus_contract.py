"""The ServoBus contract: tests any backend must pass, through the public ServoBus API only.

Use it by subclassing :class:`BusContract` in a ``test_*.py`` module::

    from bus_contract import BusContract

    class TestMyBus(BusContract):
        @pytest.fixture
        def bus(self, ...):            # an open bus on the default-like gimbal, torque off
            b = open_bus(url, config)
            yield b
            b.close()

        def latch_fault(self, bus, joint, bits):   # make servo `joint` latch Hardware Error bits
            ...

The contract never assumes sim time: it waits with
``bus.clock.sleep_until(bus.clock.now() + dt)`` (waits ≤ 1 s each), so the same
suite runs on ``sim://``, on ``dxl://`` against the emulator (wall clock) and on
real servos. Tolerances are those of a healthy X-series servo with its
factory gains (P only): settling to within ``SETTLE_TOL`` of a goal inside
``SETTLE_TIME`` for moves of a few degrees.
"""
from __future__ import annotations

import math

import pytest

from gimbalctl import control_table as ct
from gimbalctl.bus import ServoBus, ServoState, rad_to_ticks
from gimbalctl.errors import BusError, InputError, LimitError

__all__ = ["BusContract"]


class BusContract:
    """Base class of the contract suite. Subclasses provide ``bus`` and ``latch_fault``."""

    SETTLE_TOL = math.radians(1.0)     # rad: |position − goal| after settling
    SETTLE_TIME = 0.8                  # s to settle after a small step
    HOLD_TOL = math.radians(1.0)       # rad: drift allowed when torque goes on
    STEP = math.radians(8.0)           # rad: size of the test moves

    @pytest.fixture
    def bus(self) -> ServoBus:  # pragma: no cover - provided by subclasses
        raise NotImplementedError("subclass BusContract and provide a `bus` fixture (an open bus, torque off)")

    def latch_fault(self, bus: ServoBus, joint: int, bits: int) -> None:  # pragma: no cover
        """Make servo ``joint`` (index, base → payload) latch Hardware Error Status ``bits``."""
        raise NotImplementedError("subclass BusContract and implement latch_fault(bus, joint, bits)")

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def wait(bus: ServoBus, dt: float) -> None:
        assert dt <= 1.0
        bus.clock.sleep_until(bus.clock.now() + dt)

    def targets(self, bus: ServoBus, state: ServoState, sign: float = 1.0) -> list[float]:
        """Goals STEP away from the present positions, kept inside every joint's limits."""
        out = []
        for q, j in zip(state.positions, bus.config.joints):
            g = q + sign * self.STEP
            if not j.min + 0.01 <= g <= j.max - 0.01:
                g = q - sign * self.STEP
            out.append(min(max(g, j.min + 0.01), j.max - 0.01))
        return out

    def settle(self, bus: ServoBus, goal: list[float]) -> ServoState:
        """Write ``goal`` (held), wait up to SETTLE_TIME, return the last state."""
        bus.write_goals(goal)
        t_end = bus.clock.now() + self.SETTLE_TIME
        st = bus.read_state()
        while bus.clock.now() < t_end:
            self.wait(bus, 0.05)
            st = bus.read_state()
            if all(abs(p - g) < self.SETTLE_TOL / 2 for p, g in zip(st.positions, goal)):
                break
        return st

    # ------------------------------------------------------------------ lifecycle
    def test_open_close_idempotent(self, bus: ServoBus) -> None:
        assert bus.is_open
        assert bus.open() is bus
        assert bus.is_open
        bus.close()
        assert not bus.is_open
        bus.close()
        assert not bus.is_open
        bus.open()
        assert bus.is_open
        assert len(bus.read_state().positions) == 3

    def test_closed_bus_refuses_operations(self, bus: ServoBus) -> None:
        bus.close()
        for op in (bus.read_state, lambda: bus.torque(True), lambda: bus.write_goals([0.0, 0.0, 0.0]),
                   lambda: bus.read_register(0, ct.MODEL_NUMBER)):
            with pytest.raises(BusError, match="not open"):
                op()

    def test_context_manager_switches_torque_off(self, bus: ServoBus) -> None:
        with bus as b:
            assert b is bus
            b.torque(True)
            assert b.torque_enabled
        assert not bus.is_open
        assert not bus.torque_enabled
        bus.open()
        for j in range(3):
            assert bus.read_register(j, ct.TORQUE_ENABLE) == 0

    def test_context_manager_closes_on_error(self, bus: ServoBus) -> None:
        with pytest.raises(RuntimeError, match="boom"):
            with bus:
                bus.torque(True)
                raise RuntimeError("boom")
        assert not bus.is_open
        bus.open()
        assert [bus.read_register(j, ct.TORQUE_ENABLE) for j in range(3)] == [0, 0, 0]

    # ------------------------------------------------------------------ identity and configuration
    def test_model_numbers_match_config(self, bus: ServoBus) -> None:
        for i, j in enumerate(bus.config.joints):
            assert bus.read_register(i, ct.MODEL_NUMBER) == j.model.model_number
            assert bus.read_register(j.name, ct.ID) == j.id

    def test_configure_writes_operating_modes(self, bus: ServoBus) -> None:
        bus.configure()
        for i, j in enumerate(bus.config.joints):
            assert bus.read_register(i, ct.OPERATING_MODE) == j.mode

    def test_configure_refused_with_torque_on(self, bus: ServoBus) -> None:
        bus.torque(True)
        with pytest.raises(BusError, match="torque"):
            bus.configure()

    # ------------------------------------------------------------------ torque
    def test_torque_on_off(self, bus: ServoBus) -> None:
        bus.torque(True)
        assert bus.torque_enabled
        assert [bus.read_register(j, ct.TORQUE_ENABLE) for j in range(3)] == [1, 1, 1]
        bus.torque(False)
        assert not bus.torque_enabled
        assert [bus.read_register(j, ct.TORQUE_ENABLE) for j in range(3)] == [0, 0, 0]

    def test_torque_on_holds_present_position(self, bus: ServoBus) -> None:
        before = bus.read_state().positions
        bus.torque(True)
        self.wait(bus, 0.3)
        after = bus.read_state().positions
        for a, b in zip(before, after):
            assert abs(a - b) < self.HOLD_TOL

    def test_eeprom_locked_while_torque_on(self, bus: ServoBus) -> None:
        bus.torque(True)
        mode = bus.read_register(0, ct.OPERATING_MODE)
        with pytest.raises(BusError):
            bus.write_register(0, ct.OPERATING_MODE, 4 if mode == 3 else 3)
        assert bus.read_register(0, ct.OPERATING_MODE) == mode

    # ------------------------------------------------------------------ goals and state
    def test_read_state(self, bus: ServoBus) -> None:
        t0 = bus.clock.now()
        st = bus.read_state()
        assert isinstance(st, ServoState)
        assert len(st.positions) == len(st.velocities) == len(st.errors) == 3
        assert st.errors == (0, 0, 0)
        assert st.time >= t0 - 1e-9
        for q, j in zip(st.positions, bus.config.joints):
            assert math.isfinite(q)
            assert j.min - math.radians(15) <= q <= j.max + math.radians(15)
        for v in st.velocities:
            assert abs(v) < 0.5            # at rest (gravity may creep a free joint)

    def test_positions_are_quantised_to_ticks(self, bus: ServoBus) -> None:
        st = bus.read_state()
        for q in st.positions:
            ticks = q * 4096 / (2 * math.pi) + 2048
            assert abs(ticks - round(ticks)) < 1e-6

    def test_goals_are_followed(self, bus: ServoBus) -> None:
        bus.torque(True)
        st0 = bus.read_state()
        goal = self.targets(bus, st0)
        st = self.settle(bus, goal)
        for p, g in zip(st.positions, goal):
            assert abs(p - g) < self.SETTLE_TOL
        back = [q for q in st0.positions]
        st = self.settle(bus, back)
        for p, g in zip(st.positions, back):
            assert abs(p - g) < self.SETTLE_TOL

    def test_goal_register_matches_written_goal(self, bus: ServoBus) -> None:
        bus.torque(True)
        goal = self.targets(bus, bus.read_state())
        bus.write_goals(goal)
        for i, g in enumerate(goal):
            assert bus.read_register(i, ct.GOAL_POSITION) == rad_to_ticks(g)

    def test_velocity_reported_while_moving(self, bus: ServoBus) -> None:
        bus.torque(True)
        st0 = bus.read_state()
        goal = self.targets(bus, st0)
        bus.write_goals(goal)
        self.wait(bus, 0.03)
        st = bus.read_state()
        moving = [v for v, g, q in zip(st.velocities, goal, st0.positions) if (g - q) * v > 0.1]
        assert moving, f"no joint reports a velocity towards its goal: {st.velocities}"

    def test_goals_outside_limits_refused_and_nothing_sent(self, bus: ServoBus) -> None:
        bus.torque(True)
        st0 = bus.read_state()
        hold = list(st0.positions)
        bus.write_goals(hold)
        before = [bus.read_register(i, ct.GOAL_POSITION) for i in range(3)]
        j2 = bus.config.joints[2]
        for bad in ([hold[0], hold[1], j2.max + 0.05], [hold[0], hold[1], j2.min - 0.05],
                    [float("nan"), hold[1], hold[2]], [hold[0], float("inf"), hold[2]]):
            with pytest.raises(LimitError):
                bus.write_goals(bad)
            assert [bus.read_register(i, ct.GOAL_POSITION) for i in range(3)] == before
        with pytest.raises(InputError):
            bus.write_goals([0.0, 0.0])

    # ------------------------------------------------------------------ registers
    def test_register_write_read_roundtrip(self, bus: ServoBus) -> None:
        bus.write_register(1, ct.LED, 1)
        assert bus.read_register(1, ct.LED) == 1
        bus.write_register(1, ct.LED, 0)
        assert bus.read_register(1, ct.LED) == 0
        bus.write_register(2, ct.PROFILE_VELOCITY, 123)
        assert bus.read_register(2, ct.PROFILE_VELOCITY) == 123
        bus.write_register(2, ct.PROFILE_VELOCITY, 0)

    def test_read_only_register_write_refused(self, bus: ServoBus) -> None:
        number = bus.read_register(0, ct.MODEL_NUMBER)
        with pytest.raises(BusError):
            bus.write_register(0, ct.MODEL_NUMBER, 1234)
        assert bus.read_register(0, ct.MODEL_NUMBER) == number

    def test_out_of_range_register_write_refused(self, bus: ServoBus) -> None:
        with pytest.raises(BusError):
            bus.write_register(0, ct.TORQUE_ENABLE, 7)
        assert bus.read_register(0, ct.TORQUE_ENABLE) == 0

    # ------------------------------------------------------------------ faults and reboot
    def test_fault_is_reported_and_only_reboot_clears_it(self, bus: ServoBus) -> None:
        bus.torque(True)
        self.latch_fault(bus, 1, 0x20)
        self.wait(bus, 0.05)
        st = bus.read_state()
        assert st.errors[1] & 0x20
        assert st.errors[0] == 0 and st.errors[2] == 0
        assert bus.read_register(1, ct.HARDWARE_ERROR_STATUS) & 0x20
        assert bus.read_register(1, ct.TORQUE_ENABLE) == 0      # Shutdown switched it off
        bus.torque(False)
        with pytest.raises(BusError):
            bus.torque(True)                                          # latched: torque refused
        bus.torque(False)
        assert bus.read_state().errors[1] & 0x20                     # torque off does not clear it
        bus.reboot([1])
        self.wait(bus, 0.1)
        st = bus.read_state()
        assert st.errors == (0, 0, 0)
        bus.torque(True)
        assert bus.read_register(1, ct.TORQUE_ENABLE) == 1

    def test_reboot_all_switches_torque_off(self, bus: ServoBus) -> None:
        bus.torque(True)
        bus.reboot()
        self.wait(bus, 0.1)
        assert not bus.torque_enabled
        assert [bus.read_register(j, ct.TORQUE_ENABLE) for j in range(3)] == [0, 0, 0]

    # ------------------------------------------------------------------ clock
    def test_clock_sleep_until(self, bus: ServoBus) -> None:
        c = bus.clock
        t0 = c.now()
        c.sleep_until(t0 + 0.05)
        t1 = c.now()
        assert t1 >= t0 + 0.05 - 1e-3
        assert t1 < t0 + 1.0
        st = bus.read_state()
        assert st.time >= t1 - 1e-9
        assert isinstance(c.realtime, bool)
