"""identify recovers the simulator's servo response; the model file; --servo-model and --correction."""
from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.bus import open_bus
from gimbalctl.cli import main
from gimbalctl.control_table import POSITION_P_GAIN, PWM_MAX, TICKS_PER_REV
from gimbalctl.controller import Controller, ControllerOptions
from gimbalctl.errors import InputError
from gimbalctl.identify import MAX_MOTION_S, Excitation, excitation, identify
from gimbalctl.kinematics import load_gimbal
from gimbalctl.servo_model import (CORRECTION_LIMIT, Compensator, JointResponse, ResponseModel, datasheet_model,
                                   dumps_servo_model, load_servo_model)

CFG, GIMBAL = load_gimbal(None)
HEAVY = "payload_mass=1.0&payload_com=0.05,0,0.02"


def _truth(bus) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T s, M s², c rad) per joint from the simulator's own parameters (not from any response):
    T = (back-EMF + mechanical damping)/kp, M = mass-matrix diagonal at the pose/kp, c = friction/kp,
    kp = τ_stall/885 · P/divisor · 4096/2π (the firmware's law)."""
    w = bus.world
    m, d = w.model, w.data
    kp, b = [], []
    for i, fw in enumerate(w.servos):
        P = fw.reg(POSITION_P_GAIN.name)
        kp.append(fw.stall_torque / PWM_MAX * P / fw.physics["p_divisor"] * TICKS_PER_REV / (2 * math.pi))
        mech = m.dof_damping[i] - (fw.back_emf_damping if fw.torque_enabled else 0.0)
        b.append(fw.back_emf_damping + mech)
    kp = np.array(kp)
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return np.array(b) / kp, np.diag(full) / kp, np.array(m.dof_frictionloss) / kp


@pytest.mark.parametrize("query", ["", "p_gain_scale=0.5", "friction_scale=3", HEAVY])
def test_identify_recovers_the_sims_time_constant(query: str) -> None:
    with open_bus("sim://?" + query, CFG) as bus:
        T, M, c = _truth(bus)
        t0 = bus.clock.now()
        model, recs = identify(Controller(bus, GIMBAL, ControllerOptions(lead="off", settle_s=0)), [0, 1, 2],
                               Excitation())
        assert not bus.torque_enabled          # the stop action ran
    for jr, t, mm, cc, r in zip(model.joints, T, M, c, recs):
        assert jr.time_constant == pytest.approx(t, rel=0.10), jr.name
        assert jr.inertia == pytest.approx(mm, rel=0.25), jr.name
        assert jr.friction == pytest.approx(cc, rel=0.25), jr.name
        assert jr.fit > 0.97 and math.degrees(jr.fit_rms) < 0.1
        assert len(r.goal) * r.dt <= MAX_MOTION_S
    assert model.source == "identify"


def test_excitation_stays_inside_the_limits() -> None:
    j = CFG.joints[1]
    ex = Excitation(amplitude=math.radians(20))
    for center in (j.min, 0.0, j.max):
        c, g = excitation(ex, center, j.min, j.max, j.max_velocity, j.max_acceleration, 200.0)
        assert np.all(g >= j.min + ex.margin - 1e-12) and np.all(g <= j.max - ex.margin + 1e-12)
        v = np.diff(g) * 200.0
        a = np.diff(v) * 200.0
        assert np.max(np.abs(v)) <= j.max_velocity * ex.limit_scale
        assert np.max(np.abs(a)) <= j.max_acceleration * ex.limit_scale
    with pytest.raises(InputError, match="30"):
        Excitation(duration=40.0)


class Sine:
    duration = 3.0

    def target(self, t: float):
        a = math.radians(30) * math.sin(2 * math.pi * t)
        return so3.scalar.euler_to_quat((a, a, a), "ZYX")


def _rms(query: str, **opt) -> float:
    with open_bus("sim://?" + query, CFG) as bus:
        return Controller(bus, GIMBAL, ControllerOptions(settle_s=0.1, **opt)).run(Sine()).rms_error_deg


def test_identified_model_and_correction_track_a_gimbal_that_is_not_the_datasheet(tmp_path: Path) -> None:
    out = tmp_path / "sm.toml"
    assert main(["identify", "--bus", "sim://?" + HEAVY, "-o", str(out)]) == 0
    model = load_servo_model(out, CFG)
    datasheet = _rms(HEAVY)
    identified = _rms(HEAVY, servo_model=model)
    corrected = _rms(HEAVY, servo_model=model, correction=True)
    assert datasheet > 1.5
    assert identified < datasheet
    assert corrected < 0.6 and corrected < 0.5 * identified
    assert _rms("", servo_model=load_servo_model(out, CFG)) < 0.6      # the file is close to nominal too


def test_model_file_round_trip_and_errors(tmp_path: Path) -> None:
    m = ResponseModel(tuple(JointResponse(n, 0.05 + 0.01 * i, 6e-4, math.radians(0.1), 1e-4, 0.99)
                            for i, n in enumerate(CFG.joint_names)))
    p = tmp_path / "m.toml"
    p.write_text(dumps_servo_model(m, CFG))
    back = load_servo_model(p, CFG)
    for a, b in zip(m.joints, back.joints):
        assert b.time_constant == pytest.approx(a.time_constant, abs=1e-6)
        assert b.inertia == pytest.approx(a.inertia, rel=1e-3)
        assert b.friction == pytest.approx(a.friction, rel=1e-3)
    assert back.lead(0.005) == pytest.approx(0.07 + 0.0025)
    bad = p.read_text().replace("time_constant_ms = 70.000", "time_constant_ms = -1")
    p.write_text(bad)
    with pytest.raises(InputError, match=r"m.toml: joints.roll.time_constant_ms: expected a number"):
        load_servo_model(p, CFG)
    p.write_text(bad.replace("[joints.roll]", "[joints.tilt]"))
    with pytest.raises(InputError, match="tilt"):
        load_servo_model(p, CFG)


def test_cli_servo_model_option_and_config_key(tmp_path: Path, capsys) -> None:
    traj = str(Path(__file__).resolve().parent.parent / "trajectories" / "lock-pass.csv")
    bad = tmp_path / "bad.toml"
    bad.write_text("[joints.yaw]\ntime_constant_ms = 'x'\n")
    assert main(["play", traj, "--servo-model", str(bad)]) == 2
    assert "bad.toml" in capsys.readouterr().err
    good = tmp_path / "sm.toml"
    good.write_text(dumps_servo_model(datasheet_model(CFG), CFG))
    cfg_text = (Path(CFG.source).read_text()
                .replace('mjcf = "yaw-pitch-roll.xml"', 'mjcf = "yaw-pitch-roll.xml"\nservo_model = "sm.toml"'))
    (tmp_path / "c.toml").write_text(cfg_text)
    cfg2, _ = load_gimbal(tmp_path / "c.toml")
    assert cfg2.servo_model_path() == good
    assert main(["play", traj, "--config", str(tmp_path / "c.toml"), "--correction", "on"]) == 0
    (tmp_path / "sm.toml").write_text("[joints.yaw]\n")
    assert main(["play", traj, "--config", str(tmp_path / "c.toml")]) == 2    # the config's file is read


def test_correction_is_bounded_and_does_not_wind_up_at_a_limit() -> None:
    lo, hi = (-1.0, -1.0, -1.0), (1.0, 1.0, 0.5)
    c = Compensator(datasheet_model(CFG), 0.05, 0.005, lo, hi, (10.0,) * 3, feedforward=False, correction=True)
    for _ in range(2000):              # a persistent 10° error that never goes away
        g = c.shape((0.0, 0.0, 0.5), ((0.0, 0.0, 0.6), (0.0, 0.0, 0.0)), update=True)
        c.observe((-math.radians(10), math.radians(10), 0.4), (g[0], g[1], 0.5))
    assert c.offset[0] == pytest.approx(CORRECTION_LIMIT) and c.offset[1] == pytest.approx(-CORRECTION_LIMIT)
    assert c.integral[2] == 0.0        # the goal sits on the upper limit: no wind-up upwards
    g = c.shape((0.0, 0.0, 0.0), None, update=False)
    assert abs(g[0] - CORRECTION_LIMIT) < 1e-12
    off = Compensator(datasheet_model(CFG), 0.05, 0.005, lo, hi, (10.0,) * 3, feedforward=False, correction=False)
    off.observe((-0.2, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert off.shape((0.0, 0.0, 0.0), ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), update=True) == (0.0, 0.0, 0.0)


def _ramp_lag(cfg, i: int) -> float:
    """Joint ``i``'s lag T (s) measured on the simulator: the steady following error of a goal ramp per
    rad/s, from two ramp speeds (so a constant offset, e.g. friction, cancels); goals written every 1 ms."""
    from gimbalctl import control_table as ct
    from gimbalctl.bus import CENTER_TICK, RAD_PER_TICK
    with open_bus("sim://", cfg) as bus:
        c = bus.clock
        bus.write_register(i, ct.TORQUE_ENABLE, 1)
        g = (bus.read_register(i, ct.PRESENT_POSITION) - CENTER_TICK) * RAD_PER_TICK
        lags = []
        for v in (math.radians(10), math.radians(30)):
            errs = []
            for n in range(1500):
                g += v * 1e-3
                bus.write_register(i, ct.GOAL_POSITION, int(round(CENTER_TICK + g / RAD_PER_TICK)))
                c.sleep_until(c.now() + 1e-3)
                if n >= 800:
                    errs.append(g - (bus.read_register(i, ct.PRESENT_POSITION) - CENTER_TICK) * RAD_PER_TICK)
            lags.append(sum(errs) / len(errs))
    return (lags[1] - lags[0]) / math.radians(20)


@pytest.mark.parametrize("name", ["yaw-pitch-roll", "yaw-pitch-roll-xl430"])
def test_datasheet_lag_is_the_servos_including_its_d_gain(name: str) -> None:
    from gimbalctl.playback import servo_lag_time
    cfg, _ = load_gimbal(name)
    assert servo_lag_time(cfg.joints[2].servo) == pytest.approx(_ramp_lag(cfg, 2), rel=0.05)


def test_a_servo_model_of_another_servo_or_gimbal_is_refused(tmp_path: Path, capsys) -> None:
    p = tmp_path / "m.toml"
    p.write_text(dumps_servo_model(datasheet_model(CFG), CFG))     # identified on XM430s
    xl, _ = load_gimbal("yaw-pitch-roll-xl430")
    with pytest.raises(InputError, match=r"m.toml: joints.yaw.servo: .*'XM430-W350'.*'XL430-W250'"):
        load_servo_model(p, xl)
    traj = str(Path(__file__).resolve().parent.parent / "trajectories" / "lock-pass.csv")
    assert main(["play", traj, "--servo-model", str(p), "--config", "yaw-pitch-roll-xl430"]) == 2
    err = capsys.readouterr().err
    assert "m.toml" in err and "joints.yaw.servo" in err and "XL430-W250" in err and "XM430-W350" in err
    p.write_text(p.read_text().replace("id = 2", "id = 7"))
    with pytest.raises(InputError, match=r"joints.pitch.id: .*7.*joints\[1\].id = 2"):
        load_servo_model(p, CFG)
    p.write_text("[joints.yaw]\ntime_constant_ms = 40\n[joints.pitch]\ntime_constant_ms = 40\n"
                 "[joints.roll]\ntime_constant_ms = 40\n")                  # no servo/id written: accepted
    assert load_servo_model(p, xl).joints[0].time_constant == pytest.approx(0.04)
