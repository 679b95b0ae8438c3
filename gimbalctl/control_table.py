"""The Dynamixel X-series control table and the servo models, each fact once.

Shared by the ``dxl://`` driver (:mod:`gimbalctl.dxl`), the firmware model and
the Protocol 2.0 emulator (the simulated hardware, ``sim/``). Source: the ROBOTIS e-Manual
pages of XM430-W350, XL430-W250 and XM540-W270 (summarised in
``shared/reference/x-series-control-table.md``).

* An :class:`Item` is one register: address, size, sign, access (``R`` or
  ``RW``), EEPROM (address < 64: writable only while Torque Enable is 0) or
  RAM, factory default and static write range. The module constants
  (``TORQUE_ENABLE``, ``GOAL_POSITION``, …) are the X-series layout with the
  reference model's (XM430-W350) defaults and ranges: a read or a write names
  one of them, e.g. ``port.read_item(sid, TORQUE_ENABLE)``.
* A :class:`ServoModel` holds a model's facts (model number, resolution,
  stall torque, no-load speed, factory gains, current unit, …) and its own
  control table (:meth:`ServoModel.item`, :meth:`ServoModel.item_at`), derived
  from the layout and those facts. :data:`SERVO_MODELS` (by name) and
  :data:`BY_NUMBER` (by model number) list the models the configs may name.

Ranges that depend on other registers (Goal Position against the position
limits, Goal PWM against PWM Limit, …) are the firmware's to check.
A new servo model is one more :class:`ServoModel` in :data:`SERVO_MODELS`.
"""
from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

__all__ = [
    "Item", "ServoModel", "Gains", "SERVO_MODELS", "BY_NUMBER", "LAYOUT", "model_name", "span",
    "HardwareError", "decode_hardware_error", "NamedModel",
    "EEPROM_END", "TABLE_SIZE", "INDIRECT_ADDRESS_BASE", "INDIRECT_DATA_BASE", "INDIRECT_COUNT",
    "TICKS_PER_REV", "CENTER_TICK", "MULTITURN_MAX", "VELOCITY_UNIT", "ACCEL_UNIT", "VELOCITY_UNIT_RPM",
    "ACCEL_UNIT_RPM2", "PWM_MAX",
    "RETURN_DELAY_UNIT", "WATCHDOG_UNIT", "BAUD_CODES", "OPERATING_MODES",
    "FAST_READ_MIN_FIRMWARE", "WATCHDOG_MIN_FIRMWARE", "TIME_PROFILE_MIN_FIRMWARE",
    "TORQUE_BY_GOAL_MIN_FIRMWARE",
]

EEPROM_END = 64                 # addresses below this are EEPROM
TABLE_SIZE = 252                # bytes of control table modelled (0..251)
INDIRECT_ADDRESS_BASE = 168     # Indirect Address 1..28, 2 bytes each
INDIRECT_DATA_BASE = 224        # Indirect Data 1..28, 1 byte each
INDIRECT_COUNT = 28

TICKS_PER_REV = 4096                             # pulses per turn (every X-series model)
CENTER_TICK = 2048                               # the servo angle 0
MULTITURN_MAX = 1_048_575                        # |Goal Position| in extended position mode (±256 turns)
VELOCITY_UNIT_RPM = 0.229                        # rpm per velocity unit
ACCEL_UNIT_RPM2 = 214.577                        # rev/min² per acceleration unit
VELOCITY_UNIT = VELOCITY_UNIT_RPM * 2.0 * math.pi / 60.0    # rad/s per velocity unit
ACCEL_UNIT = ACCEL_UNIT_RPM2 * 2.0 * math.pi / 3600.0       # rad/s² per acceleration unit
PWM_MAX = 885                                    # PWM units of 100 % duty
RETURN_DELAY_UNIT = 2e-6                         # s per Return Delay Time unit
WATCHDOG_UNIT = 0.020                            # s per Bus Watchdog unit

#: Baud Rate register (address 8): bits/s → register value.
BAUD_CODES = {9600: 0, 57600: 1, 115200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5,
              4_000_000: 6, 4_500_000: 7}
#: Operating Mode register (address 11): value → name.
OPERATING_MODES = {0: "current", 1: "velocity", 3: "position", 4: "extended position",
                   5: "current-based position", 16: "PWM"}

# Firmware versions that gate features (X430/X540).
WATCHDOG_MIN_FIRMWARE = 38        # Drive Mode and Bus Watchdog
TIME_PROFILE_MIN_FIRMWARE = 42    # time-based profile, Clear
FAST_READ_MIN_FIRMWARE = 45       # Fast Sync/Bulk Read, Control Table Backup
TORQUE_BY_GOAL_MIN_FIRMWARE = 45  # Drive Mode bit 3: torque on by goal update


@dataclass(frozen=True, slots=True)
class Item:
    """One control-table item. ``lo``/``hi``: inclusive static write range (None = not checked)."""

    address: int
    size: int
    name: str
    access: str = "RW"          # "R" or "RW"
    default: int | None = None
    lo: int | None = None
    hi: int | None = None
    signed: bool = False

    @property
    def eeprom(self) -> bool:
        """True for EEPROM items (address < 64): locked while torque is on."""
        return self.address < EEPROM_END

    @property
    def writable(self) -> bool:
        return self.access == "RW"

    def decode(self, data: bytes) -> int:
        """Little-endian bytes of this item → integer (signed if the item is signed)."""
        return int.from_bytes(data, "little", signed=self.signed)

    def encode(self, value: int) -> bytes:
        """Integer → little-endian bytes; values wrap to the item's size (two's complement)."""
        return (value & ((1 << (8 * self.size)) - 1)).to_bytes(self.size, "little")


def span(*items: Item) -> tuple[int, int]:
    """``(address, size)`` of adjacent items read or written as one block, e.g.
    ``span(PRESENT_VELOCITY, PRESENT_POSITION)`` → ``(128, 8)``."""
    for a, b in zip(items, items[1:]):
        if a.address + a.size != b.address:
            raise ValueError(f"{a.name!r} and {b.name!r} are not adjacent")
    return items[0].address, items[-1].address + items[-1].size - items[0].address


# --------------------------------------------------------------------------- the X-series layout
# (defaults and ranges of the reference model XM430-W350; a ServoModel's items are its own)

I = Item
# EEPROM
MODEL_NUMBER = I(0, 2, "Model Number", "R", 1020)
MODEL_INFORMATION = I(2, 4, "Model Information", "R", 0)
FIRMWARE_VERSION = I(6, 1, "Firmware Version", "R", 52)
ID = I(7, 1, "ID", "RW", 1, 0, 252)
BAUD_RATE = I(8, 1, "Baud Rate", "RW", 1, 0, 7)
RETURN_DELAY_TIME = I(9, 1, "Return Delay Time", "RW", 250, 0, 254)
DRIVE_MODE = I(10, 1, "Drive Mode", "RW", 0, 0, 13)
OPERATING_MODE = I(11, 1, "Operating Mode", "RW", 3, 0, 16)
SECONDARY_ID = I(12, 1, "Secondary ID", "RW", 255, 0, 255)
PROTOCOL_TYPE = I(13, 1, "Protocol Type", "RW", 2, 1, 2)
HOMING_OFFSET = I(20, 4, "Homing Offset", "RW", 0, -1_044_479, 1_044_479, True)
MOVING_THRESHOLD = I(24, 4, "Moving Threshold", "RW", 10, 0, 1023)
TEMPERATURE_LIMIT = I(31, 1, "Temperature Limit", "RW", 80, 0, 100)
MAX_VOLTAGE_LIMIT = I(32, 2, "Max Voltage Limit", "RW", 160, 95, 160)
MIN_VOLTAGE_LIMIT = I(34, 2, "Min Voltage Limit", "RW", 95, 95, 160)
PWM_LIMIT = I(36, 2, "PWM Limit", "RW", PWM_MAX, 0, PWM_MAX)
CURRENT_LIMIT = I(38, 2, "Current Limit", "RW", 1193, 0, 1193)
VELOCITY_LIMIT = I(44, 4, "Velocity Limit", "RW", 200, 0, 1023)
MAX_POSITION_LIMIT = I(48, 4, "Max Position Limit", "RW", TICKS_PER_REV - 1, 0, TICKS_PER_REV - 1)
MIN_POSITION_LIMIT = I(52, 4, "Min Position Limit", "RW", 0, 0, TICKS_PER_REV - 1)
STARTUP_CONFIGURATION = I(60, 1, "Startup Configuration", "RW", 0, 0, 3)
SHUTDOWN = I(63, 1, "Shutdown", "RW", 52, 0, 255)
# RAM
TORQUE_ENABLE = I(64, 1, "Torque Enable", "RW", 0, 0, 1)
LED = I(65, 1, "LED", "RW", 0, 0, 1)
STATUS_RETURN_LEVEL = I(68, 1, "Status Return Level", "RW", 2, 0, 2)
REGISTERED_INSTRUCTION = I(69, 1, "Registered Instruction", "R", 0)
HARDWARE_ERROR_STATUS = I(70, 1, "Hardware Error Status", "R", 0)
VELOCITY_I_GAIN = I(76, 2, "Velocity I Gain", "RW", 1920, 0, 16383)
VELOCITY_P_GAIN = I(78, 2, "Velocity P Gain", "RW", 100, 0, 16383)
POSITION_D_GAIN = I(80, 2, "Position D Gain", "RW", 0, 0, 16383)
POSITION_I_GAIN = I(82, 2, "Position I Gain", "RW", 0, 0, 16383)
POSITION_P_GAIN = I(84, 2, "Position P Gain", "RW", 800, 0, 16383)
FEEDFORWARD_2ND_GAIN = I(88, 2, "Feedforward 2nd Gain", "RW", 0, 0, 16383)
FEEDFORWARD_1ST_GAIN = I(90, 2, "Feedforward 1st Gain", "RW", 0, 0, 16383)
BUS_WATCHDOG = I(98, 1, "Bus Watchdog", "RW", 0, 0, 127, True)
GOAL_PWM = I(100, 2, "Goal PWM", "RW", PWM_MAX, -PWM_MAX, PWM_MAX, True)
GOAL_CURRENT = I(102, 2, "Goal Current", "RW", 1193, -1193, 1193, True)
GOAL_VELOCITY = I(104, 4, "Goal Velocity", "RW", 0, -1023, 1023, True)
PROFILE_ACCELERATION = I(108, 4, "Profile Acceleration", "RW", 0, 0, 32767)
PROFILE_VELOCITY = I(112, 4, "Profile Velocity", "RW", 0, 0, 32767)
GOAL_POSITION = I(116, 4, "Goal Position", "RW", CENTER_TICK, -MULTITURN_MAX, MULTITURN_MAX, True)
REALTIME_TICK = I(120, 2, "Realtime Tick", "R", 0)
MOVING = I(122, 1, "Moving", "R", 0)
MOVING_STATUS = I(123, 1, "Moving Status", "R", 0)
PRESENT_PWM = I(124, 2, "Present PWM", "R", 0, signed=True)
PRESENT_CURRENT = I(126, 2, "Present Current", "R", 0, signed=True)   # Present Load without current sensing
PRESENT_VELOCITY = I(128, 4, "Present Velocity", "R", 0, signed=True)
PRESENT_POSITION = I(132, 4, "Present Position", "R", CENTER_TICK, signed=True)
VELOCITY_TRAJECTORY = I(136, 4, "Velocity Trajectory", "R", 0, signed=True)
POSITION_TRAJECTORY = I(140, 4, "Position Trajectory", "R", CENTER_TICK, signed=True)
PRESENT_INPUT_VOLTAGE = I(144, 2, "Present Input Voltage", "R", 120)
PRESENT_TEMPERATURE = I(146, 1, "Present Temperature", "R", 30)
INDIRECT_ADDRESSES = tuple(I(INDIRECT_ADDRESS_BASE + 2 * n, 2, f"Indirect Address {n + 1}", "RW",
                             INDIRECT_DATA_BASE + n, EEPROM_END, TABLE_SIZE - 1) for n in range(INDIRECT_COUNT))
INDIRECT_DATA = tuple(I(INDIRECT_DATA_BASE + n, 1, f"Indirect Data {n + 1}", "RW", 0)
                      for n in range(INDIRECT_COUNT))
del I

#: Every item of the layout, by address (the constants above, then the indirect items).
LAYOUT: tuple[Item, ...] = tuple(sorted(
    (v for k, v in globals().items() if k.isupper() and isinstance(v, Item)),
    key=lambda it: it.address)) + INDIRECT_ADDRESSES + INDIRECT_DATA


# --------------------------------------------------------------------------- hardware errors

class HardwareError(enum.IntFlag):
    """The bits of Hardware Error Status (address 70) and of Shutdown (63): the one table of them.

    (Beside the items they belong to, not in the codec: :mod:`gimbalctl.errors` names them
    in :class:`~gimbalctl.errors.ServoFault`, and the codec imports the errors.)
    """

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


def decode_hardware_error(bits: int) -> list[str]:
    """Names of the Hardware Error Status bits set in ``bits``, e.g. 0x24 → ``["overheating", "overload"]``."""
    names = [str(b.name).lower().replace("_", " ") for b in HardwareError if bits & b]
    unknown = bits & ~sum(HardwareError)
    if unknown:
        names.append(f"unknown bits 0x{unknown:02X}")
    return names


# --------------------------------------------------------------------------- servo models

class Gains(NamedTuple):
    """Factory gains (register values)."""

    velocity_i: int
    velocity_p: int
    position_d: int
    position_i: int
    position_p: int


@dataclass(frozen=True)
class ServoModel:
    """One Dynamixel model: its datasheet facts and its control table.

    Electrical facts at ``rated_voltage`` (12 V unless stated); ``current_limit``
    None means no current sensing (address 126 is Present Load, 0.1 % units,
    and there is no Current Limit / Goal Current).
    """

    name: str
    model_number: int
    modes: tuple[int, ...]           # operating modes the model supports
    stall_torque: float              # N·m
    no_load_speed: float             # rad/s
    stall_current: float             # A
    rated_voltage: int               # 0.1 V (what Present Input Voltage reads on the bench)
    gains: Gains
    velocity_limit_default: int      # velocity units (0.229 rpm)
    temperature_limit: int           # °C
    voltage_limits: tuple[int, int]  # (min, max) in 0.1 V
    current_limit: int | None        # current units; None = no current sensing
    drive_mode_bits: int             # Drive Mode bits the model has (bit 1, dual joint: X540 only)
    resolution: int = TICKS_PER_REV  # pulses per turn
    current_unit: float = 0.00269    # A per current unit
    items: dict[int, Item] = field(init=False, repr=False, compare=False)    # by address
    by_name: dict[str, Item] = field(init=False, repr=False, compare=False)
    owner: tuple[int, ...] = field(init=False, repr=False, compare=False)    # address → item address, -1 none

    def __post_init__(self) -> None:
        items = _model_items(self)
        owner = [-1] * TABLE_SIZE
        for it in items:
            for a in range(it.address, it.address + it.size):
                if owner[a] != -1:
                    raise RuntimeError(f"{self.name}: items overlap at address {a}")  # pragma: no cover
                owner[a] = it.address
        object.__setattr__(self, "items", {it.address: it for it in items})
        object.__setattr__(self, "by_name", {it.name: it for it in items})
        object.__setattr__(self, "owner", tuple(owner))

    @property
    def has_current(self) -> bool:
        """True when the model senses current (Current Limit, Goal Current, Present Current)."""
        return self.current_limit is not None

    @property
    def position_p_gain(self) -> int:
        return self.gains.position_p

    @property
    def position_d_gain(self) -> int:
        return self.gains.position_d

    def item(self, name: str) -> Item:
        """The item called ``name`` (e.g. ``"Goal Position"``); KeyError names the model."""
        try:
            return self.by_name[name]
        except KeyError:
            raise KeyError(f"{self.name} has no control-table item {name!r}") from None

    def item_at(self, address: int) -> Item | None:
        """The item starting at ``address``, or None."""
        return self.items.get(address)

    def item_covering(self, address: int) -> Item | None:
        """The item whose bytes include ``address``, or None for a gap."""
        if 0 <= address < len(self.owner):
            a = self.owner[address]
            return self.items[a] if a >= 0 else None
        return None

    def has(self, name: str) -> bool:
        return name in self.by_name


def _model_items(m: ServoModel) -> list[Item]:
    """The layout with ``m``'s defaults and ranges; without the current items if it has no current sensing."""
    r = dataclasses.replace
    v_min, v_max = m.voltage_limits
    g = m.gains
    own = {
        MODEL_NUMBER: dict(default=m.model_number),
        DRIVE_MODE: dict(hi=m.drive_mode_bits),
        TEMPERATURE_LIMIT: dict(default=m.temperature_limit),
        MAX_VOLTAGE_LIMIT: dict(default=v_max, lo=v_min, hi=v_max),
        MIN_VOLTAGE_LIMIT: dict(default=v_min, lo=v_min, hi=v_max),
        VELOCITY_LIMIT: dict(default=m.velocity_limit_default),
        VELOCITY_I_GAIN: dict(default=g.velocity_i),
        VELOCITY_P_GAIN: dict(default=g.velocity_p),
        POSITION_D_GAIN: dict(default=g.position_d),
        POSITION_I_GAIN: dict(default=g.position_i),
        POSITION_P_GAIN: dict(default=g.position_p),
        PRESENT_INPUT_VOLTAGE: dict(default=m.rated_voltage),
    }
    if m.current_limit is not None:
        c = m.current_limit
        own[CURRENT_LIMIT] = dict(default=c, hi=c)
        own[GOAL_CURRENT] = dict(default=c, lo=-c, hi=c)
    else:
        own[PRESENT_CURRENT] = dict(name="Present Load")
    out = []
    for it in LAYOUT:
        if m.current_limit is None and it in (CURRENT_LIMIT, GOAL_CURRENT):
            continue
        out.append(r(it, **own[it]) if it in own else it)
    return out


def _rpm(x: float) -> float:
    return x * 2.0 * math.pi / 60.0


SERVO_MODELS: dict[str, ServoModel] = {m.name: m for m in (
    ServoModel("XM430-W350", 1020, (0, 1, 3, 4, 5, 16), stall_torque=4.1, no_load_speed=_rpm(46),
               stall_current=2.3, rated_voltage=120, gains=Gains(1920, 100, 0, 0, 800),
               velocity_limit_default=200, temperature_limit=80, voltage_limits=(95, 160),
               current_limit=1193, drive_mode_bits=0b1101),
    # at 11.1 V (its recommended supply): 1.4 N·m, 57 rpm
    ServoModel("XL430-W250", 1060, (1, 3, 4, 16), stall_torque=1.4, no_load_speed=_rpm(57),
               stall_current=1.3, rated_voltage=111, gains=Gains(1000, 100, 4000, 0, 640),
               velocity_limit_default=265, temperature_limit=72, voltage_limits=(60, 140),
               current_limit=None, drive_mode_bits=0b1101),
    ServoModel("XM540-W270", 1120, (0, 1, 3, 4, 5, 16), stall_torque=10.6, no_load_speed=_rpm(30),
               stall_current=4.4, rated_voltage=120, gains=Gains(1920, 100, 0, 0, 800),
               velocity_limit_default=128, temperature_limit=80, voltage_limits=(95, 160),
               current_limit=2047, drive_mode_bits=0b1111),
)}

BY_NUMBER: dict[int, ServoModel] = {m.model_number: m for m in SERVO_MODELS.values()}

#: Model numbers of other X-series models (not simulated, but named by scan and status).
_OTHER_MODEL_NUMBERS = {1000: "XH430-W350", 1010: "XH430-W210", 1030: "XM430-W210", 1080: "XC430-W240",
                        1100: "XH540-W270", 1130: "XM540-W150", 1200: "XL330-M288", 1220: "XC330-T288"}
_model_names: dict[int, str] | None = None


def model_name(number: int) -> str:
    """Model number → name, e.g. 1020 → ``"XM430-W350"`` (``"model 1234"`` when unknown).

    Also knows the model-number table the dynamixel-sdk wheel ships
    (``dynamixel_easy_sdk/control_table/dynamixel.model``), when it is installed.
    """
    global _model_names
    if _model_names is None:
        names: dict[int, str] = {}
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
        names.update(_OTHER_MODEL_NUMBERS)
        names.update({m.model_number: m.name for m in SERVO_MODELS.values()})
        _model_names = names
    return _model_names.get(number, f"model {number}")


class NamedModel:
    """Mixin of records that carry a ``model_number``: ``model`` is its name (:func:`model_name`)."""

    model_number: int

    @property
    def model(self) -> str:
        return model_name(self.model_number)
