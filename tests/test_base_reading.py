"""The base-motion file's own reading options (``--base-time-unit``, ``--base-duplicates``,
``--base-max-gap``/``--base-gaps``, ``--base-pose-world``/``--base-pose-frame`` …): the trajectory
readers' cleaning and frames, through the real CLI on ``sim://`` (``stabilise``, ``play --frame
earth``) and the simulator's ``sim://?base=FILE&base_…=`` options."""
from __future__ import annotations

import math

import numpy as np
import pytest

import gimbalctl
from gimbalctl.cli import build_parser, main
from gimbalctl.errors import InputError
from gimbalctl.telemetry import read_recording

S15, C15 = math.sin(math.radians(15.0)), math.cos(math.radians(15.0))

# a base that turns 0 → 20° of yaw over 1 s, with the time 0.5 s logged twice
DUP = "t,qw,qx,qy,qz\n0,1,0,0,0\n0.5,{c},0,0,{s}\n0.5,{c},0,0,{s}\n1.0,{c2},0,0,{s2}\n".format(
    c=math.cos(math.radians(5)), s=math.sin(math.radians(5)), c2=math.cos(math.radians(10)),
    s2=math.sin(math.radians(10)))


def _run(argv: list[str]) -> int:
    return main([*argv, "--no-progress"])


def _base_q(rec) -> np.ndarray:
    """The recorded base attitude q_EB (w, x, y, z) rows that have one."""
    r = read_recording(rec)
    q = np.column_stack([r[f"base_q{c}"] for c in "wxyz"])
    return q[np.isfinite(q).all(axis=1)]


def _yaw_deg(q) -> float:
    w, x, y, z = q
    return math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


# --------------------------------------------------------------------------- duplicates

def test_stabilise_base_duplicates_refused_then_merged(tmp_path, capsys):
    f = tmp_path / "dup.csv"
    f.write_text(DUP)
    assert _run(["stabilise", "--base", str(f), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert f"{f}:4:" in err and "--base-duplicates drop|last|mean" in err
    assert "gimbalctl convert" not in err and " --duplicates" not in err
    rec = tmp_path / "r.csv"
    assert _run(["stabilise", "--base", str(f), "--duration", "1", "--base-duplicates", "mean",
                 "--record", str(rec)]) == 0
    err = capsys.readouterr().err
    assert "duplicate timestamp merged (mean)" in err
    # the simulator read it the same way (the URL carries the option): its base reached 20° of yaw
    assert "base_duplicates=mean" in rec.read_text().splitlines()[3]
    assert _yaw_deg(_base_q(rec)[-1]) == pytest.approx(20.0, abs=0.01)


def test_play_earth_base_duplicates_are_the_base_files_option(tmp_path, capsys):
    f = tmp_path / "dup.csv"
    f.write_text(DUP)
    traj = tmp_path / "traj.csv"
    traj.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n1,1,0,0,0\n")
    # the trajectory's --duplicates is the trajectory's: the base file is still refused
    assert _run(["play", str(traj), "--frame", "earth", "--base", str(f), "--duplicates", "mean"]) == 2
    err = capsys.readouterr().err
    assert f"{f}:4:" in err and "--base-duplicates" in err
    assert _run(["play", str(traj), "--frame", "earth", "--base", str(f), "--base-duplicates", "last"]) == 0
    capsys.readouterr()


def test_base_reading_options_need_a_base_file_and_good_values(tmp_path, capsys):
    f = tmp_path / "dup.csv"
    f.write_text(DUP)
    assert _run(["stabilise", "--base-stdin", "--base-duplicates", "mean", "--duration", "1"]) == 2
    assert "--base-duplicates: only with --base FILE" in capsys.readouterr().err
    # a base-frame move has no base file: its reading options are refused, not ignored
    assert _run(["point", "--euler", "ZYX:5,0,0", "--degrees", "--base-duplicates", "mean"]) == 2
    assert "--base-duplicates: only with --base FILE" in capsys.readouterr().err
    assert _run(["stabilise", "--base", str(f), "--base-gaps", "bridge", "--duration", "1"]) == 2
    assert "--base-gaps bridge: needs --base-max-gap S" in capsys.readouterr().err
    assert _run(["stabilise", "--base", str(f), "--base-max-gap", "-1", "--duration", "1"]) == 2
    assert "--base-max-gap: expected a positive number" in capsys.readouterr().err
    # the URL's base file options are the CLI's to give
    assert _run(["stabilise", "--base", str(f), "--bus", "sim://?base_duplicates=mean", "--duration", "1"]) == 2
    assert "give the base file's reading options as --base-duplicates" in capsys.readouterr().err


# --------------------------------------------------------------------------- time unit, gaps

def test_stabilise_base_time_unit_ns(tmp_path, capsys):
    f = tmp_path / "ns.csv"
    c, s = math.cos(math.radians(10)), math.sin(math.radians(10))
    t0 = 1403636579000000000                      # epoch nanoseconds, as an IMU log (EuRoC) stamps them
    f.write_text(f"t,qw,qx,qy,qz\n{t0},1,0,0,0\n{t0 + 500000000},1,0,0,0\n{t0 + 1000000000},{c},0,0,{s}\n")
    # read as seconds, it lasts 31 years: refused, the warning naming the base file's option
    assert _run(["stabilise", "--base", str(f), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "epoch nanoseconds" in err and "pass --base-time-unit ns" in err
    rec = tmp_path / "r.csv"
    assert _run(["stabilise", "--base", str(f), "--base-time-unit", "ns", "--duration", "1.5",
                 "--record", str(rec)]) == 0
    capsys.readouterr()
    q = _base_q(rec)
    assert _yaw_deg(q[-1]) == pytest.approx(20.0, abs=0.01)       # the turn done in 1 s, not 1e9 s


def test_stabilise_base_gap_refused_then_bridged(tmp_path, capsys):
    f = tmp_path / "gap.csv"
    c, s = math.cos(math.radians(10)), math.sin(math.radians(10))
    f.write_text(f"t,qw,qx,qy,qz\n0,1,0,0,0\n0.1,1,0,0,0\n0.2,1,0,0,0\n1.2,{c},0,0,{s}\n1.3,{c},0,0,{s}\n")
    args = ["stabilise", "--base", str(f), "--duration", "1.5", "--base-max-gap", "0.5"]
    assert _run(args) == 2
    err = capsys.readouterr().err
    assert f"{f}:5:" in err and "--base-max-gap 0.5" in err and "--base-gaps bridge|hold" in err
    rec = tmp_path / "r.csv"
    assert _run([*args, "--base-gaps", "bridge", "--record", str(rec)]) == 0
    assert "bridged" in capsys.readouterr().err
    q = _base_q(rec)
    assert _yaw_deg(q[-1]) == pytest.approx(20.0, abs=0.01)


# --------------------------------------------------------------------------- frames: NED/FRD

def _ned_and_nwu(tmp_path):
    """One base motion written twice: an autopilot's NED/FRD attitude log (yaw ψ, pitch θ, roll φ,
    ZYX) and its NWU/FLU equivalent. NED → NWU is the half turn about x, FRD → FLU too, so
    q_EB = Rx(π)·Rz(ψ)Ry(θ)Rx(φ)·Rx(π)⁻¹ = Rz(−ψ)·Ry(−θ)·Rx(φ): yaw and pitch change sign, roll stays
    (a yaw to the east is clockwise seen from above: negative about NWU's up; nose up is positive
    about FRD's right, negative about FLU's left)."""
    rows = [(0.0, 0, 0, 0), (0.5, 15, 5, -10), (1.0, 30, 10, 20)]
    ned, nwu = tmp_path / "ned.csv", tmp_path / "nwu.csv"
    ned.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n"
                   + "".join(f"{t},{y},{p},{r}\n" for t, y, p, r in rows))
    nwu.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n"
                   + "".join(f"{t},{-y},{-p},{r}\n" for t, y, p, r in rows))
    return ned, nwu


def test_a_pure_yaw_of_30_deg_in_ned_frd_is_minus_30_about_nwu_up(tmp_path):
    """Hand computed: q_NED_FRD = (cos 15°, 0, 0, sin 15°) (heading 30° east of north) is
    q_EB = Rx(π)·q·Rx(π)⁻¹ = (cos 15°, 0, 0, −sin 15°): 30° towards −y (west is +y in NWU)."""
    from gimbalctl.commands.earth import base_reading, read_base_file

    f = tmp_path / "yaw.csv"
    f.write_text(f"t,qw,qx,qy,qz\n0,{C15},0,0,{S15}\n1,{C15},0,0,{S15}\n")
    args = build_parser().parse_args(["stabilise", "--base", str(f), "--base-pose-world", "ned",
                                      "--base-pose-frame", "frd"])
    q = read_base_file(str(f), base_reading(args)).quats
    assert q[0] == pytest.approx([C15, 0.0, 0.0, -S15], abs=1e-12)
    # the body x axis (forward) in E: north-east-ish is (cos 30°, −sin 30°, 0) in NWU
    w, x, y, z = q[0]
    fwd = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    assert fwd == pytest.approx((math.cos(math.radians(30)), -0.5, 0.0), abs=1e-12)


def test_stabilise_ned_frd_base_moves_the_simulator_as_its_nwu_flu_equivalent(tmp_path, capsys):
    ned, nwu = _ned_and_nwu(tmp_path)
    r_ned, r_nwu = tmp_path / "r_ned.csv", tmp_path / "r_nwu.csv"
    assert _run(["stabilise", "--base", str(ned), "--base-pose-world", "ned", "--base-pose-frame", "frd",
                 "--duration", "1.3", "--record", str(r_ned)]) == 0
    assert _run(["stabilise", "--base", str(nwu), "--duration", "1.3", "--record", str(r_nwu)]) == 0
    capsys.readouterr()
    a, b = _base_q(r_ned), _base_q(r_nwu)
    assert len(a) == len(b) >= 200
    assert np.abs(a - b).max() < 1e-6
    # at the end: yaw −30°, pitch −10°, roll 20° in NWU/FLU (ZYX)
    from gimbalctl.so3 import scalar
    e = np.degrees(scalar.quat_to_euler(tuple(a[-1]), "ZYX"))
    assert e == pytest.approx([-30.0, -10.0, 20.0], abs=0.01)


def test_play_earth_with_an_ned_base(tmp_path, capsys):
    ned, nwu = _ned_and_nwu(tmp_path)
    traj = tmp_path / "traj.csv"
    traj.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n1.2,1,0,0,0\n")
    recs = []
    for base, extra in ((ned, ["--base-pose-world", "ned", "--base-pose-frame", "frd"]), (nwu, [])):
        rec = tmp_path / f"r_{base.stem}.csv"
        assert _run(["play", str(traj), "--frame", "earth", "--base", str(base), *extra, "--record", str(rec)]) == 0
        recs.append(_base_q(rec))
    capsys.readouterr()
    n = min(len(recs[0]), len(recs[1]))
    assert n > 200 and np.abs(recs[0][:n] - recs[1][:n]).max() < 1e-6


def test_sim_url_base_reading_options(tmp_path):
    """``sim://?base=FILE&base_pose_world=ned&base_pose_frame=frd``: the simulator's base motion is the
    NWU/FLU file's; a bad URL option is refused naming it."""
    ned, nwu = _ned_and_nwu(tmp_path)
    with gimbalctl.connect(f"sim://?base={ned}&base_pose_world=ned&base_pose_frame=frd") as g:
        qa = g.bus.world.base.motion.q.copy()
    with gimbalctl.connect(f"sim://?base={nwu}") as g:
        qb = g.bus.world.base.motion.q.copy()
    assert qa.shape == qb.shape and np.abs(qa - qb).max() < 1e-12
    f = tmp_path / "dup.csv"
    f.write_text(DUP)
    with pytest.raises(InputError, match=r"dup.csv:4: .*base_duplicates=drop\|last\|mean"):
        gimbalctl.connect(f"sim://?base={f}")
    with pytest.raises(InputError, match="sim:// option base_duplicates=…: invalid choice: 'meen'"):
        gimbalctl.connect(f"sim://?base={f}&base_duplicates=meen")
    with pytest.raises(InputError, match="base_foo: not a base file's reading option"):
        gimbalctl.connect(f"sim://?base={f}&base_foo=1")
