"""sim:// — the contract suite plus simulator-specific behaviour."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bus_contract import BusContract  # noqa: E402

from gimbalctl import control_table as ct  # noqa: E402
from gimbalctl.bus import VELOCITY_UNIT, open_bus  # noqa: E402
from gimbalctl.config import load_config  # noqa: E402
from gimbalctl.errors import BusError, InputError, ServoFault  # noqa: E402
from gimbalctl_sim.simbus import SimBus  # noqa: E402
from gimbalctl_sim.world import World  # noqa: E402

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIGS / "yaw-pitch-roll.toml")


class TestSimBusContract(BusContract):
    @pytest.fixture
    def bus(self, cfg):
        b = open_bus("sim://", cfg)
        yield b
        b.close()

    def latch_fault(self, bus, joint, bits):
        bus.world.servos[joint].latch_error(bits)


class TestSimBusContractYawRollPitch(BusContract):
    """The contract on the second layout, per-step firmware (slow path) for coverage of both paths."""

    @pytest.fixture
    def bus(self):
        b = open_bus("sim://?fast=0", load_config(CONFIGS / "yaw-roll-pitch.toml"))
        yield b
        b.close()

    def latch_fault(self, bus, joint, bits):
        bus.world.servos[joint].latch_error(bits)


def test_registered_and_opened_by_url(cfg):
    with open_bus("sim://?timestep=0.0005", cfg) as bus:
        assert isinstance(bus, SimBus)
        assert bus.world.dt == pytest.approx(0.0005)
        assert bus.clock.realtime is False


@pytest.mark.parametrize("url, match", [
    ("sim://?bogus=1", "bogus"),
    ("sim://?timestep=fast", "timestep"),
    ("sim://?realtime=maybe", "realtime"),
    ("sim://?timestep=1", "timestep"),
    ("sim:///dev/ttyUSB0", "no path"),
])
def test_bad_options_are_named(cfg, url, match):
    with pytest.raises(InputError, match=match):
        open_bus(url, cfg)


def test_physics_options_reach_the_firmware(cfg):
    with open_bus("sim://?overload_time=0.25&p_divisor=256", cfg) as bus:
        assert all(fw.physics["overload_time"] == 0.25 for fw in bus.world.servos)
        assert all(fw.physics["p_divisor"] == 256 for fw in bus.world.servos)


def test_sim_time_runs_faster_than_wall_clock(cfg):
    with open_bus("sim://", cfg) as bus:
        bus.torque(True)
        w0 = time.perf_counter()
        bus.clock.sleep_until(2.0)
        wall = time.perf_counter() - w0
        assert bus.clock.now() == pytest.approx(2.0, abs=1e-9)
        assert wall < 1.0


def test_realtime_paces_to_the_wall_clock(cfg):
    with open_bus("sim://?realtime=1", cfg) as bus:
        assert bus.clock.realtime is True
        c = bus.clock
        w0 = time.perf_counter()               # before the anchor: the anchor's wall time is ≥ w0
        s0 = c.now()
        c.sleep_until(s0 + 0.01)               # anchors sim to wall
        c.sleep_until(c.now() + 0.2)
        # paced to an absolute schedule (a late wake-up is caught up, not added), so the invariant is
        # wall time since before the anchor ≥ sim time since the anchor, whatever the load
        assert time.perf_counter() - w0 >= (c.now() - s0) - 1e-6
        assert c.now() - s0 == pytest.approx(0.21, abs=1e-9)


def test_goals_are_held_between_writes(cfg):
    with open_bus("sim://", cfg) as bus:
        bus.torque(True)
        bus.write_goals([0.4, 0.3, -0.3])
        for t in (0.5, 1.0, 2.0):
            bus.clock.sleep_until(t)
            st = bus.read_state()
            assert st.positions == pytest.approx([0.4, 0.3, -0.3], abs=math.radians(0.5))


def test_reads_are_quantised_register_values(cfg):
    with open_bus("sim://", cfg) as bus:
        bus.torque(True)
        bus.write_goals([1.0, 0.0, 0.0])
        bus.clock.sleep_until(0.1)
        st = bus.read_state()
        fw = bus.world.servos[0]
        v_units = st.velocities[0] / VELOCITY_UNIT
        assert v_units == pytest.approx(round(v_units), abs=1e-9)
        assert round(v_units) == fw.reg("Present Velocity")
        assert abs(st.velocities[0] - bus.world.joint_velocities()[0]) <= VELOCITY_UNIT / 2 + 1e-9
        true_q = bus.world.joint_positions()[0]
        assert abs(st.positions[0] - true_q) <= math.pi / 4096 + 1e-9
        assert st.velocities[0] > 2.0             # a 57° step runs near no-load speed


def test_reads_go_through_the_registers(cfg):
    """Homing Offset shifts Present Position: the bus must read the register, not the physics."""
    with open_bus("sim://", cfg) as bus:
        p0 = bus.read_state().positions[2]
        bus.write_register(2, ct.HOMING_OFFSET, 100)      # Homing Offset +100 pulses (torque off)
        p1 = bus.read_state().positions[2]
        assert p1 - p0 == pytest.approx(100 * 2 * math.pi / 4096)


def test_configure_sets_position_limits_in_mode_3(cfg):
    with open_bus("sim://", cfg) as bus:
        bus.configure()
        j = cfg.joints[1]
        assert j.mode == 3
        assert bus.read_register(1, ct.MIN_POSITION_LIMIT) == bus._tick_lo[1]
        assert bus.read_register(1, ct.MAX_POSITION_LIMIT) == bus._tick_hi[1]
        assert bus.read_register(0, ct.OPERATING_MODE) == 4      # yaw is multi-turn


def test_torque_on_with_latched_fault_raises_servo_fault(cfg):
    with open_bus("sim://", cfg) as bus:
        bus.world.servos[2].latch_error(0x20)
        with pytest.raises(ServoFault) as e:
            bus.torque(True)
        assert e.value.servo_id == cfg.joints[2].id and e.value.bits == 0x20
        assert not bus.torque_enabled
        assert [fw.torque_enabled for fw in bus.world.servos] == [False, False, False]


def test_refused_register_write_names_the_reason(cfg):
    with open_bus("sim://", cfg) as bus:
        with pytest.raises(BusError, match="not simulated"):
            bus.write_register(0, ct.OPERATING_MODE, 1)
        with pytest.raises(InputError, match="does not fit"):
            bus.write_register(0, ct.LED, 300)


def test_watchdog_expiry_refuses_goals(cfg):
    with open_bus("sim://", cfg) as bus:
        bus.write_register(0, ct.BUS_WATCHDOG, 5)      # 100 ms
        bus.torque(True)
        bus.clock.sleep_until(bus.clock.now() + 0.3)        # no packet for 300 ms
        assert bus.world.servos[0].reg("Bus Watchdog") == -1
        with pytest.raises(BusError, match="Watchdog"):
            bus.write_goals([0.2, 0.0, 0.0])
        bus.write_register(0, ct.BUS_WATCHDOG, 0)
        bus.write_goals([0.2, 0.0, 0.0])


def test_overload_latch_through_the_bus(cfg):
    """A goal behind the hard stop stalls the servo: overload after overload_time, torque off."""
    with open_bus("sim://?overload_time=0.3", cfg) as bus:
        bus.write_register(1, ct.MAX_POSITION_LIMIT, 4095)   # allow 180° (hard stop at 140°)
        bus.torque(True)
        bus.write_register(1, ct.GOAL_POSITION, 2048 + 1900)
        bus.clock.sleep_until(0.5)
        assert bus.read_state().errors[1] == 0
        bus.clock.sleep_until(1.5)
        st = bus.read_state()
        assert st.errors[1] == 0x20
        assert bus.read_register(1, ct.TORQUE_ENABLE) == 0


def test_world_option_shares_a_world(cfg):
    w = World.from_config(cfg)
    with open_bus("sim://", cfg, world=w) as bus:
        assert bus.world is w
    with pytest.raises(InputError, match="world"):
        open_bus("sim://", cfg, world=object())
