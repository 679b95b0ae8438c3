"""solve judges what check and play judge (the playback's goals: lead, run-up, settle), its messages
count time from the file's first sample, and its joint file plays through the same checks."""
from __future__ import annotations

import math

from gimbalctl.cli import main


def _moving_start(path, t0=1_700_000_000.0):
    """Yaw turning at 30°/s from the first sample (an abrupt start), pitch −40°, epoch times, 100 Hz."""
    rows = ["t,yaw_deg,pitch_deg,roll_deg"]
    for i in range(300):
        rows.append(f"{t0 + i * 0.01:.4f},{30.0 * i * 0.01:.6f},-40,0")
    path.write_text("# euler: ZYX\n" + "\n".join(rows) + "\n")
    return path


def test_solve_refuses_what_check_refuses_and_its_output_plays(tmp_path, capsys):
    p = _moving_start(tmp_path / "m.csv")
    out = tmp_path / "j.csv"
    assert main(["check", str(p)]) == 3
    capsys.readouterr()
    assert main(["solve", str(p), "-o", str(out)]) == 2         # not "playable as is"
    err = capsys.readouterr().err
    assert not out.exists() and "infeasible" in err and "--retime" in err
    assert "e+09" not in err and "1700000000.0" not in err     # times from the first sample
    assert "at 1700000000 s" in err                             # the absolute start, once
    assert main(["solve", str(p), "-o", str(out), "--retime"]) == 0
    assert "retimed from" in capsys.readouterr().out
    assert main(["play", "--joints", str(out), "--check-only"]) == 0   # the joint file plays as solve said


def test_solve_of_a_playable_file_says_playable_and_play_agrees(tmp_path, capsys):
    rows = ["t,yaw_deg,pitch_deg,roll_deg"]
    for i in range(201):
        u = i / 200
        rows.append(f"{2 * u:.3f},{30 * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5):.6f},0,0")
    p = tmp_path / "s.csv"
    p.write_text("# euler: ZYX\n" + "\n".join(rows) + "\n")
    out = tmp_path / "j.csv"
    assert main(["solve", str(p), "-o", str(out)]) == 0
    assert "playable as is" in capsys.readouterr().out
    assert main(["check", str(p)]) == 0
    assert main(["play", "--joints", str(out), "--check-only"]) == 0
    assert math.isfinite(float(out.read_text().splitlines()[-1].split(",")[1]))
