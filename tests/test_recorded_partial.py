"""Partial playback of recorded motion: --end-at/--duration, play --as-far-as-possible (stop at rest
before the first unreachable or unfixable sample), the recording's src_t_s and header, check's
condensed violation runs, and replaying such a recording."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gimbalctl.cli import main
from gimbalctl.controller import ControllerOptions, playback_for
from gimbalctl.errors import InfeasibleError, UnreachableError
from gimbalctl.kinematics import Report, Violation, load_gimbal
from gimbalctl.plan import plan_play
from gimbalctl.telemetry import read_recording
from gimbalctl.trajectory import read_trajectory
from gimbalctl.trajectory.recorded import Preparation


def _tilt(path, t0=100.0):
    """Pitch rising at 40°/s from 0 to 150° (past the 135° limit of yaw-pitch-roll at 3.375 s)."""
    rows = ["t,qw,qx,qy,qz"]
    for i in range(81):
        t = i * 0.05
        a = math.radians(min(150.0, 40.0 * t)) / 2
        rows.append(f"{t0 + t},{math.cos(a)},0,{math.sin(a)},0")
    path.write_text("\n".join(rows) + "\n")
    return path


def _pitch_deg(q) -> float:
    return math.degrees(2 * math.atan2(q[2], q[0]))


def test_end_at_keeps_the_file_up_to_there_counted_from_its_first_sample(tmp_path):
    tr = read_trajectory(_tilt(tmp_path / "t.csv"), prepare=Preparation(end_at=1.234))
    assert tr.start == 100.0 and tr.end == pytest.approx(101.234)
    assert _pitch_deg(tr.quats[-1]) == pytest.approx(40.0 * 1.234, abs=1e-9)   # interpolated, not the sample before
    assert len(tr) == 26 and any("ends at 1.234 s (of 4.000 s)" in n for n in tr.notes)


def test_duration_counts_from_start_at_and_excludes_end_at(tmp_path, capsys):
    p = _tilt(tmp_path / "t.csv")
    # played from 0.5 s for 1 s: the file up to 1.5 s (cut while moving: too abrupt a stop, exit 3)
    assert main(["play", str(p), "--check-only", "--start-at", "0.5", "--duration", "1"]) == 3
    out, err = capsys.readouterr()
    assert "ends at 1.5 s (of 4.000 s)" in err and "1.000 s" in out
    assert main(["check", str(p), "--duration", "1", "--end-at", "2"]) == 2
    assert "--duration and --end-at: give one" in capsys.readouterr().err


def test_as_far_as_possible_stops_at_rest_before_the_unreachable_sample(tmp_path):
    cfg, gimbal = load_gimbal(None)
    pb = playback_for(cfg, ControllerOptions())
    p = _tilt(tmp_path / "t.csv")
    with pytest.raises(UnreachableError, match=r"t = 3.3775 s \(sample 676\)"):   # from the first sample (100 s)
        plan_play(gimbal, p, pb, retime=True)
    plan = plan_play(gimbal, p, pb, retime=True, partial=True)
    part = plan.trajectory
    assert part.start == 100.0 and 3.0 < part.clock[1][-1] < 3.375    # the file's time where it stops
    assert "stopping at rest before 3.37" in plan.note and "unreachable" in plan.note and "pitch" in plan.note
    assert "retimed from" in plan.note
    # the part itself is judged: every goal of its retimed playback inside the limits
    assert plan.report.unreachable is None and not plan.report.jumps
    # without --retime the first problem is the abrupt start: nothing plays, and the message says why
    with pytest.raises(InfeasibleError, match=r"nothing after 0 s plays on this gimbal: at 0.00\d s pitch "
                                              r"acceleration .* \(the recording starts moving: --ease"):
        plan_play(gimbal, p, pb, partial=True)


def test_partial_play_records_src_time_and_the_header_says_what_was_done(tmp_path, capsys):
    p = _tilt(tmp_path / "t.csv")
    rec = tmp_path / "run.csv"
    assert main(["play", str(p), "--as-far-as-possible", "--retime", "--record", str(rec)]) == 0
    out = capsys.readouterr().out
    assert "stopping at rest before" in out
    r = read_recording(rec)
    assert "stopping at rest before" in r.meta["timing"] and "retimed from" in r.meta["timing"]
    assert r.meta["end_at_s"].startswith("3.") and r.meta["file_start_s"] == "100"
    m = np.isfinite(r["traj_t_s"])
    src, played = r["src_t_s"][m], r["traj_t_s"][m]
    assert np.all(np.diff(src) >= -1e-9) and src[0] == pytest.approx(0.0, abs=1e-6)
    assert src[-1] == pytest.approx(float(r.meta["end_at_s"]), abs=1e-3)      # the file's time, not retimed
    assert played[-1] > src[-1] + 0.2                                          # retiming added time
    assert np.nanmax(r["cmd_pitch_deg"]) <= 135.0 + 1e-9
    # the recording replays through the same checks
    assert main(["play", str(rec), "--check-only"]) == 0


def test_check_condenses_runs_of_violations_into_one_line():
    viols = tuple(Violation("pitch", "acceleration", 1.0 + 0.1 * k, 1.02 + 0.1 * k, 1.01 + 0.1 * k,
                            math.radians(2000.0 + (k == 7) * 5000.0), math.radians(1500.0),
                            (2000.0 + (k == 7) * 5000.0) / 1500.0) for k in range(40))
    lone = Violation("yaw", "velocity", 9.0, 9.1, 9.05, math.radians(300.0), math.radians(240.0), 1.25)
    rep = Report(10.0, 2000, (), viols + (lone,), ())
    lines = [ln for ln in rep.summary().splitlines() if ln.startswith("infeasible")]
    assert lines == [
        "infeasible: pitch acceleration > limit 1500.0 deg/s² in 40 intervals from 1.000 to 4.920 s "
        "(worst 7000.0 deg/s² at 1.710 s, 4.67×)",
        "infeasible: yaw velocity 300.0 deg/s > limit 240.0 from 9.000 to 9.100 s (worst at 9.050 s, 1.25×)"]


def test_info_counts_times_from_the_first_sample(tmp_path, capsys):
    """Epoch-stamped files: info shows the absolute start once; its times count from the first sample."""
    import json as _json
    from gimbalctl.cli import main as _main
    f = tmp_path / "ep.tum"
    f.write_text("1305031102.175304 0 0 0 0 0 0 1\n1305031103.175304 0 0 0 0 0.1 0 0.995\n"
                 "1305031104.175304 0 0 0 0 0.2 0 0.98\n")
    assert _main(["info", str(f)]) == 0
    out = capsys.readouterr().out
    assert "the file's times start at 1305031102.175304 s" in out
    assert "e+09" not in out and "at t = 1." in out
    assert _main(["info", str(f), "--json"]) == 0
    d = _json.loads(capsys.readouterr().out)
    assert d["start_s"] == 1305031102.175304 and 0 <= d["peak_angular_speed_time_s"] <= 2.0


def _smooth_unreachable(path):
    """A smooth (minimum-jerk, at rest at both ends) move over 4 s: yaw 0→25°, pitch 0→−60°, first out of
    reach (pitch limit −45°) at 2.56 s — every sample before it plays as it is."""
    rows = ["# euler: ZYX", "t,yaw_deg,pitch_deg,roll_deg"]
    for i in range(401):
        u = i / 400
        s = 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5
        rows.append(f"{4 * u:.3f},{25 * s:.6f},{-60 * s:.6f},0")
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("how", ["plain", "ease", "retime", "follow"])
def test_as_far_as_possible_plays_a_smooth_move_up_to_its_unreachable_part(tmp_path, how):
    cfg, gimbal = load_gimbal(None)
    pb = playback_for(cfg, ControllerOptions())
    p = _smooth_unreachable(tmp_path / "u.csv")
    kw = {"retime": how == "retime", "follow": how == "follow",
          "prepare": Preparation(ease=0.3) if how == "ease" else None}
    plan = plan_play(gimbal, p, pb, partial=True, **kw)
    part = plan.trajectory
    assert "stopping at rest before 2.5" in plan.note and "unreachable" in plan.note
    # up to just before the unreachable sample (a cut mid-motion braked to rest, not an abrupt stop)
    end = float(np.interp(part.duration, *part.clock)) if part.clock is not None else part.duration
    assert 2.3 < end < 2.5625
    rep = plan.report
    assert rep.ok and rep.unreachable is None and not rep.violations
    assert max(pk.acceleration for pk in rep.peaks) < math.radians(1500)
    # and the CLI says the same: plays, where it stops and why
    args = ["play", str(p), "--check-only", "--as-far-as-possible"] + {
        "plain": [], "ease": ["--ease", "0.3"], "retime": ["--retime"], "follow": ["--follow"]}[how]
    assert main(args) == 0


def test_as_far_as_possible_stops_before_the_first_infeasible_sample(tmp_path, capsys):
    # a smooth move that is too fast from 1 s on: plays (at rest) up to there, no further
    rows = ["t,yaw_deg,pitch_deg,roll_deg"]
    for i in range(301):
        t = i * 0.01
        rows.append(f"{t:.2f},0,{10 * (1 - math.cos(math.pi * t)) + (200 * (t - 1) ** 3 if t > 1 else 0):.6f},0")
    p = tmp_path / "fast.csv"
    p.write_text("# euler: ZYX\n" + "\n".join(rows) + "\n")
    cfg, gimbal = load_gimbal(None)
    plan = plan_play(gimbal, p, playback_for(cfg, ControllerOptions()), partial=True)
    assert plan.report.ok and "stopping at rest before" in plan.note and "pitch" in plan.note
    end = float(np.interp(plan.trajectory.duration, *plan.trajectory.clock))
    assert 0.8 < end < 3.0


def test_a_violation_at_a_moving_end_names_ease(tmp_path, capsys):
    p = _smooth_unreachable(tmp_path / "u.csv")
    assert main(["check", str(p), "--end-at", "2.5"]) == 3           # cut while moving: an abrupt stop
    out = capsys.readouterr().out
    assert "hint: the recording ends moving: --ease S" in out
    assert main(["check", str(p), "--end-at", "2.5", "--ease", "0.3"]) == 0
    capsys.readouterr()
    assert main(["play", str(p), "--end-at", "2.5"]) == 2
    assert "--ease S" in capsys.readouterr().err


def test_a_recording_of_an_eased_play_does_not_say_as_in_the_file(tmp_path, capsys):
    rows = ["t,yaw_deg,pitch_deg,roll_deg"] + [f"{i * 0.01:.2f},{5.0 * i * 0.01:.4f},0,0" for i in range(101)]
    p = tmp_path / "moving.csv"
    p.write_text("# euler: ZYX\n" + "\n".join(rows) + "\n")
    rec = tmp_path / "run.csv"
    assert main(["play", str(p), "--ease", "0.3", "--record", str(rec)]) == 0
    meta = read_recording(rec).meta
    assert meta["timing"] != "as in the file" and "eased" in meta["ease"]


def test_as_far_as_possible_on_an_eased_file_says_the_files_own_times(tmp_path):
    # moving from the first sample (eased by --ease), a velocity step of pitch at 1.5 s (infeasible)
    rows = ["t,yaw_deg,pitch_deg,roll_deg"]
    rows += [f"{i * 0.01:.2f},{20 * i * 0.01:.4f},{-30 * max(0.0, i * 0.01 - 1.5):.4f},0" for i in range(301)]
    p = tmp_path / "e.csv"
    p.write_text("# euler: ZYX\n" + "\n".join(rows) + "\n")
    cfg, gimbal = load_gimbal(None)
    plan = plan_play(gimbal, p, playback_for(cfg, ControllerOptions()), partial=True,
                     prepare=Preparation(ease=0.3))
    assert plan.report.ok
    before = float(plan.note.split("stopping at rest before ")[1].split(" s")[0])
    assert 1.45 <= before <= 1.51 and "of 3.000 s" in plan.note           # not the eased clock's 1.65 s
