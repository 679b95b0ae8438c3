"""An MCAP recording carries ``src_t_s`` (the file's time of each pose played) as the CSV does: the same
short sim:// play recorded both ways gives the same t_s / traj_t_s / src_t_s under --retime, --follow and
--smooth; the field decodes with the independent ``mcap`` + mcap-ros2-support readers; and a recording
made before the field existed (the older GimbalState layout) still reads back, without the column."""
from __future__ import annotations


import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap")

from mcap.reader import make_reader  # noqa: E402

from gimbalctl.channels import STATE, STATE_LAYOUTS, STATE_MSG, STATE_SCHEMA_NAME  # noqa: E402
from gimbalctl.cli import main  # noqa: E402
from gimbalctl.telemetry import read_recording  # noqa: E402

from foxglove_client import decoder_for  # noqa: E402
from conftest import write_swing


def _swing(path):
    return write_swing(path, 50.0)       # from 50 s: an absolute start


@pytest.fixture(scope="module")
def swing(tmp_path_factory):
    return _swing(tmp_path_factory.mktemp("src") / "swing.csv")


@pytest.mark.parametrize("opts", [["--retime"], ["--follow"], ["--smooth", "0.3"]], ids=lambda o: o[0][2:])
def test_the_mcap_carries_the_csvs_src_time(swing, tmp_path, opts, capsys):
    recs = {}
    for ext in ("csv", "mcap"):
        rec = tmp_path / f"run.{ext}"
        assert main(["play", str(swing), *opts, "--record", str(rec), "--no-progress"]) == 0
        recs[ext] = read_recording(rec)
    a, b = recs["csv"], recs["mcap"]
    assert len(a) == len(b) > 300 and "src_t_s" in b.columns
    assert list(b.columns)[:3] == ["t_s", "traj_t_s", "src_t_s"]
    for col in ("t_s", "traj_t_s", "src_t_s"):
        assert np.array_equal(np.isnan(a[col]), np.isnan(b[col])), col
        ok = ~np.isnan(a[col])
        np.testing.assert_allclose(b[col][ok], a[col][ok], atol=1e-6, err_msg=col)   # the CSV has 6 decimals
    m = np.isfinite(b["traj_t_s"])
    src, played = b["src_t_s"][m], b["traj_t_s"][m]
    assert src[0] == pytest.approx(0.0, abs=1e-6) and np.all(np.diff(src) >= -1e-9)
    if opts[0] == "--follow":               # the source's own clock, within the file (its last pose while settling)
        np.testing.assert_allclose(src, np.minimum(played, 2.0), atol=1e-9)
    else:                                   # retimed or eased: the file's time is not the played time
        assert src[-1] == pytest.approx(2.0, abs=1e-6) and played[-1] > src[-1] + 0.3


def test_src_time_decodes_with_the_mcap_reader(swing, tmp_path):
    rec = tmp_path / "run.mcap"
    assert main(["play", str(swing), "--retime", "--record", str(rec), "--no-progress"]) == 0
    with open(rec, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None                 # a finished file with its index
        msgs = [(s, m) for s, c, m in reader.iter_messages(topics=[STATE])]
    assert msgs and msgs[0][0].name == STATE_SCHEMA_NAME and msgs[0][0].data.decode() == STATE_MSG
    assert "float64 src_t_s" in STATE_MSG
    dec = decoder_for(STATE_SCHEMA_NAME, "ros2msg", msgs[0][0].data)
    src = np.array([dec(m.data).src_t_s for _, m in msgs])
    np.testing.assert_allclose(src, read_recording(rec)["src_t_s"], equal_nan=True)
    assert np.nanmax(src) == pytest.approx(2.0, abs=1e-6)


def test_a_recording_of_the_layout_before_src_time_still_reads(swing, tmp_path):
    """The same cycles written with the GimbalState schema of before (no src_t_s): read back without
    that column, every other column as in the present layout's recording."""
    import foxglove

    new = tmp_path / "new.mcap"
    assert main(["play", str(swing), "--smooth", "0.3", "--record", str(new), "--no-progress"]) == 0
    old_msg = next(k for k in STATE_LAYOUTS if k != STATE_MSG)
    assert old_msg == STATE_MSG.replace("float64 src_t_s\n", "")
    old = tmp_path / "old.mcap"
    ctx = foxglove.Context()
    ch = foxglove.Channel(STATE, schema=foxglove.Schema(name=STATE_SCHEMA_NAME, encoding="ros2msg",
                                                        data=old_msg.encode()),
                          message_encoding="cdr", context=ctx, metadata={"joints": "yaw,pitch,roll"})
    with open(new, "rb") as f, foxglove.open_mcap(str(old), context=ctx):
        for _, _, m in make_reader(f).iter_messages(topics=[STATE]):
            ch.log(m.data[:20] + m.data[28:], log_time=m.log_time)       # the 8 bytes of src_t_s left out
    a, b = read_recording(new), read_recording(old)
    assert "src_t_s" in a.columns and "src_t_s" not in b.columns
    assert set(b.columns) == set(a.columns) - {"src_t_s"} and len(a) == len(b)
    for col in b.columns:
        np.testing.assert_array_equal(b[col], a[col], err_msg=col)
