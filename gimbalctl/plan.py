"""What a session plans and returns: plain data (:class:`State`, :class:`Move`, :class:`Cycle`,
:class:`Plan`, :class:`Interrupted`) and the planning that needs no bus (checks, playback plans,
targets). Conventions: :mod:`gimbalctl.api`."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from . import so3
from .controller import RunResult, Source
from .playback import Playback
from .errors import InfeasibleError, InputError
from .kinematics import Gimbal, Report
from .sources import SplineSource, check_playback, retimed_source

__all__ = ["State", "ServoHealth", "Move", "Cycle", "Plan", "Interrupted", "STOP_ACTIONS", "check", "read_play", "plan_play",
           "playable_part", "ease_hint", "moving_end_hint",
           "check_move"]

Quat = tuple[float, float, float, float]
Joints = tuple[float, float, float]
STOP_ACTIONS = ("torque_off", "hold", "park")
MIN_MOVE_S, MAX_MOVE_S = 0.01, 3600.0   # s: a point move's duration (shorter is one jump; the time law divides by it)


# --------------------------------------------------------------------------- plain data

@dataclass(frozen=True)
class State:
    """One read of the gimbal. Angles in rad (``*_deg`` properties in degrees), velocities rad/s,
    ``errors`` the Hardware Error Status bits per servo (0 = healthy), ``time`` the bus clock (s)."""

    time: float
    joints: Joints
    velocities: Joints
    errors: tuple[int, int, int]
    quat: Quat
    euler: Joints
    sequence: str

    @property
    def joints_deg(self) -> Joints:
        return tuple(math.degrees(x) for x in self.joints)  # type: ignore[return-value]

    @property
    def euler_deg(self) -> Joints:
        return tuple(math.degrees(x) for x in self.euler)  # type: ignore[return-value]


@dataclass(frozen=True)
class ServoHealth:
    """One servo's health, read from its registers: temperature °C, input voltage V, torque on/off,
    Hardware Error Status bits (0 = healthy) and their names."""

    joint: str
    id: int
    model: str
    temperature_c: int
    voltage_v: float
    torque: bool
    hardware_error: int
    errors: tuple[str, ...]


@dataclass(frozen=True)
class Move:
    """What one move did. ``stopped_by``: end | interrupt | terminated | fault | error; ``reached`` the
    measured state after it; errors in degrees (over the trajectory part), times in seconds."""

    what: str
    stopped_by: str
    duration: float
    cycles: int
    overruns: int
    missed_reads: int
    rms_error_deg: float
    max_error_deg: float
    fault: str | None
    note: str
    reached: State | None
    result: RunResult = field(repr=False)
    error: BaseException | None = field(default=None, repr=False, compare=False)   # the fault that ended it

    @property
    def ok(self) -> bool:
        return self.stopped_by == "end"


@dataclass(frozen=True)
class Cycle:
    """One control cycle, as handed to ``on_cycle``: times in s, angles in rad, ``err`` in rad."""

    t: float
    traj_t: float | None
    target: Quat
    commanded: Joints
    measured: Joints
    velocities: Joints
    err: float
    cycle_s: float
    overrun: bool
    fault: str


@dataclass(frozen=True)
class Plan:
    """A checked playback, ready to run: the source, where to start (source time), its speed, the check
    report and a note (e.g. how much retiming added). Made by :func:`plan_play`, needs no bus."""

    what: str
    source: Source
    start_at: float
    rate_scale: float
    report: Report
    note: str = ""
    trajectory: Any = field(default=None, repr=False, compare=False)   # what was read (its notes, provenance)
    source_end: float | None = None   # s: the file's time of the last pose a --follow run plays (else None)
    #: what planning did, as numbers (the note's figures): keys "follow", "retime", "as_far_as_possible"
    #: when asked for (see :func:`plan_play`); seconds and degrees
    facts: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def source_time(self, t: float) -> float:
        """The file's time (s from its first sample) of the pose the source plays at its time ``t``:
        through retiming (the source's) and easing (the trajectory's ``clock``). A follow run
        (``source_end`` set) stays within the file, 0 to ``source_end``: while the follower settles
        after the file's end it plays the file's last pose."""
        f = getattr(self.source, "source_time", None)
        tau = f(t) if f is not None else t
        out = _file_time(self.trajectory, tau)
        return out if self.source_end is None else min(max(out, 0.0), self.source_end)


def _file_time(traj: Any, t: float) -> float:
    """The file's time (s from its first sample) of ``traj``'s time ``t``: through its eased ``clock``
    (new → old times) when it has one."""
    clock = getattr(traj, "clock", None)
    return float(np.interp(t, clock[0], clock[1])) if clock is not None else float(t)


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (``signal == "interrupt"``) or SIGTERM (``"terminated"``) during a move, after braking.
    ``move`` holds what the move did up to there."""

    def __init__(self, move: Move):
        super().__init__(move.stopped_by)
        self.move = move
        self.signal = move.stopped_by


# --------------------------------------------------------------------------- planning (no bus)

def _trajectory(trajectory: Any, euler: str | None, degrees: bool | None, clean: Any = None,
                prepare: Any = None) -> Any:
    from .trajectory import Trajectory, read_trajectory
    from .trajectory.recorded import prepared

    if isinstance(trajectory, Trajectory):
        return trajectory if prepare is None else prepared(trajectory, prepare)
    if isinstance(trajectory, (str, os.PathLike)):
        return read_trajectory(trajectory, euler=euler, degrees=degrees, clean=clean, prepare=prepare)
    raise InputError(f"trajectory: expected a path or a Trajectory, got {type(trajectory).__name__}")


def check(gimbal: Gimbal, trajectory: Any, playback: Playback, *, winding: str = "short",
          euler: str | None = None, degrees: bool | None = None) -> Report:
    """The feasibility report of playing ``trajectory`` (a path or a :class:`Trajectory`) on ``gimbal``
    as ``playback`` says (:func:`gimbalctl.controller.playback_for`: rate, lead, speed, start, settle):
    the report of exactly the goals the controller will write."""
    traj = _trajectory(trajectory, euler, degrees)
    return check_playback(gimbal, traj, playback, traj.source, winding)


def read_play(trajectory: Any, *, rate_scale: float = 1.0, start_at: float = 0.0, euler: str | None = None,
              degrees: bool | None = None, clean: Any = None, prepare: Any = None) -> Any:
    """The checks of a playback's options and the trajectory they apply to: ``rate_scale`` in range, the
    trajectory read (a path or a :class:`Trajectory`; ``clean``/``prepare``: the recorded-motion options of
    :func:`gimbalctl.trajectory.read_trajectory`), ``start_at`` inside it. Returns the trajectory."""
    if not (math.isfinite(rate_scale) and 0.01 <= rate_scale <= 100):
        raise InputError(f"--rate-scale: expected 0.01 to 100, got {rate_scale}")
    traj = _trajectory(trajectory, euler, degrees, clean, prepare)
    if not (0.0 <= start_at <= traj.duration):
        raise InputError(f"--start-at: expected 0 to {traj.duration:.3f} s (the trajectory's duration), "
                         f"got {start_at}")
    return traj


def plan_play(gimbal: Gimbal, trajectory: Any, playback: Playback, *, winding: str = "short",
              retime: bool = False, euler: str | None = None, degrees: bool | None = None,
              config_name: str = "the gimbal", name: str | None = None, clean: Any = None,
              prepare: Any = None, partial: bool = False, follow: bool = False) -> Plan:
    """Read and check a trajectory for ``playback`` (its rate, lead, speed ``scale``, ``start_at``,
    settle: :func:`gimbalctl.controller.playback_for`) and make it playable: refuses
    (``InfeasibleError``, with the report) an infeasible one unless ``retime``, which slows it down
    where a goal — lead included — would exceed a limit. ``partial``: play up to the first unreachable
    or infeasible sample (with ``retime``: the first one retiming cannot fix) and stop there at rest,
    saying where and why (:func:`playable_part`). ``follow``: keep the source's clock and follow it as
    closely as the limits allow (:func:`gimbalctl.follow.follow`: the alternative to ``retime``), the
    deviation in the note. Touches no bus. ``name`` names the trajectory in
    messages (default: its source).

    The plan's ``facts`` hold the note's figures, one dict per option asked for: ``follow``
    (``rms_deviation_deg``, ``max_deviation_deg``, ``max_deviation_at_s``, ``catch_up_s``), ``retime``
    (``retimed``, ``original_duration_s``, ``duration_s``, ``time_added_s``, ``time_added_pct``: playback
    time) and ``as_far_as_possible`` (``whole``, ``plays_to_s``, ``file_duration_s``, ``stops_before_s``,
    ``reason``, ``braking_s``: the file's times; the last three None when the whole plays)."""
    scale, start_at = playback.scale, playback.start_at
    traj = read_play(trajectory, rate_scale=scale, start_at=start_at, euler=euler, degrees=degrees,
                     clean=clean, prepare=prepare)
    name = name or str(traj.source or "trajectory")
    cut = ""
    source_end = None
    facts: dict[str, Any] = {}
    if follow:
        if retime:
            raise InputError("--follow and --retime: choose one (follow keeps the clock, retime the path)")
        from .follow import follow as _follow

        from .errors import UnreachableError
        from .trajectory.recorded import stopped

        before = ""
        followed = traj
        try:
            f = _follow(gimbal, traj, playback, name, winding)
        except UnreachableError as e:
            # as far as possible: follow the file up to the first unreachable sample, braked to rest there
            if not partial or e.time is None:
                raise
            cut = e.time - 2.0 * playback.step - 0.05
            if cut <= start_at + playback.step:
                raise InfeasibleError(f"{name}: nothing after {start_at:g} s plays on this gimbal: "
                                      f"at {e.time:.3f} s unreachable: {e}") from e
            followed = stopped(traj, cut)
            f = _follow(gimbal, followed, playback, name, winding)
            before = (f"{name}: follows the file up to {cut:.3f} s of {traj.duration:.3f} s, stopping at rest "
                      f"before {e.time:.3f} s: unreachable: {e}\n")
            facts["as_far_as_possible"] = {"whole": False, "plays_to_s": cut, "file_duration_s": traj.duration,
                                           "stops_before_s": e.time, "reason": f"unreachable: {e}",
                                           "braking_s": getattr(followed, "stop_ramp", 0.0)}
        source_end = _file_time(followed, followed.duration)      # the file's time of the followed part's end
        traj = f.trajectory
        d = math.degrees
        cut = (f"{name}: followed on the source's clock within the joint limits (jerk-limited): deviation "
               f"RMS {d(f.rms_deviation):.3f} deg, max {d(f.max_deviation):.3f} deg at {f.max_time:.3f} s"
               + (f"; +{f.catch_up:.3f} s to reach the end at rest" if f.catch_up > 0 else ""))
        traj.provenance["timing"] = cut
        cut = before + cut
        facts["follow"] = {"rms_deviation_deg": d(f.rms_deviation), "max_deviation_deg": d(f.max_deviation),
                           "max_deviation_at_s": f.max_time, "catch_up_s": f.catch_up}
    if partial:
        note0 = cut
        traj, rep, cut, part = _playable_part(gimbal, traj, playback, name, winding, retime)
        cut = "\n".join(x for x in (note0, cut) if x)
        if part["whole"] and source_end is not None:      # the followed motion's end is the file's
            part["plays_to_s"] = part["file_duration_s"] = source_end
        if not part["whole"] or "as_far_as_possible" not in facts:    # a follow's cut, else this one
            facts["as_far_as_possible"] = part
    else:
        rep = check_playback(gimbal, traj, playback, name, winding)
    spline = traj.spline(boundary="rest", winding=winding)
    if rep.ok:
        if retime:
            facts["retime"] = {"retimed": False, "original_duration_s": traj.duration / scale,
                               "duration_s": traj.duration / scale, "time_added_s": 0.0, "time_added_pct": 0.0}
        return Plan(f"play {name}", SplineSource(spline, traj.start, traj.duration), start_at, scale, rep,
                    cut, trajectory=traj, source_end=source_end, facts=facts)
    if retime:
        # retimed in playback time (trajectory time / rate-scale); the source then runs at scale 1
        src, r = retimed_source(gimbal, spline, traj.start, traj.duration, playback.rate, scale=scale,
                                playback=playback)
        note = f"{name}: retimed from {r.original_duration:.3f} s to {r.duration:.3f} s (+{r.time_added:.3f} s)"
        note = f"{cut}\n{note}" if cut else note
        facts["retime"] = {"retimed": True, "original_duration_s": r.original_duration, "duration_s": r.duration,
                           "time_added_s": r.time_added, "time_added_pct": 100.0 * r.time_added / r.original_duration}
        return Plan(f"play {name}", src, float(np.interp(start_at / scale, r.tau, r.times)), 1.0, rep, note,
                    trajectory=traj, facts=facts)
    eh = ease_hint(rep, traj, scale)
    hint = ("(a joint limit forces a jump: no time law fixes that; change the path or the limits)"
            if rep.jumps else f"({eh}; or --retime to slow it down where needed)" if eh
            else "(use --retime to slow it down where needed)")
    raise InfeasibleError(f"{name}: not playable on {config_name} as it is:\n{rep.summary()}\n{hint}", report=rep)


def _first_problem(rep: Report, scale: float, retime: bool) -> tuple[float, str] | None:
    """The trajectory time (s from its start) of the first thing in ``rep`` that stops a playback (with
    ``retime``: what retiming cannot fix, a jump), and what it is; None if nothing does."""
    d = math.degrees
    found: list[tuple[float, str]] = []
    for j in rep.jumps:
        found.append((j.t_from * scale, f"{j.joint} would jump {d(j.step):.1f} deg (a joint limit forces "
                                        "another solution branch)"))
    if not retime:
        unit = {"velocity": "deg/s", "acceleration": "deg/s²", "position": "deg"}
        for v in rep.violations:
            found.append((max(v.t_start, 0.0) * scale, f"{v.joint} {v.kind} {d(v.peak):.1f} {unit[v.kind]} "
                                                      f"> limit {d(v.limit):.1f}"))
    return min(found) if found else None


_MARGINS = (0.0, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0)


def moving_end_hint(traj: Any, at: float, scale: float = 1.0) -> str:
    """A hint naming ``--ease`` when a problem at ``at`` s (from the first sample) lies at a moving
    start or end of ``traj`` (where an ease, not a slower clock, is what helps) that is not eased
    already (``traj.eased``: the ramps of :func:`~gimbalctl.trajectory.recorded.prepared`, e.g. the
    automatic ease of ``--smooth``, or a braked stop); else ''."""
    from .trajectory.recorded import MOVING, end_speed as _end_speed

    t = np.asarray(traj.times, dtype=float) - traj.start
    if len(t) < 3:
        return ""
    near = 0.25 * scale + 0.05
    eased = getattr(traj, "eased", (0.0, 0.0))
    for at_end, edge in ((False, 0.0), (True, float(t[-1]))):
        if eased[int(at_end)] > 0:
            continue                # at rest there by its eased clock: no --ease to suggest
        if abs(at - edge) <= near and _end_speed(t, traj.quats, at_end) > MOVING:
            cut = getattr(traj, "provenance", {}).get("end_at_s") if at_end else None
            return (f"the recording {'ends' if at_end else 'starts'} moving: --ease S gives it a clock that "
                    f"{'ends' if at_end else 'starts'} at rest (e.g. --ease 0.3)"
                    + (f"; the cut at {cut} s is not eased" if cut else ""))
    return ""


def ease_hint(rep: Report, traj: Any, scale: float = 1.0) -> str:
    """The ``--ease`` hint (:func:`moving_end_hint`) when a violation of ``rep`` (playback times, at
    ``scale``) lies at a moving start or end of ``traj``; else ''."""
    for v in rep.violations:
        for t in (v.t_start, v.t_end):
            h = moving_end_hint(traj, max(t, 0.0) * scale, scale)
            if h:
                return h
    return ""


def playable_part(gimbal: Gimbal, traj: Any, playback: Playback, name: str, winding: str = "short",
                  retime: bool = False) -> tuple[Any, Report, str]:
    """The longest leading part of ``traj`` that plays (with ``retime``: once retimed), ending at rest
    before the first unreachable sample, jump or (without ``retime``) limit violation: the file up to
    the latest cut that plays, braked to rest there (:func:`gimbalctl.trajectory.recorded.stopped`: the
    path kept, the clock slowed to rest), its report and a note saying where it stops and why (empty
    when the whole plays). Refuses (``InfeasibleError``) when nothing after ``start_at`` plays."""
    part, rep, note, _ = _playable_part(gimbal, traj, playback, name, winding, retime)
    return part, rep, note


def _playable_part(gimbal: Gimbal, traj: Any, playback: Playback, name: str, winding: str = "short",
                   retime: bool = False) -> tuple[Any, Report, str, dict[str, Any]]:
    """:func:`playable_part` and its note's figures (the ``as_far_as_possible`` facts of :func:`plan_play`)."""
    from .errors import UnreachableError
    from .trajectory.recorded import stopped

    start, scale, step = playback.start_at, playback.scale, playback.step

    def judge(part: Any) -> tuple[tuple[float, str] | None, Report | None]:
        try:
            rep = check_playback(gimbal, part, playback, name, winding)
        except UnreachableError as e:
            return (e.time if e.time is not None else part.duration, f"unreachable: {e}"), None
        runup = rep.extra.get("runup_problem")
        if runup:
            return (start, str(runup)), rep
        return _first_problem(rep, scale, retime), rep

    problem, rep = judge(traj)
    if problem is None and rep is not None and (rep.ok or retime):
        end = _file_time(traj, traj.duration)
        return traj, rep, "", {"whole": True, "plays_to_s": end, "file_duration_s": end, "stops_before_s": None,
                               "reason": None, "braking_s": None}
    at, why = problem if problem is not None else (traj.duration, "not playable")
    while True:
        restart = False
        best = None
        for m in _MARGINS:
            cut = at - m - 2.0 * step
            if cut <= start + step:
                break
            part = stopped(traj, cut)
            p2, r2 = judge(part)
            if p2 is None and r2 is not None and (r2.ok or retime):
                best = (part, r2, cut)
                break
            ramp = getattr(part, "stop_ramp", 0.0)
            if p2 is not None and p2[0] < min(at, cut - 0.5 * ramp) - 2.0 * step:
                at, why = p2                # a problem of the file itself, before this cut
                restart = True
                break
        if best is not None:
            part, r2, cut = best
            ramp = getattr(part, "stop_ramp", 0.0)
            def src(x: float) -> float:               # an eased file: say the file's own times
                return _file_time(traj, x)
            note = (f"{name}: plays the file up to {src(cut):.3f} s of {src(traj.duration):.3f} s, stopping at "
                    f"rest before {src(at):.3f} s: {why}"
                    + (f" (braking over the last {ramp:.2f} s)" if ramp else ""))
            return part, r2, note, {"whole": False, "plays_to_s": src(cut), "file_duration_s": src(traj.duration),
                                    "stops_before_s": src(at), "reason": why, "braking_s": float(ramp)}
        if not restart:
            break
    hint = moving_end_hint(traj, at, scale)
    if not hint and not retime:
        hint = "--retime slows down what exceeds a velocity or acceleration limit"
    raise InfeasibleError(f"{name}: nothing after {start:g} s plays on this gimbal: at {at:.3f} s {why}"
                          + (f" ({hint})" if hint else ""))


def check_move(duration: float | None, max_speed_deg: float | None) -> None:
    """The time law of a point move: ``duration`` 0.01 to 3600 s, or else a peak speed in (0, 1000] deg/s."""
    if duration is not None and not (math.isfinite(duration) and MIN_MOVE_S <= duration <= MAX_MOVE_S):
        raise InputError(f"--duration: expected {MIN_MOVE_S:g} to {MAX_MOVE_S:g} s, got {duration:g}")
    if duration is None and not (max_speed_deg is not None and 0 < max_speed_deg <= 1000):
        raise InputError(f"--max-speed: expected more than 0 and at most 1000 deg/s, got {max_speed_deg}")


def _target(quat: Sequence[float] | None, euler: Sequence[float] | None, seq: str | None, degrees: bool,
            look_at: Sequence[float] | None, current: Quat) -> Quat:
    from .targets import look_at as _look_at

    given = [k for k, v in (("quat", quat), ("euler", euler), ("look_at", look_at)) if v is not None]
    if len(given) != 1:
        raise InputError("point: give exactly one of quat=, euler= (with seq=), look_at= or joints=")
    if quat is not None:
        q = so3.quat_normalize(np.asarray(quat, dtype=float))
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    if euler is not None:
        if seq is None:
            raise InputError("point: euler= needs seq=, e.g. seq=\"ZYX\"")
        a = [math.radians(x) for x in euler] if degrees else [float(x) for x in euler]
        return so3.scalar.euler_to_quat((a[0], a[1], a[2]), so3.check_seq(seq))
    assert look_at is not None
    return _look_at(tuple(float(x) for x in look_at), current)
