"""The moving simulated base (sim/base_motion.py): driven along a file, felt by the joints, its IMU."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gimbalctl.bus import open_bus
from gimbalctl.controller import quat_angle_scalar
from gimbalctl.errors import InputError, TrajectoryError
from gimbalctl.kinematics import load_gimbal
from gimbalctl.so3 import scalar
from gimbalctl_sim.base_motion import BaseOptions, pop_base_options
from gimbalctl_sim.world import World

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def base_file(tmp_path: Path, rows: list[tuple[float, float, float, float]], name: str = "base.csv") -> Path:
    """A ZYX-degrees base-motion file of (t, yaw, pitch, roll) rows."""
    p = tmp_path / name
    p.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n" + "".join(f"{t},{y},{pi},{r}\n" for t, y, pi, r in rows))
    return p


@pytest.fixture(scope="module")
def wobble(tmp_path_factory) -> Path:
    """1.5 s of a base rolling, pitching and turning (tens of degrees per second)."""
    tmp = tmp_path_factory.mktemp("base")
    t = np.arange(0, 1.51, 0.05)
    rows = [(float(x), 40 * math.sin(2.1 * x), 12 * math.sin(5.0 * x + 0.3), 15 * math.sin(6.3 * x)) for x in t]
    return base_file(tmp, rows)


@pytest.mark.parametrize("name", ["yaw-pitch-roll", "yaw-roll-pitch"])
def test_fk_of_joints_composed_with_the_base_pose_is_the_payload_sensor(name, wobble):
    cfg, g = load_gimbal(CONFIGS / f"{name}.toml")
    w = World.from_config(cfg, base=BaseOptions(str(wobble)))
    rng = np.random.default_rng(4)
    moved = 0.0
    for k in range(12):
        w.step(100)
        if k % 3 == 0:
            w.set_joint_positions([rng.uniform(j.min, j.max) * 0.8 for j in cfg.joints])
        q_EB = w.base_quat()
        moved = max(moved, quat_angle_scalar(q_EB, (1.0, 0.0, 0.0, 0.0)))
        q_EP = tuple(w.payload_earth_quat())
        composed = scalar.quat_multiply(q_EB, g.fk_quat_scalar(w.joint_positions()))
        assert quat_angle_scalar(composed, q_EP) < 1e-9
        # the base-frame sensor reading stays the joints' FK
        assert quat_angle_scalar(tuple(w.payload_quat()), g.fk_quat_scalar(w.joint_positions())) < 1e-9
    assert moved > math.radians(10)          # the base really moved


def test_the_base_follows_its_file(wobble):
    cfg, _ = load_gimbal(CONFIGS / "yaw-pitch-roll.toml")
    w = World.from_config(cfg, base=BaseOptions(str(wobble)))
    mot = w.base.motion
    worst = 0.0
    for _ in range(150):
        w.step(10)
        want = tuple(float(x) for x in mot.q[mot.index(w.time)])
        worst = max(worst, quat_angle_scalar(w.base_quat(), want))
    assert worst < math.radians(0.02)


def test_the_joints_feel_the_base_turning(tmp_path):
    """Torque off, the base yaws hard: the payload's inertia keeps it behind, so the yaw joint turns
    (a base only carried along kinematically, e.g. a mocap body, would leave it at 0)."""
    cfg, _ = load_gimbal(CONFIGS / "yaw-pitch-roll.toml")
    f = base_file(tmp_path, [(0, 0, 0, 0), (0.15, 30, 0, 0), (0.3, 90, 0, 0), (0.45, 150, 0, 0), (0.6, 180, 0, 0)])
    w = World.from_config(cfg, base=BaseOptions(str(f)))
    w.set_joint_positions([0.0, 0.0, 0.0])
    yaw = []
    for _ in range(80):
        w.step(10)
        yaw.append(w.joint_positions()[0])
    # lagging the base (negative relative yaw) against the joint's friction: 0.64° measured
    assert min(yaw) < -math.radians(0.3)
    # with the base fixed nothing turns the yaw joint
    w0 = World.from_config(cfg)
    w0.set_joint_positions([0.0, 0.0, 0.0])
    w0.step(800)
    assert abs(w0.joint_positions()[0]) < 1e-6


def test_imu_rate_latency_and_time_stamps(wobble):
    cfg, _ = load_gimbal(CONFIGS / "yaw-pitch-roll.toml")
    w = World.from_config(cfg, base=BaseOptions(str(wobble), imu_rate=100, imu_latency=0.007))
    imu = w.base.imu
    times = []
    for _ in range(100):
        w.step(1)
        s = imu.latest()
        if s is not None and (not times or s.t != times[-1]):
            times.append(s.t)
            assert w.time - s.t >= 0.007 - 1e-9            # handed out only after its latency
            assert w.time - s.t < 0.007 + 0.0011           # …and then at once (step grid)
            # the sample is the true base attitude of its time (no noise configured)
            k = w.base.motion.index(s.t)
            assert quat_angle_scalar(s.q_EB, tuple(float(x) for x in w.base.motion.q[k])) < math.radians(0.03)
    assert np.allclose(np.diff(times), 0.01, atol=1e-9)


def test_imu_noise_is_seeded_and_of_the_given_size(wobble):
    cfg, _ = load_gimbal(CONFIGS / "yaw-pitch-roll.toml")

    def run(seed: int) -> tuple[list[float], list[float]]:
        w = World.from_config(cfg, base=BaseOptions(str(wobble), imu_rate=1000, imu_latency=0.0, imu_noise=0.002,
                                                    gyro_noise=0.05, imu_seed=seed))
        att, gyro = [], []
        for _ in range(400):
            w.step(1)
            s = w.base.imu.latest()
            att.append(quat_angle_scalar(s.q_EB, w.base_quat()))
            gyro.append(s.w_B[0] - w.base.rate()[0])
        return att, gyro

    a1, g1 = run(1)
    a2, _ = run(1)
    a3, _ = run(2)
    assert a1 == a2 and a1 != a3
    # the angle of a 3-D N(0, σ²) rotation vector: RMS σ·√3
    assert 0.7 < math.sqrt(np.mean(np.square(a1))) / (0.002 * math.sqrt(3)) < 1.3
    assert 0.7 < float(np.std(g1)) / 0.05 < 1.3


def test_sim_url_options(wobble):
    cfg, _ = load_gimbal(CONFIGS / "yaw-pitch-roll.toml")
    with open_bus(f"sim://?base={wobble}&imu_rate=50&imu_latency=0.01&imu_noise=0.001&gyro_noise=0.02&imu_seed=3",
                  cfg) as bus:
        imu = bus.base_source()
        assert (imu.period, imu.latency, imu.noise, imu.gyro_noise) == (0.02, 0.01, 0.001, 0.02)
        bus.clock.sleep_until(0.1)
        assert imu.latest() is not None
        assert len(bus.payload_earth_quat()) == 4
    with open_bus("sim://", cfg) as bus:
        assert bus.base_source() is None
    with pytest.raises(InputError, match="need a moving base"):
        open_bus("sim://?imu_rate=100", cfg)
    with pytest.raises(InputError, match="imu_latency"):
        open_bus(f"sim://?base={wobble}&imu_latency=5", cfg)
    with pytest.raises(InputError, match="imu_seed"):
        pop_base_options({"base": "x", "imu_seed": "1.5"})


def test_a_bad_base_file_names_file_and_line(tmp_path):
    cfg, _ = load_gimbal(CONFIGS / "yaw-pitch-roll.toml")
    bad = tmp_path / "bad.csv"
    bad.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n1,x,0,0\n")
    with pytest.raises(TrajectoryError) as e:
        open_bus(f"sim://?base={bad}", cfg)
    assert "bad.csv" in str(e.value) and "4" in str(e.value)
