"""The moving commands through the CLI on sim://: play, point, home, park, torque, track, plot."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.cli import main
from gimbalctl.config import load_config
from gimbalctl.telemetry import read_recording

from conftest import CONFIGS, GIMBALCTL, TRAJECTORIES

CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")


def _final_orientation(rec_path: Path):
    r = read_recording(rec_path)
    q = np.radians([r[f"meas_{n}_deg"][-1] for n in CFG.joint_names])
    from gimbalctl.kinematics import Gimbal
    return Gimbal.from_config(CFG).fk_quat(q)


def test_play_check_only(capsys):
    assert main(["play", str(TRAJECTORIES / "lock-pass.csv"), "--check-only"]) == 0
    out = capsys.readouterr().out
    assert "playable as is" in out and "keyhole" in out


def _near_miss(path: Path, miss_deg: float = 1.0, duration: float = 3.0) -> Path:
    """Tilt down past nadir while panning, missing the lock by `miss_deg`: a keyhole."""
    path.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n"
                    f"0,0,0,{miss_deg}\n{duration:g},0,130,{miss_deg}\n")
    return path


def test_play_refuses_infeasible_then_retimes(tmp_path, capsys):
    traj = _near_miss(tmp_path / "miss.csv", 1.0, 1.0)
    rc = main(["play", str(traj), "--record", str(tmp_path / "r.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "not playable" in err and "--retime" in err
    assert not (tmp_path / "r.csv").exists()                  # nothing moved, nothing recorded
    rc = main(["play", str(traj), "--retime", "--record", str(tmp_path / "r.csv")])
    out = capsys.readouterr().out
    assert rc == 0 and "retimed from" in out
    r = read_recording(tmp_path / "r.csv")
    cmd = np.column_stack([r[f"cmd_{n}_deg"] for n in CFG.joint_names])
    v = np.abs(np.diff(cmd, axis=0)) * CFG.bus.rate_hz
    vmax = np.degrees([j.max_velocity for j in CFG.joints])
    # the lead is part of what the retiming bounds (issue 19): within the limit, to the recording's rounding
    assert (v <= vmax + 2e-5 * CFG.bus.rate_hz).all()


def test_play_rate_scale_loop_start_at_are_validated(capsys):
    f = str(TRAJECTORIES / "lock-pass.csv")
    assert main(["play", f, "--rate-scale", "0"]) == 2
    assert "--rate-scale" in capsys.readouterr().err
    assert main(["play", f, "--start-at", "99"]) == 2
    assert "--start-at" in capsys.readouterr().err


def test_play_start_at_and_rate_scale(tmp_path, capsys):
    rec = tmp_path / "r.csv"
    assert main(["play", str(TRAJECTORIES / "lock-pass.csv"), "--start-at", "4", "--rate-scale", "2",
                 "--record", str(rec)]) == 0
    r = read_recording(rec)
    tt = r["traj_t_s"][np.isfinite(r["traj_t_s"])]
    assert tt.min() == pytest.approx(4.0, abs=0.02) and tt.max() == pytest.approx(8.5, abs=0.02)
    assert len(tt) / CFG.bus.rate_hz == pytest.approx((8.5 - 4) / 2, rel=0.05)     # played 2× faster
    assert (np.diff(r["t_s"]) > 0).all()


@pytest.mark.parametrize("args", [["--euler", "ZYX:30,60,0", "--degrees"],
                                  ["--quat", "0.9659258,0,0.2588190,0"],
                                  ["--look-at", "1,1,-1"]])
def test_point(args, tmp_path, capsys):
    rec = tmp_path / "r.csv"
    assert main(["point", *args, "--record", str(rec)]) == 0
    if args[0] == "--euler":
        want = so3.euler_to_quat(np.radians([30, 60, 0]), "ZYX")
    elif args[0] == "--quat":
        want = so3.quat_normalize([0.9659258, 0, 0.2588190, 0])
    else:
        from gimbalctl.targets import look_at
        want = look_at((1, 1, -1))
    assert so3.quat_distance(_final_orientation(rec), want) < math.radians(0.5)


def test_point_over_the_top_near_the_lock_moves_in_joint_space(tmp_path, capsys):
    """From home to pitch 100° at another heading, the geodesic misses the nadir lock by a little: staying
    on the pitch > 90° side is impossible without the exact lock, and the other branch needs roll ≈ 180°
    (limit ±90°). No time law fixes that, so the move goes in joint space — and still arrives."""
    rec = tmp_path / "r.csv"
    assert main(["point", "--euler", "ZYX:20,100,0", "--degrees", "--record", str(rec)]) == 0
    assert "moved in joint space" in capsys.readouterr().out
    want = so3.euler_to_quat(np.radians([20, 100, 0]), "ZYX")
    assert so3.quat_distance(_final_orientation(rec), want) < math.radians(0.5)


def test_point_unreachable_refused_before_moving(capsys):
    rc = main(["point", "--euler", "ZYX:0,-80,0", "--degrees"])      # pitch limit −45°
    assert rc == 2 and "pitch" in capsys.readouterr().err


def test_home_park_torque(tmp_path, capsys):
    assert main(["home"]) == 0
    assert main(["park", "--record", str(tmp_path / "p.csv")]) == 0
    r = read_recording(tmp_path / "p.csv")
    assert r["cmd_pitch_deg"][-1] == pytest.approx(90.0, abs=1e-6)       # park pose joints_deg [0, 90, 0]
    assert main(["torque", "on"]) == 0 and main(["torque", "off"]) == 0


def test_joint_found_outside_its_limits_is_a_runtime_fault(tmp_path, capsys):
    """The simulated gimbal starts at roll 0°, outside a config's roll limits [20°, 100°]: exit 1
    (a runtime fault, not bad input), naming the joint (that torque stays off: test_controller)."""
    text = (CONFIGS / "yaw-roll-pitch.toml").read_text()
    roll = text.index('name = "roll"')
    text = text[:roll] + text[roll:].replace("min_deg = -100", "min_deg = 20", 1)
    text = text.replace("deg = [0, 0, 0]", "deg = [0, 30, 0]").replace("joints_deg = [0, 0, 90]",
                                                                      "joints_deg = [0, 30, 90]")
    (tmp_path / "off.toml").write_text(text)
    for cmd in (["torque", "on"], ["park"]):
        assert main([*cmd, "--config", str(tmp_path / "off.toml")]) == 1
        err = capsys.readouterr().err
        assert err.startswith("gimbalctl: error: joint roll is at 0.0 deg, outside its limits [20.0, 100.0] deg")


def test_plot_command(tmp_path, capsys):
    rec = tmp_path / "r.csv"
    # (at 4× the goals, lead included, would need 127 % of the acceleration limit: refused since issue 19)
    assert main(["play", str(TRAJECTORIES / "lock-pass.csv"), "--record", str(rec), "--rate-scale", "3"]) == 0
    assert main(["plot", str(rec), "-o", str(tmp_path / "p.png"), "--config", "yaw-pitch-roll"]) == 0
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"


def test_unknown_option_exits_2(capsys):
    assert pytest.raises(SystemExit, main, ["play", "x.csv", "--frobnicate"]).value.code == 2
    assert "gimbalctl: error:" in capsys.readouterr().err


def _track_stdin(lines: list[str], rec: Path) -> subprocess.CompletedProcess:
    """``track --stdin`` fed all ``lines`` at once, then EOF: what it follows must not depend on
    how the lines interleave with its cycles, and EOF ends the run once the last target is reached."""
    return subprocess.run([GIMBALCTL, "track", "--stdin", "--timeout", "60", "--max-time", "60",
                           "--record", str(rec)],
                          input="".join(line + "\n" for line in lines), capture_output=True, text=True,
                          timeout=120)


def test_track_stdin_follows_and_skips_malformed(tmp_path):
    lines = [json.dumps({"euler": [20, 10, 0], "seq": "ZYX", "degrees": True}),
             "{not json",
             json.dumps({"q": [1, 0, 0]}),
             json.dumps({"euler": [40, 30, 0], "seq": "ZYX", "degrees": True})]
    rec = tmp_path / "t.csv"
    p = _track_stdin(lines, rec)
    assert p.returncode == 0, p.stderr
    assert "stdin:2: not valid JSON" in p.stderr and "stdin:3:" in p.stderr
    assert "2 targets received" in p.stderr
    want = so3.euler_to_quat(np.radians([40, 30, 0]), "ZYX")
    assert so3.quat_distance(_final_orientation(rec), want) < math.radians(1.0)
    r = read_recording(rec)
    assert r["t_s"][-1] < 10.0               # ended at EOF once there, not at --max-time


def test_track_udp_refuses_remote_without_flag(capsys):
    assert main(["track", "--udp", "0.0.0.0:9999"]) == 2
    assert "--allow-remote" in capsys.readouterr().err


def test_play_winding_follow_takes_the_long_way(tmp_path, capsys):
    rec_s, rec_f = tmp_path / "s.csv", tmp_path / "f.csv"
    f = str(TRAJECTORIES / "yaw-long-turn.csv")
    assert main(["play", f, "--record", str(rec_s), "--rate-scale", "2"]) == 0
    assert main(["play", f, "--winding", "follow", "--record", str(rec_f), "--rate-scale", "2"]) == 0
    ys, yf = read_recording(rec_s)["cmd_yaw_deg"], read_recording(rec_f)["cmd_yaw_deg"]
    assert ys[-1] == pytest.approx(-90, abs=0.5) and ys.min() > -91 and ys.max() < 1
    assert yf[-1] == pytest.approx(270, abs=0.5) and yf.min() > -1


def test_track_udp(tmp_path):
    """Targets are sent only once the listener says it is up (an event, not a sleep); all at once, so
    nothing races the run, and the target stays fresh (--timeout) until well after it is reached."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    rec = tmp_path / "u.csv"
    want = so3.euler_to_quat(np.radians([-30, 20, 0]), "ZYX")
    p = subprocess.Popen([GIMBALCTL, "track", "--udp", f"127.0.0.1:{port}", "--timeout", "2.5",
                          "--max-time", "3", "--record", str(rec)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = p.stderr.readline()
        assert first.startswith("listening on udp 127.0.0.1:"), first
        c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for _ in range(3):
            c.sendto(json.dumps({"q": list(want)}).encode() + b"\n", ("127.0.0.1", port))
        c.sendto(b"garbage\n", ("127.0.0.1", port))
        c.close()
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 0, err
    assert "not valid JSON" in err
    assert so3.quat_distance(_final_orientation(rec), want) < math.radians(1.0)


def test_feasibility_is_judged_densely_whatever_the_rate(tmp_path, capsys):
    fast = tmp_path / "fast.csv"
    fast.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n0.3,170,0,0\n")
    assert main(["check", str(fast), "--rate", "1"]) == 3           # not playable: 2 samples would look harmless
    assert "NOT playable" in capsys.readouterr().out
    assert main(["play", str(fast), "--rate", "20"]) == 2
    assert main(["play", str(fast), "--rate", "1"]) == 2
    assert "control rate of 10 to 2000 Hz" in capsys.readouterr().err


def test_too_long_to_check_is_refused_cleanly(tmp_path, capsys):
    huge = tmp_path / "huge.csv"
    huge.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n1e9,1,0,0,0\n")
    for cmd in ("check", "play", "solve"):
        extra = ["-o", str(tmp_path / "j.csv")] if cmd == "solve" else []
        assert main([cmd, str(huge), *extra]) == 2
        assert "split the trajectory" in capsys.readouterr().err


def test_generic_euler_columns_with_degrees(tmp_path, capsys):
    f = tmp_path / "e.csv"
    f.write_text("# euler: ZYX\nt,e1,e2,e3\n0,0,0,0\n2,30,20,0\n")
    assert main(["check", str(f)]) == 2
    assert "--in-units deg" in capsys.readouterr().err
    assert main(["check", str(f), "--degrees"]) == 0
    rec = tmp_path / "r.csv"
    assert main(["play", str(f), "--degrees", "--record", str(rec)]) == 0
    want = so3.euler_to_quat(np.radians([30, 20, 0]), "ZYX")
    assert so3.quat_distance(_final_orientation(rec), want) < math.radians(0.5)


def test_track_unreachable_target_is_named_and_ignored(tmp_path):
    lines = [json.dumps({"euler": [10, 0, 0], "seq": "ZYX", "degrees": True}),
             json.dumps({"euler": [0, 0, 150], "seq": "ZYX", "degrees": True})]     # roll limit ±90°
    p = _track_stdin(lines, tmp_path / "t.csv")
    assert p.returncode == 0, p.stderr
    assert "stdin:2: unreachable target" in p.stderr and "roll" in p.stderr
    assert "1 targets received" in p.stderr
    r = read_recording(tmp_path / "t.csv")
    assert r["err_deg"].max() < 3.0          # the error is the command's, not the rejected target's (150°)
    want = so3.euler_to_quat(np.radians([10, 0, 0]), "ZYX")
    assert so3.quat_distance(_final_orientation(tmp_path / "t.csv"), want) < math.radians(1.0)
