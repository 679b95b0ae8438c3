"""MCAP recordings (--record run.mcap): every cycle of the CSV recording of the same sim:// run, schemas
that decode with independent decoders (mcap reader, google.protobuf, mcap-ros2-support), metadata, plots,
notes, files cut short, and files that are not gimbalctl recordings."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap")

from mcap.reader import make_reader  # noqa: E402

from gimbalctl import __version__  # noqa: E402
from gimbalctl.channels import STATE, TF  # noqa: E402
from gimbalctl.cli import main  # noqa: E402
from gimbalctl.config import load_config  # noqa: E402
from gimbalctl.errors import InputError, TrajectoryError  # noqa: E402
from gimbalctl.kinematics import Gimbal  # noqa: E402
from gimbalctl.mcap_log import McapRecorder  # noqa: E402
from gimbalctl.telemetry import read_recording  # noqa: E402

from conftest import CONFIGS, TRAJECTORIES  # noqa: E402
from foxglove_client import chain_quat, decoder_for, same_rotation  # noqa: E402

CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")
GIMBAL = Gimbal.from_config(CFG)
TRAJ = TRAJECTORIES / "lock-pass.csv"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same deterministic sim:// run recorded once as CSV and once as MCAP."""
    d = tmp_path_factory.mktemp("runs")
    for ext in ("csv", "mcap"):
        assert main(["play", str(TRAJ), "--record", str(d / f"run.{ext}")]) == 0
    return d / "run.csv", d / "run.mcap"


def test_every_cycle_of_the_csv_is_in_the_mcap(runs):
    csv, mcap = runs
    a, b = read_recording(csv), read_recording(mcap)
    assert len(a) == len(b) > 1000
    assert b.joint_names == a.joint_names == list(CFG.joint_names)
    for col, tol in (("t_s", 1e-6), ("target_qw", 1e-9), ("target_qy", 1e-9), ("cmd_pitch_deg", 1e-5),
                     ("meas_yaw_deg", 1e-5), ("vel_roll_deg_s", 1e-4), ("err_deg", 1e-5), ("overrun", 0)):
        np.testing.assert_allclose(b[col], a[col], atol=tol, err_msg=col)
    assert np.array_equal(np.isnan(a["traj_t_s"]), np.isnan(b["traj_t_s"]))
    ok = ~np.isnan(a["traj_t_s"])
    np.testing.assert_allclose(b["traj_t_s"][ok], a["traj_t_s"][ok], atol=1e-6)
    assert b.meta["trajectory"] == a.meta["trajectory"] == str(TRAJ)
    assert b.meta["config"] == CFG.name and b.faults == a.faults == []


def test_schemas_decode_and_metadata_holds(runs):
    csv, mcap = runs
    rows = len(read_recording(csv))
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        assert counts[STATE] == counts[TF] == counts["/gimbal/target"] == rows and counts["/gimbal/scene"] == 1
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        decoders: dict[int, object] = {}
        pending: dict[int, object] = {}
        checked = 0
        for schema, channel, message in reader.iter_messages():
            dec = decoders.get(channel.id)
            if dec is None:
                dec = decoders[channel.id] = decoder_for(schema.name, schema.encoding, schema.data)
            msg = dec(message.data)
            if channel.topic == STATE:
                pending[message.log_time] = msg
            elif channel.topic == TF:
                st = pending.pop(message.log_time)
                assert same_rotation(chain_quat(list(msg.transforms)), GIMBAL.fk_quat(np.radians(st.meas_deg)))
                checked += 1
            elif channel.topic == "/gimbal/scene":
                assert {e.frame_id for e in msg.entities} == {"base", "yaw_link", "pitch_link", "roll_link",
                                                              "payload", "target"}
    assert checked == rows
    assert meta["gimbalctl"]["version"] == __version__
    assert meta["gimbalctl"]["trajectory"] == str(TRAJ) and meta["gimbalctl"]["bus"] == "sim://"
    assert meta["gimbalctl"]["joints"] == "yaw,pitch,roll" and meta["gimbalctl"]["rate_hz"] == "200"
    assert meta["config"]["name"] == CFG.name
    assert meta["config"]["toml"] == (CONFIGS / "yaw-pitch-roll.toml").read_text()
    assert meta["options"]["record"] == str(mcap) and meta["options"]["lead"] == "auto"


def test_plot_of_an_mcap_recording(runs, tmp_path, capsys):
    _, mcap = runs
    assert main(["plot", str(mcap), "-o", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _write(path, n, note=None):
    rec = McapRecorder(path, CFG, rate_hz=200.0, meta={"config": CFG.name})
    for i in range(n):
        t = 0.005 * i
        q = (0.1 * math.sin(t), 0.2, -0.3)
        rec.record(t, tuple(GIMBAL.fk_quat(q)), q, q, (0.1, 0.0, 0.0), 0.001, 1e-5, i % 7 == 0,
                   "missed read (timeout)" if i == 3 else "", t)
    if note:
        rec.note(note)
    rec.close()


def test_note_fault_and_commanded_velocity(tmp_path):
    p = tmp_path / "r.mcap"
    _write(p, 20, note="stopped: interrupted")
    r = read_recording(p)
    assert len(r) == 20 and r.meta["stopped"] == "interrupted" and r.faults == ["missed read (timeout)"]
    assert r["overrun"].sum() == 3
    v = r["cmd_vel_yaw_deg_s"]
    assert v[0] == 0.0
    np.testing.assert_allclose(v[1:], np.diff(r["cmd_yaw_deg"]) * 200.0, rtol=1e-9)
    with open(p, "rb") as f:
        logs = [(s, m) for s, c, m in make_reader(f).iter_messages(topics=["/gimbal/log"])]
    assert decoder_for(logs[0][0].name, "protobuf", logs[0][0].data)(logs[0][1].data).message == \
        "stopped: interrupted"


def test_a_file_cut_short_keeps_its_cycles(tmp_path):
    p = tmp_path / "r.mcap"
    _write(p, 1500)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    n = len(read_recording(cut))
    assert 0 < n < 1500


def test_not_a_gimbalctl_recording(tmp_path):
    import foxglove

    p = tmp_path / "other.mcap"
    ctx = foxglove.Context()
    ch = foxglove.Channel("/hello", context=ctx)
    with foxglove.open_mcap(str(p), context=ctx):
        ch.log({"x": 1})
    with pytest.raises(TrajectoryError, match="no /gimbal/state channel"):
        read_recording(p)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    with pytest.raises(TrajectoryError, match="not a valid MCAP file"):
        read_recording(bad)


def test_unwritable_mcap_path_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="cannot write recording"):
        McapRecorder(tmp_path / "no" / "such" / "dir.mcap", CFG, rate_hz=200.0)
