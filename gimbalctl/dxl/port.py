"""One serial port speaking Protocol 2.0: packets, sync write, (fast) sync read, status parsing.

The SDK's :class:`PortHandler` opens the port — exclusively (pyserial's ``exclusive=True``, an
flock taken before anything on the port is changed: a second open, e.g. ``status`` during ``play``,
is refused with :class:`PortInUseError` naming the holder's PID instead of flushing the running
command's replies away) (its ``LATENCY_TIMER`` constant, which
sizes every SDK packet timeout, is set to the adapter's latency timer) and the SDK's
broadcastPing serves ``scan --method broadcast``. Every other packet is framed and
parsed by :mod:`gimbalctl.protocol2`, because dynamixel-sdk 4.1.0 does not byte-stuff
what it sends (a goal of −131073 = ``FF FF FD FF`` would go out corrupt) and its group
reads throw each servo's error byte, Alert bit included, away. Replies are awaited
with ``poll()`` rather than the SDK's busy loop, which starves an emulator sharing the
process (measured over the pty: p99 2.8 ms and 8 timeouts in 3000 reads with the
SDK's readTxRx, p99 0.19 ms and none this way).

The cycle (:class:`SyncWriter` + :class:`GroupReader`) is prepared once and does little
per reply: the packets live in preallocated buffers (the Sync Write's values are packed in
place and its CRC continues from the fixed prefix's; the reply is read with ``readv`` into
a buffer of the whole expected length, in one call when it is there); CRCs go two bytes
per table lookup; the input is flushed only when something may be left in it (see
:meth:`DynamixelPort.flush_input`); and a reply due within ``spin_us`` is awaited by a
bounded spin where that has proved faster than blocking in ``poll()`` (see
:meth:`GroupReader._choose_spin`). Four system calls per cycle: two writes, a poll, a read.

A read or a write names a control-table item (:mod:`gimbalctl.control_table`):
``port.read_item(sid, TORQUE_ENABLE)``; a group read names adjacent items.
"""
from __future__ import annotations

import errno
import logging
import os
import select
import struct
import termios
import time
from typing import Any, Sequence

import dynamixel_sdk as sdk
from dynamixel_sdk import port_handler as sdk_port_handler

from .. import protocol2 as p2
from ..control_table import BAUD_CODES, RETURN_DELAY_TIME, RETURN_DELAY_UNIT, Item, span
from ..errors import BusError, BusTimeoutError, InputError, PortInUseError, ProtocolError
from .usb import describe_holder, port_holder, serial_ports, set_latency_timer

__all__ = ["DynamixelPort", "GroupReader", "SyncWriter", "StatusReader", "check_status", "check_baud",
           "SDK_BAUDS", "SERVO_BAUDS"]

log = logging.getLogger("gimbalctl.dxl")

#: After a reply that did not come (or came corrupt), input is flushed before every transaction
#: for this long (s): a late reply may still arrive (a servo answers within its Return Delay
#: Time, ≤ 0.5 ms; an adapter holds bytes for at most its latency timer, ≤ 255 ms).
STALE_S = 1.0
#: Default bounded spin for a reply that is due (s); see :class:`DynamixelPort`.
SPIN_S = 100e-6

_T16: list[int] | None = None


def _crc_table16() -> list[int]:
    """CRC-16/BUYPASS two bytes at a time: ``crc' = T[crc ^ (b0 << 8 | b1)]`` (the register is
    16 bits, so both bytes shift it out whole). Built once, on first use (~15 ms, 64 Ki entries)."""
    global _T16
    if _T16 is None:
        t = p2._CRC_TABLE
        _T16 = [((t[x >> 8] << 8) ^ t[((t[x >> 8] >> 8) ^ x) & 0xFF]) & 0xFFFF for x in range(65536)]
    return _T16

#: Baud rates dynamixel-sdk 4.1.0's PortHandler accepts (it refuses 4 500 000).
SDK_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000,
             1152000, 2000000, 2500000, 3000000, 3500000, 4000000)
#: What ``scan --all-bauds`` tries: X-series rates the SDK can open, fastest first.
SERVO_BAUDS = tuple(sorted((b for b in BAUD_CODES if b in SDK_BAUDS), reverse=True))


def check_baud(baud: int, where: str) -> int:
    """``baud`` if dynamixel-sdk can open it and X-series servos speak it; else InputError naming ``where``."""
    if baud not in BAUD_CODES:
        raise InputError(f"{where}: baud {baud} is not an X-series rate; expected one of "
                         f"{', '.join(map(str, BAUD_CODES))}")
    if baud not in SDK_BAUDS:
        raise InputError(f"{where}: baud {baud} is refused by dynamixel-sdk's PortHandler; "
                         f"the fastest it opens is 4000000")
    return baud


_SDK_COMM = {
    sdk.COMM_PORT_BUSY: "port busy",
    sdk.COMM_TX_FAIL: "failed to transmit",
    sdk.COMM_RX_FAIL: "no status packet",
    sdk.COMM_TX_ERROR: "incorrect instruction packet",
    sdk.COMM_RX_WAITING: "still receiving",
    sdk.COMM_RX_TIMEOUT: "no status packet (timeout)",
    sdk.COMM_RX_CORRUPT: "corrupt status packet",
    sdk.COMM_NOT_AVAILABLE: "not available",
}


def check_status(error: int, servo_id: int, what: str) -> None:
    """Raise :class:`ProtocolError` for a status error number (bits 0–6); the Alert bit passes."""
    if error & 0x7F:
        raise ProtocolError(f"servo {servo_id}: {what}: {p2.error_name(error)}",
                            servo_id=servo_id, error=error)


class _ExclusivePortHandler(sdk.PortHandler):
    """The SDK's PortHandler, opening its serial port with ``exclusive=True`` (flock, taken by
    pyserial before it configures the port); otherwise :meth:`PortHandler.setupPort` as is."""

    def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 - the SDK's name
        import serial
        if self.is_open:
            self.closePort()
        self.ser = serial.Serial(port=self.port_name, baudrate=self.baudrate,
                                 bytesize=serial.EIGHTBITS, timeout=0, exclusive=True)
        self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True


def _locked(e: BaseException) -> bool:
    """Whether an open failed because another open holds the port's lock."""
    return getattr(e, "errno", None) in (errno.EAGAIN, errno.EWOULDBLOCK) \
        or "exclusively lock" in str(e)


class DynamixelPort:
    """One serial port speaking Protocol 2.0: the SDK's PortHandler plus the codec.

    Timeouts are in seconds. Every method raises (``BusTimeoutError``,
    ``ProtocolError``, ``BusError``); none returns a placeholder value.
    """

    def __init__(self, path: str, baud: int, *, latency_ms: int = 1, timeout_ms: float | None = None,
                 retries: int = 2, spin_us: float = SPIN_S * 1e6):
        self.path = path
        self.retries = retries           # extra attempts of a read or write without a reply
        self.baud = check_baud(int(baud), f"dxl://{path}")
        self.latency_ms = latency_ms
        self.latency_note = ""
        self.timeout_ms = timeout_ms
        self.return_delay_s = RETURN_DELAY_TIME.default * RETURN_DELAY_UNIT  # factory value
        self.handler: sdk.PortHandler | None = None
        self.packet = sdk.PacketHandler(2.0)
        self._fd = -1
        self._poll: Any = None
        self.tx_count = 0          # instruction packets sent (for tests and benchmarks)
        self.last_tx = 0.0         # perf_counter s of the last packet sent
        self.tx_log: list[bytes] | None = None   # set to a list to record every packet sent
        self.io_calls = 0          # system calls on the port: write, read(v), poll, tcflush
        self.flushes = 0           # input flushes done (tcflush)
        self.spin_s = max(0.0, float(spin_us)) * 1e-6
        self._clean = False        # the last read took exactly its reply, nothing was left
        self._quiet_after = 0.0    # perf_counter s after which no late reply is expected

    # ----------------------------------------------------------- open / close
    def open(self) -> None:
        """Open the port with the SDK's PortHandler; set the latency timer; size the SDK timeouts."""
        h = _ExclusivePortHandler(self.path)
        try:
            ok = h.setBaudRate(self.baud)      # opens the port
        except Exception as e:                 # serial.SerialException, OSError
            if _locked(e):
                pid = port_holder(self.path)
                raise PortInUseError(f"dxl://{self.path}: port in use by {describe_holder(pid)}; "
                                     "one command at a time on a port (stop the other one first)",
                                     pid=pid) from None
            ports = serial_ports()
            hint = (f"; serial ports here: {', '.join(ports)}" if ports
                    else "; no USB serial adapter is visible (/dev/ttyUSB*, /dev/ttyACM*)")
            raise BusError(f"dxl://{self.path}: cannot open the port: {e}{hint}") from None
        if not ok:
            raise BusError(f"dxl://{self.path}: dynamixel-sdk refused baud {self.baud}")
        self.handler = h
        eff, note = set_latency_timer(self.path, self.latency_ms)
        if eff is not None:
            self.latency_ms = eff
        self.latency_note = note
        if note:
            log.warning("%s", note)
        # the SDK sizes its packet timeouts from this module constant (default 16 ms)
        sdk_port_handler.LATENCY_TIMER = self.latency_ms
        ser = h.ser
        try:                                   # FTDI ASYNC_LOW_LATENCY; raises on a pty
            ser.set_low_latency_mode(True)
        except Exception:                      # noqa: BLE001 - ValueError/OSError/NotImplementedError
            pass
        self._fd = ser.fileno()
        self._poll = select.poll()
        self._poll.register(self._fd, select.POLLIN)
        self._clean = False

    def close(self) -> None:
        """Close the port. Idempotent."""
        h, self.handler = self.handler, None
        self._fd = -1
        if h is not None and h.is_open:
            try:
                h.closePort()
            except Exception:   # noqa: BLE001 - a vanished device must not stop the close
                pass

    @property
    def is_open(self) -> bool:
        return self.handler is not None

    # ----------------------------------------------------------- timing
    def wire_s(self, nbytes: int) -> float:
        """Time on the wire for ``nbytes`` bytes (10 bit-times each), s."""
        return nbytes * 10.0 / self.baud

    def reply_timeout(self, tx_bytes: int, rx_bytes: int, replies: int = 1) -> float:
        """Per-attempt timeout, s: wire time + Return Delay Time + 2 × latency timer + 2 ms."""
        if self.timeout_ms is not None:
            return self.timeout_ms * 1e-3
        return (self.wire_s(tx_bytes + rx_bytes) + replies * self.return_delay_s
                + 2e-3 * self.latency_ms + 2e-3)

    # ----------------------------------------------------------- raw I/O
    def _need_open(self) -> None:
        if self.handler is None:
            raise BusError(f"dxl://{self.path}: port is not open")

    def flush_input(self) -> None:
        """Discard stale input (late replies) before a new transaction.

        Skipped (no system call) when nothing can be there: the last read took exactly the
        reply it waited for and found nothing after it, no request has gone out since that
        expects a reply, and no reply has gone missing within :data:`STALE_S` (servos speak
        only when asked, so the only stale input is a late or unasked-for reply)."""
        self._need_open()
        if self._clean and time.perf_counter() > self._quiet_after:
            return
        self.io_calls += 1
        self.flushes += 1
        try:
            termios.tcflush(self._fd, termios.TCIFLUSH)
        except (OSError, termios.error) as e:
            raise BusError(f"dxl://{self.path}: port lost ({e})") from None

    def note_missing(self) -> None:
        """A reply did not come (or came corrupt): flush before every transaction for a while."""
        self._clean = False
        self._quiet_after = time.perf_counter() + STALE_S

    def send(self, packet: bytes | bytearray, expects_reply: bool = True) -> None:
        """Write one complete instruction packet (``expects_reply=False``: one nobody answers,
        e.g. a Sync Write, which leaves the input as clean as it was)."""
        self._need_open()
        if self.tx_log is not None:
            self.tx_log.append(bytes(packet))
        if expects_reply:
            self._clean = False
        try:
            self.io_calls += 1
            n = os.write(self._fd, packet)
            if n < len(packet):                # a pty or an adapter took part of it: the rest
                view = memoryview(packet)[n:]
                while view:
                    self.io_calls += 1
                    n = os.write(self._fd, view)
                    view = view[n:]
        except BlockingIOError:
            raise BusError(f"dxl://{self.path}: output buffer full") from None
        except OSError as e:
            raise BusError(f"dxl://{self.path}: write failed: {e.strerror or e}") from None
        self.tx_count += 1
        self.last_tx = time.perf_counter()

    def recv_into(self, buf: bytearray, n: int, deadline: float) -> bool:
        """Append input to ``buf`` until it holds ``n`` bytes (True) or ``deadline`` (perf_counter s)
        has passed with nothing more to read (False)."""
        while len(buf) < n:
            chunk = self._read_chunk(deadline)
            if chunk is None:
                return False
            buf += chunk
        return True

    def pump(self, reader: "StatusReader", deadline: float) -> bool:
        """Feed one chunk of input into ``reader``; False once ``deadline`` (perf_counter s) has
        passed with nothing more to read (input that arrived meanwhile still counts: a host
        that was descheduled past the deadline does not time out a reply that is there)."""
        chunk = self._read_chunk(deadline)
        if chunk is None:
            return False
        reader.feed(chunk)
        return True

    def _read_chunk(self, deadline: float) -> bytes | None:
        poll, fd = self._poll, self._fd
        while True:
            rem = deadline - time.perf_counter()
            self.io_calls += 1
            if not poll.poll(rem * 1e3 if rem > 0 else 0):
                if rem <= 0:
                    return None
                continue
            try:
                self.io_calls += 1
                chunk = os.read(fd, 4096)
            except BlockingIOError:
                if rem <= 0:
                    return None
                continue
            except OSError as e:
                if e.errno == errno.EINTR:
                    continue
                raise BusError(f"dxl://{self.path}: read failed ({e.strerror or e}); "
                               "was the adapter unplugged?") from None
            if not chunk:
                raise BusError(f"dxl://{self.path}: device disconnected")
            return chunk

    def recv_status(self, servo_id: int, deadline: float, reader: "StatusReader | None" = None,
                    nparams: int | None = None) -> p2.Packet | None:
        """The next status packet from ``servo_id`` before ``deadline``, or None.

        Packets from other ids are skipped; so are error-free ones whose parameter count is
        not ``nparams`` (a late reply to an earlier instruction). Pass one ``reader`` to
        several calls to keep packets that arrived together (the replies of a sync read).
        """
        reader = reader or StatusReader()
        while True:
            pkt = reader.take(servo_id)
            if pkt is not None:
                if nparams is None or len(pkt.params) == nparams or pkt.error & 0x7F:
                    return pkt
                continue
            if not self.pump(reader, deadline):
                self.note_missing()
                return None

    # ----------------------------------------------------------- the SDK, in one place
    def sdk_result(self, result: int, error: int, servo_id: int, what: str) -> None:
        """An SDK ``(result, error)`` pair becomes an exception here and only here."""
        if result != sdk.COMM_SUCCESS:
            msg = f"servo {servo_id}: {what}: {_SDK_COMM.get(result, f'SDK result {result}')}"
            if result in (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_FAIL):
                raise BusTimeoutError(msg, servo_id=servo_id)
            if result == sdk.COMM_RX_CORRUPT:
                raise ProtocolError(msg, servo_id=servo_id)
            raise BusError(f"dxl://{self.path}: {msg}")
        check_status(error, servo_id, what)

    def broadcast_ping(self) -> dict[int, tuple[int, int]]:
        """The SDK's broadcastPing (waits its full window): ``{id: (model number, firmware)}``."""
        self._need_open()
        self.handler.is_using = False   # a call interrupted by Ctrl-C must not leave the port "busy"
        self.note_missing()             # the SDK reads the port itself: assume anything is left
        data, result = self.packet.broadcastPing(self.handler)
        if result == sdk.COMM_RX_TIMEOUT and not data:
            return {}                   # nobody there: not an error for a scan
        self.sdk_result(result, 0, p2.BROADCAST_ID, "broadcast ping")
        return {int(i): (int(m), int(fw)) for i, (m, fw) in data.items()}

    # ----------------------------------------------------------- transactions
    def ping(self, servo_id: int, timeout: float | None = None) -> tuple[int, int, int] | None:
        """Ping one id: ``(model number, firmware version, error byte)``, or None if nothing answered."""
        self._need_open()
        pkt = p2.instruction_packet(servo_id, p2.Inst.PING)
        self.flush_input()
        self.send(pkt)
        t = self.reply_timeout(len(pkt), 14) if timeout is None else timeout
        st = self.recv_status(servo_id, time.perf_counter() + t, nparams=3)
        if st is None:
            return None
        check_status(st.error, servo_id, "ping")
        if len(st.params) < 3:
            raise ProtocolError(f"servo {servo_id}: ping reply has {len(st.params)} parameters, expected 3",
                                servo_id=servo_id)
        return st.params[0] | st.params[1] << 8, st.params[2], st.error

    def read_item(self, servo_id: int, item: Item, retries: int | None = None) -> tuple[int, int]:
        """Read one item: ``(value, error byte)``, signed as the item is. Never a placeholder:
        no answer → :class:`BusTimeoutError`, an error status → :class:`ProtocolError`."""
        address, size = item.address, item.size
        pkt = p2.instruction_packet(servo_id, p2.Inst.READ, struct.pack("<HH", address, size))
        what = f"read of {item.name} (address {address}, {size} bytes)"
        timeout = self.reply_timeout(len(pkt), 11 + size)
        for _attempt in range((self.retries if retries is None else retries) + 1):
            self.flush_input()
            self.send(pkt)
            st = self.recv_status(servo_id, time.perf_counter() + timeout, nparams=size)
            if st is None:
                continue
            check_status(st.error, servo_id, what)
            if len(st.params) != size:
                raise ProtocolError(f"servo {servo_id}: {what}: {len(st.params)} bytes came back",
                                    servo_id=servo_id)
            return item.decode(st.params), st.error
        raise BusTimeoutError(f"servo {servo_id}: {what}: no status packet", servo_id=servo_id)

    def write_item(self, servo_id: int, item: Item, value: int, retries: int | None = None) -> int:
        """Write one item and wait for its status (framed and stuffed by the codec). Returns ERR.

        The value must fit the item's bytes (signed or not); its range is the servo's to check."""
        address, size = item.address, item.size
        lo, hi = -(1 << (8 * size - 1)), (1 << (8 * size)) - 1
        if not lo <= value <= hi:
            raise InputError(f"write of {item.name} (address {address}): value {value} does not fit "
                             f"{size} bytes")
        pkt = p2.instruction_packet(servo_id, p2.Inst.WRITE, struct.pack("<H", address) + item.encode(value))
        what = f"write of {item.name} (address {address}) = {value}"
        for _attempt in range((self.retries if retries is None else retries) + 1):
            self.flush_input()
            self.send(pkt)
            st = self.recv_status(servo_id, time.perf_counter() + self.reply_timeout(len(pkt), 11), nparams=0)
            if st is not None:
                check_status(st.error, servo_id, what)
                return st.error
        raise BusTimeoutError(f"servo {servo_id}: {what}: no status packet", servo_id=servo_id)

    def reboot(self, servo_id: int) -> bool:
        """Send Reboot to one servo; True if its status came back (it restarts either way)."""
        pkt = p2.instruction_packet(servo_id, p2.Inst.REBOOT)
        self.flush_input()
        self.send(pkt)
        st = self.recv_status(servo_id, time.perf_counter() + self.reply_timeout(len(pkt), 11), nparams=0)
        if st is not None:
            check_status(st.error, servo_id, "reboot")
        return st is not None

    def sync_write(self, item: Item, values: Sequence[tuple[int, int]]) -> None:
        """One Sync Write of ``item`` (no reply), correctly stuffed: ``values`` = ``[(id, value)]``."""
        self.send(p2.instruction_packet(p2.BROADCAST_ID, p2.Inst.SYNC_WRITE, p2.sync_write_params(
            item.address, item.size, [(sid, item.encode(v)) for sid, v in values])), expects_reply=False)

    def group_read(self, items: Sequence[Item], ids: Sequence[int], *, fast: bool,
                   retries: int = 2, budget: float = 0.0) -> list[tuple[int, int, bytes]]:
        """Fast Sync Read (one reply) or Sync Read (one reply per id) of adjacent ``items`` →
        ``[(id, ERR, data)]`` in id order.

        Retries up to ``retries`` times while within ``budget`` s (at least once); then
        :class:`BusTimeoutError` names the first servo that did not answer.
        """
        return GroupReader(self, items, ids, fast=fast).read(retries=retries, budget=budget)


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

    def __init__(self, port: DynamixelPort, item: Item, ids: Sequence[int]):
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

    def __init__(self, port: DynamixelPort, items: Sequence[Item], ids: Sequence[int], *, fast: bool):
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


