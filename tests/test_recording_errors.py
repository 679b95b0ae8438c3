"""A recording that cannot be written any more (a full disk) mid-run: the run stops safely and says so."""
from __future__ import annotations

import errno

import pytest

from gimbalctl.cli import main
from gimbalctl.errors import RecordingError
from gimbalctl.telemetry import Recorder, read_recording

from conftest import TRAJECTORIES


def test_a_full_disk_raises_once_and_keeps_the_rows_before(tmp_path):
    path = tmp_path / "r.csv"
    r = Recorder(path, ("a", "b", "c"), flush_every=10)
    for k in range(30):
        r.record(k * 0.005, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 1e-4, False)
    real = r._file
    r._file = open("/dev/full", "w", encoding="utf-8")        # writes now fail with ENOSPC on flush
    import csv
    r._writer = csv.writer(r._file, lineterminator="\n")
    with pytest.raises(RecordingError, match=r"r\.csv: write failed after 40 rows .*No space left"):
        for k in range(30, 60):
            r.record(k * 0.005, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 1e-4, False)
    r.record(1.0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 1e-4, False)   # then nothing more
    r.note("stopped")
    r.close()
    real.close()
    assert len(read_recording(path)["t_s"]) == 30


def test_play_with_a_failing_recording_stops_safely_and_reports(tmp_path, capsys, monkeypatch):
    rec = tmp_path / "r.csv"
    calls = {"n": 0}
    orig = Recorder._write_row

    def write_row(self, *a):
        calls["n"] += 1
        if calls["n"] > 300:
            raise OSError(errno.ENOSPC, "No space left on device")
        return orig(self, *a)

    monkeypatch.setattr(Recorder, "_write_row", write_row)
    rc = main(["play", str(TRAJECTORIES / "lock-pass.csv"), "--record", str(rec), "--plot",
               str(tmp_path / "p.png"), "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 1
    assert "write failed after 301 rows (No space left on device)" in err
    assert "play " in out and "error after" in out and f"recording: {rec}" in out
    assert not (tmp_path / "p.png").exists()
    r = read_recording(rec)
    assert 200 <= len(r["t_s"]) <= 300            # what was flushed before the failure is kept
