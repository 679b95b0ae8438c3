"""An MCAP recording that cannot be written any more mid-run (a full disk) stops the run as a CSV one does:
RecordingError naming the file, the stop action (torque off), the summary, exit 1 — and the cycles written
before stay in a file the ``mcap`` reader opens. Also: a file left unfinished (the process killed) reads
back up to its last whole record.

The full disk is a file object whose writes stop fitting after ``limit`` bytes (a short write, then
ENOSPC), put where the recorder opens its file."""
from __future__ import annotations

import errno
import io
import math

import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap")

from mcap.reader import make_reader  # noqa: E402

import gimbalctl  # noqa: E402
import gimbalctl.api  # noqa: E402
from gimbalctl import mcap_log  # noqa: E402
from gimbalctl.channels import STATE  # noqa: E402
from gimbalctl.cli import main  # noqa: E402
from gimbalctl.config import load_config  # noqa: E402
from gimbalctl.errors import RecordingError  # noqa: E402
from gimbalctl.kinematics import Gimbal  # noqa: E402
from gimbalctl.mcap_log import McapRecorder, read_mcap  # noqa: E402
from gimbalctl.telemetry import read_recording  # noqa: E402

from conftest import CONFIGS, TRAJECTORIES  # noqa: E402

CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")
GIMBAL = Gimbal.from_config(CFG)
LOCK_PASS = str(TRAJECTORIES / "lock-pass.csv")


class FullDisk(io.FileIO):
    """A file on a disk with room for ``limit`` bytes: the write that reaches it is cut short, the
    next fails with ENOSPC (as write(2) does)."""

    def __init__(self, path, limit: int):
        super().__init__(path, "wb")
        self.limit = limit
        self.failures = 0

    def write(self, b) -> int:
        room = self.limit - self.tell()
        if room <= 0:
            self.failures += 1
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(bytes(b)[:room])


@pytest.fixture
def full_disk(monkeypatch):
    """Every MCAP recording opened from now on lands on a FullDisk of ``limit`` bytes (set it first)."""
    made: list[FullDisk] = []
    box = {"limit": 10**9}

    def open_file(path):
        made.append(FullDisk(path, box["limit"]))
        return made[-1]

    monkeypatch.setattr(mcap_log, "_open_file", open_file)
    box["made"] = made
    return box


def _cycle(rec, i):
    t = 0.005 * i
    q = (0.1 * math.sin(t), 0.2, -0.3)
    rec.record(t, tuple(GIMBAL.fk_quat(q)), q, q, (0.1, 0.0, 0.0), 0.001, 1e-5, False, "", t)


def _mcap_messages(path) -> int:
    """The /gimbal/state messages the ``mcap`` package's reader finds in ``path``."""
    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages(topics=[STATE]))


def test_a_full_disk_raises_once_and_leaves_a_readable_file(tmp_path, full_disk):
    full_disk["limit"] = 40_000                 # room for the metadata and one chunk
    path = tmp_path / "r.mcap"
    rec = McapRecorder(path, CFG, rate_hz=200.0, meta={"config": CFG.name})
    with pytest.raises(RecordingError) as ei:
        for i in range(5000):
            _cycle(rec, i)
    n = rec.rows
    msg = str(ei.value)
    assert str(path) in msg and f"write failed after {n} cycles (No space left on device)" in msg
    assert "the run stopped, the cycles up to t_s = " in msg and "a finished MCAP file" in msg
    assert isinstance(ei.value.__cause__, OSError) and ei.value.__cause__.errno == errno.ENOSPC
    for i in range(n, n + 50):                  # then nothing more: no error, no write
        _cycle(rec, i)
    rec.note("stopped: something")
    rec.close()
    assert full_disk["made"][0].failures == 1 and full_disk["made"][0].closed
    kept = _mcap_messages(path)                 # the mcap reader opens it: a finished file, no index
    r = read_recording(path)
    assert 100 < kept == len(r) < n
    assert r.meta["config"] == CFG.name
    np.testing.assert_allclose(r["t_s"], 0.005 * np.arange(kept), atol=1e-9)   # the first cycles, all
    t_kept = float(msg.split("t_s = ")[1].split(" s")[0])
    assert t_kept == pytest.approx(r["t_s"][-1], abs=1e-3)


def test_a_file_that_cannot_be_finished_says_so_and_still_reads(tmp_path, full_disk, monkeypatch):
    full_disk["limit"] = 40_000
    path = tmp_path / "r.mcap"

    def pwrite(fd, data, offset):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(mcap_log.os, "pwrite", pwrite)
    rec = McapRecorder(path, CFG, rate_hz=200.0)
    with pytest.raises(RecordingError, match=r"could not be finished \(No space left on device\): gimbalctl "
                                             r"plot reads the whole records it holds"):
        for i in range(5000):
            _cycle(rec, i)
    rec.close()
    assert len(read_recording(path)) > 100       # cut after its last whole record: our reader reads it


def test_a_failure_while_writing_a_note_is_raised_by_the_next_cycle_or_close(tmp_path, full_disk):
    path = tmp_path / "r.mcap"
    rec = McapRecorder(path, CFG, rate_hz=200.0)
    for i in range(300):
        _cycle(rec, i)
    full_disk["made"][0].limit = 0              # the disk is full from now on
    rec.note("paused at 1.000 s")               # a note flushes the chunk: fails, but does not raise
    with pytest.raises(RecordingError, match="write failed after 300 cycles"):
        _cycle(rec, 300)
    rec.close()
    assert len(read_recording(path)) < 300      # the chunk that failed is not in it; what came before is

    path2 = tmp_path / "r2.mcap"
    rec = McapRecorder(path2, CFG, rate_hz=200.0)
    for i in range(10):
        _cycle(rec, i)
    full_disk["made"][1].limit = 0
    rec.note("stopped: interrupted")
    with pytest.raises(RecordingError, match="r2.mcap: write failed after 10 cycles"):
        rec.close()
    rec.close()                                 # once
    assert _mcap_messages(path2) == 0 and len(read_recording(path2)) == 0


def test_the_final_summary_failing_at_close_raises(tmp_path, full_disk):
    path = tmp_path / "r.mcap"
    rec = McapRecorder(path, CFG, rate_hz=200.0)
    for i in range(400):
        _cycle(rec, i)
    f = full_disk["made"][0]
    f.limit = f.tell() + 100                    # the last chunk does not fit
    with pytest.raises(RecordingError, match="write failed after 400 cycles"):
        rec.close()
    assert 0 < _mcap_messages(path) == len(read_recording(path)) < 400


def _captured_bus(monkeypatch) -> list:
    """The buses sessions open from now on (their servos' torque can be read after close)."""
    buses: list = []
    real = gimbalctl.api.open_bus

    def open_bus(url, cfg):
        buses.append(real(url, cfg))
        return buses[-1]

    monkeypatch.setattr(gimbalctl.api, "open_bus", open_bus)
    return buses


def test_play_with_a_failing_mcap_recording_stops_safely_and_reports(tmp_path, capsys, monkeypatch, full_disk):
    """Through the CLI: the run stops (torque off, the config's stop action), the summary is printed,
    exit 1, no plot; the file opens with the mcap reader and holds the first cycles."""
    buses = _captured_bus(monkeypatch)
    full_disk["limit"] = 60_000
    rec = tmp_path / "r.mcap"
    rc = main(["play", LOCK_PASS, "--record", str(rec), "--plot", str(tmp_path / "p.png"), "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 1
    assert f"recording {rec}: write failed after " in err and "(No space left on device)" in err
    assert "play " in out and "error after" in out and f"recording: {rec}" in out
    assert not (tmp_path / "p.png").exists()
    assert [bool(fw.torque_enabled) for fw in buses[0].world.servos] == [False, False, False]
    cycles = int(out.split(" cycles")[0].rsplit("(", 1)[1])
    kept = _mcap_messages(rec)
    r = read_recording(rec)
    assert 100 < kept == len(r) < cycles
    assert r.meta["trajectory"] == LOCK_PASS


def test_session_play_raises_recording_error_and_close_runs_the_stop_action(tmp_path, full_disk):
    """Through the API: the move stops mid-run with RecordingError (then holding, as between moves);
    closing the session runs the stop action (torque off) and raises nothing more."""
    full_disk["limit"] = 60_000
    rec = tmp_path / "s.mcap"
    with gimbalctl.connect(bus="sim://", config="yaw-pitch-roll", record=rec) as g:
        with pytest.raises(RecordingError, match="s.mcap: write failed after") as ei:
            g.play(LOCK_PASS)
        res = ei.value.run_result
        assert res.stopped_by == "error" and 300 < res.cycles < 1000
        assert [bool(fw.torque_enabled) for fw in g.bus.world.servos] == [True, True, True]   # holds
    assert [bool(fw.torque_enabled) for fw in g.bus.world.servos] == [False, False, False]
    assert 100 < _mcap_messages(rec) < res.cycles


def test_an_unfinished_file_reads_up_to_its_last_whole_record(tmp_path):
    """The process killed mid-run: the chunk being written has a placeholder length, and no footer."""
    path = tmp_path / "r.mcap"
    rec = McapRecorder(path, CFG, rate_hz=200.0)
    for i in range(700):
        _cycle(rec, i)
    data = path.read_bytes()                    # what a killed process leaves
    rec.close()
    assert not data.endswith(mcap_log.MCAP_MAGIC)
    r = read_mcap(data, "killed.mcap")
    assert 100 < len(r) < 700
    np.testing.assert_allclose(r["t_s"], 0.005 * np.arange(len(r)), atol=1e-9)
