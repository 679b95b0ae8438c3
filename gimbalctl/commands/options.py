"""The options several sub-commands share: declaring them, and turning their values into objects.

Declaring: :func:`add_config_option` (``--config``), :func:`add_bus_option` (``--bus``),
:func:`add_file_options` (how a trajectory file is read), :func:`add_moving_options` (every
command that moves the gimbal, with the live view's ``--view*``). Reading: :func:`config_of` (only
the config), :func:`bus_url`, :func:`controller_options`, :func:`view_options`. Where both the config
and the :class:`Gimbal` are needed, commands call :func:`gimbalctl.kinematics.load_gimbal` with
``args.config``. Outputs: :func:`check_outputs` refuses, before anything is created or moved, an
output that is an input or cannot be written where it is asked.
"""
from __future__ import annotations

import argparse
import os
import re
import sys
from typing import Any, Mapping

from ..bus import default_bus
from ..config import GimbalConfig
from ..controller import ControllerOptions, print_progress
from ..realtime import DEFAULT_PRIORITY, MAX_PRIORITY
from ..errors import InputError
from ..kinematics import load_gimbal
from ..servo_model import servo_model_of
from ..view import DEFAULT_PORT, ViewOptions, view_settings

__all__ = ["NOT_PLAYABLE", "MIN_RATE", "add_config_option", "add_bus_option", "add_file_options", "file_reading", "PREFIXED_READING", "prefixed", "say_reading", "add_moving_options",
           "config_of", "lead_warning", "bus_url", "show_progress", "controller_options", "view_options", "check_outputs", "lead_option"]

NOT_PLAYABLE = 3   # exit code of `check` and `play --check-only` for a trajectory that is not playable
#                    as it is (2 stays bad input: a malformed file or option)
MIN_RATE = 10.0    # Hz: below this the goals become a staircase the servos chase at full speed
MAX_RATE = 2000.0  # Hz

_BUS_HELP = ("servo bus: sim:// (the simulator) or dxl:///dev/ttyUSB0?baud=4000000 "
             "(default: $GIMBALCTL_BUS, else the config's bus.url, sim://)")


# --------------------------------------------------------------------------- declaring

def add_config_option(p: argparse.ArgumentParser, help: str | None = None) -> None:
    """``--config/-c C``: a TOML path or the name of a shipped config."""
    p.add_argument("--config", "-c", metavar="C", default=None,
                   help=help or "gimbal config: a TOML path or a shipped config name (default: yaw-pitch-roll)")


def add_bus_option(p: argparse.ArgumentParser, help: str = "servo bus (default: $GIMBALCTL_BUS, else the config's)",
                   metavar: str | None = "URL") -> None:
    """``--bus URL``: the servo bus; None (the default) means ``$GIMBALCTL_BUS``, else the config's
    ``[bus] url`` (:func:`bus_url`)."""
    p.add_argument("--bus", metavar=metavar, default=None, help=help)


def add_file_options(p: argparse.ArgumentParser, *, winding: bool = True, aliases: bool = True,
                     prefix: str = "", title: str | None = None, helps: Mapping[str, str] | None = None) -> None:
    """How to read a trajectory file, spelled the same in every command that reads one:
    ``--in-euler SEQ`` (the sequence of its angle columns), ``--in-units deg|rad`` (the unit of its
    angle columns without a ``_deg``/``_rad`` suffix) and ``--winding``. ``aliases``: the older
    spellings ``--euler`` and ``--degrees`` too (not in ``convert``, where they name the output).

    ``prefix`` (e.g. ``"base-"``): the same options for a second file of a command, spelled
    ``--base-in-euler``, ``--base-time-unit`` … (dest ``base_in_euler`` …; read by
    ``file_reading(args, prefix)``): only :data:`PREFIXED_READING` (the columns, cleaning and
    frames; no aliases, no ``--winding``, none of the playback options), in a group ``title``
    (unless ``p`` is a group);
    ``helps`` replaces the help of an option (by its unprefixed name, e.g. ``"pose-frame"``)."""
    o = _spelling(prefix)
    h = dict(helps or {})
    if prefix:
        aliases = winding = False
        if not isinstance(p, argparse._ArgumentGroup):      # a group already: no nesting (deprecated)
            p = p.add_argument_group(title or f"the {prefix.rstrip('-')} file (read, clean, frames)")  # type: ignore[assignment]
    p.add_argument(o("in-euler"), *(("--euler",) if aliases else ()), dest=_dest(prefix, "in_euler"), metavar="SEQ",
                   default=None, help=h.get("in-euler", "Euler sequence of the file's angle columns, when it has no "
                                        "'# euler:' line" + (" (--euler: the older spelling)" if aliases else "")))
    p.add_argument(o("in-units"), dest=_dest(prefix, "in_units"), choices=("deg", "rad"), default=None,
                   help=h.get("in-units", "unit of the file's angle columns without a _deg/_rad suffix"
                              + (" (--degrees: the older spelling of --in-units deg)" if aliases else "")))
    if aliases:
        p.add_argument("--degrees", dest="in_units", action="store_const", const="deg", help=argparse.SUPPRESS)
    if winding:
        p.add_argument("--winding", choices=("short", "follow"), default="short",
                       help="turns over 180° between keyframes: the short way (default) or the way the "
                            "keyframes wind (e.g. Euler yaw 0, 270)")
    _add_recorded_options(p, prefix, h)


#: the reading options ``add_file_options(prefix=…)`` declares (unprefixed names): how the file's
#: columns, times and quaternions are read and cleaned, and its frames
PREFIXED_READING = ("in-euler", "in-units", "time-unit", "duplicates", "max-gap", "gaps", "norm-tol", "topic",
                    "pose-frame", "pose-world")
_PREFIXABLE = re.compile(r"(?<![\w-])--(" + "|".join(PREFIXED_READING) + r")\b")


def _spelling(prefix: str) -> Any:
    """``name → "--{prefix}{name}"``."""
    return lambda name: f"--{prefix}{name}"


def _dest(prefix: str, name: str) -> str:
    """The attribute of option ``name`` (``in_euler``) under ``prefix`` (``base_in_euler``)."""
    return prefix.replace("-", "_") + name


def prefixed(text: str, prefix: str) -> str:
    """``text`` (a refusal of the readers, which name the unprefixed options) with the reading options
    it names spelled with ``prefix``: ``--duplicates drop`` → ``--base-duplicates drop``."""
    return _PREFIXABLE.sub(lambda m: f"--{prefix}{m.group(1)}", text) if prefix else text


def _priority_arg(text: str) -> int:
    """``--realtime PRIO``: 0 (off) or 1..99."""
    try:
        prio = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a priority 0 (off) or 1..99, got {text!r}") from None
    if not 0 <= prio <= MAX_PRIORITY:
        raise argparse.ArgumentTypeError(f"expected a priority 0 (off) or 1..99, got {prio}")
    return prio


def _smooth_arg(text: str) -> float:
    """``--smooth DEG`` (``0.3`` or ``0.3deg``) → degrees."""
    s = text.strip().lower().removesuffix("deg").removesuffix("°").strip()
    try:
        return float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a tolerance in degrees (e.g. 0.3 or 0.3deg), got {text!r}") from None


def _add_recorded_options(p: argparse.ArgumentParser, prefix: str = "", helps: Mapping[str, str] | None = None) -> None:
    """The options for recorded motion (:mod:`gimbalctl.trajectory.clean`, :mod:`~.recorded`); with
    ``prefix``, only the reading ones (:data:`PREFIXED_READING`), in ``p`` (a group already)."""
    from ..trajectory.clean import DUPLICATES, GAPS, TIME_UNITS
    from ..trajectory.recorded import POSE_FRAMES, POSE_WORLDS, RELATIVE

    o, h = _spelling(prefix), dict(helps or {})
    g = p if prefix else p.add_argument_group("recorded motion (read, clean, frames, smoothing)")
    g.add_argument(o("time-unit"), dest=_dest(prefix, "time_unit"), choices=tuple(TIME_UNITS), default=None,
                   help=h.get("time-unit", "unit of the file's times where the file does not say it (default: s; "
                                           "EuRoC and rostopic CSV: ns)"))
    g.add_argument(o("duplicates"), dest=_dest(prefix, "duplicates"), choices=DUPLICATES, default="refuse",
                   help=h.get("duplicates", "samples whose time does not increase: refuse (default), drop (keep "
                                            "the first), last (keep the last), mean (average them)"))
    g.add_argument(o("max-gap"), dest=_dest(prefix, "max_gap"), type=float, default=None, metavar="S",
                   help=h.get("max-gap", f"an interval longer than S seconds between samples is a gap, crossed "
                                         f"as {o('gaps')} says"))
    g.add_argument(o("gaps"), dest=_dest(prefix, "gaps"), choices=GAPS, default="refuse",
                   help=h.get("gaps", f"with {o('max-gap')}: refuse (default), bridge by the geodesic, or hold "
                                      f"then turn"))
    g.add_argument(o("norm-tol"), dest=_dest(prefix, "norm_tol"), type=float, default=None, metavar="TOL",
                   help=h.get("norm-tol", "normalise quaternions whose norm is within TOL of 1 (default 0.001); "
                                          "refuse others"))
    g.add_argument(o("topic"), dest=_dest(prefix, "topic"), default=None, metavar="NAME",
                   help=h.get("topic", "a ROS 2 bag (.mcap): the topic of poses to read (default: the only one)"))
    g.add_argument(o("pose-frame"), dest=_dest(prefix, "pose_frame"), choices=POSE_FRAMES, default="payload",
                   help=h.get("pose-frame", "the camera frame of the file's poses: payload/flu (x forward, "
                                            "default), optical (z forward, x right, y down: RGB-D, SLAM, ROS "
                                            "*_optical) or frd"))
    g.add_argument(o("pose-world"), dest=_dest(prefix, "pose_world"), choices=POSE_WORLDS, default="nwu",
                   help=h.get("pose-world", "the world frame of the file's poses (default nwu; ned, enu)"))
    if prefix:
        return
    g.add_argument("--relative", nargs="?", const="first", choices=RELATIVE, default=None,
                   help="first: the first pose becomes --relative-to (the config's home) and the motion is "
                        "played relative to it; heading: only the first pose's heading is removed (its view's direction on "
                        "the horizon; looking straight down or up: its image top's), tilt kept")
    g.add_argument("--relative-to", default=None, metavar="NAME|W,X,Y,Z",
                   help="with --relative first: a config orientation name (default home) or a quaternion")
    g.add_argument("--smooth", type=_smooth_arg, default=None, metavar="DEG",
                   help="fit a C2 spline through far fewer knots within DEG of every sample (e.g. 0.3): "
                        "recorded jitter then plays at its own speed; the deviation is reported")
    g.add_argument("--ease", type=float, default=None, metavar="S",
                   help="a recording that starts or ends moving starts/ends at rest over S s (automatic "
                        "with --smooth; 0: off)")
    g.add_argument("--end-at", type=float, default=None, metavar="T",
                   help="use the file up to T s from its first sample")
    g.add_argument("--duration", dest="play_duration", type=float, default=None, metavar="S",
                   help="use S s of the file (from --start-at, if any)")


def _relative_to(args: argparse.Namespace) -> tuple[tuple[float, float, float, float], str]:
    """The orientation ``--relative first`` makes the first pose: ``--relative-to`` (a quaternion or a
    config orientation), else the config's home; identity where a command has no config."""
    from ..targets import parse_quat

    spec = getattr(args, "relative_to", None)
    if spec is not None and "," in spec:
        q = parse_quat(spec, "--relative-to")
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3])), f"({spec})"
    name = spec or "home"
    if not hasattr(args, "config"):
        if spec is not None:
            raise InputError(f"--relative-to {spec}: this command has no config; give a quaternion W,X,Y,Z")
        return (1.0, 0.0, 0.0, 0.0), "identity (the base frame's axes)"
    cfg, gimbal = load_gimbal(args.config)
    o = cfg.orientations.get(name)
    if o is None:
        if spec is None:
            return (1.0, 0.0, 0.0, 0.0), "identity (the config has no home)"
        raise InputError(f"--relative-to {spec}: no [orientations.{spec}] in {cfg.source} "
                         f"(it has: {', '.join(cfg.orientations) or 'none'}); or give W,X,Y,Z")
    q = o.quat if o.quat is not None else gimbal.fk_quat_scalar(o.joints)  # type: ignore[arg-type]
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3])), f"the config's {name}"


def file_reading(args: argparse.Namespace, prefix: str = "") -> dict[str, Any]:
    """The keyword arguments of :func:`gimbalctl.trajectory.read_trajectory` that
    :func:`add_file_options` declares: ``euler`` and ``degrees`` (None: not given), ``clean``
    (:class:`~gimbalctl.trajectory.clean.Cleaning`) and ``prepare``
    (:class:`~gimbalctl.trajectory.recorded.Preparation`; None when nothing is asked). ``prefix``:
    the options ``add_file_options(prefix=…)`` declares (refusals name them so spelled; ``prepare``
    only from ``--PREFIXpose-frame``/``--PREFIXpose-world``)."""
    import math

    from ..trajectory.clean import Cleaning
    from ..trajectory.model import NORM_TOL
    from ..trajectory.recorded import Preparation

    def get(name: str) -> Any:
        return getattr(args, _dest(prefix, name), None)

    units = get("in_units")
    out: dict[str, Any] = {"euler": get("in_euler"),
                           "degrees": None if units is None else units == "deg"}
    if not hasattr(args, _dest(prefix, "duplicates")):
        return out
    try:
        tol = NORM_TOL if get("norm_tol") is None else get("norm_tol")
        out["clean"] = Cleaning(get("time_unit"), get("duplicates"), get("max_gap"), get("gaps"), tol, get("topic"))
        if get("gaps") != "refuse" and get("max_gap") is None:
            raise InputError(f"--gaps {get('gaps')}: needs --max-gap S (how long an interval is a gap)")
        if prefix:
            prep = Preparation(get("pose_frame"), get("pose_world"))
            out["prepare"] = prep if prep.active else None
            return out
    except InputError as e:
        if not prefix:
            raise
        raise InputError(prefixed(str(e), prefix)) from None
    if args.relative_to is not None and args.relative != "first":
        raise InputError("--relative-to: only with --relative first")
    end_at = args.end_at
    if args.play_duration is not None:
        if not (math.isfinite(args.play_duration) and args.play_duration > 0):
            raise InputError(f"--duration: expected a positive number of seconds, got {args.play_duration}")
        if end_at is not None:
            raise InputError("--duration and --end-at: give one")
        end_at = getattr(args, "start_at", 0.0) + args.play_duration
    ref, ref_name = _relative_to(args) if args.relative == "first" else ((1.0, 0.0, 0.0, 0.0), "identity")
    prep = Preparation(args.pose_frame, args.pose_world, args.relative, ref, ref_name, end_at, args.ease,
                       None if args.smooth is None else math.radians(args.smooth))
    out["prepare"] = prep if prep.active else None
    return out


def say_reading(traj: Any, name: str | None = None) -> None:
    """Print on stderr what reading a trajectory did (``traj.notes``: one line each) and its warnings."""
    name = name or str(traj.source or "trajectory")
    for w in getattr(traj, "warnings", ()):
        print(f"gimbalctl: warning: {name}: {w}", file=sys.stderr)
    for n in getattr(traj, "notes", ()):
        print(f"{name}: {n}", file=sys.stderr)


def add_moving_options(p: argparse.ArgumentParser) -> None:
    """The options of every command that moves the gimbal: config, bus, rate, recording, lead, stop."""
    add_config_option(p)
    add_bus_option(p, help=_BUS_HELP)
    p.add_argument("--control-rate", "--rate", dest="rate", type=float, metavar="HZ", default=None,
                   help="control rate in Hz (default: the config's bus.rate_hz); not a playback speed: "
                        "that is play's --rate-scale")
    p.add_argument("--record", metavar="FILE", default=None,
                   help="write a recording of every cycle: CSV, or MCAP when FILE ends in .mcap (gimbalctl[view])")
    p.add_argument("--plot", metavar="PNG", default=None, help="plot the recording (needs --record or makes one)")
    p.add_argument("--lead", default="auto", metavar="auto|off|SECONDS",
                   help="host-side lead that cancels the servo's lag (default auto: from the servo model)")
    p.add_argument("--servo-model", metavar="FILE", default=None,
                   help="servo response model from `gimbalctl identify` for the lead and feedforward "
                        "(default: the config's [gimbal] servo_model, else the datasheet lag)")
    p.add_argument("--correction", choices=("on", "off"), default="off",
                   help="closed-loop correction from the measured joints beside the feedforward (default off)")
    p.add_argument("--stop", choices=("torque_off", "hold", "park"), default=None,
                   help="what to do at the end (default: the config's stop.on_exit)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar (default: when stderr is a terminal)")
    p.add_argument("--realtime", type=_priority_arg, default=None, metavar="PRIO",
                   help=f"run the control loop at real-time priority PRIO (Linux SCHED_FIFO, 1-99; "
                        f"{DEFAULT_PRIORITY} is usual, as in ros2_control; avoid 99, the kernel's own threads' level; "
                        "needs root, CAP_SYS_NICE or an rtprio limit) so that a loaded machine does not make it miss "
                        "periods; only where the loop keeps to real time (not a sim:// run as fast as it can); "
                        "0: off (default: the config's bus.realtime_priority)")
    g = p.add_argument_group("live view (Foxglove WebSocket; needs gimbalctl[view])")
    g.add_argument("--view", action="store_true",
                   help="serve the run live to Foxglove (a sim:// run then keeps to real time)")
    g.add_argument("--view-port", type=int, metavar="PORT", default=None,
                   help=f"port of the view (default {DEFAULT_PORT}; 0: any free port, printed)")
    g.add_argument("--view-host", metavar="HOST", default=None,
                   help="address the view listens on (default 127.0.0.1: this machine only)")
    g.add_argument("--view-allow-remote", action="store_true", help="allow a --view-host other than loopback")
    g.add_argument("--view-wait", action="store_true", help="wait for a Foxglove client before moving")
    g.add_argument("--view-camera", type=float, nargs="?", const=5.0, default=None, metavar="HZ",
                   help="sim:// only: render the payload camera at HZ (default 5) on /gimbal/camera of the view "
                        "and of an MCAP --record")


# --------------------------------------------------------------------------- reading

def config_of(args: argparse.Namespace) -> GimbalConfig:
    """The config ``--config`` names, validated exactly as :func:`load_gimbal` validates it."""
    return load_gimbal(args.config)[0]


def bus_url(args: argparse.Namespace, cfg: GimbalConfig) -> str:
    """``--bus``, else ``$GIMBALCTL_BUS``, else the config's bus URL; an empty ``--bus`` is refused."""
    return default_bus(args.bus, cfg)


def show_progress(args: argparse.Namespace) -> bool:
    """``--progress`` / ``--no-progress``, else whether stderr is a terminal."""
    return args.progress if args.progress is not None else sys.stderr.isatty()


def lead_option(args: argparse.Namespace) -> str | float:
    """``--lead``: ``auto``, ``off`` or a lead time of 0 to 0.5 s, checked."""
    lead: str | float = args.lead
    if lead not in ("auto", "off"):
        try:
            lead = float(lead)
        except ValueError:
            raise InputError(f"--lead: expected auto, off or seconds, got {args.lead!r}") from None
        if not (0.0 <= lead <= 0.5):
            raise InputError(f"--lead: expected 0 to 0.5 s, got {lead}")
    return lead


def controller_options(args: argparse.Namespace, cfg: GimbalConfig | None = None) -> ControllerOptions:
    """The controller options of :func:`add_moving_options` (``--rate``, ``--lead``, ``--stop``,
    ``--progress``, ``--correction``; ``--servo-model``, or the file ``cfg`` names, when ``cfg`` is given), checked."""
    lead = lead_option(args)
    rate = args.rate
    if rate is not None and not (MIN_RATE <= rate <= MAX_RATE):
        hint = ""
        if hasattr(args, "rate_scale") and rate < MIN_RATE:
            # ros2 bag's --rate is a speed factor: say where that is here
            hint = (f"; to play {rate:g}× as fast use --rate-scale {rate:g} (--rate is the control rate, "
                    "as in the config's bus.rate_hz)")
        raise InputError(f"--control-rate (--rate): expected a control rate of {MIN_RATE:g} to "
                         f"{MAX_RATE:g} Hz, got {rate:g}{hint}")
    model = servo_model_of(getattr(args, "servo_model", None), cfg) if cfg is not None else None
    realtime = getattr(args, "realtime", None)
    return ControllerOptions(rate_hz=rate, lead=lead, stop=args.stop, realtime_priority=realtime,
                             progress=print_progress() if show_progress(args) else None,
                             servo_model=model, correction=getattr(args, "correction", "off") == "on")


def lead_warning(args: argparse.Namespace, cfg: GimbalConfig) -> str | None:
    """A warning when ``--lead SECONDS`` is outside the plausible range: more than 3× the lead
    ``auto`` computes from the servo model (the servo's lag plus half a cycle), or less than a third
    of it but not 0; None when it is plausible (or ``auto``/``off``)."""
    from ..controller import servo_lag_time

    if args.lead in ("auto", "off"):
        return None
    lead = float(args.lead)
    rate = args.rate or cfg.bus.rate_hz
    auto = max(servo_lag_time(j.servo) for j in cfg.joints) + 0.5 / rate
    if lead > 3.0 * auto or 0.0 < lead < auto / 3.0:
        return (f"--lead {lead:g} s is {lead / auto:.2g}× the lead that cancels the servos' lag "
                f"({auto * 1000:.0f} ms, what --lead auto uses): expect the goals to "
                f"{'overshoot' if lead > auto else 'lag'} the trajectory (plausible: "
                f"{auto / 3 * 1000:.0f} to {3 * auto * 1000:.0f} ms)")
    return None


def view_options(args: argparse.Namespace) -> ViewOptions | None:
    """``--view`` and its ``--view-*`` options, checked (and foxglove-sdk installed); None without ``--view``."""
    if not getattr(args, "view", False):
        given = [o for o, v in (("--view-port", args.view_port), ("--view-host", args.view_host),
                                ("--view-allow-remote", args.view_allow_remote), ("--view-wait", args.view_wait))
                 if v not in (None, False)]
        if given:
            raise InputError(f"{given[0]}: only with --view")
        return None
    port = DEFAULT_PORT if args.view_port is None else args.view_port
    return view_settings(args.view_host or "127.0.0.1", port, args.view_allow_remote, args.view_wait)


# --------------------------------------------------------------------------- outputs

def _same_file(a: str, b: str) -> bool:
    """Whether the paths ``a`` and ``b`` name one file: the same inode when both exist (so also
    through a hard or symbolic link), else the same resolved path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def _unwritable(path: str) -> str | None:
    """Why ``path`` cannot be written as an output file (None: it can). Creates nothing."""
    if os.path.isdir(path):
        return "is a directory"
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.exists(parent):
        return f"directory {parent} does not exist"
    if not os.path.isdir(parent):
        return f"{parent} is not a directory"
    if os.path.exists(path):
        return None if os.access(path, os.W_OK) else "is not writable (permission denied)"
    return None if os.access(parent, os.W_OK | os.X_OK) else \
        f"cannot create a file in {parent} (permission denied)"


def check_outputs(outputs: Mapping[str, str | None], inputs: Mapping[str, str | None]) -> None:
    """Refuse (InputError) what would destroy data or fail late: an output that is one of the
    ``inputs`` (the same file, not only the same name), two outputs that are one file, an output
    whose directory does not exist or is not writable. Both map what names a path in messages
    (e.g. ``"--record"``, ``"the trajectory"``) to the path; None and ``-`` (standard input or
    output) are skipped. Call it before anything is created, opened for writing or moved."""
    ins = [(what, p) for what, p in inputs.items() if p and p != "-" and os.path.exists(p)]
    seen: list[tuple[str, str]] = []
    for what, out in outputs.items():
        if not out or out == "-":
            continue
        for iwhat, inp in ins:
            if _same_file(out, inp):
                raise InputError(f"{what} {out}: is {iwhat} ({inp}); writing it would overwrite the input "
                                 "(write to another file)")
        for owhat, other in seen:
            if _same_file(out, other):
                raise InputError(f"{what} {out}: is also {owhat}'s file; give each output its own file")
        why = _unwritable(out)
        if why is not None:
            raise InputError(f"{what} {out}: cannot write there: {why}")
        seen.append((what, out))
