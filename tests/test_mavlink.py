"""The MAVLink gimbal device against autopilot-side clients over UDP loopback (tests/mavlink_clients.py:
what ArduPilot's AP_Mount_MAVLink and PX4's gimbal manager do), on sim:// with the device on a thread
of this process, so the simulated world's true payload orientation can be compared with what the
device reports. Rates are counted on the device's own clock (``time_boot_ms``)."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from gimbalctl import api, frames
from gimbalctl.errors import LinkError
from gimbalctl.kinematics import load_gimbal
from gimbalctl.mavlink import status as st
from gimbalctl.mavlink.device import DeviceOptions, GimbalDevice
from gimbalctl.mavlink.link import Link

from mavlink_clients import NAN, ArduPilotMount, M, PX4Manager, euler_q_ned, free_udp_port


class Running:
    """A device on sim:// served from a thread; :meth:`stop` ends it (braking) and re-raises its error."""

    def __init__(self, connect: str = "udpin", port: int | None = None, stop: str = "hold", path: str = "",
                 **options):
        self.port = port or free_udp_port()
        self.cfg, gimbal = load_gimbal(None)
        self.link = Link(path, baud=57600) if connect == "serial" else Link(f"{connect}:127.0.0.1:{self.port}")
        self.device = GimbalDevice(self.cfg, gimbal, self.link, DeviceOptions(**options))
        self.session = api.connect("sim://", self.cfg, on_cycle=self.device.on_cycle, stop=stop)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.device.run(self.session, self._stop)
        except BaseException as e:      # noqa: BLE001 - re-raised in the test's thread
            self.error = e

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(20)
        assert not self.thread.is_alive()
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        if self.thread.is_alive():
            self._stop.set()
            self.thread.join(20)
        self.session.close()
        self.link.close()


@pytest.fixture
def running():
    made: list[Running] = []

    def start(**options) -> Running:
        made.append(Running(**options))
        return made[-1]

    yield start
    for r in made:
        r.close()


def _angle_deg(a, b) -> float:
    return 2 * math.degrees(math.acos(min(1.0, abs(float(np.dot(np.asarray(a, float), np.asarray(b, float)))))))


def _rate_hz(statuses) -> float:
    t = [m.time_boot_ms for m in statuses]
    return (len(t) - 1) / ((t[-1] - t[0]) * 1e-3)


def test_ardupilot_mount_discovers_drives_and_reads_back(running):
    dev = running()
    ap = ArduPilotMount(dev.port)
    try:
        assert ap.discover(), "no gimbal heartbeat"
        assert ap.device == (1, 154)
        hb = [m for m in ap.of("HEARTBEAT")][-1]
        assert hb.type == M.MAV_TYPE_GIMBAL and hb.autopilot == M.MAV_AUTOPILOT_INVALID
        info = ap.get_information()
        assert info is not None and info.vendor_name == "gimbalctl" and info.model_name == "yaw-pitch-roll"
        assert info.cap_flags == st.cap_flags(dev.cfg, earth_frame=True)
        assert (math.degrees(info.pitch_min), math.degrees(info.pitch_max)) == pytest.approx((-135, 45), abs=1e-4)
        acks = [a for a in ap.of("COMMAND_ACK") if a.command == M.MAV_CMD_REQUEST_MESSAGE]
        assert acks and acks[0].result == M.MAV_RESULT_ACCEPTED
        assert acks[0].target_system == 1 and acks[0].target_component == 1

        ap.set_interval(M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, 40_000)      # 25 Hz
        assert ap.wait_for(lambda: any(a.command == M.MAV_CMD_SET_MESSAGE_INTERVAL for a in ap.of("COMMAND_ACK")))
        n0 = len(ap.statuses())
        target = euler_q_ned(0.0, math.radians(-30), math.radians(20))     # 30° down, 20° right
        ap.stream(1.2, target)                       # 50 Hz SET_ATTITUDE + AUTOPILOT_STATE
        ap.stream(0.5, target)
        stream = ap.statuses()[n0 + 2:]
        assert len(stream) >= 20
        assert _rate_hz(stream) == pytest.approx(25.0, rel=0.08)
        gaps = np.diff([m.time_boot_ms for m in stream])
        assert np.mean(gaps > 1.5 * 40) < 0.05                  # slots lost to jitter, counted on its clock
        last = stream[-1]
        assert (last.target_system, last.target_component) == (0, 0)
        assert bin(last.flags & (st.YAW_IN_VEHICLE_FRAME | st.YAW_IN_EARTH_FRAME)).count("1") == 1
        assert last.delta_yaw == pytest.approx(0.0, abs=1e-4)    # the vehicle's yaw, from its (level, north) state
        assert last.failure_flags == 0                           # a manager is heard, nothing at a limit
        assert _angle_deg(last.q, target) < 0.5                  # where it was told to look
        assert max(abs(w) for w in (last.angular_velocity_x, last.angular_velocity_y, last.angular_velocity_z)) < 0.05
        assert dev.device.counts.refused == {}
    finally:
        ap.close()
    dev.stop()
    true_q = dev.session.bus.world.payload_quat()              # the simulated payload, after the stop
    assert _angle_deg(frames.from_ned(tuple(last.q)), true_q) < 0.3


def test_ardupilot_retract_parks_and_a_target_beyond_the_limits_is_clipped(running):
    dev = running()
    ap = ArduPilotMount(dev.port)
    try:
        assert ap.discover() and ap.get_information() is not None
        ap.retract(1.2)
        s = ap.statuses()[-1]
        assert s.flags & st.RETRACT
        park = dev.cfg.orientations["park"].joints                 # lens down
        assert _angle_deg(frames.from_ned(tuple(s.q)), dev.device.gimbal.fk_quat_scalar(park)) < 0.5
        # 70° up is beyond pitch's −45°: clipped there, reported at the pitch limit, never commanded past it
        ap.stream(1.2, euler_q_ned(0.0, math.radians(70), 0.0), flags=0)      # vehicle frame: live control
        s = ap.statuses()[-1]
        assert not s.flags & st.RETRACT
        assert s.failure_flags & st.AT_PITCH_LIMIT and not s.failure_flags & (st.AT_ROLL_LIMIT | st.AT_YAW_LIMIT)
        assert _angle_deg(s.q, euler_q_ned(0.0, math.radians(45), 0.0)) < 0.5
    finally:
        ap.close()
    dev.stop()
    assert dev.device.fault is None                  # the bus refuses any goal past a limit: none was sent
    assert dev.session.read().joints[1] == pytest.approx(math.radians(-45), abs=math.radians(0.3))


def test_px4_manager_rates_neutral_timeout_and_malformed_messages(running):
    dev = running(command_timeout=0.4)
    px = PX4Manager(dev.port)
    try:
        info = px.find_device()                                 # broadcast request, answered
        assert info is not None
        assert any(a.command == M.MAV_CMD_REQUEST_MESSAGE and a.result == M.MAV_RESULT_ACCEPTED
                   for a in px.of("COMMAND_ACK"))
        px.stream(0.7, euler_q_ned(0.0, math.radians(-20), 0.0))
        s0 = px.statuses()[-1]
        assert _angle_deg(s0.q, euler_q_ned(0.0, math.radians(-20), 0.0)) < 0.5
        # rate-only (NaN q): yaw right at 0.6 rad/s, roll and pitch not commanded
        px.stream(0.8, (NAN,) * 4, rates=(NAN, NAN, 0.6))
        n = len(px.statuses())
        px.run_for(1.3)                                         # silence: after 0.4 s the rates stop (hold)
        held = px.statuses()[n:]
        yaw = [math.atan2(2 * (m.q[0] * m.q[3] + m.q[1] * m.q[2]), 1 - 2 * (m.q[2] ** 2 + m.q[3] ** 2)) for m in held]
        assert yaw[-1] > 0.3                                    # turned right (NED yaw +)
        # and stopped: held over the window's last 0.3 s of the device's own time (0.4 s timeout and
        # the brake are long over by then, however late the client saw the statuses)
        t_end = held[-1].time_boot_ms
        last = [a for a, m in zip(yaw, held) if m.time_boot_ms >= t_end - 300]
        assert len(last) >= 3 and max(last) - min(last) < math.radians(0.3)
        # malformed or contradictory: ignored and counted, the pose stays
        before = dev.device.counts.refused.copy()
        for _ in range(3):
            px.set_attitude(st.YAW_IN_VEHICLE_FRAME | st.YAW_IN_EARTH_FRAME, (1, 0, 0, 0))
            px.set_attitude(0, (1.0, NAN, 0.0, 0.0))
            px.set_attitude(0, (3.0, 0.0, 0.0, 0.0))
            px.set_attitude(0, (NAN,) * 4)
            px.set_attitude(0, (1, 0, 0, 0), target=(1, 99))   # another component's
        px.run_for(0.3)
        got = dev.device.counts.refused - before
        assert got == {"both yaw-frame flags": 3, "quaternion partly NaN": 3, "quaternion not unit length": 3,
                       "no attitude and no rate": 3, "not addressed to this gimbal": 3}
        assert abs(_angle_deg(px.statuses()[-1].q, held[-1].q)) < 0.3
        # neutral: home (level, straight ahead)
        px.stream(1.0, (NAN,) * 4, flags=st.NEUTRAL)
        s = px.statuses()[-1]
        assert s.flags & st.NEUTRAL and _angle_deg(s.q, (1, 0, 0, 0)) < 0.5
    finally:
        px.close()
    dev.stop()


def test_no_manager_and_neutral_on_timeout(running):
    dev = running(command_timeout=0.3, on_timeout="neutral", manager_timeout=1.5)
    ap = ArduPilotMount(dev.port)
    try:
        assert ap.discover() and ap.get_information() is not None
        ap.stream(0.8, euler_q_ned(0.0, math.radians(-40), math.radians(-30)))
        assert not ap.statuses()[-1].failure_flags & st.NO_MANAGER
        s = ap.statuses()[-1]
        assert _angle_deg(s.q, euler_q_ned(0.0, math.radians(-40), math.radians(-30))) < 0.5
        # the autopilot goes quiet (no heartbeat, no commands): neutral after 0.3 s, NO_MANAGER after 1.5 s
        ap._hb_t = math.inf
        ap.wait_for(lambda: bool(ap.statuses()) and ap.statuses()[-1].failure_flags & st.NO_MANAGER
                    and _angle_deg(ap.statuses()[-1].q, (1, 0, 0, 0)) < 0.5, limit=6.0)
        s = ap.statuses()[-1]
        assert s.failure_flags & st.NO_MANAGER and s.flags & st.NEUTRAL
        assert _angle_deg(s.q, (1, 0, 0, 0)) < 0.5
    finally:
        ap.close()
    dev.stop()


def test_a_lost_tcp_link_stops_the_gimbal_with_its_stop_action(running):
    port = free_udp_port()
    ap = ArduPilotMount(port, scheme="tcpin")            # the autopilot's TCP port (as SITL's 5760)
    dev = running(connect="tcp", port=port, stop="torque_off")
    try:
        assert ap.discover() and ap.get_information() is not None
        ap.stream(0.5, euler_q_ned(0.0, math.radians(-15), 0.0))
        assert dev.session.bus.torque_enabled
    finally:
        ap.close()                                     # the autopilot goes away
    dev.thread.join(20)
    assert isinstance(dev.error, LinkError) and "closed" in str(dev.error)
    dev.session.close(dev.error)                       # what the command's with-block does
    assert [fw.torque_enabled for fw in dev.session.bus.world.servos] == [False] * 3


def test_a_serial_link(running):
    """--connect /dev/tty… with a baud: the device on one end of a pseudo-terminal, an autopilot on the other."""
    import os
    import select
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    dev = running(connect="serial", port=0, path=os.ttyname(slave))
    os.close(slave)
    enc, dec = M.MAVLink(None, srcSystem=7, srcComponent=1), M.MAVLink(None)
    got: list = []
    try:
        def send(msg) -> None:
            os.write(master, msg.pack(enc))

        deadline = 200
        while deadline and not any(m.get_type() == "GIMBAL_DEVICE_INFORMATION" for m in got):
            deadline -= 1
            send(enc.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, M.MAV_STATE_ACTIVE))
            send(enc.command_long_encode(0, 0, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                         M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION, 0, 0, 0, 0, 0, 0))
            while select.select([master], [], [], 0.05)[0]:
                got.extend(dec.parse_buffer(os.read(master, 4096)) or [])
    finally:
        dev.stop()
        os.close(master)
    beats = [m for m in got if m.get_type() == "HEARTBEAT"]
    assert beats and beats[-1].get_srcSystem() == 7 and beats[-1].get_srcComponent() == 154   # the autopilot's sysid
    info = next(m for m in got if m.get_type() == "GIMBAL_DEVICE_INFORMATION")
    assert info.model_name == "yaw-pitch-roll"
