"""Replaying motion that was recorded or solved: ``gimbalctl play run.csv|run.mcap`` and ``play --joints``.

A gimbalctl recording (CSV or MCAP, recognised by its content as :func:`gimbalctl.telemetry.read_recording`
recognises it, whatever its name) becomes a :class:`~gimbalctl.trajectory.Trajectory` that then goes
through the same checks as any play (feasibility, ``--retime``, limits):

* ``replay="target"`` (the default): the recorded commanded orientation (``target_q*``) of every cycle of
  the trajectory part, at its trajectory time ``traj_t_s`` (the smooth start, settling and braking are
  left out: the replay makes its own); a recording without trajectory time (e.g. of a ``point``) uses
  every cycle at ``t_s`` from its first row;
* ``replay="measured"``: the orientation the gimbal really had, FK of ``meas_<joint>_deg`` through the
  given config, over the same cycles, one keyframe per :data:`MEASURED_KEYFRAME_S` (the position reads
  are quantised to servo ticks: a spline through every one would be a staircase of accelerations).

Either way the recording's joints must be the config's (same names, same order): a recording of another
gimbal is refused (:class:`InputError`). A recording of a ``--loop`` run replays its first pass.

A ``solve`` output (``t`` and one ``<joint>_deg`` column per joint of the config) becomes a trajectory
through the config's FK: :func:`joints_trajectory`.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, TrajectoryError
from .kinematics import Gimbal

__all__ = ["REPLAY_MODES", "is_recording", "recording_trajectory", "joints_trajectory"]

REPLAY_MODES = ("target", "measured")
#: the measured joints replay through keyframes this far apart (s): smooth over the servos' position ticks
MEASURED_KEYFRAME_S = 0.04
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def is_recording(path: str | Path) -> bool:
    """Whether ``path`` holds a gimbalctl recording: MCAP's magic, or a CSV whose first line that is not a
    comment or blank is a header naming ``t_s`` and ``err_deg`` (what read_recording asks of a CSV)."""
    try:
        with open(path, "rb") as f:
            head = f.read(64 * 1024)
    except OSError:
        return False            # the trajectory reader says why
    if head.startswith(_MCAP_MAGIC):
        return _mcap_has_state(path)
    text = head.decode("utf-8", "replace")
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            cells = [c.strip() for c in next(csv.reader([s]))]
        except (csv.Error, StopIteration):
            return False
        return "t_s" in cells and "err_deg" in cells
    return False


def _mcap_has_state(path: str | Path) -> bool:
    """Whether an MCAP file holds gimbalctl's state channel (a recording), not only other topics (a
    ROS 2 bag, read as a trajectory); True when the file has no summary to tell (read_recording says)."""
    try:
        from mcap.reader import make_reader

        from .recording import mcap_is_recording
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:         # no mcap package, or a damaged file: read_recording says what is wrong
        return True
    if summary is None:
        return True
    return mcap_is_recording(summary)


def _check_joints(names: list[str], gimbal: Gimbal, config_name: str, what: str) -> None:
    want = list(gimbal.names)
    if names != want:
        raise InputError(f"{what}: its joints are {', '.join(names) or 'none'}, but config {config_name} has "
                         f"{', '.join(want)}: a recording replays only on the gimbal it was made with "
                         "(give that config with --config)")


def recording_trajectory(path: str | Path, gimbal: Gimbal, *, replay: str = "target",
                         config_name: str = "the gimbal") -> Any:
    """The trajectory a recording replays (see the module doc); its ``source`` is ``path``."""
    from .telemetry import read_recording
    from .trajectory import Trajectory

    if replay not in REPLAY_MODES:
        raise InputError(f"--replay: expected one of {', '.join(REPLAY_MODES)}, got {replay!r}")
    name = str(path)
    rec = read_recording(path)
    _check_joints(rec.joint_names, gimbal, config_name, f"recording {name}")
    if len(rec) == 0:
        raise TrajectoryError("cannot replay: the recording has no cycles", file=name)
    tt = rec.columns.get("traj_t_s")
    if tt is not None and np.isfinite(tt).any():
        rows = np.nonzero(np.isfinite(tt))[0]
        times = tt[rows]
    else:
        rows = np.arange(len(rec))
        times = rec["t_s"] - rec["t_s"][0]
    # the first pass only (a --loop run starts its trajectory time again), strictly increasing times
    back = np.nonzero(np.diff(times) < 0)[0]
    if len(back):
        rows, times = rows[:back[0] + 1], times[:back[0] + 1]
    keep = np.concatenate(([True], np.diff(times) > 0))
    rows, times = rows[keep], times[keep]
    if replay == "target":
        quats = np.column_stack([rec[f"target_q{c}"][rows] for c in "wxyz"])
    else:
        joints = np.radians(np.column_stack([rec[f"meas_{n}_deg"][rows] for n in gimbal.names]))
        if not np.isfinite(joints).all():
            raise TrajectoryError("cannot replay the measured joints: a cycle has no measurement", file=name)
        # the servos' position is read in ticks (0.088° on a Dynamixel): a spline through every 200 Hz
        # sample would turn that staircase into accelerations far over the limits, so the measured path
        # keeps one keyframe per MEASURED_KEYFRAME_S (and the last)
        pick = _thin(times, MEASURED_KEYFRAME_S)
        times, joints = times[pick], joints[pick]
        quats = np.array([gimbal.fk_quat_scalar(j) for j in joints.tolist()], dtype=float)
    return Trajectory(times, _continuous(quats), source=name, fmt="recording")


def _thin(times: np.ndarray, step: float) -> np.ndarray:
    """Indices of ``times`` at least ``step`` apart, from the first, and the last."""
    pick, nxt = [], -math.inf
    for i, t in enumerate(times.tolist()):
        if t >= nxt:
            pick.append(i)
            nxt = t + step
    if pick[-1] != len(times) - 1:
        if len(pick) > 1 and times[-1] - times[pick[-1]] < step / 2:
            pick[-1] = len(times) - 1
        else:
            pick.append(len(times) - 1)
    return np.array(pick, dtype=int)


def _continuous(quats: np.ndarray) -> np.ndarray:
    """Signs flipped so consecutive quaternions are in one hemisphere: with winding=follow the spline then
    never turns the long way between two samples taken a control cycle apart."""
    dots = np.einsum("ij,ij->i", quats[1:], quats[:-1])
    flips = np.concatenate(([1.0], np.cumprod(np.where(dots < 0, -1.0, 1.0))))
    return quats * flips[:, None]


def joints_trajectory(path: str | Path, gimbal: Gimbal, *, config_name: str = "the gimbal") -> Any:
    """The trajectory of a ``gimbalctl solve`` output (``t`` + ``<joint>_deg`` columns, degrees) through
    the config's FK; its joints must be the config's."""
    from .files import MAX_RECORDING_BYTES, decode_utf8, iter_lines, read_user_bytes
    from .trajectory import Trajectory

    name = str(path)

    def error(message: str, *, line: int | None = None) -> TrajectoryError:
        return TrajectoryError(message if line else f"cannot read joints: {message}", file=name, line=line)

    text = decode_utf8(read_user_bytes(name, what="joints file", limit=MAX_RECORDING_BYTES, error=error),
                       what="joints file", error=error)
    header: list[str] | None = None
    times: list[float] = []
    rows: list[list[float]] = []
    lines: list[int] = []
    for lineno, line in enumerate(iter_lines(text), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            cells = [c.strip() for c in next(csv.reader([line]))]
        except csv.Error as e:
            raise TrajectoryError(f"malformed CSV: {e}", file=name, line=lineno) from None
        if header is None:
            header = cells
            if not header or header[0] != "t" or not all(h.endswith("_deg") for h in header[1:]):
                raise TrajectoryError("not a joints file: expected a header t,<joint>_deg,... "
                                      "(what gimbalctl solve writes)", file=name, line=lineno)
            _check_joints([h[:-4] for h in header[1:]], gimbal, config_name, f"joints file {name}")
            continue
        if len(cells) != len(header):
            raise TrajectoryError(f"expected {len(header)} columns, got {len(cells)}", file=name, line=lineno)
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            raise TrajectoryError("non-numeric value", file=name, line=lineno) from None
        if not all(math.isfinite(v) for v in vals):
            raise TrajectoryError("non-finite value", file=name, line=lineno)
        times.append(vals[0])
        rows.append([math.radians(v) for v in vals[1:]])
        lines.append(lineno)
    if header is None or not rows:
        raise TrajectoryError("no joint samples", file=name, line=1)
    # the joint limits are judged by the play's check, on the interpolated path
    quats = np.array([gimbal.fk_quat_scalar(r) for r in rows], dtype=float)
    return Trajectory(times, _continuous(quats), source=name, lines=lines, fmt="joints")


def play_input(trajectory: str | None, gimbal: Gimbal, *, replay: str | None = None, joints: str | None = None,
               config_name: str = "the gimbal") -> tuple[Any, str]:
    """What ``play`` plays and its name: ``joints`` (a solve output) → its trajectory; a recording →
    :func:`recording_trajectory` (``replay``, default target); else the trajectory path as given."""
    if joints is not None:
        if trajectory is not None:
            raise InputError(f"play: give a trajectory ({trajectory}) or --joints {joints}, not both")
        if replay is not None:
            raise InputError("--replay: only for a recording (CSV or MCAP of --record), not with --joints")
        return joints_trajectory(joints, gimbal, config_name=config_name), joints
    if trajectory is None:
        raise InputError("play: give a trajectory file, a recording, or --joints FILE")
    if is_recording(trajectory):
        return recording_trajectory(trajectory, gimbal, replay=replay or "target", config_name=config_name), \
            trajectory
    if replay is not None:
        raise InputError(f"--replay: only for a recording (CSV or MCAP of --record); {trajectory} is not one")
    return trajectory, trajectory
