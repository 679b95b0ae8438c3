"""`gimbalctl convert` and `gimbalctl info`, in-process through cli.main and once as a subprocess."""
from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.cli import main
from gimbalctl.trajectory import read_trajectory

REPO = Path(__file__).resolve().parent.parent
TRAJ = REPO / "trajectories"
GIMBALCTL = REPO / ".venv" / "bin" / "gimbalctl"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_convert_quaternions_to_euler_degrees_like_make_demo(capsys):
    Path("out").mkdir()
    rc, out, err = run(capsys, "convert", str(TRAJ / "lock-pass.csv"), "out/lock-pass-euler.csv",
                       "--euler", "ZYX", "--degrees")
    assert rc == 0 and out == ""
    assert "5 keyframes" in err and "Euler ZYX deg" in err
    lines = Path("out/lock-pass-euler.csv").read_text().splitlines()
    assert lines[0] == "# euler: ZYX" and lines[1] == "t,yaw_deg,pitch_deg,roll_deg"
    rows = [list(map(float, ln.split(","))) for ln in lines[2:]]
    assert rows[2] == [4.0, 0.0, 90.0, 0.0]           # the gimbal-lock keyframe, exactly
    assert rows[-1] == [8.5, 60.0, 130.0, 0.0]
    src, back = read_trajectory(TRAJ / "lock-pass.csv"), read_trajectory("out/lock-pass-euler.csv")
    assert np.all(so3.quat_distance(src.quats, back.quats) < 1e-12)
    assert np.array_equal(src.times, back.times)


@pytest.mark.parametrize("out,to,fmt", [("a.tum", None, "tum"), ("a.json", None, "json"),
                                        ("a.dat", "json", "json"), ("b.csv", None, "csv")])
def test_convert_formats(capsys, out, to, fmt):
    argv = ["convert", str(TRAJ / "survey.tum"), out] + (["--to", to] if to else [])
    rc, _, _ = run(capsys, *argv)
    assert rc == 0
    back = read_trajectory(out, fmt=fmt)
    src = read_trajectory(TRAJ / "survey.tum")
    assert np.array_equal(back.quats, src.quats) and np.array_equal(back.times, src.times)


def test_convert_rotvec_to_stdout_and_input_declarations(capsys):
    Path("e.csv").write_text("t,yaw,pitch,roll\n0,0,0,0\n1,90,0,0\n")
    rc, out, err = run(capsys, "convert", "e.csv", "-", "--rotvec", "--in-euler", "ZYX", "--in-units", "deg")
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert lines[0] == "t,rx,ry,rz"
    assert [float(x) for x in lines[2].split(",")] == pytest.approx([1, 0, 0, math.pi / 2], abs=1e-15)


def test_convert_winding_follow(capsys):
    rc, out, _ = run(capsys, "convert", str(TRAJ / "yaw-long-turn.csv"), "-", "--euler", "ZYX",
                     "--degrees", "--winding", "follow")
    assert rc == 0 and out.splitlines()[-1] == "6.0,270.0,10.0,0.0"
    rc, out, _ = run(capsys, "convert", str(TRAJ / "yaw-long-turn.csv"), "-", "--euler", "ZYX", "--degrees")
    assert out.splitlines()[-1] == "6.0,-90.0,10.0,0.0"


def test_info_text_and_json(capsys):
    path = str(TRAJ / "yaw-wind.csv")
    rc, out, err = run(capsys, "info", path, "--euler", "ZYX")
    assert rc == 0 and err == ""
    assert "6 keyframes" in out and "duration        14.5 s" in out
    assert "Z 0..400, Y 0..20, X 0..0 deg" in out
    rc, js, _ = run(capsys, "info", path, "--json")
    d = json.loads(js)
    tr = read_trajectory(path)
    pk = tr.peaks()
    assert d["keyframes"] == 6 and d["duration_s"] == 14.5
    assert d["peak_angular_speed_deg_s"] == pytest.approx(math.degrees(pk.speed))
    assert d["peak_angular_acceleration_deg_s2"] == pytest.approx(math.degrees(pk.acceleration))
    assert f"{math.degrees(pk.speed):.4g} deg/s" in out
    # follow winding changes the peak speed of the long turn
    rc, js_s, _ = run(capsys, "info", str(TRAJ / "yaw-long-turn.csv"), "--json")
    rc, js_f, _ = run(capsys, "info", str(TRAJ / "yaw-long-turn.csv"), "--json", "--winding", "follow")
    assert json.loads(js_f)["peak_angular_speed_deg_s"] == pytest.approx(
        3 * json.loads(js_s)["peak_angular_speed_deg_s"], rel=1e-6)


@pytest.mark.parametrize("argv,fragment", [
    (["info", "bad.csv"], "bad.csv:3: column 'qx': 'x' is not a number"),
    (["convert", "bad.csv", "o.json"], "bad.csv:3: column 'qx': 'x' is not a number"),
    (["info", "nohead.csv"], "nohead.csv:1: no header"),
    (["info", "missing.csv"], "missing.csv: no such file"),
    (["convert", "good.csv", "o.tum", "--euler", "ZYX"], "TUM files hold quaternions only"),
    (["convert", "good.csv", "o.xyz"], "cannot tell the output format"),
    (["convert", "good.csv", "o.csv", "--euler", "ABC"], "unknown Euler sequence"),
    (["info", "eul.csv"], "eul.csv:1: Euler angle columns need the sequence"),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, fragment):
    Path("bad.csv").write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n1,1,x,0,0\n")
    Path("nohead.csv").write_text("0,1,0,0,0\n")
    Path("good.csv").write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n")
    Path("eul.csv").write_text("t,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n")
    rc, out, err = run(capsys, *argv)
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("gimbalctl: error: ")
    assert fragment in err
    assert "Traceback" not in err


def test_debug_shows_traceback(capsys):
    Path("bad.csv").write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n0,1,0,0,0\n")
    rc, _, err = run(capsys, "--debug", "info", "bad.csv")
    assert rc == 2 and "Traceback" in err and "bad.csv:3: time 0.0 s does not increase strictly" in err


def test_argparse_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["convert", "a.csv", "b.csv", "--to", "xml"])
    assert e.value.code == 2


@pytest.mark.skipif(not GIMBALCTL.exists(), reason="console script not installed in .venv")
def test_console_script_subprocess(tmp_path):
    ok = subprocess.run([str(GIMBALCTL), "convert", str(TRAJ / "look-around.json"), "x.csv",
                         "--euler", "ZYX", "--degrees"], cwd=tmp_path, capture_output=True, text=True,
                        timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "x.csv").read_text().splitlines()[3] == "2.0,45.0,-10.0,0.0"
    (tmp_path / "bad.json").write_text('[{"t": 0, "q": [1, 0, 0, 0]},\n {"t": 1, "q": [1, 2, 0, 0]}]')
    bad = subprocess.run([str(GIMBALCTL), "info", "bad.json"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2
    assert bad.stderr == "gimbalctl: error: bad.json:2: quaternion norm 2.23607 is not within 0.001 of 1\n"
    assert bad.stdout == ""


def test_convert_refuses_to_overwrite_its_input(tmp_path, capsys):
    from gimbalctl.cli import main

    f = tmp_path / "e.csv"
    f.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n1,10,0,0\n")
    before = f.read_text()
    assert main(["convert", str(f), str(f)]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert f.read_text() == before
