"""The options every earth-frame command shares (``stabilise``; ``play``/``point``/``track --frame earth``):
where the base attitude comes from, how it is used, the per-axis modes — and their setup.

``--base FILE`` on ``sim://`` moves the simulated base (``sim://?base=FILE``) whose IMU feeds the
controller; on other buses the file is played on the controller's clock. ``--base-udp``/``--base-stdin``
read JSON lines (:class:`gimbalctl.base_sources.LineBase`).
"""
from __future__ import annotations

import argparse
import math
import re
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable
from urllib.parse import quote

from ..bus import parse_bus_url
from ..errors import InputError

__all__ = ["add_base_options", "add_stabilise_options", "EarthSetup", "earth_setup", "with_base"]


def add_base_options(p: argparse.ArgumentParser, required: bool = True) -> None:
    """``--base FILE | --base-udp HOST:PORT | --base-stdin`` (+ ``--allow-remote``)."""
    src = p.add_mutually_exclusive_group(required=required)
    src.add_argument("--base", metavar="FILE", help="base-motion file (any trajectory format): on sim:// it moves "
                     "the simulated base, whose IMU feeds the controller (IMU settings: --bus "
                     "'sim://?imu_latency=0.005&imu_rate=200&imu_noise=0.0005&gyro_noise=0.01')")
    src.add_argument("--base-udp", metavar="HOST:PORT", help="base attitude as JSON lines on UDP "
                     '{"t": s, "q": [w,x,y,z], "w": [wx,wy,wz]} (default host 127.0.0.1)')
    src.add_argument("--base-stdin", action="store_true", help="base attitude as JSON lines on standard input")
    if not any("--allow-remote" in a.option_strings for a in p._actions):
        p.add_argument("--allow-remote", action="store_true", help="allow UDP on an address other than loopback")


def add_stabilise_options(p: argparse.ArgumentParser) -> None:
    """How the base attitude is used, and the per-axis modes."""
    p.add_argument("--base-timeout", type=float, default=None, metavar="S",
                   help="a base attitude older than this is stale: hold (default: the config's [stabilise] "
                        "timeout_ms, 100 ms)")
    p.add_argument("--base-latency", type=float, default=None, metavar="S",
                   help="the source's delay beyond its samples' time stamps (default: the config's, 0)")
    p.add_argument("--on-stale", choices=("hold", "neutral"), default=None,
                   help="on a stale base attitude hold the last joint pose (default) or go to the neutral pose")
    p.add_argument("--integral", type=float, default=None, metavar="K",
                   help="gain (1/s) on the measured joint error, against the servos' droop under load "
                        "(default: the config's, 3; 0: off)")
    p.add_argument("--no-feedforward", dest="feedforward", action="store_false",
                   help="no prediction, no servo-lag lead, no integral: joints from the newest base attitude "
                        "as it is (the naive follower, for comparison)")
    m = p if isinstance(p, argparse._ArgumentGroup) else \
        p.add_argument_group("per-axis modes (default: the config's [stabilise]; all axes locked)")
    m.add_argument("--modes", metavar="AXIS=MODE,…", default="",
                   help="yaw=lock|follow|vehicle, pitch=lock|follow, roll=lock|follow (earth-frame heading, "
                        "tilt, roll): lock holds the earth-frame angle, follow follows the base's (the "
                        "target's angle becomes an offset), vehicle: the heading in the vehicle frame")
    m.add_argument("--follow-speed", type=float, default=None, metavar="K",
                   help="follow speed, 1/s (a first-order follow with time constant 1/K; default 2)")
    m.add_argument("--deadband", type=float, default=None, metavar="DEG",
                   help="follow dead band, degrees: the base may move this far before the camera follows")
    m.add_argument("--expo", type=float, default=None, metavar="X",
                   help="follow expo 0..1: gentler for small errors, full speed for large ones")


def with_base(url: str, path: str) -> str:
    """``sim://…`` with ``base=PATH`` added to its query (refused when it has one already)."""
    _, _, query = parse_bus_url(url)
    if "base" in query:
        raise InputError(f"--base {path}: the bus URL {url!r} names a base already (base={query['base']})")
    sep = "&" if "?" in url else "?"
    return f"{url}{sep}base={quote(path, safe='/')}"


@dataclass
class EarthSetup:
    """What an earth-frame command runs with: the bus URL (with a simulated base), the base source
    (None: the bus's own IMU), the base file's duration (s; inf for a live source), the options and
    modes, and ``start(session) → stop()`` for a line reader (or None)."""

    url: str
    base: Any
    duration: float
    options: Any
    modes: Any
    start: Callable[[Any], Callable[[], None]] | None
    truth: str
    stats: Any = None

    def begin(self, session: Any) -> Callable[[], None]:
        """Bind the source to the session's clock and start its reader; returns ``stop()``."""
        if self.base is not None:
            self.base.bind(session.controller.clock)
        return self.start(session) if self.start is not None else (lambda: None)


def earth_setup(args: argparse.Namespace, cfg: Any, url: str, say: Callable[[str], None]) -> EarthSetup:
    """Read and check the base options before anything moves (a bad base file: TrajectoryError naming
    its line; a non-loopback UDP address: refused); open the line reader's input."""
    from ..stabilise import StabiliseOptions
    from ..stabilise_modes import Modes, parse_mode_option

    integral = args.integral if args.integral is not None or args.feedforward else 0.0   # naive: none
    opts = StabiliseOptions.from_config(cfg.stabilise, timeout=args.base_timeout, latency=args.base_latency,
                                        on_stale=args.on_stale, feedforward=args.feedforward, integral=integral)
    modes = parse_mode_option(args.modes, Modes.from_config(cfg.stabilise), speed=args.follow_speed,
                              deadband_deg=args.deadband, expo=args.expo)
    if not args.feedforward and args.lead == "auto":
        args.lead = "off"
    scheme = parse_bus_url(url)[0]
    base: Any = None
    duration = math.inf
    start = None
    if args.base is not None:
        traj = read_base_file(args.base)
        duration = traj.duration
        if scheme == "sim":
            url = with_base(url, args.base)
        else:
            from ..base_sources import FileBase
            base = FileBase(traj, source=args.base)
    else:
        from ..base_sources import LineBase, open_line_reader
        base = LineBase(degrees=getattr(args, "degrees", False))
        start = open_line_reader(base, udp=args.base_udp, allow_remote=args.allow_remote, say=say,
                                 option="--base-udp")
    from ..stabilise import StabiliseStats
    truth = ("true, from the simulator" if scheme == "sim" and base is None
             else "estimated from base attitude and joints")
    return EarthSetup(url, base, duration, opts, modes, start, truth, StabiliseStats())


#: the reading options a trajectory file's refusal may name (commands reading TRAJ have them)
_READING_OPTIONS = re.compile(r"--(time-unit|duplicates|max-gap|gaps|norm-tol|topic|in-euler|in-units|euler|"
                              r"degrees|pose-frame|pose-world)\b( [^ );,]+)?")


def read_base_file(path: str) -> Any:
    """The base-motion file ``path`` as a Trajectory. A refusal that names a reading option (e.g.
    ``--duplicates drop``: the earth-frame commands have none for the base file) says instead what
    works: ``gimbalctl convert`` with that option, and the cleaned file as ``--base``."""
    from ..errors import TrajectoryError
    from ..trajectory import read_trajectory

    try:
        return read_trajectory(path)
    except TrajectoryError as e:
        m = _READING_OPTIONS.search(e.message)
        if m is None:
            raise
        fix = m.group(0).strip()
        clean = str(Path(path).with_name(Path(path).stem + "-clean.csv"))
        msg = re.sub(r" ?\([^()]*" + re.escape(fix) + r"[^()]*\)", "", e.message).replace(fix, "").rstrip(" ;,(")
        raise TrajectoryError(f"{msg} (the base file takes no reading options: clean it first with "
                              f"`gimbalctl convert {shlex.quote(path)} {shlex.quote(clean)} {fix}`, then "
                              f"--base {shlex.quote(clean)})", file=e.file, line=e.line) from None


def error_coverage(stats: Any) -> str:
    """`` (after acquisition at 0.57 s; before it, turning onto the target: max 91.7°)``: what the
    earth-frame error figures of a run's summary cover."""
    if stats.acquired_at is None:
        return ""
    before = (f"; before it, turning onto the target ({stats.approach_cycles} cycles): max "
              f"{stats.approach_max_deg:.2f}°" if stats.approach_cycles else "")
    return f" (after acquisition at {stats.acquired_at:.2f} s{before})"


def never_on_target(stats: Any) -> str:
    """``; never on target (…)`` for a run whose base attitude came but whose error never counted."""
    if stats.acquired_at is not None or not stats.approach_cycles:
        return ""
    return (f"; never on target: the earth-frame error stayed up to {stats.approach_max_deg:.2f}° "
            f"(last {stats.last_error_deg:.2f}°) over {stats.approach_cycles} cycles, saturated")


def summary_then(stats: Any) -> str:
    """``; saturated N of M cycles (velocity limit n, …); base attitude stale …`` for a run's summary."""
    total = stats.locked + stats.saturated
    by = ", ".join(f"{k} {stats.saturated_by[k]}" for k in ("position", "velocity", "acceleration")
                   if stats.saturated_by.get(k))
    from ..stabilise import SAT_TOLERANCE
    sat = (f"; saturated {stats.saturated} of {total} cycles (a limit held a joint more than "
           f"{math.degrees(SAT_TOLERANCE):g}° off its goal: {by})" if stats.saturated
           else f"; never saturated ({total} cycles)" if total else "")
    stale = (f"; base attitude stale {stats.stale_episodes}× ({stats.stale} cycles held)"
             if stats.stale_episodes else "")
    ended = (f"; base attitude input ended at {stats.source_ended:.2f} s" if stats.source_ended is not None
             else "")
    return sat + stale + ended
