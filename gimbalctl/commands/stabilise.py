"""``gimbalctl stabilise``: hold an earth-frame orientation while the base moves.

The base attitude comes from ``--base FILE`` (a base-motion file: on ``sim://`` it moves the simulated
base and reaches the controller through the simulated IMU, ``sim://?base=FILE``; on other buses it is
played on the controller's clock), ``--base-udp HOST:PORT`` or ``--base-stdin`` (JSON lines
``{"t": s, "q": [w,x,y,z], "w": [wx,wy,wz]}``); options shared with the other earth-frame commands:
:mod:`.earth`. The target (``--euler``/``--quat``, earth frame E: NWU) defaults to level with the
base's heading at the start. A one-move session of :meth:`gimbalctl.api.Session.stabilise`; the
summary's error is the payload's earth-frame error (true on ``sim://``, estimated from the base
attitude and the joints elsewhere).
"""
from __future__ import annotations

import argparse
import contextlib
import math
from typing import Any, Callable

from .control import _check_outputs, _load, _one_move, _stderr, _summary
from .earth import (add_base_options, add_stabilise_options, earth_setup, error_coverage, never_on_target,
                    summary_then)
from .options import add_moving_options
from ..errors import GimbalError, InputError


def register(sub: Any) -> None:
    """The ``stabilise`` command."""
    p = sub.add_parser("stabilise", help="hold an earth-frame orientation on a moving base",
                       description="Stabilised pointing: hold an earth-frame orientation (default: level, with "
                                   "the base's heading at the start) while the base moves, until Ctrl-C or "
                                   "--duration. Each cycle the base attitude is predicted to the time the "
                                   "servos get there (its rate and the source's latency, plus the servo lag) "
                                   "and the joints realise R_BP = R_EB⁻¹·R_EP within their limits; beyond "
                                   "them the gimbal saturates gracefully (marked in the recording, counted "
                                   "when a limit holds a joint more than 0.25° off its goal). A base "
                                   "attitude older than --base-timeout holds the last pose; the end of "
                                   "--base-stdin's input ends the run; no base attitude at all: exit 1.")
    add_base_options(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--euler", metavar="SEQ:A,B,C", help="earth-frame target as Euler angles, e.g. ZYX:30,-20,0 "
                   "(radians unless --degrees)")
    g.add_argument("--quat", metavar="W,X,Y,Z", help="earth-frame target quaternion, scalar first")
    p.add_argument("--degrees", action="store_true", help="--euler angles (and JSON base rates) are in degrees")
    p.add_argument("--duration", type=float, default=math.inf, metavar="S", help="stop after S seconds (default: "
                   "until Ctrl-C, the end of a --base file or of --base-stdin's input)")
    add_stabilise_options(p)
    add_moving_options(p)
    p.set_defaults(func=cmd_stabilise)
    _extend(sub)


_FRAME_HELP = {
    "play": "the frame TRAJ's orientations are in: base (relative to the mount, default) or earth (E, NWU: "
            "played stabilised on a moving base, with --base …; its feasibility depends on the base's motion, "
            "so it is not checked before: beyond the limits the gimbal saturates, marked in the recording)",
    "point": "the frame of the target: base (default) or earth (E, NWU, with --base …: a point move in the "
             "earth frame — the turn from where the camera points at --max-speed or over --duration, the "
             "earth speed: the joints add the base's motion — held stabilised until the earth-frame error is "
             "within 1° for 0.3 s, then --hold S more, then the stop action; to hold it on and on: "
             "gimbalctl stabilise --euler …)",
    "track": "the frame of the live targets: base (default) or earth (stabilised with --base …; a target is "
             "held until the next one; also rate lines {\"rate\": [wx, wy, wz], \"frame\": \"earth\"|\"base\", "
             "\"degrees\": true}, integrated within the limits, stopping after --timeout without a new one)",
}


def _extend(sub: Any) -> None:
    """``--frame earth`` and the base options on ``play``, ``point`` and ``track`` (registered before
    this module: the command modules register in name order)."""
    for name, run in (("play", _play_earth), ("point", _point_earth), ("track", _track_earth)):
        p = sub.choices.get(name)
        if p is None:
            continue
        p.add_argument("--frame", choices=("base", "earth"), default="base", help=_FRAME_HELP[name])
        grp = p.add_argument_group("earth frame (--frame earth): the base attitude")
        add_base_options(grp, required=False)
        add_stabilise_options(grp)
        if name == "point":
            grp.add_argument("--hold", type=float, default=0.0, metavar="S",
                             help="--frame earth: after settling on the target, hold it stabilised S s more "
                                  "(default 0; inf: until Ctrl-C or the end of a --base file)")
        base_func = p.get_default("func")
        p.set_defaults(func=_by_frame(base_func, run))


def _by_frame(base_func: Callable[[argparse.Namespace], int],
              earth_func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        given = args.base or args.base_udp or args.base_stdin
        if args.frame != "earth":
            if given:
                raise InputError("--base/--base-udp/--base-stdin need --frame earth")
            from .earth import base_query, refuse_base_reading
            refuse_base_reading(base_query(args))
            return base_func(args)
        if not given:
            raise InputError("--frame earth needs the base attitude: --base FILE, --base-udp HOST:PORT or --base-stdin")
        return earth_func(args)
    return run


def _play_earth(args: argparse.Namespace) -> int:
    """``play TRAJ --frame earth``: the trajectory's orientations are earth-frame targets, stabilised."""
    from .options import file_reading
    from .. import api
    from ..keys import PauseKey, pause_key_available
    from ..stabilise_point import EarthPath

    if args.joints or args.trajectory is None:
        raise InputError("play --frame earth plays a trajectory file (not --joints)")
    if args.loop or args.check_only or args.retime:
        raise InputError("play --frame earth: --loop, --check-only and --retime are for base-frame playback "
                         "(an earth-frame path's joint motion depends on the base's)")
    traj = api.read_play(args.trajectory, rate_scale=args.rate_scale, start_at=args.start_at, **file_reading(args))
    spline = traj.spline(boundary="rest", winding=args.winding)
    t0, scale = traj.start + args.start_at, args.rate_scale
    f = spline.orientation_scalar

    with contextlib.ExitStack() as stack:
        # space pauses (the path's clock ramps to a stop, the stabiliser holds on): on a terminal that
        # is not also the base attitude's input
        pause = (stack.enter_context(PauseKey()) if pause_key_available() and not args.base_stdin else None)
        path = EarthPath(f, t0, scale, traj.duration - args.start_at, pause=pause, say=_stderr)

        def move(g: Any, setup: Any) -> Any:
            return g.stabilise(target=path, base=setup.base, options=setup.options, modes=setup.modes,
                               stats=setup.stats, say=_stderr)

        rc = run_earth(args, f"play {args.trajectory} (earth frame)", move, {"the trajectory": args.trajectory})
    if path.pauses:
        print(f"paused {path.pauses}× (resumed each time where it paused)")
    return rc


def _point_earth(args: argparse.Namespace) -> int:
    """``point --frame earth``: a point move in the earth frame (``--quat``/``--euler``/``--look-at`` in E):
    the turn (:class:`gimbalctl.stabilise_point.EarthTurn`), settled, ``--hold``, the stop action."""
    from .. import api
    from ..stabilise_point import EarthTurn
    from ..targets import look_at, parse_euler, parse_quat, parse_vector

    if args.look_at:
        target = look_at(parse_vector(args.look_at), (1.0, 0.0, 0.0, 0.0))
    else:
        target = parse_quat(args.quat) if args.quat else parse_euler(args.euler, args.degrees)
    api.check_move(args.duration, args.max_speed)
    if not (args.hold >= 0):
        raise InputError(f"--hold: expected seconds ≥ 0 (or inf), got {args.hold:g}")
    turn = EarthTurn(target, duration=args.duration, max_speed_deg=args.max_speed, hold_s=args.hold)

    def move(g: Any, setup: Any) -> Any:
        limit = setup.duration if math.isinf(args.hold) else math.inf     # the base file's end
        return g.stabilise(target=turn, base=setup.base, duration=limit, options=setup.options,
                           modes=setup.modes, stats=setup.stats, say=_stderr)

    rc = run_earth(args, "point (earth frame)", move, outcome=turn.outcome)
    if rc == 0 and turn.t0 is not None and turn.settled_at is None:
        raise GimbalError("point --frame earth: the target was not reached (not settled; see the summary)")
    return rc


class _EarthLines:
    """``track --frame earth``'s line target: orientation lines as ``track``'s (earth frame), and rate
    lines ``{"rate": [wx, wy, wz], "frame": "earth"|"base", "degrees": true}``."""

    def __init__(self, h: Any):
        self.h = h

    def parse_line(self, text: str, where: str = "") -> Any:
        from ..base_sources import load_json_line, parse_rate_target
        from ..targets import parse_json_target

        obj = load_json_line(text)
        if isinstance(obj, dict) and "rate" in obj:
            return parse_rate_target(obj)
        return parse_json_target(text, self.h.commanded)

    def set(self, value: Any, where: str = "") -> None:
        from ..base_sources import RateTarget
        if isinstance(value, RateTarget):
            self.h.set_rate(value.rate, frame=value.frame)
        else:
            self.h.set(value, where)

    def close(self) -> None:
        self.h.target.close()


def _track_earth(args: argparse.Namespace) -> int:
    """``track --frame earth``: live earth-frame targets on a moving base."""
    from .. import api, live

    if args.stdin and args.base_stdin:
        raise InputError("track --frame earth: --stdin and --base-stdin cannot both read standard input")
    api.check_live(args.timeout, args.max_time)
    source = live.udp_socket(args.udp, args.allow_remote) if args.udp else live.stdin_fd()
    report = live.Warnings(_stderr)
    stop_targets: list[Callable[[], None]] = []

    def move(g: Any, setup: Any) -> Any:
        base = setup.base if setup.base is not None else True
        h = g.live(base=base, timeout=args.timeout, max_time=min(args.max_time, setup.duration),
                   options=setup.options, modes=setup.modes, say=_stderr)
        setup.stats = h.stats
        with h:
            if not isinstance(source, int):
                _stderr(f"listening on udp {live.udp_name(source)}")
            stop_targets.append(live.start_reader(_EarthLines(h), source, report=report, current=lambda: h.commanded))
            mv = h.wait()
            setup.stats = h.stats
            return mv

    try:
        return run_earth(args, "track (earth frame)", move)
    finally:
        for stop in stop_targets:
            stop()
        if not isinstance(source, int):
            source.close()
        report.flush()


def run_earth(args: argparse.Namespace, what: str, move: Callable[[Any, Any], Any],
              inputs: dict[str, str | None] | None = None, outcome: Callable[[], str] | None = None) -> int:
    """An earth-frame one-move command: checks, the base setup, ``move(session, setup)``, the summary
    with the earth-frame error (and what it covers), saturation and stale counts; ``outcome()``: a point
    move's turn and settle, with the earth pose reached and the stop action after it. A base attitude
    that never came is a runtime fault (exit 1) once the summary is out."""
    cfg, gimbal, url = _load(args)
    _check_outputs(args, cfg, {"--base": args.base, **(inputs or {})})
    setup = earth_setup(args, cfg, url, _stderr)
    source = (args.base or (f"udp {args.base_udp}" if args.base_udp else "standard input"))
    meta = {"command": what, "bus": setup.url, "base": args.base or args.base_udp or "stdin",
            "modes": repr(setup.modes)}
    stop_reading: Callable[[], None] = lambda: None  # noqa: E731

    def one(g: Any) -> Any:
        nonlocal stop_reading
        stop_reading = setup.begin(g)
        return move(g, setup)

    try:
        mv = _one_move(args, cfg, setup.url, meta, one, earth=True)
    finally:
        stop_reading()
    st = setup.stats
    cover = error_coverage(st)
    if outcome is not None:
        cover = cover[:-1] + "; " + outcome() + ")" if cover else f" ({outcome()})"
    then = cover + never_on_target(st) + summary_then(st)
    if outcome is not None:
        then += _reached_earth(mv, args, cfg, st)
    rc = _summary(mv, args, cfg, what, then, err_label=f"earth-frame error ({setup.truth})")
    if not st.received and rc == 0:
        raise GimbalError(f"no base attitude arrived from {source} in {mv.result.duration:.2f} s: nothing was "
                          "stabilised (is the sender running, and sending to this address?)"
                          if args.base_udp else
                          f"no base attitude arrived from {source} in {mv.result.duration:.2f} s: nothing was "
                          "stabilised")
    return rc


def _reached_earth(mv: Any, args: argparse.Namespace, cfg: Any, st: Any) -> str:
    """``; reached earth ZYX a°, b°, c° (error e°; joints …); then <the stop action>`` of a point move."""
    from .control import _THEN
    from ..so3 import scalar

    if mv.reached is None or st.last_earth is None:
        return ""
    r = mv.reached
    e = [math.degrees(x) for x in scalar.quat_to_euler(st.last_earth, r.sequence)]
    joints = ", ".join(f"{n} {x:.2f}°" for n, x in zip(cfg.joint_names, r.joints_deg))
    stop = args.stop or cfg.stop
    return (f"; reached earth {r.sequence} {', '.join(f'{x:.2f}°' for x in e)} (error {st.last_error_deg:.2f}°; "
            f"joints {joints}); {_THEN.get(stop, 'then ' + stop)}")


def cmd_stabilise(args: argparse.Namespace) -> int:
    """Stabilise until ``--duration``, the end of a ``--base`` file, or Ctrl-C."""
    from ..targets import parse_euler, parse_quat

    target = parse_quat(args.quat) if args.quat else parse_euler(args.euler, args.degrees) if args.euler else None
    if not args.duration > 0:
        raise InputError(f"--duration: expected a positive number of seconds, got {args.duration:g}")

    def move(g: Any, setup: Any) -> Any:
        duration = min(args.duration, setup.duration)
        return g.stabilise(target, base=setup.base, duration=duration, options=setup.options, modes=setup.modes,
                           stats=setup.stats, say=_stderr)

    return run_earth(args, "stabilise", move)
