"""Recordings: header with units, rows flushed, read back, plotted; malformed recordings refused with a line."""
import math

import numpy as np
import pytest

from gimbalctl.errors import TrajectoryError
from gimbalctl.telemetry import Recorder, plot_recording, read_recording


def _write(path, n=50, fail_at=None):
    with Recorder(path, ["yaw", "pitch", "roll"], meta={"trajectory": "x.csv"}, flush_every=7) as rec:
        for i in range(n):
            if fail_at is not None and i == fail_at:
                raise RuntimeError("boom")
            t = i * 0.005
            rec.record(t, (1, 0, 0, 0), (0.1 * t, 0.2, -0.3), (0.1 * t - 0.01, 0.2, -0.3), (0.1, 0, 0),
                       math.radians(0.5), 1e-4, i % 10 == 0)


def test_round_trip(tmp_path):
    p = tmp_path / "rec.csv"
    _write(p)
    r = read_recording(p)
    assert len(r) == 50
    assert r.joint_names == ["yaw", "pitch", "roll"]
    np.testing.assert_allclose(r["cmd_pitch_deg"], math.degrees(0.2), atol=1e-4)
    np.testing.assert_allclose(r["err_deg"], 0.5, atol=1e-4)
    assert r["overrun"].sum() == 5
    assert r.meta["trajectory"] == "x.csv"
    text = p.read_text()
    assert "# units:" in text and "deg/s" in text


def test_flushed_when_the_run_fails(tmp_path):
    p = tmp_path / "rec.csv"
    with pytest.raises(RuntimeError):
        _write(p, fail_at=23)
    assert len(read_recording(p)) == 23


def test_plot_writes_png(tmp_path):
    p = tmp_path / "rec.csv"
    _write(p)
    out = plot_recording(read_recording(p), tmp_path / "rec.png", limits_deg_s=[240, 240, 240])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_malformed_recording_names_line(tmp_path):
    p = tmp_path / "rec.csv"
    _write(p, n=5)
    lines = p.read_text().splitlines()
    lines[-2] = lines[-2].replace(",", ";", 3)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryError) as e:
        read_recording(p)
    assert e.value.line == len(lines) - 1


def test_not_a_recording(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n")
    with pytest.raises(TrajectoryError, match="not a gimbalctl recording"):
        read_recording(p)


def test_demo_plot_finds_the_stateless_jump_and_the_lock_band(tmp_path):
    """The demo's point, as data: on lock-pass the stateless Euler decomposition (scipy's as_euler numbers)
    jumps by ~180° at the lock (t ≈ 4 s of trajectory), while the recorded commands stay continuous; the
    plot shades the lock passage and still renders."""
    import math

    import numpy as np

    from gimbalctl.cli import main
    from gimbalctl.kinematics import load_gimbal
    from gimbalctl.telemetry import plot_recording, read_recording, stateless_jump

    from conftest import TRAJECTORIES

    rec_path = tmp_path / "d.csv"
    assert main(["play", str(TRAJECTORIES / "lock-pass.csv"), "--record", str(rec_path)]) == 0
    rec = read_recording(rec_path)
    _, gimbal = load_gimbal(None)
    t, jump, _ = stateless_jump(rec, gimbal)
    assert 150 < jump <= 360 and 3.5 < t < 5.0
    cmd = np.column_stack([rec[f"cmd_{n}_deg"] for n in rec.joint_names])
    assert np.abs(np.diff(cmd, axis=0)).max() < 2.0                    # the commanded joints never jump
    near = np.degrees(gimbal.singularity_distance(np.radians(cmd))) < 5.0
    assert near.any()                                                    # a lock passage to shade
    out = plot_recording(rec, tmp_path / "d.png", limits_deg_s=[240.0] * 3, gimbal=gimbal)
    assert out.read_bytes()[:4] == b"\x89PNG"
