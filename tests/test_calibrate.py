"""calibrate on the simulator: offsets, a reversed joint, a wrap inside the travel; the config it writes."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

import gimbalctl
from gimbalctl import control_table as ct
from gimbalctl import so3
from gimbalctl.bus import open_bus
from gimbalctl.calibrate import calibrate, check_calibration, rewrite_config
from gimbalctl.cli import main
from gimbalctl.controller import Controller, ControllerOptions, quat_angle_scalar
from gimbalctl.errors import ConfigError, InputError
from gimbalctl.kinematics import load_gimbal

CFG, GIMBAL = load_gimbal(None)
# the real mounting: yaw 30° off, pitch 150° off (its travel 100..290° crosses the encoder's wrap at
# 180°), roll 20° off and reversed
MOUNT = "mount_zero_deg.yaw=30&mount_zero_deg.pitch=150&mount_zero_deg.roll=-20&mount_direction.roll=-1"
STOPS = {"yaw": (-545, 545), "pitch": (-50, 140), "roll": (-95, 95)}       # the MJCF's hard stops, geometric


def _calibrated(tmp_path: Path, query: str = MOUNT, before=None):
    bus = open_bus("sim://?" + query, CFG)
    if before is not None:
        before(bus)
    cals = calibrate(bus, CFG, say=lambda s: None)
    out = tmp_path / "cal.toml"
    out.write_text(rewrite_config(Path(CFG.source).read_text(), cals))
    return bus, cals, load_gimbal(out)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    bus, cals, new = _calibrated(tmp_path_factory.mktemp("cal"))
    yield bus, cals, new
    bus.close()


def test_direction_zero_and_range_match_the_mounting(calibrated) -> None:
    bus, cals, (cfg, _) = calibrated
    c = {x.name: x for x in cals}
    assert [c[n].direction for n in ("yaw", "pitch", "roll")] == [1, 1, -1]
    for j in cfg.joints:                     # the new limits, as geometric angles: 3° inside the stops
        th = sorted(j.direction * (x - j.zero) for x in (j.min, j.max))
        lo, hi = STOPS[j.name]
        assert math.degrees(th[0]) == pytest.approx(lo + 3, abs=0.5), j.name
        assert math.degrees(th[1]) == pytest.approx(hi - 3, abs=0.5), j.name
    # pitch: position mode, the offset chosen from the measured travel puts the wrap outside it
    p = cfg.joint("pitch")
    assert p.mode == 3 and p.homing_offset == c["pitch"].homing_offset != 0
    assert -math.pi < p.min < p.max < math.pi
    assert cfg.joint("yaw").mode == 4 and cfg.joint("yaw").homing_offset == 0
    # extended mode reads below zero as negative (signed), not 2^32 − n
    assert math.degrees(c["yaw"].stop_lo) == pytest.approx(30 - 545, abs=0.5)


def test_the_calibrated_config_points_level_and_reaches_its_limits(calibrated) -> None:
    bus, _, (cfg, gimbal) = calibrated
    with open_bus("sim://", cfg, world=bus.world) as b2:
        check_calibration(b2, cfg)
        ctl = Controller(b2, gimbal, ControllerOptions(stop="hold"))
        ctl.run_joints(gimbal.solve_quat((1.0, 0.0, 0.0, 0.0), None))
        b2.clock.sleep_until(b2.clock.now() + 0.5)          # arrived and settled
        level = tuple(b2.world.payload_quat())
        assert math.degrees(quat_angle_scalar(level, (1.0, 0.0, 0.0, 0.0))) < 0.5
        # at the pitch limit the model (the new config's FK) and the real payload agree
        q = (cfg.joint("yaw").zero + 0.5, cfg.joint("pitch").max, cfg.joint("roll").zero - 0.3)
        ctl.run_joints(q)
        b2.clock.sleep_until(b2.clock.now() + 0.5)
        real = tuple(b2.world.payload_quat())
        assert math.degrees(quat_angle_scalar(real, gimbal.fk_quat_scalar(q))) < 0.5
        assert math.degrees(cfg.joint("pitch").max - cfg.joint("pitch").zero) == pytest.approx(137.0, abs=0.5)


def test_a_previous_reverse_bit_and_homing_offset_change_nothing(tmp_path: Path, calibrated) -> None:
    _, clean, _ = calibrated

    def dirty(bus):
        for i in range(3):
            bus.write_register(i, ct.DRIVE_MODE, 1)
            bus.write_register(i, ct.HOMING_OFFSET, -700 + 400 * i)
    bus, cals, _ = _calibrated(tmp_path, before=dirty)
    bus.close()
    for a, b in zip(clean, cals):
        assert (a.direction, a.mode) == (b.direction, b.mode)
        assert a.homing_offset == pytest.approx(b.homing_offset, abs=3)
        for x, y in ((a.zero, b.zero), (a.min, b.min), (a.max, b.max)):
            assert math.degrees(abs(x - y)) < 0.3


def test_next_connect_refuses_servos_that_no_longer_match(calibrated, tmp_path: Path) -> None:
    from gimbalctl_sim.emulator import Emulator
    bus, _, (cfg, _) = calibrated
    with Emulator(CFG) as emu:                     # servos with factory EEPROM (not the config's offsets)
        with pytest.raises(ConfigError, match=r"joint pitch\) has Homing Offset 0, the config was calibrated"):
            gimbalctl.connect(f"dxl://{emu.port}?timeout_ms=100", cfg.source)
    with open_bus("sim://", cfg, world=bus.world) as b2:
        b2.torque(False)
        b2.write_register("roll", ct.HOMING_OFFSET, cfg.joint("roll").homing_offset + 7)
        with pytest.raises(ConfigError, match="roll"):
            check_calibration(b2, cfg)
        b2.write_register("roll", ct.HOMING_OFFSET, cfg.joint("roll").homing_offset)


def test_interactive_flow_with_the_user_moving_the_joints(tmp_path: Path) -> None:
    with open_bus("sim://?" + MOUNT, CFG) as bus:
        w = bus.world
        mount = [(j.zero, j.direction) for j in w.config.joints]

        def place(theta_deg):
            w.set_joint_positions([z + d * math.radians(t) for (z, d), t in zip(mount, theta_deg)])

        steps = iter([lambda: place((0, 0, 0)),            # the reference pose
                      lambda: place((20, 0, 0)), lambda: place((0, 0, 0)),
                      lambda: place((0, 20, 0)), lambda: place((0, 0, 0)),
                      lambda: place((0, 0, 20)), lambda: place((0, 0, 0))])
        prompts: list[str] = []

        def ask(text):
            prompts.append(text)
            next(steps)()
        sweeps = {0: iter([(-545, 0, 0), (545, 0, 0), (0, 0, 0)]), 1: iter([(0, -50, 0), (0, 140, 0), (0, 0, 0)]),
                  2: iter([(0, 0, -95), (0, 0, 95), (0, 0, 0)])}
        joint = [0]

        def entered():
            try:
                place(next(sweeps[joint[0]]))
                return False
            except StopIteration:
                joint[0] += 1
                return True
        cals = calibrate(bus, CFG, interactive=True, ask=ask, entered=entered, say=lambda s: None)
    assert "reference pose" in prompts[0]
    c = {x.name: x for x in cals}
    assert [c[n].direction for n in ("yaw", "pitch", "roll")] == [1, 1, -1]
    assert math.degrees(c["pitch"].max - c["pitch"].min) == pytest.approx(190 - 6, abs=0.2)
    assert math.degrees(c["pitch"].direction * (c["pitch"].max - c["pitch"].zero)) == pytest.approx(137, abs=0.2)


def test_cli_calibrate(tmp_path: Path, capsys) -> None:
    out = tmp_path / "c.toml"
    assert main(["calibrate", "--non-interactive", "--bus", "sim://?mount_direction.pitch=-1", "-o", str(out)]) == 0
    text = out.read_text()
    assert "homing_offset" in text and "[orientations.home]" in text
    cfg, _ = load_gimbal(out)
    assert cfg.joint("pitch").direction == -1
    assert "checked against the servos" in capsys.readouterr().out
    assert main(["calibrate", "--bus", "sim://", "-o", str(out), "--margin-deg", "50"]) == 2


def test_non_interactive_needs_an_attitude_reference(config) -> None:
    from gimbalctl_sim.emulator import Emulator
    with Emulator(config) as emu, open_bus(f"dxl://{emu.port}?timeout_ms=100", config) as bus:
        with pytest.raises(InputError, match="interactively"):
            calibrate(bus, config, say=lambda s: None)


def test_a_config_calibrated_on_sim_is_usable_there_and_points_level(tmp_path: Path, capsys,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """Each sim:// command starts a fresh simulator: it takes the calibrated Homing Offsets from the config
    (the EEPROM a real servo keeps), and the file names the simulated gimbal it was measured on."""
    monkeypatch.delenv("GIMBALCTL_BUS", raising=False)
    out = tmp_path / "c.toml"
    url = "sim://?mount_zero_deg.pitch=150&mount_direction.roll=-1"
    assert main(["calibrate", "--non-interactive", "--bus", url, "-o", str(out)]) == 0
    cfg, _ = load_gimbal(out)
    assert cfg.bus.url == url and cfg.joint("pitch").homing_offset != 0
    assert main(["point", "--config", str(out), "--euler", "ZYX:0,0,0"]) == 0
    capsys.readouterr()
    with gimbalctl.connect(config=str(out)) as s:            # the file's own [bus] url: the same gimbal
        for e in ((0.0, 0.0, 0.0), (20.0, 120.0, -30.0)):
            s.point(euler=e, seq="ZYX", degrees=True)
            s.bus.clock.sleep_until(s.bus.clock.now() + 0.3)
            want = so3.scalar.euler_to_quat(tuple(math.radians(x) for x in e), "ZYX")
            assert math.degrees(quat_angle_scalar(tuple(s.bus.world.payload_quat()), want)) < 0.5, e
    # the same for the shipped sim:// (the pitch offset then makes its −50..140° travel −95..95°)
    assert main(["calibrate", "--non-interactive", "-o", str(out)]) == 0
    cfg, _ = load_gimbal(out)
    p = cfg.joint("pitch")
    assert cfg.bus.url == "sim://" and p.homing_offset == -512
    assert math.degrees(p.zero) == pytest.approx(-45.0, abs=0.1)            # level: the shaft at 0, read −45°
    assert [math.degrees(p.direction * (x - p.zero)) for x in (p.min, p.max)] == \
        pytest.approx([-47.0, 137.0], abs=0.3)                              # 3° inside the −50..140° stops
    with gimbalctl.connect(config=str(out)) as s:
        s.point(euler=(0.0, 0.0, 0.0), seq="ZYX", degrees=True)
        s.bus.clock.sleep_until(s.bus.clock.now() + 0.3)
        assert math.degrees(quat_angle_scalar(tuple(s.bus.world.payload_quat()), (1.0, 0.0, 0.0, 0.0))) < 0.5


def test_rewrite_bus_url() -> None:
    from gimbalctl.calibrate import rewrite_bus_url
    t = '[gimbal]\nname = "x"\n\n[bus]\nurl = "sim://"   # old\nbaud = 1\n'
    assert 'url = "sim://?payload_mass=1"\nbaud = 1' in rewrite_bus_url(t, "sim://?payload_mass=1")
    assert rewrite_bus_url('[bus]\nbaud = 1\n', "sim://?a=1").startswith('[bus]\nurl = "sim://?a=1"\nbaud = 1')
    assert rewrite_bus_url('[gimbal]\nname = "x"\n', "sim://").endswith('\n[bus]\nurl = "sim://"\n')
