"""``gimbalctl emulate``: Protocol 2.0 servos on a pseudo-terminal, backed by the simulator.

Prints the pty path as the first line of standard output, then serves until SIGTERM or
Ctrl-C (exit 0). Point dynamixel-sdk or ``dxl://<path>`` at it. The fault SPEC grammar is
documented in :mod:`gimbalctl_sim.emulator`.

The simulated hardware adds this command to ``gimbalctl`` itself, through the entry point
``emulate = "gimbalctl_sim.cli"`` in the ``gimbalctl.commands`` group (gimbalctl never imports
the simulator). The emulator, and with it MuJoCo, is imported only when the command runs.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time
from typing import Any

from gimbalctl import signals
from gimbalctl.commands.options import add_config_option, config_of

FAULT_HELP = ("faults to inject, e.g. 'drop:id=2:p=0.5,hwerror:id=3:bits=0x20:at=2.0,disconnect:at=5'; "
              "kinds drop|crc|delay|hwerror|disconnect, keys id, p, at, until|for, count, ms (delay), "
              "bits (hwerror); times in seconds after start")


def register(sub: Any) -> None:
    """``emulate``."""
    p = sub.add_parser("emulate", help="serve emulated Dynamixel servos on a pseudo-terminal",
                       description="Serve the config's servos (Protocol 2.0, backed by the "
                       "MuJoCo simulator) on a pseudo-terminal. Prints the pty path as the first "
                       "line, then serves until SIGTERM or Ctrl-C (exit 0).")
    add_config_option(p)
    p.add_argument("--faults", default=None, metavar="SPEC", help=FAULT_HELP)
    p.add_argument("--wire-timing", action="store_true",
                   help="simulate the wire: 10 bits per byte at the servos' baud, plus Return Delay Time")
    p.add_argument("--usb-latency-ms", type=float, default=0.0, metavar="MS",
                   help="with --wire-timing: model a USB serial adapter (U2D2/FTDI) whose latency timer is MS "
                        "(1 once set, 16 by default): the tail of each reply reaches the host MS after the wire")
    p.add_argument("--baud", type=int, default=None,
                   help="the servos' baud rate: the only one they answer at, and --wire-timing's "
                        "(default: the config's bus.baud)")
    p.add_argument("--seed", type=int, default=0, help="seed for probabilistic faults (default 0)")
    p.add_argument("--set", action="append", default=[], metavar="ID:ITEM=VALUE",
                   help="start with a control-table value as a previous set-up left it (repeatable), e.g. "
                        "2:return_delay_time=250, '*:drive_mode=1', 3:homing_offset=1024 (ID * = every servo)")
    p.add_argument("--servo", action="append", default=[], metavar="ID=MODEL",
                   help="emulate another servo model at ID (a gimbal wired with the wrong servo), e.g. 2=XL430-W250")
    p.set_defaults(func=cmd_emulate)


def cmd_emulate(args: argparse.Namespace) -> int:
    """Serve until SIGTERM/SIGINT; return 0."""
    from .emulator import Emulator, parse_faults
    from .variants import apply_settings, parse_settings, with_servos
    from .world import World

    faults = parse_faults(args.faults)          # InputError before anything opens
    config = config_of(args)
    settings = parse_settings(args.set, [j.id for j in config.joints])
    emulated = with_servos(config, args.servo)
    world = World.from_config(emulated)
    emu = Emulator(emulated, faults=faults, wire_timing=args.wire_timing, baud=args.baud, seed=args.seed,
                   world=world, usb_latency_ms=args.usb_latency_ms)
    apply_settings(world, settings)             # after the baud the emulator commissions
    restore = signals.interrupt_on(signal.SIGTERM, signal.SIGINT)   # both raise KeyboardInterrupt
    try:
        try:
            emu.start()
            print(emu.port, flush=True)
            ids = ", ".join(f"{j.id} {j.servo} ({j.name})" for j in config.joints)
            print(f"gimbalctl emulate: {config.name}: servos {ids} on {emu.port}; "
                  "SIGTERM or Ctrl-C stops", file=sys.stderr, flush=True)
            while emu.error is None:
                time.sleep(0.2)
            print(f"gimbalctl: error: emulator stopped: {emu.error}", file=sys.stderr)
            return 1
        finally:
            with signals.DeferSignals():        # a second signal must not cut the pty's close short
                emu.stop()
    except KeyboardInterrupt:                   # SIGTERM or Ctrl-C (also one during the close): done
        return 0
    finally:
        restore()
