"""``gimbalctl scan`` (find servos on a port) and ``gimbalctl status`` (per-joint health).

::

    gimbalctl scan --bus /dev/ttyUSB0 --all-bauds          (--port is the same option)
    gimbalctl scan --bus dxl:///dev/ttyUSB0?baud=4000000 --ids 1-10
    gimbalctl status --bus dxl:///dev/ttyUSB0?baud=4000000 --config yaw-pitch-roll
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from typing import Any

from .options import add_bus_option, add_config_option, bus_url, config_of
from .. import control_table as ct
from ..bus import BUS_ENV, open_bus, parse_bus_url
from ..errors import InputError, decode_hardware_error

DEFAULT_PORT = "/dev/ttyUSB0"
DEFAULT_SCAN_BAUDS = (4_000_000, 1_000_000, 57_600)   # the config default, a common rate, the factory rate


def register(sub: Any) -> None:
    """``scan`` and ``status``."""
    p = sub.add_parser(
        "scan", help="find Dynamixel servos on a serial port (id, model, firmware)",
        description="Ping servo ids on a serial port and print id, model and firmware as a table. "
                    f"Without --baud/--all-bauds it tries {', '.join(map(str, DEFAULT_SCAN_BAUDS))} baud.")
    p.add_argument("--bus", "--port", dest="bus", metavar="URL", default=None,
                   help="dxl:// URL or serial port (--port is the same option; default: $GIMBALCTL_BUS "
                        f"when it is a dxl:// URL, else {DEFAULT_PORT}; an emulator's pty works too)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--baud", type=int, help="one baud rate, bits/s")
    g.add_argument("--all-bauds", action="store_true", help="every X-series baud rate the SDK can open")
    p.add_argument("--ids", default="0-252", help="ids to try, e.g. 1-10,20 (default 0-252)")
    p.add_argument("--method", choices=("auto", "ping", "broadcast"), default="auto",
                   help="ping each id with a short timeout, or the SDK's broadcast ping "
                        "(waits its full ~0.8 s window); auto picks the faster one")
    p.add_argument("--timeout-ms", type=float, default=None, help="per-id ping timeout, ms")
    p.set_defaults(func=cmd_scan)

    s = sub.add_parser(
        "status", help="positions, temperatures, voltages and hardware errors per joint",
        description="Read each joint's servo: model, firmware, torque, position, velocity, "
                    "temperature, input voltage and Hardware Error Status. Changes nothing.")
    add_bus_option(s, help="bus URL (default: $GIMBALCTL_BUS, else the config's [bus] url)", metavar=None)
    add_config_option(s)
    s.set_defaults(func=cmd_status)


def _scan_target(given: str | None) -> tuple[str, str]:
    """(``--bus``/``--port`` value, the option name for messages): the option, else
    ``$GIMBALCTL_BUS`` when it names a dxl:// bus, else the default port."""
    if given is not None:
        return given, "--bus"
    env = os.environ.get(BUS_ENV, "").strip()
    if env.startswith("dxl://"):
        return env, BUS_ENV
    return DEFAULT_PORT, "--bus"


def _port_and_baud(spec: str, where: str = "--bus") -> tuple[str, int | None]:
    if "://" not in spec:
        return spec, None
    scheme, path, query = parse_bus_url(spec)
    if scheme != "dxl":
        raise InputError(f"{where} {spec!r}: scan needs a serial port or a dxl:// URL, not {scheme}://")
    baud = query.get("baud")
    try:
        return path, int(baud) if baud is not None else None
    except ValueError:
        raise InputError(f"{where} {spec!r}: baud={baud!r} is not a number") from None


def cmd_scan(args: argparse.Namespace) -> int:
    """Print the servos that answer on a port; exit 1 if none does."""
    from ..dxl.port import SERVO_BAUDS, check_baud
    from ..dxl.scan import parse_ids, scan

    spec, where = _scan_target(args.bus)
    port, url_baud = _port_and_baud(spec, where)
    if args.all_bauds:
        bauds = list(SERVO_BAUDS)
    elif args.baud is not None:
        bauds = [check_baud(args.baud, "--baud")]
    elif url_baud is not None:
        bauds = [check_baud(url_baud, where)]
    else:
        bauds = list(DEFAULT_SCAN_BAUDS)
    ids = parse_ids(args.ids)
    if args.timeout_ms is not None and not 0.05 <= args.timeout_ms <= 1000:
        raise InputError(f"--timeout-ms {args.timeout_ms}: expected 0.05..1000")
    t0 = time.perf_counter()
    found = scan(port, bauds, ids, method=args.method, timeout_ms=args.timeout_ms)
    dt = time.perf_counter() - t0
    if not found:
        print(f"gimbalctl: no servos answered on {port} at {', '.join(map(str, bauds))} baud "
              f"(ids {args.ids}, {dt:.1f} s); check power, cabling and baud (--all-bauds)", file=sys.stderr)
        return 1
    print(f"{'baud':>8}  {'id':>3}  {'model':<12} {'number':>6}  {'firmware':>8}")
    for f in found:
        print(f"{f.baud:>8}  {f.id:>3}  {f.model:<12} {f.model_number:>6}  {f.firmware:>8}")
    print(f"{len(found)} servo(s) on {port} in {dt:.2f} s", file=sys.stderr)
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    """Print each joint's servo health; exit 1 if one reports a hardware error."""
    config = config_of(args)
    url = bus_url(args, config)
    scheme, _path, query = parse_bus_url(url)
    options: dict[str, Any] = {}
    if scheme == "dxl":
        # look, don't touch: no EEPROM writes, no watchdog
        options = {k: v for k, v in (("configure", "0"), ("watchdog_ms", "0")) if k not in query}
    rows = []
    with open_bus(url, config, **options) as bus:
        st = bus.read_state()
        for k, j in enumerate(config.joints):
            def rd(item: ct.Item) -> int:
                return bus.read_register(k, item)
            model_number = rd(ct.MODEL_NUMBER)      # any backend answers register 0
            bits = rd(ct.HARDWARE_ERROR_STATUS)
            rows.append((j.name, j.id, ct.model_name(model_number), rd(ct.FIRMWARE_VERSION),
                         "on" if rd(ct.TORQUE_ENABLE) else "off",
                         math.degrees(st.positions[k]), math.degrees(st.velocities[k]),
                         rd(ct.PRESENT_TEMPERATURE), rd(ct.PRESENT_INPUT_VOLTAGE) / 10.0,
                         bits))
    print(f"bus {url}  config {config.name}")
    print(f"{'joint':<8} {'id':>3}  {'model':<12} {'fw':>3}  {'torque':<6} {'position_deg':>12} "
          f"{'velocity_deg_s':>14} {'temp_C':>6} {'voltage_V':>9}  hardware_error")
    faults = 0
    for name, sid, model, fw, tq, pos, vel, temp, volt, bits in rows:
        err = "none" if not bits else f"0x{bits:02X} " + ", ".join(decode_hardware_error(bits))
        faults += bool(bits)
        print(f"{name:<8} {sid:>3}  {model:<12} {fw:>3}  {tq:<6} {pos:>12.2f} {vel:>14.1f} {temp:>6} "
              f"{volt:>9.1f}  {err}")
    if faults:
        print(f"gimbalctl: {faults} servo(s) report a hardware error; only a reboot clears it", file=sys.stderr)
        return 1
    return 0


__all__ = ["register", "cmd_scan", "cmd_status"]
