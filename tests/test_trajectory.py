"""gimbalctl.trajectory: the Trajectory type, CSV/TUM/JSON readers and writers, validation."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gimbalctl import so3
from gimbalctl.errors import InputError, TrajectoryError
from gimbalctl.trajectory import (Trajectory, euler_angles, euler_to_quat_continuous, format_trajectory,
                                  parse_trajectory, read_trajectory, write_trajectory)

REPO = Path(__file__).resolve().parent.parent
TRAJ = REPO / "trajectories"
SEED = 777


def random_quats(n: int, g: np.random.Generator) -> np.ndarray:
    q = g.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def write(name: str, text: str) -> Path:
    p = Path(name)
    p.write_text(text)
    return p


# --------------------------------------------------------------------------- reading, good files

def test_csv_quaternion_any_column_order():
    a = read_trajectory(write("a.csv", "t,qw,qx,qy,qz\n0,1,0,0,0\n1.5,0.5,0.5,0.5,0.5\n"))
    b = read_trajectory(write("b.csv", "qx,qy,qz,qw,t\n0,0,0,1,0\n0.5,0.5,0.5,0.5,1.5\n"))
    assert np.array_equal(a.quats, b.quats) and np.array_equal(a.times, b.times)
    assert a.quats.tolist() == [[1, 0, 0, 0], [0.5, 0.5, 0.5, 0.5]]
    assert a.lines == (2, 3) and a.fmt == "csv" and a.source == "a.csv"
    assert a.duration == 1.5 and len(a) == 2


def test_scalar_last_trap_is_avoided_by_names():
    """A w-first 45° yaw read as scalar-last would be a 135° turn about x: names prevent it."""
    h = math.radians(45) / 2
    tr = read_trajectory(write("y.csv", f"t,qw,qx,qy,qz\n0,{math.cos(h)},0,0,{math.sin(h)}\n"))
    assert np.degrees(so3.quat_to_euler(tr.quats[0], "ZYX")) == pytest.approx([45, 0, 0], abs=1e-12)
    tum = read_trajectory(write("y.tum", f"0 1 2 3 0 0 {math.sin(h)} {math.cos(h)}\n"))
    assert np.allclose(tum.quats, tr.quats, atol=1e-15)


def test_csv_euler_columns_placed_by_name_and_sequence():
    g = np.random.default_rng(SEED)
    ang = g.uniform(-80, 80, (6, 3))
    ref = Rotation.from_euler("ZYX", ang, degrees=True).as_quat(scalar_first=True)
    rows = "\n".join(f"{i},{r},{y},{p}" for i, (y, p, r) in enumerate(ang))
    tr = read_trajectory(write("e.csv", "# euler: ZYX\nt,roll_deg,yaw_deg,pitch_deg\n" + rows + "\n"))
    assert np.all(so3.quat_distance(tr.quats, ref) < 1e-12)
    # XYZ: the first angle is about x = roll
    ref2 = Rotation.from_euler("XYZ", ang[:, ::-1], degrees=True).as_quat(scalar_first=True)
    tr2 = read_trajectory(write("e2.csv", "t,yaw,pitch,roll\n" + "\n".join(
        f"{i},{y},{p},{r}" for i, (y, p, r) in enumerate(ang)) + "\n"), euler="XYZ", degrees=True)
    assert np.all(so3.quat_distance(tr2.quats, ref2) < 1e-12)


@pytest.mark.parametrize("seq", so3.SEQUENCES)
def test_csv_generic_euler_columns_every_sequence(seq):
    g = np.random.default_rng(SEED + so3.SEQUENCES.index(seq))
    ang = g.uniform(-3, 3, (5, 3))
    ref = Rotation.from_euler(seq, ang).as_quat(scalar_first=True)
    text = f"# euler: {seq}\nt,e1_rad,e2_rad,e3_rad\n" + "\n".join(
        f"{i},{a},{b},{c}" for i, (a, b, c) in enumerate(ang)) + "\n"
    tr = read_trajectory(write("g.csv", text))
    assert np.all(so3.quat_distance(tr.quats, ref) < 1e-12)
    # and back out: Euler CSV round trip to the same rotations
    write_trajectory(tr, "back.csv", euler=seq, degrees=True)
    again = read_trajectory("back.csv")
    assert np.all(so3.quat_distance(again.quats, ref) < 1e-12)


def test_csv_rotation_vectors():
    g = np.random.default_rng(SEED + 1)
    r = g.normal(size=(5, 3))
    ref = Rotation.from_rotvec(r).as_quat(scalar_first=True)
    text = "t,rx,ry,rz\n" + "\n".join(f"{i},{a},{b},{c}" for i, (a, b, c) in enumerate(r)) + "\n"
    assert np.all(so3.quat_distance(read_trajectory(write("r.csv", text)).quats, ref) < 1e-12)
    text = "t,rz_deg,rx_deg,ry_deg\n" + "\n".join(
        f"{i},{c},{a},{b}" for i, (a, b, c) in enumerate(np.degrees(r))) + "\n"
    assert np.all(so3.quat_distance(read_trajectory(write("r2.csv", text)).quats, ref) < 1e-12)
    text = "t,rx,ry,rz\n" + "\n".join(f"{i},{a},{b},{c}" for i, (a, b, c) in enumerate(np.degrees(r))) + "\n"
    assert np.all(so3.quat_distance(read_trajectory(write("r3.csv", text), degrees=True).quats, ref) < 1e-12)
    with pytest.raises(TrajectoryError, match="says deg"):
        read_trajectory("r2.csv", degrees=False)


def test_crlf_bom_and_spaces_are_fine():
    Path("w.csv").write_bytes(b"\xef\xbb\xbf# made on Windows\r\n t , qw , qx , qy , qz \r\n0, 1, 0, 0, 0\r\n")
    tr = read_trajectory("w.csv")
    assert tr.quats.tolist() == [[1, 0, 0, 0]] and tr.lines == (3,)


def test_norms_close_to_one_are_normalised():
    tr = read_trajectory(write("n.csv", "t,qw,qx,qy,qz\n0,1.0009,0,0,0\n1,0,0.9992,0,0\n"))
    assert np.allclose(np.linalg.norm(tr.quats, axis=1), 1.0, atol=1e-15)
    assert tr.quats[0].tolist() == [1, 0, 0, 0]


def test_tum_positions_ignored_comments_skipped():
    text = "# timestamp tx ty tz qx qy qz qw\n\n1.0 10 20 30 0 0 0 1\n  2.5\t-1 -2 -3  1 0 0 0 \n"
    tr = read_trajectory(write("a.tum", text))
    assert tr.times.tolist() == [1.0, 2.5] and tr.lines == (3, 4)
    assert tr.quats.tolist() == [[1, 0, 0, 0], [0, 1, 0, 0]]
    assert read_trajectory(write("a.txt", text)).fmt == "tum"


def test_json_list_and_object_forms():
    a = read_trajectory(write("a.json", '[{"t": 0, "q": [1, 0, 0, 0]},\n {"t": 1, "q": [0, 0, 0, 1]}]'))
    assert a.lines == (1, 2) and a.quats.tolist() == [[1, 0, 0, 0], [0, 0, 0, 1]]
    b = read_trajectory(write("b.json", '{"format": "gimbalctl-trajectory", "version": 1,\n'
                              ' "euler": "ZYX", "degrees": true,\n "keyframes": [\n'
                              '  {"t": 0, "angles": [0, 0, 0]},\n  {"t": 2, "angles": [90, 0, 0]}\n]}\n'))
    assert b.lines == (4, 5)
    assert np.allclose(b.quats[1], [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-15)
    c = read_trajectory(write("c.json", '[{"t": 0, "rotvec": [0, 0, 1.0]}]'))
    assert np.allclose(c.quats[0], so3.rotvec_to_quat([0, 0, 1.0]), atol=1e-15)


def test_format_from_content_when_suffix_unknown():
    assert read_trajectory(write("x.traj", "t,qw,qx,qy,qz\n0,1,0,0,0\n")).fmt == "csv"
    assert read_trajectory(write("x.dat", "# c\n0 0 0 0 0 0 0 1\n")).fmt == "tum"
    assert read_trajectory(write("x.log", ' [{"t": 0, "q": [1, 0, 0, 0]}]')).fmt == "json"
    assert read_trajectory(write("y.csv", "0 0 0 0 0 0 0 1\n"), fmt="tum").fmt == "tum"


# --------------------------------------------------------------------------- malformed files

Q = "t,qw,qx,qy,qz\n"
EU = "# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n"
BAD = [
    # (id, file name, content, read kwargs, expected line, message fragment)
    ("csv-empty", "a.csv", "", {}, 1, "empty"),
    ("csv-comments-only", "a.csv", "# nothing\n\n# here\n", {}, 3, "no header"),
    ("csv-headerless", "a.csv", "# data\n0,1,0,0,0\n1,1,0,0,0\n", {}, 2, "no header"),
    ("csv-unknown-column", "a.csv", "t,qw,qx,qy,qz,speed\n0,1,0,0,0,3\n", {}, 1, "unknown column 'speed'"),
    ("csv-semicolons", "a.csv", "t;qw;qx;qy;qz\n0;1;0;0;0\n", {}, 1, "separated by commas"),
    ("csv-duplicate-column", "a.csv", "t,qw,qx,qx,qy,qz\n0,1,0,0,0,0\n", {}, 1, "twice"),
    ("csv-no-time", "a.csv", "# c\nqw,qx,qy,qz\n1,0,0,0\n", {}, 2, "time column"),
    ("csv-two-times", "a.csv", "t,time,qw,qx,qy,qz\n0,0,1,0,0,0\n", {}, 1, "more than one time"),
    ("csv-incomplete-quat", "a.csv", "t,qw,qx,qy\n0,1,0,0\n", {}, 1, "missing qz"),
    ("csv-mixed-representations", "a.csv", "t,qw,qx,qy,qz,yaw_deg\n0,1,0,0,0,0\n", {}, 1, "mixes"),
    ("csv-no-orientation", "a.csv", "t\n0\n", {}, 1, "no orientation"),
    ("csv-empty-header-field", "a.csv", "t,qw,,qy,qz\n0,1,0,0,0\n", {}, 1, "column 3 is empty"),
    ("csv-euler-no-sequence", "a.csv", "t,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n", {}, 1, "sequence"),
    ("csv-euler-no-unit", "a.csv", "# euler: ZYX\nt,yaw,pitch,roll\n0,0,0,0\n", {}, 2, "unit of column"),
    ("csv-euler-unit-conflict", "a.csv", EU + "0,0,0,0\n", {"degrees": False}, 2, "says deg"),
    ("csv-euler-bad-directive", "a.csv", "# euler: ZZX\nt,e1_deg,e2_deg,e3_deg\n0,0,0,0\n", {}, 1,
     "unknown Euler sequence 'ZZX'"),
    ("csv-euler-directive-conflict", "a.csv", EU + "0,0,0,0\n", {"euler": "XYZ"}, 1, "declares"),
    ("csv-euler-two-directives", "a.csv", "# euler: ZYX\n# euler: XYZ\nt,e1_deg,e2_deg,e3_deg\n0,0,0,0\n",
     {}, 2, "second"),
    ("csv-ypr-proper-sequence", "a.csv", "# euler: ZYZ\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n", {}, 2,
     "Tait-Bryan"),
    ("csv-euler-incomplete", "a.csv", EU.replace(",roll_deg", "") + "0,0,0\n", {}, 2, "missing roll"),
    ("csv-field-count", "a.csv", Q + "0,1,0,0,0\n1,1,0,0\n", {}, 3, "expected 5 fields"),
    ("csv-not-a-number", "a.csv", Q + "0,1,0,0,0\n\n1,1,zero,0,0\n", {}, 4, "'zero' is not a number"),
    ("csv-empty-field", "a.csv", Q + "0,1,,0,0\n", {}, 2, "empty field"),
    ("csv-nan", "a.csv", Q + "0,1,0,0,0\n1,nan,0,0,0\n", {}, 3, "not a finite"),
    ("csv-inf-time", "a.csv", Q + "inf,1,0,0,0\n", {}, 2, "not a finite"),
    ("csv-norm", "a.csv", Q + "0,1,0,0,0\n1,1,1,0,0\n", {}, 3, "norm 1.41421"),
    ("csv-norm-just-outside", "a.csv", Q + "0,1.0011,0,0,0\n", {}, 2, "norm 1.0011"),
    ("csv-zero-quat", "a.csv", Q + "0,0,0,0,0\n", {}, 2, "zero quaternion"),
    ("csv-time-equal", "a.csv", Q + "0,1,0,0,0\n# c\n0,1,0,0,0\n", {}, 4, "increase strictly"),
    ("csv-time-decreasing", "a.csv", Q + "0,1,0,0,0\n2,1,0,0,0\n1,1,0,0,0\n", {}, 4, "increase strictly"),
    ("csv-header-only", "a.csv", "# c\n" + Q, {}, 2, "no keyframes"),
    ("csv-not-utf8", "a.csv", None, {}, 2, "not UTF-8"),
    ("tum-field-count", "a.tum", "# c\n0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n", {}, 3, "expected 8 fields"),
    ("tum-commas", "a.tum", "0,0,0,0,0,0,0,1\n", {}, 1, "CSV"),
    ("tum-not-a-number", "a.tum", "0 0 0 0 0 0 0 one\n", {}, 1, "qw: 'one'"),
    ("tum-norm", "a.tum", "0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 2\n", {}, 2, "norm 2"),
    ("tum-time", "a.tum", "1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", {}, 2, "increase strictly"),
    ("tum-empty", "a.tum", "# only a comment\n", {}, 1, "no keyframes"),
    ("tum-nan-position", "a.tum", "0 nan 0 0 0 0 0 1\n", {}, 1, "tx"),
    ("json-syntax", "a.json", '[\n {"t": 0, "q": [1, 0, 0, 0]},\n {"t": 1 "q": [1, 0, 0, 0]}\n]', {}, 3,
     "invalid JSON"),
    ("json-empty", "a.json", "  \n", {}, 1, "empty"),
    ("json-not-list", "a.json", '"hello"', {}, 1, "expected a list"),
    ("json-keyframe-not-object", "a.json", '[\n {"t": 0, "q": [1, 0, 0, 0]},\n [1, 2]\n]', {}, 3,
     "keyframe 1 must be an object"),
    ("json-missing-t", "a.json", '[\n {"q": [1, 0, 0, 0]}\n]', {}, 2, "missing 't'"),
    ("json-q-length", "a.json", '[\n {"t": 0,\n  "q": [1, 0, 0]}\n]', {}, 2, "list of 4"),
    ("json-q-string", "a.json", '[{"t": 0, "q": [1, 0, 0, "0"]}]', {}, 1, "expected a number"),
    ("json-t-bool", "a.json", '[{"t": true, "q": [1, 0, 0, 0]}]', {}, 1, "expected a number"),
    ("json-two-kinds", "a.json", '[{"t": 0, "q": [1, 0, 0, 0], "rotvec": [0, 0, 0]}]', {}, 1,
     "exactly one"),
    ("json-mixed-kinds", "a.json", '[{"t": 0, "q": [1, 0, 0, 0]},\n{"t": 1, "rotvec": [0, 0, 0]}]', {}, 2,
     "earlier keyframes"),
    ("json-unknown-key", "a.json", '[{"t": 0, "q": [1, 0, 0, 0], "speed": 3}]', {}, 1, "unknown key 'speed'"),
    ("json-angles-no-euler", "a.json", '{"degrees": true, "keyframes": [\n{"t": 0, "angles": [0, 0, 0]}]}',
     {}, 2, "sequence"),
    ("json-angles-no-unit", "a.json", '{"euler": "ZYX", "keyframes": [\n{"t": 0, "angles": [0, 0, 0]}]}',
     {}, 2, "unit"),
    ("json-bad-euler", "a.json", '\n{"euler": "ABC", "keyframes": []}', {}, 2, "unknown Euler"),
    ("json-unknown-top", "a.json", '{"frames": []}', {}, 1, "unknown key 'frames'"),
    ("json-no-keyframes-key", "a.json", '{"version": 1}', {}, 1, "no 'keyframes'"),
    ("json-wrong-version", "a.json", '{"version": 2, "keyframes": []}', {}, 1, "version 2"),
    ("json-empty-list", "a.json", '{"keyframes":\n  []}', {}, 2, "no keyframes"),
    ("json-nan", "a.json", '[{"t": 0, "q": [1, 0, 0, 0]},\n{"t": NaN, "q": [1, 0, 0, 0]}]', {}, 2,
     "not a finite"),
    ("json-time", "a.json", '[{"t": 1, "q": [1, 0, 0, 0]},\n\n{"t": 0.5, "q": [1, 0, 0, 0]}]', {}, 3,
     "increase strictly"),
    ("json-norm", "a.json", '[\n{"t": 1, "q": [0.5, 0, 0, 0]}]', {}, 2, "norm 0.5"),
    ("json-extra-data", "a.json", '[{"t": 1, "q": [1, 0, 0, 0]}]\n\n[]', {}, 3, "extra data"),
]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_malformed_file_refused_with_line(case):
    _, name, text, kw, line, fragment = case
    p = Path(name)
    if text is None:
        p.write_bytes(b"t,qw,qx,qy,qz\n0,1,0,0,0\xff\n")
    else:
        p.write_text(text)
    with pytest.raises(TrajectoryError) as ei:
        read_trajectory(p, **kw)
    e = ei.value
    assert e.file == name
    assert e.line == line, str(e)
    assert fragment in e.message, str(e)
    assert str(e).startswith(f"{name}:{line}: ")
    assert isinstance(e, InputError) and isinstance(e, ValueError)


def test_at_least_twenty_kinds_of_malformed_file():
    assert len(BAD) >= 20
    assert len({c[0] for c in BAD}) == len(BAD)


def test_missing_file_and_directory():
    with pytest.raises(TrajectoryError, match="no such file"):
        read_trajectory("nope.csv")
    Path("d.csv").mkdir()
    with pytest.raises(TrajectoryError, match="directory"):
        read_trajectory("d.csv")
    with pytest.raises(TrajectoryError, match="cannot tell the format"):
        read_trajectory(write("x.bin", ""))


# --------------------------------------------------------------------------- writing, round trips

@pytest.mark.parametrize("fmt", ["csv", "tum", "json"])
def test_quaternion_round_trip_is_exact_and_keeps_signs(fmt):
    g = np.random.default_rng(SEED + 2)
    q = random_quats(30, g)
    t = np.cumsum(g.uniform(0.001, 1.0, 30))
    tr = Trajectory(t, q)
    path = f"out.{fmt}"
    write_trajectory(tr, path)
    back = read_trajectory(path)
    assert np.array_equal(back.times, tr.times)
    assert np.array_equal(back.quats, tr.quats)     # bit-exact, signs included
    assert back.fmt == fmt


@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_rotvec_and_euler_round_trips(fmt):
    g = np.random.default_rng(SEED + 3)
    q = random_quats(10, g)
    tr = Trajectory(np.arange(10.0), q)
    write_trajectory(tr, f"r.{fmt}", rotvec=True)
    assert np.all(so3.quat_distance(read_trajectory(f"r.{fmt}").quats, q) < 1e-12)
    for degrees in (False, True):
        write_trajectory(tr, f"e.{fmt}", euler="zxz", degrees=degrees)
        assert np.all(so3.quat_distance(read_trajectory(f"e.{fmt}").quats, q) < 1e-12)


def test_writer_refuses_impossible_combinations():
    tr = Trajectory([0.0], [[1.0, 0, 0, 0]])
    with pytest.raises(InputError, match="TUM"):
        write_trajectory(tr, "x.tum", euler="ZYX")
    with pytest.raises(InputError, match="suffix"):
        write_trajectory(tr, "x.xyz")
    with pytest.raises(InputError, match="not both"):
        write_trajectory(tr, "x.csv", euler="ZYX", rotvec=True)
    with pytest.raises(InputError, match="Euler sequence"):
        write_trajectory(tr, "x.csv", euler="ZZY")


def test_euler_output_is_continuous_and_keeps_winding():
    yaw = np.array([0, 100, 190, 280, 370, 530])
    ang = np.radians(np.stack([yaw, np.full(6, 20), np.zeros(6)], axis=1))
    q = euler_to_quat_continuous(ang, "ZYX")
    # the same rotations as scipy's, signs continuous in the angles
    ref = Rotation.from_euler("ZYX", ang).as_quat(scalar_first=True)
    assert np.all(so3.quat_distance(q, ref) < 1e-12)
    assert np.allclose(np.degrees(euler_angles(q, "ZYX")), np.stack([yaw, [20] * 6, [0] * 6], 1), atol=1e-9)
    # a single step over 180°: short loses it, follow keeps it (the quaternion signs say which)
    q2 = euler_to_quat_continuous(np.radians([[0, 0, 0], [270, 0, 0]]), "ZYX")
    assert np.degrees(euler_angles(q2, "ZYX"))[1, 0] == pytest.approx(-90)
    assert np.degrees(euler_angles(q2, "ZYX", winding="follow"))[1, 0] == pytest.approx(270)
    txt = format_trajectory(Trajectory([0, 1], q2), "csv", euler="ZYX", degrees=True, winding="follow")
    assert txt.splitlines()[-1] == "1.0,270.0,0.0,0.0"


def test_euler_output_at_gimbal_lock_keeps_previous_first_angle():
    ang = np.radians([[30, 60, 10], [30, 90, 10], [30, 60, 10]])
    q = so3.euler_to_quat(ang, "ZYX")
    out = np.degrees(euler_angles(q, "ZYX"))
    assert out[1, 0] == pytest.approx(30, abs=1e-9) and out[1, 1] == pytest.approx(90, abs=1e-9)
    assert out[1, 2] == pytest.approx(10, abs=1e-6)
    assert np.allclose(out[2], [30, 60, 10], atol=1e-9)


# --------------------------------------------------------------------------- Trajectory

def test_trajectory_validation_and_sampling():
    with pytest.raises(TrajectoryError, match="at least one"):
        Trajectory([], np.zeros((0, 4)))
    with pytest.raises(TrajectoryError, match="keyframe 1: time"):
        Trajectory([0, 0], [[1.0, 0, 0, 0]] * 2)
    with pytest.raises(TrajectoryError, match="keyframe 0: quaternion norm"):
        Trajectory([0], [[2.0, 0, 0, 0]], source="mem")
    with pytest.raises(TrajectoryError, match="numbers"):
        Trajectory(["a"], [[1.0, 0, 0, 0]])
    e = pytest.raises(TrajectoryError, Trajectory, [0, 1], [[1.0, 0, 0, 0], [9, 0, 0, 0]],
                      source="f.csv", lines=[5, 7]).value
    assert e.file == "f.csv" and e.line == 7
    g = np.random.default_rng(SEED + 4)
    tr = Trajectory([1.0, 2.0, 3.05], random_quats(3, g))
    t, q = tr.sample(10.0)
    assert t[0] == 1.0 and len(t) == 22 and np.allclose(np.diff(t), 0.1)
    assert t[-1] >= tr.end and np.array_equal(q[-1], tr.quats[-1]) and np.array_equal(q[0], tr.quats[0])
    # sampled orientations lie on the spline
    assert np.array_equal(q, tr.spline().orientation(t))
    t2, _ = tr.sample(20.0)
    assert len(t2) == 42
    with pytest.raises(InputError, match="rate_hz"):
        tr.sample(0)
    pk = tr.peaks()
    ts = np.linspace(tr.start, tr.end, 20001)
    w = np.linalg.norm(tr.spline().angular_velocity(ts), axis=1)
    assert pk.speed == pytest.approx(w.max(), rel=1e-3) and tr.start <= pk.speed_time <= tr.end
    assert Trajectory([0.0], [[1.0, 0, 0, 0]]).peaks() == (0.0, 0.0, 0.0, 0.0)


def test_from_euler_and_rotvec_constructors():
    tr = Trajectory.from_euler([0, 1], [[0, 0, 0], [190, 0, 0]], "ZYX", degrees=True)
    assert tr.quats[1, 0] < 0  # sign-continuous: carries the +190° winding
    S = tr.spline(winding="follow")
    assert S.angular_velocity(0.5)[2] > 0
    assert tr.spline().angular_velocity(0.5)[2] < 0
    rv = Trajectory.from_rotvec([0, 1], [[0, 0, 0], [0, 0, 4.0]])
    assert rv.quats[1, 0] < 0


def test_parse_trajectory_from_text():
    tr = parse_trajectory("t,qw,qx,qy,qz\n0,1,0,0,0\n", fmt="csv", name="<stdin>")
    assert tr.source == "<stdin>"
    with pytest.raises(InputError, match="format"):
        parse_trajectory("", fmt="xml")
    with pytest.raises(TrajectoryError, match="--in-euler"):
        parse_trajectory(EU + "0,0,0,0\n", fmt="csv", euler="QQQ")


# --------------------------------------------------------------------------- the example files

def _dense_euler(tr: Trajectory, rate: float = 200.0, winding: str = "short") -> tuple[np.ndarray, np.ndarray]:
    t, q = tr.sample(rate, winding=winding)
    return t, np.degrees(euler_angles(q, "ZYX"))


def test_examples_all_read():
    files = sorted(p for p in TRAJ.iterdir() if p.suffix in (".csv", ".tum", ".json", ".txt"))
    assert {"lock-pass.csv", "yaw-wind.csv"} <= {p.name for p in files}
    assert {p.suffix for p in files} >= {".csv", ".tum", ".json"}
    for p in files:
        tr = read_trajectory(p)
        assert len(tr) >= 2 and tr.duration > 0
        if not p.name.startswith("base-"):     # base motions (stabilise --base) may be faster than the gimbal
            assert tr.peaks().speed < math.radians(90)


def test_lock_pass_goes_exactly_through_gimbal_lock():
    tr = read_trajectory(TRAJ / "lock-pass.csv")
    assert 6.0 <= tr.duration <= 10.0
    R = so3.quat_to_matrix(tr.quats)
    down = np.nonzero(np.all(R[:, :, 0] == [0.0, 0.0, -1.0], axis=1) |
                      (np.abs(R[:, :, 0] - [0, 0, -1]).max(axis=1) < 1e-15))[0]
    assert len(down) == 1
    k = int(down[0])
    e = so3.quat_to_euler(tr.quats[k], "ZYX")
    assert e[1] == math.pi / 2                         # pitch exactly +90°: the lock of Z-Y-X
    S = tr.spline()
    assert np.array_equal(S.orientation(tr.times[k]), tr.quats[k])
    assert np.linalg.norm(S.angular_velocity(tr.times[k])) > 0.1   # passes through, not a stop
    # heading before and after differ; joints (continuous Euler) inside the default config's limits
    t, ang = _dense_euler(tr)
    assert ang[:, 0].min() >= -540 and ang[:, 0].max() <= 540
    assert ang[:, 1].min() >= -45 and ang[:, 1].max() <= 135
    assert np.abs(ang[:, 2]).max() <= 90
    assert np.abs(np.diff(ang, axis=0)).max() < 1.0       # no jumps at 200 Hz: ≤ 200°/s per joint
    fwd0 = R[0][:, 0]
    fwd1 = R[-1][:, 0]
    h0, h1 = math.degrees(math.atan2(fwd0[1], fwd0[0])), math.degrees(math.atan2(fwd1[1], fwd1[0]))
    assert abs((h1 - h0 + 180) % 360 - 180) > 30
    assert tr.peaks().speed <= math.radians(60)


def test_yaw_wind_winds_past_180():
    tr = read_trajectory(TRAJ / "yaw-wind.csv")
    t, ang = _dense_euler(tr)
    assert np.all(np.diff(ang[:, 0]) > 0)              # the pan only ever turns one way
    assert ang[-1, 0] == pytest.approx(400) and ang[:, 0].max() <= 400 + 1e-9
    keys = np.isin(t, tr.times)
    assert np.allclose(ang[keys, 0], [0, 100, 190, 280, 370, 400], atol=1e-9)
    assert tr.peaks().speed <= math.radians(60)
    long = read_trajectory(TRAJ / "yaw-long-turn.csv")
    _, short = _dense_euler(long)
    _, follow = _dense_euler(long, winding="follow")
    assert short[-1, 0] == pytest.approx(-90) and follow[-1, 0] == pytest.approx(270)
