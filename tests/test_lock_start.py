"""A path that starts exactly at gimbal lock takes its free split from where it goes next.

At the lock only S = θ0 + σθ2 is fixed by the orientation; F = θ0 − σθ2 is free. Along a path the
decomposition holds F from the previous sample, but the first sample has none: it used to get q0's
(the rest state's) F, and the first sample leaving the lock then jumped to the F the path needs — a
camera starting straight down on the yaw-pitch-roll gimbal and tilting up with roll made yaw and roll
swing 30° in one cycle (102000 deg/s), so `check` refused it and `play` could not play it. Now the
split at the start is the departure's (the continuous solution's limit), or q0's when q0 already has
it; the controller's smooth move onto the path makes the reconfiguration at rest.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.cli import main
from gimbalctl.config import load_config
from gimbalctl.controller import playback_for
from gimbalctl.kinematics import Gimbal, load_gimbal
from gimbalctl.playback import Goals, Limits, Playback
from gimbalctl.sources import judge_playback, playback_goals, point_source, solve_samples

from conftest import CONFIGS
from test_goal_limits import assert_within_limits, recorded_goals

D = math.pi / 180.0
RATE = 200.0
INTRINSIC = [s for s in so3.SEQUENCES if s.isupper()]
CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")
VMAX_DEG = [j.max_velocity / D for j in CFG.joints]

#: straight down (pitch 90°, the lock of the default gimbal), then tilting up 30° while rolling 60°
NADIR_ROLL = "# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,90,0\n1.5,0,60,60\n"


def lock_values(seq: str) -> tuple[float, float]:
    return (0.0, math.pi) if seq[0] == seq[2] else (math.pi / 2, -math.pi / 2)


# --------------------------------------------------------------------------- through the command line

def test_check_and_play_a_path_that_leaves_nadir(tmp_path, capsys):
    """The reported case: check judged a 102000 deg/s yaw step at the start (exit 3); now it is
    playable as it is, and play writes goals within every limit, moving no joint faster at the start
    than the path needs."""
    f = tmp_path / "nadir-roll.csv"
    f.write_text(NADIR_ROLL)
    assert main(["check", str(f), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"]
    for j, vmax in zip(rep["joints"], VMAX_DEG):
        assert j["peak_velocity_deg_s"] <= 0.5 * vmax, j       # the path is slow: ~60°/1.5 s
    rec = tmp_path / "r.csv"
    assert main(["play", str(f), "--record", str(rec), "--no-progress"]) == 0
    q = recorded_goals(rec)
    assert_within_limits(q, "nadir-roll")
    step = np.abs(np.diff(q, axis=0)).max(axis=0) * RATE / D
    assert (step < 0.5 * np.array(VMAX_DEG)).all(), step
    # the split is the departure's: yaw and roll start at 30° each (F = yaw + roll = 60°, S = 0)
    from gimbalctl.telemetry import read_recording
    r = read_recording(rec)
    k = int(np.flatnonzero(np.isfinite(r["traj_t_s"]))[0])
    assert q[k] / D == pytest.approx([30.0, 90.0, 30.0], abs=0.05)


def test_play_relative_to_park_starts_on_the_lock_without_a_swing(tmp_path, capsys):
    """`play --relative first --relative-to park`: park is the lock (joints 0, 90°, 0), so the
    recording's first pose lands there; the same departure as above plays within the limits."""
    end = so3.scalar.quat_multiply(so3.scalar.euler_to_quat((0.0, -90 * D, 0.0), "ZYX"),
                                   so3.scalar.euler_to_quat((0.0, 60 * D, 60 * D), "ZYX"))
    f = tmp_path / "rec.csv"
    f.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n1.5," + ",".join(f"{x:.15f}" for x in end) + "\n")
    args = [str(f), "--relative", "first", "--relative-to", "park"]
    assert main(["check", *args]) == 0
    rec = tmp_path / "r.csv"
    assert main(["play", *args, "--record", str(rec), "--no-progress"]) == 0
    q = recorded_goals(rec)
    assert_within_limits(q, "relative to park")
    assert np.abs(np.diff(q, axis=0)).max() * RATE < 0.5 * CFG.joints[0].max_velocity


def test_retime_of_a_fast_departure_from_nadir(tmp_path, capsys):
    """The same departure in 0.25 s is too fast: --retime slows it down (it used to give up — the
    start's jump cannot be slowed — stretching 0.25 s to 1296 s)."""
    f = tmp_path / "fast.csv"
    f.write_text(NADIR_ROLL.replace("\n1.5,", "\n0.25,"))
    assert main(["check", str(f)]) == 3
    rec = tmp_path / "r.csv"
    assert main(["play", str(f), "--retime", "--record", str(rec), "--no-progress"]) == 0
    assert "retimed from 0.250 s" in capsys.readouterr().out
    assert_within_limits(recorded_goals(rec), "fast nadir-roll, retimed")


def test_point_move_off_the_lock_takes_the_geodesic(cfg_gimbal):
    """A point move from the park pose (at the lock) towards a pose whose split differs: its first
    sample used to keep the parked split and jump, so the geodesic was refused (moved in joint
    space). Now the geodesic is playable; its first goal has the departure's split."""
    cfg, g = cfg_gimbal
    park = (0.0, 90 * D, 0.0)
    target = so3.scalar.euler_to_quat((40 * D, 70 * D, 40 * D), "ZYX")
    src, note = point_source(g, park, target, cfg.bus.rate_hz)
    assert src is not None and note == ""
    plan = playback_goals(g, src, playback_for(cfg))
    G0 = plan.joints[0]                                        # the path's first sample, solved
    assert G0[1] == pytest.approx(90 * D, abs=1e-9)          # on the lock, with another split than park's
    assert abs(G0[0] + G0[2]) > 10 * D
    assert_within_limits(plan.goals[plan.first:], "point from park")


@pytest.fixture(scope="module")
def cfg_gimbal():
    return load_gimbal(None)


# --------------------------------------------------------------------------- every sequence

def played(g: Gimbal, t: np.ndarray, Q: np.ndarray, q0=None) -> np.ndarray:
    """The path solve of check and play (sample times ``t``): from the start state of ``q0``."""
    return solve_samples(g, t, Q, "path", q0)


def _leaving(g: Gimbal, seq: str, seed: int, side: int, speed: float = 1.0, n: int = 100):
    """A path in joint space that starts on the lock and leaves it at once (θ linear in t: its
    continuous solution is θ itself); quaternions (n, 4), θ (n, 3), t (n,)."""
    rng = np.random.default_rng(seed)
    lock = lock_values(seq)[side]
    th0 = np.array([rng.uniform(-2.5, 2.5), lock, rng.uniform(-2.5, 2.5)])
    v = rng.uniform(-1, 1, 3) * speed
    v[1] = speed * rng.choice([-1, 1]) * rng.uniform(0.3, 1.0)
    t = np.arange(n) / RATE
    th = th0 + t[:, None] * v
    return g.fk_quat(th), th, t


@pytest.mark.parametrize("seq", INTRINSIC)
@pytest.mark.parametrize("side", [0, 1])
def test_a_start_on_the_lock_takes_the_departure_split(seq, side):
    """For every axis order, on both sides of the lock: the decomposition from the rest state of a
    path leaving the lock is the path's own continuous solution — no step at the start larger than
    the path's, and (θ linear in time) no acceleration either."""
    g = Gimbal.from_sequence(seq)
    for seed in range(4):
        Q, th, t = _leaving(g, seq, 100 * seed + side, side)
        J = played(g, t, Q)
        assert so3.quat_distance(g.fk_quat(J), Q).max() < 1e-12
        step = np.abs(np.diff(J, axis=0)).max()
        nominal = np.abs(np.diff(th, axis=0)).max()
        assert step <= nominal * (1 + 1e-6), (seed, step, nominal)
        acc = np.abs(np.diff(J, 2, axis=0)).max()
        assert acc < 1e-9, (seed, acc)
        # the same from q0 anywhere (here a pose off the lock): the split comes from the departure
        J1 = played(g, t, Q, (0.3, 0.2, -0.4))
        assert np.abs(np.diff(J1, axis=0)).max() <= nominal * (1 + 1e-6)


@pytest.mark.parametrize("seq", INTRINSIC)
def test_a_consistent_start_pose_is_kept_and_an_inconsistent_one_is_not(seq):
    """q0 on the lock with the departure's split (the measured pose the path starts from): the path
    starts exactly there. q0 on the lock with another split: the path still starts with the
    departure's (the controller's move onto the path swings the null space at rest)."""
    g = Gimbal.from_sequence(seq)
    Q, th, t = _leaving(g, seq, 7, 0)
    J = played(g, t, Q, tuple(th[0]))
    assert np.abs(J[0] - th[0]).max() < 1e-12
    # another pose of the same orientation: S = θ0 + σθ2 kept, F changed by 1.4 rad
    wrong = next(w for w in (th[0] + [0.7, 0.0, 0.7], th[0] + [0.7, 0.0, -0.7])
                 if so3.quat_distance(g.fk_quat(w)[None], Q[:1])[0] < 1e-12)
    J2 = played(g, t, Q, tuple(wrong))
    assert np.abs(np.diff(J2, axis=0)).max() <= np.abs(np.diff(th, axis=0)).max() * (1 + 1e-6)
    assert np.abs(J2[0] - th[0]).max() < 1e-9


@pytest.mark.parametrize("seq", INTRINSIC)
def test_a_path_that_stays_on_the_lock_keeps_the_split_of_q0(seq):
    """Turning about the lock axis only (no departure): nothing says which split, q0's is kept —
    the result is the sample-by-sample solution from q0, as before."""
    g = Gimbal.from_sequence(seq)
    lock = lock_values(seq)[0]
    t = np.arange(60) / RATE
    th = np.stack([0.4 + 2.0 * t, np.full_like(t, lock), np.full_like(t, -0.3)], 1)
    Q = g.fk_quat(th)
    q0 = (1.0, lock + 0.2, 0.5)
    J = played(g, t, Q, q0)
    prev, seqout = q0, []
    for q in Q:
        prev = g.solve_quat(tuple(q.tolist()), prev)
        seqout.append(prev)
    np.testing.assert_array_equal(J, np.array(seqout))


@pytest.mark.parametrize("seq", INTRINSIC)
def test_limits_hold_at_a_lock_start(seq):
    """With the outer joints limited to ±60°, a departure needing both at ±51.6° (F = 103°, beyond
    what either joint alone could take) starts with exactly that split: inside the limits, exact, and
    no step larger than the path's."""
    lim = [(-60, 60), (-400, 400), (-60, 60)]
    g = Gimbal.from_sequence(seq, limits_deg=lim)
    lock = lock_values(seq)[0]
    t = np.arange(100) / RATE
    th = np.stack([np.full_like(t, 0.9), lock - 0.5 * t, np.full_like(t, 0.9)], 1)
    for sgn in (1.0, -1.0):
        th[:, 2] = sgn * 0.9
        Q = g.fk_quat(th)
        J = played(g, t, Q)
        assert (J >= np.radians([a for a, _ in lim]) - 1e-12).all()
        assert (J <= np.radians([b for _, b in lim]) + 1e-12).all()
        assert so3.quat_distance(g.fk_quat(J), Q).max() < 1e-12
        assert np.abs(np.diff(J, axis=0)).max() <= 0.5 * 1.001 / RATE + 1e-12


# --------------------------------------------------------------------------- check == play

class _Path:
    """A source from joint-space samples (θ linear in t), with a scalar and a vectorised target."""

    def __init__(self, g: Gimbal, th0: np.ndarray, v: np.ndarray, duration: float):
        self.g, self.th0, self.v, self.duration = g, th0, v, duration

    def target(self, t: float):
        t = min(max(t, 0.0), self.duration)
        return self.g.fk_quat_scalar(tuple((self.th0 + t * self.v).tolist()))

    def orientations(self, t: np.ndarray) -> np.ndarray:
        t = np.clip(t, 0.0, self.duration)
        return self.g.fk_quat(self.th0 + t[:, None] * self.v)


@pytest.mark.parametrize("seq", INTRINSIC)
@pytest.mark.parametrize("lead,start_at", [(0.0, 0.0), (0.05, 0.0), (0.05, 0.3)])
def test_the_loop_and_the_check_start_alike(seq, lead, start_at):
    """Goals (what the controller writes cycle by cycle) and playback_goals (what check judges) take
    the same split at a lock start: equal goals, for every axis order, with and without lead, also
    for a start in mid-path exactly at the lock (--start-at)."""
    g = Gimbal.from_sequence(seq)
    lock = lock_values(seq)[1]
    v = np.array([0.4, -0.5, -0.6])
    th0 = np.array([1.1, lock, -0.8]) - start_at * v           # at the lock at source time start_at
    src = _Path(g, th0, v, 1.0)
    pb = Playback(rate=RATE, lead=lead, start_at=start_at)
    lim = Limits.of(g)
    plan = playback_goals(g, src, pb)
    goals = Goals(src, pb, g.solve_quat, lim, g.start_state)
    K = plan.last - plan.first
    loop = np.array([goals.at(k)[1] for k in range(K + 1)])
    np.testing.assert_allclose(loop, plan.goals[plan.first:plan.last + 1], rtol=0, atol=1e-9)
    assert np.abs(np.diff(loop[:20], axis=0)).max() <= np.abs(v).max() / RATE * (1 + 1e-6) + 1e-8   # the start
    assert judge_playback(g, src, pb).ok
