"""Stabilisation from the API (Session.stabilise, a stabilised LiveHandle fed like MAVLink feeds it),
the [stabilise] config section and the per-axis modes through the CLI."""
from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np
import pytest

import gimbalctl
from gimbalctl import stabilise as S
from gimbalctl.base_attitude import BaseSample, PushedBase
from gimbalctl.cli import main
from gimbalctl.config import load_config, parse_config
from gimbalctl.errors import ConfigError, InputError
from gimbalctl.so3 import scalar
from gimbalctl.stabilise_modes import AxisMode, Modes
from gimbalctl.telemetry import read_recording

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "yaw-pitch-roll.toml"
D = math.pi / 180


def zyx(y: float, p: float, r: float):
    return scalar.euler_to_quat((y * D, p * D, r * D), "ZYX")


def base_file(tmp_path: Path, rows, name: str = "b.csv") -> Path:
    p = tmp_path / name
    p.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n" + "".join(f"{t},{y},{pi},{r}\n" for t, y, pi, r in rows))
    return p


class Watch:
    """on_cycle: wait (on an event) until a condition holds."""

    def __init__(self):
        self.cond, self.ev, self.hooks = None, threading.Event(), []

    def __call__(self, c):
        for h in self.hooks:
            h(c)
        if self.cond is not None and self.cond(c):
            self.ev.set()

    def wait_for(self, cond, timeout=60.0):
        self.ev.clear()
        self.cond = cond
        try:
            assert self.ev.wait(timeout), "the loop never met the condition"
        finally:
            self.cond = None


def test_session_stabilise_on_a_moving_simulated_base(tmp_path):
    f = base_file(tmp_path, [(0, 0, 0, 0), (0.5, 15, 6, -8), (1.0, 30, -6, 8), (1.5, 35, 0, 0)])
    rec = tmp_path / "s.csv"
    stats = S.StabiliseStats()
    with gimbalctl.connect(f"sim://?base={f}", CONFIG, record=rec, stop="hold") as g:
        assert g.base is g.bus.base_source() and g.base is not None
        mv = g.stabilise(euler=(0, -10, 0), seq="ZYX", degrees=True, duration=1.5, stats=stats)
    assert mv.ok and mv.what == "stabilise" and mv.rms_error_deg < 0.6
    assert stats.locked > 200 and stats.earth_rms_deg == pytest.approx(mv.rms_error_deg, rel=1e-6)
    r = read_recording(rec)
    assert "earth_qw" in r.columns and np.isfinite(r["earth_err_deg"]).sum() > 250


def test_session_stabilise_needs_a_base():
    with gimbalctl.connect("sim://", CONFIG) as g:
        assert g.base is None
        with pytest.raises(InputError, match="no base attitude source"):
            g.stabilise(duration=1)


def test_live_handle_earth_targets_frames_and_modes_on_the_sim_imu(tmp_path):
    f = base_file(tmp_path, [(0, 0, 0, 0), (1.0, 20, 5, -5), (3.0, 40, -5, 5), (30, 40, 0, 0)])
    w = Watch()
    with gimbalctl.connect(f"sim://?base={f}", CONFIG, on_cycle=w, stop="hold") as g:
        with g.live(base=True) as h:
            h.set_euler((0, -20, 0), "ZYX", degrees=True)              # earth frame: 20° above the horizon
            w.wait_for(lambda c: h.stats is not None and h.stats.locked > 60 and h.stats.earth_errors[-1] < 1.0)
            est = h.earth_quat()                                       # base attitude · fk(measured)
            assert abs(scalar.quat_to_euler(est, "ZYX")[1] / D + 20) < 1.5
            h.set(zyx(10, 0, 0), frame="base")                         # relative to the mount
            w.wait_for(lambda c: abs(c.measured[0] - 10 * D) < 0.5 * D and abs(c.measured[1]) < 0.5 * D)
            h.set_modes(Modes(yaw=AxisMode("vehicle")))
            h.set(zyx(0, 0, 0))                                        # earth level, heading with the vehicle
            w.wait_for(lambda c: abs(c.measured[0]) < 0.5 * D)         # yaw joint 0: the heading is the base's
            with pytest.raises(InputError, match="frame"):
                h.set(zyx(0, 0, 0), frame="sky")
            m = h.stop()
    assert m.ok and h.stats.locked + h.stats.saturated > 150
    with gimbalctl.connect("sim://", CONFIG) as g, g.live() as h:
        with pytest.raises(InputError, match="needs a base attitude source"):
            h.set(zyx(0, 0, 0), frame="earth")


def test_live_handle_with_a_pushed_base_stale_and_back():
    """A PushedBase fed as MAVLink's reader feeds it; the feed stops (stale: hold, said once) and resumes."""
    said: list[str] = []
    src = PushedBase()
    w = Watch()
    feeding = threading.Event()
    feeding.set()
    with gimbalctl.connect("sim://", CONFIG, on_cycle=w, stop="hold") as g:
        clock = g.controller.clock

        def feed(c):
            if feeding.is_set():
                src.push(BaseSample(clock.now(), zyx(25, 0, 0), (0.0, 0.0, 0.0)))
        w.hooks.append(feed)
        feed(None)
        with g.live(base=src, options=S.StabiliseOptions(timeout=0.05), say=said.append) as h:
            h.set(zyx(0, 0, 0))                    # earth: north, level → the yaw joint at −25°
            w.wait_for(lambda c: abs(c.measured[0] + 25 * D) < 0.5 * D)
            feeding.clear()
            w.wait_for(lambda c: h.stats.stale > 20)
            held = h.read().joints_deg
            feeding.set()
            w.wait_for(lambda c: h.stats.locked > 0 and len(said) >= 2)
            m = h.stop()
    assert m.ok and held[0] == pytest.approx(-25, abs=1.0)
    assert len([s for s in said if "stale" in s]) == 1 and "back after" in said[1]


# --------------------------------------------------------------------------- the config section

def _cfg_with(extra: str):
    import tomllib
    text = CONFIG.read_text() + "\n[stabilise]\n" + extra
    return parse_config(tomllib.loads(text), "g.toml")


def test_config_stabilise_section():
    c = _cfg_with('timeout_ms = 50\non_stale = "neutral"\nyaw = "follow"\nfollow_speed = 3\n'
                  'yaw_deadband_deg = 4\nroll = "follow"\nroll_expo = 0.5\nintegral = 5\n').stabilise
    assert c.integral == 5 and S.StabiliseOptions.from_config(c).integral == 5
    assert (c.timeout, c.on_stale, c.yaw.mode, c.yaw.follow_speed, c.roll.expo) == (0.05, "neutral", "follow", 3, 0.5)
    assert c.yaw.deadband == pytest.approx(4 * D) and c.pitch.mode == "lock" and c.roll.follow_speed == 3
    m = Modes.from_config(c)
    assert [a.mode for a in m.axes] == ["follow", "lock", "follow"]
    assert S.StabiliseOptions.from_config(c, timeout=None).timeout == 0.05
    assert load_config(CONFIG).stabilise.yaw.mode == "lock"          # default: all locked


@pytest.mark.parametrize("extra, key, msg", [
    ('pitch = "vehicle"\n', "stabilise.pitch", "lock, follow"),
    ('timeout_ms = 0\n', "stabilise.timeout_ms", "1..10000"),
    ('yaw_expo = 2\n', "stabilise.yaw_expo", "0..1"),
    ('on_stale = "drift"\n', "stabilise.on_stale", "hold"),
    ('wobble = 1\n', "stabilise.wobble", "unknown key"),
    ('integral = -1\n', "stabilise.integral", "0..50"),
])
def test_config_stabilise_errors_name_file_and_key(extra, key, msg):
    with pytest.raises(ConfigError) as e:
        _cfg_with(extra)
    assert "g.toml" in str(e.value) and key in str(e.value) and msg in str(e.value)


# --------------------------------------------------------------------------- modes through the CLI

@pytest.mark.parametrize("modes, yaw_end", [
    ([], -40.0),                                                     # locked: the yaw joint undoes the turn
    (["--modes", "yaw=vehicle"], 0.0),                               # heading with the vehicle
    (["--modes", "yaw=follow", "--follow-speed", "40", "--deadband", "5"], -5.0),   # 5° behind: the dead band
])
def test_cli_yaw_modes_hand_derived(tmp_path, capsys, modes, yaw_end):
    ramp = [(0.1 * k, 40 * (lambda s: s ** 3 * (10 - 15 * s + 6 * s * s))(k / 10), 0, 0) for k in range(11)]
    f = base_file(tmp_path, ramp + [(1.5, 40, 0, 0), (2.0, 40, 0, 0)])     # a smooth 40° turn, no overshoot
    rec = tmp_path / "m.csv"
    assert main(["stabilise", "--base", str(f), "--record", str(rec), "--no-progress", *modes]) == 0, \
        capsys.readouterr()
    r = read_recording(rec)
    locked = np.isin(r["stab_state"], (0, 1))
    assert r["cmd_yaw_deg"][locked][-1] == pytest.approx(yaw_end, abs=0.3)
    assert r.meta["modes"].startswith("Modes(yaw=")


# --------------------------------------------------------------------------- rate targets

def test_rate_targets_integrate_within_the_limits(tmp_path):
    """A yaw rate of 60°/s about E's z turns the earth target at 60°/s; a pitch rate into the pitch
    limit (−45°) stops the target there (it waits where the camera is: no windup), and the opposite
    rate moves it away at once."""
    src = PushedBase()
    w = Watch()
    rec = tmp_path / "r.csv"
    with gimbalctl.connect("sim://", CONFIG, on_cycle=w, stop="hold", base=src, record=rec) as g:
        clock = g.controller.clock
        w.hooks.append(lambda c: src.push(BaseSample(clock.now(), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))))
        src.push(BaseSample(clock.now(), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        with g.live(base=True, timeout=5) as h:
            h.set_rate((0, 0, 60), degrees=True)
            w.wait_for(lambda c: c.commanded[0] > 40 * D)
            h.set_rate((0, -90, 0), degrees=True, frame="base")        # nose up, into the −45° limit
            w.wait_for(lambda c: h.stats.saturated > 60 and c.commanded[1] < -44 * D)
            h.set_rate((0, 90, 0), degrees=True, frame="base")
            # (the command runs ahead of the target by the lead and the integral against the droop)
            w.wait_for(lambda c: c.commanded[1] > -28 * D)
            h.stop()
    r = read_recording(rec)
    tq = np.column_stack([r[f"target_earth_q{c}"] for c in "wxyz"])
    ok = np.isfinite(tq).all(axis=1)
    t, e = r["t_s"][ok], np.array([scalar.quat_to_euler(tuple(q), "ZYX") for q in tq[ok]]) / D
    turning = (e[:, 1] > -1) & (e[:, 0] > 15) & (e[:, 0] < 38)
    slope = np.polyfit(t[turning], e[turning, 0], 1)[0]
    assert slope == pytest.approx(60, rel=0.03)
    assert e[:, 1].min() > -45 - 3                       # never wound far past the limit
    k = int(np.argmax(e[:, 1] < -44))                    # at the limit …
    back = np.argmax((t > t[k]) & (np.gradient(e[:, 1], t) > 30))
    assert e[back:, 1].max() > -30                        # … and away again, no windup to unwind
    assert h.rates_received == 3


def test_rate_lines_of_track():
    from gimbalctl.base_sources import RateTarget
    from gimbalctl.commands.stabilise import _EarthLines

    class H:
        commanded = (1.0, 0.0, 0.0, 0.0)
    lines = _EarthLines(H())
    r = lines.parse_line('{"rate": [0, 0, 30], "degrees": true, "frame": "base"}')
    assert isinstance(r, RateTarget) and r.frame == "base" and r.rate[2] == pytest.approx(30 * D)
    assert lines.parse_line('{"q": [1, 0, 0, 0]}') == (1.0, 0.0, 0.0, 0.0)
    for bad, msg in (('{"rate": [0, 0]}', "3 numbers"), ('{"rate": [0, 0, 1], "frame": "sky"}', "frame"),
                     ('{"rate": [0, 0, 99]}', "±20"), ('{"rate": [0, 0, 1], "spin": 1}', "unknown key")):
        with pytest.raises(InputError, match=msg):
            lines.parse_line(bad)
