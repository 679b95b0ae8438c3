"""DynamixelBus (``dxl://``) against the Protocol 2.0 emulator over its pseudo-terminal.

The emulator is a separate, byte-exact implementation of the servos: everything here goes
through a real pty, the SDK's PortHandler and the backend's own framing.
"""
from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from gimbalctl import control_table as ct
from gimbalctl.bus import open_bus
from gimbalctl.dxl import usb
from gimbalctl.dxl.bus import DynamixelBus
from gimbalctl.dxl.scan import parse_ids
from gimbalctl.cli import main
from gimbalctl.config import load_config, parse_config, resolve_config
from gimbalctl.errors import BusError, BusTimeoutError, ConfigError, InputError, LimitError, ServoFault
from gimbalctl.protocol2 import Inst, read_packet
from gimbalctl_sim.emulator import Emulator

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bus_contract import BusContract  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
#: Reply timeout for these tests. The default (≈4 ms, the SDK's rule for a 1 ms latency timer)
#: suits a host that owns its cores; here the emulator shares a loaded 2-core machine.
TEST_TIMEOUT_MS = 100


def url(emu: Emulator, query: str = "") -> str:
    """``dxl://<emulator pty>?timeout_ms=…&query``."""
    return f"dxl://{emu.port}?timeout_ms={TEST_TIMEOUT_MS}" + (f"&{query}" if query else "")


def _world(config):
    try:
        from gimbalctl_sim.world import World
    except ImportError:     # TEMP until sim/world.py lands: firmware models on rigid 1-DoF joints
        return _MiniWorld(config)
    return World.from_config(config)


class _MiniWorld:
    def __init__(self, config):
        from gimbalctl_sim.firmware import Firmware
        self.servos = [Firmware(j.servo, j.id) for j in config.joints]
        self.time, self.q, self.qd = 0.0, [0.0] * 3, [0.0] * 3
        for k, fw in enumerate(self.servos):
            fw.attach(lambda k=k: (self.time, self.q[k], self.qd[k]))

    def advance_to(self, t):
        dt = 0.001
        for _ in range(min(int((t - self.time) / dt), 2000)):
            for k, fw in enumerate(self.servos):
                tau = fw.tick(self.time, dt, self.q[k], self.qd[k])
                b = fw.back_emf_damping if fw.torque_enabled else 0.0
                self.qd[k] = (self.qd[k] + dt * tau / 0.002) / (1 + dt * b / 0.002)
                self.q[k] += dt * self.qd[k]
            self.time += dt


def _config_data(**joint_overrides: dict) -> dict:
    """The default config's text with per-joint overrides, e.g. ``yaw={"min_deg": -12000}``."""
    import tomllib
    data = tomllib.loads(resolve_config(None).read_text())
    for j in data["joints"]:
        j.update(joint_overrides.get(j["name"], {}))
    return data


pytestmark = pytest.mark.usefixtures("fast_thread_switch")


@pytest.fixture
def emu(config):
    with Emulator(config, world=_world(config)) as e:
        yield e


def reg(emu: Emulator, k: int, item: ct.Item, signed: bool | None = None) -> int:
    """A register of the emulated servo of joint ``k`` (read behind the protocol's back),
    signed as the item is unless ``signed`` says otherwise."""
    with emu.lock:
        err, data = emu.servos[k].read(item.address, item.size)
    assert err == 0
    return int.from_bytes(bytes(data), "little", signed=item.signed if signed is None else signed)


def set_reg(emu: Emulator, k: int, item: ct.Item, value: int) -> None:
    with emu.lock:
        assert emu.servos[k].write(item.address, item.encode(value)) == 0


def writes(log: list[bytes], eeprom_only: bool = False) -> list[tuple[int, int, bytes]]:
    """(id, address, data) of every Write instruction in a recorded tx log."""
    out = []
    for raw in log:
        pkt, _ = read_packet(raw)
        if pkt is not None and pkt.instruction == Inst.WRITE:
            address = pkt.params[0] | pkt.params[1] << 8
            if not eeprom_only or address < 64:
                out.append((pkt.id, address, bytes(pkt.params[2:])))
    return out


def make_bus(emu: Emulator, config, **options) -> DynamixelBus:
    """An unopened bus on the emulator whose every sent packet is recorded in ``bus.port.tx_log``."""
    bus = DynamixelBus(config, path=emu.port, **{"timeout_ms": TEST_TIMEOUT_MS, **options})
    bus.port.tx_log = []
    return bus


# --------------------------------------------------------------------------- the contract

class TestDxlContract(BusContract):
    """The backend-independent ServoBus contract on ``dxl://<emulator pty>``."""

    # test_velocity_reported_while_moving wants (goal − q)·v > 0.3 rad²/s 30 ms into a STEP move;
    # with the default 8° step the simulated XM430 reaches 2.11–2.16 rad/s there (0.29–0.30):
    # a coin toss on the wall clock. A 10° step keeps the same physics with margin.
    STEP = math.radians(10.0)

    @pytest.fixture
    def bus(self, emu, config):
        self.emu = emu
        b = open_bus(url(emu, "baud=4000000"), config)
        yield b
        b.close()

    def latch_fault(self, bus, joint, bits):
        self.emu.inject(f"hwerror:id={bus.config.joints[joint].id}:bits={bits}")


class TestDxlContractSyncRead(TestDxlContract):
    """The same on the yaw-roll-pitch layout, with plain Sync Read (the path for firmware < 45)."""

    @pytest.fixture
    def bus(self):
        cfg = load_config(resolve_config("yaw-roll-pitch"))
        with Emulator(cfg, world=_world(cfg)) as emu:
            self.emu = emu
            b = open_bus(url(emu, "read=sync"), cfg)
            assert not b.fast_read
            yield b
            b.close()


# --------------------------------------------------------------------------- start-up

def test_startup_pings_configures_arms_watchdog_and_reads_positions(emu, config):
    with open_bus(url(emu, "baud=4000000"), config) as bus:
        assert [s.id for s in bus.servos] == [1, 2, 3]
        assert all(s.model == "XM430-W350" and s.firmware >= 45 for s in bus.servos)
        assert bus.fast_read
        # EEPROM now matches the config: mode 4 for the multi-turn yaw, 3 elsewhere, RDT 0,
        # position limits = the joint limits in ticks
        assert [reg(emu, k, ct.OPERATING_MODE) for k in range(3)] == [4, 3, 3]
        assert [reg(emu, k, ct.RETURN_DELAY_TIME) for k in range(3)] == [0, 0, 0]
        assert [reg(emu, k, ct.DRIVE_MODE) for k in range(3)] == [0, 0, 0]
        assert reg(emu, 1, ct.MIN_POSITION_LIMIT) == 2048 - 512      # pitch -45°
        assert reg(emu, 1, ct.MAX_POSITION_LIMIT) == 2048 + 1536     # pitch +135°
        assert reg(emu, 2, ct.MIN_POSITION_LIMIT) == 1024            # roll -90°
        assert reg(emu, 2, ct.MAX_POSITION_LIMIT) == 3072            # roll +90°
        # bus watchdog armed: 100 ms = 5 × 20 ms
        assert [reg(emu, k, ct.BUS_WATCHDOG) for k in range(3)] == [5, 5, 5]
        assert bus.initial_positions == tuple(reg(emu, k, ct.PRESENT_POSITION) for k in range(3))
        assert not any(reg(emu, k, ct.TORQUE_ENABLE) for k in range(3))
        # the SDK's packet timeouts are sized from the latency timer we asked for (1 ms)
        from dynamixel_sdk import port_handler
        assert port_handler.LATENCY_TIMER == config.bus.latency_timer_ms == 1
    # closed with torque off: the watchdog is disarmed again (it would trip on the next power-up use)
    assert [reg(emu, k, ct.BUS_WATCHDOG) for k in range(3)] == [0, 0, 0]


def test_eeprom_written_only_where_it_differs(emu, config):
    bus = make_bus(emu, config)
    with bus:
        first = writes(bus.port.tx_log, eeprom_only=True)
    # (a write whose status came late is sent again: compare as sets)
    assert first and set(first) == {(i, a, v.to_bytes(4 if a >= 48 else 1, "little"))
                                    for i, a, v in bus.eeprom_writes}
    bus = make_bus(emu, config)
    with bus:
        pass
    assert bus.eeprom_writes == [] and writes(bus.port.tx_log, eeprom_only=True) == []
    set_reg(emu, 1, ct.RETURN_DELAY_TIME, 250)       # one item drifts: one write
    bus = make_bus(emu, config)
    with bus:
        pass
    assert set(writes(bus.port.tx_log, eeprom_only=True)) == {(2, ct.RETURN_DELAY_TIME.address, b"\x00")}


def test_eeprom_is_written_with_torque_off(emu, config):
    with open_bus(url(emu), config):
        pass
    set_reg(emu, 2, ct.RETURN_DELAY_TIME, 100)
    set_reg(emu, 2, ct.TORQUE_ENABLE, 1)             # left on by someone: EEPROM is locked
    bus = make_bus(emu, config)
    with bus:
        w = writes(bus.port.tx_log)
        assert w.index((3, ct.TORQUE_ENABLE.address, b"\x00")) < w.index((3, ct.RETURN_DELAY_TIME.address, b"\x00"))
        assert reg(emu, 2, ct.RETURN_DELAY_TIME) == 0


def test_missing_servo_is_named_and_nothing_moves(emu, config):
    text = _config_data(roll={"id": 9})
    cfg = parse_config(text, "missing.toml")
    bus = make_bus(emu, cfg, retries=0)
    with pytest.raises(BusTimeoutError) as ei:
        bus.open()
    assert ei.value.servo_id == 9
    assert "servo 9" in str(ei.value) and "roll" in str(ei.value)
    assert writes(bus.port.tx_log) == []                  # not one write reached any servo
    assert not bus.is_open


def test_wrong_model_is_a_clear_error(emu):
    cfg = parse_config(_config_data(pitch={"servo": "XL430-W250"}), "wrong.toml")
    bus = make_bus(emu, cfg)
    with pytest.raises(ConfigError) as ei:
        bus.open()
    msg = str(ei.value)
    for part in ("servo 2", "pitch", "XM430-W350", "1020", "XL430-W250", "1060", "wrong.toml"):
        assert part in msg
    assert writes(bus.port.tx_log) == []


# --------------------------------------------------------------------------- the wire

def test_goal_with_ff_ff_fd_goes_out_stuffed(emu):
    # −131073 = FF FF FD FF: a legal multi-turn goal (−32.5 turns) in extended position mode
    cfg = parse_config(_config_data(yaw={"min_deg": -12000, "max_deg": 12000}), "wide.toml")
    q = (-131073 - 2048) * 2 * math.pi / 4096
    with open_bus(url(emu), cfg) as bus:
        assert reg(emu, 0, ct.OPERATING_MODE) == 4
        bus.port.tx_log = []
        bus.write_goals([q, 0.0, 0.0])
        (raw,) = bus.port.tx_log
        assert b"\xff\xff\xfd\xfd\xff" in raw[7:]          # stuffed inside the packet …
        assert raw[5] | raw[6] << 8 == len(raw) - 7         # … with LEN counting the extra byte
        pkt, n = read_packet(raw)                           # CRC over the stuffed bytes
        assert n == len(raw) and pkt.instruction == Inst.SYNC_WRITE
        assert struct.unpack_from("<i", pkt.params, 5)[0] == -131073
        time.sleep(0.01)
        assert reg(emu, 0, ct.GOAL_POSITION) == -131073
        # and a register write of the same bytes, read back through a stuffed status packet
        bus.write_register(0, ct.HOMING_OFFSET, -131073)
        assert b"\xff\xff\xfd\xfd\xff" in bus.port.tx_log[-1]
        assert bus.read_register(0, ct.HOMING_OFFSET) == -131073
        assert reg(emu, 0, ct.HOMING_OFFSET) == -131073


def test_cycle_is_one_sync_write_and_one_fast_sync_read(emu, config):
    with open_bus(url(emu), config) as bus:
        bus.port.tx_log = []
        bus.write_goals([0.1, 0.2, -0.3])
        st = bus.read_state()
        insts = [read_packet(p)[0].instruction for p in bus.port.tx_log]
        assert insts == [Inst.SYNC_WRITE, Inst.FAST_SYNC_READ]
        assert [reg(emu, k, ct.GOAL_POSITION) for k in range(3)] == [2048 + 65, 2048 + 130, 2048 - 196]
        want = tuple((reg(emu, k, ct.PRESENT_POSITION) - 2048) * 2 * math.pi / 4096 for k in range(3))
        assert max(abs(a - b) for a, b in zip(st.positions, want)) < 0.05   # it moves on (torque off)
        assert st.errors == (0, 0, 0)


def test_plain_sync_read_for_old_firmware(emu, config):
    with emu.lock:
        for fw in emu.servos:
            fw.regs[ct.FIRMWARE_VERSION.address] = 44                # no Fast Sync Read before 45
    with open_bus(url(emu), config) as bus:
        assert not bus.fast_read
        bus.port.tx_log = []
        st = bus.read_state()
        assert [read_packet(p)[0].instruction for p in bus.port.tx_log] == [Inst.SYNC_READ]
        assert st.positions == tuple((reg(emu, k, ct.PRESENT_POSITION) - 2048) * 2 * math.pi / 4096
                                     for k in range(3))


# --------------------------------------------------------------------------- faults

def test_hardware_error_is_reported_with_its_bits(emu, config):
    with open_bus(url(emu), config) as bus:
        assert bus.read_state().errors == (0, 0, 0)
        emu.inject("hwerror:id=2:bits=0x24")
        st = bus.read_state()
        assert st.errors == (0, 0x24, 0)
        with pytest.raises(ServoFault) as ei:       # how the controller turns it into an error
            for j, e in zip(config.joints, st.errors):
                if e:
                    raise ServoFault(servo_id=j.id, bits=e, joint=j.name)
        assert ei.value.names == ["overheating", "overload"]
        with pytest.raises(ServoFault) as ei:                # torque-on refuses a latched servo
            bus.torque(True)
        assert (ei.value.servo_id, ei.value.bits, ei.value.joint) == (2, 0x24, "pitch")
        assert [reg(emu, k, ct.TORQUE_ENABLE) for k in range(3)] == [0, 0, 0]
        bus.reboot([1])                                     # the only way to clear it
        assert bus.read_state().errors == (0, 0, 0)


def test_automatic_recovery_reboots_and_resumes_then_gives_up(emu, config):
    with open_bus(url(emu, "recover=1&recover_interval_s=60"), config) as bus:
        bus.write_goals([0.0, 0.1, 0.0])
        bus.torque(True)
        bus.write_register("roll", ct.PROFILE_VELOCITY, 123)     # a RAM setting to restore
        emu.inject("hwerror:id=3:bits=0x20")
        st = bus.read_state()
        assert st.errors == (0, 0, 0)
        assert [(sid, bits) for _, sid, bits in bus.recoveries] == [(3, 0x20)]
        assert reg(emu, 2, ct.HARDWARE_ERROR_STATUS) == 0
        assert reg(emu, 2, ct.TORQUE_ENABLE) == 1                 # back on, from where it was
        assert reg(emu, 2, ct.PROFILE_VELOCITY) == 123
        assert reg(emu, 2, ct.BUS_WATCHDOG) == 5
        emu.inject(f"hwerror:id=3:bits=0x04:at={emu.elapsed():.3f}")
        with pytest.raises(ServoFault) as ei:                          # twice within the interval
            bus.read_state()
        assert ei.value.servo_id == 3 and ei.value.bits == 0x04
    assert all(reg(emu, k, ct.TORQUE_ENABLE) == 0 for k in range(3))


def test_dropped_and_corrupt_replies_are_retried(emu, config):
    with open_bus(url(emu), config) as bus:
        for fault in ("drop:id=2:count=1", "crc:id=3:count=1"):
            emu.inject(fault)
            bus.port.tx_log = []
            st = bus.read_state()
            assert st.errors == (0, 0, 0)
            assert [read_packet(p)[0].instruction for p in bus.port.tx_log] == [Inst.FAST_SYNC_READ] * 2


def test_silent_servo_raises_timeout_naming_it_never_zero(emu, config):
    with open_bus(url(emu, "retries=1"), config) as bus:
        emu.inject("disconnect:id=3")
        with pytest.raises(BusTimeoutError) as ei:
            bus.read_state()
        assert ei.value.servo_id == 3 and "servo 3" in str(ei.value)
        with pytest.raises(BusTimeoutError) as ei:
            bus.read_register("roll", ct.PRESENT_TEMPERATURE)
        assert ei.value.servo_id == 3
        assert bus.read_register("pitch", ct.PRESENT_TEMPERATURE) > 0


def test_torque_off_after_an_exception_inside_with(emu, config):
    with pytest.raises(RuntimeError):
        with open_bus(url(emu), config) as bus:
            bus.torque(True)
            assert [reg(emu, k, ct.TORQUE_ENABLE) for k in range(3)] == [1, 1, 1]
            raise RuntimeError("boom")
    assert [reg(emu, k, ct.TORQUE_ENABLE) for k in range(3)] == [0, 0, 0]
    assert not bus.is_open


def test_torque_on_holds_where_the_servos_are(emu, config):
    with open_bus(url(emu), config) as bus:
        bus.torque(True)             # no goal written yet: it holds the present position
        for k in range(3):
            assert abs(reg(emu, k, ct.GOAL_POSITION) - reg(emu, k, ct.PRESENT_POSITION)) <= 3
            assert abs(reg(emu, k, ct.GOAL_POSITION) - bus.initial_positions[k]) <= 20


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_switches_torque_off(emu, sig):
    child = textwrap.dedent(f"""
        import sys, time
        from gimbalctl.bus import open_bus
        from gimbalctl.config import load_config, resolve_config
        bus = open_bus("dxl://{emu.port}?timeout_ms={TEST_TIMEOUT_MS}", load_config(resolve_config(None)))
        bus.torque(True)
        print("on", flush=True)
        while True:                       # a controller streaming goals
            bus.write_goals([0.0, 0.0, 0.0]); bus.read_state(); time.sleep(0.005)
    """)
    p = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=REPO)
    try:
        assert p.stdout.readline().strip() == "on", p.stderr.read()
        assert [reg(emu, k, ct.TORQUE_ENABLE) for k in range(3)] == [1, 1, 1]
        p.send_signal(sig)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    assert [reg(emu, k, ct.TORQUE_ENABLE) for k in range(3)] == [0, 0, 0]


def test_ctrl_c_during_torque_off_does_not_cut_it_short(emu, config):
    bus = open_bus(url(emu), config)
    bus.torque(True)
    real_write = bus.port.write_item
    fired = []

    def write_item(sid, item, value, retries=None):
        if item == ct.TORQUE_ENABLE and value == 0:
            fired.append(sid)
            os.kill(os.getpid(), signal.SIGINT)        # Ctrl-C, again and again, while torque goes off
        return real_write(sid, item, value, retries)
    bus.port.write_item = write_item
    with pytest.raises(KeyboardInterrupt):
        bus.close()
    assert fired[:3] == [1, 2, 3]
    assert [reg(emu, k, ct.TORQUE_ENABLE) for k in range(3)] == [0, 0, 0]


def test_torque_on_refuses_a_joint_outside_its_limits(emu, config):
    with open_bus(url(emu), config) as bus:
        bus.write_register("roll", ct.HOMING_OFFSET, 1400)   # roll now reads ≈ +123°
        with pytest.raises(LimitError, match="roll"):
            bus.torque(True)
        assert [reg(emu, k, ct.TORQUE_ENABLE) for k in range(3)] == [0, 0, 0]


def test_bus_watchdog_stops_a_silent_host_and_is_rearmed(emu, config):
    with open_bus(url(emu), config) as bus:
        bus.torque(True)
        st = bus.read_state()
        time.sleep(0.3)           # the host goes quiet for longer than the 100 ms watchdog
        assert reg(emu, 0, ct.BUS_WATCHDOG, signed=False) == 0xFF       # expired: −1
        goal = [st.positions[0] + 0.05, st.positions[1], st.positions[2]]
        bus.write_goals(goal)     # re-arms first, so the goal is taken
        time.sleep(0.01)
        assert [reg(emu, k, ct.BUS_WATCHDOG) for k in range(3)] == [5, 5, 5]
        assert reg(emu, 0, ct.GOAL_POSITION) == round(2048 + goal[0] * 4096 / (2 * math.pi))


# --------------------------------------------------------------------------- options and set-up

def test_bad_options_are_input_errors(emu, config):
    with pytest.raises(InputError, match="frobnicate"):
        DynamixelBus(config, path=emu.port, frobnicate="1")
    with pytest.raises(InputError, match="4500000"):
        DynamixelBus(config, path=emu.port, baud="4500000")
    with pytest.raises(InputError, match="retries"):
        DynamixelBus(config, path=emu.port, retries="many")
    with pytest.raises(BusError, match="/dev/no-such-port") as ei:
        open_bus("dxl:///dev/no-such-port", config)
    assert "serial ports here" in str(ei.value) or "no USB serial adapter" in str(ei.value)


def test_watchdog_outlasts_a_slow_control_period(emu):
    data = _config_data()
    data["bus"]["rate_hz"] = 10.0                     # 100 ms between goals: a 100 ms watchdog would trip
    with open_bus(url(emu), parse_config(data, "slow.toml")) as bus:
        assert bus.watchdog_ms == 300
        assert [reg(emu, k, ct.BUS_WATCHDOG) for k in range(3)] == [15, 15, 15]


def test_latency_timer_set_via_sysfs(tmp_path, monkeypatch):
    root = tmp_path / "usb-serial"
    (root / "ttyUSB7").mkdir(parents=True)
    f = root / "ttyUSB7" / "latency_timer"
    f.write_text("16\n")
    monkeypatch.setattr(usb, "SYSFS_USB_SERIAL", root)
    assert usb.set_latency_timer("/dev/ttyUSB7", 1) == (1, "")
    assert f.read_text().strip() == "1"
    ms, note = usb.set_latency_timer("/dev/ttyUSB8", 1)        # an FTDI name without the file
    assert ms is None and "latency timer" in note
    assert usb.set_latency_timer("/dev/pts/3", 1) == (None, "")  # a pty has none: nothing to say


def test_latency_timer_note_says_how_when_it_cannot(tmp_path, monkeypatch):
    root = tmp_path / "usb-serial"
    (root / "ttyUSB0").mkdir(parents=True)
    (root / "ttyUSB0" / "latency_timer").write_text("16\n")
    monkeypatch.setattr(usb, "SYSFS_USB_SERIAL", root)

    def refuse(self, *a, **k):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(Path, "write_text", refuse)
    ms, note = usb.set_latency_timer("/dev/ttyUSB0", 1)
    assert ms == 16 and "sudo tee" in note and "udev" in note and "Permission denied" in note


def test_parse_ids():
    assert parse_ids("1-3,7, 10-11") == [1, 2, 3, 7, 10, 11]
    for bad in ("3-1", "x", "300", ""):
        with pytest.raises(InputError):
            parse_ids(bad)


# --------------------------------------------------------------------------- CLI

def test_scan_prints_the_servos(emu, capsys):
    assert main(["scan", "--port", emu.port, "--baud", "4000000", "--ids", "0-12"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["baud", "id", "model", "number", "firmware"]
    rows = [line.split() for line in out[1:]]
    assert [r[1] for r in rows] == ["1", "2", "3"]
    assert all(r[0] == "4000000" and r[2] == "XM430-W350" and r[3] == "1020" for r in rows)


def test_scan_broadcast_finds_the_same(emu, capsys):
    assert main(["scan", "--port", f"dxl://{emu.port}?baud=4000000", "--method", "broadcast"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    assert [(r[0], r[1], r[2]) for r in rows] == [("4000000", str(i), "XM430-W350") for i in (1, 2, 3)]


def test_scan_nothing_found_exits_1(emu, capsys):
    assert main(["scan", "--port", emu.port, "--baud", "57600", "--ids", "20-25"]) == 1
    assert "no servos" in capsys.readouterr().err


def test_status_prints_each_joint(emu, capsys):
    emu.inject("hwerror:id=3:bits=0x20")
    set_reg(emu, 1, ct.RETURN_DELAY_TIME, 250)
    assert main(["status", "--bus", url(emu)]) == 1      # a hardware error: exit 1
    out = capsys.readouterr()
    lines = out.out.splitlines()
    rows = {line.split()[0]: line.split() for line in lines[2:]}
    assert set(rows) == {"yaw", "pitch", "roll"}
    assert rows["yaw"][2] == "XM430-W350" and rows["yaw"][4] == "off"
    assert "overload" in rows["roll"][-1] and rows["pitch"][-1] == "none"
    assert float(rows["pitch"][8]) == reg(emu, 1, ct.PRESENT_INPUT_VOLTAGE, signed=False) / 10
    assert "hardware error" in out.err
    assert reg(emu, 1, ct.RETURN_DELAY_TIME) == 250    # status changes nothing
