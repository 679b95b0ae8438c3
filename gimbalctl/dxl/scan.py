"""Finding servos on a port: ``scan`` (ping sweep or broadcast ping) and ``--ids`` specs."""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Iterable, Sequence

from .. import protocol2 as p2
from ..control_table import NamedModel
from ..errors import InputError
from .cycle import StatusReader
from .port import DynamixelPort

__all__ = ["Found", "scan", "parse_ids"]


def parse_ids(spec: str) -> list[int]:
    """``"1-5,7,10-12"`` → ``[1, 2, 3, 4, 5, 7, 10, 11, 12]`` (servo ids 0..252)."""
    out: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        lo_s, dash, hi_s = part.partition("-")
        try:
            lo = int(lo_s)
            hi = int(hi_s) if dash else lo
        except ValueError:
            raise InputError(f"--ids {spec!r}: {part!r} is not an id or a range like 1-10") from None
        if not (0 <= lo <= p2.MAX_ID and 0 <= hi <= p2.MAX_ID and lo <= hi):
            raise InputError(f"--ids {spec!r}: {part!r} must lie within 0..{p2.MAX_ID}, low to high")
        out.extend(i for i in range(lo, hi + 1) if i not in out)
    if not out:
        raise InputError(f"--ids {spec!r}: no ids given")
    return out


@dataclass(frozen=True)
class Found(NamedModel):
    """A servo found by :func:`scan` (``model``: its name)."""

    baud: int
    id: int
    model_number: int
    firmware: int


def scan(port: str, bauds: Iterable[int], ids: Sequence[int] | None = None, *,
         method: str = "auto", timeout_ms: float | None = None, latency_ms: int = 1) -> list[Found]:
    """Find servos on ``port`` at each baud: ``[Found]`` sorted by baud then id.

    ``method``: ``ping`` (each id in turn with a short timeout, see :func:`_ping_sweep`),
    ``broadcast`` (the SDK's broadcastPing, which always waits its full window: 14 bytes ×
    252 ids of wire time + 3 ms × 252 + 16 ms ≈ 0.8 s at 1 Mbps), or ``auto``: whichever
    is expected to finish first — the sweep costs one timeout per absent id (0.6 ms Return
    Delay Time + 2 × latency timer + wire time; a pty has no latency timer). Measured on the
    emulator's pty (benchmarks/bench_bus.py): ids 0–252 by ping ≈ 0.2 s, by broadcast ≈ 0.8 s;
    behind a 16 ms USB latency timer the sweep would take 8 s and auto picks broadcast.
    """
    if method not in ("auto", "ping", "broadcast"):
        raise InputError(f"scan method {method!r}: expected auto, ping or broadcast")
    ids = list(range(p2.MAX_ID + 1)) if ids is None else list(ids)
    found: list[Found] = []
    for baud in bauds:
        dp = DynamixelPort(port, baud, latency_ms=latency_ms, timeout_ms=timeout_ms)
        dp.open()
        try:
            pty = os.path.realpath(port).startswith("/dev/pts/")
            latency = 0 if pty else dp.latency_ms
            t = (timeout_ms * 1e-3 if timeout_ms is not None
                 else 0.6e-3 + 2e-3 * latency + dp.wire_s(24))
            how = method
            if how == "auto":
                window = dp.wire_s(14 * 252) + 3e-3 * 252 + 16e-3
                how = "ping" if len(ids) * t < window else "broadcast"
            if how == "broadcast":
                data = dp.broadcast_ping()
                found.extend(Found(baud, i, m, fw) for i, (m, fw) in data.items() if i in ids)
            else:
                found.extend(Found(baud, i, m, fw) for i, (m, fw) in _ping_sweep(dp, ids, t).items())
        finally:
            dp.close()
    return sorted(found, key=lambda f: (-f.baud, f.id))


def _ping_sweep(dp: DynamixelPort, ids: Sequence[int], timeout: float) -> dict[int, tuple[int, int]]:
    """Ping ``ids`` one after another, each waiting ``timeout`` s (a reply needs the Return Delay
    Time, ≤ 508 µs, plus the latency timer). Input is not flushed between pings, so a reply
    that comes late is still counted while the next id is pinged; a last 50 ms catches
    stragglers. → ``{id: (model number, firmware)}``."""
    wanted = set(ids)
    out: dict[int, tuple[int, int]] = {}
    reader = StatusReader()

    def harvest() -> None:
        for pkt in reader.queue:
            if pkt.id in wanted and len(pkt.params) == 3 and not pkt.error & 0x7F:
                out.setdefault(pkt.id, (pkt.params[0] | pkt.params[1] << 8, pkt.params[2]))
        reader.queue.clear()

    dp.flush_input()
    for i in ids:
        if i in out:
            continue
        dp.send(p2.instruction_packet(i, p2.Inst.PING))
        deadline = time.perf_counter() + timeout
        while i not in out and dp.pump(reader, deadline):
            harvest()
        # a reply still coming in: let it end before the next ping (the bus is half duplex)
        while reader.buffer and dp.pump(reader, time.perf_counter() + 0.002):
            harvest()
    end = time.perf_counter() + 0.05
    while dp.pump(reader, end):
        pass
    harvest()
    return out
