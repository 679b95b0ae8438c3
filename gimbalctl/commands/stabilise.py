"""``gimbalctl stabilise``: hold an earth-frame orientation while the base moves.

The base attitude comes from ``--base FILE`` (a base-motion file: on ``sim://`` it moves the simulated
base and reaches the controller through the simulated IMU, ``sim://?base=FILE``; on other buses it is
played on the controller's clock), ``--base-udp HOST:PORT`` or ``--base-stdin`` (JSON lines
``{"t": s, "q": [w,x,y,z], "w": [wx,wy,wz]}``). The target (``--euler``/``--quat``, earth frame E:
NWU) defaults to level with the base's heading at the start. A one-move session of
:meth:`gimbalctl.api.Session.stabilise`; the summary's error is the payload's earth-frame error
(true on ``sim://``, estimated from the base attitude and the joints elsewhere).
"""
from __future__ import annotations

import argparse
import math
from typing import Any, Callable
from urllib.parse import quote

from .control import _check_outputs, _connect, _load, _one_move, _stderr, _summary
from .options import add_moving_options
from ..bus import parse_bus_url
from ..errors import InputError


def register(sub: Any) -> None:
    """The ``stabilise`` command."""
    p = sub.add_parser("stabilise", help="hold an earth-frame orientation on a moving base",
                       description="Stabilised pointing: hold an earth-frame orientation (default: level, with "
                                   "the base's heading at the start) while the base moves, until Ctrl-C or "
                                   "--duration. Each cycle the base attitude is predicted to the time the "
                                   "servos get there (its rate and the source's latency, plus the servo lag) "
                                   "and the joints realise R_BP = R_EB⁻¹·R_EP within their limits; beyond "
                                   "them the gimbal saturates gracefully (marked in the recording). A base "
                                   "attitude older than --base-timeout holds the last pose.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--base", metavar="FILE", help="base-motion file (any trajectory format): on sim:// it moves "
                     "the simulated base, whose IMU feeds the controller (IMU settings: --bus "
                     "'sim://?imu_latency=0.005&imu_rate=200&imu_noise=0.0005&gyro_noise=0.01')")
    src.add_argument("--base-udp", metavar="HOST:PORT", help="base attitude as JSON lines on UDP "
                     '{"t": s, "q": [w,x,y,z], "w": [wx,wy,wz]} (default host 127.0.0.1)')
    src.add_argument("--base-stdin", action="store_true", help="base attitude as JSON lines on standard input")
    p.add_argument("--allow-remote", action="store_true", help="allow --base-udp on an address other than loopback")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--euler", metavar="SEQ:A,B,C", help="earth-frame target as Euler angles, e.g. ZYX:30,-20,0 "
                   "(radians unless --degrees)")
    g.add_argument("--quat", metavar="W,X,Y,Z", help="earth-frame target quaternion, scalar first")
    p.add_argument("--degrees", action="store_true", help="--euler angles (and JSON base rates) are in degrees")
    p.add_argument("--duration", type=float, default=math.inf, metavar="S", help="stop after S seconds (default: "
                   "until Ctrl-C, or the end of a --base file on sim://)")
    p.add_argument("--base-timeout", type=float, default=None, metavar="S",
                   help="a base attitude older than this is stale: hold (default: the config's [stabilise] "
                        "timeout_ms, 100 ms)")
    p.add_argument("--base-latency", type=float, default=None, metavar="S",
                   help="the source's delay beyond its samples' time stamps (default: the config's, 0)")
    p.add_argument("--on-stale", choices=("hold", "neutral"), default=None,
                   help="on a stale base attitude hold the last joint pose (default) or go to the neutral pose")
    m = p.add_argument_group("per-axis modes (default: the config's [stabilise]; all axes locked)")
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
    p.add_argument("--no-feedforward", dest="feedforward", action="store_false",
                   help="no prediction and no servo-lag lead: joints from the newest base attitude as it is "
                        "(the naive follower, for comparison)")
    add_moving_options(p)
    p.set_defaults(func=cmd_stabilise)


def _with_base(url: str, path: str) -> str:
    """``sim://…`` with ``base=PATH`` added to its query (refused when it has one already)."""
    scheme, _, query = parse_bus_url(url)
    if "base" in query:
        raise InputError(f"--base {path}: the bus URL {url!r} names a base already (base={query['base']})")
    sep = "&" if "?" in url else "?"
    return f"{url}{sep}base={quote(path, safe='/')}"


def cmd_stabilise(args: argparse.Namespace) -> int:
    """Stabilise until ``--duration``, the end of a sim base file, or Ctrl-C."""
    from ..stabilise import StabiliseOptions, StabiliseStats
    from ..targets import parse_euler, parse_quat

    cfg, gimbal, url = _load(args)
    target = parse_quat(args.quat) if args.quat else parse_euler(args.euler, args.degrees) if args.euler else None
    if not args.duration > 0:
        raise InputError(f"--duration: expected a positive number of seconds, got {args.duration:g}")
    from ..stabilise_modes import Modes, parse_mode_option
    opts = StabiliseOptions.from_config(cfg.stabilise, timeout=args.base_timeout, latency=args.base_latency,
                                        on_stale=args.on_stale, feedforward=args.feedforward)
    modes = parse_mode_option(args.modes, Modes.from_config(cfg.stabilise), speed=args.follow_speed,
                              deadband_deg=args.deadband, expo=args.expo)
    if not args.feedforward and args.lead == "auto":
        args.lead = "off"
    inputs = {"--base": args.base}
    _check_outputs(args, cfg, inputs)
    scheme = parse_bus_url(url)[0]
    base: Any = None
    duration = args.duration
    start_reader: Callable[[Any], Callable[[], None]] | None = None
    if args.base is not None:
        from ..trajectory import read_trajectory
        traj = read_trajectory(args.base)        # bad file: exit 2 before anything opens
        if scheme == "sim":
            url = _with_base(url, args.base)
            if not math.isfinite(duration):
                duration = traj.duration
        else:
            from ..base_sources import FileBase
            base = FileBase(traj, source=args.base)
    else:
        from ..base_sources import LineBase, open_line_reader
        base = LineBase(degrees=args.degrees)
        start_reader = open_line_reader(base, udp=args.base_udp, allow_remote=args.allow_remote, say=_stderr)
    meta = {"command": "stabilise", "bus": url, "base": args.base or args.base_udp or "stdin",
            "modes": repr(modes)}
    stats = StabiliseStats()
    stop_reading: Callable[[], None] = lambda: None  # noqa: E731

    def move(g: Any) -> Any:
        nonlocal stop_reading
        if base is not None:
            base.bind(g.controller.clock)      # its samples on the controller's clock
        if start_reader is not None:
            stop_reading = start_reader(g)
        return g.stabilise(target, base=base, duration=duration, options=opts, modes=modes, stats=stats)

    try:
        mv = _one_move(args, cfg, url, meta, move, earth=True)
    finally:
        stop_reading()
    total = stats.locked + stats.saturated
    sat = f"; saturated {stats.saturated} of {total} cycles" if total else ""
    stale = f"; base attitude stale {stats.stale_episodes}× ({stats.stale} cycles held)" if stats.stale_episodes else ""
    truth = "true, from the simulator" if scheme == "sim" else "estimated from base attitude and joints"
    return _summary(mv, args, cfg, "stabilise", f"{sat}{stale}", err_label=f"earth-frame error ({truth})")

