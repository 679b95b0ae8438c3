"""``gimbalctl mavlink`` as a process over the Protocol 2.0 emulator (dxl:// on its pty), driven by the
ArduPilot-like client: servo faults injected into the emulator once the device streams (synchronised
on messages, not on time) show in the status's failure flags and the heartbeat's state; SIGTERM
then stops the device with torque off on every servo that still listens, exit 1 for the fault."""
from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
from typing import Iterator

import pytest

from gimbalctl.config import load_config
from gimbalctl.telemetry import read_recording
from gimbalctl.mavlink import status as st

from conftest import CONFIGS, GIMBALCTL
from mavlink_clients import ArduPilotMount, M, euler_q_ned, free_udp_port

emulator = pytest.importorskip("gimbalctl_sim.emulator")
CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")


def _device(emu, port: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([GIMBALCTL, "mavlink", "--bus", f"dxl://{emu.port}?timeout_ms=50",
                             "--connect", f"udpin:127.0.0.1:{port}", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


@contextlib.contextmanager
def _driven(emu, port: int, *extra: str) -> Iterator[tuple[subprocess.Popen, ArduPilotMount]]:
    """The device process and an ArduPilot-like client on it; both gone on the way out."""
    p = _device(emu, port, *extra)
    ap = ArduPilotMount(port)
    try:
        yield p, ap
    finally:
        ap.close()
        if p.poll() is None:
            p.kill()
            p.wait()


def test_servo_faults_become_failure_flags_and_sigterm_leaves_torque_off(fast_thread_switch):
    port = free_udp_port()
    with emulator.Emulator(CFG, seed=3) as emu:
        with _driven(emu, port) as (p, ap):
            assert ap.discover(limit=30), "no gimbal heartbeat"
            assert ap.get_information() is not None
            target = euler_q_ned(0.0, math.radians(-25), math.radians(15))
            ap.stream(1.2, target)
            healthy = ap.statuses()[-1]
            assert healthy.failure_flags == 0
            assert 2 * math.degrees(math.acos(min(1.0, abs(sum(a * b for a, b in zip(healthy.q, target)))))) < 1.0
            assert ap.of("HEARTBEAT")[-1].system_status == M.MAV_STATE_ACTIVE
            # lost replies from the pitch servo: ridden out by the loop, reported as COMMS_ERROR
            emu.inject(f"drop:id=2:p=0.3:at={emu.elapsed():.3f}:count=12")
            n = len(ap.statuses())
            h = len(ap.of("HEARTBEAT"))
            assert ap.wait_for(lambda: any(m.failure_flags & st.COMMS_ERROR for m in ap.statuses()[n:])
                               and any(m.system_status == M.MAV_STATE_CRITICAL for m in ap.of("HEARTBEAT")[h:]),
                               limit=10, every=lambda: ap.set_attitude(0, target), period=0.02)
            # an overload latched in the roll servo: the loop stops with torque off, the device says so
            emu.inject(f"hwerror:id=3:bits=0x20:at={emu.elapsed():.3f}")
            n = len(ap.statuses())
            assert ap.wait_for(lambda: any(m.failure_flags & st.MOTOR_ERROR for m in ap.statuses()[n:])
                               and ap.of("HEARTBEAT")[-1].system_status == M.MAV_STATE_EMERGENCY,
                               limit=10, every=lambda: ap.set_attitude(0, target), period=0.02)
            assert not ap.statuses()[-1].failure_flags & (st.POWER_ERROR | st.ENCODER_ERROR)
            p.send_signal(signal.SIGTERM)
            out, err = p.communicate(timeout=20)
        with emu.lock:
            torque = [fw.regs[64] for fw in emu.world.servos]
    assert p.returncode == 1, err
    assert "servo 3" in err and "overload" in err
    assert torque == [0, 0, 0]


def test_sigterm_brakes_and_runs_the_stop_action(fast_thread_switch, tmp_path):
    port = free_udp_port()
    rec = tmp_path / "mavlink.csv"
    with emulator.Emulator(CFG) as emu:
        with _driven(emu, port, "--record", str(rec)) as (p, ap):
            assert ap.discover(limit=30) and ap.get_information() is not None
            ap.stream(0.8, euler_q_ned(0.0, math.radians(-10), 0.0))
            with emu.lock:
                assert [fw.regs[64] for fw in emu.world.servos] == [1, 1, 1]
            p.send_signal(signal.SIGTERM)
            out, err = p.communicate(timeout=20)
        with emu.lock:
            torque = [fw.regs[64] for fw in emu.world.servos]
    assert p.returncode == 143, err
    assert "GIMBAL_DEVICE_SET_ATTITUDE" in err and "mavlink: terminated" in out
    assert torque == [0, 0, 0]
    text = rec.read_text()                          # the recording, flushed on the way out
    assert "stopped: SIGTERM" in text and len(read_recording(rec)) > 50
