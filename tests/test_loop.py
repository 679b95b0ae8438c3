"""``loop=N`` / ``--loop N`` (issue 16), through the API and the CLI on ``sim://`` (sim time: deterministic)."""
from __future__ import annotations

from pathlib import Path

import pytest

import gimbalctl
from gimbalctl.cli import main
from gimbalctl.errors import InputError

TRAJ = str(Path(__file__).resolve().parent.parent / "trajectories" / "lock-pass.csv")


def _play(**play):
    rows: list = []
    with gimbalctl.connect(on_cycle=rows.append) as g:
        mv = g.play(TRAJ, **play)
        rate = g.rate_hz
        limits = [(j.max_velocity, j.max_acceleration) for j in g.config.joints]
    return mv, rows, rate, limits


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
