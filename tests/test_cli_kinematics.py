"""``gimbalctl solve`` and ``gimbalctl check`` end to end (each test runs in a tmp cwd)."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.cli import main
from gimbalctl.kinematics import Gimbal

CONFIGS = Path(__file__).resolve().parent.parent / "configs"

SWEEP = """# euler: ZYX
t,yaw_deg,pitch_deg,roll_deg
0,30,0,20
2,30,89,20
4,30,135,20
"""
# passes about 0.06° beside nadir: a keyhole
KEYHOLE = """# euler: ZYX
t,yaw_deg,pitch_deg,roll_deg
0,0,60,0
1,0,89,1
2,0,120,0
"""
UNREACHABLE = """# euler: ZYX
t,yaw_deg,pitch_deg,roll_deg
0,0,0,0
1,0,-80,0
"""


def put(name: str, text: str) -> str:
    Path(name).write_text(text)
    return name


def wide_roll_config() -> str:
    text = (CONFIGS / "yaw-pitch-roll.toml").read_text()
    text = text.replace("min_deg = -90\nmax_deg = 90", "min_deg = -200\nmax_deg = 200")
    assert "max_deg = 200" in text
    return put("wide.toml", text)


def read_csv(path: str) -> tuple[list[str], np.ndarray]:
    with open(path) as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def test_solve_writes_degrees_per_joint(capsys):
    put("sweep.csv", SWEEP)
    assert main(["solve", "sweep.csv", "-o", "j.csv"]) == 0
    head, data = read_csv("j.csv")
    assert head == ["t", "yaw_deg", "pitch_deg", "roll_deg"]
    assert len(data) == 4 * 200 + 1 and data[0, 0] == 0 and data[-1, 0] == pytest.approx(4.0)
    # through nadir without a jump: yaw and roll stay where they were
    assert np.abs(data[:, 1] - 30).max() < 1e-6 and np.abs(data[:, 3] - 20).max() < 1e-6
    assert data[:, 2].max() == pytest.approx(135, abs=1e-6)
    g = Gimbal.from_config(CONFIGS / "yaw-pitch-roll.toml")
    R = g.fk(np.radians(data[:, 1:]))
    expect = so3.euler_to_matrix(np.radians(np.stack([np.full(len(data), 30.0), data[:, 2],
                                                      np.full(len(data), 20.0)], 1)), "ZYX")
    assert so3.geodesic_distance(R, expect).max() < 1e-8
    assert "playable" in capsys.readouterr().out


def test_solve_rate_and_config_by_name():
    put("gentle.csv", "# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n2,40,30,0\n4,-20,10,5\n")
    assert main(["solve", "gentle.csv", "--rate", "50", "--config", "yaw-roll-pitch", "-o", "j.csv"]) == 0
    head, data = read_csv("j.csv")
    assert head == ["t", "yaw_deg", "roll_deg", "pitch_deg"] and len(data) == 4 * 50 + 1
    assert np.allclose(np.diff(data[:, 0]), 0.02)


def test_solve_unreachable_exits_2_naming_joint_and_time(capsys):
    put("bad.csv", UNREACHABLE)
    assert main(["solve", "bad.csv", "-o", "j.csv"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gimbalctl: error: bad.csv: t = ")
    assert "pitch" in err and "-45.00°" in err
    assert not Path("j.csv").exists()
    assert main(["solve", "bad.csv", "-o", "j.csv", "--retime"]) == 2   # no time law reaches it
    assert not Path("j.csv").exists()


def test_solve_infeasible_exits_2_and_retime_fixes_it(capsys):
    put("k.csv", KEYHOLE)
    cfg = wide_roll_config()
    assert main(["solve", "k.csv", "--config", cfg, "-o", "j.csv"]) == 2
    err = capsys.readouterr().err
    assert "infeasible" in err and "--retime" in err and "velocity" in err
    assert not Path("j.csv").exists()
    assert main(["solve", "k.csv", "--config", cfg, "-o", "j.csv", "--retime"]) == 0
    out = capsys.readouterr().out
    assert "time added" in out
    added = float(out.split("time added ")[1].split(" s")[0])
    head, data = read_csv("j.csv")
    assert data[-1, 0] == pytest.approx(2.0 + added, abs=1e-3) and added > 0
    t, q = data[:, 0], np.radians(data[:, 1:])
    v = np.diff(q, axis=0) / np.diff(t)[:, None]
    # CSV rounding (1e-9 deg) aside, every joint within its 240°/s
    assert np.abs(v).max() <= math.radians(240) * (1 + 1e-6)


def test_retime_refuses_a_jump(capsys):
    put("k.csv", KEYHOLE)
    assert main(["solve", "k.csv", "-o", "j.csv", "--retime"]) == 2   # default roll ±90°
    assert "jumps" in capsys.readouterr().err


def test_check_verdicts_and_exit_codes(capsys):
    put("sweep.csv", SWEEP)
    put("k.csv", KEYHOLE)
    assert main(["check", "sweep.csv"]) == 0
    out = capsys.readouterr().out
    assert "verdict: playable as is" in out and "keyhole" in out and "pitch" in out
    assert main(["check", "k.csv"]) == 3      # not playable (2 is bad input)
    out = capsys.readouterr().out
    assert "NOT playable" in out and "infeasible: " in out


def test_check_json(capsys):
    put("k.csv", KEYHOLE)
    assert main(["check", "k.csv", "--json", "--config", wide_roll_config()]) == 3
    d = json.loads(capsys.readouterr().out)
    assert d["verdict"] == "infeasible" and d["ok"] is False and d["rate_hz"] == 200
    assert [j["joint"] for j in d["joints"]] == ["yaw", "pitch", "roll"]
    assert d["joints"][0]["peak_velocity_deg_s"] > d["joints"][0]["velocity_limit_deg_s"]
    (k,) = d["keyholes"]
    assert 0 < k["delta_deg"] < 0.5 and 0.9 < k["at_s"] < 1.2 and k["feasible"] is False
    kinds = {(v["joint"], v["kind"]) for v in d["violations"]}
    assert ("yaw", "velocity") in kinds and ("pitch", "velocity") not in kinds
    put("sweep.csv", SWEEP)
    assert main(["check", "sweep.csv", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["verdict"] == "playable" and d["violations"] == []


def test_check_unreachable_json(capsys):
    put("bad.csv", UNREACHABLE)
    assert main(["check", "bad.csv", "--json"]) == 3
    d = json.loads(capsys.readouterr().out)
    assert d["verdict"] == "unreachable" and d["unreachable"]["joint"] == "pitch"
    assert 0.4 < d["unreachable"]["time_s"] < 0.7


def test_bad_config_and_missing_file(capsys):
    put("sweep.csv", SWEEP)
    assert main(["check", "sweep.csv", "--config", "nope"]) == 2
    assert "shipped configs" in capsys.readouterr().err
    assert main(["solve", "absent.csv", "-o", "j.csv"]) == 2
    assert "absent.csv" in capsys.readouterr().err
    assert main(["solve", "sweep.csv", "--rate", "-5", "-o", "j.csv"]) == 2
    assert "--rate" in capsys.readouterr().err


def test_check_reports_a_discontinuity(capsys):
    """5° beside nadir with roll limited to ±90°: the joints must jump to the other branch."""
    lines = ["t,qw,qx,qy,qz"]
    for k, p in enumerate(np.linspace(60, 120, 7)):
        R = so3.axis_rotation(0, math.radians(5)) @ so3.axis_rotation(1, math.radians(p))
        q = so3.matrix_to_quat(R)
        lines.append(f"{k * 0.5}," + ",".join(repr(float(x)) for x in q))
    put("side.csv", "\n".join(lines) + "\n")
    assert main(["check", "side.csv"]) == 3
    out = capsys.readouterr().out
    assert "discontinuity" in out and "NOT playable" in out
    assert main(["check", "side.csv", "--config", wide_roll_config()]) in (0, 2)
    assert "discontinuity" not in capsys.readouterr().out
    assert main(["solve", "side.csv", "-o", "j.csv", "--retime"]) == 2
    assert "jumps" in capsys.readouterr().err
