"""Autopilot-side MAVLink clients for the gimbal device's tests, written with pymavlink as the
autopilots behave (see shared/reference/mavlink-gimbal-v2.md):

* :class:`ArduPilotMount` — ``AP_Mount_MAVLink``: waits for a HEARTBEAT of type GIMBAL from
  component 154, sends a targeted REQUEST_MESSAGE(GIMBAL_DEVICE_INFORMATION) every second until
  the information arrives, then streams GIMBAL_DEVICE_SET_ATTITUDE and
  AUTOPILOT_STATE_FOR_GIMBAL_DEVICE at 50 Hz (flags ROLL|PITCH|YAW_LOCK or 0, never the yaw-frame
  bits; retract as NaN q, zero rates);
* :class:`PX4Manager` — PX4's gimbal manager: a broadcast REQUEST_MESSAGE every second until a
  device answers, SET_ATTITUDE at 20 Hz with per-axis LOCK bits.

Both are UDP clients (``udpout``) of a device listening with ``udpin``; every message they receive
is kept in :attr:`Client.log` in arrival order. Waiting loops have generous wall-clock limits as a
safety net only: what the tests assert is counted in messages or on the device's own clock
(``time_boot_ms``), never in wall time.
"""
from __future__ import annotations

import math
import os
import socket
import time
from typing import Any, Callable

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink
NAN = math.nan


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Client:
    """A MAVLink peer of the device: ``sysid``/``compid`` are the autopilot's."""

    def __init__(self, port: int, sysid: int = 1, compid: int = 1, scheme: str = "udpout"):
        self.conn = mavutil.mavlink_connection(f"{scheme}:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid)
        self.mav = self.conn.mav
        self.log: list[Any] = []
        self.device: tuple[int, int] | None = None
        self._hb_t = -math.inf

    def close(self) -> None:
        self.conn.close()

    def heartbeat(self, every: float = 1.0) -> None:
        now = time.monotonic()
        if now - self._hb_t >= every:
            self._hb_t = now
            self.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, M.MAV_STATE_ACTIVE)

    def poll(self, wait: float = 0.0) -> None:
        """Receive what has arrived (waiting up to ``wait`` s for the first message)."""
        end = time.monotonic() + wait
        while True:
            m = self.conn.recv_msg()
            if m is None:
                if time.monotonic() >= end:
                    return
                time.sleep(0.001)
                continue
            self.log.append(m)
            if m.get_type() == "HEARTBEAT" and m.type == M.MAV_TYPE_GIMBAL and m.get_srcComponent() == 154:
                self.device = (m.get_srcSystem(), m.get_srcComponent())

    def of(self, kind: str) -> list[Any]:
        return [m for m in self.log if m.get_type() == kind]

    def run_for(self, seconds: float, step: Callable[[], None] | None = None, hz: float = 50.0) -> None:
        """Call ``step`` at ``hz`` (and keep the heartbeat and receiving going) for ``seconds``."""
        end = time.monotonic() + seconds
        nxt = time.monotonic()
        while time.monotonic() < end:
            self.heartbeat()
            if step is not None and time.monotonic() >= nxt:
                step()
                nxt += 1.0 / hz
            self.poll(min(0.005, max(0.0, nxt - time.monotonic())))

    def wait_for(self, pred: Callable[[], bool], limit: float = 15.0, every: Callable[[], None] | None = None,
                 period: float = 1.0) -> bool:
        """Poll until ``pred()``; ``every()`` is called at once and then every ``period`` s."""
        end = time.monotonic() + limit
        nxt = time.monotonic()
        while time.monotonic() < end:
            self.heartbeat()
            if every is not None and time.monotonic() >= nxt:
                every()
                nxt += period
            self.poll(0.01)
            if pred():
                return True
        return False

    # ------------------------------------------------------------------ messages
    def request_information(self, broadcast: bool = False) -> None:
        ts, tc = (0, 0) if broadcast or self.device is None else self.device
        self.mav.command_long_send(ts, tc, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                   M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION, 0, 0, 0, 0, 0, 0)

    def set_interval(self, msg_id: int, interval_us: float) -> None:
        ts, tc = self.device or (0, 0)
        self.mav.command_long_send(ts, tc, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0)

    def set_attitude(self, flags: int, q: tuple[float, float, float, float],
                     rates: tuple[float, float, float] = (NAN, NAN, NAN), target: tuple[int, int] | None = None) -> None:
        ts, tc = target or self.device or (1, 154)
        self.mav.gimbal_device_set_attitude_send(ts, tc, flags, q, *rates)

    def autopilot_state(self, q_ned: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
                        yaw_rate: float = 0.0, delay_us: int = 0) -> None:
        ts, tc = self.device or (1, 154)
        self.mav.autopilot_state_for_gimbal_device_send(
            ts, tc, int(time.monotonic() * 1e6), q_ned, delay_us, 0.0, 0.0, 0.0, 0, yaw_rate,
            0, M.MAV_LANDED_STATE_IN_AIR, NAN)

    def statuses(self) -> list[Any]:
        return self.of("GIMBAL_DEVICE_ATTITUDE_STATUS")


def euler_q_ned(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """MAVLink's quaternion (w, x, y, z) of roll, pitch, yaw (rad, 3-2-1, FRD/NED as the autopilots use)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


class ArduPilotMount(Client):
    """What ArduPilot's ``AP_Mount_MAVLink`` does with a MAVLink gimbal."""

    def discover(self, limit: float = 15.0) -> bool:
        """Heartbeats until the gimbal's HEARTBEAT (type GIMBAL, compid 154) is heard."""
        return self.wait_for(lambda: self.device is not None, limit)

    def get_information(self, limit: float = 15.0) -> Any:
        """A targeted REQUEST_MESSAGE every second until GIMBAL_DEVICE_INFORMATION arrives."""
        ok = self.wait_for(lambda: bool(self.of("GIMBAL_DEVICE_INFORMATION")), limit, every=self.request_information)
        return self.of("GIMBAL_DEVICE_INFORMATION")[0] if ok else None

    def stream(self, seconds: float, q_ned: tuple[float, float, float, float], flags: int = 0,
               vehicle_q_ned: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)) -> None:
        """50 Hz SET_ATTITUDE (angle target: NaN rates) and AUTOPILOT_STATE_FOR_GIMBAL_DEVICE."""
        def step() -> None:
            self.set_attitude(flags, q_ned)
            self.autopilot_state(vehicle_q_ned)
        self.run_for(seconds, step, hz=50.0)

    def retract(self, seconds: float) -> None:
        self.run_for(seconds, lambda: self.set_attitude(M.GIMBAL_DEVICE_FLAGS_RETRACT, (NAN,) * 4, (0.0, 0.0, 0.0)))


class PX4Manager(Client):
    """What PX4's gimbal manager (``output_mavlink.cpp``) does with a gimbal device."""

    def find_device(self, limit: float = 15.0) -> Any:
        """A broadcast REQUEST_MESSAGE every second until GIMBAL_DEVICE_INFORMATION arrives."""
        ok = self.wait_for(lambda: bool(self.of("GIMBAL_DEVICE_INFORMATION")), limit,
                           every=lambda: self.request_information(broadcast=True))
        return self.of("GIMBAL_DEVICE_INFORMATION")[0] if ok else None

    def stream(self, seconds: float, q_ned: tuple[float, float, float, float],
               flags: int = M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK,
               rates: tuple[float, float, float] = (NAN, NAN, NAN)) -> None:
        """20 Hz SET_ATTITUDE with per-axis lock flags (and the vehicle's state)."""
        def step() -> None:
            self.set_attitude(flags, q_ned, rates)
            self.autopilot_state()
        self.run_for(seconds, step, hz=20.0)
