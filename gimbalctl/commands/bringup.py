"""Bring-up commands: ``doctor`` (bus and servo settings), ``calibrate`` (direction, zero, range → a config)
and ``identify`` (the servo response model the lead and feedforward use)."""
from __future__ import annotations

import argparse
import math
import os
import sys
from datetime import datetime, timezone
from typing import Any

from ..bus import BUS_ENV, open_bus
from ..controller import Controller, ControllerOptions
from ..errors import InputError
from ..kinematics import load_gimbal
from .options import add_bus_option, add_config_option, bus_url, check_outputs

__all__ = ["register", "cmd_identify", "cmd_doctor", "cmd_calibrate"]


def register(sub: Any) -> None:
    """``doctor``, ``calibrate`` and ``identify``."""
    c = sub.add_parser(
        "calibrate", help="find each joint's direction, zero and range; write a config that matches the servos",
        description="A guided flow: torque off, clean servo state (extended position mode, no reverse bit, no "
                    "homing offset: EEPROM), the reference pose (level, forward) and a turn of each joint the "
                    "positive way give direction and zero; moving each joint to both hard stops gives its range; "
                    "then position mode with the Homing Offset that keeps the encoder's wrap outside the travel "
                    "(extended mode for more than a turn), and a config whose limits sit --margin-deg inside the "
                    "stops. --non-interactive (sim://: its payload IMU and servo-driven sweeps) for scripts and "
                    "tests. The new config is checked against the servos before the command ends; every later "
                    "connect checks the Homing Offset again.")
    add_config_option(c)
    add_bus_option(c)
    c.add_argument("-o", "--output", required=True, metavar="FILE", help="the calibrated config to write (TOML)")
    c.add_argument("--non-interactive", action="store_true",
                   help="no prompts: needs a payload attitude reference (sim://); sweeps with the servos")
    c.add_argument("--margin-deg", type=float, default=3.0, help="limits this far inside the stops (default 3°)")
    c.set_defaults(func=cmd_calibrate)

    d = sub.add_parser(
        "doctor", help="check the bus and servo settings the field trips over, and say how to fix each",
        description="Check the USB latency timer, and per servo: model and firmware against the config, Return "
                    "Delay Time, baud rate, Operating Mode, Drive Mode (reverse bit), Homing Offset, the EEPROM "
                    "position limits against the config's, input voltage, temperature, hardware errors; then "
                    "the measured round trip and the loop rate it allows. Nothing moves. --fix changes only "
                    "what a finding names, with that servo's torque off; EEPROM values only after a yes "
                    "(or --yes); never a Homing Offset (it moves the joint's zero). Exit 0 when no problem is left, 1 otherwise.")
    add_config_option(d)
    add_bus_option(d, help="dxl:// URL of the servos (default: $GIMBALCTL_BUS, else the config's [bus] url)")
    d.add_argument("--fix", action="store_true", help="fix what can be fixed (asks before each EEPROM write)")
    d.add_argument("--yes", action="store_true", help="with --fix: write EEPROM values without asking")
    d.set_defaults(func=cmd_doctor)

    p = sub.add_parser(
        "identify", help="measure each servo's response and write the model the lead uses (servo-model.toml)",
        description="Excite each joint in turn about its present angle (a chirp, then a slow triangle: small, "
                    "inside the joint limits and at most 80 % of its velocity and acceleration limits, "
                    "≤ 30 s of motion per joint), fit the response model M·q̈ + T·q̇ + q + c·tanh(q̇/v₀) = goal "
                    "(lag T, inertia M, Coulomb friction c) and write it. Every moving command then takes "
                    "--servo-model FILE (or name it in the config: [gimbal] servo_model = \"FILE\"). "
                    "The gimbal must be free to move; torque goes off at the end (the config's stop action).")
    add_config_option(p)
    add_bus_option(p)
    p.add_argument("--joints", default=None, metavar="NAMES",
                   help="comma-separated joints to identify (default: all); the others keep the datasheet lag")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="the servo model to write (TOML)")
    p.add_argument("--amplitude-deg", type=float, default=8.0, help="largest excitation amplitude (default 8°)")
    p.add_argument("--duration", type=float, default=12.0, help="chirp seconds per joint (default 12; "
                                                                  "+3 s slow triangle; ≤ 30 s in all)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="control rate (default: the config's bus.rate_hz; identify at the rate you play at)")
    p.set_defaults(func=cmd_identify)


def _joints(spec: str | None, names: tuple[str, ...]) -> list[int]:
    if spec is None:
        return [0, 1, 2]
    out = []
    for n in (s.strip() for s in spec.split(",")):
        if n not in names:
            raise InputError(f"--joints: no joint {n!r} (joints: {', '.join(names)})")
        if names.index(n) not in out:
            out.append(names.index(n))
    return out


def _ask(question: str) -> bool:
    """A y/N question on the terminal (stdin); no answer (EOF) is no."""
    print(question + " [y/N] ", end="", file=sys.stderr, flush=True)
    try:
        line = sys.stdin.readline()
    except (OSError, ValueError):
        return False
    return line.strip().lower() in ("y", "yes")


def cmd_doctor(args: argparse.Namespace) -> int:
    """Check (and with --fix, fix) the bus and the servos; print one line per check."""
    from ..doctor import Doctor

    cfg, _ = load_gimbal(args.config)
    if args.yes and not args.fix:
        raise InputError("--yes only goes with --fix")
    if args.bus is not None:
        origin = "--bus"
    elif os.environ.get(BUS_ENV, "").strip():
        origin = f"${BUS_ENV}"
    else:
        origin = f"[bus] url of {cfg.source or 'the config ' + cfg.name}"
    doc = Doctor(cfg, bus_url(args, cfg), origin)
    findings = doc.run(fix=args.fix, confirm=(lambda q: True) if args.yes else _ask)
    for note in doc.fixed:
        print(f"fixed: {note}")
    for f in findings:
        print(f.line())
    left = [f for f in findings if f.status == "problem"]
    warns = [f for f in findings if f.status == "warn"]
    print(f"doctor: {len(left)} problem(s), {len(warns)} warning(s) on {doc.url}"
          + ("" if not left or args.fix else "; gimbalctl doctor --fix fixes the ones it can"))
    return 1 if left else 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Calibrate on the bus, write the config, check it against the servos."""
    from pathlib import Path

    from ..calibrate import calibrate, check_calibration, rewrite_bus_url, rewrite_config

    cfg, _ = load_gimbal(args.config)
    if not (0.0 <= args.margin_deg <= 20.0):
        raise InputError(f"--margin-deg: expected 0 to 20°, got {args.margin_deg:g}")
    check_outputs({"-o": args.output}, {"--config": cfg.source})
    if cfg.source is None:
        raise InputError("calibrate needs a config file to start from (--config PATH or a shipped name)")
    text = Path(cfg.source).read_text(encoding="utf-8")
    url = bus_url(args, cfg)

    def say(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    with open_bus(url, cfg) as bus:
        cals = calibrate(bus, cfg, interactive=not args.non_interactive, margin=math.radians(args.margin_deg),
                         say=say)
        for c in cals:
            print(c.summary())
        new_text = rewrite_config(text, cals)
        if url.startswith("sim:") and url != cfg.bus.url:
            new_text = rewrite_bus_url(new_text, url)     # the same simulated gimbal (mounting, payload) again
        with open(args.output, "w", encoding="utf-8") as f:
            f.write(f"# calibrated by gimbalctl calibrate on {url} from {cfg.source}\n" + new_text)
        new_cfg, _ = load_gimbal(args.output)      # the file parses and its orientations are reachable
        check_calibration(bus, new_cfg)
        st = bus.read_state()
        slack = math.radians(args.margin_deg) + math.radians(5.0)
        for j, x in zip(new_cfg.joints, st.positions):
            if not (j.min - slack <= x <= j.max + slack):
                raise InputError(f"{args.output}: {j.name} reads {math.degrees(x):.1f}°, outside the new limits "
                                 f"[{math.degrees(j.min):.1f}, {math.degrees(j.max):.1f}]°: check the file")
    print(f"wrote {args.output}: checked against the servos (Homing Offset, positions inside the limits); "
          f"use --config {args.output}")
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    """Identify the joints' response on the bus and write the model file."""
    from ..identify import Excitation, identify
    from ..servo_model import dumps_servo_model

    cfg, gimbal = load_gimbal(args.config)
    joints = _joints(args.joints, cfg.joint_names)
    ex = Excitation(amplitude=math.radians(args.amplitude_deg), duration=args.duration)
    if args.rate is not None and not (10.0 <= args.rate <= 2000.0):
        raise InputError(f"--rate: expected 10 to 2000 Hz, got {args.rate:g}")
    check_outputs({"-o": args.output}, {"--config": cfg.source})
    url = bus_url(args, cfg)

    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    from ..calibrate import check_calibration
    with open_bus(url, cfg) as bus:
        check_calibration(bus, cfg)          # the servos still match the config's calibration
        ctl = Controller(bus, gimbal, ControllerOptions(rate_hz=args.rate, lead="off", settle_s=0.0))
        model, records = identify(ctl, joints, ex, say=say)
    print(f"{'joint':6s} {'T ms':>8s} {'M ms²':>8s} {'friction°':>10s} {'fit rms°':>9s} {'fit %':>6s}  (datasheet T ms)")
    from ..servo_model import datasheet_model
    for jr, ds in zip(model.joints, datasheet_model(cfg).joints):
        if jr.fit is None:
            print(f"{jr.name:6s} {jr.time_constant * 1e3:8.2f} {'':>8s} {'':>10s} {'':>9s} {'':>6s}  (not identified)")
            continue
        print(f"{jr.name:6s} {jr.time_constant * 1e3:8.2f} {jr.inertia * 1e6:8.1f} {math.degrees(jr.friction):10.3f} "
              f"{math.degrees(jr.fit_rms or 0.0):9.3f} {100 * jr.fit:6.1f}  ({ds.time_constant * 1e3:.2f})")
        if jr.fit < 0.9:
            say(f"gimbalctl: warning: joint {jr.name}: the model explains only {100 * jr.fit:.0f} % of the motion "
                "(a loose horn, backlash or a blocked joint?): check it before relying on the file")
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    rate = args.rate or cfg.bus.rate_hz
    text = dumps_servo_model(model, cfg, header=[f"gimbalctl identify on {url} at {rate:g} Hz, {when}"])
    with open(args.output, "w", encoding="utf-8") as f:
        f.write(text)
    print(f"wrote {args.output}: play/point/home/track --servo-model {args.output} "
          f"(or [gimbal] servo_model = \"{args.output}\" in the config)")
    return 0
