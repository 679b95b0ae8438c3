"""The ``gimbalctl`` command line: ``main(argv) -> int``.

Each sub-command lives in a module of :mod:`gimbalctl.commands` that exposes
``register(subparsers)``; a command's handler takes the parsed arguments and
returns an exit code. Errors: bad input (``InputError``: files, options,
unreachable or infeasible targets) exits 2, runtime faults (bus, servo) exit
1, both as one line ``gimbalctl: error: ...``; ``--debug`` shows the traceback.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import traceback
from typing import Sequence

from . import __version__, commands
from .errors import GimbalError, InputError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every other bad input
        self.print_usage(sys.stderr)
        print(f"gimbalctl: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="gimbalctl", description="Three-axis Dynamixel gimbal controller "
                "(simulator by default: --bus sim://).")
    p.add_argument("--version", action="version", version=f"gimbalctl {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for m in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        mod = importlib.import_module(f"{commands.__name__}.{m.name}")
        register = getattr(mod, "register", None)
        if register is not None:
            register(sub)
    for sp in sub.choices.values():     # --debug also after the command name
        sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    p.set_defaults(_commands=sub.choices)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:      # say it with the sub-command's usage, not the top level's
        cmd = getattr(args, "command", None)
        (args._commands.get(cmd) if cmd else parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        if args.debug:
            traceback.print_exc()
        print(f"gimbalctl: error: {e}", file=sys.stderr)
        return 2
    except GimbalError as e:
        if args.debug:
            traceback.print_exc()
        print(f"gimbalctl: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("gimbalctl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
