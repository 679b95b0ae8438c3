"""Every fault kind of the emulator against `gimbalctl play` on dxl://: exit code, torque on every
servo at the end, and a recording that parses and notes the fault.

Each fault is injected when a state is reached (torque on at every servo and 100 packets since,
seen under the emulator's lock), never at a wall-clock time that could race the start of the run.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from gimbalctl.cli import main
from gimbalctl.config import load_config
from gimbalctl.telemetry import read_recording

from conftest import CONFIGS

emulator = pytest.importorskip("gimbalctl_sim.emulator")
CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")
ON, OFF = 1, 0


@dataclass(frozen=True)
class Case:
    """A fault injected once torque is on, and what the run must end with."""

    fault: str
    rc: int
    torque: tuple[int, int, int]     # Torque Enable of servos 1, 2, 3 at the end
    noted: str                       # in the recording: a fault column entry or a '# stopped:' note
    stderr: tuple[str, ...] = ()


CASES = [
    # ridden out: a few lost or corrupted replies, counted as missed reads
    Case("drop:id=2:count=2", 0, (OFF, OFF, OFF), "missed read"),
    Case("crc:id=1:count=2", 0, (OFF, OFF, OFF), "missed read"),
    # late replies within the timeout: cycles overrun, nothing fails
    Case("delay:id=3:ms=8", 0, (OFF, OFF, OFF), "overrun"),
    # the run stops; a servo that still hears the bus is switched off
    Case("drop:id=2", 1, (OFF, OFF, OFF), "# stopped:", ("servo 2",)),
    Case("crc:id=1", 1, (OFF, OFF, OFF), "# stopped:"),
    Case("hwerror:id=2:bits=0x20", 1, (OFF, OFF, OFF), "overload", ("servo 2", "overload")),
    # an unreachable servo cannot be switched off: it is left to its bus watchdog, holding
    Case("disconnect:id=2", 1, (OFF, ON, OFF), "# stopped:",
         ("servo 2 (pitch) does not answer", "watchdog", "torque on, holding")),
    Case("disconnect", 1, (ON, ON, ON), "# stopped:", ("watchdog", "torque on, holding")),
]


def _trajectory(path: Path) -> Path:
    """A gentle 1.5 s move (yaw 0 → 30°, pitch 0 → 20°)."""
    path.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n1.5,30,20,0\n")
    return path


def _torque(emu) -> tuple[int, ...]:
    with emu.lock:
        return tuple(int(fw.regs[64]) for fw in emu.world.servos)


def _packets(emu) -> int:
    with emu.lock:
        return int(emu.stats["packets"])


def _inject_when_moving(emu, fault: str, done: threading.Event, injected: threading.Event) -> None:
    """Inject ``fault`` once torque is on at every servo and the host has sent 100 more packets
    (some 50 cycles: the run is moving)."""
    start = None
    while not done.is_set():
        if start is None and _torque(emu) == (ON, ON, ON):
            start = _packets(emu)
        if start is not None and _packets(emu) >= start + 100:
            emu.inject(fault)
            injected.set()
            return
        time.sleep(0.002)


def test_every_fault_kind_is_covered():
    kinds = {c.fault.split(":")[0] for c in CASES}
    assert kinds == set(emulator.FAULT_KINDS)


@pytest.mark.parametrize("case", CASES, ids=[c.fault for c in CASES])
def test_fault(case: Case, tmp_path: Path, capsys, fast_thread_switch) -> None:
    traj = _trajectory(tmp_path / "t.csv")
    rec_path = tmp_path / "rec.csv"
    done, injected = threading.Event(), threading.Event()
    with emulator.Emulator(CFG, seed=1) as emu:
        th = threading.Thread(target=_inject_when_moving, args=(emu, case.fault, done, injected), daemon=True)
        th.start()
        try:
            rc = main(["play", str(traj), "--bus", f"dxl://{emu.port}?timeout_ms=50", "--record", str(rec_path)])
        finally:
            done.set()
            th.join()
        torque = _torque(emu)
    out, err = capsys.readouterr()
    assert injected.is_set(), "torque never came on: the fault was not injected"
    assert rc == case.rc, err
    assert torque == case.torque
    for text in case.stderr:
        assert text in err
    if case.rc:
        assert err.startswith("gimbalctl: error:") and "Traceback" not in err
    else:
        assert "end after" in out
    rec = read_recording(rec_path)                  # intact: it parses
    assert len(rec) > 40                            # it was moving when the fault came
    text = rec_path.read_text()
    if case.noted == "overrun":
        assert rec["overrun"].sum() > 0
    elif case.noted.startswith("#"):
        assert case.noted in text
    else:
        assert any(case.noted in f for f in rec.faults), rec.faults[:5]
