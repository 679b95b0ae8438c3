"""ROS 2 bags (MCAP) as trajectories: one topic of PoseStamped/QuaternionStamped orientations, chosen
with --topic when there are several; gimbalctl's own MCAP recordings still replay as recordings."""
from __future__ import annotations

import math

import numpy as np

from gimbalctl.trajectory.model import file_start
import pytest

pytest.importorskip("mcap_ros2")

from mcap_ros2.writer import Writer  # noqa: E402

from gimbalctl.cli import main  # noqa: E402
from gimbalctl.errors import InputError, TrajectoryError  # noqa: E402
from gimbalctl.replay import is_recording  # noqa: E402
from gimbalctl.trajectory import read_trajectory, write_trajectory  # noqa: E402
from gimbalctl.trajectory.clean import Cleaning  # noqa: E402

_SEP = "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
POSE = ("std_msgs/Header header\nPose pose\n" + _SEP + _HEADER + _SEP + _TIME + _SEP
        + "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n" + _SEP
        + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n" + _SEP + _QUAT)
QSTAMPED = "std_msgs/Header header\nQuaternion quaternion\n" + _SEP + _HEADER + _SEP + _TIME + _SEP + _QUAT
T0 = 1_700_000_000 * 10 ** 9 + 123


def _q(deg: float) -> dict:
    a = math.radians(deg) / 2
    return {"x": 0.0, "y": 0.0, "z": math.sin(a), "w": math.cos(a)}


def _stamp(ns: int) -> dict:
    return {"stamp": {"sec": ns // 10 ** 9, "nanosec": ns % 10 ** 9}, "frame_id": "map"}


def _bag(path, second_topic: bool = True):
    with open(path, "wb") as f:
        w = Writer(f)
        pose = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE)
        qs = w.register_msgdef("geometry_msgs/msg/QuaternionStamped", QSTAMPED)
        for i in range(5):
            ns = T0 + i * 50_000_000
            w.write_message("/cam/pose", pose, {"header": _stamp(ns), "pose": {
                "position": {"x": 1.0, "y": 2.0, "z": 3.0}, "orientation": _q(10.0 * i)}},
                log_time=ns + 7_000_000)
            if second_topic:
                w.write_message("/imu/q", qs, {"header": _stamp(ns), "quaternion": _q(-5.0 * i)}, log_time=ns)
        w.finish()
    return path


def test_a_pose_topic_is_read_by_its_stamps_scalar_first(tmp_path):
    p = _bag(tmp_path / "run.mcap", second_topic=False)
    assert not is_recording(p)                      # a ROS 2 bag, not a gimbalctl recording
    tr = read_trajectory(p)
    assert tr.fmt == "mcap" and len(tr) == 5 and tr.lines == (1, 2, 3, 4, 5)
    np.testing.assert_allclose(tr.times - tr.start, np.arange(5) * 0.05, atol=1e-6)   # stamps, not log times (7 ms later)
    assert tr.start == 0.0 and file_start(tr) == pytest.approx(T0 / 1e9)   # exact stamps, from the first
    a = math.radians(20.0) / 2
    np.testing.assert_allclose(tr.quats[2], [math.cos(a), 0, 0, math.sin(a)], atol=1e-15)
    assert "/cam/pose (geometry_msgs/msg/PoseStamped), header stamps" == tr.provenance["topic"]


def test_several_topics_need_topic_and_an_unknown_one_is_refused(tmp_path, capsys):
    p = _bag(tmp_path / "two.mcap")
    with pytest.raises(TrajectoryError, match=r"more than one topic with orientations \(/cam/pose .*, /imu/q "
                                              r"\(geometry_msgs/msg/QuaternionStamped\)\); name one with --topic"):
        read_trajectory(p)
    tr = read_trajectory(p, clean=Cleaning(topic="/imu/q"))
    a = math.radians(-20.0) / 2
    np.testing.assert_allclose(tr.quats[4], [math.cos(a), 0, 0, math.sin(a)], atol=1e-15)
    with pytest.raises(TrajectoryError, match=r"--topic '/tf': not a topic with orientations in this bag"):
        read_trajectory(p, clean=Cleaning(topic="/tf"))
    assert main(["info", str(p), "--topic", "/cam/pose", "--json"]) == 0
    assert '"keyframes": 5' in capsys.readouterr().out
    with pytest.raises(InputError, match="format mcap is read, not written"):
        write_trajectory(tr, tmp_path / "out.mcap")
