"""sim:// overrides that make the simulated gimbal differ from the model the controller assumes."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.bus import open_bus
from gimbalctl.control_table import POSITION_P_GAIN
from gimbalctl.controller import Controller, ControllerOptions
from gimbalctl.errors import InputError
from gimbalctl.kinematics import load_gimbal

CFG, GIMBAL = load_gimbal(None)
HEAVY = "payload_mass=1.0&payload_com=0.05,0,0.02"


def _hold_sag(query: str, joint: int = 1, seconds: float = 1.0) -> float:
    """|measured − goal| (rad) of ``joint`` after holding the zero pose with torque on."""
    with open_bus("sim://?" + query, CFG) as bus:
        bus.configure()
        bus.write_goals((0.0, 0.0, 0.0))
        bus.torque(True)
        bus.clock.sleep_until(bus.clock.now() + seconds)
        return abs(bus.read_state().positions[joint])


class PitchSine:
    duration = 3.0

    def target(self, t: float):
        return so3.scalar.euler_to_quat((0.0, math.radians(30) * math.sin(2 * math.pi * t), 0.0), "ZYX")


def _rms(query: str, **opt) -> float:
    with open_bus("sim://?" + query, CFG) as bus:
        return Controller(bus, GIMBAL, ControllerOptions(settle_s=0, **opt)).run(PitchSine()).rms_error_deg


def test_heavier_off_axis_payload_sags_and_lags_more() -> None:
    nominal, heavy = _hold_sag(""), _hold_sag(HEAVY)
    # gravity over the position gain: 0.2 kg at ~4 cm → 0.17°, 1 kg at 5 cm → 1.4° (m·g·r/kp)
    assert math.degrees(nominal) < 0.3
    assert 1.1 < math.degrees(heavy) < 1.7
    assert _rms(HEAVY) > 1.5 * _rms("")


def test_payload_mass_and_com_edit_the_model() -> None:
    with open_bus("sim://?payload_mass=2.5&payload_com=0.01,0.02,0.03&payload_inertia_scale=2", CFG) as bus:
        m = bus.world.model
        body = int(m.jnt_bodyid[m.joint("roll").id])
        assert m.body_mass[body] == pytest.approx(2.5)
        assert np.allclose(m.body_ipos[body], (0.01, 0.02, 0.03))
    with open_bus("sim://", CFG) as bus:
        m0 = bus.world.model
        i0 = np.array(m0.body_inertia[body])
        mass0 = float(m0.body_mass[body])
    assert np.allclose(m.body_inertia[body], i0 * 2.5 / mass0 * 2)


def _coast(query: str) -> float:
    """How far (rad) the free pitch joint coasts from 2 rad/s with torque off."""
    with open_bus("sim://?" + query, CFG) as bus:
        w = bus.world
        w.data.qvel[w.model.joint("pitch").dofadr[0]] = 2.0
        w.step(500)
        return abs(w.joint_positions()[1])


def test_friction_scale_stops_a_free_joint_sooner() -> None:
    free, rough = _coast(""), _coast("friction_scale=3")
    assert rough < 0.8 * free
    # per joint: only pitch changes
    with open_bus("sim://?friction_scale.pitch=3", CFG) as bus:
        f = bus.world.model.dof_frictionloss
        assert f[1] == pytest.approx(0.09) and f[0] == pytest.approx(0.03) and f[2] == pytest.approx(0.03)


def _step_63(query: str) -> float:
    """Time (s) a 5° pitch step takes to reach 63 %."""
    with open_bus("sim://?" + query, CFG) as bus:
        bus.configure()
        bus.write_goals((0.0, 0.0, 0.0))
        bus.torque(True)
        bus.write_goals((0.0, math.radians(5), 0.0))
        t0 = bus.clock.now()
        while True:
            bus.clock.sleep_until(bus.clock.now() + 0.001)
            if bus.world.joint_positions()[1] >= 0.632 * math.radians(5):
                return bus.clock.now() - t0


def test_p_gain_scale_slows_the_servo_but_reads_the_same_register() -> None:
    t_nom, t_half = _step_63(""), _step_63("p_gain_scale=0.5")
    assert 1.6 < t_half / t_nom < 2.4
    with open_bus("sim://?p_gain_scale=0.5", CFG) as bus:
        assert bus.read_register("pitch", POSITION_P_GAIN) == 800


def test_p_gain_register_is_written_at_power_on_and_reboot_restores_it() -> None:
    assert _step_63("p_gain=400") > 1.6 * _step_63("")
    with open_bus("sim://?p_gain.roll=400", CFG) as bus:
        assert bus.read_register("roll", POSITION_P_GAIN) == 400
        assert bus.read_register("yaw", POSITION_P_GAIN) == 800
        bus.reboot(["roll"])
        assert bus.read_register("roll", POSITION_P_GAIN) == 800


@pytest.mark.parametrize("query, words", [
    ("payload_mass=-1", ["payload_mass", "0.001..20"]),
    ("payload_mass=abc", ["payload_mass", "number"]),
    ("payload_com=0.1,0", ["payload_com", "x,y,z"]),
    ("friction_scale.tilt=2", ["tilt", "yaw, pitch, roll"]),
    ("payload_mass.pitch=2", ["payload", "not one joint"]),
    ("p_gain=1.5", ["p_gain", "whole"]),
    ("payload_mas=1", ["unknown", "payload_mass"]),
])
def test_bad_variant_keys_are_refused_by_name(query: str, words: list[str]) -> None:
    with pytest.raises(InputError) as e:
        open_bus("sim://?" + query, CFG)
    for w in words:
        assert w in str(e.value)


def test_the_configs_sim_table_and_the_url_over_it(tmp_path) -> None:
    from pathlib import Path

    from gimbalctl.errors import ConfigError
    text = Path(CFG.source).read_text() + "\n[sim]\npayload_mass = 1.0\npayload_com = [0.05, 0, 0.02]\n"
    (tmp_path / "heavy.toml").write_text(text)
    cfg, _ = load_gimbal(tmp_path / "heavy.toml")
    with open_bus("sim://", cfg) as bus:
        m = bus.world.model
        body = int(m.jnt_bodyid[m.joint("roll").id])
        assert m.body_mass[body] == pytest.approx(1.0) and np.allclose(m.body_ipos[body], (0.05, 0, 0.02))
    with open_bus("sim://?payload_mass=0.5", cfg) as bus:
        assert bus.world.model.body_mass[body] == pytest.approx(0.5)
    (tmp_path / "bad.toml").write_text(Path(CFG.source).read_text() + "\n[sim]\npayload_mass = true\n")
    with pytest.raises(ConfigError, match="sim.payload_mass"):
        load_gimbal(tmp_path / "bad.toml")
    (tmp_path / "typo.toml").write_text(Path(CFG.source).read_text() + "\n[sim]\npayload_mas = 1\n")
    cfg2, _ = load_gimbal(tmp_path / "typo.toml")
    with pytest.raises(InputError, match=r"payload_mas unknown \(URL query or the config's \[sim\] table\)"):
        open_bus("sim://", cfg2)
