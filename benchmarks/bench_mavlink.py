"""The MAVLink gimbal device (``gimbalctl mavlink``) on sim:// (real time), driven over UDP loopback
by a pymavlink client in this process.

Printed (medians; the machine may be shared: the load average is printed at the start and the end):

* command-to-motion latency: SET_ATTITUDE received by the device → the first goal written towards
  it (goal ≤ 1 control period + 1 ms), and client send → goal written, beside the same figure for the
  peer input path, ``track --udp``'s JSON lines (:mod:`gimbalctl.live`) into the same live control;
* the status stream: GIMBAL_DEVICE_ATTITUDE_STATUS rate on the device's own clock (``time_boot_ms``)
  at the default 20 Hz and at 50 Hz (SET_MESSAGE_INTERVAL), and the jitter loss: the fraction of
  status slots missed (goal ≥ 10 Hz, < 1 %);
* CPU per message: the device thread's CPU time handling one SET_ATTITUDE (read, clip, hand to the
  loop) beside pymavlink's bare decode of the same bytes (the peer);
* the control loop's rate and overruns while the device serves 50 Hz commands (goal: the config's 200 Hz).

    .venv/bin/python benchmarks/bench_mavlink.py [--seconds 6] [--steps 40]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from gimbalctl import api, live  # noqa: E402
from gimbalctl.kinematics import load_gimbal  # noqa: E402
from gimbalctl.mavlink.device import DeviceOptions, GimbalDevice  # noqa: E402
from gimbalctl.mavlink.link import Link  # noqa: E402

M = mavutil.mavlink
NAN = math.nan


def loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return "?"


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def q_pitch(deg: float) -> tuple[float, float, float, float]:
    """MAVLink (FRD/NED) quaternion of a pitch of ``deg`` (nose up positive)."""
    a = math.radians(deg) / 2
    return (math.cos(a), 0.0, math.sin(a), 0.0)


class GoalLog:
    """Wraps a bus's write_goals: the wall time and goals of every write (the loop's thread)."""

    def __init__(self, bus):
        self.writes: list[tuple[float, tuple[float, ...]]] = []
        inner = bus.write_goals

        def write(q):
            self.writes.append((time.perf_counter(), tuple(q)))
            return inner(q)

        bus.write_goals = write

    def first_move_after(self, t: float) -> float | None:
        """The time of the first write after ``t`` whose goal differs from the one before it, if the
        goals were at rest at ``t`` (the last two writes before it equal); None otherwise."""
        before = [g for tw, g in self.writes if tw <= t][-2:]
        if len(before) < 2 or max(abs(a - b) for a, b in zip(*before)) > 1e-12:
            return None
        rest = before[-1]
        for tw, g in self.writes:
            if tw > t and max(abs(a - b) for a, b in zip(g, rest)) > 1e-12:
                return tw
        return None


def steps_of(n: int, send, hold: float = 0.4) -> list[float]:
    """Send ``n`` alternating pitch targets (0°, −10°), ``hold`` s apart; their send times."""
    sent = []
    for k in range(n):
        time.sleep(hold * (0.8 + 0.4 * ((k * 7919) % 13) / 13))     # off the control grid's phase
        sent.append(time.perf_counter())
        send(-10.0 if k % 2 == 0 else 0.0)
    time.sleep(hold)
    return sent


def time_handling(dev: GimbalDevice) -> list[float]:
    """Wrap the device's message handler: the device thread's CPU time (µs) per SET_ATTITUDE."""
    cpu: list[float] = []
    handle = dev._handle

    def timed(msg):
        c0 = time.thread_time_ns()
        handle(msg)
        if msg.get_type() == "GIMBAL_DEVICE_SET_ATTITUDE":
            cpu.append((time.thread_time_ns() - c0) * 1e-3)

    dev._handle = timed
    return cpu


def latency_mavlink(n: int, earth: bool = False) -> dict[str, object]:
    """Steps of SET_ATTITUDE; ``earth``: with the yaw lock and the vehicle's state at 50 Hz (stabilised)."""
    cfg, gimbal = load_gimbal(None)
    port = free_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    dev = GimbalDevice(cfg, gimbal, link, DeviceOptions(command_timeout=30.0))
    received: list[float] = []
    dev.on_set_attitude = received.append
    cpu = time_handling(dev)
    session = api.connect("sim://", cfg, on_cycle=dev.on_cycle, stop="hold")
    goals = GoalLog(session.bus)
    stop = threading.Event()
    th = threading.Thread(target=dev.run, args=(session, stop), daemon=True)
    th.start()
    client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    client.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, M.MAV_STATE_ACTIVE)
    flags = M.GIMBAL_DEVICE_FLAGS_YAW_LOCK if earth else 0
    lock = threading.Lock()                   # one sender at a time on the client's connection
    done = threading.Event()

    def vehicle_state() -> None:              # level, heading north, as an autopilot streams it
        while not done.wait(0.02):
            with lock:
                client.mav.autopilot_state_for_gimbal_device_send(1, 154, int(time.monotonic() * 1e6), (1, 0, 0, 0),
                                                                  0, 0, 0, 0, 0, NAN, 0, 0, NAN)

    def send(deg: float) -> None:
        with lock:
            client.mav.gimbal_device_set_attitude_send(1, 154, flags, q_pitch(deg), NAN, NAN, NAN)

    feeder = threading.Thread(target=vehicle_state, daemon=True)
    if earth:
        feeder.start()
    time.sleep(0.3)
    send(0.0)                                  # a lock with the vehicle's state: the switch to stabilised
    time.sleep(0.5)
    kind = type(dev._motion).__name__
    sent = steps_of(n, send)
    done.set()
    stop.set()
    th.join()
    session.close()
    link.close()
    client.close()
    rx = received[-len(sent):]
    pairs = [(ts, tr, goals.first_move_after(tr)) for ts, tr in zip(sent, rx)]
    recv_lat = [tw - tr for ts, tr, tw in pairs if tw is not None]
    send_lat = [tw - ts for ts, tr, tw in pairs if tw is not None]
    # the same bytes through pymavlink's decoder alone (the peer of the per-message CPU)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    buf = mav.gimbal_device_set_attitude_encode(1, 154, 0, q_pitch(-10), NAN, NAN, NAN).pack(mav)
    dec = M.MAVLink(None)
    t0 = time.thread_time_ns()
    for _ in range(2000):
        dec.parse_char(buf)
    decode_us = (time.thread_time_ns() - t0) * 1e-3 / 2000
    return {"recv_ms": recv_lat, "send_ms": send_lat, "cpu_us": cpu, "decode_us": decode_us,
            "rate_hz": session.rate_hz, "motion": kind}


def latency_json(n: int) -> list[float]:
    cfg, gimbal = load_gimbal(None)
    port = free_port()
    sock = live.udp_socket(f"127.0.0.1:{port}", False)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with api.connect("sim://", cfg, stop="hold") as g:
        goals = GoalLog(g.bus)
        with g.live(timeout=30.0) as h:
            stop_reading = live.start_reader(h.target, sock, report=lambda m: None, current=lambda: h.commanded)
            time.sleep(0.5)

            def send(deg: float) -> None:
                a = math.radians(-deg) / 2          # FLU pitch is minus MAVLink's
                out.sendto(json.dumps({"q": [math.cos(a), 0.0, math.sin(a), 0.0]}).encode() + b"\n",
                           ("127.0.0.1", port))

            sent = steps_of(n, send)
            stop_reading()
    out.close()
    return [goals.first_move_after(t) - t for t in sent if goals.first_move_after(t) is not None]


def status_stream(seconds: float, interval_us: float | None) -> dict[str, float]:
    cfg, gimbal = load_gimbal(None)
    port = free_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    dev = GimbalDevice(cfg, gimbal, link, DeviceOptions(command_timeout=30.0))
    cpu = time_handling(dev)
    session = api.connect("sim://", cfg, on_cycle=dev.on_cycle, stop="hold")
    stop = threading.Event()
    th = threading.Thread(target=dev.run, args=(session, stop), daemon=True)
    th.start()
    client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    client.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, M.MAV_STATE_ACTIVE)
    if interval_us is not None:
        client.mav.command_long_send(1, 154, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, interval_us, 0, 0, 0, 0, 0)
    t_end = time.perf_counter() + seconds
    stamps: list[int] = []
    nxt = time.perf_counter()
    while time.perf_counter() < t_end:
        if time.perf_counter() >= nxt:        # 50 Hz commands, as ArduPilot sends
            client.mav.gimbal_device_set_attitude_send(1, 154, 0, q_pitch(-10 * math.sin(nxt)), NAN, NAN, NAN)
            nxt += 0.02
        m = client.recv_match(type="GIMBAL_DEVICE_ATTITUDE_STATUS", blocking=True, timeout=0.005)
        if m is not None:
            stamps.append(m.time_boot_ms)
    stop.set()
    th.join()
    move = dev.move
    session.close()
    link.close()
    client.close()
    stamps = stamps[5:]                       # after the interval took effect
    interval_ms = (interval_us or 50_000) / 1000.0
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    span = (stamps[-1] - stamps[0]) / 1000.0
    missed = sum(max(0, round(g / interval_ms) - 1) for g in gaps)
    return {"rate": (len(stamps) - 1) / span, "loss": missed / (len(gaps) + missed),
            "loop_hz": move.cycles / move.duration if move and move.duration else float("nan"),
            "overruns": move.overruns if move else -1, "cycles": move.cycles if move else 0,
            "cpu_us": statistics.median(cpu) if cpu else float("nan"), "messages": len(cpu)}


def med(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def p(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="length of each status-stream run")
    ap.add_argument("--steps", type=int, default=40, help="target steps per latency run")
    args = ap.parse_args()
    print(f"load average at start: {loadavg()}")
    mv = latency_mavlink(args.steps)
    js = latency_json(args.steps)
    period_ms = 1000.0 / mv["rate_hz"]
    recv = [x * 1e3 for x in mv["recv_ms"]]
    send = [x * 1e3 for x in mv["send_ms"]]
    jsn = [x * 1e3 for x in js]
    print(f"control period {period_ms:.1f} ms; goal: received → goal written ≤ {period_ms + 1:.1f} ms")
    print(f"mavlink SET_ATTITUDE received → goal written: median {med(recv):.2f} ms, p90 {p(recv, 0.9):.2f}, "
          f"max {max(recv):.2f} ms ({len(recv)} steps)")
    print(f"client send → goal written: mavlink median {med(send):.2f} ms (p90 {p(send, 0.9):.2f}); "
          f"track --udp JSON median {med(jsn):.2f} ms (p90 {p(jsn, 0.9):.2f}); ratio mavlink/json "
          f"{med(send) / med(jsn):.2f}")
    ea = latency_mavlink(args.steps, earth=True)
    er = [x * 1e3 for x in ea["recv_ms"]]
    print(f"earth frame (yaw lock, {ea['motion']}): received → goal written median {med(er):.2f} ms, "
          f"p90 {p(er, 0.9):.2f}, max {max(er):.2f} ms ({len(er)} steps)")
    cpu = mv["cpu_us"]
    print(f"CPU per SET_ATTITUDE in the device thread, one every ~0.4 s (cold): median {med(cpu):.1f} µs "
          f"(p90 {p(cpu, 0.9):.1f}); pymavlink decode alone (warm) {mv['decode_us']:.1f} µs")
    for label, us in (("default 20 Hz", None), ("SET_MESSAGE_INTERVAL 50 Hz", 20_000)):
        s = status_stream(args.seconds, us)
        print(f"status {label}: {s['rate']:.2f} Hz on the device clock, jitter loss {100 * s['loss']:.2f} % "
              f"(goal ≥ 10 Hz, < 1 %); control loop {s['loop_hz']:.1f} Hz, {s['overruns']} overruns "
              f"in {s['cycles']} cycles; CPU per SET_ATTITUDE at 50 Hz {s['cpu_us']:.1f} µs "
              f"({s['messages']} messages; ratio to the bare decode {s['cpu_us'] / mv['decode_us']:.2f})")
    print(f"load average at end: {loadavg()}")


if __name__ == "__main__":
    main()
