"""``gimbalctl convert`` and ``gimbalctl info``: trajectory files.

``convert IN OUT`` rewrites a trajectory in another format or representation
(e.g. quaternions to Euler angles in degrees for a spreadsheet). ``info FILE``
prints the duration, the number of keyframes and the peak angular speed and
acceleration of the interpolated (C2 spline) trajectory. Formats: csv, tum,
json (see :mod:`gimbalctl.trajectory`). Bad input exits 2 with one line
``gimbalctl: error: FILE:LINE: …``.

A gimbalctl recording (``play --record``, CSV or MCAP, told apart from a trajectory file or a ROS 2 bag
by its content, as ``play`` tells them: :func:`gimbalctl.replay.is_recording`) is summarised as one:
cycles, duration, the trajectory and config it ran, the trajectory and file time it covers, the tracking
error, overruns, faults and its columns (:data:`RECORDING_JSON_KEYS` with ``--json``), the same for
both containers. ``convert`` refuses a recording (it is not a trajectory; ``play`` replays it).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from .options import add_file_options, check_outputs, file_reading, say_reading
from ..errors import InputError
from ..trajectory import FORMATS, read_trajectory, write_trajectory

#: the keys of ``info --json`` for a recording (times in s, angles in degrees; null where it has none)
RECORDING_JSON_KEYS = ("file", "format", "container", "samples", "start_s", "end_s", "duration_s", "rate_hz",
                       "config", "joints", "trajectory", "bus", "timing", "replay_of", "traj_t_range_s",
                       "src_t_range_s", "tracking_error_rms_deg", "tracking_error_max_deg", "overruns",
                       "faults", "first_fault", "first_fault_t_s", "columns", "meta")

_SEQ_HELP = "Euler sequence in scipy's letters: upper case intrinsic (ZYX), lower case extrinsic (zyx)"


def register(sub: Any) -> None:
    """``convert`` and ``info``."""
    c = sub.add_parser(
        "convert", help="convert a trajectory file between formats (csv, tum, json) and representations",
        description="Convert a trajectory between csv, tum and json, and between quaternions, Euler "
                    "angles and rotation vectors. Euler output is continuous from row to row "
                    "(no ±180° wraps; at gimbal lock the previous first angle is kept).")
    c.add_argument("input", metavar="IN", help="trajectory file (.csv, .tum/.txt, .json; '-' = stdin)")
    c.add_argument("output", metavar="OUT", help="output file; the suffix picks the format ('-' = stdout, csv)")
    c.add_argument("--to", choices=FORMATS, default=None, help="output format (default: from OUT's suffix)")
    c.add_argument("--from", dest="from_fmt", choices=FORMATS, default=None,
                   help="input format (default: from IN's suffix, else its content)")
    c.add_argument("--out-euler", "--euler", dest="out_euler", metavar="SEQ", default=None,
                   help=f"write Euler angles in this sequence instead of quaternions; {_SEQ_HELP}")
    c.add_argument("--out-units", dest="out_units", choices=("deg", "rad"), default="rad",
                   help="unit of the Euler angles written (default rad)")
    c.add_argument("--degrees", dest="out_units", action="store_const", const="deg",
                   help="the older spelling of --out-units deg")
    c.add_argument("--out-rotvec", "--rotvec", dest="out_rotvec", action="store_true",
                   help="write rotation vectors rx,ry,rz instead of quaternions")
    c.add_argument("--winding", choices=("short", "follow"), default="short",
                   help="Euler output: steps over 180° the short way (default) or as the quaternion "
                        "signs wind")
    add_file_options(c, winding=False, aliases=False)
    c.set_defaults(func=cmd_convert)

    i = sub.add_parser(
        "info", help="duration, keyframes and peak angular speed/acceleration of a trajectory",
        description="Summarise a trajectory file: duration, number of keyframes, and the peak angular "
                    "speed and acceleration of the interpolated C2 spline (rest boundary by default). "
                    "A gimbalctl recording (play --record, CSV or MCAP) is summarised as a recording: "
                    "cycles, duration, the trajectory and config it ran, the trajectory and file time it "
                    "covers (traj_t_s, src_t_s), tracking error, overruns, faults and columns; with --json "
                    "the keys " + ", ".join(RECORDING_JSON_KEYS) + " (format \"recording\").")
    i.add_argument("file", metavar="FILE",
                   help="trajectory file (.csv, .tum/.txt, .json, .mcap bag; '-' = stdin) or a recording")
    add_file_options(i, winding=False)     # --in-euler also prints the keyframes' angle ranges in it
    i.add_argument("--units", dest="in_units", choices=("deg", "rad"), help=argparse.SUPPRESS)  # older spelling
    i.add_argument("--from", dest="from_fmt", choices=FORMATS, default=None, help="input format")
    i.add_argument("--boundary", choices=("rest", "natural"), default="rest",
                   help="spline end conditions (default rest: zero ω and α at both ends)")
    i.add_argument("--winding", choices=("short", "follow"), default="short",
                   help="turns over 180°: the short way (default) or the way the keyframes wind")
    i.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    i.set_defaults(func=cmd_info)


def cmd_convert(args: argparse.Namespace) -> int:
    """Read IN, write OUT; a one-line summary on stderr."""
    check_outputs({"OUT": args.output}, {"the input file": args.input})
    _not_a_recording(args.input)
    if args.out_euler and args.out_rotvec:
        raise InputError("--out-euler and --out-rotvec: give one output representation")
    traj = read_trajectory(args.input, fmt=args.from_fmt, **file_reading(args))
    say_reading(traj, args.input)
    write_trajectory(traj, args.output, fmt=args.to, euler=args.out_euler, degrees=args.out_units == "deg",
                     rotvec=args.out_rotvec, winding=args.winding)
    what = (f"Euler {args.out_euler} {args.out_units}" if args.out_euler else
            "rotation vectors" if args.out_rotvec else "quaternions")
    if args.output != "-":
        print(f"gimbalctl convert: {len(traj)} keyframes, {traj.duration:g} s: {args.input} "
              f"({traj.fmt}) -> {args.output} ({what})", file=sys.stderr)
    return 0


def _is_recording(path: str) -> bool:
    """Whether ``path`` (not stdin) holds a gimbalctl recording: the rule ``play`` uses."""
    from ..replay import is_recording

    return path != "-" and is_recording(path)


def _not_a_recording(path: str) -> None:
    if _is_recording(path):
        raise InputError(f"{path}: a gimbalctl recording (of play --record), not a trajectory file: "
                         "gimbalctl info summarises it, play replays it")


def _range(x: np.ndarray) -> list[float] | None:
    x = x[np.isfinite(x)]
    return [float(x.min()), float(x.max())] if len(x) else None


def recording_info(path: str) -> dict[str, Any]:
    """The summary of a gimbalctl recording (CSV or MCAP): :data:`RECORDING_JSON_KEYS`; s, deg."""
    from ..telemetry import read_recording

    rec = read_recording(path)
    with open(path, "rb") as f:
        container = "mcap" if f.read(8) == b"\x89MCAP0\r\n" else "csv"
    n = len(rec)
    t = rec.columns.get("t_s", np.zeros(0))
    nan = np.full(n, np.nan)
    tt, src = rec.columns.get("traj_t_s", nan), rec.columns.get("src_t_s", nan)
    err = rec.columns.get("err_deg", nan)
    part = np.isfinite(tt)                        # the trajectory part (as play's summary), else every cycle
    e = err[part] if part.any() else err
    e = e[np.isfinite(e)]
    dts = np.diff(t)
    rate = rec.meta.get("rate_hz")
    meta = rec.meta
    joints = meta.get("joints")
    return {
        "file": path, "format": "recording", "container": container, "samples": n,
        "start_s": float(t[0]) if n else None, "end_s": float(t[-1]) if n else None,
        "duration_s": float(t[-1] - t[0]) if n else 0.0,
        "rate_hz": float(rate) if rate else (float(1.0 / np.median(dts)) if len(dts) and np.median(dts) > 0
                                             else None),
        "config": meta.get("config"), "joints": joints.split(",") if joints else rec.joint_names,
        "trajectory": meta.get("trajectory"), "bus": meta.get("bus"), "timing": meta.get("timing"),
        "replay_of": meta.get("replay"),
        "traj_t_range_s": _range(tt), "src_t_range_s": _range(src),
        "tracking_error_rms_deg": float(np.sqrt(np.mean(e ** 2))) if len(e) else None,
        "tracking_error_max_deg": float(e.max()) if len(e) else None,
        "overruns": int(np.nansum(rec.columns["overrun"])) if "overrun" in rec.columns else None,
        "faults": len(rec.faults), "first_fault": rec.faults[0] if rec.faults else None,
        "first_fault_t_s": rec.fault_times[0] if rec.fault_times else None,
        "columns": list(rec.columns), "meta": dict(meta),
    }


def _print_recording(d: dict[str, Any]) -> None:
    def rng(r: list[float] | None) -> str:
        return "none" if r is None else f"{r[0]:.6g} to {r[1]:.6g} s"

    rate = f" at {d['rate_hz']:.6g} Hz" if d["rate_hz"] else ""
    print(f"{d['file']}: gimbalctl recording ({d['container'].upper()}), {d['samples']} "
          f"cycle{'' if d['samples'] == 1 else 's'}{rate}")
    if d["samples"]:
        print(f"  duration        {d['duration_s']:.6g} s  (t_s {d['start_s']:.6g} to {d['end_s']:.6g} s)")
    print(f"  ran             {d['trajectory'] or 'no trajectory named'}"
          + (f" (a replay: {d['replay_of']})" if d["replay_of"] else "")
          + f", config {d['config'] or '?'} (joints {', '.join(d['joints']) or '?'}), bus {d['bus'] or '?'}")
    if d["timing"]:
        print(f"  timing          {d['timing']}")
    print(f"  trajectory time {rng(d['traj_t_range_s'])} (traj_t_s, as played); file time "
          f"{rng(d['src_t_range_s'])} (src_t_s)")
    if d["tracking_error_rms_deg"] is not None:
        print(f"  tracking error  RMS {d['tracking_error_rms_deg']:.4g} deg, max {d['tracking_error_max_deg']:.4g} deg"
              + (" (trajectory part)" if d["traj_t_range_s"] else ""))
    if d["overruns"] is not None:
        print(f"  overruns        {d['overruns']}")
    print(f"  faults          {d['faults']}" + (f", first at t = {d['first_fault_t_s']:.6g} s: {d['first_fault']}"
                                                 if d["faults"] and d["first_fault_t_s"] is not None
                                                 else f", first: {d['first_fault']}" if d["faults"] else ""))
    print(f"  columns         {len(d['columns'])}: {', '.join(d['columns'])}")
    print(f"  replay          gimbalctl play {d['file']} (--replay target|measured); plot: gimbalctl plot")


def cmd_info(args: argparse.Namespace) -> int:
    """Print the summary of FILE (a trajectory, or a recording: :func:`recording_info`)."""
    from ..trajectory.model import file_start, file_start_text

    if args.from_fmt is None and _is_recording(args.file):
        from .kinematics import _finite

        d = recording_info(args.file)
        if args.json:
            print(json.dumps(_finite(d), allow_nan=False))
        else:
            _print_recording(d)
        return 0

    traj = read_trajectory(args.file, fmt=args.from_fmt, **file_reading(args))
    say_reading(traj, args.file)
    pk = traj.peaks(boundary=args.boundary, winding=args.winding)
    dt = [float(b - a) for a, b in zip(traj.times[:-1], traj.times[1:])]
    info: dict[str, Any] = {
        "file": args.file,
        "format": traj.fmt,
        "keyframes": len(traj),
        "start_s": file_start(traj),
        "end_s": file_start(traj) + traj.end - traj.start,
        "duration_s": traj.duration,
        "boundary": args.boundary,
        "winding": args.winding,
        "peak_angular_speed_deg_s": math.degrees(pk.speed),
        "peak_angular_speed_time_s": pk.speed_time - traj.start,      # from the first sample, as every report
        "peak_angular_acceleration_deg_s2": math.degrees(pk.acceleration),
        "peak_angular_acceleration_time_s": pk.acceleration_time - traj.start,
        "min_keyframe_gap_s": min(dt) if dt else None,
    }
    if args.in_euler:
        ang = np.round(traj.euler(args.in_euler, degrees=True, winding=args.winding), 9) + 0.0
        info["euler"] = args.in_euler
        info["euler_range_deg"] = [[float(ang[:, n].min()), float(ang[:, n].max())] for n in range(3)]
    if args.json:
        print(json.dumps(info))
        return 0
    kind = traj.provenance.get("dialect", traj.fmt) if getattr(traj, "provenance", None) else traj.fmt
    print(f"{args.file}: {kind}, {len(traj)} keyframe{'' if len(traj) == 1 else 's'}")
    print(f"  duration        {traj.duration:.6g} s" + (f"  (the file's times start at {file_start_text(traj)} s; "
                                                         "times here count from its first sample)"
                                                         if file_start(traj) != 0 else ""))
    if dt:
        print(f"  keyframe gaps   {min(dt):.6g} s to {max(dt):.6g} s")
    print(f"  peak speed      {math.degrees(pk.speed):.4g} deg/s  ({pk.speed:.4g} rad/s) at t = {pk.speed_time - traj.start:.4g} s")
    print(f"  peak accel      {math.degrees(pk.acceleration):.4g} deg/s^2  ({pk.acceleration:.4g} rad/s^2) "
          f"at t = {pk.acceleration_time - traj.start:.4g} s")
    print(f"  spline          C2, boundary {args.boundary}, winding {args.winding}")
    if args.in_euler:
        names = args.in_euler
        rng = info["euler_range_deg"]
        parts = ", ".join(f"{names[n]} {lo:.4g}..{hi:.4g}" for n, (lo, hi) in enumerate(rng))
        print(f"  keyframe Euler  {parts} deg ({args.in_euler}, continuous)")
    return 0
