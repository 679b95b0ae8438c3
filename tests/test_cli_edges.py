"""Three CLI edges, through the real CLI (``gimbalctl.cli.main``): ``check --json`` with ``--follow``,
``--retime`` and ``--as-far-as-possible``; ``info`` on a gimbalctl recording (CSV and MCAP) while a ROS 2
bag still reads as a trajectory; and a ``play --follow`` recording's ``src_t_s`` kept within the file."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from gimbalctl.cli import main
from gimbalctl.telemetry import read_recording
from conftest import write_swing


def _swing(path: Path) -> Path:
    return write_swing(path)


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


# --------------------------------------------------------------------------- check --json with a mode

def _check(capsys, traj: Path, *opts: str) -> tuple[int, str]:
    rc = main(["check", str(traj), *opts])
    return rc, capsys.readouterr().out


def _num(pattern: str, text: str) -> list[float]:
    m = re.search(pattern, text)
    assert m, f"{pattern!r} not in:\n{text}"
    return [float(x) for x in m.groups()]


def _header(text: str) -> tuple[int, float]:
    n, dur = _num(r": (\d+) samples at [\d.]+ Hz, ([\d.]+) s, config", text)
    return int(n), dur


@pytest.mark.parametrize("mode", ["--follow", "--retime", "--as-far-as-possible"])
def test_check_json_works_with_each_mode_and_says_what_the_text_says(swing, mode, capsys):
    rc_text, text = _check(capsys, swing, mode)
    rc_json, out = _check(capsys, swing, mode, "--json")
    d = json.loads(out)                                   # one JSON object, nothing else on stdout
    assert rc_json == rc_text == 0
    # the plain report's keys, unchanged, for the goals judged
    for k in ("trajectory", "config", "rate_hz", "file_start_s", "verdict", "ok", "duration_s", "samples",
              "unreachable", "joints", "violations", "jumps", "keyholes"):
        assert k in d, k
    assert d["ok"] is True and d["verdict"] == "playable" and d["trajectory"] == str(swing)
    n, dur = _header(text)
    assert d["samples"] == n and d["duration_s"] == pytest.approx(dur, abs=6e-4)
    key = mode[2:].replace("-", "_")
    assert d["mode"] == [key] and key in d
    assert d["notes"] and d["notes"][0] in text               # the lines printed before the report
    m = d[key]
    if mode == "--follow":
        rms, mx, at = _num(r"deviation RMS ([\d.]+) deg, max ([\d.]+) deg at ([\d.]+) s", text)
        (catch,) = _num(r"\+([\d.]+) s to reach the end at rest", text)
        assert m["rms_deviation_deg"] == pytest.approx(rms, abs=6e-4) and m["rms_deviation_deg"] > 1
        assert m["max_deviation_deg"] == pytest.approx(mx, abs=6e-4)
        assert m["max_deviation_at_s"] == pytest.approx(at, abs=6e-4)
        assert m["catch_up_s"] == pytest.approx(catch, abs=6e-4) and catch > 0
    elif mode == "--retime":
        orig, new, added = _num(r"retimed from ([\d.]+) s to ([\d.]+) s \(\+([\d.]+) s\)", text)
        assert m["retimed"] is True
        assert m["original_duration_s"] == pytest.approx(orig, abs=6e-4) and orig == pytest.approx(2.0)
        assert m["duration_s"] == pytest.approx(new, abs=6e-4)
        assert m["duration_s"] == pytest.approx(d["duration_s"])          # the retimed goals are judged
        assert m["time_added_s"] == pytest.approx(added, abs=6e-4) and added > 0.1
        assert m["time_added_pct"] == pytest.approx(100 * m["time_added_s"] / m["original_duration_s"])
    else:
        to, of, before = _num(r"plays the file up to ([\d.]+) s of ([\d.]+) s, stopping at rest before ([\d.]+) s",
                              text)
        (brake,) = _num(r"braking over the last ([\d.]+) s", text)
        assert m["whole"] is False
        assert m["plays_to_s"] == pytest.approx(to, abs=6e-4) and to < 2.0
        assert m["file_duration_s"] == pytest.approx(of, abs=6e-4)
        assert m["stops_before_s"] == pytest.approx(before, abs=6e-4)
        assert m["braking_s"] == pytest.approx(brake, abs=6e-3)
        assert m["reason"] and m["reason"] in text


def test_check_json_of_a_mode_that_plays_as_is_and_of_one_refused(swing, tmp_path, capsys):
    # --retime on a path already within the limits: nothing retimed, nothing added
    easy = tmp_path / "easy.csv"
    easy.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n2,0.9961947,0,0,0.0871557\n")
    rc, out = _check(capsys, easy, "--retime", "--as-far-as-possible", "--json")
    d = json.loads(out)
    assert rc == 0 and d["mode"] == ["retime", "as_far_as_possible"] and d["notes"] == []
    assert d["retime"] == {"retimed": False, "original_duration_s": 2.0, "duration_s": 2.0,
                           "time_added_s": 0.0, "time_added_pct": 0.0}
    assert d["as_far_as_possible"]["whole"] is True and d["as_far_as_possible"]["reason"] is None
    # plain check --json keeps its keys (no mode keys added)
    rc, out = _check(capsys, swing, "--json")
    d = json.loads(out)
    assert rc == 3 and d["verdict"] == "infeasible" and "mode" not in d and "notes" not in d


# --------------------------------------------------------------------------- info on a recording

_HAS_MCAP = all(__import__("importlib").util.find_spec(m) is not None for m in ("foxglove", "mcap"))


@pytest.fixture(scope="module")
def recordings(swing, tmp_path_factory):
    """The same --follow play of the swing recorded as CSV and as MCAP (when the MCAP extras are there)."""
    d = tmp_path_factory.mktemp("rec")
    out = {}
    for ext in ("csv", "mcap") if _HAS_MCAP else ("csv",):
        out[ext] = d / f"run.{ext}"
        assert main(["play", str(swing), "--follow", "--record", str(out[ext]), "--no-progress"]) == 0
    return out


def _info(capsys, path: Path, *opts: str) -> tuple[int, str]:
    rc = main(["info", str(path), *opts])
    return rc, capsys.readouterr().out


@pytest.mark.parametrize("ext", ["csv", pytest.param("mcap", marks=pytest.mark.skipif(not _HAS_MCAP,
                                                                                       reason="needs foxglove, mcap"))])
def test_info_summarises_a_recording(recordings, swing, ext, capsys):
    rec = recordings[ext]
    r = read_recording(rec)
    rc, text = _info(capsys, rec)
    assert rc == 0
    assert f"gimbalctl recording ({ext.upper()}), {len(r)} cycles at 200 Hz" in text
    (dur,) = _num(r"duration\s+([\d.]+) s", text)
    assert dur == pytest.approx(r["t_s"][-1] - r["t_s"][0], abs=1e-3)
    assert str(swing) in text and "config yaw-pitch-roll (joints yaw, pitch, roll), bus sim://" in text
    assert "file time 0 to 2 s (src_t_s)" in text and "followed on the source's clock" in text
    rc, out = _info(capsys, rec, "--json")
    d = json.loads(out)
    from gimbalctl.commands.trajectory import RECORDING_JSON_KEYS
    assert rc == 0 and tuple(d) == RECORDING_JSON_KEYS
    assert d["format"] == "recording" and d["container"] == ext and d["samples"] == len(r) > 300
    assert d["duration_s"] == pytest.approx(dur, abs=1e-3) and d["rate_hz"] == pytest.approx(200)
    assert d["trajectory"] == str(swing) and d["joints"] == ["yaw", "pitch", "roll"]
    assert d["src_t_range_s"] == pytest.approx([0.0, 2.0]) and d["traj_t_range_s"][1] > 2.1
    m = np.isfinite(r["traj_t_s"])
    assert d["tracking_error_rms_deg"] == pytest.approx(float(np.sqrt(np.mean(r["err_deg"][m] ** 2))), rel=1e-9)
    rms, mx = _num(r"tracking error\s+RMS ([\d.]+) deg, max ([\d.]+) deg", text)
    assert rms == pytest.approx(d["tracking_error_rms_deg"], rel=1e-3)
    assert mx == pytest.approx(d["tracking_error_max_deg"], rel=1e-3)
    assert d["faults"] == 0 and d["overruns"] == 0 and "err_deg" in d["columns"]


@pytest.mark.skipif(not _HAS_MCAP, reason="needs foxglove, mcap")
def test_info_says_the_same_of_a_csv_and_an_mcap_recording(recordings, capsys):
    a = json.loads(_info(capsys, recordings["csv"], "--json")[1])
    b = json.loads(_info(capsys, recordings["mcap"], "--json")[1])
    for k in ("samples", "start_s", "end_s", "config", "joints", "trajectory", "bus", "timing", "faults",
              "overruns", "traj_t_range_s", "src_t_range_s"):
        assert a[k] == pytest.approx(b[k], abs=1e-6) if isinstance(a[k], (float, list)) else a[k] == b[k], k
    assert a["duration_s"] == pytest.approx(b["duration_s"], abs=1e-6)
    assert a["tracking_error_rms_deg"] == pytest.approx(b["tracking_error_rms_deg"], abs=1e-4)   # CSV: 5 decimals
    # the text reports alike, but for their names, container and columns
    ta = _info(capsys, recordings["csv"])[1].replace(str(recordings["csv"]), "REC").splitlines()
    tb = _info(capsys, recordings["mcap"])[1].replace(str(recordings["mcap"]), "REC").splitlines()
    strip = [ln for ln in ta if "columns" not in ln and "recording (" not in ln]
    assert strip == [ln for ln in tb if "columns" not in ln and "recording (" not in ln]


@pytest.mark.skipif(not _HAS_MCAP, reason="needs foxglove, mcap")
def test_check_judges_a_recording_as_play_replays_it_and_convert_refuses_it(recordings, tmp_path, capsys):
    rec = recordings["mcap"]
    rc, text = _check(capsys, rec)
    assert rc == main(["play", str(rec), "--check-only"]) == 0
    assert capsys.readouterr().out == text                     # the same report as play's
    assert main(["convert", str(rec), str(tmp_path / "x.csv")]) == 2
    assert not (tmp_path / "x.csv").exists()
    assert "a gimbalctl recording" in capsys.readouterr().err


def test_info_on_a_ros2_bag_still_reads_it_as_a_trajectory(tmp_path, capsys):
    pytest.importorskip("mcap_ros2")
    from test_recorded_rosbag import _bag

    bag = _bag(tmp_path / "bag.mcap", second_topic=False)
    rc, out = _info(capsys, bag, "--json")
    d = json.loads(out)
    assert rc == 0 and d["format"] == "mcap" and d["keyframes"] == 5 and d["duration_s"] == pytest.approx(0.2)
    rc, text = _info(capsys, bag)
    assert rc == 0 and "mcap, 5 keyframes" in text and "recording" not in text


@pytest.mark.skipif(not _HAS_MCAP, reason="needs foxglove, mcap")
def test_reading_a_recording_as_a_trajectory_says_what_it_is(recordings):
    from gimbalctl.errors import TrajectoryError
    from gimbalctl.trajectory import read_trajectory

    with pytest.raises(TrajectoryError, match="a gimbalctl recording .*not a ROS 2 bag"):
        read_trajectory(recordings["mcap"])
