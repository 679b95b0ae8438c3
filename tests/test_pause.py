"""Pause and resume of a playback (controller ``pause`` event; the CLI's space key drives it).

Synchronised on the cycles themselves (an ``on_cycle`` hook sets and clears the event), never on
wall-clock time."""
from __future__ import annotations

import os
import pty
import queue
import signal
import subprocess
import sys
import termios
import threading

import numpy as np
import pytest

import gimbalctl
from gimbalctl.keys import PauseKey
from gimbalctl.telemetry import read_recording

from conftest import GIMBALCTL, REPO, TRAJECTORIES

TRAJ = str(TRAJECTORIES / "lock-pass.csv")


class _Pauser:
    """Sets ``event`` at the first trajectory cycle with τ ≥ ``at``; clears it after ``hold`` held cycles."""

    def __init__(self, event: threading.Event, at: float, hold: int = 60):
        self.event, self.at, self.hold = event, at, hold
        self.held = 0
        self.paused_tau: float | None = None
        self.cycles: list = []

    def __call__(self, c) -> None:
        self.cycles.append(c)
        if self.paused_tau is None and c.traj_t is not None and c.traj_t >= self.at:
            self.paused_tau = c.traj_t
            self.event.set()
        elif self.event.is_set():
            self.held += 1
            if self.held >= self.hold:
                self.event.clear()


def test_pause_brakes_holds_and_resumes_where_it_paused(tmp_path):
    pause = threading.Event()
    w = _Pauser(pause, at=2.0)
    rec = tmp_path / "p.csv"
    with gimbalctl.connect(on_cycle=w, record=rec) as g:
        mv = g.play(TRAJ, pause=pause)
        cfg = g.config
    assert mv.ok and mv.result.pauses == 1
    tau = [c.traj_t for c in w.cycles]
    i_pause = next(i for i, t in enumerate(tau) if t == w.paused_tau)
    # after the pause: brake and hold (no trajectory samples), then the trajectory again from where it
    # paused — not from where the clock would have been, and not from the start
    j = next(i for i in range(i_pause + 1, len(tau)) if tau[i] is not None)
    assert j - i_pause > w.hold
    assert tau[j] == pytest.approx(w.paused_tau, abs=1e-9)
    played = [t for t in tau[j:] if t is not None]
    assert played == sorted(played) and played[-1] == pytest.approx(max(t for t in tau if t is not None))
    # the held pose is constant and the whole run stays within every joint limit
    q = np.array([c.commanded for c in w.cycles])
    held = q[i_pause + 1 + 40: i_pause + w.hold]          # braking is over by then
    assert np.ptp(held, axis=0).max() < 1e-12
    dt = 1.0 / cfg.bus.rate_hz
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    vmax = np.array([jc.max_velocity for jc in cfg.joints])
    amax = np.array([jc.max_acceleration for jc in cfg.joints])
    assert (np.abs(v) <= vmax * 1.001).all()
    assert (np.abs(a) <= amax * 1.001).all()
    lo = np.array([jc.min for jc in cfg.joints])
    hi = np.array([jc.max for jc in cfg.joints])
    assert ((q >= lo - 1e-12) & (q <= hi + 1e-12)).all()
    # the recording says so
    text = rec.read_text()
    assert f"# paused at {w.paused_tau:.3f} s" in text and f"# resumed at {w.paused_tau:.3f} s" in text
    assert len(read_recording(rec)["t_s"]) == len(w.cycles)


def test_no_pause_event_plays_straight_through():
    pause = threading.Event()
    seen = []
    with gimbalctl.connect(on_cycle=seen.append) as g:
        mv = g.play(TRAJ, pause=pause)
    assert mv.ok and mv.result.pauses == 0
    tau = [c.traj_t for c in seen if c.traj_t is not None]
    assert tau == sorted(tau)


class _Key(PauseKey):
    """A PauseKey that tells the test each toggle."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.toggled = threading.Event()

    def toggle(self):
        super().toggle()
        self.toggled.set()


def test_pause_key_reads_a_terminal():
    """A pseudo-terminal as stdin: cbreak mode while inside, space toggles, the mode restored after."""
    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "r", closefd=False) as stream:
            before = termios.tcgetattr(slave)
            said = []
            k = _Key(stream, say=said.append)
            with k as ev:
                assert not (termios.tcgetattr(slave)[3] & termios.ICANON)
                assert said == ["space pauses and resumes, Ctrl-C stops"]
                os.write(master, b"x ")
                assert k.toggled.wait(10) and ev.is_set()
                k.toggled.clear()
                os.write(master, b"q")          # not space: nothing
                os.write(master, b" ")
                assert k.toggled.wait(10) and not ev.is_set()
            assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_play_pauses_on_space_from_a_terminal(tmp_path):
    """The CLI: stdin a terminal, ``play --loop`` on sim:// (real time); space, space, Ctrl-C."""
    master, slave = pty.openpty()
    rec = tmp_path / "r.csv"
    p = subprocess.Popen([GIMBALCTL, "play", TRAJ, "--loop", "--no-progress",
                          "--record", str(rec)], stdin=slave, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=REPO)
    lines: "queue.Queue[str]" = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in p.stderr], daemon=True).start()

    def wait_for(text):
        while True:
            line = lines.get(timeout=60)
            if text in line:
                return line

    try:
        wait_for("space pauses and resumes")
        os.write(master, b" ")
        paused = wait_for("paused at")
        os.write(master, b" ")
        resumed = wait_for("resumed at")
        assert paused.split("at")[1] == resumed.split("at")[1]
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
        os.close(master)
        os.close(slave)
    assert p.returncode == 130
    assert "paused 1×" in out and "play " in out
    assert "# paused at" in rec.read_text()
