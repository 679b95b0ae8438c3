"""gimbalctl doctor against the emulator with settings made wrong on purpose, and a fake sysfs tree."""
from __future__ import annotations

from pathlib import Path

import pytest

from gimbalctl import control_table as ct
from gimbalctl.cli import main
from gimbalctl.doctor import Doctor, latency_finding
from gimbalctl.dxl import usb
from gimbalctl.errors import InputError
from gimbalctl_sim.emulator import Emulator
from gimbalctl_sim.variants import apply_settings, parse_settings, with_servos
from gimbalctl_sim.world import World

pytestmark = pytest.mark.usefixtures("fast_thread_switch")
TIMEOUT = "timeout_ms=100"


def _emulator(config, settings=(), servos=()):
    emulated = with_servos(config, list(servos))
    world = World.from_config(emulated)
    emu = Emulator(emulated, world=world)
    apply_settings(world, parse_settings(list(settings), [j.id for j in config.joints]))
    return emu


def _by_check(findings):
    return {f.check: f for f in findings}


def _reg(emu, sid, item):
    fw = {f.id: f for f in emu.servos}[sid]
    return fw.reg(item.name)


def test_wrong_settings_are_found_and_say_how_to_fix(config) -> None:
    wrong = ["*:return_delay_time=0", "2:return_delay_time=250", "3:drive_mode=1", "3:operating_mode=4",
             "1:homing_offset=100", "3:min_position_limit=1500"]
    with _emulator(config, wrong, ["2=XL430-W250"]) as emu:
        doc = Doctor(config, f"dxl://{emu.port}?{TIMEOUT}")
        f = _by_check(doc.run())
        assert f["pitch (id 2) model"].status == "problem"
        assert "XL430-W250" in f["pitch (id 2) model"].what and "joints[1].servo" in f["pitch (id 2) model"].how
        assert f["yaw (id 1) return delay time"].status == "ok"
        assert f["roll (id 3) drive mode"].status == "problem" and "reverse" in f["roll (id 3) drive mode"].what
        assert f["roll (id 3) operating mode"].status == "problem"
        assert "extended position" in f["roll (id 3) operating mode"].what
        assert f["yaw (id 1) homing offset"].status == "warn" and "8.8°" in f["yaw (id 1) homing offset"].what
        lim = f["roll (id 3) EEPROM position limits"]
        assert lim.status == "problem" and "refused" in lim.what       # narrower than the config's
        assert f["round trip"].status == "ok" and doc.round_trip_ms is not None and doc.cycle_ms is not None
        assert doc.worst == "problem"
        # nothing was changed by looking
        assert _reg(emu, 3, ct.DRIVE_MODE) == 1 and _reg(emu, 1, ct.HOMING_OFFSET) == 100


def test_return_delay_is_a_problem_and_fix_asks_before_eeprom(config) -> None:
    with _emulator(config, ["*:return_delay_time=0", "2:return_delay_time=250"]) as emu:
        u = f"dxl://{emu.port}?{TIMEOUT}"
        doc = Doctor(config, u)
        f = _by_check(doc.run())
        rd = f["pitch (id 2) return delay time"]
        assert rd.status == "problem" and "500 µs" in rd.what and rd.eeprom
        asked = []
        Doctor(config, u).run(fix=True, confirm=lambda q: asked.append(q) or False)
        assert asked and "Return Delay Time" in asked[0]
        assert _reg(emu, 2, ct.RETURN_DELAY_TIME) == 250           # said no: unchanged
        # torque on: --fix switches it off before writing EEPROM (which torque on would refuse)
        fw2 = {x.id: x for x in emu.servos}[2]
        fw2.write_value(ct.TORQUE_ENABLE.address, 1)
        doc = Doctor(config, u)
        after = _by_check(doc.run(fix=True, confirm=lambda q: True))
        assert _reg(emu, 2, ct.RETURN_DELAY_TIME) == 0 and not fw2.torque_enabled
        assert after["pitch (id 2) return delay time"].status == "ok"
        assert any("Return Delay Time = 0" in n for n in doc.fixed)
        # the fix touched only what it named
        assert _reg(emu, 1, ct.RETURN_DELAY_TIME) == 0 and _reg(emu, 2, ct.OPERATING_MODE) == 3


def test_cli_doctor_exit_codes_and_fix_yes(config, capsys) -> None:
    with _emulator(config, ["*:return_delay_time=0", "3:drive_mode=1"]) as emu:
        u = f"dxl://{emu.port}?{TIMEOUT}"
        assert main(["doctor", "--bus", u]) == 1
        out = capsys.readouterr().out
        assert "PROBLEM roll (id 3) drive mode" in out and "--fix" in out
        assert main(["doctor", "--bus", u, "--fix", "--yes"]) == 0
        out = capsys.readouterr().out
        assert "fixed: servo 3: Drive Mode = 0" in out
        assert _reg(emu, 3, ct.DRIVE_MODE) == 0
    assert main(["doctor", "--bus", "sim://"]) == 2
    assert "dxl://" in capsys.readouterr().err
    assert main(["doctor", "--yes"]) == 2


def test_latency_timer_from_a_fake_sysfs_tree(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sysfs = tmp_path / "sys"
    (sysfs / "ttyUSB0").mkdir(parents=True)
    timer = sysfs / "ttyUSB0" / "latency_timer"
    timer.write_text("16\n")
    dev = tmp_path / "dev"
    dev.mkdir()
    (dev / "ttyUSB0").write_text("")
    monkeypatch.setattr(usb, "SYSFS_USB_SERIAL", sysfs)
    f, ms = latency_finding(str(dev / "ttyUSB0"))
    assert ms == 16 and f.status == "problem" and "16 ms" in f.what and "udev" in f.how
    assert f.fix is not None and not f.eeprom
    assert "1 ms" in f.fix()
    assert timer.read_text().strip() == "1"
    f, ms = latency_finding(str(dev / "ttyUSB0"))
    assert ms == 1 and f.status == "ok"


def test_emulator_settings_are_checked() -> None:
    with pytest.raises(InputError, match="ID:ITEM=VALUE"):
        parse_settings(["return_delay_time=3"], [1, 2, 3])
    with pytest.raises(InputError, match="no writable item"):
        parse_settings(["2:model_number=5"], [1, 2, 3])
    with pytest.raises(InputError, match="no servo id 9"):
        parse_settings(["9:drive_mode=1"], [1, 2, 3])
    assert [(s, it.name, v) for s, it, v in parse_settings(["*:Drive Mode=1"], [1, 2])] == \
        [(1, "Drive Mode", 1), (2, "Drive Mode", 1)]


def test_voltage_temperature_and_a_latched_error(config) -> None:
    world = World.from_config(config, voltage=100, temperature=75)      # 10.0 V on a 12 V servo, 75 °C
    world.servos[0].latch_error(0x20)                                    # yaw: overload latched
    with Emulator(config, world=world) as emu:
        u = f"dxl://{emu.port}?{TIMEOUT}"
        f = _by_check(Doctor(config, u).run())
        assert f["pitch (id 2) input voltage"].status == "warn" and "10.0 V" in f["pitch (id 2) input voltage"].what
        assert f["roll (id 3) temperature"].status == "warn" and "75 °C" in f["roll (id 3) temperature"].what
        hw = f["yaw (id 1) hardware error"]
        assert hw.status == "problem" and "overload" in hw.what
        doc = Doctor(config, u)
        after = _by_check(doc.run(fix=True, confirm=lambda q: False))     # a reboot is not EEPROM: no question
        assert "yaw (id 1) hardware error" not in after and world.servos[0].hardware_error == 0


def _calibrated(config, **offsets):
    """``config`` with joints' ``homing_offset`` set (what calibrate writes), by joint name."""
    import dataclasses
    joints = tuple(dataclasses.replace(j, homing_offset=offsets.get(j.name, j.homing_offset)) for j in config.joints)
    return dataclasses.replace(config, joints=joints)


def test_fix_yes_never_changes_a_homing_offset(config) -> None:
    with _emulator(config, ["*:return_delay_time=0", "2:homing_offset=1024"]) as emu:
        u = f"dxl://{emu.port}?{TIMEOUT}"
        # the config does not record it: a warning, a question for the user, never for --yes
        doc = Doctor(config, u)
        f = _by_check(doc.run(fix=True, confirm=lambda q: True))
        ho = f["pitch (id 2) homing offset"]
        assert ho.status == "warn" and ho.fix is None and "--fix does not change" in ho.how
        assert _reg(emu, 2, ct.HOMING_OFFSET) == 1024 and not any("Homing" in n for n in doc.fixed)
        # a calibrated config that matches it: ok, kept
        cal = _calibrated(config, pitch=1024)
        f = _by_check(Doctor(cal, u).run(fix=True, confirm=lambda q: True))
        assert f["pitch (id 2) homing offset"].status == "ok" and "calibrated" in f["pitch (id 2) homing offset"].what
        assert _reg(emu, 2, ct.HOMING_OFFSET) == 1024
        # a calibrated config that does not: a problem that names both values; still not changed
        cal = _calibrated(config, pitch=-512)
        f = _by_check(Doctor(cal, u).run(fix=True, confirm=lambda q: True))
        ho = f["pitch (id 2) homing offset"]
        assert ho.status == "problem" and "1024" in ho.what and "-512" in ho.what and ho.fix is None
        assert _reg(emu, 2, ct.HOMING_OFFSET) == 1024


def test_a_wrong_model_does_not_hide_the_servos_other_findings(config) -> None:
    with _emulator(config, ["*:return_delay_time=0", "*:drive_mode=1"], ["3=XL430-W250"]) as emu:
        u = f"dxl://{emu.port}?{TIMEOUT}"
        f = _by_check(Doctor(config, u).run())
        assert f["roll (id 3) model"].status == "problem"
        assert f["roll (id 3) drive mode"].status == "problem" and "reverse" in f["roll (id 3) drive mode"].what
        assert f["roll (id 3) return delay time"].status == "ok"
        assert "roll (id 3) homing offset" in f and "roll (id 3) input voltage" in f
        doc = Doctor(config, u)
        doc.run(fix=True, confirm=lambda q: True)
        assert _reg(emu, 3, ct.DRIVE_MODE) == 0 and any("servo 3: Drive Mode = 0" in n for n in doc.fixed)


def test_a_non_dxl_bus_names_where_it_came_from(config, capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GIMBALCTL_BUS", raising=False)
    assert main(["doctor", "--fix", "--yes"]) == 2
    err = capsys.readouterr().err
    assert "[bus] url of" in err and "yaw-pitch-roll.toml" in err and "--bus dxl://" in err
    assert "--bus 'sim://'" not in err
    monkeypatch.setenv("GIMBALCTL_BUS", "sim://?payload_mass=1")
    assert main(["doctor"]) == 2
    assert "$GIMBALCTL_BUS" in capsys.readouterr().err
    assert main(["doctor", "--bus", "sim://"]) == 2
    assert "from --bus" in capsys.readouterr().err


def test_scheduling_finding_says_whether_realtime_may_be_taken(config, monkeypatch: pytest.MonkeyPatch) -> None:
    """The real-time priority the config asks for, checked against what this process may take."""
    import dataclasses
    import os

    from gimbalctl.doctor import scheduling_finding

    asks = dataclasses.replace(config, bus=dataclasses.replace(config.bus, realtime_priority=40))
    fast = dataclasses.replace(config, bus=dataclasses.replace(config.bus, rate_hz=1000.0))
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: (_ for _ in ()).throw(PermissionError(1, "no")))
    f = scheduling_finding(asks)
    assert f.status == "problem" and "realtime_priority = 40" in f.what and "CAP_SYS_NICE" in f.how
    assert scheduling_finding(fast).status == "warn"
    assert scheduling_finding(config).status == "ok"          # 200 Hz: not needed
    monkeypatch.undo()
    from gimbalctl.realtime import check_priority
    try:
        check_priority(40)
    except InputError:
        pytest.skip("this process may not take SCHED_FIFO")
    f = scheduling_finding(asks)
    assert f.status == "ok" and "SCHED_FIFO 40" in f.what
    with _emulator(config) as emu:                 # and it is among doctor's findings
        assert _by_check(Doctor(config, f"dxl://{emu.port}?{TIMEOUT}").run())["scheduling"].status == "ok"
