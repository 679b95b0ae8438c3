"""End to end: the same `gimbalctl play` on sim:// and on dxl://<emulator pty>, Ctrl-C, injected faults."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gimbalctl.cli import main
from gimbalctl.config import load_config
from gimbalctl.telemetry import read_recording

from conftest import CONFIGS, GIMBALCTL, REPO

emulator = pytest.importorskip("gimbalctl_sim.emulator")
CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")


def _url(emu) -> str:
    # The emulator serves from a thread of this (busy) test process, not in real time like a servo:
    # allow it 50 ms a reply instead of the wire-sized default, so a loaded CI machine is no fault.
    return f"dxl://{emu.port}?timeout_ms=50"


def _short_traj(path: Path, duration: float = 2.0) -> Path:
    """Tilt down through the lock and beyond (pitch 0 → 130°, passing nadir at 90°) in `duration` s."""
    rows = ["# euler: ZYX", "t,yaw_deg,pitch_deg,roll_deg", "0,10,0,0", f"{duration:g},10,130,0"]
    path.write_text("\n".join(rows) + "\n")
    return path


def _within_limits(rec) -> bool:
    return all(rec[f"cmd_{j.name}_deg"].min() >= math.degrees(j.min) - 1e-6
               and rec[f"cmd_{j.name}_deg"].max() <= math.degrees(j.max) + 1e-6 for j in CFG.joints)


@pytest.mark.parametrize("backend", ["sim", "dxl"])
def test_play_on_both_backends(backend, tmp_path, capsys):
    traj = _short_traj(tmp_path / "t.csv")
    rec_path = tmp_path / "rec.csv"
    if backend == "sim":
        rc = main(["play", str(traj), "--record", str(rec_path)])
    else:
        with emulator.Emulator(CFG) as emu:
            rc = main(["play", str(traj), "--bus", _url(emu), "--record", str(rec_path)])
            with emu.lock:
                torque = [fw.regs[64] for fw in emu.world.servos]
        assert torque == [0, 0, 0]          # stop action torque_off reached the servos
    out = capsys.readouterr().out
    assert rc == 0, out
    rec = read_recording(rec_path)
    assert _within_limits(rec)
    assert rec["cmd_pitch_deg"].max() > 89.0       # passed through the lock
    rms = float(np.sqrt(np.mean(rec["err_deg"] ** 2)))
    # sim:// runs in sim time (deterministic: 0.67° over all rows here). The emulator is paced to the wall clock, so
    # a loaded machine costs it cycles (0.5° quiet, up to 1.04° seen on 2 busy cores); without the lead
    # this trajectory tracks at 3.75° RMS (trajectory part), so 2° still fails when the lag compensation breaks.
    bound = 1.0 if backend == "sim" else 2.0
    assert rms < bound, f"{backend}: RMS tracking error {rms:.2f}°"
    assert "end after" in out


@pytest.mark.parametrize("sig,rc,note", [(signal.SIGINT, 130, "stopped: interrupted"),
                                         (signal.SIGTERM, 143, "stopped: SIGTERM")])
def test_signal_mid_run_leaves_torque_off_on_the_servos(tmp_path, sig, rc, note):
    traj = _short_traj(tmp_path / "t.csv", duration=8.0)
    rec_path = tmp_path / "rec.csv"
    with emulator.Emulator(CFG) as emu:
        p = subprocess.Popen([GIMBALCTL, "play", str(traj), "--bus", _url(emu),
                              "--record", str(rec_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:        # wait until it is moving with torque on
                with emu.lock:
                    on = all(fw.regs[64] == 1 for fw in emu.world.servos)
                if on:
                    break
                time.sleep(0.05)
            assert on, "torque never came on"
            time.sleep(1.0)
            p.send_signal(sig)
            out, err = p.communicate(timeout=20)
        finally:
            if p.poll() is None:
                p.kill()
        with emu.lock:
            torque = [fw.regs[64] for fw in emu.world.servos]
    assert p.returncode == rc, err
    assert torque == [0, 0, 0]
    rec = read_recording(rec_path)
    assert len(rec) > 100 and note in rec_path.read_text()


def test_injected_fault_is_reported_and_the_run_stops_safely(tmp_path, capsys):
    traj = _short_traj(tmp_path / "t.csv", duration=6.0)
    rec_path = tmp_path / "rec.csv"
    with emulator.Emulator(CFG, faults="hwerror:id=2:bits=0x20:at=2.0") as emu:
        rc = main(["play", str(traj), "--bus", _url(emu), "--record", str(rec_path)])
        with emu.lock:
            torque = [fw.regs[64] for fw in emu.world.servos]
    err = capsys.readouterr().err
    assert rc == 1
    assert "servo 2" in err and "overload" in err
    assert torque == [0, 0, 0]
    rec = read_recording(rec_path)                    # intact and readable
    assert len(rec) > 50 and _within_limits(rec)
    assert "stopped:" in rec_path.read_text()
    assert any("servo 2" in f and "overload" in f for f in rec.faults)     # the fault column


def test_bad_input_never_opens_the_bus(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n1,0.7071068,0,-0.7071068,0\n")    # pitch −90°: beyond −45°
    rc = main(["play", str(bad), "--bus", "dxl:///dev/does-not-exist", "--record", str(tmp_path / "r.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "pitch" in err
    assert not (tmp_path / "r.csv").exists()


@pytest.mark.parametrize("argv", [["torque", "on"], ["point", "--euler", "ZYX:20,30,0", "--degrees", "--stop", "hold"]])
def test_hold_outlasts_the_command_on_dxl(argv, capsys):
    """`torque on` and the stop action `hold` leave the servos holding after the process ends."""
    with emulator.Emulator(CFG) as emu:
        assert main([*argv, "--bus", _url(emu)]) == 0
        with emu.lock:
            torque = [fw.regs[64] for fw in emu.world.servos]
        assert torque == [1, 1, 1]
        assert main(["torque", "off", "--bus", _url(emu)]) == 0
        with emu.lock:
            assert [fw.regs[64] for fw in emu.world.servos] == [0, 0, 0]


def test_dropped_replies_are_ridden_out(tmp_path, capsys):
    """10 % of servo 2's replies lost: the run completes, counting the misses; a dead servo still stops it."""
    traj = _short_traj(tmp_path / "t.csv", duration=2.0)
    rec_path = tmp_path / "rec.csv"
    with emulator.Emulator(CFG, faults="drop:id=2:p=0.1", seed=1) as emu:
        rc = main(["play", str(traj), "--bus", _url(emu).replace("timeout_ms=50", "timeout_ms=20"),
                   "--record", str(rec_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "missed reads" in out
    rec = read_recording(rec_path)
    assert any("missed read" in f for f in rec.faults)
    with emulator.Emulator(CFG, faults="disconnect:id=2:at=1.5", seed=1) as emu:
        rc = main(["play", str(traj), "--bus", _url(emu).replace("timeout_ms=50", "timeout_ms=20")])
        with emu.lock:
            torque = [fw.regs[64] for fw in emu.world.servos]
    assert rc == 1 and "servo 2" in capsys.readouterr().err
    assert torque[0] == 0 and torque[2] == 0          # the servos that still listen were switched off


def test_reboot_clears_a_latched_fault(capsys):
    with emulator.Emulator(CFG, faults="hwerror:id=3:bits=0x20:at=0") as emu:
        time.sleep(0.1)
        assert main(["torque", "on", "--bus", _url(emu)]) == 1
        assert "overload" in capsys.readouterr().err
        assert main(["reboot", "--joint", "roll", "--bus", _url(emu)]) == 0
        assert "hardware errors now: none" in capsys.readouterr().out
        assert main(["torque", "on", "--bus", _url(emu)]) == 0
        assert main(["torque", "off", "--bus", _url(emu)]) == 0
