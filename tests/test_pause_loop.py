"""Pause/resume during playback and ``loop=N`` (issue 16), through the API on ``sim://`` (sim time:
deterministic). The pause is injected at a cycle from ``on_cycle``, the resume M cycles later."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import gimbalctl
from gimbalctl.cli import main
from gimbalctl.errors import InputError

TRAJ = str(Path(__file__).resolve().parent.parent / "trajectories" / "lock-pass.csv")


def _play(pause_at: float | None = None, hold_cycles: int = 200, **play):
    rows, mark = [], {}
    g_box: list = []

    def on_cycle(c):
        rows.append(c)
        g = g_box[0]
        if pause_at is not None and "pause" not in mark and c.traj_t is not None and c.traj_t > pause_at:
            mark["pause"] = len(rows)
            g.pause()
        if "pause" in mark and "resume" not in mark and len(rows) == mark["pause"] + hold_cycles:
            mark["resume"] = len(rows)
            g.resume()

    with gimbalctl.connect(on_cycle=on_cycle) as g:
        g_box.append(g)
        mv = g.play(TRAJ, **play)
        rate = g.rate_hz
        limits = [(j.max_velocity, j.max_acceleration) for j in g.config.joints]
    return mv, rows, mark, rate, limits


def _kinematics(rows, rate):
    q = np.array([r.commanded for r in rows])
    v = np.diff(q, axis=0) * rate
    return v, np.diff(v, axis=0) * rate


def test_pause_brakes_within_the_limits_holds_and_resumes_smoothly():
    base, base_rows, _, rate, limits = _play()
    mv, rows, mark, rate, limits = _play(pause_at=1.0, hold_cycles=200)
    assert mv.stopped_by == "end" and base.stopped_by == "end"
    assert mark["pause"] and mark["resume"]
    assert len(rows) - len(base_rows) == pytest.approx(200, abs=25)   # about the cycles it held
    v, a = _kinematics(rows, rate)
    vmax = np.array([lim[0] for lim in limits])
    amax = np.array([lim[1] for lim in limits])
    assert (np.abs(v) <= vmax * (1 + 1e-9)).all()
    # across the pause and the resume (and the rest of the run) the acceleration stays within its limit
    seg = slice(mark["pause"] - 5, len(a))
    assert (np.abs(a[seg]) <= amax * (1 + 1e-9)).all(), np.degrees(np.abs(a[seg]).max(axis=0))
    # it held: a stretch of cycles with the goal still and the source time frozen
    p, r = mark["pause"], mark["resume"]
    held = [x.traj_t for x in rows[r - 100:r - 1]]
    assert max(held) == pytest.approx(min(held), abs=1e-12)
    assert np.abs(v[r - 100:r - 2]).max() < 1e-9
    assert 1.0 < held[0] < 1.3                      # braked along the path shortly after 1 s
    # no jump: the commanded velocity changes by at most amax·dt per cycle all along
    assert (np.abs(np.diff(v[p - 5:], axis=0)) <= amax / rate * (1 + 1e-9)).all()
    # the trajectory completes: the source time reaches its end
    ts = [x.traj_t for x in rows if x.traj_t is not None]
    assert max(ts) == pytest.approx(max(x.traj_t for x in base_rows if x.traj_t is not None), abs=0.01)
    assert (np.diff(ts) >= -1e-12).all()             # source time never runs backwards


def test_loop_n_plays_n_times_and_bad_counts_are_refused():
    once, rows1, *_ = _play()
    twice, rows2, *_ = _play(loop=2)
    assert twice.stopped_by == "end"
    starts = lambda rows: sum(1 for a, b in zip(rows, rows[1:]) if a.traj_t is None and b.traj_t is not None)
    assert starts(rows1) == 1 and starts(rows2) == 2
    for bad in (0, -1, 1.5, "x"):
        with gimbalctl.connect() as g, pytest.raises(InputError, match="loop"):
            g.play(TRAJ, loop=bad)


def test_unbounded_loop_on_sim_runs_in_real_time():
    """loop=True (until Ctrl-C) on sim:// keeps to the wall clock instead of racing sim time."""
    with gimbalctl.connect() as g:
        ctl = g.controller
        seen = []
        orig = ctl.run

        def run(source, **kw):
            seen.append(ctl.clock.realtime)
            raise KeyboardInterrupt           # as a Ctrl-C would, before anything moved
        ctl.run = run
        with pytest.raises(KeyboardInterrupt):
            g.play(TRAJ, loop=True)
        ctl.run = orig
        assert seen == [True]
        assert not ctl.clock.realtime          # restored after the run
        g.play(TRAJ, loop=2)                   # a bounded loop stays in sim time


def test_cli_loop_n(capsys):
    assert main(["play", TRAJ, "--loop", "2"]) == 0
    assert "play" in capsys.readouterr().out
    with pytest.raises(SystemExit) as ei:
        main(["play", TRAJ, "--loop", "0"])
    assert ei.value.code == 2
    assert "expected a number of plays ≥ 1, got 0" in capsys.readouterr().err


class _FakeSession:
    """What the key reader needs of a session; records the calls, signals the pause."""

    def __init__(self, realtime=True):
        import threading
        self.paused_event = threading.Event()
        self.calls = []
        self.controller = type("C", (), {"clock": type("K", (), {"realtime": realtime})()})()

    @property
    def paused(self):
        return self.paused_event.is_set()

    def pause(self):
        self.calls.append("pause")
        self.paused_event.set()

    def resume(self):
        self.calls.append("resume")
        self.paused_event.clear()


def test_space_key_pauses_only_on_a_terminal(capsys):
    import os
    import termios
    from gimbalctl.commands.control import _space_pauses

    g = _FakeSession()
    with _space_pauses(g):                   # the test's stdin is no terminal: no reader
        pass
    assert g.calls == []
    master, slave = os.openpty()
    try:
        with os.fdopen(os.dup(slave), "rb", buffering=0) as tty_in:
            before = termios.tcgetattr(slave)
            with _space_pauses(_FakeSession(realtime=False), stdin=tty_in):   # sim time: no reader
                assert termios.tcgetattr(slave) == before
            with _space_pauses(g, stdin=tty_in):
                os.write(master, b"x ")      # other keys are ignored; space pauses
                assert g.paused_event.wait(5.0)
            assert g.calls == ["pause", "resume"]      # left paused: resumed on the way out
            assert termios.tcgetattr(slave) == before  # the terminal restored
    finally:
        os.close(master)
        os.close(slave)
    assert "paused" in capsys.readouterr().err
