"""Commands that move the gimbal: ``play``, ``point``, ``track``, ``home``, ``park``, ``torque``; and ``plot``.

Every moving command takes ``--bus URL`` (default: the config's, ``sim://``)
and ``--config C`` (a path or a shipped config name). Nothing moves before the
input has been read and checked: a malformed file, an unreachable orientation
or an infeasible trajectory exits 2 without opening the bus.
"""
from __future__ import annotations

import argparse
import math
import socket
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from .options import (add_bus_option, add_config_option, add_file_options, add_moving_options, bus_url,
                      config_of, controller_options, show_progress)
from ..bus import open_bus
from ..config import GimbalConfig
from ..controller import Controller, ControllerOptions, LiveTarget, RunResult, playback_for, track
from ..errors import InfeasibleError, InputError, UnreachableError
from ..kinematics import Gimbal, load_gimbal
from ..sources import SplineSource, check_playback, point_source, retimed_source
from ..telemetry import Recorder, plot_recording, read_recording


# --------------------------------------------------------------------------- registration

def register(sub: Any) -> None:
    """The moving commands, ``torque``, ``reboot`` and ``plot``."""
    p = sub.add_parser("play", help="check a trajectory, then play it on the gimbal",
                       description="Check a trajectory against the gimbal (reach, limits, joint speeds), "
                                   "then play it: a smooth start from the present pose, the trajectory "
                                   "at the control rate, a safe stop. Refuses an infeasible trajectory "
                                   "with the check report (exit 2) unless --retime.")
    p.add_argument("trajectory", metavar="TRAJ", help="trajectory file (.csv, .tum/.txt, .json)")
    add_moving_options(p)
    add_file_options(p)
    p.add_argument("--rate-scale", type=float, default=1.0, metavar="X", help="play X times faster (default 1)")
    p.add_argument("--loop", action="store_true", help="play again and again until Ctrl-C")
    p.add_argument("--start-at", type=float, default=0.0, metavar="T", help="start T seconds into the trajectory")
    p.add_argument("--check-only", action="store_true", help="print the check report and exit (0: playable)")
    p.add_argument("--retime", action="store_true", help="slow an infeasible trajectory down where needed")
    p.set_defaults(func=cmd_play)

    p = sub.add_parser("point", help="a smooth geodesic move to one orientation",
                       description="Move from the present orientation to a target along the geodesic, "
                                   "with a minimum-jerk time law; slowed down locally where a joint "
                                   "would exceed its limits (e.g. near gimbal lock).")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--quat", metavar="W,X,Y,Z", help="unit quaternion, scalar first (negative first value: --quat=-1,0,0,0)")
    g.add_argument("--euler", metavar="SEQ:A,B,C", help="Euler angles, e.g. ZYX:30,60,0 (radians unless --degrees)")
    g.add_argument("--look-at", metavar="X,Y,Z", help="point the optical (x) axis along this base-frame direction "
                   "(a negative first value needs '=': --look-at=-1,0,0)")
    p.add_argument("--degrees", action="store_true", help="--euler angles are in degrees")
    h = p.add_mutually_exclusive_group()
    h.add_argument("--duration", type=float, metavar="S", help="duration of the move in seconds")
    h.add_argument("--max-speed", type=float, metavar="DEG_PER_S", default=60.0,
                   help="peak angular speed of the move (default 60 deg/s)")
    add_moving_options(p)
    p.set_defaults(func=cmd_point)

    p = sub.add_parser("track", help="live control from a stream of JSON targets",
                       description="Follow targets that arrive as JSON lines: {\"q\": [w,x,y,z]}, "
                                   "{\"euler\": [a,b,c], \"seq\": \"ZYX\", \"degrees\": true} or "
                                   "{\"look_at\": [x,y,z]}, within the joint velocity and acceleration "
                                   "limits. A target older than --timeout brings the gimbal to a stop. "
                                   "Malformed lines are reported and skipped.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--stdin", action="store_true", help="read JSON lines from standard input")
    src.add_argument("--udp", metavar="HOST:PORT", help="listen for JSON lines on UDP (default host 127.0.0.1)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow --udp on an address other than loopback")
    p.add_argument("--timeout", type=float, default=0.5, metavar="S", help="target timeout (default 0.5 s)")
    p.add_argument("--max-time", type=float, default=math.inf, metavar="S", help="stop after S seconds")
    add_moving_options(p)
    p.set_defaults(func=cmd_track)

    for name, what in (("home", "move to the config's home orientation"),
                       ("park", "move to the park pose, then switch torque off")):
        p = sub.add_parser(name, help=what, description=what.capitalize() + ".")
        add_moving_options(p)
        p.set_defaults(func=cmd_home if name == "home" else cmd_park)

    p = sub.add_parser("torque", help="switch torque on or off", description="Switch every servo's torque "
                       "on (holding the present position) or off.")
    p.add_argument("state", choices=("on", "off"))
    add_config_option(p)
    add_bus_option(p)
    p.set_defaults(func=cmd_torque)

    p = sub.add_parser("reboot", help="reboot servos: the only way to clear a latched hardware error",
                       description="Reboot the servos (all, or --joint NAME): clears a latched hardware "
                                   "error such as an overload. Torque is off afterwards.")
    p.add_argument("--joint", action="append", metavar="NAME", help="only this joint (repeatable)")
    add_config_option(p)
    add_bus_option(p)
    p.set_defaults(func=cmd_reboot)

    p = sub.add_parser("plot", help="plot a recording", description="Commanded vs measured joint angles, "
                       "tracking error, joint velocities against their limits → PNG.")
    p.add_argument("recording", metavar="REC.csv")
    p.add_argument("-o", "--output", required=True, metavar="PNG")
    add_config_option(p, help="config for the velocity limits")
    p.set_defaults(func=cmd_plot)


# --------------------------------------------------------------------------- shared

def _load(args: argparse.Namespace) -> tuple[GimbalConfig, Gimbal, str]:
    """The config, its gimbal and the bus URL of a moving command."""
    cfg, gimbal = load_gimbal(args.config)
    return cfg, gimbal, bus_url(args, cfg)


def _recorder(args: argparse.Namespace, cfg: GimbalConfig, meta: dict[str, str]) -> Recorder | None:
    path = args.record
    if path is None and args.plot:
        path = str(Path(args.plot).with_suffix(".csv"))
        args.record = path
    if path is None:
        return None
    return Recorder(path, cfg.joint_names, meta={"config": cfg.name, **meta})


@contextmanager
def _controller(args: argparse.Namespace, cfg: GimbalConfig, gimbal: Gimbal, url: str,
                options: ControllerOptions, meta: dict[str, str]) -> Iterator[Controller]:
    """A controller on the open bus, recording when ``--record``/``--plot`` ask; the bus and the
    recording are closed on every way out."""
    rec = _recorder(args, cfg, meta)
    try:
        with open_bus(url, cfg) as bus:
            yield Controller(bus, gimbal, options, rec)
    finally:
        if rec is not None:
            rec.close()


def _summary(res: RunResult, args: argparse.Namespace, cfg: GimbalConfig, what: str) -> int:
    if show_progress(args):
        sys.stderr.write("\n")
    speed = res.duration / res.wall_time if res.wall_time > 0 else float("nan")
    err = (f"tracking error RMS {res.rms_error_deg:.2f}°, max {res.max_error_deg:.2f}°" if res.errors
           else "no tracking samples")
    missed = f", {res.missed_reads} missed reads" if res.missed_reads else ""
    print(f"{what}: {res.stopped_by} after {res.duration:.2f} s ({res.cycles} cycles, {res.overruns} overruns"
          f"{missed}, {speed:.1f}× real time); {err}")
    if args.record:
        print(f"recording: {args.record}")
    if args.plot:
        out = plot_recording(read_recording(args.record), args.plot,
                             limits_deg_s=[math.degrees(j.max_velocity) for j in cfg.joints],
                             title=what)
        print(f"plot: {out}")
    return {"interrupt": 130, "terminated": 143}.get(res.stopped_by, 0)


# --------------------------------------------------------------------------- play

def cmd_play(args: argparse.Namespace) -> int:
    """Check a trajectory, then play it (or only print the check with ``--check-only``)."""
    from ..trajectory import read_trajectory

    cfg, gimbal, url = _load(args)
    if not (math.isfinite(args.rate_scale) and 0.01 <= args.rate_scale <= 100):
        raise InputError(f"--rate-scale: expected 0.01 to 100, got {args.rate_scale}")
    traj = read_trajectory(args.trajectory, euler=args.euler, degrees=args.degrees)
    options = controller_options(args)        # validate the loop options before any work
    if not (0.0 <= args.start_at <= traj.duration):
        raise InputError(f"--start-at: expected 0 to {traj.duration:.3f} s (the trajectory's duration), "
                         f"got {args.start_at}")
    rate = args.rate or cfg.bus.rate_hz
    options.rate_scale = args.rate_scale
    # judged: exactly the goals the controller will write (run-up from --start-at, lead, end, settle)
    pb = playback_for(cfg, options, args.start_at)
    rep = check_playback(gimbal, traj, pb, args.trajectory, args.winding)
    spline = traj.spline(boundary="rest", winding=args.winding)
    if args.check_only:
        print(f"{args.trajectory}: {rep.samples} samples at {rate:g} Hz, {rep.duration:.3f} s, "
              f"config {cfg.name} ({gimbal.sequence})")
        print(rep.summary())
        return 0 if rep.ok else 2
    source: Any
    if rep.ok:
        source = SplineSource(spline, traj.start, traj.duration)
    elif args.retime:
        # retime in playback time (trajectory time / rate-scale); the source then runs at scale 1
        s = args.rate_scale
        source, r = retimed_source(gimbal, spline, traj.start, traj.duration, rate, scale=s, playback=pb)
        print(f"{args.trajectory}: retimed from {r.original_duration:.3f} s to {r.duration:.3f} s "
              f"(+{r.time_added:.3f} s)")
        args.start_at = float(np.interp(args.start_at / s, r.tau, r.times))
        args.rate_scale = 1.0
    else:
        hint = ("(a joint limit forces a jump: no time law fixes that; change the path or the limits)"
                if getattr(rep, "jumps", ()) else "(use --retime to slow it down where needed)")
        raise InfeasibleError(f"{args.trajectory}: not playable on {cfg.name} as it is:\n{rep.summary()}\n{hint}",
                              report=rep)
    options.rate_scale = args.rate_scale
    with _controller(args, cfg, gimbal, url, options, {"trajectory": str(args.trajectory), "bus": url}) as ctl:
        res = ctl.run(source, start_at=args.start_at, loop=args.loop)
    return _summary(res, args, cfg, f"play {args.trajectory}")


# --------------------------------------------------------------------------- point / home / park

def _check_move(duration: float | None, max_speed_deg: float | None) -> None:
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise InputError(f"--duration: expected a positive number of seconds, got {duration:g}")
    if duration is None and not (max_speed_deg is not None and 0 < max_speed_deg <= 1000):
        raise InputError(f"--max-speed: expected more than 0 and at most 1000 deg/s, got {max_speed_deg}")


def _move_to(args: argparse.Namespace, cfg: GimbalConfig, gimbal: Gimbal, url: str,
             target: tuple[float, ...] | None, direction: tuple[float, float, float] | None, what: str,
             duration: float | None = None, max_speed_deg: float | None = 60.0) -> int:
    from ..targets import look_at

    options = controller_options(args)
    _check_move(duration, max_speed_deg)
    rate = args.rate or cfg.bus.rate_hz
    with _controller(args, cfg, gimbal, url, options, {"command": what, "bus": url}) as ctl:
        q = ctl.bus.read_state().positions
        if direction is not None:
            target = look_at(direction, gimbal.fk_quat_scalar(q))
        assert target is not None
        source, note = point_source(gimbal, q, target, rate, duration, max_speed_deg, playback=ctl.playback())
        res = ctl.run_joints(gimbal.solve_quat(target, q)) if source is None else ctl.run(source)
    return _summary(res, args, cfg, what + note)


def cmd_point(args: argparse.Namespace) -> int:
    """A smooth geodesic move to ``--quat``, ``--euler`` or ``--look-at``."""
    from ..targets import parse_euler, parse_quat, parse_vector

    cfg, gimbal, url = _load(args)
    direction = parse_vector(args.look_at) if args.look_at else None
    target = parse_quat(args.quat) if args.quat else parse_euler(args.euler, args.degrees) if args.euler else None
    return _move_to(args, cfg, gimbal, url, target, direction, "point", args.duration, args.max_speed)


def cmd_home(args: argparse.Namespace) -> int:
    """Move to the config's home orientation."""
    cfg, gimbal, url = _load(args)
    home = cfg.orientations.get("home")
    if home is None:
        raise InputError(f"{cfg.source}: no [orientations.home] in the config")
    if home.joints is not None:
        target = gimbal.fk_quat_scalar(home.joints)
    else:
        target = home.quat
    return _move_to(args, cfg, gimbal, url, target, None, "home")


def cmd_park(args: argparse.Namespace) -> int:
    """Move to the park pose, then switch torque off."""
    cfg, gimbal, url = _load(args)
    if "park" not in cfg.orientations:
        raise InputError(f"{cfg.source}: no [orientations.park] in the config")
    options = controller_options(args)
    options.stop = "park"
    res = RunResult()
    with _controller(args, cfg, gimbal, url, options, {"command": "park", "bus": url}) as ctl:
        ctl.start()
        ctl.finish(res)
    print(f"park: done after {res.cycles} cycles; torque off")
    return 0


def cmd_torque(args: argparse.Namespace) -> int:
    """Torque on (holding the present position) or off."""
    cfg, gimbal = load_gimbal(args.config)
    url = args.bus or cfg.bus.url
    with open_bus(url, cfg) as bus:
        if args.state == "on":
            Controller(bus, gimbal).start()   # holds the present position
            bus.keep_torque_on_close = True
        else:
            bus.torque(False)
    print(f"torque {args.state}")
    return 0


def cmd_reboot(args: argparse.Namespace) -> int:
    """Reboot the servos; exit 1 if a hardware error is still latched afterwards."""
    cfg = config_of(args)
    joints = [cfg.joint(n).name for n in args.joint] if args.joint else None
    with open_bus(args.bus or cfg.bus.url, cfg) as bus:
        bus.reboot(joints)
        errors = bus.read_state().errors
    names = ", ".join(joints) if joints else "all joints"
    left = [f"{j.name} 0x{e:02X}" for j, e in zip(cfg.joints, errors) if e]
    print(f"rebooted {names}; hardware errors now: {', '.join(left) or 'none'}")
    return 1 if left else 0


# --------------------------------------------------------------------------- track

def _offer(live: LiveTarget, report: Callable[[str], None], line: str, current: Callable[[], Any],
           where: str) -> None:
    """Parse one live line and offer it to ``live``; a malformed or unreachable one is reported and skipped."""
    from ..targets import parse_json_target

    try:
        live.set(parse_json_target(line, current()), where)
    except UnreachableError as e:
        report(f"{where}: unreachable target: {e} (ignored)")
    except InputError as e:
        report(f"{where}: {e} (skipped)")


def _reader_stdin(live: LiveTarget, report: Callable[[str], None], current: Callable[[], Any]) -> None:
    for n, line in enumerate(sys.stdin, start=1):
        if not line.strip():
            continue
        _offer(live, report, line, current, f"stdin:{n}")
    live.close()


def _reader_udp(sock: socket.socket, live: LiveTarget, report: Callable[[str], None],
                current: Callable[[], Any], stop: threading.Event) -> None:
    n = 0
    while not stop.is_set():
        try:
            data, peer = sock.recvfrom(65536)
        except socket.timeout:
            continue
        except OSError:
            break
        for line in data.decode("utf-8", "replace").splitlines():
            if not line.strip():
                continue
            n += 1
            _offer(live, report, line, current, f"udp {peer[0]}:{peer[1]} message {n}")


def _udp_socket(spec: str, allow_remote: bool) -> socket.socket:
    host, sep, port_s = spec.rpartition(":")
    if not sep:
        host, port_s = "127.0.0.1", spec
    host = host or "127.0.0.1"
    try:
        port = int(port_s)
        if not 0 < port < 65536:
            raise ValueError
    except ValueError:
        raise InputError(f"--udp: expected HOST:PORT with a port 1-65535, got {spec!r}") from None
    if host not in ("127.0.0.1", "localhost", "::1") and not allow_remote:
        raise InputError(f"--udp: {host} is not loopback; pass --allow-remote to listen there")
    s = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        raise InputError(f"--udp: cannot listen on {host}:{port}: {e.strerror}") from None
    s.settimeout(0.1)
    return s


def cmd_track(args: argparse.Namespace) -> int:
    """Follow JSON targets from stdin or UDP until EOF, ``--max-time`` or Ctrl-C."""
    cfg, gimbal, url = _load(args)
    if not (0.01 <= args.timeout <= 60):
        raise InputError(f"--timeout: expected 0.01 to 60 s, got {args.timeout}")
    if not args.max_time > 0:
        raise InputError(f"--max-time: expected a positive number of seconds, got {args.max_time}")
    options = controller_options(args)
    options.progress = None
    # reachability is judged as each line arrives, so a refused line never displaces the last good target
    live = LiveTarget(accept=lambda q: gimbal.solve_quat(q))
    sock = _udp_socket(args.udp, args.allow_remote) if args.udp else None
    stop = threading.Event()

    def report(msg: str) -> None:
        print(f"gimbalctl: warning: {msg}", file=sys.stderr, flush=True)

    try:
        with _controller(args, cfg, gimbal, url, options, {"command": "track", "bus": url}) as ctl:
            current = lambda: gimbal.fk_quat_scalar(tuple(ctl.q_cmd))  # noqa: E731
            if sock is not None:
                th = threading.Thread(target=_reader_udp, args=(sock, live, report, current, stop), daemon=True)
                print(f"listening on udp {sock.getsockname()[0]}:{sock.getsockname()[1]}", file=sys.stderr)
            else:
                th = threading.Thread(target=_reader_stdin, args=(live, report, current), daemon=True)
            th.start()
            res = track(ctl, live, timeout=args.timeout, max_time=args.max_time,
                        on_unreachable=lambda e, where: report(f"{where}: unreachable target: {e} (ignored)"))
    finally:
        stop.set()
        if sock is not None:
            sock.close()
    print(f"track: {live.received} targets received", file=sys.stderr)
    return _summary(res, args, cfg, "track")


# --------------------------------------------------------------------------- plot

def cmd_plot(args: argparse.Namespace) -> int:
    """Plot a recording; ``--config`` adds the joint velocity limits."""
    rec = read_recording(args.recording)
    limits = None
    if args.config is not None:
        limits = [math.degrees(j.max_velocity) for j in config_of(args).joints]
    out = plot_recording(rec, args.output, limits_deg_s=limits, title=str(args.recording))
    print(f"plot: {out}")
    return 0
