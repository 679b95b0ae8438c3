"""Reading user files safely, and quoting user input briefly.

Every file a user names (trajectory, config, recording) is read through
:func:`read_user_bytes`: regular files only (a FIFO would block, ``/dev/zero``
never ends), at most a stated number of bytes, refused *before* reading with a
message naming the size that is allowed. :func:`decode_utf8` turns bytes into
text or an error naming the line. :func:`excerpt` quotes input in messages:
escaped (no control characters reach the terminal) and at most a short prefix.
:func:`control_char` finds what must not be in a name; :func:`escape_line`
and :func:`unescape_line` keep text that is written into a line-based file
(a recording's header) on one line, reversibly.
"""
from __future__ import annotations

import os
import re
import stat
import sys
import unicodedata
from typing import Iterator, Protocol

from .errors import InputError

__all__ = ["MiB", "MAX_TRAJECTORY_BYTES", "MAX_CONFIG_BYTES", "MAX_RECORDING_BYTES",
           "read_user_bytes", "decode_utf8", "excerpt", "iter_lines", "ErrorFactory",
           "control_char", "escape_line", "unescape_line"]

MiB = 1 << 20
#: the largest trajectory file read (a 200 000-keyframe CSV at full precision is about 20 MiB)
MAX_TRAJECTORY_BYTES = 64 * MiB
#: the largest config file read (the shipped ones are about 2 KiB)
MAX_CONFIG_BYTES = 64 * 1024
#: the largest recording read (an hour at 200 Hz is about 110 MiB)
MAX_RECORDING_BYTES = 512 * MiB
#: characters of input quoted in an error message
EXCERPT_CHARS = 60


class ErrorFactory(Protocol):
    """Builds the caller's error (TrajectoryError, ConfigError, …) from a message and a line."""

    def __call__(self, message: str, *, line: int | None = None) -> InputError: ...


def _size(n: int) -> str:
    for unit, name in ((MiB, "MiB"), (1024, "KiB")):
        if n >= unit and n % unit == 0:
            return f"{n // unit} {name} ({n} bytes)"
    return f"{n} bytes"


def _not_regular(mode: int, what: str) -> str:
    kind = "a special file"
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            kind = name
    return f"is {kind}, not a regular file; a {what} must be a regular file"


def read_user_bytes(name: str, *, what: str, limit: int, error: ErrorFactory) -> bytes:
    """The bytes of the file ``name`` (``"-"``: standard input), at most ``limit`` of them.

    Refuses (``error``) a missing or unreadable file, anything but a regular
    file (checked before opening, and again on the open descriptor, which is
    opened non-blocking so a FIFO cannot hang), and a file larger than
    ``limit`` — before reading it. Standard input is read up to ``limit`` + 1
    bytes, so an endless stream is refused too.
    """
    too_big = f"larger than {_size(limit)}, the most a {what} may have"
    if name == "-":
        stream = getattr(sys.stdin, "buffer", None)
        if stream is None:                      # a text stream (tests, embedding)
            data = sys.stdin.read(limit + 1).encode("utf-8", "surrogatepass")
        else:
            data = stream.read(limit + 1)
        if len(data) > limit:
            raise error(f"standard input is {too_big}")
        return data
    try:
        st = os.stat(name)
    except FileNotFoundError:
        raise error("no such file") from None
    except OSError as e:
        raise error(f"cannot read: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(_not_regular(st.st_mode, what))
    if st.st_size > limit:
        raise error(f"{st.st_size} bytes is {too_big}")
    try:
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise error(f"cannot read: {e.strerror or e}") from None
    with os.fdopen(fd, "rb") as f:
        mode = os.fstat(f.fileno()).st_mode
        if not stat.S_ISREG(mode):              # replaced between stat and open
            raise error(_not_regular(mode, what))
        try:
            data = f.read(limit + 1)
        except OSError as e:
            raise error(f"cannot read: {e.strerror or e}") from None
    if len(data) > limit:                       # grew while we looked
        raise error(f"is {too_big}")
    return data


def decode_utf8(data: bytes, *, what: str, error: ErrorFactory) -> str:
    """``data`` as UTF-8 text (a leading byte-order mark dropped); else ``error`` naming the line."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        hint = ""
        if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
            hint = " (it looks like UTF-16: save it as UTF-8)"
        elif b"\x00" in data[:1024]:
            hint = " (it looks like a binary file)"
        raise error(f"not UTF-8 text (byte 0x{data[e.start]:02x}); a {what} is UTF-8 text{hint}",
                    line=line) from None


def excerpt(text: str, limit: int = EXCERPT_CHARS) -> str:
    """``text`` quoted for a message: ``repr`` (control characters escaped), at most ``limit``
    characters of it, then ``…(N bytes)`` saying how long the whole was."""
    if len(text) <= limit:
        return repr(text)
    size = len(text.encode("utf-8", "surrogatepass"))
    return f"{text[:limit]!r}…({size} bytes)"


def iter_lines(text: str, chunk: int = 1 << 20) -> Iterator[str]:
    """The lines of ``text`` one at a time, without their ends (``\\n``, ``\\r\\n`` or ``\\r``).

    Unlike ``str.splitlines`` it never holds every line at once: it splits
    about ``chunk`` characters at a time, so a large file costs little more
    than its text.
    """
    pos, n = 0, len(text)
    while pos < n:
        end = text.find("\n", pos + chunk)
        end = n if end < 0 else end + 1          # a piece ends just after a newline (or at the end)
        piece = text[pos:end]
        pos = end
        if "\r" in piece:
            piece = piece.replace("\r\n", "\n").replace("\r", "\n")
        lines = piece.split("\n")
        if lines[-1] == "":
            lines.pop()                             # the piece ended with its newline
        yield from lines


#: Unicode categories that are not text to show: controls, format characters (bidi overrides,
#: zero-width), surrogates, line and paragraph separators
_UNSAFE_CATEGORIES = frozenset(("Cc", "Cf", "Cs", "Zl", "Zp"))


def control_char(text: str) -> int:
    """Index of the first control (or format, separator, surrogate) character in ``text``; -1 if none."""
    if text.isprintable():
        return -1
    for i, ch in enumerate(text):
        if unicodedata.category(ch) in _UNSAFE_CATEGORIES:
            return i
    return -1


_SHORT_ESCAPES = {"\\": "\\\\", "\n": "\\n", "\r": "\\r", "\t": "\\t"}
_UNESCAPE = re.compile(r"\\(\\|n|r|t|x[0-9a-fA-F]{2}|u[0-9a-fA-F]{4}|U[0-9a-fA-F]{8})")


def escape_line(text: str) -> str:
    """``text`` with backslashes and every control character written as a backslash escape
    (``\\n``, ``\\x1b``, ``\\u2028``), so it stays on one line; :func:`unescape_line` reverses it."""
    if text.isprintable() and "\\" not in text:
        return text
    out = []
    for ch in text:
        if ch in _SHORT_ESCAPES:
            out.append(_SHORT_ESCAPES[ch])
        elif unicodedata.category(ch) in _UNSAFE_CATEGORIES:
            o = ord(ch)
            out.append(f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}" if o < 0x10000 else f"\\U{o:08x}")
        else:
            out.append(ch)
    return "".join(out)


def unescape_line(text: str) -> str:
    """The text :func:`escape_line` escaped; a backslash that starts no escape stays as it is."""
    if "\\" not in text:
        return text

    def one(m: re.Match[str]) -> str:
        e = m.group(1)
        if e in ("\\", "n", "r", "t"):
            return {"\\": "\\", "n": "\n", "r": "\r", "t": "\t"}[e]
        code = int(e[1:], 16)
        return chr(code) if code <= 0x10FFFF else m.group(0)
    return _UNESCAPE.sub(one, text)
