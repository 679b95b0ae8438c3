"""Real-time scheduling of the control loop (Linux ``SCHED_FIFO``), as ros2_control's
``thread_priority`` does it.

On a loaded machine a normal (``SCHED_OTHER``) loop waits behind every other runnable
process for its slice, so a 1 kHz loop misses periods; a ``SCHED_FIFO`` thread runs as soon as
its sleep or its reply ends. Only the thread that runs the loop gets the priority, only while
the loop runs (:func:`loop_priority`); the previous policy is restored on every exit path.

Taking it needs privilege: root, ``CAP_SYS_NICE`` (``setcap cap_sys_nice+ep`` on the Python
binary) or an ``rtprio`` limit (``/etc/security/limits.conf``: ``@dialout - rtprio 80``, then
``ulimit -r`` shows 80). Without it :func:`check_priority` says so, before anything moves.
The kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a
runaway loop from locking the machine; the loop sleeps every period anyway.
"""
from __future__ import annotations

import contextlib
import os
from typing import Iterator

from .errors import InputError

__all__ = ["MIN_PRIORITY", "MAX_PRIORITY", "DEFAULT_PRIORITY", "check_priority", "loop_priority", "current"]

MIN_PRIORITY = 1
MAX_PRIORITY = 99
DEFAULT_PRIORITY = 50          # ros2_control's default thread_priority

_HOW = ("run as root, give the Python binary CAP_SYS_NICE (sudo setcap cap_sys_nice+ep "
        "$(readlink -f $(which python3))), or allow your user an rtprio limit "
        "(/etc/security/limits.conf: @dialout - rtprio 80; log in again; `ulimit -r` shows it)")


def _supported() -> bool:
    return hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_FIFO")


def current() -> tuple[int, int]:
    """(policy, priority) of the calling thread (``os.SCHED_*``; priority 0 for normal policies)."""
    if not _supported():
        return 0, 0
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


def _set(policy: int, priority: int) -> None:
    os.sched_setscheduler(0, policy, os.sched_param(priority))


def check_priority(priority: int, what: str = "--realtime", *, permission: bool = True) -> int:
    """``priority`` (1–99), checked: that it is in range and (``permission``) that this process may
    take ``SCHED_FIFO`` at it (tried, then given back at once). Raises :class:`InputError` naming
    ``what`` and how to allow it."""
    if isinstance(priority, bool) or not isinstance(priority, int):
        raise InputError(f"{what}: expected a priority {MIN_PRIORITY}..{MAX_PRIORITY}, got {priority!r}")
    if not MIN_PRIORITY <= priority <= MAX_PRIORITY:
        raise InputError(f"{what}: expected a priority {MIN_PRIORITY}..{MAX_PRIORITY}, got {priority}")
    if not permission:
        return priority
    _set(*_take(priority, what))
    return priority


def _take(priority: int, what: str) -> tuple[int, int]:
    """The calling thread to ``SCHED_FIFO`` ``priority``; returns the (policy, priority) it had.
    Refused (:class:`InputError` naming ``what`` and how to allow it) where not allowed."""
    if not _supported():
        raise InputError(f"{what}: real-time scheduling (SCHED_FIFO) is not available on this system")
    before = current()
    try:
        _set(os.SCHED_FIFO, priority)
    except PermissionError:
        raise InputError(f"{what} {priority}: this process may not take real-time priority "
                         f"(SCHED_FIFO {priority}: permission denied); {_HOW}") from None
    except OSError as e:
        raise InputError(f"{what} {priority}: SCHED_FIFO {priority} refused ({e.strerror or e})") from None
    return before


@contextlib.contextmanager
def loop_priority(priority: int | None) -> Iterator[None]:
    """The calling thread at ``SCHED_FIFO`` ``priority`` inside the block (None: unchanged);
    its previous policy and priority come back on the way out, however the block ends.
    Threads started inside the block inherit the priority (start them before)."""
    if priority is None:
        yield
        return
    before = _take(check_priority(priority, permission=False), "--realtime")
    try:
        yield
    finally:
        _set(*before)
