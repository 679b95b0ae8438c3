"""The MAVLink connection of the gimbal device: the ``--connect`` string checked, pymavlink opened
with MAVLink 2 framing, messages received without blocking the caller longer than asked.

Connection strings (pymavlink's): ``udpin:HOST:PORT`` (listen; replies go to every peer heard, so
nothing is sent before one is heard), ``udpout:HOST:PORT`` (send to), ``tcp:HOST:PORT`` (connect to,
e.g. a SITL's or a router's TCP port; the device ends when it closes), or a serial device
(``/dev/ttyACM0``; the baud with ``baud=``). pymavlink's bare ``udp:`` (an alias of ``udpin``, while
MAVProxy's ``--out udp:`` sends) is refused as ambiguous. A network address other than loopback is
refused unless ``allow_remote``: a gimbal on a network answers whoever talks to it.

Opening: a ``udpin`` port is this device's alone (pymavlink binds with ``SO_REUSEADDR``, which on
Linux lets a second listener share the port and take its datagrams: the port is checked free first,
the option cleared once bound, and no other socket found on it then); a port in use, a refused or
unreachable TCP peer, a serial device that cannot be opened are runtime faults
(:class:`~gimbalctl.errors.LinkError`, exit 1); an address that is not of this machine or cannot be
resolved is bad input (exit 2).

Importing this module imports pymavlink (``pip install 'gimbalctl[mavlink]'``); it sets
``MAVLINK20=1`` first, since the gimbal messages (280–286) exist only in MAVLink 2.
"""
from __future__ import annotations

import errno
import os
import select
import socket
import time
from typing import Any

from ..errors import GimbalError, InputError, LinkError
from ..live import checked_port

os.environ["MAVLINK20"] = "1"      # before pymavlink is first imported: messages 280-286 are v2-only
try:
    from pymavlink import mavutil
except ImportError:      # pragma: no cover - the extra is missing
    raise InputError("gimbalctl mavlink needs pymavlink: .venv/bin/pip install -e '.[mavlink]'") from None

mavlink = mavutil.mavlink      # the dialect (ardupilotmega, which includes common): constants, messages

__all__ = ["Link", "check_connect", "mavlink", "NETWORK_SCHEMES"]

NETWORK_SCHEMES = ("udpin", "udpout", "tcp")
#: errors of opening that say the address itself is wrong (bad input), not that its peer or port is busy
_BAD_ADDRESS = (errno.EADDRNOTAVAIL, errno.EAFNOSUPPORT, errno.EINVAL)


def check_connect(spec: str, allow_remote: bool) -> tuple[str, str]:
    """``(scheme, spec)`` of a ``--connect`` string, checked: a known scheme with ``HOST:PORT`` (port
    1–65535, host loopback unless ``allow_remote``), or a serial device path. InputError otherwise."""
    text = spec.strip()
    if not text:
        raise InputError("--connect: empty; expected e.g. udpin:127.0.0.1:14560, tcp:127.0.0.1:5760 or /dev/ttyACM0")
    scheme, sep, rest = text.partition(":")
    if scheme == "udp" and sep:
        raise InputError(f"--connect {spec!r}: udp: is ambiguous (pymavlink listens, MAVProxy's --out sends); "
                         f"use udpin:{rest} to listen for the autopilot or udpout:{rest} to send to it")
    if not sep or scheme not in NETWORK_SCHEMES:
        if text.startswith("/dev/") or text.upper().startswith("COM"):
            return "serial", text
        raise InputError(f"--connect {spec!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT "
                         "or a serial device (/dev/tty...)")
    host, sep, port_s = rest.rpartition(":")
    checked_port(host, port_s if sep and host else "", allow_remote, what=f"--connect {spec!r}",
                 usage=f"{scheme}:HOST:PORT")
    return scheme, text


class Link:
    """A pymavlink connection as the gimbal device: its own ids (``sysid`` may change once the
    autopilot is heard), :meth:`recv` of whole messages with a timeout, ``mav`` to send."""

    def __init__(self, spec: str, *, baud: int = 115200, sysid: int = 1, compid: int = 154,
                 allow_remote: bool = False):
        self.scheme, self.spec = check_connect(spec, allow_remote)
        if not 1 <= sysid <= 255 or not 1 <= compid <= 255:
            raise InputError(f"--sysid/--compid: expected 1 to 255, got {sysid}/{compid}")
        kw: dict[str, Any] = {"source_system": sysid, "source_component": compid, "autoreconnect": False}
        if self.scheme == "serial":
            kw["baud"] = baud
        if self.scheme == "tcp":
            kw["retries"] = 0
        host, _, port = self.spec.partition(":")[2].rpartition(":")
        self.address = f"{host}:{port}" if self.scheme != "serial" else self.spec
        try:
            if self.scheme == "udpin":
                _check_udp_free(host, int(port))
            self.conn = mavutil.mavlink_connection(self.spec, **kw)
            if self.scheme == "udpin":     # once bound, no later listener may share the port
                self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
                self._check_alone()
        except OSError as e:
            raise self._open_error(e) from None
        except ValueError as e:
            raise InputError(f"--connect {spec}: {e}") from None
        self.mav = self.conn.mav
        self.closed = False
        if hasattr(self.conn, "handle_eof"):
            # pymavlink's TCP link prints and carries on at EOF (a select() that never blocks again):
            # a closed peer is a lost link here
            self.conn.handle_eof = self._lost
            self.conn.handle_disconnect = self._lost

    def _check_alone(self) -> None:
        """After binding: no other socket shares the port (one that bound with ``SO_REUSEADDR`` between
        the check before and this bind, e.g. two devices started at once); OSError EADDRINUSE if one
        does. Where ``/proc/net/udp`` is not readable, the check before the bind is all there is."""
        sock = self.conn.port
        host, port = sock.getsockname()[:2]
        others = _udp_inodes(host, port) - {str(os.fstat(sock.fileno()).st_ino)}
        if others:
            self.conn.close()
            raise OSError(errno.EADDRINUSE, os.strerror(errno.EADDRINUSE))

    def _open_error(self, e: OSError) -> GimbalError:
        """The error of a failed open: bad input for an address that cannot be this machine's or be
        resolved, else a runtime fault (a port in use, a peer refusing or not there)."""
        why = e.strerror or str(e)
        if isinstance(e, socket.gaierror) or e.errno in _BAD_ADDRESS:
            return InputError(f"--connect {self.spec}: {self.address} cannot be used here: {why}")
        if e.errno == errno.EADDRINUSE:
            port = int(self.address.rpartition(":")[2])
            return LinkError(f"--connect {self.spec}: UDP port {port} is in use by {_udp_holder(port)}; "
                             "one gimbal device per port (stop the other one or choose another port)")
        if e.errno == errno.ECONNREFUSED:
            return LinkError(f"--connect {self.spec}: nothing accepts connections at {self.address} "
                             "(is the autopilot, SITL or router running and listening there?)")
        return LinkError(f"--connect {self.spec}: cannot open: {why}")

    def can_send(self) -> bool:
        """False while a send would reach nobody (``udpin`` before a peer was heard)."""
        return self.scheme != "udpin" or bool(getattr(self.conn, "clients", ()))

    def peers(self) -> str | None:
        """Who a message sent now goes to: ``udpin`` the peers heard so far (None before the first);
        ``udpout``/``tcp`` the address (whether anyone listens on UDP is not known); serial the device."""
        if self.scheme == "udpin":
            heard = sorted(getattr(self.conn, "clients", ()))
            return ", ".join(f"{h}:{p}" for h, p in heard) or None
        return self.address

    @property
    def sysid(self) -> int:
        return int(self.mav.srcSystem)

    @sysid.setter
    def sysid(self, value: int) -> None:
        self.mav.srcSystem = int(value)

    @property
    def compid(self) -> int:
        return int(self.mav.srcComponent)

    def _lost(self) -> None:
        raise LinkError(f"--connect {self.spec}: the link was closed by the other end")

    def recv(self, timeout: float) -> Any:
        """The next message, waiting up to ``timeout`` s for one; None if none came. A message with a
        bad CRC or of an unknown id comes back as pymavlink's ``BAD_DATA`` (the caller counts it).
        A closed or failed connection raises :class:`~gimbalctl.errors.LinkError`."""
        try:
            msg = self.conn.recv_msg()
            if msg is not None or timeout <= 0:
                return msg
            fd = getattr(self.conn, "fd", None)
            if fd is not None:
                select.select([fd], [], [], timeout)
            else:                                  # pragma: no cover - a link without a descriptor
                time.sleep(min(timeout, 0.002))
            return self.conn.recv_msg()
        except LinkError:
            raise
        except OSError as e:
            raise LinkError(f"--connect {self.spec}: the link failed: {e.strerror or e}") from e

    def next(self) -> Any:
        """A message already received and buffered, or None (does not wait)."""
        return self.recv(0.0)

    def close(self) -> None:
        """Close the connection; idempotent."""
        if not self.closed:
            self.closed = True
            self.conn.close()


def _check_udp_free(host: str, port: int) -> None:
    """Bind ``host:port`` without ``SO_REUSEADDR`` and let it go: OSError (EADDRINUSE) if any socket
    holds the port, even one that allows sharing it (as pymavlink's listeners do)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host, port))
    finally:
        probe.close()


def _udp_inodes(host: str, port: int, proc: str = "/proc") -> set[str]:
    """The inodes of the IPv4 UDP sockets bound to ``port`` on ``host`` or the wildcard address (all of
    them when ``host`` is the wildcard), from ``/proc/net/udp``; empty where it is not readable."""
    found = set()
    try:
        with open(os.path.join(proc, "net", "udp"), encoding="ascii") as f:
            for line in f.readlines()[1:]:
                parts = line.split()
                if len(parts) <= 9:
                    continue
                addr_hex, _, port_hex = parts[1].partition(":")
                addr = socket.inet_ntoa(bytes.fromhex(addr_hex)[::-1])
                if int(port_hex, 16) == port and (addr in (host, "0.0.0.0") or host == "0.0.0.0"):
                    found.add(parts[9])
    except (OSError, ValueError):
        pass
    return found


def _udp_holder(port: int, host: str = "0.0.0.0", proc: str = "/proc") -> str:
    """Who holds UDP ``port``: ``PID 1234 (gimbalctl mavlink …)`` from ``/proc/net/udp`` and the
    processes' descriptors, else ``another process``."""
    from ..dxl.usb import describe_holder

    inodes = {f"socket:[{i}]" for i in _udp_inodes(host, port, proc)}
    for pid in sorted(int(d) for d in os.listdir(proc) if d.isdigit()) if inodes else ():
        fd_dir = os.path.join(proc, str(pid), "fd")
        try:
            if any(os.readlink(os.path.join(fd_dir, fd)) in inodes for fd in os.listdir(fd_dir)):
                return describe_holder(pid, proc=proc)
        except OSError:
            continue
    return "another process"
