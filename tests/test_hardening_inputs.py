"""Issue 19, input parsing: every malformed, huge or special input ends as an InputError naming the
file and line (CLI: ``gimbalctl: error: FILE:LINE: …``, exit 2), quotes at most a short excerpt,
and nothing a config or a fault says can add a line to a recording."""
from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from gimbalctl import files, targets
from gimbalctl.cli import main
from gimbalctl.config import load_config
from gimbalctl.errors import ConfigError, InputError, TrajectoryError
from gimbalctl.telemetry import Recorder, read_recording
from gimbalctl.trajectory import formats as trajectory_formats, parse_trajectory, read_trajectory
from gimbalctl.trajectory import reading as trajectory_reading

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
DEFAULT = (CONFIGS / "yaw-pitch-roll.toml").read_text()
TRAJ = Path(__file__).resolve().parent.parent / "trajectories" / "lock-pass.csv"
Q = "t,qw,qx,qy,qz\n"


def _cfg(tmp_path: Path, text: str | bytes, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    rc = main(list(argv))
    return rc, capsys.readouterr().err


# --------------------------------------------------------------------------- item 6: numbers, nesting, size

HUGE_JSON = {
    "int-400-digits": "1" * 400,            # was OverflowError (int too large to convert to float)
    "int-5000-digits": "1" * 5000,          # was ValueError (int digit limit)
    "float-400-digits": "1" * 400 + ".5",
    "exponent": "1e400",
}


@pytest.mark.parametrize("literal", HUGE_JSON.values(), ids=HUGE_JSON.keys())
def test_json_trajectory_huge_number_is_a_trajectory_error(literal):
    text = '[{"t": 0, "q": [1, 0, 0, 0]},\n {"t": %s, "q": [1, 0, 0, 0]}]' % literal
    with pytest.raises(TrajectoryError) as ei:
        parse_trajectory(text, fmt="json", name="f.json")
    assert ei.value.line == 2 and "out of range" in ei.value.message
    assert len(str(ei.value)) < 200


def test_json_trajectory_huge_number_in_a_quaternion_and_version():
    with pytest.raises(TrajectoryError, match="out of range"):
        parse_trajectory('[{"t": 0, "q": [%s, 0, 0, 0]}]' % ("9" * 5000), fmt="json")
    with pytest.raises(TrajectoryError, match="version .*not supported"):
        parse_trajectory('{"version": %s, "keyframes": []}' % ("9" * 5000), fmt="json")


@pytest.mark.parametrize("depth", [33, 100_000])
def test_json_trajectory_deep_nesting_is_refused_with_its_line(depth):
    text = "\n" + "[" * depth + "]" * depth
    with pytest.raises(TrajectoryError, match="nested deeper than 32") as ei:
        parse_trajectory(text, fmt="json")
    assert ei.value.line == 2


def test_config_huge_integers_name_the_key_or_line(tmp_path):
    p = _cfg(tmp_path, DEFAULT.replace("max_deg = 135", "max_deg = " + "1" * 400))
    with pytest.raises(ConfigError, match="out of range: TOML integers are 64-bit") as ei:
        load_config(p)
    assert ei.value.key == "joints[1].max_deg"
    p = _cfg(tmp_path, DEFAULT.replace("max_deg = 135", "max_deg = " + "1" * 5000))
    with pytest.raises(ConfigError, match="line 40: not valid TOML: a number is too long"):
        load_config(p)
    p = _cfg(tmp_path, DEFAULT.replace("id = 2", f"id = {2 ** 63}"))
    with pytest.raises(ConfigError, match="64-bit") as ei:
        load_config(p)
    assert ei.value.key == "joints[1].id"


@pytest.mark.parametrize("data, fragment", [
    (DEFAULT.encode("utf-16"), "UTF-16"),
    (b"\x00\x01\x02\xff\xfe" * 100, "binary"),
    (DEFAULT.encode().replace(b'name = "pitch"', b'name = "pi\xe7ch"'), "line 33: not UTF-8"),
], ids=["utf-16", "binary", "latin-1"])
def test_config_not_utf8_is_a_config_error(tmp_path, data, fragment):
    with pytest.raises(ConfigError, match="not UTF-8") as ei:
        load_config(_cfg(tmp_path, data))
    assert fragment in str(ei.value)


@pytest.mark.parametrize("depth", [20_000, 200])          # past the recursion limit / parsed, then walked
def test_config_deep_nesting_is_a_config_error(tmp_path, depth):
    p = _cfg(tmp_path, DEFAULT + "\nx = " + "[" * depth + "]" * depth + "\n")
    with pytest.raises(ConfigError, match="nested deeper than 32"):
        load_config(p)


def test_config_of_100k_nested_levels_is_refused_by_its_size(tmp_path):
    p = _cfg(tmp_path, DEFAULT + "\nx = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ConfigError, match=r"larger than 64 KiB \(65536 bytes\), the most a config file may have"):
        load_config(p)


def test_keyframe_count_is_bounded_and_refused_early(monkeypatch):
    monkeypatch.setattr(trajectory_reading, "MAX_KEYFRAMES", 5)
    ok = Q + "".join(f"{i},1,0,0,0\n" for i in range(5))
    assert len(parse_trajectory(ok, fmt="csv")) == 5
    with pytest.raises(TrajectoryError, match="more than 5 keyframes") as ei:
        parse_trajectory(ok + "5,1,0,0,0\n" + "x\n" * 1000, fmt="csv")
    assert ei.value.line == 7                   # refused at the first keyframe too many, not at the end
    tum = "".join(f"{i} 0 0 0 0 0 0 1\n" for i in range(6))
    with pytest.raises(TrajectoryError, match="more than 5 keyframes"):
        parse_trajectory(tum, fmt="tum")
    js = "[" + ",\n".join('{"t": %d, "q": [1, 0, 0, 0]}' % i for i in range(30)) + "]"
    with pytest.raises(TrajectoryError, match="at most 5 keyframes"):
        parse_trajectory(js, fmt="json")
    with pytest.raises(TrajectoryError, match="more than 5 keyframes"):
        parse_trajectory("[" + ",".join('{"t": %d}' % i for i in range(6)) + "]", fmt="json")


def test_file_size_is_refused_before_reading(tmp_path, monkeypatch):
    monkeypatch.setattr(trajectory_formats, "MAX_TRAJECTORY_BYTES", 1000)
    p = tmp_path / "big.csv"
    p.write_text(Q + "0,1,0,0,0\n" * 200)
    with pytest.raises(TrajectoryError, match=r"2014 bytes is larger than 1000 bytes, the most a "
                                              r"trajectory file may have") as ei:
        read_trajectory(p)
    assert ei.value.file == str(p)


def test_cli_prints_file_and_line_and_exits_2(tmp_path, capsys):
    p = tmp_path / "big.json"
    p.write_text('[{"t": 0, "q": [1, 0, 0, 0]},\n{"t": %s, "q": [1, 0, 0, 0]}]' % ("1" * 5000))
    rc, err = _cli(capsys, "check", str(p))
    assert rc == 2 and err.startswith(f"gimbalctl: error: {p}:2: ") and "Traceback" not in err
    c = _cfg(tmp_path, DEFAULT.encode("utf-16"))
    rc, err = _cli(capsys, "check", str(TRAJ), "--config", str(c))
    assert rc == 2 and err.startswith(f"gimbalctl: error: {c}: line 1: not UTF-8")


# --------------------------------------------------------------------------- item 8: short quotes

LONG = "x" * 10_000_000


@pytest.mark.parametrize("fmt, text", [
    ("csv", Q + "0,1,0,0,0\n" + LONG + ",1,0,0,0\n"),
    ("csv", "t," + LONG + "\n0,1\n"),
    ("csv", "# euler: " + LONG + "\nt,yaw_deg,pitch_deg,roll_deg\n"),
    ("tum", "0 0 0 0 0 0 0 " + LONG + "\n"),
    ("json", '[{"t": 0, "%s": 1}]' % LONG),
    ("json", '[{"t": "%s", "q": [1, 0, 0, 0]}]' % LONG),
    ("json", '{"format": "%s", "keyframes": []}' % LONG),
], ids=["csv-field", "csv-column", "csv-euler", "tum-field", "json-key", "json-value", "json-format"])
def test_a_huge_line_is_quoted_as_a_short_excerpt(fmt, text):
    with pytest.raises(TrajectoryError) as ei:
        parse_trajectory(text, fmt=fmt, name="f")
    msg = str(ei.value)
    assert len(msg) < 400, msg[:400]
    assert "…(10000000 bytes)" in msg or "…(1000" in msg


def test_live_line_errors_are_short():
    with pytest.raises(InputError) as ei:
        targets.parse_json_target('{"q": "' + LONG + '"}')
    assert len(str(ei.value)) < 200


def test_excerpt_escapes_and_shortens():
    assert files.excerpt("ab") == "'ab'"
    assert files.excerpt("a\nb\x1b") == "'a\\nb\\x1b'"
    e = files.excerpt("é" * 100)
    assert e.startswith("'" + "é" * 60 + "'…(200 bytes)")


# --------------------------------------------------------------------------- item 9: control characters

@pytest.mark.parametrize("old, new, key", [
    ('name = "yaw-pitch-roll"', 'name = "ypr\\n1,2,3"', "gimbal.name"),
    ('name = "yaw-pitch-roll"', 'name = "ypr\\u202e"', "gimbal.name"),      # bidi override (format char)
    ("[orientations.home]", '[orientations."ho\\rme"]', "orientations"),
    ('name = "yaw"', 'name = "ya\\tw"', "joints[0].name"),
])
def test_config_names_with_control_characters_are_refused(tmp_path, old, new, key):
    with pytest.raises(ConfigError) as ei:
        load_config(_cfg(tmp_path, DEFAULT.replace(old, new, 1)))
    assert ei.value.key == key
    assert "\n" not in str(ei.value) and "\r" not in str(ei.value)


def _record(path: Path, meta: dict[str, str], fault: str = "", note: str | None = None,
            names: tuple[str, ...] = ("yaw", "pitch", "roll")) -> None:
    with Recorder(path, names, meta=meta) as rec:
        rec.record(0.0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 1e-4, False)
        rec.record(0.005, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 1e-4, False, fault=fault)
        if note is not None:
            rec.note(note)


def test_recording_header_cannot_be_broken(tmp_path):
    p = tmp_path / "r.csv"
    meta = {"config": "ypr\n1,2,3", "trajectory": "C:\\data\\n.csv\r\n# x: y", "we:ird\nkey": "\u2028v\x00"}
    fault = "servo 2 (pitch) hardware error\nline two,\"quoted\""
    _record(p, meta, fault=fault, note="stopped\nby: fault")
    lines = p.read_text(encoding="utf-8").split("\n")
    assert len(lines) == 1 + 3 + 1 + 1 + 2 + 1 + 1      # title, meta, units, header, rows, note, ''
    r = read_recording(p)
    assert len(r) == 2
    assert {k: r.meta[k] for k in meta} == meta
    assert r.faults == [fault]


def test_recording_joint_names_stay_on_one_line(tmp_path):
    p = tmp_path / "r.csv"
    _record(p, {}, names=("ya\nw", "pi,tch", "roll"))
    r = read_recording(p)
    assert len(r) == 2 and r.joint_names == ["ya\\nw", "pi,tch", "roll"]


def test_recording_reader_tolerates_stray_escapes_and_carriage_returns(tmp_path):
    p = tmp_path / "r.csv"
    _record(p, {"path": "C:\\q\\U99999999"})
    assert read_recording(p).meta["path"] == "C:\\q\\U99999999"
    text = p.read_text()
    p.write_text(text.replace("\n", "\r\n"))
    assert len(read_recording(p)) == 2
    lines = text.split("\n")
    lines[-2] = lines[-2].replace(",0,", ",0\r1,", 1)
    p.write_text("\n".join(lines))
    with pytest.raises(TrajectoryError) as ei:
        read_recording(p)
    assert ei.value.line is not None


@pytest.mark.parametrize("text", ["plain", "ypr\n1,2,3", "a\\nb", "\\", "\x00\x1b\x7f\x85\u2028\u2029\ufeff",
                                  "\U0001f600\U000e0001", "\\x41\\u0041"])
def test_escape_line_round_trips_on_one_line(text):
    e = files.escape_line(text)
    assert e.isprintable() and files.unescape_line(e) == text


# --------------------------------------------------------------------------- item 10: special files

def _fifo(tmp_path: Path) -> Path:
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    p = tmp_path / "pipe.csv"
    os.mkfifo(p)
    return p


def _within(seconds: float, fn):
    """Run ``fn`` in a thread; fail (instead of hanging the suite) if it does not return in time."""
    out: list = []

    def run():
        try:
            fn()
        except BaseException as e:           # noqa: BLE001 - handed to the test
            out.append(e)
        else:
            out.append(None)
    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(seconds)
    assert out, f"still blocked after {seconds} s"
    return out[0]


def test_fifo_is_refused_without_blocking(tmp_path):
    p = _fifo(tmp_path)
    for fn, cls in ((lambda: read_trajectory(p), TrajectoryError), (lambda: load_config(p), ConfigError),
                    (lambda: read_recording(p), TrajectoryError)):
        e = _within(10, fn)
        assert isinstance(e, cls) and "named pipe (FIFO), not a regular file" in str(e), e


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_dev_zero_is_refused():
    with pytest.raises(TrajectoryError, match="character device, not a regular file"):
        read_trajectory("/dev/zero")
    with pytest.raises(ConfigError, match="character device, not a regular file"):
        load_config("/dev/zero")
    with pytest.raises(TrajectoryError, match="character device, not a regular file"):
        read_recording("/dev/zero")


def test_directory_and_missing_file(tmp_path):
    with pytest.raises(TrajectoryError, match="is a directory, not a regular file"):
        read_trajectory(tmp_path)
    with pytest.raises(TrajectoryError, match="no such file"):
        read_recording(tmp_path / "absent.csv")


def test_endless_stdin_is_refused(monkeypatch):
    import io
    import sys
    monkeypatch.setattr(trajectory_formats, "MAX_TRAJECTORY_BYTES", 100)
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(b"\0" * 10_000)))
    with pytest.raises(TrajectoryError, match="standard input is larger than 100 bytes"):
        read_trajectory("-")


# --------------------------------------------------------------------------- item 3: live lines

@pytest.mark.parametrize("line, fragment", [
    ('{"q": [%s, 0, 0, 0]}' % ("1" * 400), "finite numbers"),             # was OverflowError
    ('{"look_at": [%s, 0, 0]}' % ("1" * 4000), "finite numbers"),         # was ValueError (4300-digit limit)
    ('{"q": [%s, 0, 0, 0]}' % ("1" * 5000), "longer than 4096 bytes"),
    ("[" * 1000 + "]" * 1000, "nested deeper than 8"),                    # was RecursionError
    ('{"q": [1, 0, 0, 0], "x": ' + "[" * 9 + "]" * 9 + "}", "nested deeper than 8"),
    (" " * 5000, "longer than 4096 bytes"),
])
def test_live_line_is_parsed_under_size_and_depth_caps(line, fragment):
    with pytest.raises(InputError, match=fragment):
        targets.parse_json_target(line)


def test_live_line_brackets_inside_strings_are_not_nesting():
    line = '{"q": [1, 0, 0, 0], "note": "[[[[[[[[[[[[{{{{{{{{\\"[[["}'
    assert targets.parse_json_target(line) == (1.0, 0.0, 0.0, 0.0)


def test_look_at_huge_and_tiny_directions():
    assert targets.parse_json_target('{"look_at": [1e300, 0, 0]}') == pytest.approx((1, 0, 0, 0))
    assert targets.parse_json_target('{"look_at": [0, 1e300, 0]}') == \
        pytest.approx(targets.parse_json_target('{"look_at": [0, 1, 0]}'))
    with pytest.raises(InputError, match="zero"):
        targets.parse_json_target('{"look_at": [1e-300, 0, 0]}')


def test_a_huge_rotation_vector_reads_without_overflow(tmp_path):
    """The exp kernel's small-angle series was evaluated everywhere (and overflowed at 1e77 rad,
    an error under the suite's warnings-as-errors); it is now evaluated only where it is used."""
    import warnings

    import numpy as np

    from gimbalctl.trajectory import read_trajectory

    f = tmp_path / "rv.csv"
    f.write_text("t,rx,ry,rz\n0,0,0,0\n1,1.16e77,0,0\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = read_trajectory(f)
    assert np.isfinite(t.quats).all() and np.allclose(np.linalg.norm(t.quats, axis=1), 1.0)
