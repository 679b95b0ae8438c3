"""The one exception tree of gimbalctl.

Every class also inherits the matching standard type, so callers can catch
``ValueError`` or ``OSError`` without knowing gimbalctl. The CLI maps
:class:`InputError` subclasses to exit code 2 (bad input) and every other
:class:`GimbalError` to exit code 1 (a runtime fault).
"""
from __future__ import annotations

from typing import Sequence

from .control_table import decode_hardware_error   # the bits of Hardware Error Status (address 70)


class GimbalError(Exception):
    """Base of every gimbalctl error."""


class InputError(GimbalError, ValueError):
    """Bad input from the user: a file, an option, an argument. CLI exit 2."""


class ConfigError(InputError):
    """A configuration file or value is invalid.

    ``file`` and ``key`` (dotted, e.g. ``joints[1].max_deg``) say where.
    """

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.file = file
        self.key = key
        where = ": ".join(p for p in (file, key) if p)
        super().__init__(f"{where}: {message}" if where else message)
        self.message = message


class TrajectoryError(InputError):
    """A trajectory file or stream is malformed. Carries ``file`` and ``line`` (1-based)."""

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None):
        self.file = file
        self.line = line
        self.message = message
        if file is not None and line is not None:
            text = f"{file}:{line}: {message}"
        elif file is not None:
            text = f"{file}: {message}"
        else:
            text = message
        super().__init__(text)


class UnreachableError(InputError):
    """An orientation has no joint solution inside the joint limits.

    ``joint`` names the joint whose limit blocks it (None when no branch exists at all);
    ``index`` is the sample index on a path, when known.
    """

    def __init__(self, message: str, *, joint: str | None = None, index: int | None = None,
                 time: float | None = None):
        self.joint = joint
        self.index = index
        self.time = time
        super().__init__(message)


class LimitError(InputError):
    """A commanded value lies outside a configured limit (angle, velocity, acceleration).

    Bad input, found before anything moves. A joint *found* outside its limits at run time
    is a :class:`PoseLimitError`."""


class PoseLimitError(GimbalError, ValueError):
    """A joint was found outside its limits at run time (e.g. moved by hand while torque was off):
    a runtime fault (CLI exit 1), not bad input. ``joint`` names it, ``position`` is in rad."""

    def __init__(self, message: str, *, joint: str | None = None, position: float | None = None):
        self.joint = joint
        self.position = position
        super().__init__(message)


class InfeasibleError(LimitError):
    """A timed path needs more joint velocity or acceleration than configured.

    ``report`` holds the feasibility report (see kinematics.check_path).
    """

    def __init__(self, message: str, *, report: object | None = None):
        self.report = report
        super().__init__(message)


class BusError(GimbalError, OSError):
    """Communication with the servos failed."""


class PortInUseError(BusError):
    """The serial port is held (locked) by another open; ``pid`` names the holder when known."""

    def __init__(self, message: str, *, pid: int | None = None):
        self.pid = pid
        super().__init__(message)


class BusTimeoutError(BusError, TimeoutError):
    """A servo did not answer in time. ``servo_id`` names it."""

    def __init__(self, message: str, *, servo_id: int | None = None):
        self.servo_id = servo_id
        super().__init__(message)


class ServoFault(BusError):
    """A servo latched a hardware error. ``servo_id`` and ``bits`` (address 70, see
    :class:`gimbalctl.control_table.HardwareError`) say which."""

    def __init__(self, message: str | None = None, *, servo_id: int, bits: int,
                 joint: str | None = None):
        self.servo_id = servo_id
        self.bits = bits
        self.joint = joint
        if message is None:
            who = f"servo {servo_id}" + (f" ({joint})" if joint else "")
            message = (f"{who} hardware error 0x{bits:02X}: "
                       f"{', '.join(decode_hardware_error(bits)) or 'none'}; only a reboot clears it")
        super().__init__(message)

    @property
    def names(self) -> Sequence[str]:
        return decode_hardware_error(self.bits)


class ProtocolError(BusError):
    """A malformed or unexpected packet (bad CRC, wrong length, error status)."""

    def __init__(self, message: str, *, servo_id: int | None = None, error: int | None = None):
        self.servo_id = servo_id
        self.error = error
        super().__init__(message)


class LinkError(GimbalError, ConnectionError):
    """The link a command is driven over (e.g. ``gimbalctl mavlink --connect``) was lost: the
    gimbal brakes and the stop action runs (exit 1)."""


class SingularityWarning(UserWarning):
    """A path passes at or near gimbal lock (a keyhole)."""
