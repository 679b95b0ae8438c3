"""--smooth: the approximating C2 fit on SO(3) (gimbalctl.interpolate.smooth) stays within the
tolerance of every sample (property test), drops recorded jitter, and eases a recording that starts
or ends moving (gimbalctl.trajectory.recorded)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from gimbalctl import so3
from gimbalctl.cli import main
from gimbalctl.interpolate import Spline, quat_exp
from gimbalctl.interpolate.smooth import fit
from gimbalctl.trajectory import Trajectory, read_trajectory
from gimbalctl.trajectory.recorded import Preparation, ease_times


def _recording(seed: int, n: int, noise_deg: float, rate: float = 100.0, amp: float = 0.6):
    g = np.random.default_rng(seed)
    t = np.arange(n) / rate
    w = g.uniform(0.2, 1.5, 3)
    ph = g.uniform(0, 2 * np.pi, 3)
    r = amp * np.sin(np.outer(t, w) + ph)
    q = quat_exp(r)
    jitter = quat_exp(g.normal(scale=math.radians(noise_deg), size=(n, 3)))
    return t, so3.quat_multiply(q, jitter), q


def _angles(a, b) -> np.ndarray:
    """Oracle: scipy's angle of a⁻¹·b (degrees)."""
    ra = Rotation.from_quat(np.asarray(a)[:, [1, 2, 3, 0]])
    rb = Rotation.from_quat(np.asarray(b)[:, [1, 2, 3, 0]])
    return np.degrees((ra.inv() * rb).magnitude())


@settings(max_examples=12, derandomize=True, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 600), noise=st.floats(0.0, 0.3),
       tol=st.floats(0.02, 2.0), rate=st.sampled_from([30.0, 100.0, 400.0]))
def test_the_fit_is_within_the_tolerance_of_every_sample(seed, n, noise, tol, rate):
    t, q, _ = _recording(seed, n, noise, rate)
    f = fit(t, q, math.radians(tol))
    dev = _angles(f.spline.orientation(t), q)
    assert dev.max() <= tol * (1 + 1e-9)
    assert math.degrees(f.max_deviation) == pytest.approx(dev.max(), abs=1e-9)
    assert f.times[0] == t[0] and f.times[-1] == t[-1] and len(f.times) <= n
    assert np.all(np.isin(f.index, np.arange(n))) and np.array_equal(f.times, t[f.index])


def test_the_fit_drops_jitter_far_fewer_knots_and_small_accelerations():
    t, q, clean = _recording(3, 3000, 0.05)
    exact = Spline(t, q)
    f = fit(t, q, math.radians(0.3))
    assert len(f.times) < len(t) / 5
    inner = np.linspace(2.0, t[-1] - 2.0, 20000)          # away from the rest ends
    acc_fit = np.degrees(np.linalg.norm(f.spline.angular_acceleration(inner), axis=1)).max()
    acc_exact = np.degrees(np.linalg.norm(exact.angular_acceleration(inner), axis=1)).max()
    assert acc_fit < 100.0 < 10 * 100.0 < acc_exact        # jitter interpolated exactly: thousands of °/s²
    assert _angles(f.spline.orientation(t), clean).max() < 0.3      # closer to the true motion than the tol


def test_ease_times_start_and_end_at_rest_and_keep_the_middle():
    t = np.linspace(0.0, 10.0, 1001)
    e = ease_times(t, 1.0, 2.0)
    assert e[0] == 0.0 and e[-1] == pytest.approx(10.0 + 0.5 + 1.0)
    speed = np.gradient(t, e)                               # source time per new second
    assert speed[0] < 0.05 and speed[-1] < 0.05
    mid = (t > 1.0) & (t < 8.0)
    np.testing.assert_allclose(np.diff(e[mid]), 0.01, rtol=1e-9)


def test_smooth_option_reports_the_deviation_and_eases_a_moving_start(tmp_path, capsys):
    t, q, _ = _recording(5, 1500, 0.05)
    src = Trajectory(t, q)
    from gimbalctl.trajectory import write_trajectory
    p = tmp_path / "mocap.csv"
    write_trajectory(src, p)
    tr = read_trajectory(p, prepare=Preparation(smooth=math.radians(0.4)))
    assert len(tr) < 300 and tr.start == 0.0
    assert any(n.startswith("eased: the recording starts and ends moving") for n in tr.notes)
    assert any("smoothed within 0.4 deg: 1500 samples →" in n for n in tr.notes)
    assert tr.clock is not None and tr.clock[1][-1] == pytest.approx(t[-1])
    # the eased clock only slows the ends: the path is the smoothed one, within the tolerance
    src_times = np.interp(tr.times - tr.start, tr.clock[0], tr.clock[1])
    idx = np.rint(src_times * 100.0).astype(int)             # the knots sit on samples (100 Hz)
    np.testing.assert_allclose(t[idx], src_times, atol=1e-9)
    assert _angles(tr.quats, q[idx]).max() <= 0.4 * (1 + 1e-9)
    out = tmp_path / "s.csv"
    assert main(["convert", str(p), str(out), "--smooth", "0.4deg"]) == 0
    assert "smoothed within 0.4 deg: 1500 samples →" in capsys.readouterr().err
    assert len(read_trajectory(out)) == len(tr)
