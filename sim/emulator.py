"""Protocol 2.0 Dynamixel servos on a pseudo-terminal, backed by the simulated world.

The emulator is a protocol layer: packets in, :class:`gimbalctl_sim.firmware.Firmware`
calls, status packets out. The firmware does every access, range and EEPROM-lock check
itself (as the real servo does); the emulator handles framing (read by LEN, check the CRC,
then unstuff — so dynamixel-sdk's unstuffed packets are accepted — and stuff every reply
except fast-read replies), addressing and broadcast rules, Status Return Level, the Alert
bit, Reg Write/Action, group reads and writes, optional wire timing, and fault injection.

Use::

    with Emulator(load_config(resolve_config(None))) as emu:
        port = emu.port                     # e.g. /dev/pts/7: give it to dynamixel-sdk
        ...
        with emu.lock:                      # the serving thread steps the world under this lock
            torque = emu.world.servos[0].read(64, 1)

or from a shell: ``gimbalctl emulate [--config C] [--faults SPEC] [--wire-timing]`` (also
``python -m gimbalctl_sim.emulator``), which prints the pty path as its first line.

Time: with ``realtime=True`` (default) the world is advanced to the wall clock before every
packet and while idle (every ``idle_poll`` seconds). With ``realtime=False`` the world only
moves when you call :meth:`Emulator.advance_to` — deterministic tests.

Wire timing (``wire_timing=True``): every byte costs 10 bit-times at the servo's baud rate
(its Baud Rate register, address 8, initialised from the config's ``bus.baud``, or the
``baud`` argument), and every reply waits the servo's Return Delay Time (address 9, 2 µs
units) first. The bus is half duplex: a request cannot start before the previous reply has
ended. Without wire timing, replies go out as soon as they are computed.

USB adapter (``usb_latency_ms``, with wire timing): a USB serial adapter (the U2D2 is an FTDI
FT232H) passes what the servos send to the host in 62-byte USB packets; a full one goes at once,
the last, partial one when the adapter's latency timer runs out (1 ms once set, 16 ms by default).
So the tail of each reply (a whole reply under 62 bytes) reaches the host ``usb_latency_ms`` after
its last byte left the wire: "adds up to its latency timer per read", 816 Hz for write + fast read
at 4 Mbps with the timer at 1 ms. The bus itself is free at the reply's end on the wire.

Faults (``--faults SPEC``: drop, crc, delay, hwerror, disconnect): :mod:`gimbalctl_sim.faults`.

Service time: :attr:`Emulator.service` keeps, per instruction, how long the emulator itself
took to answer (from the read that brought the packet to the end of its reply's write, the
deliberate wire-timing wait excluded), how long the world advance before it took (``advance``),
and with wire timing how late each reply went out against the wire model (``wire_late``: the
host's sleep overshoot, or service slower than the wire)
— so that a limit of the emulator is not mistaken for one of the client.
``emu.service.summary()`` gives medians and p99 in µs; ``emu.service.reset()`` starts afresh.

Protocol choices (where the e-Manual leaves room):

* A status packet carries the ID the instruction was addressed to and obeys the Status Return
  Level in force when the instruction arrived — so a write of ID (7) or of level (68) is still
  answered as the client expects.
* Broadcast (0xFE): Ping is answered by every servo in ID order; Write, Reg Write, Action,
  Reboot, Clear, Factory Reset are executed without replies (Factory Reset 0xFF to broadcast
  is ignored). Group instructions (sync/bulk) are only accepted on 0xFE.
* Secondary ID (address 12): a servo also executes instructions, sync writes and bulk writes
  addressed to its Secondary ID, and never answers them.
* Reg Write is stored by the emulator (Registered Instruction, 69, reads 1) and checked by the
  firmware only when Action runs it; Action with nothing registered gets Instruction Error.
* Control Table Backup (0x20) keeps the stored copy in the emulator (not across restarts);
  torque must be off (else Result Fail); restore without a store is Result Fail.
* Fast Sync/Bulk Read: a requested servo that is absent, dropped, disconnected or has firmware
  older than 45 breaks the chain — the reply stops before its segment (LEN still announces
  every servo), as on a real bus, so the client sees an incomplete packet. A servo whose read
  fails sends its error byte with zeros in place of the data, keeping the layout.
* Baud rate: the servos' Baud Rate register is set from ``bus.baud`` at start (as if
  commissioned). A pty carries no real baud, but the client sets one on it (termios, as on a USB
  adapter): before each chunk of input the emulator reads the speed the client set on its side
  (:func:`line_baud`), and a servo whose Baud Rate register says another rate neither executes nor
  answers what arrives — at the wrong baud a packet is garbage to it (``stats["baud_mismatch"]``
  counts the packets no servo heard for that reason). So ``scan`` finds each servo only at its own
  baud. :meth:`Emulator.process` called directly (no pty) hears every baud.
* Malformed packets: a bad CRC or impossible LEN gets no reply (the stream resynchronises on
  the next header); a partial packet older than 50 ms is discarded.
"""
from __future__ import annotations

import errno
import os
import select
import struct
import sys
import termios
import threading
import time
import tty
from array import array
from dataclasses import dataclass
from typing import Any, Sequence

from gimbalctl import control_table as ct
from gimbalctl.config import GimbalConfig
from gimbalctl.errors import BusError, InputError
from gimbalctl.protocol2 import (
    BROADCAST_ID, CLEAR_MULTITURN_PARAMS, BACKUP_RESTORE_PARAMS, BACKUP_STORE_PARAMS, Err, Inst,
    Packet, PacketReader, fast_read_reply, parse_bulk_read_params, parse_bulk_write_params,
    parse_sync_read_params, parse_sync_write_params, status_packet,
)

from .faults import FAULT_KINDS, Fault, FaultSet, parse_faults

__all__ = ["Emulator", "Fault", "parse_faults", "FAULT_KINDS", "BAUD_CODES", "line_baud", "main"]

#: Baud Rate register (address 8) value → bits per second.
BAUD_CODES = {code: baud for baud, code in ct.BAUD_CODES.items()}

ADDR_BAUD = ct.BAUD_RATE.address
ADDR_RETURN_DELAY = ct.RETURN_DELAY_TIME.address
ADDR_TORQUE = ct.TORQUE_ENABLE.address
ADDR_STATUS_RETURN = ct.STATUS_RETURN_LEVEL.address
ADDR_REGISTERED = ct.REGISTERED_INSTRUCTION.address
ADDR_SECONDARY_ID = ct.SECONDARY_ID.address

#: termios speed constant → bits per second (the rates this platform names).
_TERMIOS_SPEEDS = {getattr(termios, f"B{b}"): b for b in
                   (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
                    1000000, 1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000)
                   if hasattr(termios, f"B{b}")}
_BOTHER = 0o010000                  # Linux: a custom speed, in termios2's c_ospeed
_TCGETS2 = 0x802C542A               # Linux: struct termios2 (44 bytes) read


def line_baud(fd: int) -> int | None:
    """The speed (bits/s) a client set on the tty of ``fd`` — on Linux a pty master or slave fd
    gives the slave's settings, which the client's ``tcsetattr`` changed — or None when unknown."""
    try:
        code = termios.tcgetattr(fd)[5]             # ospeed
    except (termios.error, OSError):
        return None
    if code in _TERMIOS_SPEEDS:
        return _TERMIOS_SPEEDS[code]
    if code == _BOTHER and sys.platform.startswith("linux"):
        import fcntl
        try:
            buf = fcntl.ioctl(fd, _TCGETS2, bytes(44))
            return int(struct.unpack("IIIIB19sII", buf)[7]) or None
        except OSError:
            return None
    return None


_READ_INSTS = (Inst.READ, Inst.SYNC_READ, Inst.FAST_SYNC_READ, Inst.BULK_READ, Inst.FAST_BULK_READ)
_GROUP_INSTS = (Inst.SYNC_READ, Inst.SYNC_WRITE, Inst.FAST_SYNC_READ, Inst.BULK_READ,
                Inst.BULK_WRITE, Inst.FAST_BULK_READ)


# --------------------------------------------------------------------------- emulator

class ServiceTimes:
    """Durations (s) by name, e.g. ``"FAST_SYNC_READ"``: the latest ``keep`` of each are kept
    (8 bytes a sample), all of them counted."""

    def __init__(self, keep: int = 20_000):
        self.keep = keep
        self._samples: dict[str, array] = {}
        self._counts: dict[str, int] = {}

    def add(self, name: str, seconds: float) -> None:
        xs = self._samples.get(name)
        if xs is None:
            xs = self._samples[name] = array("d")
        n = self._counts.get(name, 0)
        if len(xs) < self.keep:
            xs.append(seconds)
        else:
            xs[n % self.keep] = seconds         # a ring once full
        self._counts[name] = n + 1

    def reset(self) -> None:
        self._samples.clear()
        self._counts.clear()

    def summary(self) -> dict[str, dict[str, float]]:
        """``{name: {"n", "median_us", "p99_us", "max_us", "mean_us"}}`` (n: all counted; the rest: of
        the kept samples)."""
        out = {}
        for name, xs in list(self._samples.items()):
            s = sorted(xs)
            if not s:
                continue
            out[name] = {"n": self._counts.get(name, len(s)), "median_us": s[len(s) // 2] * 1e6,
                         "p99_us": s[min(len(s) - 1, int(0.99 * len(s)))] * 1e6, "max_us": s[-1] * 1e6,
                         "mean_us": sum(s) / len(s) * 1e6}
        return out


_INST_NAMES = {v: k for k, v in vars(Inst).items() if not k.startswith("_") and isinstance(v, int)}


@dataclass
class _Reply:
    servo_id: int
    data: bytes
    delay: float = 0.0      # extra seconds (delay fault)
    rdt: float = 0.0        # Return Delay Time, seconds
    baud: int = 1_000_000


class Emulator:
    """Protocol 2.0 servos of ``config`` on a pseudo-terminal (see the module docstring).

    ``world``: a ready World (default ``World.from_config(config)``). ``faults``: SPEC text
    or Fault objects. ``baud``: the servos' baud rate (their Baud Rate register at start, and the
    rate of wire timing) instead of the config's ``bus.baud``.
    ``seed``: for probabilistic faults. ``idle_poll``: seconds between world advances while
    no bytes arrive.
    """

    def __init__(self, config: GimbalConfig, *, faults: str | Sequence[Fault | str] | Fault | None = None,
                 wire_timing: bool = False, realtime: bool = True, world: Any = None,
                 baud: int | None = None, seed: int | None = 0, idle_poll: float = 0.002,
                 usb_latency_ms: float = 0.0):
        if usb_latency_ms and not wire_timing:
            raise InputError("usb_latency_ms: models a USB adapter on a timed wire: needs wire_timing")
        if not 0.0 <= usb_latency_ms <= 255.0:
            raise InputError(f"usb_latency_ms: expected 0 to 255 ms (an FTDI latency timer), got {usb_latency_ms:g}")
        self.config = config
        self.wire_timing = bool(wire_timing)
        self.usb_latency = float(usb_latency_ms) * 1e-3
        self.realtime = bool(realtime)
        self.baud = baud
        self.idle_poll = float(idle_poll)
        self._faults = FaultSet((j.id for j in config.joints), seed)
        self._faults.add(faults)
        if world is None:
            from .world import World
            world = World.from_config(config)
        self.world = world
        self.lock = threading.RLock()
        self._pending: dict[int, tuple[int, bytes]] = {}   # id(fw) → registered (address, data)
        self._backup: dict[int, list[tuple[int, bytes]]] = {}
        self._reader = PacketReader()
        self._master: int | None = None
        self._slave: int | None = None
        self.port: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._t0_wall = 0.0
        self._t0_world = float(getattr(world, "time", 0.0))
        self._bus_free = 0.0
        self._last_rx = 0.0
        self.error: BaseException | None = None
        #: the baud the client set on the pty when the packet being served arrived (None: any)
        self.line_baud: int | None = None
        #: counters for tests and diagnostics
        self.stats = {"packets": 0, "replies": 0, "crc_errors": 0, "ignored": 0, "dropped": 0,
                      "internal_errors": 0, "baud_mismatch": 0}
        self.last_internal_error: BaseException | None = None
        #: service time per instruction (see the module docstring)
        self.service = ServiceTimes()
        self._init_baud()

    # ----------------------------------------------------------- lifecycle
    def _init_baud(self) -> None:
        """Set each servo's Baud Rate register to ``baud`` or else the config's bus baud (as if
        commissioned)."""
        code = {v: k for k, v in BAUD_CODES.items()}.get(self.baud or self.config.bus.baud)
        if code is None:
            return
        for fw in self.servos:
            fw.write(ADDR_BAUD, bytes((code,)))

    @property
    def servos(self) -> list[Any]:
        """The firmware models, in joint order."""
        return list(self.world.servos)

    def start(self) -> "Emulator":
        """Open the pty and serve in a background thread. Returns self."""
        if self._thread is not None:
            return self
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.port = os.ttyname(slave)
        self._t0_wall = time.monotonic()
        self._t0_world = float(getattr(self.world, "time", 0.0))
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="dxl-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the pty. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def __enter__(self) -> "Emulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def serve_forever(self) -> None:
        """Start (if needed) and block until the serving thread ends (:meth:`stop` from another
        thread or a signal handler); raises BusError if it died of an error."""
        self.start()
        while self._thread is not None and self._thread.is_alive():
            self._thread.join(0.2)
        if self.error is not None:
            raise BusError(f"emulator stopped: {self.error}") from self.error

    # ----------------------------------------------------------- time and faults
    def elapsed(self) -> float:
        """Seconds since start, in world time."""
        return float(self.world.time) - self._t0_world

    def advance_to(self, t: float) -> None:
        """Advance the world to ``t`` seconds after start (for ``realtime=False``)."""
        with self.lock:
            self.world.advance_to(self._t0_world + t)
            self._fire_timed_faults()

    def inject(self, fault: Fault | str) -> None:
        """Add faults at run time (``at`` and ``until`` count from the emulator's start)."""
        with self.lock:
            self._faults.add(fault)
            self._fire_timed_faults()

    def clear_faults(self) -> None:
        """Remove every fault (latched hardware errors stay latched until a reboot)."""
        with self.lock:
            self._faults.clear()

    def _fire_timed_faults(self) -> None:
        self._faults.fire_timed(self.elapsed(), self.servos)

    def _hit(self, kind: str, servo_id: int) -> Fault | None:
        """The first active fault of ``kind`` for ``servo_id`` that fires now (counts it)."""
        return self._faults.hit(kind, servo_id, self.elapsed())

    def _disconnected(self, servo_id: int) -> bool:
        return self._faults.disconnected(servo_id, self.elapsed())

    # ----------------------------------------------------------- serving loop
    def _serve(self) -> None:
        master = self._master
        assert master is not None
        try:
            while not self._stop.is_set():
                r, _, _ = select.select([master], [], [], self.idle_poll)
                if r:
                    try:
                        data = os.read(master, 4096)
                    except BlockingIOError:
                        data = b""
                    except OSError as e:
                        if e.errno == errno.EIO:   # no client has the slave open
                            time.sleep(self.idle_poll)
                            continue
                        raise
                    now = time.monotonic()
                    t_read = time.perf_counter()
                    if data:
                        self.line_baud = line_baud(self._slave if self._slave is not None else master)
                        if self._reader.buffer and now - self._last_rx > 0.05:
                            self._reader.clear()    # stale partial packet: inter-byte gap exceeded
                        self._last_rx = now
                        errors_before = self._reader.errors
                        packets = self._reader.feed(data)
                        self.stats["crc_errors"] += self._reader.errors - errors_before
                        for pkt in packets:
                            self._handle(pkt, now, t_read)
                            t_read = time.perf_counter()   # the next packet's wait is not its own
                        continue
                with self.lock:
                    self._advance_wall()
        except BaseException as e:  # pragma: no cover - reported through .error
            self.error = e
            print(f"gimbalctl emulate: serving thread died: {e!r}", file=sys.stderr)

    def _advance_wall(self) -> None:
        if self.realtime:
            self.world.advance_to(self._t0_world + (time.monotonic() - self._t0_wall))
        self._fire_timed_faults()

    def _handle(self, pkt: Packet, arrival: float, t_read: float | None = None) -> None:
        """Execute one packet that arrived at monotonic ``arrival`` (read at perf_counter ``t_read``)
        and send its replies; the time it took goes into :attr:`service`."""
        with self.lock:
            t_adv = time.perf_counter()
            self._advance_wall()
            if t_read is not None:
                self.service.add("advance", time.perf_counter() - t_adv)
            self.stats["packets"] += 1
            try:
                replies = self.process(pkt)
            except Exception as e:   # a bug must not kill the bus: report it, answer nothing
                self.stats["internal_errors"] += 1
                self.last_internal_error = e
                print(f"gimbalctl emulate: internal error on {pkt}: {e!r}", file=sys.stderr)
                return
            if self.wire_timing:
                # the request occupies the wire first (header 7 + INST + CRC 2; stuffing not counted)
                baud = replies[0].baud if replies else self._timing(self.servos[0])[1]
                self._bus_free = max(arrival, self._bus_free) + (10 + len(pkt.params)) * 10.0 / baud
        waited = self._send(replies) if replies else 0.0
        if t_read is not None:
            self.service.add(_INST_NAMES.get(pkt.instruction, f"0x{pkt.instruction:02X}"),
                             time.perf_counter() - t_read - waited)

    def _send(self, replies: list[_Reply]) -> float:
        """Write the replies (after their wire time, with wire timing); returns the seconds spent
        waiting for the wire model or a delay fault (not service time)."""
        if self._master is None:
            return 0.0
        t = self._bus_free if self.wire_timing else time.monotonic()
        waited = 0.0
        usb = self.usb_latency
        held = bytearray()              # in the USB adapter, not yet sent on to the host
        for rep in replies:
            if self.wire_timing:
                t += rep.rdt
                t += len(rep.data) * 10.0 / rep.baud
            t += rep.delay
            waited += self._wait_until(t)
            if self.wire_timing:        # behind the wire model: sleep overshoot or slow service
                self.service.add("wire_late", max(0.0, time.monotonic() - t))
            if not usb:
                self._write(rep.data)
                continue
            held += rep.data            # full USB packets go at once, the rest waits for the timer
            full = len(held) - len(held) % _USB_PACKET
            if full:
                self._write(bytes(held[:full]))
                del held[:full]
        if held:
            waited += self._wait_until(t + usb)
            self._write(bytes(held))
        if self.wire_timing:
            self._bus_free = t
        return waited

    def _wait_until(self, t: float) -> float:
        """Sleep until monotonic ``t`` (if it is ahead); returns the seconds slept."""
        if t <= time.monotonic():
            return 0.0
        w0 = time.perf_counter()
        _sleep_until(t)
        return time.perf_counter() - w0

    def _write(self, data: bytes) -> None:
        assert self._master is not None
        try:
            os.write(self._master, data)
            self.stats["replies"] += 1
        except (BlockingIOError, OSError):
            self.stats["dropped"] += 1    # nobody is reading: the bytes are lost, as on a bus

    # ----------------------------------------------------------- protocol
    def process(self, pkt: Packet) -> list[_Reply]:
        """Execute one decoded instruction packet; return the replies (call under :attr:`lock`).

        Public so that tests can drive the protocol layer without a pty.
        """
        if pkt.error is not None:           # a status packet from someone else: not for us
            self.stats["ignored"] += 1
            return []
        inst = pkt.instruction
        now = float(self.world.time)
        if self.line_baud is not None and not any(self._hears(fw) for fw in self.servos):
            self.stats["baud_mismatch"] += 1    # garbage to every servo: nobody executes or answers
            return []
        if inst in _GROUP_INSTS:
            if pkt.id != BROADCAST_ID:
                self.stats["ignored"] += 1
                return []
            return self._group(pkt, now)
        targets = [fw for fw in self.servos
                   if (pkt.id == BROADCAST_ID or fw.id == pkt.id) and self._present(fw)]
        followers = [fw for fw in self.servos
                     if pkt.id <= 252 and fw.id != pkt.id and _secondary_id(fw) == pkt.id
                     and self._present(fw)]
        for fw in followers:                    # Secondary ID: execute, never answer
            fw.note_instruction(now)
            self._single(fw, pkt)
        if not targets:
            return []
        replies: list[_Reply] = []
        for fw in sorted(targets, key=lambda f: f.id) if pkt.id == BROADCAST_ID else targets:
            fw.note_instruction(now)
            sid = fw.id                         # the status carries the id it was addressed by,
            answer = self._returns_status(fw, inst)   # and follows the Status Return Level in force
            result = self._single(fw, pkt)      # when it arrived (a write of ID/68 or a reset changes them)
            if result is None:
                continue
            err, params = result
            if pkt.id == BROADCAST_ID and inst != Inst.PING:
                continue                        # broadcast: only Ping is answered
            if not answer:
                continue
            rep = self._reply(fw, status_packet(sid, err | self._alert(fw), params), sid)
            if rep is not None:
                replies.append(rep)
        return replies

    def _single(self, fw: Any, pkt: Packet) -> tuple[int, bytes] | None:
        """One servo executes a non-group instruction → (error, params), None for no reply."""
        inst, p = pkt.instruction, pkt.params
        if inst == Inst.PING:
            if p:
                return Err.DATA_LENGTH, b""
            err, data = fw.read(ct.MODEL_NUMBER.address, ct.MODEL_NUMBER.size)
            err2, ver = fw.read(ct.FIRMWARE_VERSION.address, ct.FIRMWARE_VERSION.size)
            return 0, bytes(data) + bytes(ver)
        if inst == Inst.READ:
            if len(p) != 4:
                return Err.DATA_LENGTH, b""
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            return self._read(fw, address, length)
        if inst == Inst.WRITE:
            if len(p) < 3:
                return Err.DATA_LENGTH, b""
            return self._write_fw(fw, p[0] | p[1] << 8, bytes(p[2:])), b""
        if inst == Inst.REG_WRITE:
            if len(p) < 3:
                return Err.DATA_LENGTH, b""
            self._pending[id(fw)] = (p[0] | p[1] << 8, bytes(p[2:]))
            return 0, b""
        if inst == Inst.ACTION:
            if p:
                return Err.DATA_LENGTH, b""
            reg = self._pending.pop(id(fw), None)
            if reg is None:
                return Err.INSTRUCTION, b""
            return self._write_fw(fw, reg[0], reg[1]), b""
        if inst == Inst.FACTORY_RESET:
            if len(p) != 1 or p[0] not in (0xFF, 0x01, 0x02):
                return Err.DATA_RANGE, b""
            if pkt.id == BROADCAST_ID and p[0] == 0xFF:
                return None                     # refused by the firmware: would clash every ID
            self._pending.pop(id(fw), None)
            return int(fw.factory_reset(p[0]) or 0), b""
        if inst == Inst.REBOOT:
            if p:
                return Err.DATA_LENGTH, b""
            alert = self._alert(fw)
            self._pending.pop(id(fw), None)
            fw.reboot()
            return alert, b""                   # the status goes out before the reboot
        if inst == Inst.CLEAR:
            if bytes(p) != CLEAR_MULTITURN_PARAMS:
                return Err.DATA_RANGE, b""
            return int(fw.clear_multiturn() or 0), b""
        if inst == Inst.BACKUP:
            if bytes(p) == BACKUP_STORE_PARAMS:
                return self._backup_store(fw), b""
            if bytes(p) == BACKUP_RESTORE_PARAMS:
                return self._backup_restore(fw), b""
            return Err.DATA_RANGE, b""
        return Err.INSTRUCTION, b""

    def _read(self, fw: Any, address: int, length: int) -> tuple[int, bytes]:
        err, data = fw.read(address, length)
        if err:
            return int(err), b""
        data = bytes(data)
        if address <= ADDR_REGISTERED < address + length:
            i = ADDR_REGISTERED - address
            data = data[:i] + bytes((1 if id(fw) in self._pending else 0,)) + data[i + 1:]
        return 0, data

    def _write_fw(self, fw: Any, address: int, data: bytes) -> int:
        return int(fw.write(address, data) or 0)

    def _torque_lock_error(self, fw: Any) -> int:
        err, data = fw.read(ADDR_TORQUE, 1)
        return Err.ACCESS if not err and data and data[0] else 0

    def _backup_store(self, fw: Any) -> int:
        err = self._torque_lock_error(fw)
        if err:
            return Err.RESULT_FAIL
        items = []
        for address, size in _rw_items(fw):
            e, data = fw.read(address, size)
            if not e:
                items.append((address, bytes(data)))
        self._backup[id(fw)] = items
        return 0

    def _backup_restore(self, fw: Any) -> int:
        if self._torque_lock_error(fw):
            return Err.RESULT_FAIL
        items = self._backup.get(id(fw))
        if items is None:
            return Err.RESULT_FAIL
        for address, data in items:
            fw.write(address, data)
        return 0

    def _group(self, pkt: Packet, now: float) -> list[_Reply]:
        inst, p = pkt.instruction, bytes(pkt.params)
        by_id: dict[int, Any] = {}
        for fw in self.servos:
            if self._present(fw):
                by_id.setdefault(fw.id, fw)
        try:
            if inst in (Inst.SYNC_READ, Inst.FAST_SYNC_READ):
                address, length, ids = parse_sync_read_params(p)
                reads = [(i, address, length) for i in ids]
            elif inst in (Inst.BULK_READ, Inst.FAST_BULK_READ):
                reads = parse_bulk_read_params(p)
            elif inst == Inst.SYNC_WRITE:
                address, length, items = parse_sync_write_params(p)
                writes = [(sid, address, data) for sid, data in items]
            else:  # BULK_WRITE
                writes = parse_bulk_write_params(p)
        except ValueError:
            self.stats["ignored"] += 1           # malformed group parameters: nobody answers
            return []
        if inst in (Inst.SYNC_WRITE, Inst.BULK_WRITE):
            live = [(fw, fw.id, _secondary_id(fw)) for fw in self.servos if self._present(fw)]
            for sid, address, data in writes:
                for fw, primary, secondary in live:     # its ID or its Secondary ID
                    if sid in (primary, secondary):
                        fw.note_instruction(now)
                        self._write_fw(fw, address, data)
            return []
        if inst in (Inst.FAST_SYNC_READ, Inst.FAST_BULK_READ):
            return self._fast_read(reads, by_id, now)
        replies = []
        for sid, address, length in reads:
            fw = by_id.get(sid)
            if fw is None:
                continue
            fw.note_instruction(now)
            err, data = self._read(fw, address, length)
            if not self._returns_status(fw, inst):
                continue
            rep = self._reply(fw, status_packet(fw.id, err | self._alert(fw), data))
            if rep is not None:
                replies.append(rep)
        return replies

    def _fast_read(self, reads: list[tuple[int, int, int]], by_id: dict[int, Any], now: float) -> list[_Reply]:
        segments: list[tuple[int, int, bytes]] = []
        broken = False
        delay = 0.0
        corrupt: list[int] = []
        first: Any = None
        for k, (sid, address, length) in enumerate(reads):
            fw = by_id.get(sid)
            if fw is not None:
                fw.note_instruction(now)
            if broken:
                continue
            if fw is None or getattr(fw, "firmware_version", 52) < ct.FAST_READ_MIN_FIRMWARE \
                    or not self._returns_status(fw, Inst.FAST_SYNC_READ) \
                    or self._hit("drop", sid) is not None:
                broken = True
                continue
            err, data = self._read(fw, address, length)
            if err:
                data = bytes(length)           # keep the layout: the error byte tells the client
            segments.append((err | self._alert(fw), sid, data))
            first = first or fw
            if self._hit("crc", sid) is not None:
                corrupt.append(k)
            d = self._hit("delay", sid)
            if d is not None:
                delay += d.ms / 1000.0
        if not segments:
            return []
        full = [(0, sid, bytes(length)) for sid, _, length in reads]
        full[:len(segments)] = segments
        pkt = bytearray(fast_read_reply(full))
        if broken:
            keep = 8 + sum(len(d) + 4 for _, _, d in segments)
            del pkt[keep:]
        pos = 8
        for k, (_, _, d) in enumerate(segments):
            pos += len(d) + 4
            if k in corrupt:
                pkt[pos - 1] ^= 0xFF
        rdt, baud = self._timing(first)
        return [_Reply(BROADCAST_ID, bytes(pkt), delay, rdt, baud)]

    def _hears(self, fw: Any) -> bool:
        """Whether ``fw`` understands the line: the client's baud is its Baud Rate register's."""
        if self.line_baud is None:
            return True
        err, data = fw.read(ADDR_BAUD, 1)
        return bool(err or not data or BAUD_CODES.get(data[0]) == self.line_baud)

    def _present(self, fw: Any) -> bool:
        """Connected and at the client's baud: a servo that can receive this packet."""
        return not self._disconnected(fw.id) and self._hears(fw)

    def _returns_status(self, fw: Any, inst: int) -> bool:
        if inst == Inst.PING:
            return True
        err, data = fw.read(ADDR_STATUS_RETURN, 1)
        level = data[0] if not err and data else 2
        if level >= 2:
            return True
        return level == 1 and inst in _READ_INSTS

    def _alert(self, fw: Any) -> int:
        return Err.ALERT if fw.alert else 0

    def _timing(self, fw: Any) -> tuple[float, int]:
        if not self.wire_timing or fw is None:
            return 0.0, 1_000_000
        err, data = fw.read(ADDR_RETURN_DELAY, 1)
        rdt = (data[0] * 2e-6) if not err and data else 0.0
        if self.baud:
            return rdt, self.baud
        err, data = fw.read(ADDR_BAUD, 1)
        baud = BAUD_CODES.get(data[0], 57600) if not err and data else 57600
        return rdt, baud

    def _reply(self, fw: Any, data: bytes, sid: int | None = None) -> _Reply | None:
        sid = fw.id if sid is None else sid
        if self._hit("drop", sid) is not None:
            return None
        if self._hit("crc", sid) is not None:
            data = data[:-1] + bytes((data[-1] ^ 0xFF,))
        d = self._hit("delay", sid)
        rdt, baud = self._timing(fw)
        return _Reply(sid, data, d.ms / 1000.0 if d else 0.0, rdt, baud)


# --------------------------------------------------------------------------- helpers

_USB_PACKET = 62          # data bytes of an FTDI full-speed USB packet (64 with its 2 status bytes)


def _sleep_until(t: float) -> None:
    """Sleep (never spin: the SDK's busy-polling client needs the CPU) until monotonic ``t``."""
    dt = t - time.monotonic()
    if dt > 0:
        time.sleep(dt)


def _secondary_id(fw: Any) -> int:
    """A servo's Secondary ID (address 12; 255 = off)."""
    err, data = fw.read(ADDR_SECONDARY_ID, 1)
    return data[0] if not err and data else 255


def _rw_items(fw: Any) -> list[tuple[int, int]]:
    """(address, size) of the writable control-table items of a firmware model."""
    err, data = fw.read(ct.MODEL_NUMBER.address, ct.MODEL_NUMBER.size)
    model = ct.BY_NUMBER.get(int.from_bytes(bytes(data), "little")) if not err else None
    if model is None:
        return []
    return [(it.address, it.size) for it in model.items.values() if it.writable]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gimbalctl_sim.emulator [--config C] [--faults SPEC] [--wire-timing]``."""
    from gimbalctl.cli import main as cli_main
    return cli_main(["emulate", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
