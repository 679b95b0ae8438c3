"""Three CLI edges, through the real CLI (``gimbalctl.cli.main``): ``check --json`` with ``--follow``,
``--retime`` and ``--as-far-as-possible``; ``info`` on a gimbalctl recording (CSV and MCAP) while a ROS 2
bag still reads as a trajectory; and a ``play --follow`` recording's ``src_t_s`` kept within the file."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from gimbalctl.cli import main
from gimbalctl.telemetry import read_recording


def _swing(path: Path) -> Path:
    """2 s at 100 Hz: yaw 60·(1 − cos 3.5t)° (too fast near its end for the limits), pitch 10·t²°."""
    rows = ["t,qw,qx,qy,qz"]
    for i in range(201):
        t = i * 0.01
        yaw, pit = math.radians(60 * (1 - math.cos(3.5 * t))), math.radians(10 * t * t)
        cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pit / 2), math.sin(pit / 2)
        rows.append(f"{t:.3f},{cy * cp:.9f},{-sy * sp:.9f},{cy * sp:.9f},{sy * cp:.9f}")   # Rz(yaw)·Ry(pit)
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture(scope="module")
def swing(tmp_path_factory) -> Path:
    return _swing(tmp_path_factory.mktemp("edges") / "swing.csv")


# --------------------------------------------------------------------------- play --follow: src_t_s

@pytest.mark.parametrize("ext", ["csv", pytest.param("mcap", marks=pytest.mark.skipif(
    __import__("importlib").util.find_spec("foxglove") is None, reason="needs foxglove"))])
def test_a_follow_recordings_src_time_stays_within_the_file(swing, tmp_path, ext, capsys):
    rec = tmp_path / f"run.{ext}"
    assert main(["play", str(swing), "--follow", "--record", str(rec), "--no-progress"]) == 0
    assert "to reach the end at rest" in capsys.readouterr().out       # the follower settles past the end
    r = read_recording(rec)
    m = np.isfinite(r["traj_t_s"])
    src, played = r["src_t_s"][m], r["traj_t_s"][m]
    assert played[-1] > 2.0 + 0.1                                   # played on past the file's 2 s ...
    assert src.min() == pytest.approx(0.0, abs=1e-6)
    assert src.max() == pytest.approx(2.0, abs=1e-6)                # ... its pose: the file's last one
    np.testing.assert_allclose(src, np.minimum(played, 2.0), atol=2e-6)
