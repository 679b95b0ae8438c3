"""`check X --opts` judges what `play X --opts` plays: --start-at, --lead, --servo-model, --follow
(and play --follow reports its deviation over what is played)."""
from __future__ import annotations

import math

import pytest

from gimbalctl.cli import main

MODEL = """config = "yaw-pitch-roll"
""" + "".join(f"""
[joints.{j}]
servo = "XM430-W350"
id = {i}
time_constant_ms = 120.0
inertia_ms2 = 600.0
friction_deg = 0.09
fit_rms_deg = 0.03
fit_percent = 99.1
""" for i, j in enumerate(("yaw", "pitch", "roll"), 1))


def _wobble(path):
    """3 s at 100 Hz: a pitch wobble (±8°, 1.5 Hz) that starts and ends at rest; fast enough that the
    lead's goals matter, slow enough to play."""
    rows = ["t,yaw_deg,pitch_deg,roll_deg"]
    for i in range(301):
        t = i * 0.01
        env = math.sin(math.pi * t / 3.0) ** 2
        rows.append(f"{t:.2f},0,{8 * env * math.sin(2 * math.pi * 1.5 * t):.6f},0")
    path.write_text("# euler: ZYX\n" + "\n".join(rows) + "\n")
    return path


def _report(capsys, argv):
    rc = main(argv)
    out = capsys.readouterr().out
    return rc, [ln for ln in out.splitlines() if ln.startswith(("   ", "infeasible", "verdict"))]


@pytest.mark.parametrize("opts", [["--start-at", "1.2"], ["--lead", "off"], ["--servo-model", "MODEL"],
                                  ["--follow"], ["--follow", "--start-at", "1"]])
def test_check_with_play_options_judges_what_play_plays(tmp_path, capsys, opts):
    p = _wobble(tmp_path / "w.csv")
    (tmp_path / "m.toml").write_text(MODEL)
    opts = [str(tmp_path / "m.toml") if o == "MODEL" else o for o in opts]
    rc_check, rep_check = _report(capsys, ["check", str(p), *opts])
    rc_play, rep_play = _report(capsys, ["play", str(p), *opts, "--check-only"])
    assert rc_check == rc_play and rep_check == rep_play and rep_check


def test_the_servo_model_and_start_change_what_check_judges(tmp_path, capsys):
    p = _wobble(tmp_path / "w.csv")
    (tmp_path / "m.toml").write_text(MODEL)
    _, plain = _report(capsys, ["check", str(p)])
    _, model = _report(capsys, ["check", str(p), "--servo-model", str(tmp_path / "m.toml")])
    _, late = _report(capsys, ["check", str(p), "--start-at", "1.2"])
    assert plain != model and plain != late
    assert main(["check", str(p), "--start-at", "99"]) == 2          # outside the trajectory, as play


def test_follow_reports_its_deviation_over_what_is_played(tmp_path, capsys):
    rows = ["t,yaw_deg,pitch_deg,roll_deg"]
    for i in range(301):                                              # a jolt at 0.3 s, then smooth
        t = i * 0.01
        rows.append(f"{t:.2f},0,{(5.0 if 0.3 <= t < 0.4 else 0.0) + 10 * math.sin(math.pi * t / 3) ** 2:.6f},0")
    p = tmp_path / "j.csv"
    p.write_text("# euler: ZYX\n" + "\n".join(rows) + "\n")
    assert main(["play", str(p), "--follow", "--start-at", "1.5", "--check-only"]) == 0
    line = [ln for ln in capsys.readouterr().out.splitlines() if "deviation" in ln][0]
    at = float(line.split(" at ")[1].split(" s")[0])
    assert at >= 1.5
