"""The MuJoCo gimbal models and World: kinematics match the configs, stepping, both paths agree."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.config import load_config
from gimbalctl.errors import ConfigError, InputError
from gimbalctl_sim.world import MODEL_FILES, World, mjcf_path

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
NAMES = ("yaw-pitch-roll", "yaw-roll-pitch", "yaw-pitch-roll-xl430")
DEG = math.pi / 180


def config_fk(cfg, q) -> np.ndarray:
    """R = Π Rot(axis_i, direction_i·(q_i − zero_i)) from the config alone."""
    R = np.eye(3)
    for j, qi in zip(cfg.joints, q):
        R = R @ so3.axis_rotation("xyz".index(j.axis), j.direction * (qi - j.zero))
    return R


@pytest.fixture(params=NAMES)
def cfg(request):
    return load_config(CONFIGS / f"{request.param}.toml")


def test_every_shipped_model_is_used_by_a_config():
    assert sorted(Path(mjcf_path(load_config(CONFIGS / f"{n}.toml"))).name for n in NAMES) == sorted(MODEL_FILES)


def test_forward_kinematics_matches_the_config(cfg):
    rng = np.random.default_rng(5)
    w = World.from_config(cfg)
    for _ in range(25):
        q = [rng.uniform(j.min, j.max) for j in cfg.joints]
        w.set_joint_positions(q)
        R_sim = so3.quat_to_matrix(w.payload_quat())
        assert np.allclose(R_sim, config_fk(cfg, q), atol=1e-9)
        assert np.allclose(w.joint_positions(), q, atol=1e-12)


def test_direction_and_zero_are_applied():
    base = load_config(CONFIGS / "yaw-pitch-roll.toml")
    j1 = dataclasses.replace(base.joints[1], direction=-1, zero=0.2)
    cfg = dataclasses.replace(base, joints=(base.joints[0], j1, base.joints[2]))
    w = World.from_config(cfg)
    rng = np.random.default_rng(2)
    for _ in range(10):
        q = [rng.uniform(-1, 1), rng.uniform(-0.5, 1.5), rng.uniform(-1, 1)]
        w.set_joint_positions(q)
        assert np.allclose(so3.quat_to_matrix(w.payload_quat()), config_fk(cfg, q), atol=1e-9)
    # and the servo drives the servo angle: a goal in ticks ends at that servo angle
    fw = w.servos[1]
    w.set_joint_positions([0.0, 0.5, 0.0])
    fw.write_value(116, 2048 + round(0.6 * 4096 / (2 * math.pi)))
    fw.write_value(64, 1)
    w.step(800)
    assert w.joint_positions()[1] == pytest.approx(0.6, abs=0.3 * DEG)


def test_model_contents(cfg):
    w = World.from_config(cfg)
    m = w.model
    assert m.opt.timestep == pytest.approx(0.001)
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i): m.sensor_type[i] for i in range(m.nsensor)}
    types = set(names.values())
    for t in (mujoco.mjtSensor.mjSENS_JOINTPOS, mujoco.mjtSensor.mjSENS_JOINTVEL,
              mujoco.mjtSensor.mjSENS_FRAMEQUAT, mujoco.mjtSensor.mjSENS_GYRO):
        assert t in types
    # hard stops slightly wider than the config limits
    for j in cfg.joints:
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j.name)
        lo, hi = m.jnt_range[jid]
        assert m.jnt_limited[jid]
        assert lo < j.min - 1 * DEG and hi > j.max + 1 * DEG
        assert lo > j.min - 10 * DEG and hi < j.max + 10 * DEG
    # no contacts inside the gimbal
    moving = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]
    assert all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in moving)
    # servo parameters
    servo = cfg.joints[0].model
    for i, fw in enumerate(w.servos):
        assert fw.id == cfg.joints[i].id
        assert fw.model == cfg.joints[i].servo
        assert fw.reg("Operating Mode") == cfg.joints[i].mode
    d = m.dof_damping[w._dadr[0]]
    assert d == pytest.approx(0.0, abs=0.05)                      # torque off: mechanical only
    assert w.servos[0].back_emf_damping == pytest.approx(servo.stall_torque / servo.no_load_speed)


def test_yaw_is_multi_turn_in_the_default_config():
    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    w = World.from_config(cfg)
    fw = w.servos[0]
    assert fw.reg("Operating Mode") == 4
    fw.write_value(64, 1)
    fw.write_value(116, 2048 + round(400 / 360 * 4096))
    w.step(2500)
    assert w.joint_positions()[0] == pytest.approx(400 * DEG, abs=0.3 * DEG)


def test_gyro_reports_payload_rate():
    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    w = World.from_config(cfg)
    for fw in w.servos:
        fw.write_value(64, 1)                                     # pitch and roll hold still
    w.servos[0].write_value(116, 2048 + 1024)
    w.step(200)
    rate = w.payload_rate()                                        # payload frame; yaw only: about z
    assert rate[2] == pytest.approx(w.joint_velocities()[0], rel=1e-3)
    assert abs(rate[0]) < 0.01 and abs(rate[1]) < 0.01 and rate[2] > 4.0


def test_fast_and_per_step_paths_agree():
    """Same goals, profiles and gains: the C path tracks the per-step Python firmware."""
    cfg = load_config(CONFIGS / "yaw-pitch-roll-xl430.toml")    # XL430: P and D gains
    traces = []
    for fast in (True, False):
        w = World.from_config(cfg, fast=fast)
        w.servos[0].write_value(112, 120)
        w.servos[0].write_value(108, 40)
        w.servos[2].write_value(90, 20)                            # feedforward on roll
        for fw in w.servos:
            fw.write_value(64, 1)
        tr = []
        for k in range(300):                                       # 1.5 s, goals at 200 Hz
            t = k * 0.005
            g = (1.2 * math.sin(1.5 * t), 0.5 * math.sin(2.0 * t), 0.6 * math.sin(3.0 * t))
            for fw, x in zip(w.servos, g):
                fw.write_value(116, 2048 + round(x * 4096 / (2 * math.pi)))
            w.advance_to(t + 0.005)
            tr.append(w.joint_positions())
        traces.append(np.array(tr))
    assert np.abs(traces[0] - traces[1]).max() < 0.1 * DEG
    assert np.abs(traces[0]).max() > 0.3                          # and it did move


def test_integral_gain_uses_the_per_step_path():
    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    w = World.from_config(cfg)
    fw = w.servos[1]
    fw.write_value(84, 100)                                       # a soft P gain: visible gravity sag
    w.set_joint_positions([0, 0, 0])
    fw.write_value(116, 2048)
    fw.write_value(64, 1)
    w.step(500)
    err_p = abs(w.joint_positions()[1])
    fw.write_value(82, 2000)                                      # I gain: removes the gravity sag
    assert fw.python_only()
    w.step(2000)
    err_pi = abs(w.joint_positions()[1])
    assert err_p > 0.3 * DEG
    assert err_pi < 0.1 * DEG
    assert w._mode == "slow"


def test_advance_to_and_time():
    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    w = World.from_config(cfg, timestep=0.002)
    w.advance_to(0.0105)
    assert w.time == pytest.approx(0.010)
    w.advance_to(0.005)                                           # the past: nothing happens
    assert w.time == pytest.approx(0.010)
    w.step(3)
    assert w.time == pytest.approx(0.016)
    assert w.servos[0].reg("Realtime Tick") == 16


def test_bad_inputs_are_named():
    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    with pytest.raises(InputError, match="timestep"):
        World.from_config(cfg, timestep=0.5)
    with pytest.raises(ConfigError, match="nope.xml"):
        World.from_config(dataclasses.replace(cfg, mjcf="nope.xml"))
    wrong = dataclasses.replace(cfg, mjcf="yaw-roll-pitch.xml")     # same joint names, other chain
    with pytest.raises(ConfigError, match="chained"):
        World.from_config(wrong)
    j = dataclasses.replace(cfg.joints[1], axis="x")
    j2 = dataclasses.replace(cfg.joints[2], axis="y")
    with pytest.raises(ConfigError, match="axis"):
        World.from_config(dataclasses.replace(cfg, joints=(cfg.joints[0], j, j2)))
    j = dataclasses.replace(cfg.joints[2], name="tilt")
    with pytest.raises(ConfigError, match="tilt"):
        World.from_config(dataclasses.replace(cfg, joints=(cfg.joints[0], cfg.joints[1], j)))
    w = World.from_config(cfg)
    with pytest.raises(InputError, match="3 finite"):
        w.set_joint_positions([0.0, float("nan"), 0.0])


# ---------------------------------------------------------------------------- gimbalctl render

def _cli(argv):
    from gimbalctl.cli import main
    return main(argv)


def test_render_png_frame_and_sheet(tmp_path, capsys):
    import matplotlib.image as mpimg
    traj = Path(__file__).resolve().parent.parent / "trajectories" / "look-around.json"
    one = tmp_path / "one.png"
    assert _cli(["render", str(traj), "-o", str(one), "--frames", "1", "--size", "160x120"]) == 0
    img = mpimg.imread(one)
    assert img.shape[:2] == (120, 160) and img.std() > 0.02          # a picture, not a blank
    sheet = tmp_path / "sheet.png"
    assert _cli(["render", str(traj), "-o", str(sheet), "--frames", "4", "--size", "160x120"]) == 0
    s = mpimg.imread(sheet)
    assert s.shape[:2] == (2 * 120 + 4, 2 * 160 + 4)
    tiles = [s[:120, :160], s[:120, 164:], s[124:, :160], s[124:, 164:]]
    assert np.abs(tiles[0] - tiles[1]).max() > 0.1                  # the gimbal moved between frames
    assert "frame" in capsys.readouterr().out
    for tile in tiles:                          # each frame's time label: white text on a dark box
        corner = tile[4:20, 4:70, :3]
        assert corner.max() > 0.9 and corner.min() < 0.25


def test_render_refuses_clearly(tmp_path, capsys, monkeypatch):
    traj = Path(__file__).resolve().parent.parent / "trajectories" / "look-around.json"
    assert _cli(["render", str(traj), "-o", str(tmp_path / "x.gif")]) == 2
    assert ".mp4 or .png" in capsys.readouterr().err
    assert _cli(["render", str(traj), "-o", str(tmp_path / "x.png"), "--size", "big"]) == 2
    assert "WIDTHxHEIGHT" in capsys.readouterr().err
    assert _cli(["render", str(tmp_path / "missing.csv"), "-o", str(tmp_path / "x.png")]) == 2
    assert "missing.csv" in capsys.readouterr().err
    assert _cli(["render", str(traj), "-o", str(tmp_path / "x.png"), "--camera", "nope",
                 "--size", "32x32"]) == 2
    assert "overview" in capsys.readouterr().err
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert _cli(["render", str(traj), "--viewer"]) == 1
    assert "needs a display" in capsys.readouterr().err


def test_render_mp4(tmp_path, capsys):
    traj = Path(__file__).resolve().parent.parent / "trajectories" / "look-around.json"
    out = tmp_path / "x.mp4"
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        assert _cli(["render", str(traj), "-o", str(out)]) == 1
        assert "'video' extra" in capsys.readouterr().err
        assert not out.exists()
        return
    assert _cli(["render", str(traj), "-o", str(out), "--size", "160x120", "--fps", "5"]) == 0
    assert out.stat().st_size > 1000
