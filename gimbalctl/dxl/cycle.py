"""The bus cycle of ``dxl://``, prepared once: :class:`SyncWriter` (the goals' Sync Write) and
:class:`GroupReader` (the state's (fast) sync read), with :class:`StatusReader` (status packets
kept until taken by id) and the two-bytes-a-lookup CRC table they share. They drive a
:class:`gimbalctl.dxl.port.DynamixelPort` (its ``send``, ``recv_into``, flush and timing), which
builds them; see that module for why the cycle is shaped so.
"""
from __future__ import annotations

import os
import struct
import time
from typing import Any, Sequence

from .. import protocol2 as p2
from ..control_table import Item, span
from ..errors import BusError, BusTimeoutError, InputError, ProtocolError

__all__ = ["SyncWriter", "GroupReader", "StatusReader"]

Port = Any   # a gimbalctl.dxl.port.DynamixelPort (not imported: the port module builds these)

_T16: list[int] | None = None


def _crc_table16() -> list[int]:
    """CRC-16/BUYPASS two bytes at a time: ``crc' = T[crc ^ (b0 << 8 | b1)]`` (the register is
    16 bits, so both bytes shift it out whole). Built once, on first use (~15 ms, 64 Ki entries)."""
    global _T16
    if _T16 is None:
        t = p2._CRC_TABLE
        _T16 = [((t[x >> 8] << 8) ^ t[((t[x >> 8] >> 8) ^ x) & 0xFF]) & 0xFFFF for x in range(65536)]
    return _T16


class StatusReader(p2.PacketReader):
    """A PacketReader that keeps decoded status packets until they are taken by id."""

    def __init__(self) -> None:
        super().__init__()
        self.queue: list[p2.Packet] = []

    def feed(self, data: bytes) -> list[p2.Packet]:  # type: ignore[override]
        pkts = super().feed(data)
        self.queue.extend(p for p in pkts if p.instruction == p2.Inst.STATUS)
        return pkts

    def take(self, servo_id: int) -> p2.Packet | None:
        """The first queued status from ``servo_id`` (earlier ones from other ids are dropped)."""
        for i, pkt in enumerate(self.queue):
            if pkt.id == servo_id:
                del self.queue[:i + 1]
                return pkt
        return None


_FMT = {(1, False): "B", (1, True): "b", (2, False): "H", (2, True): "h", (4, False): "I", (4, True): "i"}


def _item_format(items: Sequence[Item]) -> str | None:
    """struct letters of adjacent items (little-endian), or None if one has an odd size."""
    try:
        return "".join(_FMT[(it.size, it.signed)] for it in items)
    except KeyError:
        return None


class SyncWriter:
    """A prepared Sync Write of one item to fixed ids: the packet is built once, and each
    :meth:`write` packs the values in place and continues the CRC from the fixed prefix's
    (12 bytes: header, id, LEN, instruction, address, size). A packet that would need byte
    stuffing (``FF FF FD`` in its values, e.g. −131073) goes out through the codec instead."""

    def __init__(self, port: Port, item: Item, ids: Sequence[int]):
        self.port, self.item, self.ids = port, item, tuple(ids)
        fmt = _item_format((item,))
        if fmt is None:
            raise ValueError(f"SyncWriter: {item.name} has {item.size} bytes; expected 1, 2 or 4")
        n = len(self.ids)
        self.buf = bytearray(p2.instruction_packet(p2.BROADCAST_ID, p2.Inst.SYNC_WRITE, p2.sync_write_params(
            item.address, item.size, [(sid, bytes(item.size)) for sid in self.ids])))
        self._end = len(self.buf) - 2           # where the CRC goes
        self._pack = struct.Struct("<" + ("B" + fmt) * n).pack_into
        var = self._end - 12                    # the ids and values
        self._words = struct.Struct(f">{var // 2}H" + ("B" if var % 2 else "")).unpack_from
        self._odd = bool(var % 2)
        self._crc0 = p2.crc16(self.buf[:12])
        self._t16 = _crc_table16()

    def write(self, values: Sequence[int]) -> None:
        """Send ``values`` (one per id, in id order) in one Sync Write (no reply)."""
        buf = self.buf
        ids = self.ids
        try:
            if len(ids) == 3:
                self._pack(buf, 12, ids[0], values[0], ids[1], values[1], ids[2], values[2])
            else:
                self._pack(buf, 12, *[x for pair in zip(ids, values) for x in pair])
        except struct.error:
            raise InputError(f"sync write of {self.item.name}: values {list(values)} do not fit "
                             f"{self.item.size} bytes") from None
        end = self._end
        if buf.find(b"\xff\xff\xfd", 7, end) >= 0:      # needs stuffing: the codec frames it
            self.port.send(p2.instruction_packet(p2.BROADCAST_ID, p2.Inst.SYNC_WRITE, bytes(buf[8:end])),
                           expects_reply=False)
            return
        t = self._t16
        crc = self._crc0
        w = self._words(buf, 12)
        if self._odd:
            for x in w[:-1]:
                crc = t[crc ^ x]
            b = w[-1]
            tb = p2._CRC_TABLE
            crc = ((crc << 8) ^ tb[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
        else:
            for x in w:
                crc = t[crc ^ x]
        buf[end] = crc & 0xFF
        buf[end + 1] = crc >> 8
        self.port.send(buf, expects_reply=False)


class GroupReader:
    """A prepared group read of the same adjacent items every cycle (the instruction is built once).

    A Fast Sync Read reply is read into a preallocated buffer (with ``readv``: no bytes object
    per read), checked in place (header, LEN, ids, every running CRC, two bytes per lookup) and
    unpacked by :meth:`read_values` with one precompiled struct. Anything unusual (leading
    garbage, a short or corrupt reply) takes the general path, which raises exactly as before.

    Waiting for the reply: it blocks in ``poll()`` unless the reply is due within about the
    port's ``spin_s`` and spinning has been getting it sooner than blocking (estimates of
    both kept per reader, see :meth:`_choose_spin`): then it spins (non-blocking reads) for
    ``spin_s`` at most before it blocks. The rest of a reply that has begun to arrive (due
    within its wire time) is awaited by a spin of at most ``spin_s`` too.
    """

    def __init__(self, port: Port, items: Sequence[Item], ids: Sequence[int], *, fast: bool):
        address, size = span(*items)
        self.port, self.address, self.size, self.ids, self.fast = port, address, size, tuple(ids), fast
        inst = p2.Inst.FAST_SYNC_READ if fast else p2.Inst.SYNC_READ
        self.packet = p2.instruction_packet(p2.BROADCAST_ID, inst, p2.sync_read_params(address, size, ids))
        self.expected = [(i, size) for i in ids]
        self.reply_len = 8 + len(ids) * (size + 4) if fast else len(ids) * (11 + size)
        self.timeout = port.reply_timeout(len(self.packet), self.reply_len, 1 if fast else len(ids))
        self._buf = bytearray()
        self.latency: float | None = None      # request → whole reply, s, blocking (fast reads)
        self.latency_spin: float | None = None  # the same, spinning first
        self.spun = 0                           # replies awaited by spinning first (diagnostics)
        self._n = 0
        self._every = 16                        # one read in this many tries the other way
        self._trying = False
        n = len(self.ids)
        fmt = _item_format(items)
        self._nvals = len(items)
        # values of one segment: ERR, then the items (fast reply: ERR ID data CRC; plain: data only)
        self._values = struct.Struct("<8x" + ("Bx" + fmt + "2x") * n) if fmt else None
        self._plain_values = struct.Struct("<" + fmt) if fmt else None
        self._prefix = p2.HEADER + bytes((p2.BROADCAST_ID, (self.reply_len - 7) & 0xFF,
                                          (self.reply_len - 7) >> 8, p2.Inst.STATUS))
        # the fast check: segments of an even size (data + ERR + ID) go two bytes per lookup
        even = (size % 2 == 0)
        self._check = fast and even and fmt is not None and max(ids, default=0) <= p2.MAX_ID
        if self._check:
            self._t16 = _crc_table16()
            self._crc0 = p2.crc16(self._prefix)
            self._words = struct.Struct(f">8x{(self.reply_len - 8) // 2}H").unpack_from
            seg_words = (size + 2) // 2          # ERR ID data, in words; then one CRC word
            self._plan = tuple((k * (seg_words + 1), k * (seg_words + 1) + seg_words) for k in range(n))
            self._ids_at = tuple((8 + k * (size + 4) + 1, sid) for k, sid in enumerate(self.ids))
        cap = self.reply_len + 256               # room to see bytes after the reply (then: not clean)
        self._rx = bytearray(cap)
        self._mv = memoryview(self._rx)
        self._iov0 = [self._mv]
        self._got = 0

    # ----------------------------------------------------------- transaction
    def read(self, *, retries: int = 2, budget: float = 0.0) -> list[tuple[int, int, bytes]]:
        """``[(id, ERR, data)]`` in id order (retries and errors: see :meth:`DynamixelPort.group_read`)."""
        r = self._transact(retries, budget)
        if r is not None:
            return r
        rx, seg = self._rx, self.size + 4
        return [(sid, rx[8 + k * seg], bytes(rx[10 + k * seg:10 + k * seg + self.size]))
                for k, sid in enumerate(self.ids)]

    def read_values(self, *, retries: int = 2, budget: float = 0.0) -> tuple[int, ...]:
        """The same read, flat: ``(ERR, value of each item, ERR, …)`` per id in id order (signed as
        the items are). A servo whose status carries an error number and no data reads zeros."""
        if self._plain_values is None:
            raise TypeError(f"read_values: items of {self.size} bytes in all are not all of 1, 2 or 4 bytes")
        r = self._transact(retries, budget)
        if r is None:
            return self._values.unpack_from(self._rx)     # type: ignore[union-attr]
        out: list[int] = []
        zeros = (0,) * self._nvals
        for _sid, err, data in r:
            out.append(err)
            if len(data) == self.size:
                out.extend(self._plain_values.unpack(data))
            else:
                out.extend(zeros)
        return tuple(out)

    def _transact(self, retries: int, budget: float) -> list[tuple[int, int, bytes]] | None:
        """Send and receive, with retries; None when the checked reply is in ``_rx``."""
        port = self.port
        port._need_open()
        t0 = time.perf_counter()
        attempt = 0
        last: BusError | None = None
        while True:
            port.flush_input()
            port.send(self.packet)
            try:
                if not self.fast:
                    return self._plain()
                if self._fast_checked():
                    return None
                return self._fast()
            except (BusTimeoutError, ProtocolError) as e:
                last = e
                port.note_missing()
            attempt += 1
            if attempt > retries or (attempt >= 2 and time.perf_counter() - t0 + self.timeout > budget):
                break
        if isinstance(last, BusTimeoutError):
            raise self._name_missing(last)
        assert last is not None
        raise last

    # ----------------------------------------------------------- fast sync read
    def _fast_checked(self) -> bool:
        """Receive the reply into ``_rx``; True if it is complete and checks (the common case).
        False leaves what came in ``_rx[:_got]`` for :meth:`_fast`, the general path."""
        port = self.port
        t_sent = port.last_tx
        deadline = t_sent + self.timeout
        need = self.reply_len
        got = self._recv(need, t_sent, deadline)
        self._got = got
        if got < need or not self._check or not self._rx.startswith(self._prefix):
            return False
        rx = self._rx
        for at, sid in self._ids_at:
            if rx[at] != sid:
                return False
        t = self._t16
        w = self._words(rx)
        crc = self._crc0
        for a, b in self._plan:
            for i in range(a, b):
                crc = t[crc ^ w[i]]
            c = w[b]                                # the segment's CRC, as a big-endian word
            if crc != ((c >> 8) | ((c & 0xFF) << 8)):
                return False
            crc = t[crc ^ c]
        if got == need:
            port._clean = True                      # nothing after the reply: no flush next time
        return True

    def _recv(self, need: int, t_sent: float, deadline: float) -> int:
        """Read into ``_rx`` until it holds ``need`` bytes or ``deadline`` has passed (input that
        is there at the deadline still counts: a host descheduled past it does not time out a
        reply that came). Returns the bytes held.

        Blocking: ``poll()`` until input, then one ``readv`` of all there is (2 system calls
        for a reply that comes whole). Spinning, while it is due: ``readv`` until it is there."""
        port = self.port
        fd, poll = port._fd, port._poll
        spin = port.spin_s
        spinning = spin > 0 and self._choose_spin(spin)
        spin_end = 0.0
        if spinning:
            spin_end = t_sent + spin
            self.spun += 1
        got = 0
        iov = self._iov0
        mv = self._mv
        io = 0
        now = time.perf_counter()
        last_look = False
        try:
            while True:
                ready = False
                if now >= spin_end:                 # not spinning (any more): block
                    rem = deadline - now
                    if rem > 0:
                        io += 1
                        ready = bool(poll.poll(rem * 1e3))   # input, or the deadline (ms, rounded up)
                    else:
                        last_look = True
                try:
                    io += 1
                    n = os.readv(fd, iov)
                except (BlockingIOError, InterruptedError):
                    n = 0
                except OSError as e:
                    raise BusError(f"dxl://{port.path}: read failed ({e.strerror or e}); "
                                   "was the adapter unplugged?") from None
                # a tty in pyserial's raw mode (VMIN = VTIME = 0) reads 0 bytes when nothing is
                # there, O_NONBLOCK or not; 0 after poll() said "readable" is a hang-up
                if n == 0 and ready:
                    raise BusError(f"dxl://{port.path}: device disconnected")
                now = time.perf_counter()
                if n > 0:
                    got += n
                    if got >= need:
                        self._learn(spinning, now - t_sent)
                        return got
                    iov = [mv[got:]]
                    last_look = False
                    if spin:                         # the rest is on its way: spin a little for it
                        spin_end = max(spin_end, min(now + spin, deadline))
                elif last_look:
                    return got
        finally:
            port.io_calls += io

    def _choose_spin(self, spin: float) -> bool:
        """Spin for this reply? Only if it is due within about ``spin`` s (blocking has seen it
        within 2 × ``spin``, wake-up included), and then only while spinning has been getting
        replies sooner than blocking, within ``spin``. Now and then a read tries the other way
        so that both estimates follow the machine (on a loaded one a spinning client slows
        down whatever answers it on the same cores; on a quiet one a blocked thread wakes
        slowly): every 16th read, and half as often each time a try at spinning loses (down
        to one in 4096), so that a spin that does not pay costs next to nothing."""
        lb = self.latency
        if lb is None or lb > 2 * spin:
            return False                        # not due soon: block, no spin to try
        ls = self.latency_spin
        if ls is None:
            return True                         # try it once
        self._n += 1
        other = self._n % self._every == 0
        if ls < lb and ls <= spin:
            return not other
        self._trying = other
        return other

    def _learn(self, spun: bool, seconds: float) -> None:
        """Keep the estimate of the reply latency of the way it was awaited (weight 1/8 for the
        newest; a sample over 3× the estimate counts as 3×: one preemption must not decide)."""
        lat = self.latency_spin if spun else self.latency
        lat = seconds if lat is None else lat + (min(seconds, 3 * lat) - lat) * 0.125
        if spun:
            self.latency_spin = lat
            if self._trying:                    # a try at spinning: did it beat blocking?
                self._trying = False
                lb = self.latency
                self._every = 16 if lb is not None and seconds < lb else min(4096, 2 * self._every)
        else:
            self.latency = lat

    def _fast(self) -> list[tuple[int, int, bytes]]:
        """The general path: what came is in ``_rx[:_got]`` (the deadline may have passed)."""
        buf = self._buf
        buf.clear()
        buf += self._mv[:self._got]
        port = self.port
        deadline = port.last_tx + self.timeout
        need = self.reply_len
        if len(buf) > need:
            port._clean = False
        while True:
            got = port.recv_into(buf, need, deadline)
            start = buf.find(p2.HEADER)
            if start > 0:
                del buf[:start]
                continue
            if not got:
                break
            if start == 0:
                break
            del buf[:max(len(buf) - 3, 0)]     # no header yet: keep a possible partial one
        if len(buf) < need or buf.find(p2.HEADER) != 0:
            seg = self.size + 4
            k = max(0, (len(buf) - 8) // seg) if buf.find(p2.HEADER) == 0 else 0
            sid = self.ids[min(k, len(self.ids) - 1)]
            raise BusTimeoutError(f"fast sync read: got {len(buf)} of {need} bytes; no data from servo {sid}",
                                  servo_id=sid)
        segs = p2.parse_fast_read_reply(bytes(buf[:need]), self.expected)
        return segs

    def _plain(self) -> list[tuple[int, int, bytes]]:
        port = self.port
        reader = StatusReader()
        deadline = time.perf_counter() + self.timeout
        out = []
        for sid in self.ids:
            st = port.recv_status(sid, deadline, reader, nparams=self.size)
            if st is None:
                raise BusTimeoutError(f"sync read: no status packet from servo {sid}", servo_id=sid)
            if len(st.params) != self.size and not st.error & 0x7F:
                raise ProtocolError(f"sync read: servo {sid} sent {len(st.params)} bytes, expected {self.size}",
                                    servo_id=sid)
            out.append((sid, st.error, st.params))
        return out

    def _name_missing(self, e: BusTimeoutError) -> BusTimeoutError:
        """After a failed group read: ping each servo to name the one that is gone."""
        for sid in self.ids:
            try:
                if self.port.ping(sid) is None:
                    return BusTimeoutError(f"servo {sid} does not answer (ping): {e}", servo_id=sid)
            except BusError:
                return BusTimeoutError(f"servo {sid} does not answer (ping): {e}", servo_id=sid)
        return e


