"""Every goal the controller writes stays within the joint limits — position, velocity and
acceleration, the lead included — and the feasibility check judges exactly those goals (issue 19,
items 1 and 5). Finite differences are taken at the control rate, as the servos receive them."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.bus import open_bus
from gimbalctl.cli import main
from gimbalctl.config import load_config
from gimbalctl.controller import Controller, ControllerOptions, playback_for
from gimbalctl.errors import LimitError
from gimbalctl.kinematics import load_gimbal
from gimbalctl.playback import Limits, runup
from gimbalctl.sources import (MoveSource, SplineSource, judge_playback, playback_goals,
                               retimed_source)
from gimbalctl.telemetry import read_recording
from gimbalctl.trajectory import read_trajectory

from conftest import CONFIGS, TRAJECTORIES

CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")
RATE = CFG.bus.rate_hz
VMAX = np.array([j.max_velocity for j in CFG.joints])
AMAX = np.array([j.max_acceleration for j in CFG.joints])
LO = np.array([j.min for j in CFG.joints])
HI = np.array([j.max for j in CFG.joints])
# the recording holds goals to 1e-5 deg: what that rounding can add to a difference quotient
V_TOL = math.radians(2e-5) * RATE
A_TOL = math.radians(4e-5) * RATE ** 2

TINY = "t,qw,qx,qy,qz\n0,1,0,0,0\n4e-12,0,0,0,1\n"          # yaw 0 → 180° in 4 ps
FASTYAW = "# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n1.5,200,0,0\n"   # 200 deg/s at 0.75 s
NEAR_MISS = "# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,1\n1,0,130,1\n"  # past the lock by 1°


def peaks(q: np.ndarray, rate: float = RATE) -> tuple[np.ndarray, np.ndarray]:
    """Per joint: peak |velocity| and |acceleration| of the goal sequence q (N, 3) rad at ``rate``."""
    v = np.diff(q, axis=0) * rate
    a = np.diff(v, axis=0) * rate
    return np.abs(v).max(axis=0), np.abs(a).max(axis=0)


def recorded_goals(path: Path) -> np.ndarray:
    r = read_recording(path)
    assert np.allclose(np.diff(r["t_s"]), 1.0 / RATE, atol=1e-6)     # one row per control cycle
    return np.radians(np.column_stack([r[f"cmd_{n}_deg"] for n in CFG.joint_names]))


def assert_within_limits(q: np.ndarray, where: str = "") -> None:
    v, a = peaks(q)
    assert (q >= LO - 1e-9).all() and (q <= HI + 1e-9).all(), where
    assert (v <= VMAX * (1 + 1e-6) + V_TOL).all(), f"{where}: velocity {np.degrees(v)} deg/s"
    assert (a <= AMAX * (1 + 1e-6) + A_TOL).all(), f"{where}: acceleration {np.degrees(a)} deg/s²"


# --------------------------------------------------------------------------- item 1: sub-sample durations

def test_sub_sample_duration_is_refused_by_check_and_play(tmp_path, capsys):
    """A 4 ps keyframe step was "playable as is" and played as one 180° step; now both refuse it."""
    f = tmp_path / "tiny.csv"
    f.write_text(TINY)
    assert main(["check", str(f)]) == 3          # not playable (exit 3; 2 is bad input)
    out = capsys.readouterr().out
    assert "NOT playable" in out and "yaw velocity" in out
    assert "keyframes 1 and 2" in out and "less than one control cycle" in out      # the cause, named
    rec = tmp_path / "r.csv"
    assert main(["play", str(f), "--record", str(rec)]) == 2
    assert "not playable" in capsys.readouterr().err and not rec.exists()
    # retimed, it becomes a move within every limit, its end reached and held
    assert main(["play", str(f), "--retime", "--record", str(rec), "--no-progress"]) == 0
    q = recorded_goals(rec)
    assert_within_limits(q, "tiny --retime")
    assert q[-1, 0] == pytest.approx(math.pi, abs=1e-6) or q[-1, 0] == pytest.approx(-math.pi, abs=1e-6)


@pytest.mark.parametrize("duration", [1e-12, 1e-9, 1e-4, 0.004])
def test_every_sub_cycle_duration_has_its_end_sample_judged(duration):
    """The end sample is always written, so a move shorter than a cycle is judged as the step it is."""
    cfg, g = load_gimbal(None)
    traj = _traj_text(f"t,qw,qx,qy,qz\n0,1,0,0,0\n{duration!r},0.9238795,0,0,0.3826834\n")   # 45° of yaw
    rep = judge_playback(g, SplineSource(traj.spline("rest"), traj.start, traj.duration),
                         playback_for(cfg))
    assert not rep.ok and any(v.joint == "yaw" and v.kind == "velocity" for v in rep.violations)


def _traj_text(text: str):
    p = Path("t.csv")
    p.write_text(text)
    return read_trajectory(p)


# --------------------------------------------------------------------------- item 5a: --start-at joins at speed

def test_start_at_a_fast_segment_joins_it_at_its_velocity(tmp_path, capsys):
    """The start used to end at rest, then the goal jumped by lead × velocity (253× the acceleration
    limit). Now a run-up arrives at the trajectory's velocity, and check judges the same start."""
    f = tmp_path / "fastyaw.csv"
    f.write_text(FASTYAW)
    assert main(["play", str(f), "--start-at", "0.75", "--check-only"]) == 0
    rec = tmp_path / "r.csv"
    assert main(["play", str(f), "--start-at", "0.75", "--record", str(rec), "--no-progress"]) == 0
    q = recorded_goals(rec)
    assert_within_limits(q, "fastyaw --start-at 0.75")
    r = read_recording(rec)
    k = int(np.flatnonzero(np.isfinite(r["traj_t_s"]))[0])          # the first trajectory cycle
    v_before = (q[k, 0] - q[k - 1, 0]) * RATE
    assert math.degrees(abs(v_before)) == pytest.approx(200.0, rel=0.03)   # already moving at 200 deg/s


def test_check_judges_the_start_it_will_make(tmp_path, capsys):
    """A start whose run-up would need more than the joint's first step allows is refused by the
    check of `play --start-at`, naming the start (check used to ignore --start-at)."""
    f = tmp_path / "fastyaw.csv"
    f.write_text(FASTYAW)
    # at 1.3× the segment runs at 260 deg/s, over the 240 limit: refused, and the message says where
    assert main(["play", str(f), "--start-at", "0.75", "--rate-scale", "1.3", "--check-only"]) == 3
    out = capsys.readouterr().out
    assert "the start at 0.75 s" in out and "yaw" in out


def test_run_up_that_leaves_the_joint_range_is_refused_before_moving(cfg_gimbal):
    """A source that starts at pitch's limit moving away from it cannot be joined at speed: the
    controller refuses before any motion; the check names the joint and the limit."""
    cfg, g = cfg_gimbal

    class AwayFromLimit:
        duration = 1.0

        def target(self, t):
            return so3.scalar.euler_to_quat((0.0, math.radians(-45.0 + 200.0 * min(max(t, 0), 0.8)), 0.0), "ZYX")

        def orientations(self, t):
            return np.array([self.target(x) for x in np.asarray(t)])

    rep = judge_playback(g, AwayFromLimit(), playback_for(cfg))
    assert not rep.ok and any("pitch" in p and "limits" in p for p in rep.extra["problems"])
    sent = []
    with open_bus("sim://", cfg) as bus:
        orig = bus.write_goals
        bus.write_goals = lambda q: (sent.append(tuple(q)), orig(q))
        with pytest.raises(LimitError, match="pitch"):
            Controller(bus, g).run(AwayFromLimit())
        assert not bus.torque_enabled
    assert all(np.allclose(q, sent[0]) for q in sent)           # held the present pose: nothing moved


def test_run_up_steps_stay_within_the_limits():
    lim = Limits.of(CFG)
    dt = 1.0 / RATE
    g0, w = (0.3, 0.2, -0.1), (4.0, -2.0, 1.0)                  # rad, rad/s (4 rad/s: under 240 deg/s)
    g1 = tuple(a + b * dt for a, b in zip(g0, w))
    path, problem = runup(g0, g1, dt, lim, 0.5)
    assert problem is None and len(path) > 10
    q = np.array([path[0], *path, g0, g1])
    v, a = peaks(q)
    assert (v <= VMAX + 1e-9).all() and (a <= 0.5 * AMAX * (1 + 1e-9)).all()
    np.testing.assert_allclose((q[-1] - q[-2]) / dt, w)         # arrives at the trajectory's velocity


@pytest.fixture(scope="module")
def cfg_gimbal():
    return load_gimbal(None)


def test_a_source_moving_at_its_start_is_joined_without_a_jump(cfg_gimbal):
    """A 30°, 1 Hz sine starts at 188 deg/s: the goals used to jump there from rest. (It also ends at
    that speed: no settle, the controller brakes.)"""
    cfg, g = cfg_gimbal

    class Sine:
        duration = 2.0

        def target(self, t):
            return so3.scalar.euler_to_quat((math.radians(30) * math.sin(2 * math.pi * t), 0.0, 0.0), "ZYX")

    sent = []
    with open_bus("sim://", cfg) as bus:
        orig = bus.write_goals
        bus.write_goals = lambda q: (sent.append(tuple(q)), orig(q))
        res = Controller(bus, g, ControllerOptions(settle_s=0)).run(Sine())
    assert res.ok and res.max_error_deg < 1.5
    assert_within_limits(np.array(sent[1:]), "sine")


# --------------------------------------------------------------------------- item 5b: the lead inside the limits

def test_retimed_playback_with_lead_stays_within_the_limits(tmp_path, capsys):
    """--retime used to bound the path but not the lead: 102 % of the velocity and acceleration limits."""
    f = tmp_path / "miss.csv"
    f.write_text(NEAR_MISS)
    for lead in ("auto", "0.1"):
        rec = tmp_path / f"r{lead}.csv"
        assert main(["play", str(f), "--retime", "--lead", lead, "--record", str(rec), "--no-progress"]) == 0
        assert_within_limits(recorded_goals(rec), f"retimed, lead {lead}")


@pytest.mark.parametrize("args", [["--euler", "ZYX:5,0,0", "--degrees", "--max-speed", "1000"],
                                  ["--euler", "ZYX:1,1,0", "--degrees", "--duration", "0.05"],
                                  ["--euler", "ZYX:0,10,0", "--degrees", "--max-speed", "1000"],
                                  ["--euler", "ZYX:2,0,0", "--degrees"]])
def test_short_point_moves_with_lead_stay_within_the_limits(args, tmp_path, capsys):
    """Short point moves used to command up to 7.5× the acceleration limit with the lead."""
    rec = tmp_path / "r.csv"
    assert main(["point", *args, "--record", str(rec), "--no-progress"]) == 0
    assert_within_limits(recorded_goals(rec), " ".join(args))


def test_lock_pass_at_4x_is_refused_with_lead_and_retimed_within_the_limits(tmp_path, capsys):
    """At 4× the lead takes the goals to 127 % of the acceleration limit: no longer "playable as is"."""
    f = str(TRAJECTORIES / "lock-pass.csv")
    assert main(["play", f, "--rate-scale", "4", "--check-only"]) == 3
    assert main(["play", f, "--rate-scale", "4", "--lead", "off", "--check-only"]) == 0
    rec = tmp_path / "r.csv"
    assert main(["play", f, "--rate-scale", "4", "--retime", "--record", str(rec), "--no-progress"]) == 0
    assert_within_limits(recorded_goals(rec), "lock-pass 4× retimed")


# --------------------------------------------------------------------------- check == play

def _played(cfg, g, source, options, start_at=0.0, clock=None):
    """Every goal the controller writes for ``source``, start to stop: (traj_t or None, goal)."""
    log = []
    with open_bus("sim://", cfg) as bus:
        ctl = Controller(bus, g, options)
        orig = ctl._cycle
        ctl._cycle = lambda traj_t, q, *a, **k: (log.append((traj_t, tuple(q))), orig(traj_t, q, *a, **k))[1]
        if clock is not None:
            ctl.clock = clock(ctl.clock)
        res = ctl.run(source, start_at=start_at)
    assert res.ok, res.fault
    return log, res


def _assert_written_as_judged(log, plan):
    """The run-up, the trajectory goals, the end sample and the settle of ``plan`` are the writes."""
    traj_rows = [i for i, (t, _) in enumerate(log) if t is not None]
    i0, i1 = traj_rows[0], traj_rows[-1]
    assert traj_rows == list(range(i0, i1 + 1))
    q = np.array([x for _, x in log])
    np.testing.assert_allclose(q[i0:i1 + 1], plan.goals[plan.first:plan.last + 1], rtol=0, atol=1e-9)
    n_run = plan.first - 1                           # x0 … x_{J-1}: the smooth move ends at x0
    np.testing.assert_allclose(q[i0 - n_run:i0], plan.goals[1:plan.first], rtol=0, atol=1e-9)
    np.testing.assert_allclose(q[i1 + 1:], np.repeat(plan.goals[-1:], len(q) - i1 - 1, axis=0), atol=1e-9)
    assert_within_limits(q, "written")
    return [t for t, _ in log if t is not None]


@pytest.mark.parametrize("lead,start_at,scale", [("auto", 0.0, 1.0), ("off", 0.0, 1.0), ("auto", 2.37, 1.0),
                                                 ("auto", 1.0, 2.5), ("0.2", 3.3, 0.7), ("off", 4.1, 1.9)])
def test_the_controller_writes_exactly_the_judged_goals(cfg_gimbal, lead, start_at, scale):
    """What check_playback judges is what the controller writes: the run-up, every trajectory goal,
    the end sample and the settle, to rounding."""
    cfg, g = cfg_gimbal
    traj = read_trajectory(TRAJECTORIES / "lock-pass.csv")
    src = SplineSource(traj.spline("rest"), traj.start, traj.duration)
    opt = ControllerOptions(lead=lead, rate_scale=scale)
    plan = playback_goals(g, src, playback_for(cfg, opt, start_at))
    assert judge_playback(g, src, playback_for(cfg, opt, start_at)).ok
    log, _ = _played(cfg, g, src, opt, start_at)
    taus = _assert_written_as_judged(log, plan)
    assert taus[0] == start_at and taus[-1] == traj.duration


def test_retimed_and_point_sources_write_the_judged_goals(cfg_gimbal):
    cfg, g = cfg_gimbal
    traj = read_trajectory(TRAJECTORIES / "lock-pass.csv")
    opt = ControllerOptions(rate_scale=4.0)
    src, r = retimed_source(g, traj.spline("rest"), traj.start, traj.duration, RATE, scale=4.0,
                            playback=playback_for(cfg, opt, 1.0))
    start = float(np.interp(1.0 / 4.0, r.tau, r.times))
    opt1 = dataclasses.replace(opt, rate_scale=1.0)
    assert judge_playback(g, src, playback_for(cfg, opt1, start)).ok
    log, _ = _played(cfg, g, src, opt1, start)
    _assert_written_as_judged(log, playback_goals(g, src, playback_for(cfg, opt1, start)))

    from gimbalctl.interpolate import point_to_point
    mv = MoveSource(point_to_point((1, 0, 0, 0), so3.scalar.euler_to_quat((0.3, 0.2, 0.0), "ZYX"),
                                   duration=0.8), (0.0, 0.0, 0.0))
    log, _ = _played(cfg, g, mv, opt1)
    _assert_written_as_judged(log, playback_goals(g, mv, playback_for(cfg, opt1)))


def test_an_overrun_skips_judged_goals_and_never_invents_one(cfg_gimbal):
    """On a wall clock a late cycle plays the grid sample of its time: every trajectory goal written
    is one of the judged ones, the end sample included (here two sleeps overshoot by 3 cycles)."""
    cfg, g = cfg_gimbal
    traj = read_trajectory(TRAJECTORIES / "lock-pass.csv")
    src = SplineSource(traj.spline("rest"), traj.start, traj.duration)
    opt = ControllerOptions(lead="off")
    pb = playback_for(cfg, opt)
    plan = playback_goals(g, src, pb)

    from gimbalctl.bus import Clock

    class Stalling(Clock):
        """The sim clock, but two of its sleeps overshoot by 3 cycles (an overrun)."""

        realtime = False

        def __init__(self, inner):
            self.inner, self.n = inner, 0

        def now(self):
            return self.inner.now()

        def sleep_until(self, t):
            self.n += 1
            self.inner.sleep_until(t + (3.0 / RATE if self.n in (700, 900) else 0.0))

    log, res = _played(cfg, g, src, opt, clock=Stalling)
    assert res.overruns >= 2
    written = [(t, q) for t, q in log if t is not None]
    assert len(written) <= plan.last - plan.first + 1 - 3            # grid samples were skipped
    k = np.array([round((t - pb.start_at) / pb.step) if t < traj.duration else plan.last - plan.first
                  for t, _ in written])
    assert (np.diff(k) >= 1).all() and k[-1] == plan.last - plan.first       # the end sample is written
    np.testing.assert_allclose(np.array([q for _, q in written]), plan.goals[plan.first + k], atol=1e-9)


def test_loop_passes_are_joined_within_the_limits(cfg_gimbal):
    """--loop: each pass ends with the settle, then the smooth move back and the run-up; a start in a
    fast segment (here 1.0 s into lock-pass, with lead) is joined at speed every time."""
    cfg, g = cfg_gimbal
    traj = read_trajectory(TRAJECTORIES / "lock-pass.csv")
    src = SplineSource(traj.spline("rest"), traj.start, traj.duration)
    seen = []

    class ThirdPass:
        duration = src.duration

        def target(self, t):
            if t >= 2.0 and (not seen or seen[-1] < 2.0):
                if len([x for x in seen if x == -1]) == 2:
                    raise KeyboardInterrupt
                seen.append(-1)
            seen.append(t)
            return src.target(t)

    sent = []
    with open_bus("sim://", cfg) as bus:
        orig = bus.write_goals
        bus.write_goals = lambda q: (sent.append(tuple(q)), orig(q))
        res = Controller(bus, g).run(ThirdPass(), start_at=1.0, loop=True)
    assert res.stopped_by == "interrupt"
    assert_within_limits(np.array(sent[1:]), "loop")
    assert len(sent) > 2 * 7.5 * RATE                   # two whole passes and part of a third
