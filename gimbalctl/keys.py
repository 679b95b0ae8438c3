"""Pause/resume from the terminal: space toggles a :class:`threading.Event` the playback watches.

Only the CLI uses this, and only when stdin is a terminal: the terminal goes to cbreak mode
(keys arrive one by one, no echo; Ctrl-C still interrupts) for the life of the context and is
restored on every exit path.
"""
from __future__ import annotations

import os
import select
import sys
import threading
from typing import Any, Callable, TextIO


class PauseKey:
    """``with PauseKey(stdin) as pause:`` — ``pause`` is set while paused. Space toggles it (the
    playback says when it has paused and resumed); other keys are ignored. ``say`` gets one line
    once the keys are read."""

    def __init__(self, stream: TextIO | None = None, say: Callable[[str], None] | None = None):
        self.stream = stream if stream is not None else sys.stdin
        self.event = threading.Event()
        self._say = say or (lambda text: print(text, file=sys.stderr, flush=True))
        self._saved: Any = None
        self._wake_r, self._wake_w = -1, -1
        self._thread: threading.Thread | None = None

    def __enter__(self) -> threading.Event:
        import termios
        import tty

        fd = self.stream.fileno()
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._read, args=(fd,), name="gimbalctl-pause-key",
                                        daemon=True)
        self._thread.start()
        self._say("space pauses and resumes, Ctrl-C stops")
        return self.event

    def __exit__(self, *exc: object) -> None:
        import termios

        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
        os.close(self._wake_r)
        os.close(self._wake_w)

    def _read(self, fd: int) -> None:
        while True:
            ready, _, _ = select.select([fd, self._wake_r], [], [])
            if self._wake_r in ready:
                return
            data = os.read(fd, 64)
            if not data:            # the terminal went away: stop reading, leave the state as it is
                return
            for _ in range(data.count(b" ")):
                self.toggle()

    def toggle(self) -> None:
        """Pause if playing, resume if paused."""
        if self.event.is_set():
            self.event.clear()
        else:
            self.event.set()


def pause_key_available(stream: TextIO | None = None) -> bool:
    """True when ``stream`` (stdin) is a terminal whose keys can be read one by one."""
    s = stream if stream is not None else sys.stdin
    try:
        import termios  # noqa: F401  (not on every platform)
        return s is not None and s.isatty()
    except (ImportError, ValueError, AttributeError, OSError):
        return False
