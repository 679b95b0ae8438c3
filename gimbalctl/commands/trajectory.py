"""``gimbalctl convert`` and ``gimbalctl info``: trajectory files.

``convert IN OUT`` rewrites a trajectory in another format or representation
(e.g. quaternions to Euler angles in degrees for a spreadsheet). ``info FILE``
prints the duration, the number of keyframes and the peak angular speed and
acceleration of the interpolated (C2 spline) trajectory. Formats: csv, tum,
json (see :mod:`gimbalctl.trajectory`). Bad input exits 2 with one line
``gimbalctl: error: FILE:LINE: …``.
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
                    "speed and acceleration of the interpolated C2 spline (rest boundary by default).")
    i.add_argument("file", metavar="FILE", help="trajectory file (.csv, .tum/.txt, .json; '-' = stdin)")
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


def cmd_info(args: argparse.Namespace) -> int:
    """Print the summary of FILE."""
    from ..trajectory.model import file_start, file_start_text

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
