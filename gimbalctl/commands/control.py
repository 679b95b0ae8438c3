"""Commands that move the gimbal: ``play``, ``point``, ``track``, ``home``, ``park``, ``torque``; and ``plot``.

Every moving command takes ``--bus URL`` (default: the config's, ``sim://``)
and ``--config C`` (a path or a shipped config name). Nothing moves before the
input has been read and checked: a malformed file, an unreachable orientation
or an infeasible trajectory exits 2 without opening the bus, and so does an
output (``--record``, ``--plot``) that is an input or cannot be written there.
The recording is created only once the bus is open; a failure after the gimbal
moved (e.g. the plot) exits 1 after the run's summary.

``track`` reads its input in a thread that parses a bounded number of lines per
wakeup (only the newest target counts, so a flood is skimmed, never parsed line by
line), skips any line it cannot use with a warning (rate-limited), and never keeps
more than :data:`MAX_LINE` bytes of a line.
"""
from __future__ import annotations

import argparse
import ipaddress
import math
import os
import select
import socket
import sys
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from .options import (add_bus_option, add_config_option, add_file_options, add_moving_options, bus_url,
                      check_outputs, config_of, controller_options, show_progress, view_options)
from .. import control_table as ct
from ..bus import open_bus
from ..config import GimbalConfig
from ..controller import Controller, ControllerOptions, LiveTarget, PacedClock, RunResult, track
from ..errors import (BusError, BusTimeoutError, GimbalError, InfeasibleError, InputError, ProtocolError,
                      ServoFault, UnreachableError)
from ..kinematics import Gimbal, load_gimbal
from ..sources import SplineSource, check_playback, point_source, retimed_source
from ..targets import MAX_LINE_BYTES
from ..telemetry import Tee, open_recorder, plot_recording, read_recording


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
        raise InputError(f"--plot {path}: plotting needs matplotlib: pip install 'gimbalctl[plot]'") from None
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


def _recorder(args: argparse.Namespace, cfg: GimbalConfig, meta: dict[str, str]) -> Any:
    """The CSV or MCAP (``.mcap``) recorder ``--record``/``--plot`` ask for (paths checked before), or None."""
    if args.record is None:
        return None
    options = {k: v for k, v in vars(args).items()
               if not k.startswith("_") and k != "func" and (v is None or isinstance(v, (str, int, float, bool)))}
    try:
        return open_recorder(args.record, cfg, rate_hz=args.rate or cfg.bus.rate_hz,
                             meta={"config": cfg.name, **meta}, options=options)
    except OSError as e:      # e.g. the header does not fit on the device
        raise InputError(f"--record {args.record}: cannot write recording: {e.strerror or e}") from None


def _left_to_watchdog(bus: Any, cfg: GimbalConfig, err: BusError) -> BusError:
    """``err`` (a lost bus or servo), saying which servos do not answer a torque-off afterwards: an
    unreachable servo is left to its bus watchdog, which stops it with torque on, holding its position."""
    lost = []
    for j in cfg.joints:
        try:
            bus.write_register(j.name, ct.TORQUE_ENABLE, 0)
        except (ProtocolError, ServoFault):
            pass                # it answered (garbled, or with an error status): it heard the write
        except BusError:
            lost.append(f"servo {j.id} ({j.name})")
    if not lost:
        return err
    watchdog = getattr(bus, "watchdog_ms", cfg.bus.watchdog_ms)
    one = len(lost) == 1
    who = f"{', '.join(lost)} {'does' if one else 'do'} not answer"
    it, its = ("it", "its") if one else ("them", "their")
    how = (f"left to {its} bus watchdog, which stops {it} within {watchdog} ms with torque on, holding {its} "
           "position" if watchdog else f"left holding {its} last goal with torque on (the bus watchdog is off)")
    msg = (f"{err}; {who}, so torque off cannot be confirmed there: "
           f"{'an unreachable servo is' if one else 'unreachable servos are'} {how}; "
           f"switch torque off (gimbalctl torque off) or power down once {'it answers' if one else 'they answer'} "
           "again")
    return BusTimeoutError(msg, servo_id=getattr(err, "servo_id", None))


@contextmanager
def _controller(args: argparse.Namespace, cfg: GimbalConfig, gimbal: Gimbal, url: str,
                options: ControllerOptions, meta: dict[str, str]) -> Iterator[Controller]:
    """A controller on the open bus, recording when ``--record``/``--plot`` ask and serving the live view
    with ``--view`` (which keeps a sim:// run to real time); the bus, the recording and the view are
    closed on every way out. Missing packages and bad view options fail before the bus opens; the bus
    opens before the recording is created, so a bad URL or model never creates (or truncates) it."""
    view_opt = view_options(args)
    view = rec = None
    try:
        if view_opt is not None:            # its port is taken before the bus opens
            from ..view import LiveView
            view = LiveView(cfg, view_opt, rate_hz=args.rate or cfg.bus.rate_hz,
                            meta={"config": cfg.name, **meta})
            print(f"view: {view.url} (Foxglove: Open connection → Foxglove WebSocket)", file=sys.stderr,
                  flush=True)
        with open_bus(url, cfg) as bus:
            rec = _recorder(args, cfg, meta)
            try:
                if view is not None and view_opt.wait:
                    print("view: waiting for a client before moving (Ctrl-C to give up)", file=sys.stderr,
                          flush=True)
                    view.wait_for_client()
                sink = view if rec is None else rec if view is None else Tee(rec, view)
                ctl = Controller(bus, gimbal, options, sink)
                if view is not None and not ctl.clock.realtime:
                    ctl.clock = PacedClock(ctl.clock)
                yield ctl
            except ServoFault:      # the servo answers: the safe stop switched it off
                raise
            except BusError as e:
                raise _left_to_watchdog(bus, cfg, e) from e
    finally:
        for sink in (rec, view):
            if sink is not None:
                sink.close()


def _summary(res: RunResult, args: argparse.Namespace, cfg: GimbalConfig, what: str) -> int:
    """Print what the run did, then the plot (``--plot``); exit code of the run. A plot that fails
    now, after the gimbal moved, is a runtime fault (exit 1), never bad input (exit 2)."""
    if show_progress(args):
        sys.stderr.write("\n")
    speed = res.duration / res.wall_time if res.wall_time > 0 else float("nan")
    err = (f"tracking error RMS {res.rms_error_deg:.2f}°, max {res.max_error_deg:.2f}°" if res.errors
           else "no tracking samples")
    missed = f", {res.missed_reads} missed reads" if res.missed_reads else ""
    print(f"{what}: {res.stopped_by} after {res.duration:.2f} s ({res.cycles} cycles, {res.overruns} overruns"
          f"{missed}, {speed:.1f}× real time); {err}", flush=True)
    if args.record:
        print(f"recording: {args.record}", flush=True)
    if args.plot:
        try:
            out = plot_recording(read_recording(args.record), args.plot,
                                 limits_deg_s=[math.degrees(j.max_velocity) for j in cfg.joints],
                                 title=what)
        except (GimbalError, OSError, ValueError) as e:
            raise GimbalError(f"--plot {args.plot}: the run is done, the plot failed: {e}") from e
        print(f"plot: {out}")
    return {"interrupt": 130, "terminated": 143}.get(res.stopped_by, 0)


# --------------------------------------------------------------------------- play

def cmd_play(args: argparse.Namespace) -> int:
    """Check a trajectory, then play it (or only print the check with ``--check-only``)."""
    from ..trajectory import read_trajectory

    cfg, gimbal, url = _load(args)
    _check_outputs(args, cfg, {"the trajectory": args.trajectory})
    if not (math.isfinite(args.rate_scale) and 0.01 <= args.rate_scale <= 100):
        raise InputError(f"--rate-scale: expected 0.01 to 100, got {args.rate_scale}")
    traj = read_trajectory(args.trajectory, euler=args.euler, degrees=args.degrees)
    options = controller_options(args)        # validate the loop options before any work
    if not (0.0 <= args.start_at <= traj.duration):
        raise InputError(f"--start-at: expected 0 to {traj.duration:.3f} s (the trajectory's duration), "
                         f"got {args.start_at}")
    rate = args.rate or cfg.bus.rate_hz
    rep = check_playback(gimbal, traj, rate, args.rate_scale, args.trajectory, args.winding)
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
        source, r = retimed_source(gimbal, spline, traj.start, traj.duration, rate, scale=s)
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

    _check_outputs(args, cfg, {})
    options = controller_options(args)
    _check_move(duration, max_speed_deg)
    rate = args.rate or cfg.bus.rate_hz
    with _controller(args, cfg, gimbal, url, options, {"command": what, "bus": url}) as ctl:
        q = ctl.bus.read_state().positions
        if direction is not None:
            target = look_at(direction, gimbal.fk_quat_scalar(q))
        assert target is not None
        source, note = point_source(gimbal, q, target, rate, duration, max_speed_deg)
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
    _check_outputs(args, cfg, {})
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

#: the longest live line read, bytes (a target is under 200): a longer line or datagram is skipped
#: without being kept whole or quoted
MAX_LINE = MAX_LINE_BYTES     # the live-line parser refuses longer lines anyway
#: lines parsed per wakeup of a reader at most: the newest of a burst (older ones are superseded:
#: only the latest target counts), so a flood cannot keep the reader busy
BURST_LINES = 8
#: the pause of a reader after a wakeup that found input: the control loop gets the interpreter
#: lock whenever it needs it, whatever the rate of the input (a flood is read in batches)
READER_PAUSE_S = 0.002
#: drained per wakeup at most: stdin bytes, UDP datagrams
DRAIN_BYTES = 1 << 18
DRAIN_DATAGRAMS = 256
#: warnings printed in full before they are counted; then one line per interval with the count
WARN_FIRST = 10
WARN_INTERVAL_S = 1.0
#: the longest warning printed, characters
WARN_CHARS = 300

_Report = Callable[[str], None]


class _Warnings:
    """Rate-limited warnings from any thread: the first ``first`` in full, then one line per
    ``interval`` s saying how many more there were (and the latest); :meth:`flush` says the rest."""

    def __init__(self, write: Callable[[str], None], first: int = WARN_FIRST, interval: float = WARN_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic):
        self._write, self._first, self._interval, self._clock = write, first, interval, clock
        self._lock = threading.Lock()
        self.count = 0              # every warning, printed or not
        self._held = 0              # counted, not printed yet
        self._latest = ""
        self._since = 0.0

    def __call__(self, msg: str) -> None:
        if len(msg) > WARN_CHARS:
            msg = msg[:WARN_CHARS - 1] + "…"
        with self._lock:
            self.count += 1
            if self.count <= self._first:
                self._write(f"gimbalctl: warning: {msg}")
                if self.count == self._first:
                    self._since = self._clock()
                return
            self._held += 1
            self._latest = msg
            if self._clock() - self._since >= self._interval:
                self._say()

    def _say(self) -> None:
        if self._held:
            self._write(f"gimbalctl: warning: {self._held} more warning{'s' if self._held > 1 else ''} "
                        f"(repeated warnings are counted, not printed); the latest: {self._latest}")
        self._held = 0
        self._since = self._clock()

    def flush(self) -> None:
        """Say how many warnings are still held back."""
        with self._lock:
            self._say()


def _offer(live: LiveTarget, report: _Report, line: bytes | str, current: Callable[[], Any], where: str) -> bool:
    """Parse one live line and offer it to ``live``: True if it became the target. A line that is
    malformed, unreachable or makes the parser fail in any way is reported and skipped."""
    from ..targets import parse_json_target

    try:
        text = line.decode("utf-8", "replace") if isinstance(line, bytes) else line
        live.set(parse_json_target(text, current()), where)
        return True
    except UnreachableError as e:
        report(f"{where}: unreachable target: {e} (ignored)")
    except InputError as e:
        report(f"{where}: {e} (skipped)")
    except Exception as e:          # noqa: BLE001 — one line must never end the reader
        report(f"{where}: cannot read this line: {type(e).__name__}: {e} (skipped)")
    return False


#: one line read: (where it came from, for messages; its bytes, or None: longer than MAX_LINE)
_Line = tuple[str, bytes | None]


class _Batch:
    """The lines of one wakeup of a reader: the newest ``keep`` non-empty ones, oldest first;
    :attr:`skipped` counts the older ones, never looked at."""

    def __init__(self, keep: int = BURST_LINES):
        self.keep = keep
        self.lines: list[_Line] = []
        self.skipped = 0

    def add(self, where: str, line: bytes | None) -> None:
        self.lines.append((where, line))
        if len(self.lines) > 2 * self.keep:
            self._trim()

    def skip(self, n: int) -> None:
        self.skipped += n

    def _trim(self) -> None:
        drop = len(self.lines) - self.keep
        if drop > 0:
            self.skipped += drop
            del self.lines[:drop]

    def parse(self, live: LiveTarget, report: _Report, current: Callable[[], Any]) -> int:
        """Offer the lines to ``live``; returns how many lines were superseded unparsed.

        Every line in order when none was skipped (each one reported if refused); in a flood (lines
        skipped) only the newest that is a target: from the newest back, until one is accepted."""
        self._trim()
        flood = self.skipped > 0
        order = range(len(self.lines) - 1, -1, -1) if flood else range(len(self.lines))
        for k in order:
            where, line = self.lines[k]
            if line is None:
                report(f"{where}: line longer than {MAX_LINE} bytes (skipped)")
            elif _offer(live, report, line, current, where) and flood:
                return self.skipped + k
        return self.skipped


class _Stream:
    """Splits a byte stream into numbered lines (``stdin:N``), keeping at most :data:`MAX_LINE`
    bytes of a line: a longer one is skipped, never kept whole."""

    def __init__(self, name: str = "stdin", cap: int = MAX_LINE):
        self.name, self.cap = name, cap
        self.n = 0                          # lines so far (the number of the last complete one)
        self._tail = bytearray()            # the line not ended yet
        self._long = False                  # ... is longer than the cap (its bytes are dropped)

    def _add_tail(self, data: bytes) -> None:
        if not self._long:
            self._tail += data
            if len(self._tail) > self.cap:
                self._tail.clear()
                self._long = True

    def _end_tail(self, batch: _Batch) -> None:
        self.n += 1
        if self._long:
            batch.add(f"{self.name}:{self.n}", None)
        elif self._tail.strip():
            batch.add(f"{self.name}:{self.n}", bytes(self._tail))
        self._tail.clear()
        self._long = False

    def feed(self, data: bytes, batch: _Batch) -> None:
        """Bytes read; the lines they complete go to ``batch``; ``b""`` (end of input) ends the last line."""
        if not data:
            if self._tail or self._long:
                self._end_tail(batch)
            return
        parts = data.split(b"\n")
        self._add_tail(parts[0])
        if len(parts) == 1:
            return
        self._end_tail(batch)
        whole = parts[1:-1]
        if len(whole) > batch.keep:       # only the newest can be parsed: skip the others unseen
            skip = len(whole) - batch.keep
            batch.skip(skip - whole[:skip].count(b""))
            self.n += skip
            whole = whole[skip:]
        for line in whole:
            self.n += 1
            if line.strip():
                batch.add(f"{self.name}:{self.n}", line if len(line) <= self.cap else None)
        self._add_tail(parts[-1])


@dataclass
class _Counts:
    """What the readers did, for the closing line: lines superseded unparsed by newer ones."""

    superseded: int = 0


def _readable(fd: Any) -> bool:
    """Whether ``fd`` (a descriptor or socket) has input now; False where that cannot be known."""
    try:
        return bool(select.select([fd], [], [], 0)[0])
    except (OSError, ValueError):
        return False


def _reader_stdin(live: LiveTarget, report: _Report, current: Callable[[], Any], fd: int,
                  counts: _Counts | None = None) -> None:
    """Read JSON lines from the descriptor ``fd`` until end of input, then close ``live``.

    Per wakeup: what is there (up to :data:`DRAIN_BYTES`), of which at most :data:`BURST_LINES`
    (the newest) are parsed (:meth:`_Batch.parse`); then a pause (:data:`READER_PAUSE_S`): a flood
    is read in batches and cannot starve the control loop of the interpreter lock."""
    counts = counts if counts is not None else _Counts()
    stream = _Stream()
    try:
        while True:
            batch = _Batch()
            try:
                data = os.read(fd, 65536)
            except InterruptedError:
                continue
            except OSError as e:
                report(f"stdin: cannot read: {e.strerror or e} (input ends here)")
                data = b""
            got = len(data)
            while data and got < DRAIN_BYTES and _readable(fd):
                stream.feed(data, batch)
                data = os.read(fd, 65536)
                got += len(data)
            stream.feed(data, batch)
            counts.superseded += batch.parse(live, report, current)
            if not data:
                return
            time.sleep(READER_PAUSE_S)
    finally:
        live.close()


def _reader_udp(sock: socket.socket, live: LiveTarget, report: _Report, current: Callable[[], Any],
                stop: threading.Event, counts: _Counts | None = None) -> None:
    """Read JSON lines from UDP datagrams until ``stop``.

    Per wakeup: the datagrams there (up to :data:`DRAIN_DATAGRAMS`), of which only the newest are
    kept and parsed, as for stdin; a datagram over :data:`MAX_LINE` bytes is dropped and reported."""
    counts = counts if counts is not None else _Counts()
    buf = bytearray(65536)
    view = memoryview(buf)
    sock.setblocking(False)
    n = 0
    while not stop.is_set():
        try:
            if not select.select([sock], [], [], 0.1)[0]:
                continue
        except (OSError, ValueError):
            return              # closed
        recent: deque[tuple[int, Any, bytes]] = deque(maxlen=BURST_LINES)
        older = 0                   # datagrams pushed out of `recent` by newer ones: never parsed
        for _ in range(DRAIN_DATAGRAMS):
            try:
                size, peer = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                return
            n += 1
            if size > MAX_LINE:
                report(f"udp {peer[0]}:{peer[1]} datagram {n}: {size} bytes, longer than {MAX_LINE} bytes "
                       "(dropped)")
            else:
                older += len(recent) == BURST_LINES
                recent.append((n, peer, bytes(view[:size])))
        batch = _Batch()
        batch.skip(older)
        for d, peer, data in recent:
            parts = [p for p in data.split(b"\n") if p.strip()]
            for i, line in enumerate(parts, start=1):
                batch.add(f"udp {peer[0]}:{peer[1]} datagram {d}" + (f" line {i}" if len(parts) > 1 else ""), line)
        counts.superseded += batch.parse(live, report, current)
        time.sleep(READER_PAUSE_S)


def _udp_address(spec: str, allow_remote: bool) -> tuple[str, int]:
    """``HOST:PORT``, ``[IPV6]:PORT`` (e.g. ``[::1]:5005``) or ``PORT`` (on 127.0.0.1) → (host, port);
    a host other than loopback is refused unless ``allow_remote``."""
    host, port_s = "127.0.0.1", spec
    if spec.startswith("["):
        host, sep, port_s = spec[1:].partition("]:")
        if not sep:
            raise InputError(f"--udp: expected [IPV6]:PORT, e.g. [::1]:5005, got {spec!r}")
    elif ":" in spec:
        host, _, port_s = spec.rpartition(":")
        host = host or "127.0.0.1"
    try:
        port = int(port_s)
        if not 0 < port < 65536:
            raise ValueError
    except ValueError:
        raise InputError(f"--udp: expected HOST:PORT with a port 1-65535, got {spec!r}") from None
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback and not allow_remote:
        raise InputError(f"--udp: {host} is not loopback; pass --allow-remote to listen there")
    return host, port


def _udp_socket(spec: str, allow_remote: bool) -> socket.socket:
    """A UDP socket bound to the address of ``--udp`` (see :func:`_udp_address`)."""
    host, port = _udp_address(spec, allow_remote)
    s = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        raise InputError(f"--udp: cannot listen on {host}:{port}: {e.strerror}") from None
    return s


def cmd_track(args: argparse.Namespace) -> int:
    """Follow JSON targets from stdin or UDP until EOF, ``--max-time`` or Ctrl-C."""
    cfg, gimbal, url = _load(args)
    _check_outputs(args, cfg, {})
    if not (0.01 <= args.timeout <= 60):
        raise InputError(f"--timeout: expected 0.01 to 60 s, got {args.timeout}")
    if not args.max_time > 0:
        raise InputError(f"--max-time: expected a positive number of seconds, got {args.max_time}")
    options = controller_options(args)
    options.progress = None
    # reachability is judged as each line arrives, so a refused line never displaces the last good target
    live = LiveTarget(accept=lambda q: gimbal.solve_quat(q))
    sock = _udp_socket(args.udp, args.allow_remote) if args.udp else None
    fd = -1
    if sock is None:
        try:
            fd = sys.stdin.fileno()
        except (AttributeError, OSError, ValueError):
            raise InputError("--stdin: standard input cannot be read here (closed, or not a file)") from None
    stop = threading.Event()
    report = _Warnings(lambda text: print(text, file=sys.stderr, flush=True))
    counts = _Counts()

    try:
        with _controller(args, cfg, gimbal, url, options, {"command": "track", "bus": url}) as ctl:
            current = lambda: gimbal.fk_quat_scalar(tuple(ctl.q_cmd))  # noqa: E731
            if sock is not None:
                th = threading.Thread(target=_reader_udp, args=(sock, live, report, current, stop, counts),
                                      daemon=True)
                host, port = sock.getsockname()[:2]
                print(f"listening on udp {f'[{host}]' if ':' in host else host}:{port}", file=sys.stderr,
                      flush=True)
            else:
                th = threading.Thread(target=_reader_stdin,
                                      args=(live, report, current, fd, counts), daemon=True)
            th.start()
            res = track(ctl, live, timeout=args.timeout, max_time=args.max_time,
                        on_unreachable=lambda e, where: report(f"{where}: unreachable target: {e} (ignored)"))
    finally:
        stop.set()
        if sock is not None:
            sock.close()
        report.flush()
    skipped = (f"; {counts.superseded} lines superseded unparsed by newer ones (input faster than the loop)"
               if counts.superseded else "")
    print(f"track: {live.received} targets received{skipped}", file=sys.stderr)
    return _summary(res, args, cfg, "track")


# --------------------------------------------------------------------------- plot

def cmd_plot(args: argparse.Namespace) -> int:
    """Plot a recording; ``--config`` adds the joint velocity limits."""
    cfg = config_of(args) if args.config is not None else None
    check_outputs({"--output": args.output}, {"the recording": args.recording,
                                              "the config": cfg.source if cfg else None})
    rec = read_recording(args.recording)
    limits = None
    if cfg is not None:
        limits = [math.degrees(j.max_velocity) for j in cfg.joints]
    out = plot_recording(rec, args.output, limits_deg_s=limits, title=str(args.recording))
    print(f"plot: {out}")
    return 0
