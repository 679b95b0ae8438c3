"""ROS 2 bags in MCAP: the orientation of one topic of poses, read with ``mcap`` and ``mcap-ros2-support``.

Messages with an orientation, by type: ``geometry_msgs/msg/PoseStamped`` (``pose.orientation``),
``PoseWithCovarianceStamped`` and ``nav_msgs/msg/Odometry`` (``pose.pose.orientation``),
``QuaternionStamped`` (``quaternion``), ``TransformStamped`` (``transform.rotation``) and
``sensor_msgs/msg/Imu`` (``orientation``; refused when the IMU says it has none,
``orientation_covariance[0] == -1``). The topic is the only one of these types in the bag, or the one
``--topic`` names. The time of a sample is its ``header.stamp`` (exact nanoseconds), or the log time
when a topic's stamps are all zero. ROS quaternions are scalar last; the frames are ROS's (FLU bodies,
ENU or other worlds: ``--pose-world``/``--pose-frame``). Messages are numbered from 1 in each topic; a
refusal names the message as the file's "line".
"""
from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError, TrajectoryError
from ..files import excerpt
from . import reading
from .model import Trajectory
from .reading import _make

if TYPE_CHECKING:
    from .clean import Cleaning

__all__ = ["read_mcap", "ORIENTATION_FIELDS"]

#: message type → the attribute path of its orientation (a geometry_msgs/Quaternion)
ORIENTATION_FIELDS: dict[str, tuple[str, ...]] = {
    "geometry_msgs/msg/PoseStamped": ("pose", "orientation"),
    "geometry_msgs/msg/PoseWithCovarianceStamped": ("pose", "pose", "orientation"),
    "nav_msgs/msg/Odometry": ("pose", "pose", "orientation"),
    "geometry_msgs/msg/QuaternionStamped": ("quaternion",),
    "geometry_msgs/msg/TransformStamped": ("transform", "rotation"),
    "sensor_msgs/msg/Imu": ("orientation",),
}


def _libs() -> tuple[Any, Any]:
    try:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
    except ImportError:
        raise InputError("reading a ROS 2 bag (MCAP) needs mcap and mcap-ros2-support: "
                         ".venv/bin/pip install -e '.[view]'") from None
    return make_reader, DecoderFactory


def read_mcap(data: Any, name: str, *, euler: str | None = None, degrees: bool | None = None,
              clean: "Cleaning | None" = None) -> Trajectory:
    """The orientations of one pose topic of the MCAP bytes ``data`` (``name`` in messages)."""
    make_reader, DecoderFactory = _libs()
    if isinstance(data, str):
        raise TrajectoryError("an MCAP bag is binary: read it from its file", file=name)
    topic = clean.topic if clean is not None else None
    try:
        reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            raise TrajectoryError("MCAP without a summary section (was the bag closed?); re-index it "
                                  "with 'mcap recover'", file=name)
        from ..recording import mcap_is_recording
        if mcap_is_recording(summary):     # the rule play uses (gimbalctl.replay.is_recording)
            raise TrajectoryError("a gimbalctl recording (of play --record), not a ROS 2 bag of poses: "
                                  "gimbalctl info summarises it, play replays it, check judges that replay",
                                  file=name)
        kinds = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()
                 if c.schema_id in summary.schemas}
        usable = {t: k for t, k in kinds.items() if k in ORIENTATION_FIELDS}
        if topic is None:
            if len(usable) != 1:
                listed = ", ".join(f"{t} ({k})" for t, k in sorted(usable.items())) or "none"
                what = "more than one topic with orientations" if usable else "no topic with orientations"
                raise TrajectoryError(f"{what} ({listed}); name one with --topic" if usable else
                                      f"{what}: expected one of {', '.join(sorted(ORIENTATION_FIELDS))}; "
                                      f"the bag has {', '.join(f'{t} ({k})' for t, k in sorted(kinds.items())) or 'no topics'}",
                                      file=name)
            topic = next(iter(usable))
        elif topic not in usable:
            have = ", ".join(f"{t} ({k})" for t, k in sorted(kinds.items())) or "no topics"
            raise TrajectoryError(f"--topic {excerpt(topic)}: not a topic with orientations in this bag "
                                  f"(it has {have})", file=name)
        path = ORIENTATION_FIELDS[usable[topic]]
        is_imu = usable[topic] == "sensor_msgs/msg/Imu"
        stamps: list[int] = []
        logs: list[int] = []
        quats: list[list[float]] = []
        for k, (_, _, message, msg) in enumerate(reader.iter_decoded_messages(topics=[topic]), start=1):
            if len(quats) >= reading.MAX_KEYFRAMES:
                raise TrajectoryError(f"more than {reading.MAX_KEYFRAMES} messages on {topic}, the most a "
                                      "trajectory may have; cut the bag (mcap filter)", file=name, line=k)
            if is_imu and float(msg.orientation_covariance[0]) == -1.0:
                raise TrajectoryError(f"{topic}: the IMU says it has no orientation "
                                      "(orientation_covariance[0] = -1)", file=name, line=k)
            o = msg
            for a in path:
                o = getattr(o, a)
            quats.append([float(o.w), float(o.x), float(o.y), float(o.z)])
            h = getattr(msg, "header", None)
            stamps.append(int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec) if h is not None else 0)
            logs.append(int(message.log_time))
    except TrajectoryError:
        raise
    except Exception as e:            # a damaged bag: the library's own error, said once
        raise TrajectoryError(f"cannot read the MCAP bag: {type(e).__name__}: {e}", file=name) from None
    if not quats:
        raise TrajectoryError(f"{topic}: no messages", file=name)
    times = stamps if any(stamps) else logs
    out = _make(times, np.array(quats), name, list(range(1, len(quats) + 1)), "mcap", clean, unit="ns", said="ns")
    out.provenance["topic"] = f"{topic} ({usable[topic]}), {'header stamps' if any(stamps) else 'log times'}"
    return out

