"""Stabilised pointing (gimbalctl/stabilise.py): the limiter, the prediction, stale sources, e2e on sim://."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gimbalctl import stabilise as S
from gimbalctl.base_attitude import BaseSample, BaseSource, PushedBase
from gimbalctl.bus import open_bus
from gimbalctl.cli import main
from gimbalctl.controller import Controller, ControllerOptions, quat_angle_scalar
from gimbalctl.kinematics import load_gimbal
from gimbalctl.so3 import scalar
from gimbalctl.telemetry import Recorder, EARTH_COLUMNS, read_recording

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "yaw-pitch-roll.toml"
MULTIROTOR = ROOT / "trajectories" / "base-multirotor.csv"
DT = 0.005


@pytest.fixture(scope="module")
def cfg_g():
    return load_gimbal(CONFIG)


# --------------------------------------------------------------------------- the limiter

def test_limiter_follows_a_reachable_goal_exactly(cfg_g):
    cfg, _ = cfg_g
    lim = S.TrackingLimiter(cfg, (0.0, 0.0, 0.0), (0.6, 0.6, 0.5))     # joining the goal at its velocity
    for k in range(1, 400):
        t = k * DT
        goal = (0.3 * math.sin(2 * t), 0.2 * math.sin(3 * t), 0.1 * math.sin(5 * t))
        vg = (0.6 * math.cos(2 * t), 0.6 * math.cos(3 * t), 0.5 * math.cos(5 * t))
        assert lim.step(goal, vg, DT) is False
        assert lim.q == pytest.approx(list(goal), abs=1e-12)


def test_limiter_saturates_without_jump_overshoot_or_windup(cfg_g):
    cfg, _ = cfg_g
    vmax, amax = cfg.joints[0].max_velocity, cfg.joints[0].max_acceleration
    lim = S.TrackingLimiter(cfg, (0.0, 0.0, 0.0))
    qs, vs, sats = [], [], []
    # the goal runs away at twice the speed limit, then stops at 2 rad (the command is far behind)
    for k in range(1, 400):
        t = k * DT
        g = min(2 * vmax * t, 2.0)
        sats.append(lim.step((g, 0.0, 0.0), (2 * vmax if g < 2.0 else 0.0, 0.0, 0.0), DT))
        qs.append(lim.q[0])
        vs.append(lim.v[0])
    v = np.array(vs)
    assert np.abs(v).max() <= vmax * (1 + 1e-9)
    assert np.abs(np.diff(v)).max() <= amax * DT * (1 + 1e-9)
    assert any(sats[:150]) and not any(sats[-50:])
    assert lim.limit == "" and S.TrackingLimiter(cfg, (0.0, 0.0, 0.0)).limit == ""
    # the command caught up within the limits and stopped on the goal: no windup, no overshoot
    assert max(qs) <= 2.0 + 1e-9 and qs[-1] == pytest.approx(2.0, abs=1e-9)


def test_limiter_never_leaves_the_joint_limits(cfg_g):
    cfg, _ = cfg_g
    hi = cfg.joints[1].max
    lim = S.TrackingLimiter(cfg, (0.0, hi - 0.2, 0.0))
    for _ in range(400):
        sat = lim.step((0.0, hi + 1.0, 0.0), (0.0, 3.0, 0.0), DT)
        assert lim.q[1] <= hi + 1e-12
    assert sat and lim.q[1] == pytest.approx(hi, abs=1e-6) and abs(lim.v[1]) < 1e-6
    assert lim.limit == "position"


def test_limiter_names_the_velocity_limit_and_ignores_jitter_of_the_goal_velocity(cfg_g):
    """A goal running away faster than the joint can: saturated, the velocity limit. A reachable goal
    whose differentiated velocity jitters by more than a cycle's acceleration (a base rate from
    differences, the lead): a limit is active but the command stays on the goal: no saturation."""
    cfg, _ = cfg_g
    vmax, amax = cfg.joints[0].max_velocity, cfg.joints[0].max_acceleration
    lim = S.TrackingLimiter(cfg, (0.0, 0.0, 0.0), (vmax, 0.0, 0.0))
    sats = [lim.step((1.5 * vmax * k * DT, 0.0, 0.0), (1.5 * vmax, 0.0, 0.0), DT) for k in range(1, 60)]
    assert sats[-1] and lim.limit == "velocity" and lim.deviation > S.SAT_TOLERANCE
    lim = S.TrackingLimiter(cfg, (0.0, 0.0, 0.0), (0.5, 0.0, 0.0))
    jitter = 1.5 * amax * DT
    clipped = 0
    for k in range(1, 400):
        t = k * DT
        goal = (0.1 * math.sin(5 * t), 0.0, 0.0)
        vg = (0.5 * math.cos(5 * t) + (jitter if k % 2 else -jitter), 0.0, 0.0)
        assert lim.step(goal, vg, DT) is False, k
        clipped += lim.deviation > 1e-9
        assert abs(lim.q[0] - goal[0]) <= S.SAT_TOLERANCE
    assert clipped > 100                    # the limits were active (what used to count as saturation)


def test_a_mild_multirotor_base_never_saturates(cfg_g):
    """The joints stay under a third of their speed limit, far from their ranges: not saturated."""
    cfg, g = cfg_g
    with open_bus(f"sim://?base={MULTIROTOR}", cfg) as bus:
        ctl = Controller(bus, g, ControllerOptions(stop="hold"))
        stats = S.StabiliseStats()
        S.run_stabilised(ctl, bus.base_source(), max_time=2.0, stats=stats)
    assert stats.locked > 350 and stats.saturated == 0 and stats.saturated_by == {}


# --------------------------------------------------------------------------- the prediction

class Fixed(BaseSource):
    def __init__(self, sample):
        self.sample = sample

    def latest(self):
        return self.sample


def test_prediction_by_the_measured_rate_over_age_and_latency():
    q0 = scalar.euler_to_quat((0.3, 0.1, -0.2), "ZYX")
    w = (0.4, -0.7, 1.1)
    p = S.BasePredictor(Fixed(BaseSample(1.0, q0, w)), S.StabiliseOptions(latency=0.01))
    assert p.update(1.02) == S.STATE_LOCKED
    h = 0.03                                            # 0.02 s old + 0.01 s latency
    want = scalar.quat_multiply(q0, scalar._rotvec_to_quat(w[0] * h, w[1] * h, w[2] * h))
    assert quat_angle_scalar(p.at(1.02), want) < 1e-12
    # capped: never predicts further than max_prediction
    capped = S.BasePredictor(Fixed(BaseSample(1.0, q0, w)), S.StabiliseOptions(max_prediction=0.05, timeout=5))
    capped.update(2.0)
    h = 0.05
    assert quat_angle_scalar(capped.at(2.0), scalar.quat_multiply(q0, scalar._rotvec_to_quat(
        w[0] * h, w[1] * h, w[2] * h))) < 1e-12
    # without feedforward the sample as it is
    naive = S.BasePredictor(Fixed(BaseSample(1.0, q0, w)), S.StabiliseOptions(feedforward=False))
    naive.update(1.02)
    assert naive.at(1.02) == q0


def test_rate_differentiated_when_the_source_has_none():
    src = PushedBase()
    w = (0.2, 0.5, -0.9)
    p = S.BasePredictor(src, S.StabiliseOptions())
    q0 = scalar.euler_to_quat((1.0, 0.2, 0.1), "ZYX")
    src.push(BaseSample(0.0, q0))
    p.update(0.0)
    q1 = scalar.quat_multiply(q0, scalar._rotvec_to_quat(w[0] * 0.01, w[1] * 0.01, w[2] * 0.01))
    src.push(BaseSample(0.01, q1))
    p.update(0.01)
    assert p.rate == pytest.approx(w, abs=1e-9)


def test_stale_after_the_timeout_and_waiting_before_the_first_sample():
    src = PushedBase()
    p = S.BasePredictor(src, S.StabiliseOptions(timeout=0.1))
    assert p.update(0.0) == S.STATE_WAITING
    src.push(BaseSample(0.0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert p.update(0.1) == S.STATE_LOCKED
    assert p.update(0.1001) == S.STATE_STALE


def test_heading_and_level_target():
    q = scalar.euler_to_quat((0.7, 0.3, -0.4), "ZYX")
    assert S.heading_of(q) == pytest.approx(0.7, abs=1e-12)
    assert S.heading_of(S.level_with_heading(-2.0)) == pytest.approx(-2.0)
    # looking straight down or up: the limit of the heading as the pitch goes there (no jump)
    for pitch in (89.99, 90.0, -89.99, -90.0):
        q = scalar.euler_to_quat((math.radians(40), math.radians(pitch), 0.0), "ZYX")
        assert math.degrees(S.heading_of(q)) == pytest.approx(40.0, abs=1e-6), pitch
    with pytest.raises(Exception, match="on_stale"):
        S.StabiliseOptions(on_stale="drift").check()


# --------------------------------------------------------------------------- stale source on sim://

class Gappy(BaseSource):
    """A level base that falls silent between ``gap[0]`` and ``gap[1]`` (bus-clock s)."""

    def __init__(self, clock, gap):
        self.clock, self.gap, self.last = clock, gap, None

    def latest(self):
        t = self.clock.now()
        if not (self.gap[0] <= t < self.gap[1]):
            self.last = BaseSample(t, scalar.euler_to_quat((0.0, 0.3 * math.sin(3 * t), 0.0), "ZYX"), None)
        return self.last


@pytest.mark.parametrize("on_stale", ["hold", "neutral"])
def test_stale_source_holds_says_so_once_and_marks_the_recording(cfg_g, tmp_path, on_stale):
    cfg, g = cfg_g
    rec_path = tmp_path / "r.csv"
    with open_bus("sim://", cfg) as bus:
        rec = Recorder(rec_path, cfg.joint_names, extra=EARTH_COLUMNS)
        ctl = Controller(bus, g, ControllerOptions(stop="hold"), rec)
        said: list[str] = []
        stats = S.StabiliseStats()
        src = Gappy(bus.clock, (0.4, 0.9))
        # the target: 20° of yaw from the level start, so the neutral pose (rest) differs from the hold
        res = S.run_stabilised(ctl, src, lambda t: scalar.euler_to_quat((0.35, 0.0, 0.0), "ZYX"),
                               options=S.StabiliseOptions(timeout=0.05, on_stale=on_stale), max_time=1.2,
                               say=said.append, stats=stats)
    assert res.stopped_by == "end"
    assert [s for s in said if "stale" in s] == [said[0]] and len(said) == 2 and "back after" in said[1]
    assert stats.stale_episodes == 1 and stats.stale > 0
    r = read_recording(rec_path)
    state, t = r["stab_state"], r["t_s"]
    stale = state == S.STATE_STALE
    assert stale.any() and t[stale].min() == pytest.approx(0.45, abs=0.011)
    assert (state[(t > 1.0) & np.isfinite(state)] != S.STATE_STALE).all()      # back: stabilising again
    cmd_all = np.column_stack([r[f"cmd_{n}_deg"] for n in cfg.joint_names])
    before = cmd_all[int(np.argmax(stale)) - 1]          # the last command of the stabilised part
    late = cmd_all[stale][-20:]                          # braked by then
    assert abs(before[0]) > 15                           # the yaw target: far from the rest pose
    if on_stale == "hold":
        assert np.ptp(late, axis=0).max() < 1e-6        # holding still…
        assert np.abs(late[0] - before).max() < 1.0     # …where it was (within its braking distance)
    else:
        assert np.abs(late).max() < 0.5                 # at the neutral (rest) pose
    # nothing integrated blindly: the held command never moved with the (unknown) base
    text = rec_path.read_text()
    assert "# base attitude stale" in text and "# base attitude back" in text


# --------------------------------------------------------------------------- e2e on a moving simulated base

def _earth_run(cfg_g, feedforward: bool = True, seconds: float = 3.0, latency: float = 0.005) -> np.ndarray:
    cfg, g = cfg_g
    with open_bus(f"sim://?base={MULTIROTOR}&imu_latency={latency}&imu_rate=200", cfg) as bus:
        ctl = Controller(bus, g, ControllerOptions(lead="auto" if feedforward else "off", stop="hold"))
        stats = S.StabiliseStats()
        opt = S.StabiliseOptions(feedforward=feedforward, integral=3.0 if feedforward else 0.0)
        res = S.run_stabilised(ctl, bus.base_source(), options=opt,
                               max_time=seconds, stats=stats)
        assert res.stopped_by == "end"
    return np.array(stats.earth_errors[int(1.0 / ctl.dt):])     # after the base's fade-in second


BOUND_RMS, BOUND_MAX = 0.6, 2.0      # loose: the benchmark's figures are 0.35° / 0.8° over 30 s


def test_e2e_earth_lock_on_a_moving_base(cfg_g):
    e = _earth_run(cfg_g)
    assert math.sqrt(np.mean(e ** 2)) < BOUND_RMS and e.max() < BOUND_MAX


def test_e2e_bound_fails_without_feedforward(cfg_g):
    e = _earth_run(cfg_g, feedforward=False)
    assert math.sqrt(np.mean(e ** 2)) > BOUND_RMS


def test_e2e_bound_fails_with_a_broken_prediction(cfg_g, monkeypatch):
    """The base predicted backwards (a sign error in the feedforward): the same bound catches it."""
    real = S.BasePredictor.at

    def backwards(self, t):
        s = self.sample
        return real(self, 2 * s.t - t) if s is not None else real(self, t)

    monkeypatch.setattr(S.BasePredictor, "at", backwards)
    e = _earth_run(cfg_g, latency=0.02)
    assert math.sqrt(np.mean(e ** 2)) > BOUND_RMS


# --------------------------------------------------------------------------- the command

def test_cli_stabilise_records_the_earth_columns_and_plots(tmp_path, capsys):
    base = tmp_path / "base.csv"
    base.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n0.5,10,5,-5\n1.0,20,-5,5\n1.5,30,0,0\n")
    rec, png = tmp_path / "r.csv", tmp_path / "r.png"
    rc = main(["stabilise", "--base", str(base), "--euler", "ZYX:0,-20,0", "--degrees", "--record", str(rec),
               "--plot", str(png), "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "earth-frame error (true, from the simulator)" in out and png.stat().st_size > 10000
    r = read_recording(rec)
    for c in EARTH_COLUMNS:
        assert c in r.columns
    locked = np.isin(r["stab_state"], (S.STATE_LOCKED, S.STATE_SATURATED))
    assert locked.sum() > 250 and r["t_s"][-1] >= 1.5
    # the earth target is the one given: pitch −20° (nose up in FLU: a negative pitch about y)
    tq = np.column_stack([r[f"target_earth_q{c}"] for c in "wxyz"])[locked][-1]
    assert np.degrees(scalar.quat_to_euler(tuple(tq), "ZYX"))[1] == pytest.approx(-20.0, abs=1e-6)
    assert np.nanmax(r["earth_err_deg"][locked][100:]) < 1.5


def test_cli_stabilise_bad_inputs_exit_2_before_moving(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n1,0,zz,0\n")
    rec = tmp_path / "r.csv"
    assert main(["stabilise", "--base", str(bad), "--record", str(rec)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and ":4" in err and not rec.exists()
    assert main(["stabilise", "--base-udp", "10.1.2.3:5005"]) == 2
    assert "--base-udp: 10.1.2.3 is not loopback" in capsys.readouterr().err
    assert main(["stabilise", "--base-udp", "127.0.0.1:99999"]) == 2
    assert "--base-udp: expected HOST:PORT" in capsys.readouterr().err
    assert main(["track", "--udp", "10.1.2.3:5005"]) == 2            # track's own option, as before
    assert "--udp: 10.1.2.3 is not loopback" in capsys.readouterr().err
    # a base file refused for what a reading option would fix: the hint names the base file's option
    dup = tmp_path / "dup.csv"
    dup.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n1,1,0,0\n1,2,0,0\n2,3,0,0\n")
    assert main(["stabilise", "--base", str(dup)]) == 2
    err = capsys.readouterr().err
    assert "dup.csv:5" in err and "(--base-duplicates drop|last|mean to merge them)" in err
    assert "gimbalctl convert" not in err
    assert main(["stabilise", "--base", str(bad), "--bus", "sim://?base=x.csv"]) == 2


def test_a_target_out_of_reach_saturates_at_the_limit(cfg_g):
    """The base pitched 70° nose down, the earth target level: the pitch joint would need −70° (limit
    −45°): the command stops at the limit, saturated, and comes back when the base does."""
    cfg, g = cfg_g
    src = PushedBase()
    stab = S.Stabiliser(g, cfg, src, (0.0, 0.0, 0.0), dt=DT, lead=0.0)
    level = (1.0, 0.0, 0.0, 0.0)
    for n in range(300):
        src.push(BaseSample(n * DT, scalar.euler_to_quat((0.0, math.radians(min(70.0, n * 0.5)), 0.0), "ZYX"),
                            (0.0, 0.0, 0.0)))
        q, state = stab.step(n * DT, lambda t: level)
    assert state == S.STATE_SATURATED and q[1] == pytest.approx(cfg.joints[1].min, abs=1e-9)
    assert stab.limit == "position"
    for n in range(300, 500):
        src.push(BaseSample(n * DT, scalar.euler_to_quat((0.0, math.radians(10.0), 0.0), "ZYX"), (0.0, 0.0, 0.0)))
        q, state = stab.step(n * DT, lambda t: level)
    assert state == S.STATE_LOCKED and q[1] == pytest.approx(math.radians(-10.0), abs=1e-6)


class Level(BaseSource):
    """A level base, sampled at the bus clock's time."""

    def __init__(self, clock):
        self.clock = clock

    def latest(self):
        return BaseSample(self.clock.now(), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


@pytest.mark.parametrize("ki", [0.0, 3.0])
def test_the_integral_removes_the_pitch_droop(cfg_g, ki):
    """Level base, level target: the P-only pitch servo sags under the payload's imbalance (3 ticks,
    0.26°); the integral of the measured error brings it within a tick."""
    cfg, g = cfg_g
    with open_bus("sim://", cfg) as bus:
        ctl = Controller(bus, g, ControllerOptions(stop="hold"))
        S.run_stabilised(ctl, Level(bus.clock), lambda t: (1.0, 0.0, 0.0, 0.0), options=S.StabiliseOptions(integral=ki),
                         max_time=2.0)
        sag = abs(math.degrees(ctl.last_state.positions[1]))
    assert (sag > 0.15) if ki == 0 else (sag < 0.1)


def test_limiter_follows_through_uneven_cycles(cfg_g):
    """Cycles of 5 and 12 ms in turn (a wall clock after overruns): a reachable goal is still followed
    exactly — the bounds are per elapsed time, and velocities of uneven cycles are compared over
    their mean span."""
    cfg, _ = cfg_g
    # pitch accelerates at up to 18 rad/s² (0.7× its limit): a change of velocity between a 12 ms and a
    # 5 ms cycle is more than a_max·5 ms, less than a_max·8.5 ms
    lim = S.TrackingLimiter(cfg, (0.0, 0.0, 0.0), (0.6, 3.0, 0.0))
    t = 0.0
    for k in range(300):
        dt = 0.005 if k % 2 else 0.012
        t += dt
        goal = (0.3 * math.sin(2 * t), 0.5 * math.sin(6 * t), 0.0)
        vg = (0.6 * math.cos(2 * t), 3.0 * math.cos(6 * t), 0.0)
        assert lim.step(goal, vg, dt) is False
        assert lim.q[:2] == pytest.approx(list(goal[:2]), abs=1e-12)


def test_mcap_recording_carries_the_earth_columns(tmp_path, capsys):
    pytest.importorskip("mcap")
    pytest.importorskip("foxglove")
    base = tmp_path / "base.csv"
    base.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n0.5,10,5,-5\n1.0,20,-5,5\n")
    rec = tmp_path / "r.mcap"
    assert main(["stabilise", "--base", str(base), "--record", str(rec), "--no-progress"]) == 0
    r = read_recording(rec)
    for c in EARTH_COLUMNS:
        assert c in r.columns
    have = np.isfinite(r["earth_err_deg"])
    assert have.sum() > 150 and not have[-1]            # the braking cycles after the run carry none
    q = np.column_stack([r[f"earth_q{c}"] for c in "wxyz"])[have]
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
