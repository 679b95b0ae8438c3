"""Commands that move the gimbal: ``play``, ``point``, ``track``, ``home``, ``park``, ``torque``; and ``plot``.

Each moving command is a one-move session of the Python API (:func:`gimbalctl.api.connect`): this
module turns options into API calls and prints what they did (the summary, ``recording:``, ``plot:``)
and exit codes (0; 1 a fault or a late failure; 2 bad input; 130 Ctrl-C; 143 SIGTERM). The session
does the rest: the recording and the live view, the stop action (``--stop``, else the config's) when
it closes, the message naming unreachable servos after a bus fault.

Every moving command takes ``--bus URL`` (default: the config's, ``sim://``)
and ``--config C`` (a path or a shipped config name). Nothing moves before the
input has been read and checked: a malformed file, an unreachable orientation
or an infeasible trajectory exits 2 without opening the bus, and so does an
output (``--record``, ``--plot``) that is an input or cannot be written there.
The recording is created only once the bus is open; a failure after the gimbal
moved (e.g. the plot) exits 1 after the run's summary.

``track`` is the API's live handle (:meth:`gimbalctl.api.Session.live`) fed by a reader of
:mod:`gimbalctl.live` (stdin or UDP JSON lines, flood-skimmed, rate-limited warnings).
"""
from __future__ import annotations

import argparse
import contextlib
import math
import shlex
import sys
from pathlib import Path
from typing import Any, Callable

from .options import (NOT_PLAYABLE, add_bus_option, add_config_option, add_file_options, add_moving_options, bus_url,
                      check_outputs, config_of, controller_options, file_reading, lead_warning, say_reading, show_progress,
                      view_options)
from .. import api
from .kinematics import check_play
from ..api import Interrupted, Move, Session
from ..bus import open_bus
from ..config import GimbalConfig
from ..controller import playback_for
from ..errors import BusError, GimbalError, InputError, RecordingError, ServoFault, UnreachableError
from ..keys import PauseKey, pause_key_available
from ..kinematics import Gimbal, load_gimbal
from ..targets import degrees_hint
from ..telemetry import plot_recording, read_recording


# --------------------------------------------------------------------------- registration

def register(sub: Any) -> None:
    """The moving commands, ``torque``, ``reboot`` and ``plot``."""
    p = sub.add_parser("play", help="check a trajectory, then play it on the gimbal",
                       description="Check a trajectory against the gimbal (reach, limits, joint speeds), "
                                   "then play it: a smooth start from the present pose, the trajectory "
                                   "at the control rate, a safe stop. Refuses an infeasible trajectory "
                                   "with the check report (exit 2) unless --retime.")
    p.add_argument("trajectory", metavar="TRAJ", nargs="?", default=None,
                   help="trajectory file (.csv, .tum/.txt, .json), or a recording (CSV or MCAP) to replay")
    p.add_argument("--replay", choices=("target", "measured"), default=None,
                   help="a recording replays its target orientation (default) or its measured joints' FK")
    p.add_argument("--joints", metavar="CSV", default=None, help="play joint angles (a solve output) instead of TRAJ")
    add_moving_options(p)
    add_file_options(p)
    p.add_argument("--rate-scale", type=float, default=1.0, metavar="X", help="play X times faster (default 1)")
    p.add_argument("--loop", nargs="?", const=True, default=False, type=_loop_arg, metavar="N",
                   help="play N times (back to the start smoothly in between); --loop alone: until Ctrl-C, "
                        "in real time also on sim:// (put it after TRAJ). On a terminal, space pauses and "
                        "resumes the playback")
    p.add_argument("--start-at", type=float, default=0.0, metavar="T", help="start T seconds into the trajectory")
    p.add_argument("--check-only", action="store_true", help="print the check report and exit (0: playable, 3: not playable)")
    p.add_argument("--retime", action="store_true", help="slow an infeasible trajectory down where needed")
    p.add_argument("--follow", action="store_true",
                   help="keep the source's clock and follow it as closely as the joint limits allow (a "
                        "jerk-limited follower; the deviation is reported): the alternative to --retime")
    p.add_argument("--as-far-as-possible", action="store_true",
                   help="play up to the first unreachable or infeasible sample (with --retime: the first "
                        "that retiming cannot fix) and stop there at rest, saying where and why")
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
                                   "Malformed lines are reported and skipped; of input faster than the "
                                   "loop, only the newest lines are parsed.")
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
                       "tracking error, joint velocities against their limits → PNG. REC: a CSV or MCAP "
                       "recording of --record.")
    p.add_argument("recording", metavar="REC")
    p.add_argument("-o", "--output", required=True, metavar="PNG")
    add_config_option(p, help="config for the velocity limits")
    p.set_defaults(func=cmd_plot)


# --------------------------------------------------------------------------- shared

def _load(args: argparse.Namespace) -> tuple[GimbalConfig, Gimbal, str]:
    """The config, its gimbal and the bus URL of a moving command."""
    cfg, gimbal = load_gimbal(args.config)
    return cfg, gimbal, bus_url(args, cfg)


def _check_plotting(path: str) -> None:
    """``--plot PATH`` can be written after the run: matplotlib is there and knows PATH's format."""
    try:
        from matplotlib.backend_bases import FigureCanvasBase
    except ImportError:
        raise InputError(f"--plot {path}: plotting needs matplotlib: .venv/bin/pip install -e '.[plot]'") from None
    ext = Path(path).suffix.lower().lstrip(".")
    kinds = FigureCanvasBase.get_supported_filetypes()
    if ext and ext not in kinds:
        raise InputError(f"--plot {path}: matplotlib cannot write .{ext} files; use one of "
                         f"{', '.join('.' + k for k in sorted(kinds))}")


def _check_outputs(args: argparse.Namespace, cfg: GimbalConfig, inputs: dict[str, str | None]) -> None:
    """Before anything is created or moved: ``--record``, ``--plot`` and the recording ``--plot`` makes
    (``<plot>.csv``, which becomes ``args.record``) are no input (``inputs``, the config) and can be
    written; matplotlib is there for ``--plot``."""
    what = "--record"
    if args.record is None and args.plot:
        args.record = str(Path(args.plot).with_suffix(".csv"))
        what = "the recording --plot makes"
    check_outputs({what: args.record, "--plot": args.plot}, {"the config": cfg.source, **inputs})
    if args.plot:
        _check_plotting(args.plot)
    if args.record is not None and Path(args.record).suffix.lower() == ".mcap":
        from ..channels import require
        require(("foxglove", "mcap"), f"--record {args.record}: an MCAP recording")


def _stderr(text: str) -> None:
    """A message line; on a terminal it first clears the progress bar's line (the bar redraws below)."""
    err = sys.stderr
    lead = "\r\x1b[K" if getattr(err, "isatty", lambda: False)() else ""
    print(lead + text, file=err, flush=True)


def _connect(args: argparse.Namespace, cfg: GimbalConfig, url: str, meta: dict[str, str],
             stop: str | None = None, progress: bool = True, **more: Any) -> Session:
    """The session of a moving command: its loop options (``--rate``, ``--lead``, ``--progress``; checked
    by the caller before), ``--record``/``--plot``, ``--view*`` (checked here, before the bus opens) and
    the stop action (``--stop``, else the config's; ``stop`` overrides both); ``progress`` False: no bar."""
    options = controller_options(args, cfg)
    warning = lead_warning(args, cfg)
    if warning:
        _stderr(f"gimbalctl: warning: {warning}")
    view = view_options(args)
    record_options = {k: v for k, v in vars(args).items()
                      if not k.startswith("_") and k != "func" and (v is None or isinstance(v, (str, int, float, bool)))}
    return api.connect(url, cfg, record=args.record, view=view if view is not None else False,
                       stop=stop or args.stop, lead=options.lead, rate_hz=options.rate_hz,
                       progress=options.progress if progress else None, meta=meta, record_options=record_options, say=_stderr,
                       camera=getattr(args, "view_camera", None), servo_model=options.servo_model,
                       correction=options.correction, realtime=options.realtime_priority,
                       realtime_option="--realtime", **more)


def _one_move(args: argparse.Namespace, cfg: GimbalConfig, url: str, meta: dict[str, str],
              move: Callable[[Session], Move], stop: str | None = None, **more: Any) -> Move:
    """A one-move session: connect, ``move(session)``, close (the stop action). A Ctrl-C or SIGTERM
    during the move returns the move (braked and stopped), which the summary turns into 130 or 143."""
    try:
        with _connect(args, cfg, url, meta, stop, **more) as g:
            return move(g)
    except Interrupted as e:
        return e.move
    except (BusError, RecordingError) as e:
        res = _run_result(e)
        if res is None:
            raise
        # the run up to the fault: its summary, recording and plot, then the error (exit 1)
        return Move(meta.get("command", "play"), "fault", res.duration, res.cycles, res.overruns,
                    res.missed_reads, res.rms_error_deg, res.max_error_deg, res.fault, "", None, res,
                    error=e)


def _run_result(e: BaseException) -> Any:
    """The controller's ``RunResult`` up to the fault ``e`` (or one it was raised from), if any."""
    seen: BaseException | None = e
    while seen is not None:
        res = getattr(seen, "run_result", None)
        if res is not None:
            return res
        seen = seen.__cause__ or seen.__context__
    return None


def _clear_hint(e: BaseException, args: argparse.Namespace, cfg: GimbalConfig, url: str) -> str:
    """For a latched servo fault: the command that clears it, with this command's --bus/--config."""
    seen: BaseException | None = e
    while seen is not None and not isinstance(seen, ServoFault):
        seen = seen.__cause__ or seen.__context__
    if seen is None:
        return ""
    joint = next((j.name for j in cfg.joints if j.id == seen.servo_id), None)
    parts = ["gimbalctl", "reboot"] + (["--joint", joint] if joint else [])
    if args.bus:
        parts += ["--bus", shlex.quote(args.bus)]
    if args.config:
        parts += ["--config", shlex.quote(args.config)]
    return f"\n  to clear it: {' '.join(parts)}"


_THEN = {"torque_off": "then torque off (joints free: an unbalanced payload sinks; --stop hold keeps it)",
         "hold": "then holding (torque on)", "park": "then park (and torque off)"}


def _reached(mv: Move, args: argparse.Namespace, cfg: GimbalConfig) -> str:
    """``; reached ZYX a°, b°, c° (joints …); then <the stop action>`` for a move to one pose."""
    if mv.reached is None:
        return ""
    r = mv.reached
    pose = ", ".join(f"{x:.2f}°" for x in r.euler_deg)
    joints = ", ".join(f"{n} {x:.2f}°" for n, x in zip(cfg.joint_names, r.joints_deg))
    stop = args.stop or cfg.stop
    return f"; reached {r.sequence} {pose} (joints {joints}); {_THEN.get(stop, 'then ' + stop)}"


def _summary(mv: Move, args: argparse.Namespace, cfg: GimbalConfig, what: str, then: str = "",
             err_label: str = "tracking error") -> int:
    """Print what the run did, then the plot (``--plot``); exit code of the run. A plot that fails
    now, after the gimbal moved, is a runtime fault (exit 1), never bad input (exit 2)."""
    res = mv.result
    if show_progress(args):
        sys.stderr.write("\n")
    speed = res.duration / res.wall_time if res.wall_time > 0 else float("nan")
    err = (f"{err_label} RMS {res.rms_error_deg:.2f}°, max {res.max_error_deg:.2f}°" if res.errors
           else "no tracking samples")
    missed = f", {res.missed_reads} missed reads" if res.missed_reads else ""
    print(f"{what}: {res.stopped_by} after {res.duration:.2f} s ({res.cycles} cycles, {res.overruns} overruns"
          f"{missed}, {speed:.1f}× real time); {err}{then}", flush=True)
    if args.record:
        print(f"recording: {args.record}", flush=True)
    if args.plot and not isinstance(mv.error, RecordingError):    # a recording that failed: no plot
        try:
            out = plot_recording(read_recording(args.record), args.plot,
                                 limits_deg_s=[math.degrees(j.max_velocity) for j in cfg.joints],
                                 title=what, gimbal=Gimbal.from_config(cfg))
        except (GimbalError, OSError, ValueError) as e:
            raise GimbalError(f"--plot {args.plot}: the run is done, the plot failed: {e}") from e
        print(f"plot: {out}")
    if mv.error is not None:
        raise GimbalError(f"{mv.error}{_clear_hint(mv.error, args, cfg, bus_url(args, cfg))}") from mv.error
    return {"interrupt": 130, "terminated": 143}.get(res.stopped_by, 0)


# --------------------------------------------------------------------------- play

def _loop_arg(text: str) -> int:
    """``--loop N``: a number of plays ≥ 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of plays ≥ 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a number of plays ≥ 1, got {n}")
    return n


def cmd_play(args: argparse.Namespace) -> int:
    """Check a trajectory, then play it (or only print the check with ``--check-only``)."""
    from ..replay import play_input

    cfg, gimbal, url = _load(args)
    _check_outputs(args, cfg, {"the trajectory": args.trajectory, "--joints": args.joints})
    options = controller_options(args, cfg)   # validate the loop options before any work
    rate = args.rate or cfg.bus.rate_hz
    options.rate_scale = args.rate_scale
    # judged: exactly the goals the controller will write (run-up from --start-at, lead, end, settle)
    pb = playback_for(cfg, options, args.start_at)
    source, name = play_input(args.trajectory, gimbal, replay=args.replay, joints=args.joints, config_name=cfg.name)
    if args.check_only:
        return check_play(gimbal, source, pb, args, str(name), cfg.name, rate)
    plan = api.plan_play(gimbal, source, pb, winding=args.winding, retime=args.retime,
                         **file_reading(args), config_name=cfg.name, name=str(name),
                         partial=args.as_far_as_possible, follow=args.follow)
    if plan.trajectory is not None:
        say_reading(plan.trajectory, str(name))
    if plan.note:
        print(plan.note)
    meta = {"trajectory": str(name), "bus": url}
    if plan.trajectory is not None:     # what reading, frames, smoothing and retiming did
        meta.update({k: v for k, v in plan.trajectory.provenance.items()})
        eased = getattr(plan.trajectory, "clock", None) is not None
        meta["timing"] = plan.note or ("eased (see ease)" if eased else "as in the file")
    if source is not name and not args.joints:       # a recording, replayed
        meta["replay"] = args.replay or "target"
    with contextlib.ExitStack() as stack:
        pause = stack.enter_context(PauseKey()) if pause_key_available() else None
        mv = _one_move(args, cfg, url, meta, lambda g: g.run(plan, loop=args.loop, pause=pause))
    if mv.result.pauses:
        print(f"paused {mv.result.pauses}× (resumed each time where it paused)")
    return _summary(mv, args, cfg, f"play {name}")


# --------------------------------------------------------------------------- point / home / park / torque

def _move_to(args: argparse.Namespace, cfg: GimbalConfig, url: str, what: str,
             move: Callable[[Session], Move], duration: float | None = None,
             max_speed_deg: float | None = 60.0) -> int:
    _check_outputs(args, cfg, {})
    controller_options(args, cfg)     # the loop options and --servo-model, before anything moves
    api.check_move(duration, max_speed_deg)
    mv = _one_move(args, cfg, url, {"command": what, "bus": url}, move)
    return _summary(mv, args, cfg, what + mv.note, _reached(mv, args, cfg))


def cmd_point(args: argparse.Namespace) -> int:
    """A smooth geodesic move to ``--quat``, ``--euler`` or ``--look-at``."""
    from ..targets import parse_euler, parse_quat, parse_vector

    cfg, gimbal, url = _load(args)
    direction = parse_vector(args.look_at) if args.look_at else None
    target = parse_quat(args.quat) if args.quat else parse_euler(args.euler, args.degrees) if args.euler else None
    hint = degrees_hint(args.euler) if args.euler and not args.degrees else None
    if hint and target is not None:
        try:
            gimbal.solve_quat(target)
            _stderr(f"gimbalctl: warning: {hint}")        # reachable: it moves, but say so
        except UnreachableError:
            pass                                          # said in the error below
    try:
        return _move_to(args, cfg, url, "point",
                        lambda g: g.point(target, look_at=direction, duration=args.duration,
                                          max_speed_deg=args.max_speed),
                        args.duration, args.max_speed)
    except UnreachableError as e:
        if hint:
            raise UnreachableError(f"{e}; {hint}", joint=e.joint) from None
        raise


def cmd_home(args: argparse.Namespace) -> int:
    """Move to the config's home orientation."""
    cfg, gimbal, url = _load(args)
    if cfg.orientations.get("home") is None:
        raise InputError(f"{cfg.source}: no [orientations.home] in the config")
    return _move_to(args, cfg, url, "home", lambda g: g.home())


def cmd_park(args: argparse.Namespace) -> int:
    """Move to the park pose, then switch torque off."""
    cfg, gimbal, url = _load(args)
    if "park" not in cfg.orientations:
        raise InputError(f"{cfg.source}: no [orientations.park] in the config")
    _check_outputs(args, cfg, {})
    controller_options(args, cfg)     # the loop options and --servo-model, before anything moves
    # the park is the move; the session's stop action then finds torque off already
    mv = _one_move(args, cfg, url, {"command": "park", "bus": url}, lambda g: g.park(), stop="torque_off")
    return _summary(mv, args, cfg, "park", "; then torque off (parked)")


def cmd_torque(args: argparse.Namespace) -> int:
    """Torque on (holding the present position) or off."""
    on = args.state == "on"
    with api.connect(args.bus, args.config, stop="hold" if on else "torque_off", realtime=0) as g:   # no loop
        g.torque(on)
    print(f"torque {args.state}")
    return 0


def cmd_reboot(args: argparse.Namespace) -> int:
    """Reboot the servos; exit 1 if a hardware error is still latched afterwards."""
    cfg = config_of(args)
    joints = [cfg.joint(n).name for n in args.joint] if args.joint else None
    with open_bus(bus_url(args, cfg), cfg) as bus:
        bus.reboot(joints)
        errors = bus.read_state().errors
    names = ", ".join(joints) if joints else "all joints"
    left = [f"{j.name} 0x{e:02X}" for j, e in zip(cfg.joints, errors) if e]
    print(f"rebooted {names}; hardware errors now: {', '.join(left) or 'none'}")
    return 1 if left else 0


# --------------------------------------------------------------------------- track

def cmd_track(args: argparse.Namespace) -> int:
    """Follow JSON targets from stdin or UDP until EOF, ``--max-time`` or Ctrl-C."""
    from .. import live

    cfg, gimbal, url = _load(args)
    _check_outputs(args, cfg, {})
    api.check_live(args.timeout, args.max_time)
    controller_options(args, cfg)     # the loop options and --servo-model, before anything moves
    source = live.udp_socket(args.udp, args.allow_remote) if args.udp else live.stdin_fd()
    report = live.Warnings(_stderr)
    counts = live.Counts()
    stop_reading: Callable[[], None] = lambda: None  # noqa: E731
    try:
        with _connect(args, cfg, url, {"command": "track", "bus": url}, progress=False) as g:
            with g.live(timeout=args.timeout, max_time=args.max_time,
                        on_unreachable=lambda e, where: report(f"{where}: unreachable target: {e} (ignored)")) as h:
                if not isinstance(source, int):
                    _stderr(f"listening on udp {live.udp_name(source)}")
                stop_reading = live.start_reader(h.target, source, report=report,
                                                 current=lambda: h.commanded, counts=counts)
                mv = h.wait()
    except Interrupted as e:
        mv = e.move
    finally:
        stop_reading()
        if not isinstance(source, int):
            source.close()
        report.flush()
    skipped = (f"; {counts.superseded} lines superseded unparsed by newer ones (input faster than the loop)"
               if counts.superseded else "")
    print(f"track: {h.received} targets received{skipped}", file=sys.stderr)
    assert mv is not None
    return _summary(mv, args, cfg, "track")


# --------------------------------------------------------------------------- plot

def cmd_plot(args: argparse.Namespace) -> int:
    """Plot a recording; ``--config`` adds the joint velocity limits."""
    cfg = config_of(args) if args.config is not None else None
    check_outputs({"--output": args.output}, {"the recording": args.recording,
                                              "the config": cfg.source if cfg else None})
    rec = read_recording(args.recording)
    limits = gimbal = None
    if cfg is not None:
        limits = [math.degrees(j.max_velocity) for j in cfg.joints]
        if list(cfg.joint_names) == rec.joint_names:
            gimbal = Gimbal.from_config(cfg)        # the lock band and the stateless overlay
    out = plot_recording(rec, args.output, limits_deg_s=limits, title=str(args.recording), gimbal=gimbal)
    print(f"plot: {out}")
    return 0
