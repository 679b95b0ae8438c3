"""Earth-frame targets of the MAVLink gimbal device: the autopilot's AUTOPILOT_STATE_FOR_GIMBAL_DEVICE
becomes the stabilisation's base attitude (NED/FRD converted once), a yaw lock (ArduPilot's legacy
flags) or a horizon lock with yaw in the vehicle frame (PX4's) is held through it, and without the
autopilot's state a lock falls back to the vehicle frame, flagged in the status.

The simulated base does not move here; the client tells the device the vehicle is turned, so the
joints must turn the other way by exactly that much — which the simulated payload shows."""
from __future__ import annotations

import math

import pytest

from gimbalctl import frames
from gimbalctl.mavlink import status as st

from mavlink_clients import ArduPilotMount, PX4Manager, euler_q_ned
from test_mavlink import _angle_deg, running  # noqa: F401 - the fixture

D = math.radians


def _yaw_ned(q) -> float:
    return math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))


def test_ardupilot_yaw_lock_holds_north_through_the_vehicles_heading_then_falls_back(running):
    dev = running()
    ap = ArduPilotMount(dev.port)
    vehicle = euler_q_ned(0.0, 0.0, D(30))                   # heading 30° east of north, level
    target = euler_q_ned(0.0, D(-20), 0.0)                   # north, 20° down (earth frame)
    lock = st.ROLL_LOCK | st.PITCH_LOCK | st.YAW_LOCK        # ArduPilot: no yaw-frame bits, legacy rule
    try:
        assert ap.discover() and (info := ap.get_information()) is not None
        assert info.cap_flags & st.CAP_HAS_YAW_LOCK and info.cap_flags & st.CAP_SUPPORTS_YAW_IN_EARTH_FRAME

        def step() -> None:
            ap.set_attitude(lock, target)
            ap.autopilot_state(vehicle, delay_us=20_000)
        ap.run_for(1.4, step)
        s = ap.statuses()[-1]
        assert s.flags & st.YAW_IN_EARTH_FRAME and not s.flags & st.YAW_IN_VEHICLE_FRAME
        assert s.flags & st.ACCEPTS_YAW_IN_EARTH_FRAME and s.flags & st.YAW_LOCK
        assert _angle_deg(s.q, target) < 0.5                 # reported in the earth frame: on target
        assert math.degrees(s.delta_yaw) == pytest.approx(30.0, abs=0.2)
        # the joints turned 30° left of the body to look north
        joints = dev.device._cycle.measured
        assert math.degrees(joints[0]) == pytest.approx(30.0, abs=0.5)
        assert math.degrees(joints[1]) == pytest.approx(20.0, abs=0.5)
        # 70° up in the earth frame is beyond pitch's −45°: clipped (2° inside, room for the prediction)
        up = euler_q_ned(0.0, D(70), 0.0)

        def step_up() -> None:
            ap.set_attitude(lock, up)
            ap.autopilot_state(vehicle, delay_us=20_000)
        ap.run_for(0.9, step_up)
        s = ap.statuses()[-1]
        assert s.flags & st.YAW_IN_EARTH_FRAME and s.failure_flags & st.AT_PITCH_LIMIT
        assert math.degrees(dev.device._cycle.measured[1]) == pytest.approx(-43.0, abs=0.5)
        assert dev.device.fault is None
        # the autopilot's state stops: the lock falls back to the vehicle frame, flagged
        n = len(ap.statuses())
        ap.run_for(1.1, lambda: ap.set_attitude(lock, target))
        late = ap.statuses()[-1]
        assert any(m.flags & st.YAW_IN_VEHICLE_FRAME for m in ap.statuses()[n:])
        assert late.flags & st.YAW_IN_VEHICLE_FRAME and not late.flags & (st.YAW_IN_EARTH_FRAME | st.YAW_LOCK)
        assert not late.flags & st.ACCEPTS_YAW_IN_EARTH_FRAME and math.isnan(late.delta_yaw)
        assert _angle_deg(late.q, target) < 0.5              # the same q, now relative to the vehicle
    finally:
        ap.close()
    dev.stop()
    true_q = dev.session.bus.world.payload_quat()
    assert _angle_deg(true_q, frames.from_ned(target)) < 0.5   # the payload relative to the base


def test_px4_horizon_lock_with_yaw_in_the_vehicle_frame(running):
    dev = running()
    px = PX4Manager(dev.port)
    vehicle = euler_q_ned(0.0, D(10), D(30))                 # nose 10° up, heading 30°
    target = euler_q_ned(0.0, D(-20), D(10))                 # 20° down from the horizon, 10° right of the nose
    try:
        assert px.find_device() is not None

        def step() -> None:
            px.set_attitude(st.ROLL_LOCK | st.PITCH_LOCK | st.YAW_IN_VEHICLE_FRAME, target)
            px.autopilot_state(vehicle)
        px.run_for(1.4, step, hz=20.0)
        s = px.statuses()[-1]
        assert s.flags & st.YAW_IN_VEHICLE_FRAME and s.flags & st.ROLL_LOCK and s.flags & st.PITCH_LOCK
        assert not s.flags & st.YAW_LOCK
        assert _angle_deg(s.q, target) < 0.6                 # in the vehicle-heading frame: on target
        assert math.degrees(_yaw_ned(s.q)) == pytest.approx(10.0, abs=0.5)
    finally:
        px.close()
    dev.stop()
    # the payload relative to the pitched body: earth target (heading 40°, 20° down) seen from the body
    q_EB = frames.from_ned(vehicle)
    q_EP = frames.from_ned(euler_q_ned(0.0, D(-20), D(40)))
    assert _angle_deg(dev.session.bus.world.payload_quat(), frames.payload_in_base(q_EB, q_EP)) < 0.6


def test_px4_pitch_lock_alone_holds_pitch_to_the_horizon_and_roll_follows_the_vehicle(running):
    """PX4 with only PITCH_LOCK (no yaw bits: the legacy rule, yaw in the vehicle frame): pitch is held
    to the horizon, roll follows the vehicle's (the config's [stabilise] follow: 2/s, no dead band)."""
    dev = running()
    px = PX4Manager(dev.port)
    target = euler_q_ned(0.0, D(-20), 0.0)                   # 20° down from the horizon, along the nose
    try:
        assert px.find_device() is not None
        for vehicle, seconds in ((euler_q_ned(D(15), D(10), D(30)), 1.0),
                                 (euler_q_ned(D(-10), D(5), D(30)), 2.5)):    # rolls 25° the other way
            def step(vehicle=vehicle) -> None:
                px.set_attitude(st.PITCH_LOCK, target)
                px.autopilot_state(vehicle)
            px.run_for(seconds, step, hz=20.0)
        s = px.statuses()[-1]
        assert s.flags & st.YAW_IN_VEHICLE_FRAME and s.flags & st.PITCH_LOCK
        assert not s.flags & (st.ROLL_LOCK | st.YAW_LOCK)
    finally:
        px.close()
    dev.stop()
    assert dev.device.modes.axes[1].mode == "lock" and dev.device.modes.axes[2].mode == "follow"
    # in the earth frame: the vehicle's heading and roll, 20° down from the horizon whatever its pitch
    q_EB = frames.from_ned(vehicle)
    q_EP = frames.from_ned(euler_q_ned(D(-10), D(-20), D(30)))
    assert _angle_deg(dev.session.bus.world.payload_quat(), frames.payload_in_base(q_EB, q_EP)) < 0.6
