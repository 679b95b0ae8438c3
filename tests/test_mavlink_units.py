"""The MAVLink gimbal device's parts without a link: the flag numbers against pymavlink's dialect,
SET_ATTITUDE read into commands (frames, the legacy rule, what is refused), clipping to the
reachable, capability and failure flags, the --connect checks and the command's bad input."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from gimbalctl import frames
from gimbalctl.cli import main
from gimbalctl.errors import InputError
from gimbalctl.kinematics import load_gimbal
from gimbalctl.mavlink import status as st
from gimbalctl.mavlink.attitude import Command, Refused, clip_to_reachable, read_set_attitude

from mavlink_clients import M, NAN, euler_q_ned

CFG, GIMBAL = load_gimbal(None)


def test_flag_numbers_are_the_dialects():
    names = {"RETRACT": "GIMBAL_DEVICE_FLAGS_RETRACT", "NEUTRAL": "GIMBAL_DEVICE_FLAGS_NEUTRAL",
             "ROLL_LOCK": "GIMBAL_DEVICE_FLAGS_ROLL_LOCK", "PITCH_LOCK": "GIMBAL_DEVICE_FLAGS_PITCH_LOCK",
             "YAW_LOCK": "GIMBAL_DEVICE_FLAGS_YAW_LOCK",
             "YAW_IN_VEHICLE_FRAME": "GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME",
             "YAW_IN_EARTH_FRAME": "GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME",
             "ACCEPTS_YAW_IN_EARTH_FRAME": "GIMBAL_DEVICE_FLAGS_ACCEPTS_YAW_IN_EARTH_FRAME",
             "NO_MANAGER": "GIMBAL_DEVICE_ERROR_FLAGS_NO_MANAGER",
             "MAV_TYPE_GIMBAL": "MAV_TYPE_GIMBAL", "MAV_AUTOPILOT_INVALID": "MAV_AUTOPILOT_INVALID",
             "MAV_STATE_ACTIVE": "MAV_STATE_ACTIVE", "MAV_STATE_CRITICAL": "MAV_STATE_CRITICAL",
             "MAV_STATE_EMERGENCY": "MAV_STATE_EMERGENCY", "MAV_COMP_ID_GIMBAL": "MAV_COMP_ID_GIMBAL"}
    for ours, theirs in names.items():
        assert getattr(st, ours) == getattr(M, theirs), ours
    for ours in ("AT_ROLL_LIMIT", "AT_PITCH_LIMIT", "AT_YAW_LIMIT", "ENCODER_ERROR", "POWER_ERROR", "MOTOR_ERROR",
                 "SOFTWARE_ERROR", "COMMS_ERROR", "CALIBRATION_RUNNING"):
        assert getattr(st, ours) == getattr(M, "GIMBAL_DEVICE_ERROR_FLAGS_" + ours), ours
    assert (st.CAP_RETRACT, st.CAP_NEUTRAL) == (M.GIMBAL_DEVICE_CAP_FLAGS_HAS_RETRACT, M.GIMBAL_DEVICE_CAP_FLAGS_HAS_NEUTRAL)
    for ours in ("HAS_ROLL_AXIS", "HAS_ROLL_FOLLOW", "HAS_ROLL_LOCK", "HAS_PITCH_AXIS",
                 "HAS_PITCH_FOLLOW", "HAS_PITCH_LOCK", "HAS_YAW_AXIS", "HAS_YAW_FOLLOW", "HAS_YAW_LOCK",
                 "SUPPORTS_INFINITE_YAW", "SUPPORTS_YAW_IN_EARTH_FRAME"):
        assert getattr(st, "CAP_" + ours) == getattr(M, "GIMBAL_DEVICE_CAP_FLAGS_" + ours), ours


def _angle(a, b) -> float:
    return 2 * math.degrees(math.acos(min(1.0, abs(float(np.dot(a, b))))))


def test_attitude_in_frd_becomes_the_payload_in_flu():
    # camera 30° down, 20° right (MAVLink: pitch −30°, yaw +20°) is ZYX yaw −20°, pitch +30° here
    cmd = read_set_attitude(0, euler_q_ned(0, math.radians(-30), math.radians(20)), (NAN, NAN, NAN))
    assert isinstance(cmd, Command) and cmd.kind == "attitude" and not cmd.earth
    yaw, pitch, roll = (math.degrees(x) for x in GIMBAL.solve_quat(cmd.q))
    assert (yaw, pitch, roll) == pytest.approx((-20.0, 30.0, 0.0), abs=1e-4)
    assert _angle(frames.to_ned(cmd.q), euler_q_ned(0, math.radians(-30), math.radians(20))) < 1e-4


@pytest.mark.parametrize("flags,earth", [(0, False), (st.YAW_LOCK, True), (st.ROLL_LOCK | st.PITCH_LOCK, False),
                                         (st.YAW_LOCK | st.YAW_IN_VEHICLE_FRAME, False),
                                         (st.YAW_IN_EARTH_FRAME, True)])
def test_yaw_frame_bits_and_the_legacy_rule(flags, earth):
    cmd = read_set_attitude(flags, (1, 0, 0, 0), (NAN, NAN, NAN))
    assert isinstance(cmd, Command) and cmd.earth is earth


@pytest.mark.parametrize("flags,q,rates,reason", [
    (st.YAW_IN_VEHICLE_FRAME | st.YAW_IN_EARTH_FRAME, (1, 0, 0, 0), (NAN,) * 3, "both yaw-frame flags"),
    (0, (1, NAN, 0, 0), (NAN,) * 3, "quaternion partly NaN"),
    (0, (2, 0, 0, 0), (NAN,) * 3, "quaternion not unit length"),
    (0, (0, 0, 0, 0), (NAN,) * 3, "quaternion not unit length"),
    (0, (1, 0, 0, 0), (math.inf, 0, 0), "infinite value"),
    (0, (NAN,) * 4, (NAN,) * 3, "no attitude and no rate"),
])
def test_malformed_set_attitude_is_refused(flags, q, rates, reason):
    assert read_set_attitude(flags, q, rates) == Refused(reason)


def test_rate_retract_neutral():
    cmd = read_set_attitude(0, (NAN,) * 4, (0.1, NAN, 0.5))
    assert cmd.kind == "rate" and cmd.rates == (0.1, None, -0.5)     # FRD z down → FLU z up
    # RETRACT over everything (even contradictory yaw bits), NEUTRAL over the rest
    assert read_set_attitude(st.RETRACT | st.NEUTRAL | 96, (NAN,) * 4, (0, 0, 0)).kind == "retract"
    assert read_set_attitude(st.NEUTRAL, (NAN,) * 4, (NAN,) * 3).kind == "neutral"


def test_clipping_to_the_reachable():
    start = (0.0, 0.0, 0.0)
    inside = GIMBAL.fk_quat_scalar((0.3, 0.5, 0.1))
    assert clip_to_reachable(GIMBAL, inside, start) == (inside, (False, False, False))
    # pitch up 80° (here −80°): the pitch joint stops at −45°, yaw and roll as asked
    q = read_set_attitude(0, euler_q_ned(math.radians(10), math.radians(80), math.radians(30)), (NAN,) * 3).q
    qc, clipped = clip_to_reachable(GIMBAL, q, start)
    assert clipped == (False, True, False)
    joints = GIMBAL.solve_quat(qc, start)
    assert [math.degrees(x) for x in joints] == pytest.approx([-30.0, -45.0, 10.0], abs=1e-6)
    assert st.limit_flags(CFG, joints, clipped) == st.AT_PITCH_LIMIT


def test_capabilities_and_limits_tell_the_truth():
    caps = st.cap_flags(CFG, earth_frame=False)
    assert caps & st.CAP_RETRACT and caps & st.CAP_NEUTRAL and caps & st.CAP_SUPPORTS_INFINITE_YAW
    assert caps & st.CAP_HAS_PITCH_AXIS and caps & st.CAP_HAS_YAW_FOLLOW
    assert not caps & (st.CAP_HAS_ROLL_LOCK | st.CAP_HAS_YAW_LOCK | st.CAP_SUPPORTS_YAW_IN_EARTH_FRAME)
    earth = st.cap_flags(CFG, earth_frame=True)
    assert earth & st.CAP_HAS_YAW_LOCK and earth & st.CAP_SUPPORTS_YAW_IN_EARTH_FRAME
    lim = st.axis_limits(CFG)
    # pitch here: −45° (up) … 135° (down past nadir) → MAVLink pitch −135° … 45°
    assert [math.degrees(x) for x in lim["pitch"]] == pytest.approx([-135.0, 45.0])
    assert [math.degrees(x) for x in lim["yaw"]] == pytest.approx([-540.0, 540.0])
    small, _ = load_gimbal("yaw-roll-pitch")           # yaw ±170°: not infinite
    assert not st.cap_flags(small, earth_frame=False) & st.CAP_SUPPORTS_INFINITE_YAW
    assert st.axis_names(small) == ("yaw", "roll", "pitch")


def test_failure_flags_from_hardware_errors():
    assert st.hardware_flags([0, 0x20, 0]) == st.MOTOR_ERROR
    assert st.hardware_flags([0x01, 0x08, 0]) == st.POWER_ERROR | st.ENCODER_ERROR
    assert st.Health(hardware=st.MOTOR_ERROR, stopped=True).failure_flags() == st.MOTOR_ERROR
    assert st.Health(comms=True, software=True).failure_flags() == st.COMMS_ERROR | st.SOFTWARE_ERROR
    assert st.Health().failure_flags() == 0 and not (st.AT_PITCH_LIMIT | st.NO_MANAGER) & st.UNHEALTHY


def test_connect_strings():
    from gimbalctl.mavlink.link import check_connect

    assert check_connect("udpin:127.0.0.1:14560", False) == ("udpin", "udpin:127.0.0.1:14560")
    assert check_connect("/dev/ttyACM0", False)[0] == "serial"
    with pytest.raises(InputError, match="--allow-remote"):
        check_connect("udpin:0.0.0.0:14560", False)
    assert check_connect("udpin:0.0.0.0:14560", True)[0] == "udpin"
    for bad in ("udpin:127.0.0.1", "udp:127.0.0.1:0", "carrier-pigeon:1:2", ""):
        with pytest.raises(InputError, match="--connect"):
            check_connect(bad, False)


@pytest.mark.parametrize("argv,what", [
    (["--connect", "udpin:10.0.0.1:14560"], "--allow-remote"),
    (["--connect", "udpin:127.0.0.1:99999"], "port 1-65535"),
    (["--status-rate", "0.1"], "--status-rate"),
    (["--sysid", "300"], "--sysid"),
    (["--command-timeout", "0"], "--command-timeout"),
])
def test_bad_options_exit_2_before_the_bus_opens(argv, what, capsys):
    assert main(["mavlink", "--bus", "dxl:///dev/does-not-exist", *argv]) == 2
    assert what in capsys.readouterr().err


def test_gimbalctl_imports_without_pymavlink():
    code = ("import sys; sys.modules['pymavlink'] = None; import gimbalctl, gimbalctl.cli; "
            "gimbalctl.cli.build_parser(); assert 'pymavlink' not in [m for m in sys.modules if sys.modules[m]]; "
            "sys.exit(gimbalctl.cli.main(['mavlink', '--max-time', '1']))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 2, p.stderr                  # the command says what to install, nothing opened
    assert "needs pymavlink" in p.stderr and "[mavlink]" in p.stderr


def test_vehicle_state_becomes_the_base_attitude_once_converted():
    from types import SimpleNamespace

    from gimbalctl.mavlink.vehicle import VehicleState, rotate

    now = [10.0]
    v = VehicleState(lambda: now[0])

    def msg(yaw_deg: float, ff: float = NAN, q=None):
        return SimpleNamespace(q=q or euler_q_ned(0.0, 0.0, math.radians(yaw_deg)), q_estimated_delay_us=20_000,
                               feed_forward_angular_velocity_z=ff, angular_velocity_z=NAN)

    assert v.push(msg(30.0)) is None
    s = v.base.latest()
    assert s.t == pytest.approx(9.98) and s.w_B is None          # stamped when it was true
    # heading 30° east of north (NED yaw +30°) is −30° in NWU (east is −y)
    x_axis = rotate(s.q_EB, (1.0, 0.0, 0.0))
    assert math.degrees(math.atan2(x_axis[1], x_axis[0])) == pytest.approx(-30.0)
    now[0] = 10.1
    assert v.push(msg(31.0, ff=0.5)) is None                     # turning right, the autopilot says 0.5 rad/s
    s = v.base.latest()
    w_E = rotate(s.q_EB, s.w_B)
    assert w_E[2] == pytest.approx(-0.5) and v.yaw_rate == 0.5   # the feed-forward rate, NED z down → NWU up
    assert v.push(msg(0.0, q=(1.0, NAN, 0.0, 0.0))) == "vehicle attitude not finite"
    assert v.push(msg(0.0, q=(0.5, 0.0, 0.0, 0.0))) == "vehicle attitude not unit length"
    assert v.received == 2
    assert v.fresh(0.3) is s
    now[0] = 10.5
    assert v.fresh(0.3) is None


def test_lock_bits_become_per_axis_modes():
    from gimbalctl.mavlink.attitude import modes_of
    from gimbalctl.stabilise_modes import AxisMode

    follow = (AxisMode("lock"), AxisMode("lock", speed=3.0), AxisMode("lock", speed=5.0, deadband=0.1))
    m = modes_of((False, True, False), follow)                 # PITCH_LOCK alone
    assert [a.mode for a in m.axes] == ["lock", "lock", "follow"] and not m.locked
    assert (m.axes[2].speed, m.axes[2].deadband) == (5.0, 0.1)  # roll follows as the config says
    m = modes_of((True, False, True), follow)                  # ROLL_LOCK | YAW_LOCK
    assert [a.mode for a in m.axes] == ["lock", "follow", "lock"] and m.axes[1].speed == 3.0
    assert modes_of((True, True, False), follow).locked          # the horizon lock: all held
