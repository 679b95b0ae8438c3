"""Base attitude sources outside the simulator (gimbalctl/base_sources.py) and the earth-frame
play/point/track commands."""
from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from gimbalctl import live
from gimbalctl.base_sources import FileBase, LineBase, parse_base_line
from gimbalctl.cli import main
from gimbalctl.controller import quat_angle_scalar
from gimbalctl.errors import InputError
from gimbalctl.so3 import scalar
from gimbalctl.telemetry import read_recording
from gimbalctl.trajectory import read_trajectory

ROOT = Path(__file__).resolve().parent.parent
D = math.pi / 180


class Clock:
    def __init__(self, t: float = 0.0):
        self.t = t

    def now(self) -> float:
        return self.t


def base_file(tmp_path: Path, rows, name: str = "b.csv") -> Path:
    p = tmp_path / name
    p.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n" + "".join(f"{t},{y},{pi},{r}\n" for t, y, pi, r in rows))
    return p


def test_parse_base_line():
    t, q, w = parse_base_line({"t": 1.5, "q": [1, 0, 0, 0], "w": [0.1, 0.2, 0.3]})
    assert (t, q, w) == (1.5, (1.0, 0.0, 0.0, 0.0), (0.1, 0.2, 0.3))
    assert parse_base_line({"q": [0, 0, 0, 1]}) == (None, (0.0, 0.0, 0.0, 1.0), None)
    assert parse_base_line({"q": [1, 0, 0, 0], "w": [90, 0, 0]}, degrees=True)[2][0] == pytest.approx(math.pi / 2)
    for obj, msg in (({"w": [0, 0, 0]}, "missing 'q'"), ({"q": [2, 0, 0, 0]}, "unit quaternion"),
                     ({"q": [1, 0, 0]}, "4 numbers"), ({"q": [1, 0, 0, 0], "x": 1}, "unknown key"),
                     ({"q": [1, 0, 0, 0], "t": "now"}, "'t'"), ([1, 2], "JSON object"),
                     ({"q": [1, 0, 0, 0], "w": [True, 0, 0]}, "3 numbers")):
        with pytest.raises(InputError, match=msg):
            parse_base_line(obj, "udp:1")


def test_line_base_time_stamps_on_the_controller_clock():
    clock = Clock(10.0)
    b = LineBase()
    b.bind(clock)
    b.set(b.parse_line('{"t": 100.0, "q": [1, 0, 0, 0]}'))
    assert b.latest().t == 10.0                      # the first line's t aligned with its arrival
    clock.t = 10.5
    b.set(b.parse_line('{"t": 100.2, "q": [1, 0, 0, 0]}'))
    assert b.latest().t == pytest.approx(10.2)       # later ones keep the sender's spacing (late: 0.3 s)
    b.set(b.parse_line('{"q": [1, 0, 0, 0]}'))
    assert b.latest().t == 10.5                      # no t: the arrival time
    for bad, msg in (('{"q": [1, 0, 0, 0], "w": [NaN, 0, 0]}', "not a number"), ("[" * 70 + "]" * 70, "nested"),
                     ('{"q": [1, 0, 0', "not valid JSON")):
        with pytest.raises(InputError, match=msg):
            b.parse_line(bad)


def test_line_base_from_udp_skips_malformed_lines():
    clock = Clock(3.0)
    b = LineBase()
    b.bind(clock)
    reports: list[str] = []
    got = threading.Event()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    real_push = b.push

    def push(sample):
        real_push(sample)
        got.set()
    b.push = push                                     # type: ignore[method-assign]
    stop = live.start_reader(b, sock, report=reports.append, current=lambda: None)
    try:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(b'{"q": [1, 0, 0]}\n{"q": [0.7071068, 0, 0, 0.7071068], "w": [0, 0, 0.5]}', ("127.0.0.1", port))
        assert got.wait(10)
        tx.close()
    finally:
        stop()
    s = b.latest()
    assert quat_angle_scalar(s.q_EB, (math.sqrt(0.5), 0, 0, math.sqrt(0.5))) < 1e-6 and s.w_B == (0, 0, 0.5)
    assert len(reports) == 1 and "datagram 1 line 1" in reports[0] and "4 numbers" in reports[0]


def test_file_base_plays_the_file_on_the_clock(tmp_path):
    f = base_file(tmp_path, [(0, 0, 0, 0), (1, 30, 10, 0), (2, 60, 0, 5)])
    clock = Clock(5.0)
    src = FileBase.from_file(f, clock)
    tr = read_trajectory(f)
    sp = tr.spline()
    assert src.latest().t == 5.0
    clock.t = 6.3
    s = src.latest()
    assert quat_angle_scalar(s.q_EB, tuple(sp.orientation(1.3))) < 1e-9
    w_B = scalar.quat_to_matrix(s.q_EB)
    w_E = sp.angular_velocity(1.3)
    assert np.allclose(np.array(w_B).T @ w_E, s.w_B, atol=1e-9)      # body rate = R_EBᵀ · ω_E


# --------------------------------------------------------------------------- earth-frame commands

def test_play_frame_earth_holds_the_trajectory_in_the_earth_frame(tmp_path, capsys):
    traj = tmp_path / "t.csv"
    traj.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n1,20,-10,0\n2,20,-10,0\n")
    base = base_file(tmp_path, [(0, 0, 0, 0), (1, -15, 5, 5), (2.5, -25, -5, 0)])
    rec = tmp_path / "r.csv"
    assert main(["play", str(traj), "--frame", "earth", "--base", str(base), "--record", str(rec),
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "(earth frame)" in out and "earth-frame error (true" in out
    r = read_recording(rec)
    locked = np.isin(r["stab_state"], (0, 1))
    tq = np.column_stack([r[f"target_earth_q{c}"] for c in "wxyz"])[locked]
    assert np.degrees(scalar.quat_to_euler(tuple(tq[-1]), "ZYX")) == pytest.approx((20, -10, 0), abs=1e-6)
    # the joints realised it on the moving base: yaw joint = 20 − (−25) at the end
    assert r["cmd_yaw_deg"][locked][-1] == pytest.approx(45, abs=1.5)
    assert np.nanmax(r["earth_err_deg"][locked][50:]) < 2.0


def test_point_and_frame_errors(tmp_path, capsys):
    base = base_file(tmp_path, [(0, 0, 0, 0), (1, 20, 0, 0)])
    assert main(["point", "--frame", "earth", "--euler", "ZYX:0,-15,0", "--degrees", "--base", str(base),
                 "--no-progress"]) == 0
    assert "point (earth frame): end after" in capsys.readouterr().out
    assert main(["point", "--euler", "ZYX:0,0,0", "--base", str(base)]) == 2
    assert "need --frame earth" in capsys.readouterr().err
    assert main(["play", "trajectories/lock-pass.csv", "--frame", "earth"]) == 2
    assert "needs the base attitude" in capsys.readouterr().err
    assert main(["track", "--stdin", "--frame", "earth", "--base-stdin"]) == 2
    assert "cannot both read standard input" in capsys.readouterr().err


def test_point_frame_earth_is_a_point_move_at_max_speed(tmp_path, capsys):
    """A still, tilted base for 10 s; the earth target 40° of yaw away: the turn keeps to --max-speed
    (the joints, on a still base, to the same), ends once settled (not at the file's end), and the
    summary says what the error covers, the earth pose reached and the stop action."""
    base = base_file(tmp_path, [(0, 20, 5, 0), (10, 20, 5, 0)])
    rec = tmp_path / "p.csv"
    assert main(["point", "--frame", "earth", "--euler", "ZYX:60,0,0", "--degrees", "--base", str(base),
                 "--max-speed", "30", "--record", str(rec), "--no-progress"]) == 0
    out = capsys.readouterr().out
    r = read_recording(rec)
    t = r["t_s"]
    yaw = np.diff(r["cmd_yaw_deg"]) / np.diff(t)
    turn = 1.875 * 40.3 / 30                             # minimum jerk: peak speed 1.875× the mean
    assert np.abs(yaw).max() <= 30 * 1.05 and np.abs(yaw).max() > 25
    assert turn < t[-1] < turn + 1.5                     # settled and ended, far before the file's 10 s
    assert f"during the {turn:.1f}" in out and "after acquisition at 0.0" in out and "settled within 1°" in out
    assert "reached earth ZYX 60.0" in out and "then torque off" in out
    locked = np.isin(r["stab_state"], (0, 1))
    assert np.nanmax(r["earth_err_deg"][locked]) < 1.0   # the target moves with the turn: no 40° error
    tq = np.column_stack([r[f"target_earth_q{c}"] for c in "wxyz"])[locked][-1]
    assert np.degrees(scalar.quat_to_euler(tuple(tq), "ZYX")) == pytest.approx((60, 0, 0), abs=1e-6)
    # --duration: the turn's length; --hold: held on after settling
    assert main(["point", "--frame", "earth", "--euler", "ZYX:60,0,0", "--degrees", "--base", str(base),
                 "--duration", "0.5", "--hold", "1", "--record", str(rec), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "during the 0.50 s turn" in out and "held 1 s" in out
    assert 1.8 < read_recording(rec)["t_s"][-1] < 3.0
    # out of the pitch joint's reach (−45°) from this base: not settled, said, exit 1
    assert main(["point", "--frame", "earth", "--euler", "ZYX:20,-75,0", "--degrees", "--base", str(base),
                 "--no-progress"]) == 1
    cap = capsys.readouterr()
    assert "NOT settled" in cap.out and "not reached" in cap.err


def test_stabilise_says_what_the_error_covers(tmp_path, capsys):
    """stabilise onto a target 90° away: the approach is not in the RMS/max, and the summary says so."""
    base = base_file(tmp_path, [(0, 0, 0, 0), (1.5, 0, 0, 0)])
    rec = tmp_path / "s.csv"
    assert main(["stabilise", "--base", str(base), "--euler", "ZYX:90,0,0", "--degrees", "--record", str(rec),
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    r = read_recording(rec)
    on = np.isin(r["stab_state"], (0, 1))
    first = int(np.argmax(r["stab_state"] == 0))
    at = r["t_s"][first]
    assert at > 0.3 and f"after acquisition at {at - r['t_s'][0]:.1f}" in out
    before = np.nanmax(r["earth_err_deg"][on][: int(on[:first].sum())])
    assert before > 80 and f"turning onto the target ({int(on[:first].sum())} cycles): max {before:.1f}" in out


def test_track_frame_earth_and_a_stdin_base(tmp_path):
    """Live earth-frame targets (stdin) on the simulated moving base; and a base on stdin that ends:
    stale, said once, held (a subprocess: real time, ~1 s each)."""
    base = base_file(tmp_path, [(0, 0, 0, 0), (2, 30, 0, 0), (4, 30, 0, 0)])
    exe = str(Path(sys.executable).parent / "gimbalctl")
    rec = tmp_path / "t.csv"
    p = subprocess.Popen([exe, "track", "--stdin", "--frame", "earth", "--base", str(base), "--max-time", "0.8",
                          "--record", str(rec), "--stop", "hold"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    p.stdin.write('{"euler": [0, -20, 0], "seq": "ZYX", "degrees": true}\n')
    p.stdin.flush()
    out, err = p.communicate(timeout=60)            # end of input: the last target held for the settle time
    assert p.returncode == 0, err
    r = read_recording(rec)
    locked = np.isin(r["stab_state"], (0, 1))
    tq = np.column_stack([r[f"target_earth_q{c}"] for c in "wxyz"])[locked][-1]
    assert np.degrees(scalar.quat_to_euler(tuple(tq), "ZYX"))[1] == pytest.approx(-20, abs=1e-6)

    # the end of a stdin base ends the run: stale, held the settle time, said once (no --duration)
    lines = "".join('{"q": [1, 0, 0, 0], "w": [0, 0, 0]}\n' for _ in range(5))
    q = subprocess.run([exe, "stabilise", "--base-stdin", "--base-timeout", "0.05"],
                       input=lines, capture_output=True, text=True, timeout=60)
    assert q.returncode == 0, q.stderr
    assert q.stderr.count("base attitude: end of input (stale at") == 1 and "then stopping" in q.stderr
    assert "estimated from base attitude" in q.stdout and "base attitude input ended at" in q.stdout


def test_a_base_that_never_arrives_is_a_fault(tmp_path, capsys):
    """--base-udp with no sender: the summary, then exit 1 saying no base attitude came."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["stabilise", "--base-udp", f"127.0.0.1:{port}", "--duration", "0.2", "--no-progress"]) == 1
    cap = capsys.readouterr()
    assert "stabilise: end after" in cap.out
    assert f"no base attitude arrived from udp 127.0.0.1:{port} in 0.2" in cap.err


def test_earth_path_pauses_with_a_ramp_and_resumes_where_it_stopped():
    """play --frame earth's path clock: paused at 1 s, it ramps to a stop over 0.5 s (0.25 s more of
    the path), holds until 2 s, and resumes over 0.5 s from there; its rate never jumps."""
    from gimbalctl.stabilise_point import EarthPath

    ev = threading.Event()
    said = []
    path = EarthPath(lambda tau: (math.cos(tau / 2), 0.0, 0.0, math.sin(tau / 2)), 0.0, 1.0, 10.0, pause=ev,
                     say=said.append)
    taus, dt = [], 0.005
    for k in range(801):
        t = k * dt
        if k == 200:
            ev.set()
        if k == 400:
            ev.clear()
        path(t)
        path(t + dt)                                   # the stabiliser asks for now and the next cycle
        taus.append(path.tau)
    tau = np.array(taus)
    assert tau[199] == pytest.approx(1.0, abs=1e-9)
    assert tau[300:400] == pytest.approx(np.full(100, 1.25), abs=1e-6)              # held
    assert tau[-1] == pytest.approx(3.0 + dt, abs=1e-6)          # 1 s lost: the held 0.5 s, two ramps
    rate = np.diff(tau) / dt
    assert np.abs(np.diff(rate)).max() <= dt / 0.5 + 1e-9                             # σ ramps, no step
    assert path.pauses == 1 and said == ["paused (space resumes)", "resumed"]
    assert not path.done(4.0)
