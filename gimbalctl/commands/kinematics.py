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
it is, 3 if it is not (2: bad input). It judges what ``play`` would write with its
defaults (the goals at the control rate, lead, end sample and settle included:
:func:`gimbalctl.sources.check_playback`), so the two cannot disagree. ``--json`` prints the
report as JSON (:data:`CHECK_JSON_HELP`: one schema for every mode).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from .options import (NOT_PLAYABLE, add_config_option, add_file_options, check_outputs, file_reading, lead_option,
                      say_reading)
from ..config import GimbalConfig
from ..errors import InfeasibleError, InputError, UnreachableError
from ..kinematics import Gimbal, Report, check_path, load_gimbal, retime
from ..sources import check_playback, check_rate, sample_and_solve
from ..trajectory.model import file_start, file_start_text


#: the schema of ``check --json`` (also its --help)
CHECK_JSON_HELP = (
    "print the report as one JSON object. Every mode: trajectory, config, rate_hz, file_start_s and the "
    "report of the goals judged (verdict, ok, duration_s, samples, unreachable, joints, violations, "
    "problems, jumps, keyholes; seconds and degrees, null for what is not finite). With --follow, "
    "--retime or --as-far-as-possible also: mode (the options given, e.g. [\"follow\"]), notes (the lines "
    "the text prints before the report) and one object per option: follow {rms_deviation_deg, "
    "max_deviation_deg, max_deviation_at_s, catch_up_s}; retime {retimed, original_duration_s, duration_s, "
    "time_added_s, time_added_pct} (playback time; retimed false and nothing added when it plays as is); "
    "as_far_as_possible {whole, plays_to_s, file_duration_s, stops_before_s, reason, braking_s} (the "
    "file's times; stops_before_s, reason and braking_s null when the whole plays). An option whose "
    "planning was refused with a report (not playable) has no object.")


def register(sub: Any) -> None:
    """``solve`` and ``check``."""
    s = sub.add_parser(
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
    s.set_defaults(func=cmd_solve)

    c = sub.add_parser(
        "check", help="is a trajectory playable? reach, limits, joint speeds, keyholes",
        description="Check a trajectory against the gimbal: reachability, joint limits, peak joint "
                    "velocity and acceleration against their limits, keyhole passages near gimbal "
                    "lock, and a verdict. Exit 0 if it is playable as it is, 3 if not, 2 on bad input.")
    _common(c)
    c.add_argument("--json", action="store_true", help=CHECK_JSON_HELP)
    # play's options that change what it writes: `check X --opts` judges what `play X --opts` plays
    c.add_argument("--start-at", type=float, default=0.0, metavar="T",
                   help="judge the playback from T s into the trajectory, run-up included (as play --start-at)")
    c.add_argument("--rate-scale", type=float, default=1.0, metavar="X", help="as play --rate-scale")
    c.add_argument("--lead", default="auto", metavar="auto|off|SECONDS", help="as play --lead")
    c.add_argument("--servo-model", metavar="FILE", default=None,
                   help="servo response model (as play --servo-model): the lead it sets is judged")
    c.add_argument("--follow", action="store_true", help="judge what play --follow plays (the followed motion)")
    c.add_argument("--retime", action="store_true", help="judge what play --retime plays (the retimed goals)")
    c.add_argument("--as-far-as-possible", action="store_true",
                   help="judge what play --as-far-as-possible plays (the part up to where it stops)")
    c.set_defaults(func=cmd_check)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("trajectory", metavar="TRAJ",
                   help="trajectory file (.csv, .tum/.txt, .json, .mcap bag), or a recording (CSV or MCAP of "
                        "play --record): its target orientation, as play replays it")
    add_config_option(p)
    p.add_argument("--control-rate", "--rate", dest="rate", type=float, metavar="HZ", default=None,
                   help="sample (control) rate in Hz (default: the config's bus.rate_hz)")
    add_file_options(p)


def _load(args: argparse.Namespace) -> tuple[GimbalConfig, Gimbal, Any, float]:
    from ..replay import is_recording, recording_trajectory
    from ..trajectory import read_trajectory   # imported late: only these commands need it

    cfg, gimbal = load_gimbal(args.config)
    rate = cfg.bus.rate_hz if args.rate is None else float(args.rate)
    if not (math.isfinite(rate) and 0 < rate <= 100_000):
        raise InputError(f"--control-rate (--rate): expected a rate in Hz within (0, 100000], got {args.rate!r}")
    reading = file_reading(args)
    if args.trajectory != "-" and is_recording(args.trajectory):    # judged as play replays it (its target)
        from ..trajectory.recorded import prepared

        traj = recording_trajectory(args.trajectory, gimbal, config_name=cfg.name)
        if reading.get("prepare") is not None:
            traj = prepared(traj, reading["prepare"])
    else:
        traj = read_trajectory(args.trajectory, **reading)
    say_reading(traj, args.trajectory)
    check_rate(traj, rate)
    return cfg, gimbal, traj, rate


def _write_csv(path: str, names: tuple[str, ...], t: np.ndarray, J: np.ndarray) -> None:
    deg = np.degrees(J)
    lines = ["t," + ",".join(f"{n}_deg" for n in names)]
    for ti, row in zip(t.tolist(), deg.tolist()):
        lines.append(f"{ti:.6f}," + ",".join(f"{x:.9f}" for x in row))
    from ..trajectory import write_output

    write_output(path, "\n".join(lines) + "\n")


def cmd_solve(args: argparse.Namespace) -> int:
    """Write the joint angles of a trajectory (retimed with ``--retime`` when infeasible): judged by the
    rules ``check`` and ``play`` judge by (:func:`gimbalctl.sources.check_playback`)."""
    from ..controller import ControllerOptions, playback_for
    from ..sources import retimed_source

    cfg, gimbal, traj, rate = _load(args)
    check_outputs({"--output": args.output}, {"the trajectory": args.trajectory, "the config": cfg.source})
    name = args.trajectory
    # unreachable raises, with or without --retime: no time law reaches an unreachable orientation
    t, J = sample_and_solve(gimbal, traj, rate, name, args.winding)
    pb = playback_for(cfg, ControllerOptions(rate_hz=rate))
    rep = check_playback(gimbal, traj, pb, name, args.winding)   # what `check` judges: play's goals
    info = sys.stderr if args.output == "-" else sys.stdout
    start = f"; times from the file's first sample, at {file_start_text(traj)} s" if file_start(traj) else ""
    if rep.ok:
        _write_csv(args.output, gimbal.names, t, J)
        print(f"{name}: {len(t)} samples at {rate:g} Hz, {rep.duration:.3f} s, "
              f"playable as is (judged as check and play judge it) → {args.output}{start}", file=info)
        return 0
    if not args.retime:
        raise InfeasibleError(
            f"{name}: infeasible for {cfg.name}{start}:\n" + _violations_text(rep)
            + "\n(use --retime to slow it down where needed, or gimbalctl check for the full report)",
            report=rep)
    spline = traj.spline(boundary="rest", winding=args.winding)
    _, r = retimed_source(gimbal, spline, traj.start, traj.duration, rate, playback=pb)
    _write_csv(args.output, gimbal.names, traj.start + r.times, r.joints)
    pct = 100.0 * r.time_added / r.original_duration
    print(f"{name}: retimed from {r.original_duration:.3f} s to {r.duration:.3f} s "
          f"(time added {r.time_added:.3f} s, +{pct:.1f} %), {len(r.times)} samples at {rate:g} Hz "
          f"→ {args.output}{start}", file=info)
    return 0


def _violations_text(rep: Report) -> str:
    lines = [ln for ln in rep.summary().splitlines()
             if ln.startswith(("infeasible", "keyhole", "discontinuity"))]
    return "\n".join("  " + ln for ln in lines[:20]) + \
        (f"\n  … {len(lines) - 20} more" if len(lines) > 20 else "")


def cmd_check(args: argparse.Namespace) -> int:
    """Print the check report of a trajectory; exit 0 only if it is playable as it is."""
    from ..controller import ControllerOptions, playback_for

    from ..plan import read_play
    from ..servo_model import servo_model_of

    cfg, gimbal, traj, rate = _load(args)
    lead = lead_option(args)
    opts = ControllerOptions(rate_hz=rate, lead=lead, rate_scale=args.rate_scale,
                             servo_model=servo_model_of(args.servo_model, cfg))
    pb = playback_for(cfg, opts, args.start_at)
    read_play(traj, rate_scale=args.rate_scale, start_at=args.start_at)     # the options in range
    if args.follow or args.retime or args.as_far_as_possible:
        return check_play(gimbal, traj, pb, args, args.trajectory, cfg.name, rate, read=False)
    try:
        # what `play` writes with these options at this control rate
        rep = check_playback(gimbal, traj, pb, args.trajectory, args.winding)
    except UnreachableError as err:
        rate = check_rate(traj, rate)
        t, quats = traj.sample(rate, winding=args.winding)
        # report what can be known: the path up to the unreachable sample
        n = int(np.searchsorted(t - t[0], err.time)) if err.time is not None else (err.index or 0)
        J = np.zeros((0, 3))
        while n >= 1:
            try:
                J = gimbal.solve_path_quat(quats[:n])
                break
            except UnreachableError as e:       # the grid sample before the one the check hit
                n = e.index or 0
        rep = check_path(gimbal, t[:n], J[:n])
        # no reachable sample: no joint ranges to report (not the all-zero ranges of an empty path)
        rep = Report(float(t[-1] - t[0]), len(t), rep.peaks if n >= 1 else (), rep.violations, rep.keyholes,
                     unreachable=str(err), unreachable_time=err.time, unreachable_joint=err.joint,
                     jumps=rep.jumps)
    if args.json:
        _print_json(_head(args.trajectory, cfg.name, rate, traj), rep)
    else:
        print(f"{args.trajectory}: {rep.samples} samples at {rate:g} Hz, {rep.duration:.3f} s, "
              f"config {cfg.name} ({gimbal.sequence})"
              + (f"; times from the file's first sample, at {file_start_text(traj)} s" if file_start(traj) else ""))
        print(rep.summary())
        if not rep.ok and not rep.jumps and rep.unreachable is None:
            from ..plan import ease_hint

            hint = ease_hint(rep, traj)
            if hint:
                print(f"hint: {hint}")
    return 0 if rep.ok else NOT_PLAYABLE


def _head(name: str, config_name: str, rate: float, traj: Any) -> dict[str, Any]:
    """The keys every ``check --json`` starts with."""
    return {"trajectory": name, "config": config_name, "rate_hz": rate, "file_start_s": file_start(traj)}


def _print_json(head: dict[str, Any], rep: Report, extra: dict[str, Any] | None = None) -> None:
    """One ``check --json`` object: ``head``, the report, then ``extra`` (:data:`CHECK_JSON_HELP`)."""
    print(json.dumps(_finite({**head, **rep.to_dict(), **(extra or {})}), indent=2, allow_nan=False))


def _finite(x: Any) -> Any:
    """JSON has no infinity: non-finite numbers become null; the rest keep 12 significant digits
    (the precision the quantities have: 240.0, not 239.99999999999997, for a limit of 240 °/s)."""
    if isinstance(x, float):
        return float(f"{x:.12g}") if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def check_play(gimbal: Gimbal, source: Any, pb: Any, args: argparse.Namespace, name: str, config_name: str,
               rate: float, read: bool = True) -> int:
    """``play --check-only``: plan the playback exactly as ``play`` does (:func:`gimbalctl.plan.plan_play`:
    reading, ``--follow``, ``--as-far-as-possible``, ``--retime``) and print the report of the goals it
    would write; 0 if it plays, 3 if not."""
    import dataclasses

    from ..plan import plan_play
    from ..sources import RetimedSource, judge_playback

    from ..plan import read_play

    if read:      # else ``source`` is the trajectory, read (and said) already
        traj = read_play(source, rate_scale=pb.scale, start_at=pb.start_at, **file_reading(args))
        say_reading(traj, name)
    else:
        traj = source
    as_json = bool(getattr(args, "json", False))       # check --json (play --check-only has none)
    modes = [m for m, on in (("follow", args.follow), ("retime", args.retime),
                             ("as_far_as_possible", args.as_far_as_possible)) if on]
    try:
        plan = plan_play(gimbal, traj, pb, winding=args.winding, retime=args.retime,
                         config_name=config_name, name=name, partial=args.as_far_as_possible,
                         follow=args.follow)
    except InfeasibleError as e:
        if e.report is None:
            raise
        if as_json:
            _print_json(_head(name, config_name, rate, traj), e.report, {"mode": modes, "notes": []})
            return NOT_PLAYABLE
        print(f"{name}: {e.report.samples} samples at {rate:g} Hz, {e.report.duration:.3f} s, "
              f"config {config_name} ({gimbal.sequence})")
        print(e.report.summary())
        return NOT_PLAYABLE
    rep = plan.report
    if isinstance(plan.source, RetimedSource):     # judge what is played: the retimed goals
        rep = judge_playback(gimbal, plan.source, dataclasses.replace(pb, scale=1.0, start_at=plan.start_at),
                             name, jumps=True)
    if as_json:
        _print_json(_head(name, config_name, rate, traj), rep,
                    {"mode": modes, "notes": plan.note.splitlines() if plan.note else [],
                     **{k: plan.facts[k] for k in modes if k in plan.facts}})
        return 0 if rep.ok else NOT_PLAYABLE
    if plan.note:
        print(plan.note)
    print(f"{name}: {rep.samples} samples at {rate:g} Hz, {rep.duration:.3f} s, "
          f"config {config_name} ({gimbal.sequence})")
    print(rep.summary())
    return 0 if rep.ok else NOT_PLAYABLE
