"""The controller on sim://: playback through gimbal lock, tracking, safety on every exit path."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.bus import open_bus
from gimbalctl.config import load_config
from gimbalctl.controller import Controller, ControllerOptions, min_jerk_duration, servo_lag_time
from gimbalctl.tracking import JointFollower, LiveTarget, track
from gimbalctl.errors import ServoFault, UnreachableError
from gimbalctl.kinematics import Gimbal
from gimbalctl.telemetry import Recorder, read_recording

from conftest import CONFIGS, TRAJECTORIES


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIGS / "yaw-pitch-roll.toml")


@pytest.fixture(scope="module")
def gimbal(cfg):
    return Gimbal.from_config(cfg)


class Sine:
    """30° amplitude, 1 Hz sine on one Euler angle of the default (ZYX) gimbal."""

    def __init__(self, axis: int = 0, duration: float = 3.0, amp_deg: float = 30.0, hz: float = 1.0):
        self.axis, self.duration, self.amp, self.w = axis, duration, math.radians(amp_deg), 2 * math.pi * hz

    def target(self, t):
        a = [0.0, 0.0, 0.0]
        a[self.axis] = self.amp * math.sin(self.w * t)
        return so3.scalar.euler_to_quat(tuple(a), "ZYX")


class Hook:
    """Wraps a source; calls ``fn(t)`` once when source time passes ``at``."""

    def __init__(self, inner, at, fn):
        self.inner, self.at, self.fn, self.fired = inner, at, fn, False
        self.duration = inner.duration

    def target(self, t):
        if t >= self.at and not self.fired:
            self.fired = True
            self.fn(t)
        return self.inner.target(t)


def test_servo_lag_time_xm430():
    # b/kp for the XM430 at P = 800: 0.851 / 18.9 N·m·s/rad ÷ N·m/rad ≈ 45 ms (servo-physics.md)
    assert servo_lag_time("XM430-W350") == pytest.approx(0.851 / 18.87, rel=0.01)


def test_min_jerk_duration_respects_limits():
    T = min_jerk_duration([1.0, 0.2, 0.0], [2.0, 2.0, 2.0], [10.0, 10.0, 10.0])
    assert 1.875 * 1.0 / T <= 2.0 + 1e-12 and 5.7735 * 1.0 / T ** 2 <= 10.0 + 1e-12


def test_playback_through_gimbal_lock(cfg, gimbal, tmp_path):
    from gimbalctl.sources import SplineSource
    from gimbalctl.trajectory import read_trajectory

    traj = read_trajectory(TRAJECTORIES / "lock-pass.csv")
    src = SplineSource(traj.spline("rest"), traj.start, traj.duration)
    rec = Recorder(tmp_path / "r.csv", cfg.joint_names)
    with open_bus("sim://", cfg) as bus:
        res = Controller(bus, gimbal, recorder=rec).run(src)
        assert not bus.torque_enabled                       # stop action: torque off
    assert res.ok and res.overruns == 0
    assert res.rms_error_deg < 0.5 and res.max_error_deg < 1.0
    r = read_recording(tmp_path / "r.csv")
    for j in cfg.joints:
        for col in (f"cmd_{j.name}_deg",):
            assert r[col].min() >= math.degrees(j.min) - 1e-6 and r[col].max() <= math.degrees(j.max) + 1e-6
    assert (np.diff(r["t_s"]) > 0).all()                  # one time base, start to stop
    assert np.nanmax(r["traj_t_s"]) == pytest.approx(traj.duration, abs=0.01)
    # it really passed the lock: pitch crossed 90°, with no joint jump
    assert r["cmd_pitch_deg"].max() > 90.0
    assert np.abs(np.diff(np.column_stack([r[f"cmd_{n}_deg"] for n in cfg.joint_names]), axis=0)).max() < 1.0


@pytest.mark.parametrize("axis", [0, 1])
def test_lead_cuts_the_servo_lag(cfg, gimbal, axis):
    """A naive loop inherits the P-only servo's ≈ 6° RMS lag on a 30°, 1 Hz sine; the lead removes it."""
    with open_bus("sim://", cfg) as bus:
        naive = Controller(bus, gimbal, ControllerOptions(lead="off", settle_s=0)).run(Sine(axis))
    with open_bus("sim://", cfg) as bus:
        lead = Controller(bus, gimbal, ControllerOptions(lead="auto", settle_s=0)).run(Sine(axis))
    assert 4.5 < naive.rms_error_deg < 8.0
    assert lead.rms_error_deg < 1.5


def test_smooth_start_from_a_distant_pose(cfg, gimbal):
    """The first target is far from the present pose: the start move is smooth and within the limits."""
    src = Sine(0, duration=0.5, amp_deg=0.0)
    far = so3.scalar.euler_to_quat((math.radians(120), math.radians(60), 0.0), "ZYX")
    src.target = lambda t: far
    with open_bus("sim://", cfg) as bus:
        ctl = Controller(bus, gimbal)
        steps = []
        orig = bus.write_goals

        def spy(q):
            steps.append(tuple(q))
            orig(q)
        bus.write_goals = spy
        res = ctl.run(src)
    q = np.array(steps)
    dq = np.abs(np.diff(q, axis=0)) * cfg.bus.rate_hz
    vmax = np.array([j.max_velocity for j in cfg.joints])
    assert (dq <= vmax * 0.5 * 1.001).all()                 # start move at ≤ half the joint limits
    assert res.start_move_s > 0.5
    np.testing.assert_allclose(q[-1], gimbal.solve_quat(far, (0, 0, 0)), atol=1e-9)


def test_interrupt_decelerates_and_switches_torque_off(cfg, gimbal, tmp_path):
    rec = Recorder(tmp_path / "r.csv", cfg.joint_names, flush_every=10 ** 6)

    def interrupt(t):
        raise KeyboardInterrupt

    with open_bus("sim://", cfg) as bus:
        res = Controller(bus, gimbal, recorder=rec).run(Hook(Sine(0, duration=3.0), 1.0, interrupt))
        assert not bus.torque_enabled
        # the torque really is off in the servo's registers
        assert all(fw.regs[64] == 0 for fw in bus.world.servos)
    assert res.stopped_by == "interrupt"
    text = (tmp_path / "r.csv").read_text()
    assert "stopped: interrupted" in text
    r = read_recording(tmp_path / "r.csv")
    assert np.nanmax(r["traj_t_s"]) >= 0.99              # cycles up to the interrupt are on disk
    assert (np.diff(r["t_s"]) > 0).all()                  # braking rows continue the time base
    v = np.abs(np.diff(r["cmd_yaw_deg"][-40:]))          # braking, not a jump
    assert v.max() * cfg.bus.rate_hz < 240


def test_servo_fault_mid_run_stops_safely(cfg, gimbal, tmp_path):
    rec = Recorder(tmp_path / "r.csv", cfg.joint_names, flush_every=10 ** 6)
    with open_bus("sim://", cfg) as bus:
        src = Hook(Sine(0, duration=3.0), 1.2, lambda t: bus.world.servos[1].latch_error(0x20))
        with pytest.raises(ServoFault) as e:
            Controller(bus, gimbal, recorder=rec).run(src)
        assert e.value.servo_id == cfg.joints[1].id and e.value.bits & 0x20
        assert all(fw.regs[64] == 0 for fw in bus.world.servos)
    r = read_recording(tmp_path / "r.csv")
    assert 1.1 < np.nanmax(r["traj_t_s"]) < 1.3
    assert "overload" in (tmp_path / "r.csv").read_text()


def test_exception_in_source_switches_torque_off(cfg, gimbal):
    def boom(t):
        raise RuntimeError("source failed")

    with open_bus("sim://", cfg) as bus:
        with pytest.raises(RuntimeError, match="source failed"):
            Controller(bus, gimbal).run(Hook(Sine(0), 0.5, boom))
        assert not bus.torque_enabled and all(fw.regs[64] == 0 for fw in bus.world.servos)


def test_unreachable_target_mid_run_never_commands_it(cfg, gimbal):
    bad = so3.scalar.euler_to_quat((0.0, math.radians(-80), 0.0), "ZYX")     # pitch limit is −45°
    sent = []

    class Src(Sine):
        def target(self, t):
            return bad if t > 0.5 else super().target(t)

    with open_bus("sim://", cfg) as bus:
        orig = bus.write_goals
        bus.write_goals = lambda q: (sent.append(tuple(q)), orig(q))
        with pytest.raises(UnreachableError, match="pitch"):
            Controller(bus, gimbal).run(Src(0, amp_deg=5))
        assert not bus.torque_enabled
    lo, hi = np.array([j.min for j in cfg.joints]), np.array([j.max for j in cfg.joints])
    q = np.array(sent)
    assert ((q >= lo - 1e-12) & (q <= hi + 1e-12)).all()


def test_goals_never_leave_limits_with_lead_near_a_limit(gimbal):
    """The lead pushes the goal ahead of the path: at a limit it is clamped, never beyond."""
    cfg = load_config(CONFIGS / "yaw-roll-pitch.toml")        # yaw limited to ±170°
    g = Gimbal.from_config(cfg)
    sent = []

    class Src:
        duration = 2.0

        def target(self, t):     # yaw ramps to its 170° limit at full speed, then holds
            y = min(math.radians(100) * t, math.radians(170))
            return so3.scalar.euler_to_quat((y, 0.0, 0.0), "ZXY")

    with open_bus("sim://", cfg) as bus:
        orig = bus.write_goals
        bus.write_goals = lambda q: (sent.append(tuple(q)), orig(q))
        res = Controller(bus, g).run(Src())
    assert res.ok
    assert max(q[0] for q in sent) <= cfg.joints[0].max + 1e-12


def test_joint_follower_stays_within_limits_and_brakes(cfg):
    f = JointFollower(cfg, (0.0, 0.0, 0.0))
    dt = 0.005
    qs, vs = [], []
    for _ in range(800):
        q = f.step((math.radians(170), 0.3, -0.2), dt)
        qs.append(q)
        vs.append(list(f.v))
    qs, vs = np.array(qs), np.array(vs)
    vmax = np.array([j.max_velocity for j in cfg.joints])
    amax = np.array([j.max_acceleration for j in cfg.joints])
    assert (np.abs(vs) <= vmax + 1e-9).all()
    assert (np.abs(np.diff(vs, axis=0)) <= amax * dt + 1e-9).all()
    np.testing.assert_allclose(qs[-1], (math.radians(170), 0.3, -0.2), atol=1e-6)
    overshoot = qs[:, 0].max() - math.radians(170)
    assert overshoot < math.radians(0.5)


def test_track_follows_stale_targets_to_a_stop(cfg, gimbal):
    live = LiveTarget()
    goal = so3.scalar.euler_to_quat((math.radians(40), math.radians(20), 0.0), "ZYX")
    live.set(goal)
    with open_bus("sim://", cfg) as bus:
        ctl = Controller(bus, gimbal, ControllerOptions(settle_s=0.2))
        live.close()                         # end of input: reach the last target, settle, stop
        res = track(ctl, live, timeout=10.0, max_time=5.0)
        q = bus.read_state().positions
    assert res.stopped_by == "end" and 0.3 < res.duration < 2.0      # stopped at the target, not at max_time
    assert so3.quat_distance(gimbal.fk_quat_scalar(q), goal) < math.radians(1.0)


def test_track_stale_target_stops_where_it_is(cfg, gimbal):
    """A target older than the timeout is not followed: the gimbal stays at rest where it is."""
    live = LiveTarget()
    live.set(so3.scalar.euler_to_quat((math.radians(40), 0.0, 0.0), "ZYX"))
    live.close()
    with open_bus("sim://", cfg) as bus:
        ctl = Controller(bus, gimbal, ControllerOptions(settle_s=0))
        res = track(ctl, live, timeout=1e-9, max_time=5.0)
        q = bus.read_state().positions
    assert res.stopped_by == "end" and res.duration < 0.5
    assert abs(q[0]) < math.radians(0.5)


def test_live_target_accept_refuses_without_displacing(gimbal):
    from gimbalctl.errors import UnreachableError

    live = LiveTarget(accept=gimbal.solve_quat)
    good = so3.scalar.euler_to_quat((math.radians(10), 0.0, 0.0), "ZYX")
    live.set(good)
    with pytest.raises(UnreachableError):
        live.set(so3.scalar.euler_to_quat((0.0, 0.0, math.radians(150)), "ZYX"))
    assert live.get()[0] == good and live.received == 1


def test_start_outside_limits(cfg, gimbal):
    """Sagged a little past a soft limit (torque off): taken back inside; far outside: refused, unmoved."""
    from gimbalctl.errors import GimbalError, InputError, PoseLimitError

    with open_bus("sim://", cfg) as bus:
        bus.world.set_joint_positions([0.0, math.radians(139.0), 0.0])     # limit 135°, hard stop 140°
        q = Controller(bus, gimbal).start()
        assert q[1] == pytest.approx(cfg.joints[1].max)
    cfg2 = load_config(CONFIGS / "yaw-roll-pitch.toml")                    # roll limits ±100°
    with open_bus("sim://", cfg2) as bus:
        bus.world.set_joint_positions([0.0, math.radians(-125.0), 0.0])
        with pytest.raises(PoseLimitError, match="roll is at -125") as e:
            Controller(bus, Gimbal.from_config(cfg2)).start()
        assert not bus.torque_enabled
    # a runtime fault (exit 1), not bad input (exit 2)
    assert isinstance(e.value, GimbalError) and not isinstance(e.value, InputError)
    assert e.value.joint == "roll" and math.degrees(e.value.position) == pytest.approx(-125.0, abs=0.5)


def test_track_goals_with_lead_stay_within_velocity_and_acceleration(cfg, gimbal):
    """The goal written is the follower's position + lead × velocity: its velocity and acceleration
    (not only the follower's) stay within the limits, for targets that jump far and often."""
    from gimbalctl.playback import lead_time
    lead = lead_time("auto", cfg, 1.0 / cfg.bus.rate_hz)
    assert lead > 0.02
    f = JointFollower(cfg, (0.0, 0.0, 0.0), lead=lead)
    dt = 1.0 / cfg.bus.rate_hz
    targets = [(1.2, 0.5, -0.4), (-1.5, -0.3, 0.6), (0.2, 0.8, 0.0), (0.0, 0.0, 0.0)]
    goals = []
    for k in range(1200):
        f.step(targets[(k // 150) % len(targets)], dt)       # a new far target every 0.75 s
        goals.append(f.goal())
    g = np.array(goals)
    vmax = np.array([j.max_velocity for j in cfg.joints])
    amax = np.array([j.max_acceleration for j in cfg.joints])
    v = np.diff(g, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    assert (np.abs(v) <= vmax * 1.01).all(), np.abs(v).max(axis=0) / vmax
    assert (np.abs(a) <= amax * 1.01).all(), np.abs(a).max(axis=0) / amax
    assert np.abs(v).max(axis=0).max() > 0.5 * vmax.min()       # and it did move fast
    np.testing.assert_allclose(f.q, targets[-1], atol=1e-9)    # the last one reached, at rest
    assert max(abs(x) for x in f.v) < 1e-9


def test_joint_follower_brake_stops_without_going_back(cfg):
    f = JointFollower(cfg, (0.0, 0.0, 0.0))
    dt = 0.005
    for _ in range(60):
        f.step((2.0, 0.0, 0.0), dt)
    assert f.v[0] > 0.5
    xs = [f.brake(dt)[0] for _ in range(400)]
    assert all(b >= a - 1e-12 for a, b in zip(xs, xs[1:]))       # never back
    assert abs(f.v[0]) < 1e-9
