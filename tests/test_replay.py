"""``gimbalctl play REC``: a recording (CSV or MCAP) replayed as a trajectory; ``play --joints`` a solve output."""
from __future__ import annotations

import numpy as np
import pytest

from gimbalctl.cli import main
from gimbalctl.telemetry import read_recording

from conftest import TRAJECTORIES

LOCK_PASS = str(TRAJECTORIES / "lock-pass.csv")
JOINTS = ("yaw", "pitch", "roll")


def _commanded(path) -> tuple[np.ndarray, np.ndarray]:
    """(trajectory time, commanded joints (N, 3) deg) of the trajectory part of a recording."""
    r = read_recording(path)
    m = np.isfinite(r["traj_t_s"])
    return r["traj_t_s"][m], np.column_stack([r[f"cmd_{n}_deg"][m] for n in JOINTS])


def _max_diff(a, b) -> np.ndarray:
    (ta, ca), (tb, cb) = _commanded(a), _commanded(b)
    assert tb[0] == pytest.approx(ta[0], abs=1e-6) and tb[-1] == pytest.approx(ta[-1], abs=0.01)
    on_a = np.column_stack([np.interp(ta, tb, cb[:, k]) for k in range(3)])
    return np.abs(on_a - ca).max(axis=0)


@pytest.fixture(scope="module")
def originals(tmp_path_factory):
    d = tmp_path_factory.mktemp("orig")
    out = {}
    for kind in ("csv", "mcap"):
        out[kind] = d / f"orig.{kind}"
        assert main(["play", LOCK_PASS, "--record", str(out[kind])]) == 0
    return out


@pytest.mark.parametrize("kind", ["csv", "mcap"])
def test_replay_target_follows_the_original_commanded_path(originals, kind, tmp_path, capsys):
    again = tmp_path / "again.csv"
    assert main(["play", str(originals[kind]), "--record", str(again)]) == 0
    assert f"play {originals[kind]}: end" in capsys.readouterr().out
    assert (_max_diff(originals[kind], again) < 0.01).all()       # degrees
    assert read_recording(again).meta["replay"] == "target"


@pytest.mark.parametrize("kind", ["csv", "mcap"])
def test_replay_measured_follows_what_the_gimbal_did(originals, kind, tmp_path):
    again = tmp_path / "again.mcap"
    assert main(["play", str(originals[kind]), "--replay", "measured", "--record", str(again)]) == 0
    # the original's measured path lags its commanded one by the servo's tracking error (< 0.4° here)
    assert (_max_diff(originals[kind], again) < 1.0).all()
    assert read_recording(again).meta["replay"] == "measured"


def test_replay_goes_through_the_checks(originals, capsys):
    assert main(["play", str(originals["csv"]), "--check-only"]) == 0
    assert "playable" in capsys.readouterr().out
    # played 8× faster the recorded path exceeds the joint limits: refused unless --retime
    assert main(["play", str(originals["csv"]), "--rate-scale", "8", "--check-only"]) == 3     # not playable
    assert main(["play", str(originals["csv"]), "--rate-scale", "8"]) == 2
    assert "--retime" in capsys.readouterr().err
    assert main(["play", str(originals["csv"]), "--rate-scale", "8", "--retime"]) == 0
    assert "retimed from" in capsys.readouterr().out


def test_a_recording_of_other_joints_is_refused(originals, tmp_path, capsys):
    text = originals["csv"].read_text().replace("_yaw_", "_pan_")
    other = tmp_path / "other.csv"
    other.write_text(text)
    rec = tmp_path / "never.csv"
    assert main(["play", str(other), "--record", str(rec)]) == 2
    err = capsys.readouterr().err
    assert "its joints are pan, pitch, roll" in err and "yaw, pitch, roll" in err
    assert not rec.exists()                            # refused before anything opened
    # an MCAP recording of the other joint order, played with the default config
    mc = tmp_path / "ypr-other.mcap"
    assert main(["point", "--euler", "ZYX:10,5,0", "--degrees", "-c", "yaw-roll-pitch", "--record", str(mc)]) == 0
    capsys.readouterr()
    for mode in ("target", "measured"):
        assert main(["play", str(mc), "--replay", mode]) == 2
        assert "its joints are yaw, roll, pitch" in capsys.readouterr().err


def test_replay_option_only_for_recordings(capsys):
    assert main(["play", LOCK_PASS, "--replay", "measured"]) == 2
    assert "--replay: only for a recording" in capsys.readouterr().err
    assert main(["play"]) == 2
    assert "give a trajectory file" in capsys.readouterr().err


def test_play_joints_of_solve(originals, tmp_path, capsys):
    joints = tmp_path / "joints.csv"
    assert main(["solve", LOCK_PASS, "-o", str(joints)]) == 0
    again = tmp_path / "again.csv"
    assert main(["play", "--joints", str(joints), "--record", str(again)]) == 0
    assert (_max_diff(originals["csv"], again) < 0.01).all()
    bad = tmp_path / "bad.csv"
    bad.write_text(joints.read_text().replace("yaw_deg", "pan_deg"))
    assert main(["play", "--joints", str(bad)]) == 2
    assert "its joints are pan, pitch, roll" in capsys.readouterr().err
    assert main(["play", LOCK_PASS, "--joints", str(joints)]) == 2
    assert "not both" in capsys.readouterr().err
