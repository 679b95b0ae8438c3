"""The simulated X-series firmware: acceptance figures, profile generator, registers, errors."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gimbalctl.config import load_config
from gimbalctl.errors import InputError
from gimbalctl.control_table import BY_NUMBER, SERVO_MODELS as MODELS
from gimbalctl.protocol2 import Err
from gimbalctl_sim.firmware import Firmware
from gimbalctl_sim.world import World

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
DEG = math.pi / 180
PULSE = 2 * math.pi / 4096


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIGS / "yaw-pitch-roll.toml")


def u32(v: int) -> bytes:
    return (v & 0xFFFFFFFF).to_bytes(4, "little")


def fw_on(model: str = "XM430-W350", **kw) -> Firmware:
    fw = Firmware(model, 1, **kw)
    assert fw.write(64, b"\x01") == Err.NONE
    return fw


def run_profile(fw: Firmware, seconds: float, dt: float = 0.001, t0: float = 0.0):
    """Tick a torque-on firmware with the shaft following its own trajectory; sample registers."""
    out = []
    t = t0
    for _ in range(int(round(seconds / dt))):
        t += dt
        p = fw.reg("Position Trajectory")
        fw.tick(t, dt, fw.shaft_angle(p), 0.0)
        out.append((t, fw.reg("Position Trajectory"), fw.reg("Velocity Trajectory"), fw.reg("Moving Status")))
    return np.array(out)


# ---------------------------------------------------------------------------- control tables

def test_model_tables():
    assert MODELS["XM430-W350"].model_number == 1020
    assert MODELS["XL430-W250"].model_number == 1060
    assert MODELS["XM540-W270"].model_number == 1120
    assert BY_NUMBER[1060] is MODELS["XL430-W250"]
    xm, xl = MODELS["XM430-W350"], MODELS["XL430-W250"]
    assert xm.item("Goal Position").address == 116 and xm.item("Goal Position").signed
    assert xm.item_at(38).name == "Current Limit" and xl.item_at(38) is None
    assert xl.item_at(126).name == "Present Load" and xm.item_at(126).name == "Present Current"
    assert xl.item("Position D Gain").default == 4000 and xm.item("Position D Gain").default == 0
    assert xm.item("Shutdown").eeprom and not xm.item("Torque Enable").eeprom
    with pytest.raises(KeyError, match="XM430-W350"):
        xm.item("Warp Drive")


def test_defaults_from_the_table():
    fw = Firmware("XM430-W350", 7, firmware_version=46)
    assert fw.id == 7
    assert fw.reg("Model Number") == 1020
    assert fw.reg("Firmware Version") == 46
    assert fw.reg("Operating Mode") == 3
    assert fw.reg("Position P Gain") == 800
    assert fw.reg("Velocity Limit") == 200
    assert fw.reg("Shutdown") == 52
    assert fw.reg("Present Position") == 2048
    assert fw.reg("Goal Position") == 2048
    assert fw.reg("Present Input Voltage") == 120
    assert fw.reg("Torque Enable") == 0 and not fw.alert


def test_bad_construction_is_named():
    with pytest.raises(InputError, match="XM999"):
        Firmware("XM999", 1)
    with pytest.raises(InputError, match="0..252"):
        Firmware("XM430-W350", 253)
    with pytest.raises(InputError, match="warp"):
        Firmware("XM430-W350", 1, warp=3)


# ---------------------------------------------------------------------------- register access

def test_read_errors_and_gaps():
    fw = Firmware("XM430-W350", 1)
    assert fw.read(14, 4)[0] == Err.ACCESS           # 14..17: no item
    assert fw.read(250, 4)[0] == Err.ACCESS          # past the table
    err, data = fw.read(10, 8)                        # Drive Mode .. (gap 14..19) .. Homing Offset
    assert err == Err.NONE and data[0:4] == bytes([0, 3, 255, 2]) and data[4:] == b"\0\0\0\0"
    err, data = fw.read(116, 2)                       # part of an item is fine for reads
    assert err == Err.NONE and int.from_bytes(data, "little") == 2048


def test_write_checks():
    fw = Firmware("XM430-W350", 1)
    assert fw.write(0, b"\x01\x00") == Err.ACCESS                 # Model Number is read-only
    assert "read-only" in fw.last_error_message
    assert fw.write(14, b"\x00") == Err.ACCESS                    # undefined
    assert fw.write(116, b"\x00\x08") == Err.DATA_LENGTH          # half of Goal Position
    assert fw.write(64, b"\x02") == Err.DATA_RANGE
    assert fw.write(7, b"\xfd") == Err.DATA_RANGE                 # ID 253
    assert fw.write(116, u32(4096)) == Err.DATA_RANGE             # mode 3: Max Position Limit 4095
    assert fw.write(116, u32(4095)) == Err.NONE
    assert fw.write(100, (886).to_bytes(2, "little")) == Err.DATA_RANGE   # Goal PWM > PWM Limit
    assert fw.write(36, (300).to_bytes(2, "little")) == Err.NONE
    assert fw.write(100, (301).to_bytes(2, "little")) == Err.DATA_RANGE   # now PWM Limit is 300
    assert fw.write(104, u32(201)) == Err.DATA_RANGE              # Goal Velocity > Velocity Limit
    assert fw.write(10, b"\x02") == Err.DATA_RANGE                # dual-joint bit: X540 only


def test_eeprom_locked_while_torque_on():
    fw = fw_on()
    assert fw.write(11, b"\x04") == Err.ACCESS
    assert "EEPROM" in fw.last_error_message
    assert fw.reg("Operating Mode") == 3
    assert fw.write(65, b"\x01") == Err.NONE                        # RAM is fine
    assert fw.write(64, b"\x00") == Err.NONE
    assert fw.write(11, b"\x04") == Err.NONE


def test_multi_item_write_is_atomic():
    fw = Firmware("XM430-W350", 1)
    # Profile Acceleration 50, Profile Velocity 40000 (out of range): nothing may change
    assert fw.write(108, u32(50) + u32(40000)) == Err.DATA_RANGE
    assert fw.reg("Profile Acceleration") == 0 and fw.reg("Profile Velocity") == 0
    assert fw.write(108, u32(50) + u32(100)) == Err.NONE
    assert fw.reg("Profile Acceleration") == 50 and fw.reg("Profile Velocity") == 100


def test_operating_modes():
    fw = Firmware("XM430-W350", 1)
    fw.write(84, (1200).to_bytes(2, "little"))
    fw.write(112, u32(100))
    assert fw.write(11, b"\x01") == Err.DATA_RANGE                # velocity mode: not simulated
    assert "not simulated" in fw.last_error_message and "3" in fw.last_error_message
    assert fw.write(11, b"\x02") == Err.DATA_RANGE                # no such mode
    assert fw.reg("Position P Gain") == 1200                      # refused write changed nothing
    assert fw.write(11, b"\x04") == Err.NONE
    assert fw.reg("Position P Gain") == 800                       # mode change resets gains
    assert fw.reg("Profile Velocity") == 0                        # and zeroes the profile
    assert fw.write(64, b"\x01") == Err.NONE
    assert fw.write(116, u32(-100_000)) == Err.NONE                 # multi-turn goal in mode 4
    assert fw.write(116, u32(1_048_576)) == Err.DATA_RANGE
    xl = Firmware("XL430-W250", 1)
    assert xl.write(11, b"\x00") == Err.DATA_RANGE                # XL430 has no current mode
    assert "does not exist" in xl.last_error_message


def test_indirect_address():
    fw = Firmware("XM430-W350", 3)
    for n, addr in enumerate(range(132, 136)):                     # Present Position → Indirect Data 1..4
        assert fw.write(168 + 2 * n, addr.to_bytes(2, "little")) == Err.NONE
    fw.write(176, (65).to_bytes(2, "little"))                     # LED → Indirect Data 5
    err, data = fw.read(224, 5)
    assert err == Err.NONE and int.from_bytes(data[:4], "little") == 2048 and data[4] == 0
    assert fw.write(228, b"\x01") == Err.NONE                        # write LED through Indirect Data 5
    assert fw.reg("LED") == 1
    assert fw.write(224, b"\x00") == Err.DATA_LENGTH               # one byte of Present Position


# ---------------------------------------------------------------------------- profile generator

@pytest.mark.parametrize("pv, pa", [(100, 20), (150, 50), (200, 37)])
def test_acceleration_time_is_64_pv_over_pa(pv, pa):
    fw = fw_on()
    fw.write(108, u32(pa) + u32(pv))
    fw.write(116, u32(4095))
    tr = run_profile(fw, 1.5)
    t_reach = tr[np.argmax(tr[:, 2] >= pv), 0]
    assert abs(t_reach - 64e-3 * pv / pa) <= 1e-3 + 1e-9
    assert tr[:, 2].max() == pv
    assert hex(int(tr[10, 3]) & 0x30) == "0x30"                    # trapezoid
    assert int(tr[10, 3]) & 0x02                                    # profile ongoing


def test_triangle_and_rectangle_profiles():
    fw = fw_on()
    fw.write(108, u32(10) + u32(300))                               # short move, cannot reach 200
    fw.write(116, u32(2048 + 200))
    tr = run_profile(fw, 1.5)
    assert int(tr[5, 3]) & 0x30 == 0x20                             # triangle
    assert tr[:, 2].max() < 200
    assert tr[-1, 1] == 2248 and tr[-1, 2] == 0
    fw = fw_on()
    fw.write(108, u32(0) + u32(50))                                 # rectangular: velocity jumps
    fw.write(116, u32(2048 + 500))
    tr = run_profile(fw, 3.0)
    assert int(tr[5, 3]) & 0x30 == 0x10
    assert tr[0, 2] == 50
    duration = tr[np.argmax(tr[:, 1] >= 2548), 0]
    assert duration == pytest.approx(500 / (50 * 0.229 / 60 * 4096), abs=2e-3)


def test_velocity_limit_bounds_profile_velocity():
    fw = fw_on()
    fw.write(108, u32(100) + u32(1000))                            # PV 1000 > Velocity Limit 200
    fw.write(116, u32(2048 + 1500))
    assert run_profile(fw, 1.0)[:, 2].max() == 200


def test_time_based_profile():
    fw = Firmware("XM430-W350", 1)
    fw.write(10, b"\x04")                                           # time-based
    fw.write(64, b"\x01")
    fw.write(108, u32(200) + u32(800))                              # 200 ms accel, 800 ms total
    fw.write(116, u32(2048 + 1000))
    tr = run_profile(fw, 1.2)
    done = tr[np.argmax((tr[:, 3].astype(int) & 0x02) == 0), 0]                 # profile-ongoing bit clears
    assert done == pytest.approx(0.8, abs=1.5e-3)
    assert tr[-1, 1] == 3048
    peak = tr[np.argmax(tr[:, 2] >= tr[:, 2].max()), 0]
    assert peak == pytest.approx(0.2, abs=2e-3)
    fw.write(108, u32(600))                                         # accel clamped to PV/2: triangle
    fw.write(116, u32(2048))
    tr = run_profile(fw, 1.0, t0=1.2)
    assert int(tr[5, 3]) & 0x30 == 0x20
    assert tr[np.argmax((tr[:, 3].astype(int) & 0x02) == 0), 0] - 1.2 == pytest.approx(0.8, abs=1.5e-3)


def test_replan_from_current_velocity():
    """A new goal while moving keeps the trajectory velocity continuous (no jump to 0)."""
    fw = fw_on()
    fw.write(108, u32(30) + u32(150))
    fw.write(116, u32(2048 + 1900))
    tr1 = run_profile(fw, 0.3)
    v_before = tr1[-1, 2]
    assert v_before > 100
    fw.write(116, u32(2048 - 1000))                                  # reverse while moving fast
    tr2 = run_profile(fw, 3.0, t0=0.3)
    assert abs(tr2[0, 2] - v_before) <= 2                            # continuous velocity
    dv = np.abs(np.diff(tr2[:, 2]))
    assert dv.max() <= 30 * 214.577 / 0.229 / 60 * 1e-3 * 1.1 + 1  # bounded by Profile Acceleration
    assert tr2[:, 1].max() > tr1[-1, 1]                               # it overshoots, then comes back
    assert tr2[-1, 1] == 2048 - 1000 and tr2[-1, 2] == 0


def test_step_profile_is_immediate():
    fw = fw_on()
    fw.write(116, u32(3000))
    assert fw.reg("Position Trajectory") == 3000
    assert fw.reg("Velocity Trajectory") == 0


# ---------------------------------------------------------------------------- acceptance on the gimbal

def _step_time(cfg, joint: int, deg: float, **kw) -> tuple[float, float]:
    w = World.from_config(cfg, **kw)
    fw = w.servos[joint]
    fw.write(64, b"\x01")
    start = fw.reg("Present Position")
    fw.write(116, u32(start + round(deg / 360 * 4096)))
    target = w.joint_positions()[joint] + deg * DEG
    vmax, t_reach = 0.0, None
    for _ in range(1500):
        w.step(1)
        vmax = max(vmax, abs(w.joint_velocities()[joint]))
        if t_reach is None and abs(w.joint_positions()[joint] - target) < 0.5 * DEG:
            t_reach = w.time
    return t_reach, vmax


@pytest.mark.parametrize("fast", [True, False])
def test_no_load_speed_and_90_degree_step(cfg, fast):
    t_reach, vmax = _step_time(cfg, 0, 90.0, fast=fast)        # yaw: no gravity load
    assert vmax <= 46 * 2 * math.pi / 60
    assert vmax > 0.9 * 46 * 2 * math.pi / 60                  # and it does run near no-load speed
    assert t_reach >= 0.33
    assert t_reach < 0.6


@pytest.mark.parametrize("fast", [True, False])
def test_sine_tracking_lag(cfg, fast):
    """30° amplitude, 1 Hz, goals every 1 ms, no profile: 6.1° RMS ± 25 % (P-only vs back-EMF)."""
    w = World.from_config(cfg, fast=fast)
    fw = w.servos[0]
    fw.write(64, b"\x01")
    amp, errs = 30 * DEG, []
    for k in range(3000):
        t = w.time
        fw.note_instruction(t)
        fw.write_value(116, int(round(2048 + amp * math.sin(2 * math.pi * t) / PULSE)))
        w.step(1)
        if k >= 1000:
            errs.append(amp * math.sin(2 * math.pi * w.time) - w.joint_positions()[0])
    rms = math.degrees(math.sqrt(np.mean(np.square(errs))))
    assert 6.1 * 0.75 <= rms <= 6.1 * 1.25


def test_feedforward_cuts_the_lag(cfg):
    w = World.from_config(cfg)
    fw = w.servos[0]
    fw.write(108, u32(0) + u32(0))
    fw.write(90, (18).to_bytes(2, "little"))         # FF1/4 ≈ 4.4 PWM per 0.229 rpm = back-EMF (885·0.024/ω0)
    fw.write(10, b"\x04")                             # time-based profile: goals every 10 ms, 10 ms each
    fw.write(112, u32(10))
    fw.write(64, b"\x01")
    amp, errs = 30 * DEG, []
    for k in range(300):
        t = w.time
        fw.write_value(116, int(round(2048 + amp * math.sin(2 * math.pi * (t + 0.01)) / PULSE)))
        w.step(10)
        if k >= 100:
            errs.append(amp * math.sin(2 * math.pi * w.time) - w.joint_positions()[0])
    rms = math.degrees(math.sqrt(np.mean(np.square(errs))))
    assert rms < 2.0


def test_profile_acceleration_on_the_gimbal(cfg):
    """On the real joint the Velocity Trajectory reaches PV at 64·PV/PA ms (within one tick)."""
    w = World.from_config(cfg)
    fw = w.servos[0]
    fw.write(108, u32(25) + u32(100))
    fw.write(64, b"\x01")
    fw.write(116, u32(2048 + 3000))
    t0, reach = w.time, None
    for _ in range(600):
        w.step(1)
        if reach is None and fw.reg("Velocity Trajectory") >= 100:
            reach = w.time - t0
    assert abs(reach - 0.064 * 100 / 25) <= 1e-3 + 1e-9
    assert abs(w.joint_velocities()[0] - 100 * 0.229 * 2 * math.pi / 60) < 0.3


def test_goal_pwm_limits_speed(cfg):
    _, vfull = _step_time(cfg, 0, 90.0)
    w = World.from_config(cfg)
    fw = w.servos[0]
    fw.write(100, (300).to_bytes(2, "little"))          # Goal PWM 300/885 = 34 %
    fw.write(64, b"\x01")
    fw.write(116, u32(fw.reg("Present Position") + 1024))
    w.step(400)
    v = abs(w.joint_velocities()[0])
    assert v == pytest.approx(vfull * 300 / 885, rel=0.08)
    assert abs(fw.reg("Present PWM")) == 300


def test_torque_off_joint_moves_under_gravity(cfg):
    w = World.from_config(cfg)
    w.set_joint_positions([0.0, 30 * DEG, 0.0])
    w.step(400)
    assert w.joint_positions()[1] > 32 * DEG          # the camera's weight pitches it down
    # with torque on it holds against gravity
    w = World.from_config(cfg)
    w.set_joint_positions([0.0, 30 * DEG, 0.0])
    w.servos[1].write(116, u32(2048 + round(30 / 360 * 4096)))
    w.servos[1].write(64, b"\x01")
    w.step(400)
    assert abs(w.joint_positions()[1] - 30 * DEG) < 0.5 * DEG


@pytest.mark.parametrize("fast", [True, False])
def test_overload_latch_and_reboot(cfg, fast):
    w = World.from_config(cfg, fast=fast, overload_time=0.5)
    fw = w.servos[1]
    fw.write(64, b"\x01")
    fw.write(116, u32(2048 + round(170 / 360 * 4096)))   # behind the 140° hard stop
    t_sat = None
    while w.time < 2.0 and not fw.hardware_error:
        w.step(1)
        if t_sat is None and fw.reg("Present Position") > 2048 + 139 / 360 * 4096:
            t_sat = w.time
    assert fw.hardware_error == 0x20 and fw.alert
    assert 0.45 <= w.time - t_sat <= 0.6                  # saturated for overload_time
    assert not fw.torque_enabled
    assert fw.write(64, b"\x01") == Err.RESULT_FAIL         # cannot re-enable
    w.step(300)
    assert fw.hardware_error == 0x20                        # latched
    q_free = w.joint_positions()[1]
    assert q_free < 139 * DEG                               # torque off: it falls back from the stop
    fw.reboot()
    assert fw.hardware_error == 0 and not fw.alert
    assert fw.write(64, b"\x01") == Err.NONE


def test_free_fast_move_is_not_an_overload(cfg):
    w = World.from_config(cfg, overload_time=0.2)
    fw = w.servos[0]
    fw.write(64, b"\x01")
    fw.write(116, u32(fw.reg("Present Position") + 4096))  # a full turn at saturated PWM, ~0.8 s
    w.step(1500)
    assert fw.hardware_error == 0
    assert abs(w.joint_positions()[0] - 2 * math.pi) < 1 * DEG


def test_shutdown_mask_decides_torque_off():
    fw = fw_on()
    fw.latch_error(0x01)                   # input voltage: not in Shutdown (52)
    assert fw.alert and fw.torque_enabled
    fw.latch_error(0x04)                   # overheating: in Shutdown
    assert not fw.torque_enabled and fw.hardware_error == 0x05


# ---------------------------------------------------------------------------- read-back, status

def test_quantised_read_back_and_status(cfg):
    w = World.from_config(cfg)
    fw = w.servos[0]
    fw.write(64, b"\x01")
    fw.write(116, u32(2048 + 1024))
    w.step(150)
    q, qd = w.joint_positions()[0], w.joint_velocities()[0]
    assert fw.reg("Present Position") == round(2048 + q / PULSE)
    assert fw.reg("Present Velocity") == round(qd / (0.229 * 2 * math.pi / 60))
    assert fw.reg("Moving") == 1
    cur = fw.reg("Present Current")
    assert 0 < cur * 2.69e-3 < 2.3                          # current in 2.69 mA units, below stall
    assert fw.reg("Realtime Tick") == 150
    w.step(1000)
    assert fw.reg("Moving") == 0
    assert fw.reg("Moving Status") & 0x01                   # in position
    assert fw.reg("Realtime Tick") == 1150


def test_realtime_tick_wraps():
    fw = Firmware("XM430-W350", 1)
    fw.tick(32.768 + 0.005, 0.001, 0.0, 0.0)
    assert fw.reg("Realtime Tick") == 5


# ---------------------------------------------------------------------------- instructions

def test_reboot_restores_ram_keeps_eeprom():
    fw = Firmware("XM430-W350", 1)
    fw.write(11, b"\x04")
    fw.write(84, (1000).to_bytes(2, "little"))
    fw.write(65, b"\x01")
    fw.write(64, b"\x01")
    fw.latch_error(0x20)
    fw.reboot()
    assert fw.reg("Operating Mode") == 4 and fw.reg("Position P Gain") == 800
    assert fw.reg("LED") == 0 and fw.reg("Torque Enable") == 0 and fw.hardware_error == 0


def test_reboot_loses_the_turn_count():
    fw = Firmware("XM430-W350", 1)
    fw.write(11, b"\x04")
    fw.tick(0.001, 0.001, 2 * math.pi + 0.5, 0.0)          # 1 turn + 0.5 rad
    assert fw.reg("Present Position") == round(2048 + (2 * math.pi + 0.5) / PULSE)
    fw.reboot()
    assert fw.reg("Present Position") == round(2048 + 0.5 / PULSE)
    assert fw.reg("Goal Position") == fw.reg("Present Position")


def test_clear_multiturn():
    fw = fw_on()
    fw.write(108, u32(10) + u32(50))
    fw.write(116, u32(3000))
    fw.tick(0.1, 0.001, 0.0, 0.0)
    assert fw.clear_multiturn() == Err.RESULT_FAIL          # profile still running
    fw = Firmware("XM430-W350", 1)
    fw.tick(0.001, 0.001, 4 * math.pi + 0.2, 0.0)
    assert fw.clear_multiturn() == Err.NONE
    assert fw.reg("Present Position") == round(2048 + 0.2 / PULSE)


def test_factory_reset_levels():
    for level, want_id, want_baud in ((0xFF, 1, 1), (0x01, 9, 1), (0x02, 9, 3)):
        fw = Firmware("XM430-W350", 9)
        fw.write(8, b"\x03")
        fw.write(11, b"\x04")
        fw.factory_reset(level)
        assert (fw.id, fw.reg("Baud Rate"), fw.reg("Operating Mode")) == (want_id, want_baud, 3)
    with pytest.raises(InputError, match="0xFF"):
        Firmware("XM430-W350", 1).factory_reset(3)


def test_bus_watchdog():
    fw = fw_on()
    fw.write(98, b"\x05")                                     # 100 ms
    fw.note_instruction(0.0)
    fw.write(116, u32(2500))
    for k in range(1, 90):
        fw.tick(k * 0.001, 0.001, 0.0, 0.0)
    fw.note_instruction(0.09)                                 # fed in time
    for k in range(91, 180):
        fw.tick(k * 0.001, 0.001, 0.0, 0.0)
    assert fw.reg("Bus Watchdog") == 5
    for k in range(180, 200):
        fw.tick(k * 0.001, 0.001, 0.0, 0.0)
    assert fw.reg("Bus Watchdog") == -1                        # expired at 0.19 s
    assert fw.reg("Position Trajectory") == fw.reg("Present Position")   # stopped where it is
    assert fw.write(116, u32(2600)) == Err.DATA_RANGE
    assert fw.write(98, b"\x03") == Err.DATA_RANGE
    assert fw.write(98, b"\x00") == Err.NONE
    assert fw.write(116, u32(2600)) == Err.NONE


def test_torque_on_by_goal_update():
    fw = Firmware("XM430-W350", 1)
    fw.write(10, b"\x08")
    assert not fw.torque_enabled
    fw.write(116, u32(2100))
    assert fw.torque_enabled and fw.reg("Position Trajectory") == 2100


def test_xl430_present_load_and_gains():
    fw = fw_on("XL430-W250")
    fw.write(116, u32(2048 + 400))
    fw.tick(0.001, 0.001, 0.0, 0.0)
    assert fw.reg("Present Load") == 1000                     # saturated at stall: 100.0 %
    assert fw.reg("Present PWM") == 885
    kp, kd, bias, F, qs, qds = fw.law(0.001, 0.002)
    assert kp == pytest.approx(1.4 * 640 / 128 * 4096 / (2 * math.pi) / 885, rel=1e-9)
    assert kd > 0 and F == pytest.approx(1.4)
