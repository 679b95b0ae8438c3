"""The ``gimbalctl`` command line: ``main(argv) -> int``.

Each sub-command lives in a module that exposes ``register(subparsers)``: the
modules of :mod:`gimbalctl.commands`, and the modules installed distributions
declare in the ``gimbalctl.commands`` entry-point group (:mod:`gimbalctl.plugins`;
the simulated hardware adds ``emulate`` so). They register in name order. A
command's handler takes the parsed arguments and returns an exit code. Errors:
bad input (``InputError``: files, options, unreachable or infeasible targets)
exits 2, runtime faults (bus, servo) exit 1, both as one line
``gimbalctl: error: ...``; ``--debug`` shows the traceback.
"""
from __future__ import annotations

import argparse
import functools
import importlib
import pkgutil
import sys
import traceback
from typing import Any, Callable, Sequence

from . import __version__, commands
from .errors import GimbalError, InputError
from .plugins import COMMANDS, entry_points


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every other bad input
        self.print_usage(sys.stderr)
        print(f"gimbalctl: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _command_modules() -> list[tuple[str, Callable[[], Any]]]:
    """``(name, load)`` of every command module in name order: the modules of
    :mod:`gimbalctl.commands`, then the ``gimbalctl.commands`` entry points (a module of
    :mod:`gimbalctl.commands` keeps its name)."""
    found: dict[str, Callable[[], Any]] = {
        m.name: functools.partial(importlib.import_module, f"{commands.__name__}.{m.name}")
        for m in pkgutil.iter_modules(commands.__path__)}
    for name, ep in entry_points(COMMANDS).items():
        found.setdefault(name, functools.partial(_load_plugin, ep))
    return sorted(found.items(), key=lambda item: item[0])


def _load_plugin(ep: Any) -> Any:
    """The command module of entry point ``ep``; one that cannot be imported is left out with a
    warning, so a broken plugin does not take every other command down with it."""
    try:
        return ep.load()
    except Exception as e:
        print(f"gimbalctl: warning: commands {ep.name} = {ep.value!r} cannot be loaded: "
              f"{type(e).__name__}: {e}", file=sys.stderr)
        return None


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="gimbalctl", description="Three-axis Dynamixel gimbal controller "
                "(simulator by default: --bus sim://).")
    p.add_argument("--version", action="version", version=f"gimbalctl {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for _, load in _command_modules():
        register = getattr(load(), "register", None)
        if register is not None:
            register(sub)
    for sp in sub.choices.values():     # --debug also after the command name
        sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    p.set_defaults(_commands=sub.choices)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the exit code (0 done, 2 bad input, 1 runtime fault, 130 Ctrl-C)."""
    try:
        return _main(argv)
    except KeyboardInterrupt:       # also while the command modules (numpy, …) are still importing
        print("gimbalctl: interrupted", file=sys.stderr)
        return 130


def _main(argv: Sequence[str] | None) -> int:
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
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
