"""Config: TOML → frozen dataclasses; every kind of error names the file, the key and what is allowed."""
from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Callable

import pytest

from gimbalctl import config as C
from gimbalctl.config import (DEFAULT_CONFIG, SERVO_MODELS, GimbalConfig, JointConfig, default_config_path,
                              load_config, parse_config, resolve_config)
from gimbalctl.errors import ConfigError, InputError

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
D = math.pi / 180


def base() -> dict[str, Any]:
    return tomllib.loads((CONFIGS / "yaw-pitch-roll.toml").read_text())


def write(tmp: Path, text: str) -> Path:
    p = tmp / "g.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_configs_load(path):
    cfg = load_config(path)
    assert isinstance(cfg, GimbalConfig) and cfg.source == str(path)
    assert len(cfg.joints) == 3 and all(isinstance(j, JointConfig) for j in cfg.joints)
    assert cfg.sequence in ("ZYX", "ZXY")
    for j in cfg.joints:
        assert j.min < j.max and j.max_velocity > 0 and j.max_acceleration > 0
        assert j.servo in SERVO_MODELS and j.mode in (3, 4)


def test_default_config_is_yaw_pitch_roll():
    assert DEFAULT_CONFIG == "yaw-pitch-roll"
    assert default_config_path() == CONFIGS / "yaw-pitch-roll.toml"
    cfg = load_config(default_config_path())
    assert cfg.sequence == "ZYX" and cfg.joint_names == ("yaw", "pitch", "roll")


def test_values_are_converted_to_radians():
    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    yaw, pitch, roll = cfg.joints
    assert yaw.min == pytest.approx(-540 * D) and yaw.max == pytest.approx(540 * D)
    assert yaw.mode == 4 and pitch.mode == 3          # multi-turn yaw → extended position mode
    assert pitch.max == pytest.approx(135 * D)
    assert roll.max_velocity == pytest.approx(240 * D)
    assert roll.max_acceleration == pytest.approx(1500 * D)
    assert cfg.joint("pitch") is pitch
    assert cfg.bus.rate_hz == 200.0 and cfg.bus.url == "sim://"
    assert cfg.orientations["park"].joints == pytest.approx((0, 90 * D, 0))
    assert cfg.orientations["home"].quat == pytest.approx((1, 0, 0, 0))
    assert cfg.stop == "torque_off" and cfg.mjcf == "yaw-pitch-roll.xml"


def test_frozen():
    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.joints[0].min = 0.0  # type: ignore[misc]


def test_no_such_joint():
    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    with pytest.raises(ConfigError, match="no joint named 'tilt'; joints are yaw, pitch, roll"):
        cfg.joint("tilt")


def test_resolve_config_takes_paths_and_shipped_names(tmp_path):
    assert resolve_config(None) == default_config_path()
    assert resolve_config("yaw-roll-pitch") == CONFIGS / "yaw-roll-pitch.toml"
    p = write(tmp_path, (CONFIGS / "yaw-roll-pitch.toml").read_text())
    assert resolve_config(str(p)) == p
    with pytest.raises(ConfigError, match="shipped configs: .*yaw-pitch-roll") as ei:
        resolve_config("nope")
    assert ei.value.file == "nope"


# --------------------------------------------------------------------------- file-level errors

def test_missing_file_names_the_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config") as ei:
        load_config(tmp_path / "absent.toml")
    assert ei.value.file == str(tmp_path / "absent.toml")
    assert isinstance(ei.value, InputError) and isinstance(ei.value, ValueError)


def test_invalid_toml_names_the_file(tmp_path):
    p = write(tmp_path, "[gimbal\nname = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML") as ei:
        load_config(p)
    assert str(ei.value).startswith(str(p))


def test_error_message_carries_file_and_key(tmp_path):
    text = (CONFIGS / "yaw-pitch-roll.toml").read_text().replace(
        "max_deg = 135", 'max_deg = 200\nmode = "position"')
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    e = ei.value
    assert e.file == str(p) and e.key == "joints[1].max_deg"
    assert str(e).startswith(f"{p}: joints[1].max_deg: ")
    assert "179.912" in str(e) and "extended" in str(e)


# --------------------------------------------------------------------------- every kind of error

Mut = Callable[[dict[str, Any]], None]


def _set(path: str, value: Any) -> Mut:
    def f(d: dict[str, Any]) -> None:
        cur: Any = d
        parts = path.replace("]", "").replace("[", ".").split(".")
        for k in parts[:-1]:
            cur = cur[int(k)] if k.isdigit() else cur[k]
        last = parts[-1]
        if value is _DEL:
            del cur[int(last) if last.isdigit() else last]
        elif isinstance(cur, list):
            cur[int(last)] = value
        else:
            cur[last] = value
    return f


_DEL = object()

CASES: list[tuple[str, Mut, str, str]] = [
    # (id, mutation, key in the error, text that says what is allowed)
    ("unknown-top", _set("colour", "red"), "colour", "unknown key; allowed here"),
    ("unknown-joint", _set("joints[0].speed", 3), "joints[0].speed", "allowed here: "),
    ("unknown-bus", _set("bus.parity", "none"), "bus.parity", "unknown key"),
    ("unknown-gimbal", _set("gimbal.colour", "red"), "gimbal.colour", "unknown key"),
    ("missing-gimbal", _set("gimbal", _DEL), "gimbal", "missing key"),
    ("missing-name", _set("gimbal.name", _DEL), "gimbal.name", "missing key (a string required)"),
    ("missing-joints", _set("joints", _DEL), "joints", "missing key"),
    ("missing-min", _set("joints[1].min_deg", _DEL), "joints[1].min_deg", "missing key (a number required)"),
    ("missing-vel", _set("joints[2].max_velocity_deg_s", _DEL), "joints[2].max_velocity_deg_s", "missing"),
    ("missing-axis", _set("joints[0].axis", _DEL), "joints[0].axis", "missing key"),
    ("type-id", _set("joints[0].id", "1"), "joints[0].id", "expected an integer"),
    ("type-id-bool", _set("joints[0].id", True), "joints[0].id", "expected an integer"),
    ("type-min", _set("joints[0].min_deg", "-540"), "joints[0].min_deg", "expected a number"),
    ("type-direction", _set("joints[0].direction", 1.0), "joints[0].direction", "expected an integer"),
    ("type-rate", _set("bus.rate_hz", "fast"), "bus.rate_hz", "expected a number"),
    ("type-bus", _set("bus", 3), "bus", "expected a [bus] table"),
    ("type-joints", _set("joints", {"a": 1}), "joints", "array of three"),
    ("type-joint-entry", _set("joints[1]", 5), "joints[1]", "expected a table"),
    ("type-orientation", _set("orientations.home", 3), "orientations.home", "expected a table"),
    ("nan", _set("joints[0].max_velocity_deg_s", math.nan), "joints[0].max_velocity_deg_s", "finite"),
    ("min-ge-max", _set("joints[2].min_deg", 90), "joints[2].min_deg", "must be below max_deg"),
    ("position-mode-limit", lambda d: d["joints"][2].update(max_deg=180, mode="position"), "joints[2].max_deg",
     "position mode allows -180.000 <= angle <= 179.912"),
    ("position-mode-explicit", lambda d: d["joints"][0].update(mode="position"), "joints[0].max_deg",
     "position mode allows"),
    ("extended-limit", _set("joints[0].max_deg", 100000), "joints[0].max_deg",
     "extended position mode allows"),
    ("mode-name", _set("joints[0].mode", "wheel"), "joints[0].mode", 'expected "position" or "extended"'),
    ("servo", _set("joints[0].servo", "AX-12"), "joints[0].servo", "known: XM430-W350"),
    ("axis", _set("joints[0].axis", "w"), "joints[0].axis", "expected one of x, y, z"),
    ("direction", _set("joints[0].direction", 0), "joints[0].direction", "expected 1 or -1"),
    ("id-range", _set("joints[0].id", 253), "joints[0].id", "0..252"),
    ("name", _set("joints[0].name", "yaw axis"), "joints[0].name", "identifier"),
    ("zero-range", _set("joints[0].zero_deg", 400), "joints[0].zero_deg", "-360..360"),
    ("velocity-servo", _set("joints[1].max_velocity_deg_s", 400), "joints[1].max_velocity_deg_s",
     "no-load speed"),
    ("velocity-zero", _set("joints[1].max_velocity_deg_s", 0), "joints[1].max_velocity_deg_s", "must be in (0"),
    ("acceleration", _set("joints[1].max_acceleration_deg_s2", -1), "joints[1].max_acceleration_deg_s2",
     "must be in (0, 100000]"),
    ("two-joints", lambda d: d["joints"].pop(), "joints", "exactly 3 joints"),
    ("same-axis", _set("joints[1].axis", "z"), "joints[1].axis", "cannot share an axis"),
    ("dup-id", _set("joints[2].id", 1), "joints[2].id", "duplicate joint id"),
    ("dup-name", _set("joints[2].name", "yaw"), "joints[2].name", "duplicate joint name"),
    ("baud", _set("bus.baud", 12345), "bus.baud", "expected one of 9600"),
    ("rate", _set("bus.rate_hz", 5000), "bus.rate_hz", "10..2000 Hz"),
    ("latency", _set("bus.latency_timer_ms", 0), "bus.latency_timer_ms", "1..16"),
    ("watchdog", _set("bus.watchdog_ms", 5), "bus.watchdog_ms", "0 (off) or 20..2540"),
    ("stop", _set("stop.on_exit", "explode"), "stop.on_exit", "torque_off, hold, park"),
    ("stop-park", lambda d: (d["stop"].update(on_exit="park"), d["orientations"].pop("park")),
     "stop.on_exit", "needs an [orientations.park]"),
    ("orientation-kind", _set("orientations.home.quat", [1, 0, 0, 0]), "orientations.home.quat",
     "exactly one of"),
    ("orientation-norm", lambda d: d["orientations"].update(home={"quat": [1, 1, 0, 0]}),
     "orientations.home.quat", "norm"),
    ("orientation-len", lambda d: d["orientations"].update(home={"quat": [1, 0, 0]}),
     "orientations.home.quat", "array of 4 numbers"),
    ("orientation-seq", _set("orientations.home.euler", "ZZY"), "orientations.home.euler", "Euler sequence"),
    ("park-limits", _set("orientations.park.joints_deg", [0, 150, 0]), "orientations.park.joints_deg",
     "outside its limits"),
]


@pytest.mark.parametrize("mutate,key,allowed", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_every_error_names_the_key_and_what_is_allowed(mutate, key, allowed):
    d = copy.deepcopy(base())
    mutate(d)
    with pytest.raises(ConfigError) as ei:
        parse_config(d, "my.toml")
    e = ei.value
    assert e.key == key, str(e)
    assert e.file == "my.toml"
    assert str(e).startswith(f"my.toml: {key}: "), str(e)
    assert allowed in str(e), str(e)


def test_the_base_document_is_valid():   # the cases above fail only for their mutation
    parse_config(copy.deepcopy(base()), "my.toml")


def test_unreachable_named_orientation_is_refused_by_load_gimbal(tmp_path):
    """Reachability needs the kinematics: load_config is data only, load_gimbal checks it."""
    from gimbalctl.kinematics import Gimbal, load_gimbal
    d = copy.deepcopy(base())
    d["orientations"].update(home={"euler": "ZYX", "deg": [0, -80, 0]})   # pitch limit is −45°
    cfg = parse_config(d, "my.toml")                                     # the data is well formed
    for build in (lambda: load_gimbal(cfg), lambda: Gimbal.from_config(cfg)):
        with pytest.raises(ConfigError) as ei:
            build()
        e = ei.value
        assert e.key == "orientations.home" and e.file == "my.toml", str(e)
        assert str(e).startswith("my.toml: orientations.home: "), str(e)
        assert "out of reach" in str(e) and "pitch" in str(e), str(e)
    p = tmp_path / "far.toml"
    p.write_text((CONFIGS / "yaw-pitch-roll.toml").read_text().replace(
        "[orientations.home]", "[orientations.far]\neuler = \"ZYX\"\ndeg = [0, -80, 0]\n\n[orientations.home]", 1))
    assert "far" in load_config(p).orientations
    with pytest.raises(ConfigError, match=r"orientations\.far: orientation is out of reach"):
        load_gimbal(p)
    cfg, g = load_gimbal(None)
    assert cfg.source == str(default_config_path()) and g.config is cfg


def test_multi_turn_and_modes():
    d = base()
    d["joints"][0].update(min_deg=-1000.0, max_deg=1000.0)
    cfg = parse_config(d)
    assert cfg.joints[0].mode == 4 and cfg.joints[0].max == pytest.approx(1000 * D)
    d = base()
    d["joints"][2].update(min_deg=-180.0, max_deg=179.9)
    assert parse_config(d).joints[2].mode == 3
    d["joints"][2].update(mode="extended")
    assert parse_config(d).joints[2].mode == 4
    lo, hi = C.EXTENDED_RANGE_DEG
    d["joints"][0].update(min_deg=lo, max_deg=hi)
    assert parse_config(d).joints[0].max == pytest.approx(hi * D)


def test_optional_tables_have_defaults():
    d = base()
    for k in ("bus", "stop", "orientations"):
        del d[k]
    cfg = parse_config(d)
    assert cfg.bus == C.BusConfig() and cfg.stop == "torque_off" and dict(cfg.orientations) == {}
    assert cfg.joints[0].direction == 1 and cfg.joints[0].zero == 0.0


def test_direction_and_zero_offset_reach_the_kinematics():
    from gimbalctl.kinematics import Gimbal
    d = base()
    d["joints"][1].update(direction=-1, zero_deg=10.0, min_deg=-135.0, max_deg=45.0)
    del d["orientations"]["park"]
    cfg = parse_config(d)
    g = Gimbal.from_config(cfg)
    assert g.directions == (1, -1, 1) and g.zeros[1] == pytest.approx(10 * D)
    import numpy as np
    from gimbalctl import so3
    # servo angle q1 = 10° − pitch: a 30° pitch is q1 = −20°
    q = g.solve(so3.euler_to_matrix([0, 30 * D, 0], "ZYX"), [0, 0, 0])
    assert np.allclose(q, [0, -20 * D, 0], atol=1e-12)


# --------------------------------------------------------------------------- long values are quoted briefly

HUGE = "x" * 500_000

LONG_VALUES: list[tuple[str, Mut, str, str]] = [
    # (id, mutation, key in the error, text that says what is wrong)
    ("axis", _set("joints[0].axis", HUGE), "joints[0].axis", "expected one of x, y, z, got 'xxx"),
    ("servo", _set("joints[0].servo", HUGE), "joints[0].servo", "unknown servo model 'xxx"),
    ("name", _set("joints[0].name", "a b" + HUGE), "joints[0].name", "expected an identifier"),
    ("mode", _set("joints[0].mode", HUGE), "joints[0].mode", 'expected "position" or "extended"'),
    ("stop", _set("stop.on_exit", HUGE), "stop.on_exit", "expected one of torque_off"),
    ("type-str", _set("joints[0].id", HUGE), "joints[0].id", "expected an integer, got str 'xxx"),
    ("type-list", _set("joints[0].axis", [HUGE] * 1000), "joints[0].axis", "expected a string, got list"),
    ("type-number", _set("bus.rate_hz", HUGE), "bus.rate_hz", "expected a number, got str"),
    ("numbers-len", _set("orientations.park.joints_deg", list(range(100_000))), "orientations.park.joints_deg",
     "expected an array of 3 numbers, got [0, 1, 2"),
    ("numbers-type", _set("orientations.park.joints_deg", [0, 0, HUGE]), "orientations.park.joints_deg",
     "expected an array of 3 numbers"),
    ("euler", lambda d: d["orientations"].update(home={"euler": HUGE, "deg": [0, 0, 0]}),
     "orientations.home.euler", "unknown Euler sequence 'xxx"),
    ("unknown-key", _set("bus." + HUGE, 1), f"bus.{HUGE[:60]!r}…(500000 bytes)", "unknown key"),
    ("dup-name", lambda d: [j.update(name="n" * 100_000) for j in d["joints"][1:]], "joints[2].name",
     "duplicate joint name 'nnn"),
]


@pytest.mark.parametrize("mutate,key,fragment", [c[1:] for c in LONG_VALUES], ids=[c[0] for c in LONG_VALUES])
def test_a_huge_value_is_quoted_by_an_excerpt(mutate, key, fragment):
    """A 500 KB value comes back as a message of a few hundred characters: the key, what is wrong,
    and a short excerpt of the value (with its size)."""
    d = copy.deepcopy(base())
    mutate(d)
    with pytest.raises(ConfigError) as ei:
        parse_config(d, "my.toml")
    e = ei.value
    assert e.key == key, str(e)[:300]
    assert fragment in str(e), str(e)[:300]
    assert len(str(e)) < 400, str(e)[:300]


def test_short_values_are_quoted_as_before():
    d = copy.deepcopy(base())
    d["joints"][0]["axis"] = "w\n"
    with pytest.raises(ConfigError, match=r"joints\[0\].axis: expected one of x, y, z, got 'w\\n'$"):
        parse_config(d, "my.toml")
    d = copy.deepcopy(base())
    d["joints"][0]["id"] = True
    with pytest.raises(ConfigError, match=r"expected an integer, got True$"):
        parse_config(d, "my.toml")
    with pytest.raises(ConfigError) as ei:
        parse_config(copy.deepcopy(base()), "my.toml").joint("t" * 100_000)
    assert len(str(ei.value)) < 200 and "(100000 bytes)" in str(ei.value)
