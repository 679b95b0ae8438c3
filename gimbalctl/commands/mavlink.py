"""``gimbalctl mavlink``: the gimbal as a MAVLink Gimbal Protocol v2 gimbal device
(:mod:`gimbalctl.mavlink`), driven by ArduPilot (``MNT1_TYPE=6``), PX4 (``MNT_MODE_OUT=2``) or a
ground station.

It runs until Ctrl-C or SIGTERM (or ``--max-time``): the gimbal brakes and the stop action runs
(``--stop``, else the config's), as for every moving command. Exit codes: 0 stopped by
``--max-time``; 130/143 Ctrl-C/SIGTERM; 1 a fault stopped the gimbal (torque went off at once, the
device reported it over MAVLink until it was stopped), or the link could not be opened (a UDP port in
use, a TCP peer not there: nothing moved) or was lost; 2 bad input (nothing opened, nothing moved).
pymavlink is imported only when this command runs (``pip install 'gimbalctl[mavlink]'``).
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from .options import add_moving_options, bus_url, check_outputs, controller_options, view_options

__all__ = ["register", "cmd_mavlink"]

DEFAULT_CONNECT = "udpin:127.0.0.1:14560"


def register(sub: Any) -> None:
    p = sub.add_parser(
        "mavlink", help="be a MAVLink gimbal device (Gimbal Protocol v2) for ArduPilot, PX4, ground stations",
        description="Serve the gimbal as a MAVLink v2 gimbal device (component 154): HEARTBEAT, "
                    "GIMBAL_DEVICE_INFORMATION on request, GIMBAL_DEVICE_ATTITUDE_STATUS at --status-rate, "
                    "and GIMBAL_DEVICE_SET_ATTITUDE followed within the joint limits (clipped to what the "
                    "gimbal reaches; retract → park, neutral → home). On sim:// the simulated gimbal runs "
                    "in real time. Runs until Ctrl-C.")
    p.add_argument("--connect", metavar="URL", default=DEFAULT_CONNECT,
                   help=f"MAVLink connection: udpin:HOST:PORT (listen; answers the peers heard, one device "
                        f"per port), udpout:HOST:PORT (send to), tcp:HOST:PORT (connect to) or a serial "
                        f"device (default {DEFAULT_CONNECT}); a bare udp: is refused as ambiguous")
    p.add_argument("--baud", type=int, default=115200, help="serial baud rate (default 115200)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a --connect address other than loopback")
    p.add_argument("--sysid", type=int, default=None, metavar="N",
                   help="MAVLink system id (default: the autopilot's, once its heartbeat is heard; 1 before)")
    p.add_argument("--compid", type=int, default=154, metavar="N",
                   help="MAVLink component id (default 154, MAV_COMP_ID_GIMBAL; 171-175 for gimbals 2-6)")
    p.add_argument("--status-rate", type=float, default=20.0, metavar="HZ",
                   help="GIMBAL_DEVICE_ATTITUDE_STATUS rate (default 20 Hz; SET_MESSAGE_INTERVAL changes it)")
    p.add_argument("--command-timeout", type=float, default=2.0, metavar="S",
                   help="no GIMBAL_DEVICE_SET_ATTITUDE for S seconds → --on-timeout (default 2 s)")
    p.add_argument("--on-timeout", choices=("hold", "neutral"), default="hold",
                   help="after --command-timeout: hold the last attitude (rates stop), or go to neutral (home)")
    p.add_argument("--max-time", type=float, default=math.inf, metavar="S", help="stop after S seconds")
    add_moving_options(p)
    p.set_defaults(func=cmd_mavlink)


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def cmd_mavlink(args: argparse.Namespace) -> int:
    """Serve MAVLink until Ctrl-C, SIGTERM or ``--max-time``."""
    from .. import api
    from ..errors import InputError
    from ..kinematics import load_gimbal
    from .control import _summary

    cfg, gimbal = load_gimbal(args.config)
    url = bus_url(args, cfg)
    check_outputs({"--record": args.record, "--plot": args.plot}, {"the config": cfg.source})
    if args.plot and not args.record:
        raise InputError("--plot: with gimbalctl mavlink give --record too")
    options = controller_options(args)
    if not args.max_time > 0:
        raise InputError(f"--max-time: expected a positive number of seconds, got {args.max_time}")
    from ..mavlink.device import DeviceOptions, GimbalDevice
    from ..mavlink.link import Link

    dev_opt = DeviceOptions(status_hz=args.status_rate, command_timeout=args.command_timeout,
                            on_timeout=args.on_timeout, sysid=args.sysid)
    dev_opt.check()
    if not 1 <= args.compid <= 255:
        raise InputError(f"--compid: expected 1 to 255, got {args.compid}")
    view = view_options(args)
    link = Link(args.connect, baud=args.baud, sysid=args.sysid or 1, compid=args.compid,
                allow_remote=args.allow_remote)
    try:
        device = GimbalDevice(cfg, gimbal, link, dev_opt, say=_stderr)
        with api.connect(url, cfg, record=args.record, stop=args.stop, lead=options.lead, rate_hz=options.rate_hz,
                         view=view if view is not None else False, camera=args.view_camera,
                         on_cycle=device.on_cycle, meta={"command": "mavlink", "bus": url}, say=_stderr,
                         earth=True, realtime=options.realtime_priority, realtime_option="--realtime") as g:
            _stderr(f"mavlink: gimbal device {link.sysid}/{link.compid} on {link.spec} ({cfg.name}, bus {url}); "
                    "Ctrl-C to stop")
            try:
                device.run(g, max_time=args.max_time)
                move = device.move
            except KeyboardInterrupt as e:      # Interrupted (braked, stopped) is one too
                if device.fault is None and isinstance(e, api.Interrupted):
                    move = e.move
                elif device.fault is None:
                    raise
            if device.fault is not None:
                _stderr(f"mavlink: {device.summary()}")
                raise device.fault
    finally:
        link.close()
    _stderr(f"mavlink: {device.summary()}")
    return _summary(move, args, cfg, "mavlink")
