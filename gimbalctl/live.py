"""Live target inputs: JSON lines from standard input or UDP, read in a thread and offered to a live
target (a :class:`gimbalctl.api.LiveHandle` or a :class:`gimbalctl.tracking.LiveTarget`: anything with
``set(quat, where)`` and ``close()``).

A reader parses a bounded number of lines per wakeup (only the newest target counts, so a flood is
skimmed, never parsed line by line), skips any line it cannot use with a warning (rate-limited by
:class:`Warnings`), and never keeps more than :data:`MAX_LINE` bytes of a line. ``gimbalctl track`` is
:func:`start_reader` on a live handle; a script can do the same::

    with gimbalctl.connect() as g, g.live(timeout=0.5) as h:
        sock = gimbalctl.live.udp_socket("127.0.0.1:5005", allow_remote=False)
        stop = gimbalctl.live.start_reader(h, sock, report=print, current=lambda: h.read().quat)
        try:
            h.wait()               # until Ctrl-C (UDP input never ends by itself)
        finally:
            stop()
"""
from __future__ import annotations

import ipaddress
import os
import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Protocol

from .errors import InputError, UnreachableError
from .targets import MAX_LINE_BYTES

__all__ = ["MAX_LINE", "Target", "Warnings", "Counts", "Stream", "Batch", "offer", "read_stdin", "read_udp",
           "udp_address", "checked_port", "udp_socket", "udp_name", "stdin_fd", "start_reader"]

Quat = tuple[float, float, float, float]


class Target(Protocol):
    """What the readers feed: ``set(quat, where)`` (raises to refuse it) and ``close()`` at end of input."""

    def set(self, q: Quat, where: str = "") -> None: ...

    def close(self) -> None: ...


#: the longest live line read, bytes (a target is under 200): a longer line or datagram is skipped
#: without being kept whole or quoted
MAX_LINE = MAX_LINE_BYTES     # the live-line parser refuses longer lines anyway
#: lines parsed per wakeup of a reader at most: the newest of a burst (older ones are superseded:
#: only the latest target counts), so a flood cannot keep the reader busy
BURST_LINES = 8
#: the pause of a reader after a wakeup that found input: the control loop gets the interpreter
#: lock whenever it needs it, whatever the rate of the input (a flood is read in batches)
READER_PAUSE_S = 0.002
#: drained per wakeup at most: stdin bytes, UDP datagrams
DRAIN_BYTES = 1 << 18
DRAIN_DATAGRAMS = 256
#: warnings printed in full before they are counted; then one line per interval with the count
WARN_FIRST = 10
WARN_INTERVAL_S = 1.0
#: the longest warning printed, characters
WARN_CHARS = 300

Report = Callable[[str], None]


class Warnings:
    """Rate-limited warnings from any thread: the first ``first`` in full, then one line per
    ``interval`` s saying how many more there were (and the latest); :meth:`flush` says the rest."""

    def __init__(self, write: Callable[[str], None], first: int = WARN_FIRST, interval: float = WARN_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic):
        self._write, self._first, self._interval, self._clock = write, first, interval, clock
        self._lock = threading.Lock()
        self.count = 0              # every warning, printed or not
        self._held = 0              # counted, not printed yet
        self._latest = ""
        self._since = 0.0

    def __call__(self, msg: str) -> None:
        if len(msg) > WARN_CHARS:
            msg = msg[:WARN_CHARS - 1] + "…"
        with self._lock:
            self.count += 1
            if self.count <= self._first:
                self._write(f"gimbalctl: warning: {msg}")
                if self.count == self._first:
                    self._since = self._clock()
                return
            self._held += 1
            self._latest = msg
            if self._clock() - self._since >= self._interval:
                self._say()

    def _say(self) -> None:
        if self._held:
            self._write(f"gimbalctl: warning: {self._held} more warning{'s' if self._held > 1 else ''} "
                        f"(repeated warnings are counted, not printed); the latest: {self._latest}")
        self._held = 0
        self._since = self._clock()

    def flush(self) -> None:
        """Say how many warnings are still held back."""
        with self._lock:
            self._say()


def offer(live: Target, report: Report, line: bytes | str, current: Callable[[], Any], where: str) -> bool:
    """Parse one live line and offer it to ``live``: True if it became the target. A line that is
    malformed, unreachable or makes the parser fail in any way is reported and skipped."""
    from .targets import parse_json_target

    try:
        text = line.decode("utf-8", "replace") if isinstance(line, bytes) else line
        parse = getattr(live, "parse_line", None)      # a target with its own line format (a base source)
        live.set(parse(text, where) if parse is not None else parse_json_target(text, current()), where)
        return True
    except UnreachableError as e:
        report(f"{where}: unreachable target: {e} (ignored)")
    except InputError as e:
        report(f"{where}: {e} (skipped)")
    except Exception as e:          # noqa: BLE001 — one line must never end the reader
        report(f"{where}: cannot read this line: {type(e).__name__}: {e} (skipped)")
    return False


#: one line read: (where it came from, for messages; its bytes, or None: longer than MAX_LINE)
_Line = tuple[str, bytes | None]


class Batch:
    """The lines of one wakeup of a reader: the newest ``keep`` non-empty ones, oldest first;
    :attr:`skipped` counts the older ones, never looked at."""

    def __init__(self, keep: int = BURST_LINES):
        self.keep = keep
        self.lines: list[_Line] = []
        self.skipped = 0

    def add(self, where: str, line: bytes | None) -> None:
        self.lines.append((where, line))
        if len(self.lines) > 2 * self.keep:
            self._trim()

    def skip(self, n: int) -> None:
        self.skipped += n

    def _trim(self) -> None:
        drop = len(self.lines) - self.keep
        if drop > 0:
            self.skipped += drop
            del self.lines[:drop]

    def parse(self, live: Target, report: Report, current: Callable[[], Any]) -> int:
        """Offer the lines to ``live``; returns how many lines were superseded unparsed.

        Every line in order when none was skipped (each one reported if refused); in a flood (lines
        skipped) only the newest that is a target: from the newest back, until one is accepted."""
        self._trim()
        flood = self.skipped > 0
        order = range(len(self.lines) - 1, -1, -1) if flood else range(len(self.lines))
        for k in order:
            where, line = self.lines[k]
            if line is None:
                report(f"{where}: line longer than {MAX_LINE} bytes (skipped)")
            elif offer(live, report, line, current, where) and flood:
                return self.skipped + k
        return self.skipped


class Stream:
    """Splits a byte stream into numbered lines (``stdin:N``), keeping at most :data:`MAX_LINE`
    bytes of a line: a longer one is skipped, never kept whole."""

    def __init__(self, name: str = "stdin", cap: int = MAX_LINE):
        self.name, self.cap = name, cap
        self.n = 0                          # lines so far (the number of the last complete one)
        self._tail = bytearray()            # the line not ended yet
        self._long = False                  # ... is longer than the cap (its bytes are dropped)

    def _add_tail(self, data: bytes) -> None:
        if not self._long:
            self._tail += data
            if len(self._tail) > self.cap:
                self._tail.clear()
                self._long = True

    def _end_tail(self, batch: Batch) -> None:
        self.n += 1
        if self._long:
            batch.add(f"{self.name}:{self.n}", None)
        elif self._tail.strip():
            batch.add(f"{self.name}:{self.n}", bytes(self._tail))
        self._tail.clear()
        self._long = False

    def feed(self, data: bytes, batch: Batch) -> None:
        """Bytes read; the lines they complete go to ``batch``; ``b""`` (end of input) ends the last line."""
        if not data:
            if self._tail or self._long:
                self._end_tail(batch)
            return
        parts = data.split(b"\n")
        self._add_tail(parts[0])
        if len(parts) == 1:
            return
        self._end_tail(batch)
        whole = parts[1:-1]
        if len(whole) > batch.keep:       # only the newest can be parsed: skip the others unseen
            skip = len(whole) - batch.keep
            batch.skip(skip - whole[:skip].count(b""))
            self.n += skip
            whole = whole[skip:]
        for line in whole:
            self.n += 1
            if line.strip():
                batch.add(f"{self.name}:{self.n}", line if len(line) <= self.cap else None)
        self._add_tail(parts[-1])


@dataclass
class Counts:
    """What the readers did, for the closing line: lines superseded unparsed by newer ones."""

    superseded: int = 0


def _readable(fd: Any) -> bool:
    """Whether ``fd`` (a descriptor or socket) has input now; False where that cannot be known."""
    try:
        return bool(select.select([fd], [], [], 0)[0])
    except (OSError, ValueError):
        return False


def read_stdin(live: Target, report: Report, current: Callable[[], Any], fd: int,
                  counts: Counts | None = None) -> None:
    """Read JSON lines from the descriptor ``fd`` until end of input, then close ``live``.

    Per wakeup: what is there (up to :data:`DRAIN_BYTES`), of which at most :data:`BURST_LINES`
    (the newest) are parsed (:meth:`Batch.parse`); then a pause (:data:`READER_PAUSE_S`): a flood
    is read in batches and cannot starve the control loop of the interpreter lock."""
    counts = counts if counts is not None else Counts()
    stream = Stream()
    try:
        while True:
            batch = Batch()
            try:
                data = os.read(fd, 65536)
            except InterruptedError:
                continue
            except OSError as e:
                report(f"stdin: cannot read: {e.strerror or e} (input ends here)")
                data = b""
            got = len(data)
            while data and got < DRAIN_BYTES and _readable(fd):
                stream.feed(data, batch)
                data = os.read(fd, 65536)
                got += len(data)
            stream.feed(data, batch)
            counts.superseded += batch.parse(live, report, current)
            if not data:
                return
            time.sleep(READER_PAUSE_S)
    finally:
        live.close()


def read_udp(sock: socket.socket, live: Target, report: Report, current: Callable[[], Any],
                stop: threading.Event, counts: Counts | None = None) -> None:
    """Read JSON lines from UDP datagrams until ``stop``.

    Per wakeup: the datagrams there (up to :data:`DRAIN_DATAGRAMS`), of which only the newest are
    kept and parsed, as for stdin; a datagram over :data:`MAX_LINE` bytes is dropped and reported."""
    counts = counts if counts is not None else Counts()
    buf = bytearray(65536)
    view = memoryview(buf)
    sock.setblocking(False)
    n = 0
    while not stop.is_set():
        try:
            if not select.select([sock], [], [], 0.1)[0]:
                continue
        except (OSError, ValueError):
            return              # closed
        recent: deque[tuple[int, Any, bytes]] = deque(maxlen=BURST_LINES)
        older = 0                   # datagrams pushed out of `recent` by newer ones: never parsed
        for _ in range(DRAIN_DATAGRAMS):
            try:
                size, peer = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                return
            n += 1
            if size > MAX_LINE:
                report(f"udp {peer[0]}:{peer[1]} datagram {n}: {size} bytes, longer than {MAX_LINE} bytes "
                       "(dropped)")
            else:
                older += len(recent) == BURST_LINES
                recent.append((n, peer, bytes(view[:size])))
        batch = Batch()
        batch.skip(older)
        for d, peer, data in recent:
            parts = [p for p in data.split(b"\n") if p.strip()]
            for i, line in enumerate(parts, start=1):
                batch.add(f"udp {peer[0]}:{peer[1]} datagram {d}" + (f" line {i}" if len(parts) > 1 else ""), line)
        counts.superseded += batch.parse(live, report, current)
        time.sleep(READER_PAUSE_S)


def udp_address(spec: str, allow_remote: bool, option: str = "--udp") -> tuple[str, int]:
    """``HOST:PORT``, ``[IPV6]:PORT`` (e.g. ``[::1]:5005``) or ``PORT`` (on 127.0.0.1) → (host, port);
    a host other than loopback is refused unless ``allow_remote``; ``option`` names it in messages."""
    host, port_s = "127.0.0.1", spec
    if spec.startswith("["):
        host, sep, port_s = spec[1:].partition("]:")
        if not sep:
            raise InputError(f"{option}: expected [IPV6]:PORT, e.g. [::1]:5005, got {spec!r}")
    elif ":" in spec:
        host, _, port_s = spec.rpartition(":")
        host = host or "127.0.0.1"
    return host, checked_port(host, port_s, allow_remote, what=option, usage=f"HOST:PORT, got {spec!r}")


def checked_port(host: str, port_s: str, allow_remote: bool, *, what: str, usage: str) -> int:
    """The port number ``port_s`` (1–65535) of an address on ``host``, which must be loopback unless
    ``allow_remote``; ``what`` (the option) and ``usage`` (what it expects) make the messages."""
    try:
        port = int(port_s)
        if not 0 < port < 65536:
            raise ValueError
    except ValueError:
        raise InputError(f"{what}: expected {usage} with a port 1-65535") from None
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback and not allow_remote:
        raise InputError(f"{what}: {host} is not loopback; pass --allow-remote to use it")
    return port


def udp_socket(spec: str, allow_remote: bool, option: str = "--udp") -> socket.socket:
    """A UDP socket bound to the address of ``option`` (``--udp``; see :func:`udp_address`)."""
    host, port = udp_address(spec, allow_remote, option)
    s = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        raise InputError(f"{option}: cannot listen on {host}:{port}: {e.strerror}") from None
    return s



def stdin_fd() -> int:
    """The descriptor of standard input; InputError when it cannot be read (closed, or not a file)."""
    import sys

    try:
        return sys.stdin.fileno()
    except (AttributeError, OSError, ValueError):
        raise InputError("--stdin: standard input cannot be read here (closed, or not a file)") from None


def start_reader(live: Target, source: socket.socket | int, *, report: Report, current: Callable[[], Any],
                 counts: Counts | None = None) -> Callable[[], None]:
    """Start a reader thread feeding ``live`` from ``source``: a bound UDP socket (:func:`udp_socket`) or
    a descriptor (e.g. :func:`stdin_fd`; its end of input closes ``live``). ``current()`` is the present
    orientation (for ``look_at`` lines), ``report(msg)`` gets the warnings (e.g. a :class:`Warnings`).
    Returns ``stop()``, which ends a UDP reader and closes its socket (call it on every way out)."""
    stop = threading.Event()
    if isinstance(source, socket.socket):
        th = threading.Thread(target=read_udp, args=(source, live, report, current, stop, counts), daemon=True)
    else:
        th = threading.Thread(target=read_stdin, args=(live, report, current, source, counts), daemon=True)
    th.start()

    def stop_reading() -> None:
        stop.set()
        if isinstance(source, socket.socket):
            source.close()

    return stop_reading


def udp_name(sock: socket.socket) -> str:
    """The address ``sock`` is bound to, as ``HOST:PORT`` (``[IPV6]:PORT``)."""
    host, port = sock.getsockname()[:2]
    return f"{f'[{host}]' if ':' in host else host}:{port}"
