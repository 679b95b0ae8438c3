"""Recorded poses in the gimbal's frames: --pose-frame, --pose-world, --relative first|heading
(gimbalctl.trajectory.recorded, over gimbalctl.frames), through the API and the CLI."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.cli import main
from gimbalctl.trajectory import read_trajectory
from gimbalctl.trajectory.recorded import Preparation, heading


def _axis(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg) / 2
    v = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}[axis]
    return np.array([math.cos(a), *(math.sin(a) * np.array(v))])


def _mul(*qs: np.ndarray) -> np.ndarray:
    out = qs[0]
    for q in qs[1:]:
        out = so3.quat_multiply(out, q)
    return out


def _same(a: np.ndarray, b: np.ndarray) -> None:
    assert abs(abs(float(np.dot(a, b))) - 1.0) < 1e-12, (a, b)


def _tum(path, quats, dt=0.5):
    path.write_text("".join(f"{i * dt} 0 0 0 {float(q[1])!r} {float(q[2])!r} {float(q[3])!r} {float(q[0])!r}\n" for i, q in enumerate(quats)))
    return path


def test_optical_pose_relative_to_the_first_is_the_hand_computed_payload_rotation(tmp_path):
    # a SLAM camera (optical: z forward, x right, y down) somewhere in its own world, then panned right
    # by 30° (about its y, down) and tilted up by 20° (about its x, right): for the payload (FLU) that
    # is yaw −30° (about z, up) then pitch −20° (about y, left; positive pitch looks down)
    c0 = so3.quat_normalize(np.array([0.3, -0.5, 0.7, 0.2]))
    c1 = _mul(c0, _axis("y", 30.0), _axis("x", 20.0))
    p = _tum(tmp_path / "slam.tum", [c0, c1])
    tr = read_trajectory(p, prepare=Preparation(pose_frame="optical", relative="first"))
    _same(tr.quats[0], np.array([1.0, 0, 0, 0]))
    _same(tr.quats[1], _mul(_axis("z", -30.0), _axis("y", -20.0)))
    assert any("optical frame" in n and "relative to the first pose" in n for n in tr.notes)
    # and the first pose becomes a given orientation, the motion seen from there
    home = _axis("z", 90.0)
    tr = read_trajectory(p, prepare=Preparation(pose_frame="optical", relative="first",
                                                relative_to=tuple(home), relative_name="h"))
    _same(tr.quats[0], home)
    _same(tr.quats[1], _mul(home, _axis("z", -30.0), _axis("y", -20.0)))


def test_frd_and_ned_poses_convert_at_the_boundary(tmp_path):
    # an aircraft-style pose: FRD body in NED, nose 30° right of north, level → in NWU/FLU a yaw of −30°
    q_ned_frd = _axis("z", 30.0)
    tr = read_trajectory(_tum(tmp_path / "a.tum", [q_ned_frd]),
                         prepare=Preparation(pose_frame="frd", pose_world="ned"))
    _same(tr.quats[0], _axis("z", -30.0))


def test_relative_heading_removes_only_the_first_heading_and_keeps_tilt(tmp_path):
    # a mocap camera that starts heading 40° and looking 30° down, then pans 10° left at that tilt
    q0 = _mul(_axis("z", 40.0), _axis("y", 30.0))
    q1 = _mul(_axis("z", 50.0), _axis("y", 30.0))
    assert math.degrees(heading(q0)) == pytest.approx(40.0)
    tr = read_trajectory(_tum(tmp_path / "m.tum", [q0, q1]), prepare=Preparation(relative="heading"))
    _same(tr.quats[0], _axis("y", 30.0))                     # still 30° down
    _same(tr.quats[1], _mul(_axis("z", 10.0), _axis("y", 30.0)))
    assert any("first heading (40.00 deg) removed" in n for n in tr.notes)


def test_cli_frame_options_are_shared_and_checked(tmp_path, capsys):
    c0 = np.array([1.0, 0, 0, 0])
    c1 = _mul(c0, _axis("y", 30.0))
    src = _tum(tmp_path / "slam.tum", [c0, c1])
    out = tmp_path / "rel.csv"
    assert main(["convert", str(src), str(out), "--pose-frame", "optical", "--relative"]) == 0
    back = read_trajectory(out)
    _same(back.quats[1], _axis("z", -30.0))
    # check: --relative-to names a config orientation; an unknown one is refused naming what exists
    assert main(["check", str(src), "--pose-frame", "optical", "--relative", "first", "--relative-to", "nadir"]) == 2
    err = capsys.readouterr().err
    assert "--relative-to nadir: no [orientations.nadir]" in err and "home" in err
    assert main(["check", str(src), "--pose-frame", "optical", "--relative", "--relative-to", "park"]) in (0, 3)
    out_text = capsys.readouterr()
    assert "which becomes the config's park" in out_text.err
