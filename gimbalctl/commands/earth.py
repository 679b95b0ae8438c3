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
from dataclasses import dataclass
from typing import Any, Callable, Mapping
from urllib.parse import quote

from ..bus import parse_bus_url
from ..errors import InputError

__all__ = ["add_base_options", "add_stabilise_options", "EarthSetup", "earth_setup", "with_base", "BASE_PREFIX",
           "base_reading", "base_query", "reading_from_query", "read_base_file"]


#: the prefix of the base file's reading options (``--base-duplicates`` …; URL ``base_duplicates=`` …)
BASE_PREFIX = "base-"

_BASE_HELPS = {
    "in-euler": "Euler sequence of the base file's angle columns (e.g. an attitude log's yaw,pitch,roll), when it "
                "has no '# euler:' line",
    "in-units": "unit of the base file's angle columns without a _deg/_rad suffix",
    "time-unit": "unit of the base file's times where the file does not say it (default: s; EuRoC and rostopic "
                 "CSV: ns)",
    "duplicates": "base samples whose time does not increase: refuse (default), drop (keep the first), last (keep "
                  "the last), mean (average them)",
    "max-gap": "an interval longer than S seconds between base samples is a gap, crossed as --base-gaps says",
    "norm-tol": "normalise the base file's quaternions whose norm is within TOL of 1 (default 0.001); refuse others",
    "topic": "a ROS 2 bag (.mcap) as the base file: the topic of the base's poses (default: the only one)",
    "pose-frame": "the body frame of the base file's attitudes: flu (x forward, y left, z up; default; payload is "
                  "the same) or frd (x forward, y right, z down: an autopilot's, MAVLink's)",
    "pose-world": "the world frame of the base file's attitudes: nwu (default), ned (an autopilot's, MAVLink's) "
                  "or enu (ROS)",
}
_BASE_TITLE = "the base-motion file (--base FILE): how it is read"
#: why the base file takes no --relative, --end-at, --smooth, --ease (said in --base's help)
_ABSOLUTE = ("its attitudes are absolute (q_EB: the mount in the earth frame, NWU/FLU unless --base-pose-world/"
             "--base-pose-frame say otherwise), so it takes no --relative (re-zeroing would make a tilted base "
             "look level: the horizon held wrong) and no --end-at/--smooth/--ease (they would change the base's "
             "motion or clock)")


def add_base_options(p: argparse.ArgumentParser, required: bool = True) -> None:
    """``--base FILE | --base-udp HOST:PORT | --base-stdin`` (+ ``--allow-remote``), and the base file's
    reading options ``--base-time-unit``, ``--base-duplicates`` … (:func:`.options.add_file_options`
    with :data:`BASE_PREFIX`; read by :func:`base_reading`)."""
    from .options import add_file_options

    src = p.add_mutually_exclusive_group(required=required)
    src.add_argument("--base", metavar="FILE", help="base-motion file (any trajectory format, read as the "
                     "--base-time-unit, --base-duplicates … options say; " + _ABSOLUTE + "): on sim:// it moves "
                     "the simulated base, whose IMU feeds the controller (IMU settings: --bus "
                     "'sim://?imu_latency=0.005&imu_rate=200&imu_noise=0.0005&gyro_noise=0.01')")
    src.add_argument("--base-udp", metavar="HOST:PORT", help="base attitude as JSON lines on UDP "
                     '{"t": s, "q": [w,x,y,z], "w": [wx,wy,wz]} (default host 127.0.0.1)')
    src.add_argument("--base-stdin", action="store_true", help="base attitude as JSON lines on standard input")
    if not any("--allow-remote" in a.option_strings for a in p._actions):
        p.add_argument("--allow-remote", action="store_true", help="allow UDP on an address other than loopback")
    add_file_options(p, prefix=BASE_PREFIX, title=_BASE_TITLE, helps=_BASE_HELPS)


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


def with_base(url: str, path: str, reading: Mapping[str, str] | None = None) -> str:
    """``sim://…`` with ``base=PATH`` and the base file's reading options ``reading`` (URL form,
    :func:`base_query`) added to its query (refused when it names a base or a base file's reading
    option already)."""
    _, _, query = parse_bus_url(url)
    if "base" in query:
        raise InputError(f"--base {path}: the bus URL {url!r} names a base already (base={query['base']})")
    given = sorted(k for k in query if k.startswith("base_"))
    if given:
        raise InputError(f"--base {path}: the bus URL {url!r} has {given[0]}={query[given[0]]}: give the base "
                         f"file's reading options as --{given[0].replace('_', '-')} …")
    sep = "&" if "?" in url else "?"
    more = "".join(f"&{k}={quote(v, safe='/')}" for k, v in (reading or {}).items())
    return f"{url}{sep}base={quote(path, safe='/')}{more}"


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
    query = base_query(args)
    if args.base is not None:
        from .options import say_reading
        if scheme == "sim":
            url = with_base(url, args.base, query)      # the simulator reads the file as the CLI does
        traj = read_base_file(args.base, base_reading(args))
        say_reading(traj, args.base)
        duration = traj.duration
        if scheme != "sim":
            from ..base_sources import FileBase
            base = FileBase(traj, source=args.base)
    else:
        refuse_base_reading(query)
        from ..base_sources import LineBase, open_line_reader
        base = LineBase(degrees=getattr(args, "degrees", False))
        start = open_line_reader(base, udp=args.base_udp, allow_remote=args.allow_remote, say=say,
                                 option="--base-udp")
    from ..stabilise import StabiliseStats
    truth = ("true, from the simulator" if scheme == "sim" and base is None
             else "estimated from base attitude and joints")
    return EarthSetup(url, base, duration, opts, modes, start, truth, StabiliseStats())


def refuse_base_reading(query: dict[str, str]) -> None:
    """The base file's reading options given (:func:`base_query`) without a base file: refused."""
    if query:
        first = next(iter(query))
        raise InputError(f"--{first.replace('_', '-')}: only with --base FILE (the reading options of a "
                         "base-motion file)")


def base_reading(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments of :func:`gimbalctl.trajectory.read_trajectory` for the base file, from
    its ``--base-*`` reading options (:func:`.options.file_reading` with :data:`BASE_PREFIX`; a bad
    value is refused naming the ``--base-`` option)."""
    from .options import file_reading
    return file_reading(args, prefix=BASE_PREFIX)


def _reading_dests() -> dict[str, Any]:
    """``{dest: default}`` of the base file's reading options (``base_duplicates: "refuse"`` …)."""
    from .options import add_file_options
    p = argparse.ArgumentParser(add_help=False)
    add_file_options(p, prefix=BASE_PREFIX)
    return vars(p.parse_args([]))


def base_query(args: argparse.Namespace) -> dict[str, str]:
    """The base file's reading options given (not their defaults) as ``sim://`` URL options, e.g.
    ``{"base_duplicates": "mean", "base_max_gap": "0.5"}``: what ``sim://?base=FILE`` reads the file
    with (:func:`reading_from_query`)."""
    out = {}
    for dest, default in _reading_dests().items():
        v = getattr(args, dest, default)
        if v is not None and v != default:
            out[dest] = repr(v) if isinstance(v, float) else str(v)
    return out


class _Refusing(argparse.ArgumentParser):
    """A parser whose errors are InputError (not an exit)."""

    def error(self, message: str) -> Any:      # type: ignore[override]
        raise InputError(message)


def reading_from_query(query: Mapping[str, str], where: str = "sim://") -> dict[str, Any]:
    """The read_trajectory keyword arguments of the base file's reading options in URL form
    (``{"base_duplicates": "mean", …}``, as :func:`base_query` writes them): parsed by the same
    declaration and mapping as ``--base-duplicates mean`` …; errors name the URL option."""
    from .options import file_reading

    dests = _reading_dests()
    unknown = sorted(set(query) - set(dests))
    if unknown:
        raise InputError(f"{where} option {unknown[0]}: not a base file's reading option; known: "
                         f"{', '.join(sorted(dests))}")
    from .options import add_file_options
    p = _Refusing(add_help=False)
    add_file_options(p, prefix=BASE_PREFIX)
    argv = [f"--{k.replace('_', '-')}={v}" for k, v in query.items()]
    try:
        return file_reading(p.parse_args(argv), prefix=BASE_PREFIX)
    except InputError as e:
        raise InputError(f"{where} option {_url_spelling(str(e))}") from None


_PREFIXED = re.compile(r"(?:argument )?--" + re.escape(BASE_PREFIX) + r"([a-z-]+)(?:[ =]([^\s);,:]+))?")


def _url_spelling(text: str) -> str:
    """``--base-duplicates drop|last|mean`` → ``base_duplicates=drop|last|mean`` (a refusal for a URL user)."""
    return _PREFIXED.sub(lambda m: f"{_dest_of(m.group(1))}={m.group(2) or '…'}", text)


def _dest_of(name: str) -> str:
    return (BASE_PREFIX + name).replace("-", "_")


def read_base_file(path: str, reading: Mapping[str, Any] | None = None, url: bool = False) -> Any:
    """The base-motion file ``path`` as a Trajectory (its orientations ``q_EB``), read with ``reading``
    (:func:`base_reading`; None: as a trajectory file by default). A refusal naming a reading option
    names the base file's: ``--base-duplicates`` (``base_duplicates=`` with ``url``, for
    ``sim://?base=``), with the file and line; so do its warnings and notes."""
    from ..errors import TrajectoryError
    from ..trajectory import read_trajectory
    from .options import prefixed

    try:
        traj = read_trajectory(path, **(reading or {}))
    except InputError as e:
        if type(e) not in (InputError, TrajectoryError):
            raise
        text = prefixed(getattr(e, "message", str(e)) if type(e) is TrajectoryError else str(e), BASE_PREFIX)
        if url:
            text = _url_spelling(text)
        if type(e) is TrajectoryError:
            raise TrajectoryError(text, file=e.file, line=e.line) from None   # type: ignore[attr-defined]
        raise InputError(text) from None
    spell = _url_spelling if url else (lambda text: text)
    traj.warnings = tuple(spell(prefixed(w, BASE_PREFIX)) for w in traj.warnings)   # e.g. "pass --time-unit ns"
    traj.notes = tuple(spell(prefixed(n, BASE_PREFIX)) for n in traj.notes)
    return traj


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
