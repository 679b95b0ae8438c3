"""The signal guards of every process that moves servos: SIGTERM as Ctrl-C, and a hold on both
while torque goes off.

* :func:`interrupt_on` — while active, SIGTERM raises :class:`Terminated` (a
  :class:`KeyboardInterrupt`), so the safe-stop path that Ctrl-C takes also runs for
  ``kill``; the controller, the ``dxl://`` backend (while a bus is open) and
  ``gimbalctl emulate`` use it. It returns the function that puts the old handlers back.
* :class:`DeferSignals` — a ``with`` block during which Ctrl-C and SIGTERM are held: the
  first one caught is handled (its own handler runs) right after the block, so a second
  Ctrl-C cannot cut a torque-off short.

Both act in the main thread only (Python runs signal handlers there) and are no-ops
elsewhere. They use Python-level handlers, not a signal mask: a process-directed
signal goes to any thread that does not block it, and a mask would be inherited by
child processes.
"""
from __future__ import annotations

import os
import signal
import threading
from types import FrameType
from typing import Any, Callable

__all__ = ["Terminated", "interrupt_on", "DeferSignals"]


class Terminated(KeyboardInterrupt):
    """SIGTERM, delivered like Ctrl-C so that the same safe-stop path runs."""


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:  # noqa: ARG001
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def interrupt_on(*signums: int, only_if_default: bool = False) -> Callable[[], bool]:
    """Make each of ``signums`` (default: SIGTERM) raise in the main thread: SIGTERM →
    :class:`Terminated`, SIGINT → :class:`KeyboardInterrupt`.

    With ``only_if_default`` a signal that already has a handler (someone else's, or
    this one) is left alone. Returns ``restore()``, which puts back each replaced
    handler if this one is still installed and returns True — or, outside the main
    thread, does nothing and returns False (call it again from the main thread).
    """
    if not _main_thread():
        return lambda: True
    saved: dict[int, Any] = {}
    for sig in signums or (signal.SIGTERM,):
        try:
            old = signal.getsignal(sig)
            if old is None or old is _raise_interrupt or (only_if_default and old != signal.SIG_DFL):
                continue                # not ours to replace (None: a handler installed from C)
            signal.signal(sig, _raise_interrupt)
            saved[sig] = old
        except (ValueError, OSError):
            pass

    def restore() -> bool:
        if not _main_thread():
            return False
        for sig, old in saved.items():
            try:
                if signal.getsignal(sig) is _raise_interrupt:
                    signal.signal(sig, old)
            except (ValueError, OSError):
                pass
        saved.clear()
        return True

    return restore


class DeferSignals:
    """Hold Ctrl-C and SIGTERM for the duration of a ``with`` block (main thread only).

    The first signal caught is handled when the block ends, by the handler that was in
    place before: ``default_int_handler`` or :func:`interrupt_on`'s raise
    :class:`KeyboardInterrupt`; a default SIGTERM terminates the process then.
    """

    def __enter__(self) -> "DeferSignals":
        self.saved: dict[int, Any] = {}
        self.caught: list[int] = []
        if not _main_thread():
            return self
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                old = signal.getsignal(sig)
                if old is None:         # installed from C: cannot be put back, leave it
                    continue
                signal.signal(sig, self._record)
                self.saved[sig] = old
            except (ValueError, OSError):
                pass
        return self

    def _record(self, signum: int, frame: FrameType | None) -> None:  # noqa: ARG002
        self.caught.append(signum)

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self.saved.items():
            signal.signal(sig, handler)
        if not self.caught:
            return
        sig = self.caught[0]
        handler = self.saved.get(sig, signal.SIG_DFL)
        if callable(handler):
            handler(sig, None)                  # e.g. default_int_handler → KeyboardInterrupt
        elif handler == signal.SIG_DFL:
            if sig == signal.SIGINT:
                raise KeyboardInterrupt
            os.kill(os.getpid(), sig)           # the default action, now that torque is off
