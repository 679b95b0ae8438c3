"""Per-axis lock/follow modes (gimbalctl/stabilise_modes.py) and earth lock through gimbal lock,
against hand-derived cases."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from gimbalctl import stabilise as S
from gimbalctl.base_attitude import BaseSample, BaseSource
from gimbalctl.controller import quat_angle_scalar
from gimbalctl.errors import InputError
from gimbalctl.kinematics import load_gimbal
from gimbalctl.so3 import scalar
from gimbalctl.stabilise_modes import AxisMode, Modes, follow_rate, parse_mode_option

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "yaw-pitch-roll.toml"
D = math.pi / 180
DT = 0.005


def zyx(y: float, p: float, r: float) -> tuple[float, float, float, float]:
    return scalar.euler_to_quat((y * D, p * D, r * D), "ZYX")


def angles(q) -> tuple[float, ...]:
    return tuple(x / D for x in scalar.quat_to_euler(q, "ZYX"))


def test_all_locked_is_the_identity():
    m = Modes()
    q = zyx(10, 20, 30)
    assert m.locked and m.apply(q, zyx(50, -5, 3), 0.0) is q


def test_yaw_follow_with_a_dead_band_hand_derived():
    """Base heading steps 0 → 30°: the follower stays 5° behind (the dead band) and closes the rest as
    (1 − k·dt)^n per cycle (expo 0: ḟ = k·(e − d)); inside the dead band it does not move."""
    k, d = 2.0, 5.0
    m = Modes(yaw=AxisMode("follow", speed=k, deadband=d * D))
    target = zyx(0, -10, 0)                       # heading offset 0, tilt locked at −10°
    m.apply(target, zyx(0, 0, 0), 0.0)            # the follower starts at the base's heading: 0
    base = zyx(30, 4, 0)
    for n in range(1, 701):
        out = angles(m.apply(target, base, n * DT))
        want = 30 - d - (30 - d) * (1 - k * DT) ** n
        assert out[0] == pytest.approx(want, abs=1e-9)
        assert out[1] == pytest.approx(-10, abs=1e-9)      # pitch locked in E: the base's 4° ignored
    # converged to 5° behind; a base heading back to 27° is inside the dead band: no motion
    assert out[0] == pytest.approx(25, abs=0.05)
    f = out[0]
    for n in range(701, 760):
        assert angles(m.apply(target, zyx(f + 2, 0, 0), n * DT))[0] == pytest.approx(f, abs=1e-9)
    # the look-ahead does not advance the follower
    m.peek(target, zyx(f + 40, 0, 0), 800 * DT)
    assert angles(m.apply(target, zyx(f, 0, 0), 760 * DT))[0] == pytest.approx(f, abs=1e-9)


def test_follow_rate_expo_and_dead_band():
    m = AxisMode("follow", speed=3.0, deadband=0.1, expo=1.0)
    assert follow_rate(0.05, m) == 0.0
    assert follow_rate(0.1 + math.pi / 4, m) == pytest.approx(3.0 * math.pi / 2 * 0.125)      # u = 1/2: u³
    assert follow_rate(-(0.1 + math.pi / 4), AxisMode("follow", 3.0, 0.1, 0.0)) == pytest.approx(-3.0 * math.pi / 4)
    assert follow_rate(10.0, AxisMode("follow", 3.0, 0.0, 0.5)) == pytest.approx(3.0 * math.pi / 2)   # u capped at 1


def test_yaw_in_the_vehicle_frame_tilt_in_the_earth_frame():
    m = Modes(yaw=AxisMode("vehicle"))
    out = angles(m.apply(zyx(15, -20, 0), zyx(40, 8, -6), 0.0))
    assert out == pytest.approx((55, -20, 0), abs=1e-9)


def test_pitch_follow_offsets_from_the_base_tilt():
    m = Modes(pitch=AxisMode("follow", speed=50.0))
    m.apply(zyx(0, -10, 0), zyx(0, 0, 0), 0.0)
    for n in range(1, 400):
        out = angles(m.apply(zyx(0, -10, 0), zyx(0, 12, 0), n * DT))
    assert out == pytest.approx((0, 2, 0), abs=1e-6)       # 12° followed, −10° offset


def test_mode_errors_and_the_option():
    with pytest.raises(InputError, match="yaw"):
        Modes(yaw=AxisMode("spin"))
    with pytest.raises(InputError, match="pitch"):
        Modes(pitch=AxisMode("vehicle"))          # vehicle frame is for the heading only
    with pytest.raises(InputError, match="expo"):
        AxisMode("follow", expo=2).check("roll")
    m = parse_mode_option("yaw=follow, roll=follow", speed=1.5, deadband_deg=3)
    assert [a.mode for a in m.axes] == ["follow", "lock", "follow"]
    assert m.axes[0].speed == 1.5 and m.axes[2].deadband == pytest.approx(3 * D)
    with pytest.raises(InputError, match="--modes"):
        parse_mode_option("heading=follow")


# --------------------------------------------------------------------------- through gimbal lock

class Turning(BaseSource):
    """A base yawing at 30°/s and rolling gently; samples exact, at the asked time."""

    def __init__(self):
        self.t = 0.0

    def latest(self):
        t = self.t
        w = (0.1 * math.cos(1.5 * t) * 1.0, 0.0, 30 * D)
        q = scalar.quat_multiply(zyx(30 * t, 0, 0), zyx(0, 0, 0.1 / 1.5 * math.sin(1.5 * t) / D))
        return BaseSample(t, q, None if t == 0 else w)


def test_earth_lock_across_gimbal_lock():
    """Camera straight down (nadir, tilt 90° in E: the ZYX gimbal's lock) while the base turns: the joints
    stay continuous and within their speed limits, and base · fk(joints) is the target."""
    cfg, g = load_gimbal(CONFIG)
    src = Turning()
    stab = S.Stabiliser(g, cfg, src, (0.0, 90 * D, 0.0), dt=DT, lead=0.0,
                        options=S.StabiliseOptions(max_prediction=0.0))
    nadir = zyx(0, 90, 0)
    prev = None
    worst = near = 0.0
    exact = 0
    for n in range(400):
        src.t = n * DT
        q, state = stab.step(src.t, lambda t: nadir)
        if prev is not None:
            for i, j in enumerate(cfg.joints):
                assert abs(q[i] - prev[i]) <= j.max_velocity * DT * (1 + 1e-9)
        prev = q
        if n > 40 and state == S.STATE_LOCKED:
            err = quat_angle_scalar(scalar.quat_multiply(src.latest().q_EB, g.fk_quat_scalar(q)), nadir)
            near = max(near, err)               # locked: within the saturation tolerance of the goal
            if stab.limiter.deviation < 1e-12:  # no limit active: exactly on it
                worst = max(worst, err)
                exact += 1
    assert worst < 1e-6 and exact > 250 and near < 2 * S.SAT_TOLERANCE
    assert abs(q[1] - 90 * D) < 0.2            # at the lock: pitch 90°, yaw and roll share the base's turn
