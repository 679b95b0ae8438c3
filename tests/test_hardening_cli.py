"""Issue 19, the CLI and live part: outputs never destroy inputs and are checked before anything
moves; the live readers survive any line, are bounded per wakeup (a flood cannot starve the loop)
and rate-limit their warnings; paced sim:// counts wall-clock overruns; ``--udp [::1]:PORT``."""
from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.bus import open_bus
from gimbalctl.cli import main
from gimbalctl import live as live_in
from gimbalctl.commands import control
from gimbalctl.config import load_config
from gimbalctl.controller import Controller, ControllerOptions
from gimbalctl.tracking import LiveTarget, track
from gimbalctl.errors import InputError
from gimbalctl.kinematics import Gimbal
from gimbalctl.telemetry import read_recording

from conftest import CONFIGS, GIMBALCTL

CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")
GIMBAL = Gimbal.from_config(CFG)
TRAJ = "# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n0.5,20,10,0\n"


def _target(yaw: float, pitch: float = 0.0) -> bytes:
    return json.dumps({"euler": [yaw, pitch, 0], "seq": "ZYX", "degrees": True}).encode() + b"\n"


def _final_orientation(rec_path: Path) -> np.ndarray:
    r = read_recording(rec_path)
    return GIMBAL.fk_quat(np.radians([r[f"meas_{n}_deg"][-1] for n in CFG.joint_names]))


def _near(rec_path: Path, yaw: float, pitch: float = 0.0) -> bool:
    want = so3.euler_to_quat(np.radians([yaw, pitch, 0]), "ZYX")
    return so3.quat_distance(_final_orientation(rec_path), want) < math.radians(1.0)


def _free_udp_port(family: int = socket.AF_INET, host: str = "127.0.0.1") -> int:
    s = socket.socket(family, socket.SOCK_DGRAM)
    s.bind((host, 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _summary_counts(out: str) -> tuple[int, int]:
    m = re.search(r"\((\d+) cycles, (\d+) overruns", out)
    assert m, out
    return int(m[1]), int(m[2])


@pytest.fixture
def flight(tmp_path: Path) -> Path:
    p = tmp_path / "flight.csv"
    p.write_text(TRAJ)
    return p


# --------------------------------------------------------------------------- item 2: outputs never overwrite inputs

def _links(flight: Path) -> tuple[Path, Path]:
    hard, soft = flight.parent / "hard.csv", flight.parent / "soft.csv"
    os.link(flight, hard)
    soft.symlink_to(flight)
    return hard, soft


@pytest.mark.parametrize("argv", [
    ["play", "{f}", "--plot", "{d}/flight.png"],          # the implicit recording <plot>.csv is the input
    ["play", "{f}", "--record", "{f}"],
    ["play", "{f}", "--record", "{d}/hard.csv"],           # the same file under another name
    ["play", "{f}", "--record", "{d}/soft.csv"],
    ["solve", "{f}", "-o", "{f}"],
    ["solve", "{f}", "-o", "{d}/hard.csv"],
    ["convert", "{f}", "{d}/soft.csv"],
    ["plot", "{f}", "-o", "{d}/hard.csv"],
])
def test_an_output_that_is_an_input_is_refused(argv, flight, tmp_path, capsys):
    _links(flight)
    rc = main([a.format(f=flight, d=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "would overwrite the input" in err
    assert flight.read_text() == TRAJ


def test_a_recording_over_the_config_is_refused(tmp_path, capsys):
    cfg = tmp_path / "g.toml"
    text = (CONFIGS / "yaw-pitch-roll.toml").read_text()
    cfg.write_text(text)
    assert main(["point", "--euler", "ZYX:10,0,0", "--degrees", "--config", str(cfg), "--record", str(cfg)]) == 2
    assert "is the config" in capsys.readouterr().err
    assert cfg.read_text() == text


def test_two_outputs_in_one_file_are_refused(flight, tmp_path, capsys):
    out = tmp_path / "x.png"
    assert main(["play", str(flight), "--record", str(out), "--plot", str(out)]) == 2
    assert "give each output its own file" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("what", ["bus", "mjcf"])
def test_a_bad_bus_or_model_never_truncates_the_recording(what, flight, tmp_path, capsys):
    rec = tmp_path / "rec.csv"
    rec.write_text("precious\n")
    if what == "bus":
        extra = ["--bus", "nope://"]
    else:
        bad = tmp_path / "bad.toml"
        bad.write_text((CONFIGS / "yaw-pitch-roll.toml").read_text().replace(
            'mjcf = "yaw-pitch-roll.xml"', 'mjcf = "missing.xml"'))
        extra = ["--config", str(bad)]
    assert main(["play", str(flight), "--record", str(rec), *extra]) == 2
    assert rec.read_text() == "precious\n"
    assert "nope" in capsys.readouterr().err if what == "bus" else True


# --------------------------------------------------------------------------- item 7: checked before moving; exit 1 after

@pytest.mark.parametrize("argv,why", [
    (["--plot", "/nonexistent/x.png"], "directory /nonexistent does not exist"),
    (["--record", "/nonexistent/r.csv"], "directory /nonexistent does not exist"),
    (["--record", "{d}"], "is a directory"),
    (["--plot", "{d}/x.nosuchformat"], "matplotlib cannot write .nosuchformat"),
])
@pytest.mark.parametrize("cmd", [["play", "{f}"], ["point", "--euler", "ZYX:10,0,0", "--degrees"], ["home"]])
def test_an_output_that_cannot_be_written_is_refused_before_moving(cmd, argv, why, flight, tmp_path, capsys):
    rc = main([a.format(f=flight, d=tmp_path) for a in cmd + argv])
    out, err = capsys.readouterr()
    assert rc == 2, err
    assert why in err
    assert "after" not in out and "recording:" not in out       # no run summary: nothing moved
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.csv"]


def test_plot_without_matplotlib_is_refused_before_moving(flight, tmp_path, capsys, monkeypatch):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)          # import matplotlib → ImportError
    rc = main(["play", str(flight), "--plot", str(tmp_path / "p.png")])
    out, err = capsys.readouterr()
    assert rc == 2 and "needs matplotlib" in err
    assert "after" not in out and not (tmp_path / "p.csv").exists()


def test_a_plot_failing_after_the_run_is_exit_1_with_the_summary(flight, tmp_path, capsys, monkeypatch):
    def fail(*a, **k):
        raise InputError(f"{tmp_path / 'p.png'}: cannot write plot: No space left on device")

    monkeypatch.setattr(control, "plot_recording", fail)
    rc = main(["play", str(flight), "--plot", str(tmp_path / "p.png")])
    out, err = capsys.readouterr()
    assert rc == 1, err
    assert f"play {flight}: end after" in out and "recording:" in out
    assert "the run is done, the plot failed" in err and "No space left" in err
    assert len(read_recording(tmp_path / "p.csv")) > 50


# --------------------------------------------------------------------------- item 3: the readers survive any line

def _track_stdin(data: bytes, rec: Path, max_time: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([GIMBALCTL, "track", "--stdin", "--timeout", "60", "--max-time", str(max_time),
                           "--record", str(rec)], input=data, capture_output=True, timeout=120)


def test_track_stdin_survives_any_line_and_ends_at_eof(tmp_path):
    lines = [_target(10),
             b'{"euler": [1' + b"0" * 400 + b', 0, 0], "seq": "ZYX", "degrees": true}\n',   # OverflowError
             b'{"q": [' + b"1" * 5000 + b', 0, 0, 0]}\n',                                  # ValueError
             b"[" * 1000 + b"]" * 1000 + b"\n",                                           # RecursionError
             b'{"q": [1, 0, 0, 0]}\xff\xfe\n',                                              # not UTF-8
             b'{"q": [1, 0, 0, 0], "pad": "' + b"x" * (10 << 20) + b'"}\n',                # 10 MB
             _target(30, 20)]
    rec = tmp_path / "t.csv"
    p = _track_stdin(b"".join(lines), rec)
    err = p.stderr.decode("utf-8", "replace")
    assert p.returncode == 0, err[-2000:]
    assert len(p.stderr) < 10_000                    # nothing quoted whole
    for n in (2, 3, 4, 5):
        assert f"stdin:{n}:" in err
    assert "stdin:6: line longer than 4096 bytes (skipped)" in err
    assert "2 targets received" in err
    assert _near(rec, 30, 20)
    assert read_recording(rec)["t_s"][-1] < 20.0     # ended at EOF once there, not at --max-time


def _read_fd(tmp_path: Path, data: bytes) -> int:
    f = tmp_path / "in.jsonl"
    f.write_bytes(data)
    return os.open(f, os.O_RDONLY)


@pytest.mark.parametrize("exc", [RuntimeError("boom"), RecursionError("deep"), MemoryError(), OverflowError("big"),
                                 KeyError("k"), UnicodeDecodeError("utf-8", b"\xff", 0, 1, "bad")])
def test_the_stdin_reader_survives_whatever_the_parser_raises(exc, tmp_path, monkeypatch):
    import gimbalctl.targets as targets

    real = targets.parse_json_target

    def parse(line, current=None):
        if "bad" in line:
            raise exc
        return real(line, current)

    monkeypatch.setattr(targets, "parse_json_target", parse)
    said: list[str] = []
    live = LiveTarget()
    fd = _read_fd(tmp_path, b'"bad"\n' + _target(25) + b'"bad"\n')
    try:
        live_in.read_stdin(live, said.append, lambda: (1.0, 0.0, 0.0, 0.0), fd)
    finally:
        os.close(fd)
    assert live.closed and live.received == 1
    assert [m.split(":")[1] for m in said] == ["1", "3"]
    assert all(type(exc).__name__ in m and "(skipped)" in m for m in said)
    q, _ = live.get()
    assert so3.quat_distance(np.array(q), so3.euler_to_quat(np.radians([25, 0, 0]), "ZYX")) < 1e-9


def test_a_long_line_is_never_kept_whole():
    stream, batch = live_in.Stream(), live_in.Batch()
    chunk = b"x" * 65536
    for _ in range(160):                              # 10 MB without a newline
        stream.feed(chunk, batch)
        assert len(stream._tail) <= live_in.MAX_LINE
    stream.feed(b"x\n" + _target(5), batch)
    stream.feed(b"", batch)
    assert batch.lines == [("stdin:1", None), ("stdin:2", _target(5).rstrip(b"\n"))]


def _start_track_udp(rec: Path, *extra: str, family_host: str = "127.0.0.1") -> tuple[subprocess.Popen, int]:
    port = _free_udp_port()
    p = subprocess.Popen([GIMBALCTL, "track", "--udp", f"{family_host}:{port}", "--record", str(rec), *extra],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = p.stderr.readline()                       # an event: the listener is up
    assert first.startswith("listening on udp"), first
    return p, port


def test_the_udp_listener_drops_oversized_and_survives_deep_datagrams(tmp_path):
    rec = tmp_path / "u.csv"
    p, port = _start_track_udp(rec, "--timeout", "2.5", "--max-time", "3")
    try:
        c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        c.sendto(b'{"q": [1, 0, 0, 0], "pad": "' + b"x" * 5000 + b'"}', ("127.0.0.1", port))
        c.sendto(b"[" * 1000 + b"]" * 1000, ("127.0.0.1", port))
        c.sendto(b'{"euler": [1' + b"0" * 400 + b', 0, 0], "seq": "ZYX", "degrees": true}', ("127.0.0.1", port))
        c.sendto(_target(-20, 15), ("127.0.0.1", port))
        c.close()
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 0, err
    assert "datagram 1: 5" in err and "longer than 4096 bytes (dropped)" in err
    assert "datagram 2:" in err and "datagram 3:" in err
    assert "1 targets received" in err
    assert _near(rec, -20, 15)


# --------------------------------------------------------------------------- item 4: a flood cannot starve the loop

FLOOD = 100_000          # datagrams
FLOOD_RATE = 100_000     # per second, as in the issue


def _flood(port: int, n: int, line: bytes, rate: float, last: bytes | None = None) -> None:
    import time

    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.perf_counter()
    for i in range(n):
        c.sendto(line, ("127.0.0.1", port))
        if i % 100 == 99:                          # sent at `rate`: a load, not a sync
            d = t0 + (i + 1) / rate - time.perf_counter()
            if d > 0:
                time.sleep(d)
    if last is not None:    # the flood may have filled the socket's buffer (the kernel drops what does
        for _ in range(20):  # not fit): the last target comes again until the reader has drained it
            c.sendto(last, ("127.0.0.1", port))
            time.sleep(0.01)
    c.close()


def test_a_flood_of_targets_leaves_the_loop_its_rate(tmp_path):
    """10⁵ valid targets a second on sim:// (paced: overruns on the wall clock). The reader parses a
    bounded number of lines per wakeup (without the fix: every line, tens of thousands), the loop
    keeps its rate (few overruns), and the newest target still wins."""
    rec = tmp_path / "f.csv"
    p, port = _start_track_udp(rec, "--timeout", "10", "--max-time", "5")
    try:
        th = threading.Thread(target=_flood, args=(port, FLOOD, _target(15), FLOOD_RATE, _target(-25, 10)))
        th.start()
        th.join()
        out, err = p.communicate(timeout=120)
    finally:
        p.kill()
    assert p.returncode == 0, err
    cycles, overruns = _summary_counts(out)
    received = int(re.search(r"track: (\d+) targets received", err)[1])
    assert received <= FLOOD // 20, err               # the latest only: bounded work per wakeup
    assert "superseded unparsed" in err
    assert overruns <= cycles // 5, out               # generous: a loaded 2-core machine overruns too
    assert _near(rec, -25, 10)


def test_the_stdin_reader_skims_a_flood(tmp_path, monkeypatch):
    """100 000 targets at once: a bounded number of lines parsed per wakeup (without the fix: every
    line), and the newest still wins."""
    import gimbalctl.targets as targets

    real, parsed = targets.parse_json_target, [0]

    def parse(line, current=None):
        parsed[0] += 1
        return real(line, current)

    monkeypatch.setattr(targets, "parse_json_target", parse)
    n = 100_000
    data = _target(12) * (n - 1) + _target(-7, 4)
    fd = _read_fd(tmp_path, data)
    live, counts = LiveTarget(), live_in.Counts()
    try:
        live_in.read_stdin(live, pytest.fail, lambda: (1.0, 0.0, 0.0, 0.0), fd, counts)
    finally:
        os.close(fd)
    wakeups = len(data) // live_in.DRAIN_BYTES + 2
    assert parsed[0] <= wakeups * live_in.BURST_LINES, parsed[0]
    assert counts.superseded + parsed[0] == n
    q, _ = live.get()
    assert so3.quat_distance(np.array(q), so3.euler_to_quat(np.radians([-7, 4, 0]), "ZYX")) < 1e-9


@pytest.fixture
def slow_reads(monkeypatch) -> list[int]:
    """Every 10th state read of sim:// takes 20 ms of wall time (4 control periods at 200 Hz);
    yields the number of reads so far (a one-item list)."""
    import time

    from gimbalctl_sim.simbus import SimBus

    real = SimBus._read_raw
    calls = [0]

    def slow(self):
        calls[0] += 1
        if calls[0] % 10 == 0:
            time.sleep(0.02)
        return real(self)

    monkeypatch.setattr(SimBus, "_read_raw", slow)
    return calls


def test_paced_sim_counts_overruns_on_the_wall_clock(slow_reads):
    """A cycle that takes 20 ms of wall time at 200 Hz is an overrun on sim:// too (track paces sim
    time to the wall clock), whatever the sim time says."""
    live = LiveTarget()
    live.set((1.0, 0.0, 0.0, 0.0))
    with open_bus("sim://", CFG) as bus:
        res = track(Controller(bus, GIMBAL, ControllerOptions()), live, timeout=60, max_time=0.5)
    assert res.cycles >= 90
    assert res.overruns >= slow_reads[0] // 10 - 1, res      # one slow read may fall before the loop


def test_realtime_sim_counts_overruns_on_the_wall_clock(slow_reads, flight, capsys):
    assert main(["play", str(flight), "--bus", "sim://?realtime=1"]) == 0
    cycles, overruns = _summary_counts(capsys.readouterr().out)
    assert overruns >= slow_reads[0] // 10 - 2, (overruns, slow_reads[0])


# --------------------------------------------------------------------------- item 8: warnings are rate-limited

def test_warnings_are_rate_limited_with_a_count():
    now = [0.0]
    said: list[str] = []
    w = live_in.Warnings(said.append, first=3, interval=1.0, clock=lambda: now[0])
    for i in range(1000):
        w(f"stdin:{i}: bad " + "x" * 1000)
    assert len(said) == 3 and all(len(s) < 400 for s in said)
    now[0] = 1.5
    w("stdin:1000: bad")
    assert len(said) == 4 and "998 more warnings" in said[-1] and "stdin:1000" in said[-1]
    w("stdin:1001: bad")
    w.flush()
    assert len(said) == 5 and "1 more warning " in said[-1]
    w.flush()
    assert len(said) == 5


def test_a_garbage_flood_prints_a_bounded_number_of_lines(tmp_path):
    rec = tmp_path / "g.csv"
    p, port = _start_track_udp(rec, "--timeout", "1", "--max-time", "2")
    try:
        th = threading.Thread(target=_flood, args=(port, 20_000, b"garbage " * 20 + b"\n", FLOOD_RATE))
        th.start()
        th.join()
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 0, err[-2000:]
    lines = err.splitlines()
    assert len(lines) <= 25, len(lines)          # the first 10, then about one a second with a count
    assert re.search(r"\d+ more warnings \(repeated warnings are counted", err)
    assert all(len(line) < 400 for line in lines)


# --------------------------------------------------------------------------- --udp [::1]:PORT

def test_udp_ipv6_loopback_in_brackets(capsys):
    try:
        port = _free_udp_port(socket.AF_INET6, "::1")
    except OSError:
        port = None
    if port is not None:
        assert main(["track", "--udp", f"[::1]:{port}", "--max-time", "0.2"]) == 0, capsys.readouterr().err
        assert f"listening on udp [::1]:{port}" in capsys.readouterr().err
    assert live_in.udp_address("[::1]:5005", False) == ("::1", 5005)
    assert live_in.udp_address("localhost:5005", False) == ("localhost", 5005)
    with pytest.raises(InputError, match="not loopback"):
        live_in.udp_address("[fe80::1]:5005", False)
    with pytest.raises(InputError, match=r"\[IPV6\]:PORT"):
        live_in.udp_address("[::1]5005", False)


# ------------------------------------------------------------------ item 6: the rest of the tracebacks

def test_config_in_the_bus_url_is_refused_with_the_option_to_use(capsys):
    """bus.py's docstring once showed sim://?config=…: it reached SimBus as a second config (TypeError)."""
    assert main(["point", "--euler", "ZYX:10,0,0", "--degrees", "--bus", "sim://?config=yaw-pitch-roll"]) == 2
    err = capsys.readouterr().err
    assert "gimbalctl: error:" in err and "--config" in err and "Traceback" not in err


@pytest.mark.parametrize("duration", ["1e-300", "0.001", "1e9"])
def test_point_duration_outside_its_range_is_refused(duration, capsys):
    """1e-300 s underflowed the min-jerk law's T² to 0 (ZeroDivisionError with the bus open)."""
    assert main(["point", "--euler", "ZYX:10,0,0", "--degrees", "--duration", duration]) == 2
    err = capsys.readouterr().err
    assert "--duration: expected 0.01 to 3600 s" in err


def test_ctrl_c_while_the_commands_are_still_importing(monkeypatch, capsys):
    """Ctrl-C during start-up (the command modules import numpy and more) is a clean exit 130."""
    from gimbalctl import cli

    def interrupted():
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert main(["check", "x.csv"]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "gimbalctl: interrupted"
