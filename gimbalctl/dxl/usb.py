"""The USB side of a Dynamixel adapter: its latency timer (sysfs), the serial ports to try, and
who holds a port that is in use."""
from __future__ import annotations

import glob
import os
from pathlib import Path

__all__ = ["SYSFS_USB_SERIAL", "latency_timer_path", "set_latency_timer", "serial_ports", "port_holder",
           "describe_holder"]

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


def port_holder(port: str, *, proc: str = "/proc") -> int | None:
    """The PID of the process holding ``port`` locked, or None when it cannot be found.

    First the flock lock table (``/proc/locks``: the lock pyserial's ``exclusive=True`` takes,
    matched by the device and inode of the port); else any other process with the port open
    (``/proc/*/fd`` links), which names someone using it, not necessarily the locker."""
    try:
        st = os.stat(port)
        real = os.path.realpath(port)
    except OSError:
        return None
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        with open(os.path.join(proc, "locks"), encoding="ascii", errors="replace") as f:
            for line in f:
                parts = line.split()
                if "->" in parts:                # a waiter, not the holder
                    continue
                if len(parts) >= 6 and parts[1] == "FLOCK" and parts[5] == dev and parts[4].isdigit():
                    return int(parts[4])
    except OSError:
        pass
    me = os.getpid()
    try:
        pids = [int(d) for d in os.listdir(proc) if d.isdigit() and int(d) != me]
    except OSError:
        return None
    for pid in sorted(pids):
        fd_dir = os.path.join(proc, str(pid), "fd")
        try:
            links = os.listdir(fd_dir)
        except OSError:
            continue                             # gone, or not ours to look at
        for fd in links:
            try:
                if os.readlink(os.path.join(fd_dir, fd)) == real:
                    return pid
            except OSError:
                continue
    return None


def describe_holder(pid: int | None, *, proc: str = "/proc") -> str:
    """``"PID 1234 (gimbalctl play lock-pass.csv)"``, or ``"another process"`` when unknown."""
    if pid is None:
        return "another process"
    try:
        with open(os.path.join(proc, str(pid), "cmdline"), "rb") as f:
            argv = [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
    except OSError:
        argv = []
    if argv:
        argv[0] = os.path.basename(argv[0])
        if argv[0].startswith("python") and len(argv) > 1:
            argv = argv[1:]
            argv[0] = os.path.basename(argv[0])
        cmd = " ".join(argv)
        if len(cmd) > 60:
            cmd = cmd[:57] + "..."
        return f"PID {pid} ({cmd})"
    return f"PID {pid}"
