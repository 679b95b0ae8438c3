"""The MAVLink connection of the gimbal device: the ``--connect`` string checked, pymavlink opened
with MAVLink 2 framing, messages received without blocking the caller longer than asked.

Connection strings (pymavlink's): ``udpin:HOST:PORT`` (listen; replies go to every peer heard),
``udpout:HOST:PORT`` (send to), ``tcp:HOST:PORT`` (connect to, e.g. a SITL's or a router's TCP
port; the device ends when it closes), or a serial device (``/dev/ttyACM0``; the baud with ``baud=``). A network address other
than loopback is refused unless ``allow_remote``: a gimbal on a network answers whoever talks to it.

Importing this module imports pymavlink (``pip install 'gimbalctl[mavlink]'``); it sets
``MAVLINK20=1`` first, since the gimbal messages (280–286) exist only in MAVLink 2.
"""
from __future__ import annotations

import os
import select
import socket
import time
from typing import Any

from ..errors import InputError, LinkError
from ..live import checked_port

os.environ["MAVLINK20"] = "1"      # before pymavlink is first imported: messages 280-286 are v2-only
try:
    from pymavlink import mavutil
except ImportError:      # pragma: no cover - the extra is missing
    raise InputError("gimbalctl mavlink needs pymavlink: .venv/bin/pip install -e '.[mavlink]'") from None

mavlink = mavutil.mavlink      # the dialect (ardupilotmega, which includes common): constants, messages

__all__ = ["Link", "check_connect", "mavlink", "NETWORK_SCHEMES"]

NETWORK_SCHEMES = ("udpin", "udpout", "udp", "tcp")


def check_connect(spec: str, allow_remote: bool) -> tuple[str, str]:
    """``(scheme, spec)`` of a ``--connect`` string, checked: a known scheme with ``HOST:PORT`` (port
    1–65535, host loopback unless ``allow_remote``), or a serial device path. InputError otherwise."""
    text = spec.strip()
    if not text:
        raise InputError("--connect: empty; expected e.g. udpin:127.0.0.1:14560, tcp:127.0.0.1:5760 or /dev/ttyACM0")
    scheme, sep, rest = text.partition(":")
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
        try:
            self.conn = mavutil.mavlink_connection(self.spec, **kw)
        except (OSError, socket.error) as e:
            raise InputError(f"--connect {spec}: cannot open: {getattr(e, 'strerror', None) or e}") from None
        except ValueError as e:
            raise InputError(f"--connect {spec}: {e}") from None
        self.mav = self.conn.mav
        self.closed = False
        if hasattr(self.conn, "handle_eof"):
            # pymavlink's TCP link prints and carries on at EOF (a select() that never blocks again):
            # a closed peer is a lost link here
            self.conn.handle_eof = self._lost
            self.conn.handle_disconnect = self._lost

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
