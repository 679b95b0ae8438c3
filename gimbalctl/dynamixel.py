"""``dxl://`` — the gimbal's servos through dynamixel-sdk, Protocol 2.0.

URL: ``dxl:///dev/ttyUSB0?baud=4000000`` (or the emulator's pty). Options (URL
query or keyword arguments to :func:`gimbalctl.bus.open_bus`):

=================  ==========================================================
``baud``           bits/s; default ``[bus] baud`` of the config
``latency_ms``     USB latency timer to set and to size timeouts by; default
                   ``[bus] latency_timer_ms`` (1)
``timeout_ms``     per-attempt reply timeout; default: wire time + Return
                   Delay Time + 2 × latency timer + 2 ms (the SDK's rule)
``retries``        extra attempts of a transaction before ``BusTimeoutError``
                   (2); a cycle's read retries only within the cycle budget
                   (1 / ``[bus] rate_hz``), but always at least once
``read``           ``auto`` (fast sync read if every firmware ≥ 45), ``fast``
                   or ``sync``
``configure``      write the EEPROM settings at open (``1``) or not (``0``)
``watchdog_ms``    bus watchdog; default ``[bus] watchdog_ms`` (100); 0 = off
``recover``        ``1``: reboot a servo that latches a hardware error, restore
                   its RAM settings and re-enable its torque from where it is,
                   at most once per ``recover_interval_s`` (10) per servo;
                   ``0`` (default): the error bits are reported in
                   ``ServoState.errors`` (the controller raises ``ServoFault``)
=================  ==========================================================

What goes over the wire: the SDK's :class:`PortHandler` opens the port (and
its ``LATENCY_TIMER`` constant, which sizes every SDK packet timeout, is set to
the latency timer); ``scan --method broadcast`` uses its broadcastPing. Every
packet of the bus itself is framed and parsed by :mod:`gimbalctl.protocol2`,
because dynamixel-sdk 4.1.0 does not byte-stuff what it sends (a goal of
−131073 = ``FF FF FD FF`` would go out corrupt) and its group reads throw each
servo's error byte, Alert bit included, away. Replies are awaited with
``poll()`` rather than the SDK's busy loop, which starves an emulator sharing
the process (measured over the pty: p99 2.8 ms and 8 timeouts in 3000 reads
with the SDK's readTxRx, p99 0.19 ms and none this way).

Start-up (:meth:`DynamixelBus.open`): the USB latency timer is set to 1 ms via
sysfs where the adapter exposes it; every configured id is pinged (a missing
servo → :class:`BusTimeoutError` naming id and joint, nothing moves); model
numbers are checked against the config; firmware versions are read; EEPROM
settings (Operating Mode, Drive Mode 0, Return Delay Time 0, Min/Max Position
Limit = the joint limits in mode 3) are written only where they differ and
only with torque off; the bus watchdog (``[bus] watchdog_ms``) is armed;
present positions are read (``initial_positions``) before torque can go on.

Each cycle is one sync write of Goal Position and one fast sync read of
Present Velocity + Present Position (plain sync read for firmware < 45). A
servo whose status carries the Alert bit has its Hardware Error Status (70)
read once and reported until a reboot clears it. Torque on refuses a latched
error (``ServoFault``) and a joint outside its limits (``LimitError``); with
no goal written yet it holds the present position. After the host has been
silent for most of the watchdog window (the servos may have stopped and would
refuse goals), the watchdog is re-armed before the next goal goes out.

Safety: torque goes off on :meth:`close`, when a ``with`` block exits by an
exception, on Ctrl-C, on SIGTERM (turned into :class:`KeyboardInterrupt` when
nobody else handles it) and at interpreter exit; if the host dies, the armed
bus watchdog stops the servos. Not thread-safe: one thread owns a bus.
"""
from __future__ import annotations

import atexit
import errno
import logging
import math
import os
import select
import signal
import struct
import termios
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import dynamixel_sdk as sdk
from dynamixel_sdk import port_handler as sdk_port_handler

from . import protocol2 as p2
from .bus import ADDR, Clock, ServoBus, WallClock, pop_bool, pop_float
from .config import CENTER_TICK, SERVO_MODELS, GimbalConfig
from .errors import (BusError, BusTimeoutError, ConfigError, InputError, LimitError, ProtocolError,
                     ServoFault, decode_hardware_error)

__all__ = [
    "DynamixelBus", "DynamixelPort", "Found", "scan", "model_name", "SDK_BAUDS", "SERVO_BAUDS",
    "BAUD_CODES", "latency_timer_path", "set_latency_timer", "FAST_READ_MIN_FIRMWARE",
    "ServoInfo", "parse_ids", "serial_ports", "check_baud",
]

log = logging.getLogger("gimbalctl.dynamixel")

#: Baud rates an X-series servo supports (Baud Rate register code → bits/s).
BAUD_CODES = {9600: 0, 57600: 1, 115200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5,
              4_000_000: 6, 4_500_000: 7}
#: Baud rates dynamixel-sdk 4.1.0's PortHandler accepts (it refuses 4 500 000).
SDK_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000,
             1152000, 2000000, 2500000, 3000000, 3500000, 4000000)
#: What ``scan --all-bauds`` tries: X-series rates the SDK can open, fastest first.
SERVO_BAUDS = tuple(sorted((b for b in BAUD_CODES if b in SDK_BAUDS), reverse=True))
FAST_READ_MIN_FIRMWARE = 45       # X430/X540: Fast Sync/Bulk Read
WATCHDOG_MIN_FIRMWARE = 38        # Drive Mode and Bus Watchdog
DEFAULT_RETURN_DELAY_US = 500     # factory Return Delay Time (250 × 2 µs)

_MODEL_NUMBERS_EXTRA = {1000: "XH430-W350", 1010: "XH430-W210", 1030: "XM430-W210", 1080: "XC430-W240",
                        1100: "XH540-W270", 1130: "XM540-W150", 1200: "XL330-M288", 1220: "XC330-T288"}
_model_names: dict[int, str] | None = None


def model_name(number: int) -> str:
    """Model number → name, e.g. 1020 → ``"XM430-W350"`` (``"model 1234"`` when unknown)."""
    global _model_names
    if _model_names is None:
        names: dict[int, str] = {}
        # the SDK wheel ships a model-number table (dynamixel_easy_sdk/control_table/dynamixel.model)
        try:
            import importlib.util
            spec = importlib.util.find_spec("dynamixel_easy_sdk")
            if spec is not None and spec.submodule_search_locations:
                table = Path(list(spec.submodule_search_locations)[0]) / "control_table" / "dynamixel.model"
                for line in table.read_text().splitlines()[1:]:
                    num, _, file = line.partition("\t")
                    if num.strip().isdigit() and file.endswith(".model"):
                        names[int(num)] = file[:-6].upper().replace("_", "-")
        except (OSError, ImportError, ValueError):
            pass
        names.update(_MODEL_NUMBERS_EXTRA)
        names.update({m.model_number: m.name for m in SERVO_MODELS.values()})
        _model_names = names
    return _model_names.get(number, f"model {number}")


# --------------------------------------------------------------------------- options

def _opt_int(options: dict[str, Any], key: str, default: int, lo: int, hi: int) -> int:
    v = options.pop(key, default)
    try:
        x = int(str(v), 0) if isinstance(v, str) else int(v)
    except (TypeError, ValueError):
        raise InputError(f"dxl:// option {key}={v!r}: expected an integer in {lo}..{hi}") from None
    if not lo <= x <= hi:
        raise InputError(f"dxl:// option {key}={x}: expected {lo}..{hi}")
    return x


def _opt_float(options: dict[str, Any], key: str, default: float | None, lo: float,
               hi: float) -> float | None:
    return pop_float(options, key, default, "dxl", lo, hi)


def _opt_bool(options: dict[str, Any], key: str, default: bool) -> bool:
    return pop_bool(options, key, default, "dxl")


def check_baud(baud: int, where: str) -> int:
    """``baud`` if dynamixel-sdk can open it and X-series servos speak it; else InputError naming ``where``."""
    if baud not in BAUD_CODES:
        raise InputError(f"{where}: baud {baud} is not an X-series rate; expected one of "
                         f"{', '.join(map(str, BAUD_CODES))}")
    if baud not in SDK_BAUDS:
        raise InputError(f"{where}: baud {baud} is refused by dynamixel-sdk's PortHandler; "
                         f"the fastest it opens is 4000000")
    return baud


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


# --------------------------------------------------------------------------- latency timer

#: Where Linux exposes USB serial adapters (FTDI: ``<tty>/latency_timer``, in ms).
SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")


def latency_timer_path(port: str) -> Path | None:
    """The sysfs latency-timer file of a USB serial adapter (FTDI), or None when there is none."""
    try:
        name = os.path.basename(os.path.realpath(port))
    except OSError:
        return None
    p = SYSFS_USB_SERIAL / name / "latency_timer"
    return p if p.exists() else None


def set_latency_timer(port: str, ms: int) -> tuple[int | None, str]:
    """Set the adapter's USB latency timer to ``ms`` (ms) via sysfs.

    Returns ``(effective_ms or None when the adapter has no such timer, note)``; the
    note tells the user how to set it when this process may not.
    """
    path = latency_timer_path(port)
    name = os.path.basename(os.path.realpath(port))
    if path is None:
        if name.startswith("ttyUSB"):
            return None, (f"{port}: no {SYSFS_USB_SERIAL / name / 'latency_timer'}; "
                          "if this is an FTDI adapter (U2D2), set its latency timer to 1 ms "
                          "or every read may wait up to 16 ms")
        return None, ""
    try:
        current = int(path.read_text().strip())
    except (OSError, ValueError):
        current = None
    if current is not None and current <= ms:
        return current, ""
    try:
        path.write_text(f"{ms}\n")
        return int(path.read_text().strip()), ""
    except (OSError, ValueError) as e:
        how = (f"echo {ms} | sudo tee {path}   (or a udev rule: ACTION==\"add\", SUBSYSTEM==\"usb-serial\", "
               f"DRIVER==\"ftdi_sio\", ATTR{{latency_timer}}=\"{ms}\")")
        return current, (f"{port}: cannot set the USB latency timer to {ms} ms "
                         f"({getattr(e, 'strerror', None) or e}); it is {current} ms, so every read may "
                         f"wait that long. Set it with: {how}")


def serial_ports() -> list[str]:
    """Serial ports a Dynamixel adapter may be on: /dev/serial/by-id/*, ttyUSB*, ttyACM*."""
    import glob
    return sorted(glob.glob("/dev/serial/by-id/*")) + sorted(glob.glob("/dev/ttyUSB*")) + \
        sorted(glob.glob("/dev/ttyACM*"))


# --------------------------------------------------------------------------- the port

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


def _check_status_error(error: int, servo_id: int, what: str) -> None:
    """Raise :class:`ProtocolError` for a status error number (bits 0–6); the Alert bit passes."""
    if error & 0x7F:
        raise ProtocolError(f"servo {servo_id}: {what}: {p2.error_name(error)}",
                            servo_id=servo_id, error=error)


class DynamixelPort:
    """One serial port speaking Protocol 2.0: the SDK's PortHandler plus the codec.

    Timeouts are in seconds. Every method raises (``BusTimeoutError``,
    ``ProtocolError``, ``BusError``); none returns a placeholder value.
    """

    def __init__(self, path: str, baud: int, *, latency_ms: int = 1, timeout_ms: float | None = None,
                 retries: int = 2):
        self.path = path
        self.retries = retries           # extra attempts of a read or write without a reply
        self.baud = check_baud(int(baud), f"dxl://{path}")
        self.latency_ms = latency_ms
        self.latency_note = ""
        self.timeout_ms = timeout_ms
        self.return_delay_s = DEFAULT_RETURN_DELAY_US * 1e-6
        self.handler: sdk.PortHandler | None = None
        self.packet = sdk.PacketHandler(2.0)
        self._fd = -1
        self._poll: Any = None
        self.tx_count = 0          # instruction packets sent (for tests and benchmarks)
        self.last_tx = 0.0         # perf_counter s of the last packet sent
        self.tx_log: list[bytes] | None = None   # set to a list to record every packet sent

    # ----------------------------------------------------------- open / close
    def open(self) -> None:
        """Open the port with the SDK's PortHandler; set the latency timer; size the SDK timeouts."""
        h = sdk.PortHandler(self.path)
        try:
            ok = h.setBaudRate(self.baud)      # opens the port
        except Exception as e:                 # serial.SerialException, OSError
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
        """Discard stale input (late replies) before a new transaction."""
        self._need_open()
        try:
            termios.tcflush(self._fd, termios.TCIFLUSH)
        except (OSError, termios.error) as e:
            raise BusError(f"dxl://{self.path}: port lost ({e})") from None

    def send(self, packet: bytes) -> None:
        """Write one complete instruction packet."""
        self._need_open()
        if self.tx_log is not None:
            self.tx_log.append(bytes(packet))
        view = memoryview(packet)
        try:
            while view:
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

    def pump(self, reader: "_StatusReader", deadline: float) -> bool:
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
            if not poll.poll(rem * 1e3 if rem > 0 else 0):
                if rem <= 0:
                    return None
                continue
            try:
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

    def recv_status(self, servo_id: int, deadline: float, reader: "_StatusReader | None" = None,
                    nparams: int | None = None) -> p2.Packet | None:
        """The next status packet from ``servo_id`` before ``deadline``, or None.

        Packets from other ids are skipped; so are error-free ones whose parameter count is
        not ``nparams`` (a late reply to an earlier instruction). Pass one ``reader`` to
        several calls to keep packets that arrived together (the replies of a sync read).
        """
        reader = reader or _StatusReader()
        while True:
            pkt = reader.take(servo_id)
            if pkt is not None:
                if nparams is None or len(pkt.params) == nparams or pkt.error & 0x7F:
                    return pkt
                continue
            if not self.pump(reader, deadline):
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
        _check_status_error(error, servo_id, what)

    def broadcast_ping(self) -> dict[int, tuple[int, int]]:
        """The SDK's broadcastPing (waits its full window): ``{id: (model number, firmware)}``."""
        self._need_open()
        self.handler.is_using = False   # a call interrupted by Ctrl-C must not leave the port "busy"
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
        _check_status_error(st.error, servo_id, "ping")
        if len(st.params) < 3:
            raise ProtocolError(f"servo {servo_id}: ping reply has {len(st.params)} parameters, expected 3",
                                servo_id=servo_id)
        return st.params[0] | st.params[1] << 8, st.params[2], st.error

    def read(self, servo_id: int, address: int, size: int, retries: int | None = None) -> tuple[int, int]:
        """Read one item: ``(value, error byte)``; 4-byte items are signed. Never a placeholder:
        no answer → :class:`BusTimeoutError`, an error status → :class:`ProtocolError`."""
        if size not in (1, 2, 4):
            raise InputError(f"read of address {address}: size {size} must be 1, 2 or 4")
        pkt = p2.instruction_packet(servo_id, p2.Inst.READ, struct.pack("<HH", address, size))
        what = f"read of address {address} ({size} bytes)"
        timeout = self.reply_timeout(len(pkt), 11 + size)
        for _attempt in range((self.retries if retries is None else retries) + 1):
            self.flush_input()
            self.send(pkt)
            st = self.recv_status(servo_id, time.perf_counter() + timeout, nparams=size)
            if st is None:
                continue
            _check_status_error(st.error, servo_id, what)
            if len(st.params) != size:
                raise ProtocolError(f"servo {servo_id}: {what}: {len(st.params)} bytes came back",
                                    servo_id=servo_id)
            return int.from_bytes(st.params, "little", signed=size == 4), st.error
        raise BusTimeoutError(f"servo {servo_id}: {what}: no status packet", servo_id=servo_id)

    def write(self, servo_id: int, address: int, size: int, value: int, retries: int | None = None) -> int:
        """Write one item and wait for its status (framed and stuffed by the codec). Returns ERR."""
        if size not in (1, 2, 4):
            raise InputError(f"write of address {address}: size {size} must be 1, 2 or 4")
        lo, hi = -(1 << (8 * size - 1)), (1 << (8 * size)) - 1
        if not lo <= value <= hi:
            raise InputError(f"write of address {address}: value {value} does not fit {size} bytes")
        data = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
        pkt = p2.instruction_packet(servo_id, p2.Inst.WRITE, struct.pack("<H", address) + data)
        what = f"write of address {address} = {value}"
        for _attempt in range((self.retries if retries is None else retries) + 1):
            self.flush_input()
            self.send(pkt)
            st = self.recv_status(servo_id, time.perf_counter() + self.reply_timeout(len(pkt), 11), nparams=0)
            if st is not None:
                _check_status_error(st.error, servo_id, what)
                return st.error
        raise BusTimeoutError(f"servo {servo_id}: {what}: no status packet", servo_id=servo_id)

    def reboot(self, servo_id: int) -> bool:
        """Send Reboot to one servo; True if its status came back (it restarts either way)."""
        pkt = p2.instruction_packet(servo_id, p2.Inst.REBOOT)
        self.flush_input()
        self.send(pkt)
        st = self.recv_status(servo_id, time.perf_counter() + self.reply_timeout(len(pkt), 11), nparams=0)
        if st is not None:
            _check_status_error(st.error, servo_id, "reboot")
        return st is not None

    def sync_write(self, address: int, size: int, items: Sequence[tuple[int, bytes]]) -> None:
        """One Sync Write (no reply), correctly stuffed."""
        self.send(p2.instruction_packet(p2.BROADCAST_ID, p2.Inst.SYNC_WRITE,
                                        p2.sync_write_params(address, size, items)))

    def group_read(self, address: int, size: int, ids: Sequence[int], *, fast: bool,
                   retries: int = 2, budget: float = 0.0) -> list[tuple[int, int, bytes]]:
        """Fast Sync Read (one reply) or Sync Read (one reply per id) → ``[(id, ERR, data)]`` in id order.

        Retries up to ``retries`` times while within ``budget`` s (at least once); then
        :class:`BusTimeoutError` names the first servo that did not answer.
        """
        reader = GroupReader(self, address, size, ids, fast=fast)
        return reader.read(retries=retries, budget=budget)


class _StatusReader(p2.PacketReader):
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


class GroupReader:
    """A prepared group read of the same items every cycle (the instruction is built once)."""

    def __init__(self, port: DynamixelPort, address: int, size: int, ids: Sequence[int], *, fast: bool):
        self.port, self.address, self.size, self.ids, self.fast = port, address, size, tuple(ids), fast
        inst = p2.Inst.FAST_SYNC_READ if fast else p2.Inst.SYNC_READ
        self.packet = p2.instruction_packet(p2.BROADCAST_ID, inst, p2.sync_read_params(address, size, ids))
        self.expected = [(i, size) for i in ids]
        self.reply_len = 8 + len(ids) * (size + 4) if fast else len(ids) * (11 + size)
        self.timeout = port.reply_timeout(len(self.packet), self.reply_len, 1 if fast else len(ids))
        self._buf = bytearray()

    def read(self, *, retries: int = 2, budget: float = 0.0) -> list[tuple[int, int, bytes]]:
        port = self.port
        port._need_open()
        t0 = time.perf_counter()
        attempt = 0
        last: BusError | None = None
        while True:
            port.flush_input()
            port.send(self.packet)
            try:
                return self._fast() if self.fast else self._plain()
            except (BusTimeoutError, ProtocolError) as e:
                last = e
            attempt += 1
            if attempt > retries or (attempt >= 2 and time.perf_counter() - t0 + self.timeout > budget):
                break
        if isinstance(last, BusTimeoutError):
            raise self._name_missing(last)
        assert last is not None
        raise last

    def _fast(self) -> list[tuple[int, int, bytes]]:
        buf = self._buf
        buf.clear()
        port = self.port
        deadline = time.perf_counter() + self.timeout
        need = self.reply_len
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
        reader = _StatusReader()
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


# --------------------------------------------------------------------------- scan

@dataclass(frozen=True)
class Found:
    """A servo found by :func:`scan`."""

    baud: int
    id: int
    model_number: int
    firmware: int

    @property
    def model(self) -> str:
        return model_name(self.model_number)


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
    reader = _StatusReader()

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


# --------------------------------------------------------------------------- the bus

@dataclass(frozen=True)
class ServoInfo:
    """What start-up learnt about one servo."""

    id: int
    joint: str
    model_number: int
    firmware: int

    @property
    def model(self) -> str:
        return model_name(self.model_number)


_OPEN_BUSES: "weakref.WeakSet[DynamixelBus]" = weakref.WeakSet()
_SIGNAL_STATE: dict[str, Any] = {}


class _Terminated(KeyboardInterrupt):
    """SIGTERM, delivered like Ctrl-C so the same torque-off path runs."""


def _on_sigterm(signum: int, frame: Any) -> None:  # noqa: ARG001
    raise _Terminated()


def _install_signal_guard() -> None:
    """Route SIGTERM into KeyboardInterrupt while a bus is open (only when nobody else handles it)."""
    if "sigterm" in _SIGNAL_STATE or threading.current_thread() is not threading.main_thread():
        return
    try:
        if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
            _SIGNAL_STATE["sigterm"] = signal.signal(signal.SIGTERM, _on_sigterm)
    except (ValueError, OSError):
        pass


def _remove_signal_guard() -> None:
    if _OPEN_BUSES or "sigterm" not in _SIGNAL_STATE:
        return
    if threading.current_thread() is not threading.main_thread():
        return
    old = _SIGNAL_STATE.pop("sigterm")
    try:
        if signal.getsignal(signal.SIGTERM) is _on_sigterm:
            signal.signal(signal.SIGTERM, old)
    except (ValueError, OSError):
        pass


class _SignalsDeferred:
    """Hold Ctrl-C and SIGTERM while torque goes off, so that a second Ctrl-C cannot cut it short;
    the first one caught is handled (its original handler runs) right after.

    Done with Python-level handlers, not a signal mask: a process-directed signal goes to any
    thread that does not block it, and Python runs handlers in the main thread anyway.
    """

    def __enter__(self) -> None:
        self.saved: dict[int, Any] = {}
        self.caught: list[int] = []
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.saved[sig] = signal.signal(sig, self._record)
            except (ValueError, OSError):
                pass

    def _record(self, signum: int, frame: Any) -> None:  # noqa: ARG002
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


@atexit.register
def _close_all() -> None:
    for bus in list(_OPEN_BUSES):
        try:
            bus.close()
        except Exception:  # noqa: BLE001 - best effort at exit
            pass


class DynamixelBus(ServoBus):
    """The gimbal's three X-series servos over dynamixel-sdk (``dxl:///dev/ttyUSB0?baud=4000000``).

    See the module docstring for options and behaviour. Extra attributes after
    open: ``servos`` (:class:`ServoInfo` per joint), ``initial_positions``
    (ticks read before torque can go on), ``eeprom_writes`` (``(id, address,
    value)`` written at configure), ``fast_read`` (bool), ``recoveries``.
    """

    scheme = "dxl"

    def __init__(self, config: GimbalConfig, path: str = "/dev/ttyUSB0", **options: Any):
        super().__init__(config, path=path, **options)
        opts = dict(options)
        baud = _opt_int(opts, "baud", config.bus.baud, 0, 10**8)
        latency = _opt_int(opts, "latency_ms", config.bus.latency_timer_ms, 1, 255)
        timeout_ms = _opt_float(opts, "timeout_ms", None, 0.1, 10_000)
        self.retries = _opt_int(opts, "retries", 2, 0, 100)
        self.read_mode = str(opts.pop("read", "auto"))
        if self.read_mode not in ("auto", "fast", "sync"):
            raise InputError(f"dxl:// option read={self.read_mode!r}: expected auto, fast or sync")
        self.auto_configure = _opt_bool(opts, "configure", True)
        self.recover = _opt_bool(opts, "recover", False)
        self.recover_interval = _opt_float(opts, "recover_interval_s", 10.0, 0.0, 3600.0) or 0.0
        self.watchdog_ms = _opt_int(opts, "watchdog_ms", config.bus.watchdog_ms, 0, 2540)
        period_ms = 1000.0 / config.bus.rate_hz
        if self.watchdog_ms and self.watchdog_ms < 3 * period_ms:
            # a watchdog shorter than a few control periods would stop the servos between goals
            wd = min(2540, 20 * math.ceil(3 * period_ms / 20))
            log.warning("bus watchdog %d ms is shorter than 3 control periods at %g Hz: using %d ms",
                        self.watchdog_ms, config.bus.rate_hz, wd)
            self.watchdog_ms = wd
        if opts:
            raise InputError(f"dxl:// options {', '.join(sorted(opts))} are unknown; known: baud, latency_ms, "
                             "timeout_ms, retries, read, configure, recover, recover_interval_s, watchdog_ms")
        if not path:
            raise InputError("dxl:// URL needs a port path, e.g. dxl:///dev/ttyUSB0?baud=4000000")
        self.path = path
        self.port = DynamixelPort(path, baud, latency_ms=latency, timeout_ms=timeout_ms, retries=self.retries)
        self._clock = WallClock()
        self._ids = tuple(j.id for j in config.joints)
        self.servos: tuple[ServoInfo, ...] = ()
        self.initial_positions: tuple[int, int, int] | None = None
        self.eeprom_writes: list[tuple[int, int, int]] = []
        self.recoveries: list[tuple[float, int, int]] = []   # (time, servo id, bits)
        self.fast_read = False
        self._configured = False
        self._reader: GroupReader | None = None
        self._goal_struct = struct.Struct("<HHBiBiBi")
        self._hw_bits: dict[int, int] = {}          # latched Hardware Error Status per id
        self._last_recovery: dict[int, float] = {}
        self._ram: dict[tuple[int, int], tuple[int, int]] = {}   # RAM settings to restore after reboot
        self._goal_sent: tuple[int, ...] | None = None
        self._maybe_torque = False      # torque may be on somewhere (the base class forgets after reboot)
        self._watchdog_s = 0.8 * max(1, min(127, round(self.watchdog_ms / 20))) * 0.020
        self._budget = 1.0 / config.bus.rate_hz

    @property
    def clock(self) -> Clock:
        return self._clock

    # ----------------------------------------------------------- start-up
    def _open(self) -> None:
        self.port.open()
        try:
            self._startup()
        except BaseException:
            self.port.close()
            raise
        _OPEN_BUSES.add(self)
        _install_signal_guard()

    def _startup(self) -> None:
        port = self.port
        self._goal_sent = None
        infos = []
        for i, j in enumerate(self.config.joints):
            r = None
            for _ in range(1 + self.retries):
                r = port.ping(j.id)
                if r is not None:
                    break
            if r is None:
                raise BusTimeoutError(f"servo {j.id} (joint {j.name}) does not answer on dxl://{self.path} at "
                                      f"{port.baud} baud; check power, cabling, id and baud "
                                      "(gimbalctl scan --all-bauds); nothing was moved", servo_id=j.id)
            model, fw, _err = r
            want = j.model.model_number
            if model != want:
                raise ConfigError(f"servo {j.id} (joint {j.name}) is a {model_name(model)} (model {model}), "
                                  f"the config expects {j.servo} (model {want}); nothing was moved",
                                  file=self.config.source, key=f"joints[{i}].servo")
            infos.append(ServoInfo(j.id, j.name, model, fw))
        self.servos = tuple(infos)
        old_fw = [s for s in infos if s.firmware < FAST_READ_MIN_FIRMWARE]
        if self.read_mode == "fast" and old_fw:
            raise BusError(f"read=fast: servo {old_fw[0].id} has firmware {old_fw[0].firmware}; "
                           f"Fast Sync Read needs {FAST_READ_MIN_FIRMWARE} or newer")
        self.fast_read = self.read_mode == "fast" or (self.read_mode == "auto" and not old_fw)
        if self.auto_configure:
            self._configure()
        else:
            delays = [port.read(sid, ADDR.RETURN_DELAY_TIME, 1)[0] for sid in self._ids]
            port.return_delay_s = max(delays) * 2e-6
        self._make_reader()
        self._arm_watchdog()
        pos, _vel, _err = self._read_group()
        self.initial_positions = tuple(pos)  # type: ignore[assignment]

    def _make_reader(self) -> None:
        self._reader = GroupReader(self.port, ADDR.PRESENT_VELOCITY, 8, self._ids, fast=self.fast_read)

    def _configure(self) -> None:
        """EEPROM settings, written only where they differ and only with torque off (then RAM)."""
        port = self.port
        for i, (j, info) in enumerate(zip(self.config.joints, self.servos or [None] * 3)):
            sid = j.id
            fw = info.firmware if info is not None else port.read(sid, ADDR.FIRMWARE_VERSION, 1)[0]
            want = [(ADDR.OPERATING_MODE, 1, j.mode)]     # first: a mode change resets other items
            if fw >= WATCHDOG_MIN_FIRMWARE:
                want.append((ADDR.DRIVE_MODE, 1, 0))
            want.append((ADDR.RETURN_DELAY_TIME, 1, 0))
            if j.mode == 3:
                want += [(ADDR.MIN_POSITION_LIMIT, 4, self._tick_lo[i]),
                         (ADDR.MAX_POSITION_LIMIT, 4, self._tick_hi[i])]
            diff = [(a, n, v) for a, n, v in want if port.read(sid, a, n)[0] != v]
            if not diff:
                continue
            if port.read(sid, ADDR.TORQUE_ENABLE, 1)[0]:
                log.warning("servo %d (%s): torque is on; switching it off to write EEPROM settings", sid, j.name)
                port.write(sid, ADDR.TORQUE_ENABLE, 1, 0)
            for a, n, v in diff:
                port.write(sid, a, n, v)
                self.eeprom_writes.append((sid, a, v))
        port.return_delay_s = 0.0
        self._configured = True
        if self._reader is not None:
            self._make_reader()

    def _arm_watchdog(self) -> None:
        """Bus Watchdog (98) = watchdog_ms / 20 ms; writing 0 first clears a tripped (−1) watchdog."""
        if not self.watchdog_ms:
            return
        units = max(1, min(127, round(self.watchdog_ms / 20)))
        for info in self.servos:
            if info.firmware < WATCHDOG_MIN_FIRMWARE:
                continue
            self.port.write(info.id, ADDR.BUS_WATCHDOG, 1, 0)
            self.port.write(info.id, ADDR.BUS_WATCHDOG, 1, units)

    def _close(self) -> None:
        _OPEN_BUSES.discard(self)
        try:
            with _SignalsDeferred():
                self._close_port()
        finally:
            _remove_signal_guard()

    def _close_port(self) -> None:
        try:
            # keep_torque_on_close: `gimbalctl torque on`, stop action "hold" — the servos keep holding
            # their goal after the process ends (the watchdog is disarmed below so it does not trip)
            if self.port.is_open and self._maybe_torque and not self.keep_torque_on_close:
                for sid in self._ids:       # best effort: whatever the base class believes
                    try:
                        self.port.write(sid, ADDR.TORQUE_ENABLE, 1, 0)
                    except BusError:
                        pass
                self._maybe_torque = False
            if self.port.is_open and self.watchdog_ms:
                for sid in self._ids:       # leave the servos with the watchdog off
                    try:
                        self.port.write(sid, ADDR.BUS_WATCHDOG, 1, 0, retries=0)
                    except BusError:
                        pass
        finally:
            self.port.close()

    # ----------------------------------------------------------- torque
    def _set_torque(self, on: bool) -> None:
        port = self.port
        if not on:
            first: BusError | None = None
            with _SignalsDeferred():
                for sid in self._ids:
                    try:
                        port.write(sid, ADDR.TORQUE_ENABLE, 1, 0)
                    except BusError as e:
                        first = first or e
            if first is not None:
                raise first
            self._maybe_torque = False
            return
        if not self._configured and self.auto_configure:
            self._configure()
        pos, _v, err = self._read_group()
        for j, bits in zip(self.config.joints, err):
            if bits:
                raise ServoFault(servo_id=j.id, bits=bits, joint=j.name)
        if self._goal_sent is None:
            # nobody set a goal yet: hold where the servos are — if that is inside the limits
            slack = round(math.radians(1.0) * 4096 / (2 * math.pi))
            for j, p, lo, hi in zip(self.config.joints, pos, self._tick_lo, self._tick_hi):
                if not lo - slack <= p <= hi + slack:
                    raise LimitError(f"joint {j.name} (servo {j.id}) is at {(p - CENTER_TICK) * 360 / 4096:.1f} deg, "
                                     f"outside its limits [{math.degrees(j.min):.1f}, {math.degrees(j.max):.1f}] "
                                     "deg: move it inside by hand (torque is off) before switching torque on")
            self._arm_watchdog()
            self._write_goal_ticks([min(max(p, lo), hi) for p, lo, hi in zip(pos, self._tick_lo, self._tick_hi)])
        else:
            self._arm_watchdog()
        for sid, want in zip(self._ids, self._goal_sent or ()):
            got = port.read(sid, ADDR.GOAL_POSITION, 4)[0]
            if got != want:
                raise BusError(f"servo {sid}: Goal Position is {got}, expected {want} (the goal write was "
                               "refused?); torque stays off")
        done = []
        self._maybe_torque = True
        try:
            for sid in self._ids:
                port.write(sid, ADDR.TORQUE_ENABLE, 1, 1)
                done.append(sid)
        except BaseException:
            for sid in done:
                try:
                    port.write(sid, ADDR.TORQUE_ENABLE, 1, 0)
                except BusError:
                    pass
            raise

    # ----------------------------------------------------------- the cycle
    def _write_goal_ticks(self, ticks: Sequence[int]) -> None:
        if self._torque and self.watchdog_ms and time.perf_counter() - self.port.last_tx > self._watchdog_s:
            # the host was silent for most of the watchdog window: the servos may have stopped
            # (Bus Watchdog −1, goals refused); re-arm before the goal goes out
            log.info("no instruction for over %.0f ms: re-arming the bus watchdog", self._watchdog_s * 1e3)
            self._arm_watchdog()
        i0, i1, i2 = self._ids
        t0, t1, t2 = ticks
        params = self._goal_struct.pack(ADDR.GOAL_POSITION, 4, i0, t0, i1, t1, i2, t2)
        # the codec stuffs FF FF FD (e.g. −131073 = FF FF FD FF); the SDK would not
        self.port.send(p2.instruction_packet(p2.BROADCAST_ID, p2.Inst.SYNC_WRITE, params))
        self._goal_sent = (t0, t1, t2)

    def _read_group(self) -> tuple[list[int], list[int], list[int]]:
        """Present position/velocity ticks and Hardware Error bits of all joints."""
        reader = self._reader
        if reader is None:
            self._make_reader()
            reader = self._reader
        segs = reader.read(retries=self.retries, budget=self._budget)   # type: ignore[union-attr]
        pos, vel, err = [], [], []
        unpack = struct.unpack_from
        for sid, e, data in segs:
            if e & 0x7F:
                _check_status_error(e, sid, "read of present velocity/position")
            v, p = unpack("<ii", data)
            vel.append(v)
            pos.append(p)
            if e & 0x80:
                bits = self._hw_bits.get(sid)
                if bits is None:
                    bits = self.port.read(sid, ADDR.HARDWARE_ERROR_STATUS, 1)[0]
                    if bits:
                        self._hw_bits[sid] = bits
                err.append(bits)
            else:
                self._hw_bits.pop(sid, None)
                err.append(0)
        return pos, vel, err

    def _read_raw(self) -> tuple[Sequence[int], Sequence[int], Sequence[int], float]:
        pos, vel, err = self._read_group()
        now = self._clock.now()
        if self.recover and any(err):
            for k, bits in enumerate(err):
                if bits:
                    self._recover(k, bits)
            pos, vel, err = self._read_group()
            now = self._clock.now()
        return pos, vel, err, now

    def _recover(self, k: int, bits: int) -> None:
        """Reboot servo ``k`` (latched ``bits``), restore RAM, torque on from where it is. Rate-limited."""
        j = self.config.joints[k]
        sid = j.id
        now = time.perf_counter()
        last = self._last_recovery.get(sid)
        if last is not None and now - last < self.recover_interval:
            raise ServoFault(f"servo {sid} ({j.name}) latched hardware error 0x{bits:02X} "
                             f"({', '.join(decode_hardware_error(bits))}) again {now - last:.1f} s after "
                             f"its last recovery; not rebooting it again", servo_id=sid, bits=bits, joint=j.name)
        self._last_recovery[sid] = now
        log.warning("servo %d (%s): hardware error 0x%02X (%s): rebooting it", sid, j.name, bits,
                    ", ".join(decode_hardware_error(bits)))
        torque_was = self._torque
        self._reboot(sid)
        info = next(s for s in self.servos if s.id == sid)
        if self.watchdog_ms and info.firmware >= WATCHDOG_MIN_FIRMWARE:
            self.port.write(sid, ADDR.BUS_WATCHDOG, 1, max(1, min(127, round(self.watchdog_ms / 20))))
        left = self.port.read(sid, ADDR.HARDWARE_ERROR_STATUS, 1)[0]
        if left:
            raise ServoFault(servo_id=sid, bits=left, joint=j.name)
        if torque_was:
            p = self.port.read(sid, ADDR.PRESENT_POSITION, 4)[0]
            goal = min(max(p, self._tick_lo[k]), self._tick_hi[k])
            self.port.write(sid, ADDR.GOAL_POSITION, 4, goal)
            self.port.write(sid, ADDR.TORQUE_ENABLE, 1, 1)
        self.recoveries.append((time.time(), sid, bits))

    # ----------------------------------------------------------- registers
    def _read_reg(self, servo_id: int, address: int, size: int) -> int:
        return self.port.read(servo_id, address, size)[0]

    def _write_reg(self, servo_id: int, address: int, size: int, value: int) -> None:
        self.port.write(servo_id, address, size, value)
        if address >= 64 and address not in (ADDR.TORQUE_ENABLE, ADDR.GOAL_POSITION):
            self._ram[(servo_id, address)] = (size, value)   # restored after a recovery reboot

    def _reboot(self, servo_id: int) -> None:
        """Reboot one servo, wait (≤ 3 s) until it answers again, restore the RAM settings written
        through this bus. Clears a latched hardware error; torque is off afterwards."""
        self.port.reboot(servo_id)
        self._hw_bits.pop(servo_id, None)
        self._goal_sent = None          # its Goal Position is gone: torque-on must set one again
        deadline = time.perf_counter() + 3.0
        while time.perf_counter() < deadline:
            time.sleep(0.02)
            try:
                if self.port.ping(servo_id, timeout=0.02) is not None:
                    break
            except ProtocolError:
                pass
        else:
            raise BusTimeoutError(f"servo {servo_id} did not come back within 3 s of a reboot", servo_id=servo_id)
        for (rid, addr), (size, value) in self._ram.items():   # RAM settings written through this bus
            if rid == servo_id:
                self.port.write(servo_id, addr, size, value)

