"""play --follow: the time-faithful, jerk-limited follower (gimbalctl.follow) keeps the source's clock,
stays within the limits (the playback's own check passes) and reports its deviation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.cli import main
from gimbalctl.controller import ControllerOptions, playback_for
from gimbalctl.errors import InfeasibleError, InputError
from gimbalctl.follow import follow
from gimbalctl.interpolate import quat_exp
from gimbalctl.kinematics import load_gimbal
from gimbalctl.plan import plan_play
from gimbalctl.trajectory import Trajectory

CFG, GIMBAL = load_gimbal(None)
PB = playback_for(CFG, ControllerOptions())


def _pan(seconds: float = 3.0, jitter_deg: float = 0.0, seed: int = 0) -> Trajectory:
    t = np.arange(int(seconds * 100) + 1) / 100.0
    yaw = np.radians(40.0) * (1 - np.cos(np.pi * t / seconds)) / 2           # at rest at both ends
    q = so3.euler_to_quat(np.column_stack([yaw, np.radians(20.0) + 0 * t, 0 * t]), "ZYX")
    if jitter_deg:
        g = np.random.default_rng(seed)
        q = so3.quat_multiply(q, quat_exp(g.normal(scale=math.radians(jitter_deg), size=(len(t), 3))))
    return Trajectory(t, q, "pan")


def test_a_path_within_the_limits_is_followed_as_it_is():
    f = follow(GIMBAL, _pan(), PB)
    assert math.degrees(f.max_deviation) < 0.1 and f.catch_up < 0.05
    assert f.trajectory.duration == pytest.approx(3.0, abs=0.06)


def test_jitter_too_fast_for_the_limits_is_followed_on_the_clock_within_them():
    traj = _pan(jitter_deg=0.05)
    with pytest.raises(InfeasibleError):
        plan_play(GIMBAL, traj, PB)                          # exact interpolation: over the limits
    plan = plan_play(GIMBAL, traj, PB, follow=True)
    assert plan.report.ok                                    # the goals it writes, lead included
    assert plan.source.duration == pytest.approx(3.0, abs=0.1)   # the clock kept (no retiming)
    assert "followed on the source's clock" in plan.note and "deviation RMS" in plan.note
    rms = float(plan.note.split("deviation RMS ")[1].split(" deg")[0])
    assert 0.0 < rms < 0.3
    with pytest.raises(InputError, match="--follow and --retime: choose one"):
        plan_play(GIMBAL, traj, PB, follow=True, retime=True)


def test_cli_follow_plays_and_records_the_deviation(tmp_path, capsys):
    from gimbalctl.trajectory import write_trajectory
    from gimbalctl.telemetry import read_recording

    p = tmp_path / "j.csv"
    write_trajectory(_pan(jitter_deg=0.05, seed=2), p)
    rec = tmp_path / "run.csv"
    assert main(["play", str(p), "--follow", "--record", str(rec)]) == 0
    assert "followed on the source's clock" in capsys.readouterr().out
    r = read_recording(rec)
    assert "followed on the source's clock" in r.meta["timing"]
    m = np.isfinite(r["traj_t_s"])
    assert r["traj_t_s"][m][-1] == pytest.approx(3.0, abs=0.1)
