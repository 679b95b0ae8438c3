"""Property test of the goal limits (issue 19): random keyframe files, biased towards the limits
(angles at and just inside the joint limits, the gimbal lock, fast segments, tiny and huge
durations), are played on sim:// through the CLI with ``--record``, with and without the lead,
from ``--start-at``, faster or slower (``--rate-scale``) and with ``--retime``.

Whatever the file: every goal in the recording is inside the position limits, and its finite
differences at the control rate stay within the velocity and acceleration limits (to the
recording's rounding); a file the check refuses exits 2 without a recording, and one it accepts
plays. Hypothesis, derandomised: the same examples every run. ``make soak`` runs many more
(``GIMBALCTL_LIMIT_EXAMPLES``)."""
from __future__ import annotations

import contextlib
import io
import itertools
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings, strategies as st

from gimbalctl.cli import main
from gimbalctl.config import load_config
from gimbalctl.telemetry import read_recording

from conftest import CONFIGS

#: examples per run: few in `make test`, many in `make soak`
EXAMPLES = int(os.environ.get("GIMBALCTL_LIMIT_EXAMPLES", "100"))
SOAK = EXAMPLES > 200          # the soak also plays segments up to 60 s long (12 s otherwise)
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.large_base_example])

# config name → Euler sequence of its joints (the file's angles are then near-joint angles)
CONFIG_SEQ = {"yaw-pitch-roll": "ZYX", "yaw-roll-pitch": "ZXY", "yaw-pitch-roll-xl430": "ZYX"}
CFGS = {name: load_config(CONFIGS / f"{name}.toml") for name in CONFIG_SEQ}
# the angle of the second Euler axis at gimbal lock, per config
LOCK_DEG = {"yaw-pitch-roll": 90.0, "yaw-roll-pitch": 90.0, "yaw-pitch-roll-xl430": 90.0}
MODES = {
    "default": [],
    "off": ["--lead", "off"],
    "start": [],               # + --start-at
    "start_off": ["--lead", "off"],
    "scale": [],               # + --rate-scale
    "retime": ["--retime"],
    "retime_start": ["--retime"],
    "retime_scale_off": ["--retime", "--lead", "off"],
    "rate": [],                # + --rate (another control rate)
    "retime_rate_start": ["--retime"],
}
# the recording holds goals to 1e-5 deg: what that rounding can add to a difference quotient
QUANT_DEG = 1e-5


@dataclass(frozen=True)
class Case:
    config: str
    angles: tuple[tuple[float, float, float], ...]     # keyframe Euler angles, deg
    gaps: tuple[float, ...]                             # s between keyframes
    mode: str
    start_frac: float = 0.0
    rate_scale: float = 1.0
    rate: float = 200.0

    def text(self) -> str:
        t = [0.0, *itertools.accumulate(self.gaps)]
        rows = [f"{ti!r},{a!r},{b!r},{c!r}" for ti, (a, b, c) in zip(t, self.angles)]
        return f"# euler: {CONFIG_SEQ[self.config]}\nt,e1_deg,e2_deg,e3_deg\n" + "\n".join(rows) + "\n"

    @property
    def duration(self) -> float:
        return float(sum(self.gaps))

    def args(self) -> list[str]:
        out = ["--config", self.config, *MODES[self.mode]]
        if "start" in self.mode:
            out += ["--start-at", repr(self.start_frac * self.duration)]
        if "scale" in self.mode:
            out += ["--rate-scale", repr(self.rate_scale)]
        if "rate" in self.mode.split("_"):
            out += ["--rate", repr(self.rate)]
        return out


@st.composite
def _keyframe(draw: st.DrawFn, lims: list[tuple[float, float]], lock: float) -> tuple[float, float, float]:
    """Euler angles (deg) of one keyframe: well inside the limits, except (more often than not) one
    joint, which goes just inside a limit, to the limit, near the lock (the second joint) or, now and
    then, just past a limit (out of reach: refused)."""
    a = [draw(st.floats(0.5 * lo, 0.5 * hi)) for lo, hi in lims]
    k = draw(st.integers(0, 2))
    lo, hi = lims[k]
    kind = draw(st.integers(0, 27))              # 17 … 27: all well inside
    if kind < 8:
        a[k] = draw(st.one_of(st.floats(lo + 0.5, lo + 6), st.floats(hi - 6, hi - 0.5)))
    elif kind < 11:
        a[k] = draw(st.sampled_from([lo + 0.01, hi - 0.01]))
    elif kind < 16:
        a[1] = draw(st.one_of(st.floats(lock - 3, lock + 3), st.sampled_from([lock, lock - 0.5, lock + 0.5])))
    elif kind < 17:
        a[k] = draw(st.one_of(st.floats(lo - 3, lo - 0.1), st.floats(hi + 0.1, hi + 3)))
    return (a[0], a[1], a[2])


def _gap() -> st.SearchStrategy[float]:
    """A keyframe gap (s): below a cycle, about a cycle, fast, ordinary or long."""
    long_max = 60.0 if SOAK else 12.0
    return st.one_of(
        st.sampled_from([4e-12, 1e-9, 1e-6, 1e-3, 0.004, 0.005, 0.006]),   # below and about a cycle
        st.floats(1e-12, 1e-3),
        st.floats(0.005, 0.3),                                             # fast segments
        st.floats(0.3, 3.0),
        st.floats(3.0, long_max),
    )


@st.composite
def _gaps(draw: st.DrawFn, n: int) -> tuple[float, ...]:
    """n gaps of one kind (±30 %), now and then one of another kind (a spline over very uneven
    gaps swings far past its keyframes), rarely one huge (refused for its size)."""
    base = draw(_gap())
    gaps = [base * draw(st.floats(0.7, 1.3)) for _ in range(n)]
    if n and draw(st.integers(0, 4)) == 3:
        gaps[draw(st.integers(0, n - 1))] = draw(_gap())
    if n and draw(st.integers(0, 39)) == 17:        # (not 0: hypothesis favours the small end)
        gaps[-1] = draw(st.floats(1e5, 1e7))
    return tuple(gaps)


@st.composite
def cases(draw: st.DrawFn) -> Case:
    name = draw(st.sampled_from(sorted(CONFIG_SEQ)))
    cfg = CFGS[name]
    lims = [(math.degrees(j.min), math.degrees(j.max)) for j in cfg.joints]
    lims[0] = (max(lims[0][0], -180.0), min(lims[0][1], 180.0))     # a multi-turn yaw: Euler keeps ±180
    n = draw(st.integers(2, 4))
    angles = tuple(draw(_keyframe(lims, LOCK_DEG[name])) for _ in range(n))
    gaps = draw(_gaps(n - 1))
    mode = draw(st.sampled_from(sorted(MODES)))
    return Case(name, angles, gaps, mode, draw(st.floats(0.0, 1.0)), draw(st.sampled_from([0.3, 0.7, 1.6, 3.0])),
                draw(st.sampled_from([50.0, 100.0, 500.0])))   # (sim:// steps whole ms)


def _run(argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        rc = main(argv)
    return rc, out.getvalue()


def _assert_goals_within_limits(rec: Path, cfg, rate: float, what: str) -> None:
    r = read_recording(rec)
    assert np.allclose(np.diff(r["t_s"]), 1.0 / rate, atol=1e-6), f"{what}: one row per cycle"
    q = np.column_stack([r[f"cmd_{n}_deg"] for n in cfg.joint_names])     # deg
    lo = np.degrees([j.min for j in cfg.joints])
    hi = np.degrees([j.max for j in cfg.joints])
    vmax = np.degrees([j.max_velocity for j in cfg.joints])
    amax = np.degrees([j.max_acceleration for j in cfg.joints])
    assert (q >= lo - QUANT_DEG).all() and (q <= hi + QUANT_DEG).all(), f"{what}: goal outside the limits"
    v = np.diff(q, axis=0) * rate
    a = np.diff(v, axis=0) * rate
    vt, at = 2 * QUANT_DEG * rate, 4 * QUANT_DEG * rate ** 2
    bad_v = np.abs(v) > vmax * (1 + 1e-6) + vt
    bad_a = np.abs(a) > amax * (1 + 1e-6) + at
    assert not bad_v.any(), (f"{what}: goal velocity {np.abs(v).max(axis=0)} deg/s over {vmax} at rows "
                             f"{np.flatnonzero(bad_v.any(axis=1))[:5]}")
    assert not bad_a.any(), (f"{what}: goal acceleration {np.abs(a).max(axis=0)} deg/s² over {amax} at rows "
                             f"{np.flatnonzero(bad_a.any(axis=1))[:5]}")


_COUNTER = itertools.count()

TINY = Case("yaw-pitch-roll", ((0, 0, 0), (180, 0, 0)), (4e-12,), "default")
FASTYAW = Case("yaw-pitch-roll", ((0, 0, 0), (200, 0, 0)), (1.5,), "start", start_frac=0.5)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("limits")


@SETTINGS
@given(case=cases())
@example(case=TINY)
@example(case=Case("yaw-pitch-roll", ((0, 0, 0), (180, 0, 0)), (4e-12,), "retime"))
@example(case=FASTYAW)
@example(case=Case("yaw-pitch-roll", ((0, 0, 0), (200, 0, 0)), (1.5,), "retime_start", start_frac=0.5))
@example(case=Case("yaw-pitch-roll", ((0, 0, 1), (0, 130, 1)), (1.0,), "retime"))           # keyhole, lead
@example(case=Case("yaw-roll-pitch", ((0, 0, 0), (170, 0, 0), (-170, 0, 0)), (0.8, 0.8), "scale",
                   rate_scale=1.6))
@example(case=Case("yaw-pitch-roll", ((1.75, 90.0, 0.0), (0.0, 1.75, -22.07), (175.96, 28.38, -39.57)),
                   (0.1958, 0.2797), "retime"))        # leaves the exact lock turning: a retime of 3.7 GB, now refused
def test_no_goal_exceeds_the_limits(case: Case, scratch: Path) -> None:
    i = next(_COUNTER)
    traj = scratch / f"k{i}.csv"
    traj.write_text(case.text())
    rec = scratch / f"r{i}.csv"
    cfg = CFGS[case.config]
    retime = "retime" in case.mode
    check_args = [a for a in case.args() if a != "--retime"]
    rc_check, check_out = _run(["play", str(traj), *check_args, "--check-only"])
    assert rc_check in (0, 2, 3), check_out          # 3: not playable, 2: bad input
    rc, out = _run(["play", str(traj), *case.args(), "--record", str(rec), "--no-progress"])
    what = f"{case} ({out.strip().splitlines()[-1] if out.strip() else ''})"
    if rc != 0:
        assert rc == 2, what
        assert not rec.exists(), f"{what}: refused but left a recording"
        assert retime or rc_check in (2, 3), f"{what}: the check passed but play refused"
        event(f"{case.mode}: refused")
        return
    assert rc_check == 0 or retime, f"{what}: the check refused but play played"
    event(f"{case.mode}: played" + (" (retimed)" if rc_check == 3 else ""))
    _assert_goals_within_limits(rec, cfg, case.rate if "rate" in case.mode.split("_") else cfg.bus.rate_hz, what)
    rec.unlink()
