"""The USB side of a Dynamixel adapter: its latency timer (sysfs) and the serial ports to try."""
from __future__ import annotations

import glob
import os
from pathlib import Path

__all__ = ["SYSFS_USB_SERIAL", "latency_timer_path", "set_latency_timer", "serial_ports"]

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
    return sorted(glob.glob("/dev/serial/by-id/*")) + sorted(glob.glob("/dev/ttyUSB*")) + \
        sorted(glob.glob("/dev/ttyACM*"))
