"""``gimbalctl solve`` and ``gimbalctl check``: a trajectory file in joint space.

``solve TRAJ -o joints.csv`` samples the interpolated trajectory (C2 spline,
at rest at both ends) at the control rate, decomposes it into joint angles
(continuous, inside the limits; see :mod:`gimbalctl.kinematics`) and writes
``t`` plus one ``<joint>_deg`` column per joint. It exits 2 without writing
when the trajectory is unreachable or needs more joint velocity/acceleration
than configured, unless ``--retime`` is given: then the time law is slowed
down locally until every joint respects its limits, and the time added is
reported.

``check TRAJ`` prints reachability, joint ranges against their limits, the
peak joint velocity and acceleration against theirs, keyhole passages near
gimbal lock, and a verdict; it exits 0 only if the trajectory is playable as
it is (2 otherwise). ``--json`` prints the report as JSON.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from typing import Any

import numpy as np

from . import add_config_option
from ..config import GimbalConfig, load_config, resolve_config
from ..errors import InfeasibleError, InputError, UnreachableError
from ..kinematics import Gimbal, Report, check_path, find_jumps, retime



def register(subparsers: Any) -> None:
    s = subparsers.add_parser(
        "solve", help="decompose a trajectory into joint angles (CSV, degrees)",
        description="Sample the interpolated trajectory at the control rate and write the joint "
                    "angles: column t (s) and one <joint>_deg column per joint. Joint angles are "
                    "continuous, inside the limits, each sample nearest the one before, starting "
                    "nearest the servo centre (q = 0). Exits 2 on an unreachable or infeasible "
                    "trajectory unless --retime is given.")
    _common(s)
    s.add_argument("-o", "--output", required=True, metavar="CSV", help="output CSV ('-' = stdout)")
    s.add_argument("--retime", action="store_true",
                   help="slow the trajectory down where a joint would exceed its velocity or "
                        "acceleration limit, and report the time added")
    s.set_defaults(func=run_solve)

    c = subparsers.add_parser(
        "check", help="is a trajectory playable? reach, limits, joint speeds, keyholes",
        description="Check a trajectory against the gimbal: reachability, joint limits, peak joint "
                    "velocity and acceleration against their limits, keyhole passages near gimbal "
                    "lock, and a verdict. Exit 0 only if it is playable as it is, else 2.")
    _common(c)
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.set_defaults(func=run_check)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("trajectory", metavar="TRAJ", help="trajectory file (.csv, .tum/.txt, .json)")
    add_config_option(p)
    p.add_argument("--rate", type=float, metavar="HZ", default=None,
                   help="sample rate in Hz (default: the config's bus.rate_hz)")
    add_file_options(p)


def add_file_options(p: argparse.ArgumentParser) -> None:
    """--euler/--degrees/--winding: how to read a trajectory file and join its keyframes."""
    p.add_argument("--euler", metavar="SEQ", default=None,
                   help="Euler sequence of the file's angle columns, when it has no '# euler:' line")
    p.add_argument("--degrees", action="store_true", default=None,
                   help="the file's angle columns without a _deg/_rad suffix are in degrees")
    p.add_argument("--winding", choices=("short", "follow"), default="short",
                   help="turns over 180° between keyframes: the short way (default) or the way the "
                        "keyframes wind (e.g. Euler yaw 0, 270)")


#: feasibility is judged on samples at least this dense, whatever the output or control rate:
#: a coarse grid would hide the joint speed between its samples
MIN_CHECK_HZ = 200.0
#: at most this many samples per check (memory: about 1 kB each while solving and checking)
MAX_SAMPLES = 5_000_000


def check_rate(traj: Any, rate: float, scale: float = 1.0) -> float:
    """The sample rate (Hz of trajectory time) to check ``traj`` at, played at ``rate`` Hz × ``scale``.

    Refuses (InputError) a trajectory too long to check, naming the limit."""
    r = max(rate, MIN_CHECK_HZ) * scale
    n = traj.duration * r
    if n > MAX_SAMPLES:
        raise InputError(f"{traj.source or 'trajectory'}: {traj.duration:g} s at {r:g} Hz is "
                         f"{n:.3g} samples, more than the {MAX_SAMPLES:,} one check handles; "
                         "split the trajectory into shorter files")
    return r


def _load(args: argparse.Namespace) -> tuple[GimbalConfig, Gimbal, Any, float]:
    from ..trajectory import read_trajectory   # imported late: only these commands need it

    cfg = load_config(resolve_config(args.config))
    gimbal = Gimbal.from_config(cfg)
    rate = cfg.bus.rate_hz if args.rate is None else float(args.rate)
    if not (math.isfinite(rate) and 0 < rate <= 100_000):
        raise InputError(f"--rate: expected a rate in Hz within (0, 100000], got {args.rate!r}")
    traj = read_trajectory(args.trajectory, euler=args.euler, degrees=args.degrees)
    check_rate(traj, rate)
    return cfg, gimbal, traj, rate


def _solve(gimbal: Gimbal, traj: Any, rate: float, name: str, winding: str = "short"
           ) -> tuple[np.ndarray, np.ndarray | None, UnreachableError | None]:
    t, quats = traj.sample(rate, winding=winding)
    try:
        return t, gimbal.solve_path_quat(quats), None
    except UnreachableError as e:
        i = e.index
        at = float(t[i]) if i is not None else None
        msg = str(e)
        if i is not None:
            msg = msg.replace(f"sample {i}: ", f"t = {at:.4f} s (sample {i}): ", 1)
        return t, None, UnreachableError(f"{name}: {msg}", joint=e.joint, index=i, time=at)


def _write_csv(path: str, names: tuple[str, ...], t: np.ndarray, J: np.ndarray) -> None:
    deg = np.degrees(J)
    lines = ["t," + ",".join(f"{n}_deg" for n in names)]
    for ti, row in zip(t.tolist(), deg.tolist()):
        lines.append(f"{ti:.6f}," + ",".join(f"{x:.9f}" for x in row))
    from ..trajectory import write_output

    write_output(path, "\n".join(lines) + "\n")


def run_solve(args: argparse.Namespace) -> int:
    cfg, gimbal, traj, rate = _load(args)
    name = args.trajectory
    t, J, err = _solve(gimbal, traj, rate, name, args.winding)
    if err is not None:
        raise err   # with or without --retime: no time law reaches an unreachable orientation
    assert J is not None
    crate = check_rate(traj, rate)
    if crate > rate:     # judge feasibility on a dense grid; the output stays at --rate
        tc, Jc, err = _solve(gimbal, traj, crate, name, args.winding)
        if err is not None:
            raise err
        rep = check_path(gimbal, tc, Jc)
    else:
        rep = check_path(gimbal, t, J)
    info = sys.stderr if args.output == "-" else sys.stdout
    if rep.ok:
        _write_csv(args.output, gimbal.names, t, J)
        print(f"{name}: {len(t)} samples at {rate:g} Hz, {rep.duration:.3f} s, "
              f"playable as is → {args.output}", file=info)
        return 0
    if not args.retime:
        raise InfeasibleError(
            f"{name}: infeasible for {cfg.name}:\n" + _violations_text(rep)
            + "\n(use --retime to slow it down where needed, or gimbalctl check for the full report)",
            report=rep)
    spline = traj.spline(boundary="rest", winding=args.winding)
    t0 = float(t[0])
    r = retime(gimbal, lambda tau: spline.orientation(t0 + tau), rep.duration, rate)
    _write_csv(args.output, gimbal.names, t0 + r.times, r.joints)
    pct = 100.0 * r.time_added / r.original_duration
    print(f"{name}: retimed from {r.original_duration:.3f} s to {r.duration:.3f} s "
          f"(time added {r.time_added:.3f} s, +{pct:.1f} %), {len(r.times)} samples at {rate:g} Hz "
          f"→ {args.output}", file=info)
    return 0


def _violations_text(rep: Report) -> str:
    lines = [ln for ln in rep.summary().splitlines()
             if ln.startswith(("infeasible", "keyhole", "discontinuity"))]
    return "\n".join("  " + ln for ln in lines[:20]) + \
        (f"\n  … {len(lines) - 20} more" if len(lines) > 20 else "")


def run_check(args: argparse.Namespace) -> int:
    cfg, gimbal, traj, rate = _load(args)
    rate = check_rate(traj, rate)        # dense enough to see the joint speeds between samples
    t, J, err = _solve(gimbal, traj, rate, args.trajectory, args.winding)
    if err is not None:
        # report what can be known: the path up to the unreachable sample
        n = err.index or 0
        rep = check_path(gimbal, t[:n], _prefix(gimbal, traj, rate, n, args.winding)) if n >= 1 else \
            check_path(gimbal, t[:0], np.zeros((0, 3)))
        rep = Report(float(t[-1] - t[0]), len(t), rep.peaks, rep.violations, rep.keyholes,
                     unreachable=str(err), unreachable_time=err.time, unreachable_joint=err.joint,
                     jumps=rep.jumps)
    else:
        assert J is not None
        rep = _with_jumps(gimbal, traj, t, J, check_path(gimbal, t, J), args.winding)
    if args.json:
        d = rep.to_dict()
        d = {"trajectory": args.trajectory, "config": cfg.name, "rate_hz": rate, **d}
        print(json.dumps(_finite(d), indent=2, allow_nan=False))
    else:
        print(f"{args.trajectory}: {len(t)} samples at {rate:g} Hz, {rep.duration:.3f} s, "
              f"config {cfg.name} ({gimbal.sequence})")
        print(rep.summary())
    return 0 if rep.ok else 2


def _with_jumps(gimbal: Gimbal, traj: Any, t: np.ndarray, J: np.ndarray, rep: Report,
                winding: str = "short") -> Report:
    """Add the discontinuities found on the continuous spline (those hidden inside a keyhole
    between samples too)."""
    spline = traj.spline(boundary="rest", winding=winding)
    found = find_jumps(gimbal, spline.orientation, t, J)
    extra = []
    for j in found:
        if not any(abs(j.t_from - k.t_from) <= 2 * (t[1] - t[0]) and j.joint == k.joint
                   for k in rep.jumps):
            extra.append(j)
    if not extra:
        return rep
    jumps = tuple(sorted(rep.jumps + tuple(extra), key=lambda j: j.t_from))
    return dataclasses.replace(rep, jumps=jumps)


def _prefix(gimbal: Gimbal, traj: Any, rate: float, n: int, winding: str = "short") -> np.ndarray:
    _, quats = traj.sample(rate, winding=winding)
    return gimbal.solve_path_quat(quats[:n])


def _finite(x: Any) -> Any:
    """JSON has no infinity: non-finite numbers become null."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x
