"""Recorded-motion files: the EuRoC/rostopic reader, time units and their warning, and the dirty-data
policies (duplicates, gaps, norms) of gimbalctl.trajectory.clean, through the API and the CLI."""
from __future__ import annotations

import math
import re
import json

import numpy as np
import pytest

from gimbalctl.cli import main
from gimbalctl.errors import TrajectoryError
from gimbalctl.trajectory.model import file_start
from gimbalctl.trajectory import read_trajectory
from gimbalctl.trajectory.clean import Cleaning
from gimbalctl.interpolate import quat_log

EUROC_HEADER = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
                "q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
                "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
                "b_a_RS_S_z [m s^-2]")
T0 = 1403636579758555392          # ns, as in EuRoC MH_01


def _yaw_q(deg: float) -> list[float]:
    a = math.radians(deg) / 2
    return [math.cos(a), 0.0, 0.0, math.sin(a)]


def _euroc(path, n=5, step_ns=5_000_000, t0=T0, sep="\n", extra_rows=()):
    rows = [EUROC_HEADER]
    for i in range(n):
        w, x, y, z = _yaw_q(2.0 * i)
        rows.append(f"{t0 + i * step_ns},4.688,-1.786,0.783,{w},{x},{y},{z},0.1,0.2,0.3,-0.002,0.02,0.07,-0.01,0.1,0.07")
    rows.extend(extra_rows)
    path.write_bytes((sep.join(rows) + sep).encode())
    return path


def test_euroc_ground_truth_is_read_as_it_is(tmp_path):
    # header is a '#' line with spaces after commas and units in brackets; CRLF; extra columns ignored
    tr = read_trajectory(_euroc(tmp_path / "data.csv", sep="\r\n"))
    assert tr.fmt == "euroc" and len(tr) == 5 and tr.lines == (2, 3, 4, 5, 6)
    # nanoseconds (the header does not say so): 5 ms apart, starting at the stamp in seconds
    # integer stamps kept exact: the first subtracted as an integer, the times count from it
    assert np.all(np.abs(np.diff(tr.times) - 0.005) < 1e-15) and tr.start == 0.0 and tr.duration == 0.02
    assert tr.times.tolist() == [i * 5_000_000 / 1e9 for i in range(5)]
    assert file_start(tr) == pytest.approx(T0 / 1e9) and tr.provenance["file_start_stamp"] == str(T0)
    np.testing.assert_allclose(tr.quats[3], _yaw_q(6.0), atol=1e-15)
    assert tr.warnings == ()


def test_rostopic_csv_takes_the_stamp_and_the_quaternion_by_name(tmp_path):
    p = tmp_path / "pose.csv"
    # scalar last, and a covariance-like extra column; the stamp (not %time) is the time
    p.write_text("%time,field.header.seq,field.header.stamp,field.pose.position.x,field.pose.orientation.x,"
                 "field.pose.orientation.y,field.pose.orientation.z,field.pose.orientation.w,field.extra\n"
                 f"1000000999,0,1000000000,1,0,0,{_yaw_q(10)[3]},{_yaw_q(10)[0]},7\n"
                 f"1500000999,1,1500000000,1,0,0,{_yaw_q(20)[3]},{_yaw_q(20)[0]},7\n")
    tr = read_trajectory(p)
    assert tr.fmt == "euroc" and tr.times.tolist() == [0.0, 0.5] and file_start(tr) == 1.0
    np.testing.assert_allclose(tr.quats[1], _yaw_q(20), atol=1e-15)


@pytest.mark.parametrize("header, message", [
    ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1]", "no quaternion columns"),
    ("#timestamp,q_a_w,q_a_x,q_a_y,q_a_z,q_b_w,q_b_x,q_b_y,q_b_z", "more than one quaternion (q_a, q_b)"),
    ("#timestamp [fortnights],q_w,q_x,q_y,q_z", "expected ns, us, ms or s"),
])
def test_named_headers_that_cannot_be_read_are_refused_at_the_header(tmp_path, header, message):
    p = tmp_path / "bad.csv"
    p.write_text(header + "\n" + ",".join(["1"] * len(header.split(","))) + "\n")
    with pytest.raises(TrajectoryError, match=re.escape(message)) as e:
        read_trajectory(p)
    assert e.value.line == 1


def test_a_time_unit_said_by_the_header_wins_and_a_contradiction_is_refused(tmp_path):
    p = tmp_path / "imu.csv"
    p.write_text("#timestamp [us],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n0,1,0,0,0\n250000,1,0,0,0\n")
    assert read_trajectory(p).times.tolist() == [0.0, 0.25]
    with pytest.raises(TrajectoryError, match=r"the time column says us but --time-unit ns"):
        read_trajectory(p, clean=Cleaning(time_unit="ns"))


def test_time_unit_option_and_unit_named_csv_columns(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n1500,1,0,0,0\n")
    assert read_trajectory(p, clean=Cleaning(time_unit="ms")).times.tolist() == [0.0, 1.5]
    p.write_text("t_ms,qw,qx,qy,qz\n0,1,0,0,0\n1500,1,0,0,0\n")
    assert read_trajectory(p).times.tolist() == [0.0, 1.5]
    with pytest.raises(TrajectoryError, match="says ms but --time-unit s"):
        read_trajectory(p, clean=Cleaning(time_unit="s"))


def test_epoch_nanoseconds_read_as_seconds_warn_naming_the_unit(tmp_path):
    p = tmp_path / "gt.csv"
    p.write_text("t,qw,qx,qy,qz\n" + "".join(f"{T0 + i * 10_000_000},1,0,0,0\n" for i in range(3)))
    tr = read_trajectory(p)
    assert len(tr.warnings) == 1 and "epoch nanoseconds" in tr.warnings[0] and "--time-unit ns" in tr.warnings[0]
    assert read_trajectory(p, clean=Cleaning(time_unit="ns")).warnings == ()
    # EuRoC's default unit (ns) on stamps written in epoch seconds: the other way round
    q = tmp_path / "s.csv"
    q.write_text("#timestamp,q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n1403636579.75,1,0,0,0\n1403636609.75,1,0,0,0\n")
    w = read_trajectory(q).warnings
    assert len(w) == 1 and "epoch seconds" in w[0] and "--time-unit s" in w[0]


# --------------------------------------------------------------------------- dirty data

def _dups(tmp_path):
    p = tmp_path / "d.csv"
    rows = ["t,qw,qx,qy,qz"]
    for t, deg in ((0.0, 0), (0.1, 10), (0.1, 20), (0.2, 30), (0.15, 99), (0.3, 40)):
        rows.append(f"{t},{','.join(map(str, _yaw_q(deg)))}")
    p.write_text("\n".join(rows) + "\n")
    return p


def _yaw_deg(q) -> float:
    return math.degrees(float(quat_log(np.asarray(q))[2]))


def test_duplicates_refused_by_default_with_the_count_and_the_option(tmp_path):
    with pytest.raises(TrajectoryError, match=r"2 timestamps in the file do not increase \(--duplicates "
                                              r"drop\|last\|mean") as e:
        read_trajectory(_dups(tmp_path))
    assert e.value.line == 4


@pytest.mark.parametrize("policy, second", [("drop", 10.0), ("last", 20.0), ("mean", 15.0)])
def test_duplicate_policies(tmp_path, policy, second):
    tr = read_trajectory(_dups(tmp_path), clean=Cleaning(duplicates=policy))
    assert tr.times.tolist() == [0.0, 0.1, 0.2, 0.3]
    assert _yaw_deg(tr.quats[1]) == pytest.approx(second, abs=1e-9)
    assert [_yaw_deg(q) for q in tr.quats[2:]] == pytest.approx([30.0, 40.0])   # out of order: dropped
    assert any("1 duplicate timestamp" in n and "line 4" in n for n in tr.notes)
    assert any("1 out-of-order sample dropped: line 6" in n for n in tr.notes)


def _gap(tmp_path):
    p = tmp_path / "g.csv"
    rows = ["t,qw,qx,qy,qz"]
    rows += [f"{i * 0.01:.2f},{','.join(map(str, _yaw_q(0)))}" for i in range(10)]
    rows += [f"{2.09 + i * 0.01:.2f},{','.join(map(str, _yaw_q(60)))}" for i in range(10)]
    p.write_text("\n".join(rows) + "\n")
    return p


def test_a_gap_is_noted_by_default_and_refused_past_max_gap(tmp_path):
    tr = read_trajectory(_gap(tmp_path))
    assert len(tr) == 20 and any("1 gap in the samples (longest 2 s after 0.090 s, before line 12" in n
                                 for n in tr.notes)
    with pytest.raises(TrajectoryError, match=r"gap of 2 s between t = 0.090 s \(line 11\) and 2.090 s \(line 12\), longer "
                                              r"than --max-gap 0.5 s \(--gaps bridge\|hold") as e:
        read_trajectory(_gap(tmp_path), clean=Cleaning(max_gap=0.5))
    assert e.value.line == 12


def test_gap_bridge_is_the_geodesic_and_hold_holds_then_turns(tmp_path):
    br = read_trajectory(_gap(tmp_path), clean=Cleaning(max_gap=0.5, gaps="bridge"))
    inside = (br.times > 0.09) & (br.times < 2.09)
    assert inside.sum() == 19 and np.diff(br.times).max() <= 0.1 + 1e-12
    ang = np.array([_yaw_deg(q) for q in br.quats[inside]])
    x = br.times[inside] - 0.09
    mid = (x >= 0.5) & (x <= 1.5)         # the geodesic at constant speed, away from the ends …
    np.testing.assert_allclose(ang[mid], 60.0 * x[mid] / 2.0, atol=1e-9)
    # … where it meets the recording's angular velocity (at rest here) instead of a step to 30°/s
    assert ang[0] < 0.5 * 3.0 and 60.0 - ang[-1] < 0.5 * 3.0      # the geodesic would be 3° in at 0.1 s
    assert 0 < ang[0] < ang[1] < ang[2] and np.all(np.diff(ang) > 0)
    assert any("bridged by the geodesic" in n for n in br.notes)
    ho = read_trajectory(_gap(tmp_path), clean=Cleaning(max_gap=0.5, gaps="hold"))
    mid = ho.times[(ho.times > 0.09) & (ho.times <= 1.09)]
    assert len(mid) > 5 and all(abs(_yaw_deg(ho.quats[list(ho.times).index(t)])) < 1e-9 for t in mid)
    last = ho.quats[(ho.times > 1.09) & (ho.times < 2.09)]
    assert 0 < _yaw_deg(last[0]) < _yaw_deg(last[-1]) < 60.0


def test_non_unit_quaternions_refused_beyond_the_tolerance_else_normalised_and_said(tmp_path):
    p = tmp_path / "n.csv"
    p.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n1,1.01,0,0,0\n2,0.995,0,0,0\n")
    with pytest.raises(TrajectoryError, match=r"norm 1.01 is not within 0.001 of 1; 2 such quaternions "
                                              r"\(--norm-tol") as e:
        read_trajectory(p)
    assert e.value.line == 3
    tr = read_trajectory(p, clean=Cleaning(norm_tol=0.02))
    np.testing.assert_allclose(tr.quats[:, 0], 1.0)
    assert any("2 quaternions normalised" in n for n in tr.notes)


def test_cli_reads_euroc_cleans_and_says_what_it_did(tmp_path, capsys):
    p = _euroc(tmp_path / "data.csv", n=6, extra_rows=[f"{T0 + 5 * 5_000_000},0,0,0,1,0,0,0,0,0,0,0,0,0,0,0,0"])
    assert main(["info", str(p)]) == 2
    err = capsys.readouterr().err
    assert f"{p}:8: time" in err and "--duplicates drop|last|mean" in err
    assert main(["info", str(p), "--duplicates", "last", "--json"]) == 0
    out, err = capsys.readouterr()
    assert f"{p}: 1 duplicate timestamp dropped (last kept): line 8" in err
    info = json.loads(out)
    assert info["format"] == "euroc" and info["keyframes"] == 6
    np.testing.assert_allclose(info["duration_s"], 0.025, atol=1e-6)


# --------------------------------------------------------------------------- KITTI

def _kitti_row(R: np.ndarray, t=(0.5, -0.2, 3.0)) -> str:
    M = np.hstack([R, np.reshape(t, (3, 1))])
    return " ".join(f"{x:e}" for x in M.reshape(-1))     # 7 significant digits, as KITTI's files are printed


def test_kitti_poses_in_a_txt_are_optical_camera_poses_10_hz_apart(tmp_path):
    from gimbalctl.trajectory.recorded import Preparation

    a = math.radians(30.0)
    ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])   # pan right
    p = tmp_path / "00.txt"
    p.write_text(_kitti_row(np.eye(3)) + "\n" + _kitti_row(ry) + "\n" + _kitti_row(ry @ ry) + "\n")
    tr = read_trajectory(p, prepare=Preparation(pose_frame="optical", relative="first"))
    assert tr.fmt == "kitti" and tr.times.tolist() == [0.0, 0.1, 0.2]
    assert tr.notes[0].startswith("KITTI poses carry no times: frames 0.1 s apart")
    assert _yaw_deg(tr.quats[1]) == pytest.approx(-30.0, abs=1e-5)       # the payload pans right: yaw −30°
    assert _yaw_deg(tr.quats[2]) == pytest.approx(-60.0, abs=1e-5)
    bad = tmp_path / "bad.txt"
    bad.write_text(_kitti_row(np.eye(3)) + "\n" + _kitti_row(np.diag([1.0, 1.0, 1.01])) + "\n")
    with pytest.raises(TrajectoryError, match=r"not a rotation") as e:
        read_trajectory(bad)
    assert e.value.line == 2


def test_epoch_nanosecond_stamps_stay_exact_through_reading_checking_and_converting(tmp_path, capsys):
    from gimbalctl.cli import main

    t0 = 1403636579758555392
    rows = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []"]
    for i in range(400):                   # 2 s at 200 Hz, a slow smooth yaw turn at rest at both ends
        u = i / 399
        w, x, y, z = _yaw_q(20 * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5))
        rows.append(f"{t0 + i * 5_000_000},0,0,0,{w!r},{x!r},{y!r},{z!r}")
    p = tmp_path / "gt.csv"
    p.write_text("\n".join(rows) + "\n")
    tr = read_trajectory(p)
    assert np.all(np.abs(np.diff(tr.times) - 0.005) < 1e-15)       # not 0.00499988 … 0.00500035
    out = tmp_path / "back.csv"
    assert main(["convert", str(p), str(out), "--to", "euroc"]) == 0
    stamps = [ln.split(",")[0] for ln in out.read_text().splitlines()[1:]]
    assert stamps[1] == str(t0 + 5_000_000) and stamps[-1] == str(t0 + 399 * 5_000_000)
    capsys.readouterr()
    # a gap of exactly one control cycle is not "less than one control cycle"
    assert main(["check", str(p)]) == 0
    text = capsys.readouterr().out
    assert "less than one control cycle" not in text and "at 1403636579.758555392 s" in text


def test_gap_messages_count_from_the_first_sample_and_agree_on_the_line(tmp_path):
    # epoch times: the messages say 0.090 s, not 1.7e+09 s; the note, the refusal and the bridge name
    # the same line (the sample after the gap)
    p = tmp_path / "epoch.csv"
    t0 = 1_700_000_000.0
    rows = ["t,qw,qx,qy,qz"]
    rows += [f"{t0 + i * 0.01:.2f},{','.join(map(str, _yaw_q(0)))}" for i in range(10)]
    rows += [f"{t0 + 2.09 + i * 0.01:.2f},{','.join(map(str, _yaw_q(60)))}" for i in range(10)]
    p.write_text("\n".join(rows) + "\n")
    note = [n for n in read_trajectory(p).notes if "gap" in n][0]
    with pytest.raises(TrajectoryError) as e:
        read_trajectory(p, clean=Cleaning(max_gap=0.5))
    bridged = [n for n in read_trajectory(p, clean=Cleaning(max_gap=0.5, gaps="bridge")).notes if "gap" in n][0]
    for text in (note, str(e.value), bridged):
        assert "e+09" not in text and "1700000000" not in text and "0.090 s" in text
    assert "before line 12" in note and "before line 12" in bridged and "2.090 s (line 12)" in str(e.value)


def _rows(path, header, times):
    path.write_text("# euler: ZYX\n" + header + ",yaw_deg,pitch_deg,roll_deg\n"
                    + "".join(f"{t},{0.01 * i},0,0\n" for i, t in enumerate(times)))
    return path


def test_a_stated_unit_that_gives_an_implausible_duration_is_warned_about(tmp_path):
    # a t_ns column holding epoch seconds: 4e-09 s long, which the header cannot be right about
    tr = read_trajectory(_rows(tmp_path / "a.csv", "t_ns", [f"{1.7e9 + 0.01 * i:.2f}" for i in range(401)]))
    assert len(tr.warnings) == 1 and "epoch seconds" in tr.warnings[0] and "--time-unit s" in tr.warnings[0]


def test_milliseconds_read_as_seconds_are_warned_about_by_their_sparse_samples(tmp_path):
    # 100 Hz in ms read as s: 4000 s (a plausible length) but samples 10 s apart (not a recording)
    tr = read_trajectory(_rows(tmp_path / "ms.csv", "t", [10 * i for i in range(401)]))
    assert len(tr.warnings) == 1 and "10 s apart" in tr.warnings[0] and "--time-unit ms" in tr.warnings[0]
    # hand-written keyframes seconds apart are not warned about
    assert read_trajectory(_rows(tmp_path / "k.csv", "t", [3 * i for i in range(6)])).warnings == ()
    assert read_trajectory(_rows(tmp_path / "ok.csv", "t_ms", [10 * i for i in range(401)])).warnings == ()


def test_info_names_a_rostopic_csv_as_what_it_is(tmp_path, capsys):
    p = tmp_path / "pose.csv"
    p.write_text("%time,field.header.stamp,field.pose.orientation.x,field.pose.orientation.y,"
                 "field.pose.orientation.z,field.pose.orientation.w\n"
                 "1000000999,1000000000,0,0,0,1\n1500000999,1500000000,0,0,0,1\n")
    assert main(["info", str(p)]) == 0
    assert "rostopic echo -p CSV, 2 keyframes" in capsys.readouterr().out
