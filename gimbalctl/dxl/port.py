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

The cycle (:class:`~gimbalctl.dxl.cycle.SyncWriter` + :class:`~gimbalctl.dxl.cycle.GroupReader`,
in :mod:`gimbalctl.dxl.cycle`) is prepared once and does little
per reply: the packets live in preallocated buffers (the Sync Write's values are packed in
place and its CRC continues from the fixed prefix's; the reply is read with ``readv`` into
a buffer of the whole expected length, in one call when it is there); CRCs go two bytes
per table lookup; the input is flushed only when something may be left in it (see
:meth:`DynamixelPort.flush_input`); and a reply due within ``spin_us`` is awaited by a
bounded spin where that has proved faster than blocking in ``poll()`` (see
:meth:`gimbalctl.dxl.cycle.GroupReader._choose_spin`). Four system calls per cycle: two writes, a poll, a read.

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
from ..control_table import BAUD_CODES, RETURN_DELAY_TIME, RETURN_DELAY_UNIT, Item
from ..errors import BusError, BusTimeoutError, InputError, PortInUseError, ProtocolError
from .cycle import GroupReader, StatusReader
from .usb import describe_holder, port_holder, serial_ports, set_latency_timer

__all__ = ["DynamixelPort", "check_status", "check_baud", "SDK_BAUDS", "SERVO_BAUDS"]

log = logging.getLogger("gimbalctl.dxl")

#: After a reply that did not come (or came corrupt), input is flushed before every transaction
#: for this long (s): a late reply may still arrive (a servo answers within its Return Delay
#: Time, ≤ 0.5 ms; an adapter holds bytes for at most its latency timer, ≤ 255 ms).
STALE_S = 1.0
#: Default bounded spin for a reply that is due (s); see :class:`DynamixelPort`.
SPIN_S = 100e-6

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

    def group_read(self, items: Sequence[Item], ids: Sequence[int], *, fast: bool,
                   retries: int = 2, budget: float = 0.0) -> list[tuple[int, int, bytes]]:
        """Fast Sync Read (one reply) or Sync Read (one reply per id) of adjacent ``items`` →
        ``[(id, ERR, data)]`` in id order.

        Retries up to ``retries`` times while within ``budget`` s (at least once); then
        :class:`BusTimeoutError` names the first servo that did not answer.
        """
        return GroupReader(self, items, ids, fast=fast).read(retries=retries, budget=budget)
