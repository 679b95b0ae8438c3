"""Dynamixel Protocol 2.0 packet codec: CRC-16, byte stuffing, packets, fast-read replies.

Written from the ROBOTIS e-Manual (see ``/work/shared/reference/dynamixel-protocol2.md``),
independently of dynamixel-sdk, so that the SDK can be tested against it and so that
:mod:`gimbalctl.dxl` can send what the SDK gets wrong (it does not stuff what it
sends) and parse what the SDK throws away (the per-servo error bytes of group reads).

Wire layout::

    instruction  FF FF FD 00 | ID | LEN_L LEN_H | INST | P1 … Pn | CRC_L CRC_H    LEN = n + 3
    status       FF FF FD 00 | ID | LEN_L LEN_H | 55 | ERR | P1 … Pn | CRC_L CRC_H  LEN = n + 4

Stuffing covers INST … Pn (every ``FF FF FD`` becomes ``FF FF FD FD``); the CRC is
taken over the stuffed bytes. :func:`read_packet` reads a packet by its LEN field,
checks the CRC over the raw bytes, then removes stuffing — the way the servo firmware
does — so it also accepts dynamixel-sdk 4.1.0's unstuffed packets.

Errors: a bad CRC or an impossible LEN raises :class:`gimbalctl.errors.ProtocolError`
carrying an extra attribute ``drop`` (an ``int``): how many bytes of the buffer a stream
parser should discard before searching for the next header. :class:`PacketReader`
does exactly that.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

from .errors import ProtocolError

__all__ = [
    "crc16", "stuff", "unstuff", "Inst", "Err", "BROADCAST_ID", "HEADER", "MAX_LEN",
    "instruction_packet", "status_packet", "Packet", "read_packet", "PacketReader",
    "fast_read_reply", "parse_fast_read_reply", "sync_write_params", "sync_read_params",
    "bulk_read_params", "bulk_write_params", "parse_sync_read_params", "parse_sync_write_params",
    "parse_bulk_read_params", "parse_bulk_write_params", "error_name", "protocol_error",
    "CLEAR_MULTITURN_PARAMS", "BACKUP_STORE_PARAMS", "BACKUP_RESTORE_PARAMS",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 252
#: Largest LEN field accepted by :func:`read_packet` (a guard against garbage lengths).
MAX_LEN = 4096

CLEAR_MULTITURN_PARAMS = b"\x01\x44\x58\x4c\x22"   # Clear: reset the multi-turn count
BACKUP_STORE_PARAMS = b"\x01\x43\x54\x52\x4c"      # Control Table Backup: store
BACKUP_RESTORE_PARAMS = b"\x02\x43\x54\x52\x4c"    # Control Table Backup: restore


class Inst:
    """Instruction codes."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    BACKUP = 0x20
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class Err:
    """Status error numbers (bits 0–6 of ERR are a number, bit 7 is the Alert flag)."""

    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7
    ALERT = 0x80


_ERROR_NAMES = {
    Err.NONE: "No Error",
    Err.RESULT_FAIL: "Result Fail",
    Err.INSTRUCTION: "Instruction Error",
    Err.CRC: "CRC Error",
    Err.DATA_RANGE: "Data Range Error",
    Err.DATA_LENGTH: "Data Length Error",
    Err.DATA_LIMIT: "Data Limit Error",
    Err.ACCESS: "Access Error",
}


def error_name(err: int) -> str:
    """Human name of a status ERR byte: ``0x04`` → ``"Data Range Error"``,
    ``0x84`` → ``"Data Range Error + Alert"``, ``0x80`` → ``"Alert"``."""
    num = err & 0x7F
    alert = bool(err & Err.ALERT)
    if num == 0 and alert:
        return "Alert"
    name = _ERROR_NAMES.get(num, f"Unknown Error {num}")
    return name + (" + Alert" if alert else "")


# --------------------------------------------------------------------------- CRC

def _make_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x8005) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0, not reflected, no final XOR).

    Pass the previous result as ``crc`` to continue a running CRC over more bytes.
    """
    t = _CRC_TABLE
    for b in bytes(data):
        crc = ((crc << 8) ^ t[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


# --------------------------------------------------------------------------- stuffing

_PATTERN = b"\xff\xff\xfd"


def stuff(body: bytes) -> bytes:
    """Byte stuffing of INST … last parameter: every ``FF FF FD`` → ``FF FF FD FD``."""
    if _PATTERN not in body:
        return bytes(body)
    return bytes(body).replace(_PATTERN, _PATTERN + b"\xfd")


def unstuff(body: bytes) -> bytes:
    """Inverse of :func:`stuff`: every ``FF FF FD FD`` → ``FF FF FD``.

    Bytes that were never stuffed (``FF FF FD`` followed by anything but ``FD``) pass
    unchanged, which is what makes dynamixel-sdk's unstuffed packets readable.
    """
    body = bytes(body)
    if _PATTERN + b"\xfd" not in body:
        return body
    return body.replace(_PATTERN + b"\xfd", _PATTERN)


# --------------------------------------------------------------------------- packets

def _check_id(servo_id: int, *, broadcast: bool = True) -> None:
    if not (0 <= servo_id <= MAX_ID or (broadcast and servo_id == BROADCAST_ID)):
        raise ValueError(f"servo id {servo_id}: expected 0..{MAX_ID}" + (" or 254 (broadcast)" if broadcast else ""))


def _frame(servo_id: int, body: bytes, *, stuffed: bool = True) -> bytes:
    if stuffed:
        body = stuff(body)
    length = len(body) + 2
    head = HEADER + bytes((servo_id, length & 0xFF, length >> 8))
    pkt = head + body
    crc = crc16(pkt)
    return pkt + bytes((crc & 0xFF, crc >> 8))


def instruction_packet(servo_id: int, inst: int, params: bytes = b"") -> bytes:
    """A complete, correctly stuffed instruction packet (LEN and CRC filled in)."""
    _check_id(servo_id)
    if not 0 <= inst <= 0xFF:
        raise ValueError(f"instruction 0x{inst:X}: expected one byte")
    return _frame(servo_id, bytes((inst,)) + bytes(params))


def status_packet(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """A complete, correctly stuffed status packet (instruction 0x55, ERR, parameters)."""
    _check_id(servo_id)
    if not 0 <= error <= 0xFF:
        raise ValueError(f"status error 0x{error:X}: expected one byte")
    return _frame(servo_id, bytes((Inst.STATUS, error)) + bytes(params))


class Packet(NamedTuple):
    """A decoded packet. ``params`` are unstuffed; ``error`` is the ERR byte of a status
    packet (then ``params`` excludes it) and ``None`` for an instruction packet."""

    id: int
    instruction: int
    params: bytes
    error: int | None


def protocol_error(message: str, drop: int, *, servo_id: int | None = None,
                   error: int | None = None) -> ProtocolError:
    """A :class:`ProtocolError` with the ``drop`` attribute (bytes to discard to resync)."""
    e = ProtocolError(message, servo_id=servo_id, error=error)
    e.drop = drop  # type: ignore[attr-defined]
    return e


def read_packet(buf: bytes | bytearray, *, stuffed: bool = True,
                max_len: int = MAX_LEN) -> tuple[Packet | None, int]:
    """Decode the first packet in ``buf``.

    Returns ``(packet, consumed)`` where ``consumed`` counts every byte up to the end of
    the packet (leading garbage included). When no complete packet is there yet, returns
    ``(None, n)``: the first ``n`` bytes can never start a packet and may be discarded.

    The packet is read by its LEN field, its CRC is checked over the raw bytes, then the
    body is unstuffed (unless ``stuffed=False``, for fast-read replies, which are never
    stuffed). A bad CRC or an impossible LEN raises :class:`ProtocolError` with
    ``.drop`` = bytes to discard (through the first header byte) before searching again.
    """
    b = bytes(buf)
    start = b.find(HEADER)
    if start < 0:
        # keep a trailing partial header (FF, FF FF, FF FF FD)
        keep = 0
        for k in (3, 2, 1):
            if len(b) >= k and b[-k:] == HEADER[:k]:
                keep = k
                break
        return None, len(b) - keep
    if len(b) < start + 7:
        return None, start
    servo_id = b[start + 4]
    length = b[start + 5] | (b[start + 6] << 8)
    if length < 3 or length > max_len:
        raise protocol_error(f"packet for id {servo_id}: impossible LEN {length} (expected 3..{max_len})",
                             start + 1, servo_id=servo_id)
    end = start + 7 + length
    if len(b) < end:
        return None, start
    raw = b[start:end]
    want = raw[-2] | (raw[-1] << 8)
    got = crc16(raw[:-2])
    if want != got:
        raise protocol_error(f"packet for id {servo_id}: bad CRC {want:04X}, computed {got:04X}",
                             start + 1, servo_id=servo_id)
    body = raw[7:-2]
    if stuffed:
        body = unstuff(body)
    inst = body[0]
    if inst == Inst.STATUS:
        if len(body) < 2:
            raise protocol_error(f"status packet from id {servo_id} without an error byte", end,
                                 servo_id=servo_id)
        return Packet(servo_id, inst, body[2:], body[1]), end
    return Packet(servo_id, inst, body[1:], None), end


class PacketReader:
    """Incremental stream parser: :meth:`feed` bytes, get the complete packets.

    Bytes that cannot start a packet are discarded; a packet with a bad CRC or LEN is
    skipped (counted in :attr:`errors`, the last one kept in :attr:`last_error`) and the
    parser resynchronises on the next header.
    """

    def __init__(self, *, max_len: int = MAX_LEN):
        self.buffer = bytearray()
        self.max_len = max_len
        self.errors = 0
        self.last_error: ProtocolError | None = None

    def feed(self, data: bytes) -> list[Packet]:
        """Append ``data`` and return every packet now complete, in order."""
        self.buffer += data
        out: list[Packet] = []
        while self.buffer:
            try:
                pkt, n = read_packet(self.buffer, max_len=self.max_len)
            except ProtocolError as e:
                self.errors += 1
                self.last_error = e
                del self.buffer[:e.drop]  # type: ignore[attr-defined]
                continue
            del self.buffer[:n]
            if pkt is None:
                break
            out.append(pkt)
        return out

    def clear(self) -> None:
        """Forget buffered bytes (e.g. after an inter-byte gap timeout)."""
        self.buffer.clear()


# --------------------------------------------------------------------------- fast reads

def fast_read_reply(segments: Sequence[tuple[int, int, bytes]]) -> bytes:
    """The single status packet answering Fast Sync/Bulk Read.

    ``segments`` = ``[(error, id, data), …]`` in request order. Each segment ends with
    the running CRC over every byte from the first 0xFF through its data; the last one
    is the packet CRC. Not stuffed (the protocol says so).
    """
    if not segments:
        raise ValueError("fast_read_reply: need at least one segment")
    length = 1 + sum(len(d) + 4 for _, _, d in segments)
    out = bytearray(HEADER + bytes((BROADCAST_ID, length & 0xFF, length >> 8, Inst.STATUS)))
    crc = crc16(out)
    for err, sid, data in segments:
        chunk = bytes((err, sid)) + bytes(data)
        out += chunk
        crc = crc16(chunk, crc)
        out += bytes((crc & 0xFF, crc >> 8))
        crc = crc16(out[-2:], crc)
    return bytes(out)


def parse_fast_read_reply(packet_bytes: bytes, expected: Sequence[tuple[int, int]]) -> list[tuple[int, int, bytes]]:
    """Decode a Fast Sync/Bulk Read reply: ``expected`` = ``[(id, length), …]`` in
    request order → ``[(id, error, data), …]``.

    Checks the header, broadcast ID, LEN, and every running CRC; a mismatch raises
    :class:`ProtocolError` naming the servo whose segment is wrong. ``packet_bytes`` must
    start at the header (leading bytes before it are skipped).
    """
    b = bytes(packet_bytes)
    start = b.find(HEADER)
    if start < 0:
        raise ProtocolError("fast read reply: no FF FF FD 00 header")
    b = b[start:]
    if len(b) < 8:
        raise ProtocolError(f"fast read reply: only {len(b)} bytes")
    if b[4] != BROADCAST_ID:
        raise ProtocolError(f"fast read reply: id {b[4]}, expected 254 (broadcast)", servo_id=b[4])
    if b[7] != Inst.STATUS:
        raise ProtocolError(f"fast read reply: instruction 0x{b[7]:02X}, expected 0x55 (status)")
    length = b[5] | (b[6] << 8)
    want_len = 1 + sum(n + 4 for _, n in expected)
    if length != want_len:
        raise ProtocolError(f"fast read reply: LEN {length}, expected {want_len} for "
                            f"{len(expected)} servos")
    if len(b) < 7 + length:
        raise ProtocolError(f"fast read reply: {len(b)} bytes, LEN says {7 + length}")
    pos = 8
    crc = crc16(b[:pos])
    out: list[tuple[int, int, bytes]] = []
    for sid, n in expected:
        err, got_id = b[pos], b[pos + 1]
        data = b[pos + 2:pos + 2 + n]
        crc = crc16(b[pos:pos + 2 + n], crc)
        seg_crc = b[pos + 2 + n] | (b[pos + 3 + n] << 8)
        if got_id != sid:
            raise ProtocolError(f"fast read reply: segment {len(out)} is from id {got_id}, "
                                f"expected id {sid}", servo_id=sid)
        if seg_crc != crc:
            raise ProtocolError(f"fast read reply: bad running CRC {seg_crc:04X} in the segment of "
                                f"id {sid}, computed {crc:04X}", servo_id=sid)
        crc = crc16(b[pos + 2 + n:pos + 4 + n], crc)
        out.append((sid, err, data))
        pos += n + 4
    return out


# --------------------------------------------------------------------------- group parameters

def _u16(v: int) -> bytes:
    return bytes((v & 0xFF, (v >> 8) & 0xFF))


def _check_addr(address: int, size: int) -> None:
    if not (0 <= address <= 0xFFFF and 0 <= size <= 0xFFFF):
        raise ValueError(f"address {address} / length {size}: expected 0..65535")


def sync_write_params(address: int, size: int, items: Sequence[tuple[int, bytes]]) -> bytes:
    """Sync Write parameters: address, length, then ``id, data`` per servo (data = ``size`` bytes)."""
    _check_addr(address, size)
    out = bytearray(_u16(address) + _u16(size))
    for sid, data in items:
        _check_id(sid, broadcast=False)
        if len(data) != size:
            raise ValueError(f"sync write: data for id {sid} has {len(data)} bytes, expected {size}")
        out.append(sid)
        out += data
    return bytes(out)


def sync_read_params(address: int, size: int, ids: Sequence[int]) -> bytes:
    """Sync Read / Fast Sync Read parameters: address, length, the ids."""
    _check_addr(address, size)
    for sid in ids:
        _check_id(sid, broadcast=False)
    return _u16(address) + _u16(size) + bytes(ids)


def bulk_read_params(items: Sequence[tuple[int, int, int]]) -> bytes:
    """Bulk Read / Fast Bulk Read parameters from ``[(id, address, length), …]``."""
    out = bytearray()
    for sid, address, size in items:
        _check_id(sid, broadcast=False)
        _check_addr(address, size)
        out.append(sid)
        out += _u16(address) + _u16(size)
    return bytes(out)


def bulk_write_params(items: Sequence[tuple[int, int, bytes]]) -> bytes:
    """Bulk Write parameters from ``[(id, address, data), …]``."""
    out = bytearray()
    for sid, address, data in items:
        _check_id(sid, broadcast=False)
        _check_addr(address, len(data))
        out.append(sid)
        out += _u16(address) + _u16(len(data)) + bytes(data)
    return bytes(out)


def parse_sync_read_params(params: bytes) -> tuple[int, int, list[int]]:
    """Inverse of :func:`sync_read_params` → ``(address, length, ids)``; ValueError if short."""
    if len(params) < 4:
        raise ValueError(f"sync read parameters: {len(params)} bytes, need at least 4")
    return params[0] | params[1] << 8, params[2] | params[3] << 8, list(params[4:])


def parse_sync_write_params(params: bytes) -> tuple[int, int, list[tuple[int, bytes]]]:
    """Inverse of :func:`sync_write_params` → ``(address, length, [(id, data)])``; ValueError
    if the parameter count does not fit the length."""
    if len(params) < 4:
        raise ValueError(f"sync write parameters: {len(params)} bytes, need at least 4")
    address, size = params[0] | params[1] << 8, params[2] | params[3] << 8
    rest = params[4:]
    if len(rest) % (size + 1):
        raise ValueError(f"sync write parameters: {len(rest)} bytes after the header is not a "
                         f"multiple of 1 + length ({size + 1})")
    return address, size, [(rest[i], rest[i + 1:i + 1 + size]) for i in range(0, len(rest), size + 1)]


def parse_bulk_read_params(params: bytes) -> list[tuple[int, int, int]]:
    """Inverse of :func:`bulk_read_params` → ``[(id, address, length)]``."""
    if len(params) % 5:
        raise ValueError(f"bulk read parameters: {len(params)} bytes is not a multiple of 5")
    return [(params[i], params[i + 1] | params[i + 2] << 8, params[i + 3] | params[i + 4] << 8)
            for i in range(0, len(params), 5)]


def parse_bulk_write_params(params: bytes) -> list[tuple[int, int, bytes]]:
    """Inverse of :func:`bulk_write_params` → ``[(id, address, data)]``."""
    out = []
    i = 0
    while i < len(params):
        if len(params) - i < 5:
            raise ValueError(f"bulk write parameters: {len(params) - i} trailing bytes at offset {i}")
        sid, address, size = params[i], params[i + 1] | params[i + 2] << 8, params[i + 3] | params[i + 4] << 8
        data = params[i + 5:i + 5 + size]
        if len(data) != size:
            raise ValueError(f"bulk write parameters: id {sid} announces {size} bytes, {len(data)} present")
        out.append((sid, address, data))
        i += 5 + size
    return out
