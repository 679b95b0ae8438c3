"""Dynamixel X-series control tables (Protocol 2.0), one :class:`ModelTable` per model.

Source: the ROBOTIS e-Manual pages of XM430-W350, XL430-W250 and XM540-W270
(summarised in ``shared/reference/x-series-control-table.md``). Addresses are
bytes, multi-byte items little-endian; EEPROM is addresses 0–63 (writable only
while Torque Enable is 0), RAM is 64 and up.

``lo``/``hi`` are the static inclusive write range (``None`` = not checked
here). Ranges that depend on other registers (Goal Position against the
position limits, Goal PWM against PWM Limit, ...) are checked by the firmware
(:mod:`gimbalctl_sim.firmware`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Item", "ModelTable", "MODELS", "BY_NUMBER", "EEPROM_END", "TABLE_SIZE",
           "INDIRECT_ADDRESS_BASE", "INDIRECT_DATA_BASE", "INDIRECT_COUNT"]

EEPROM_END = 64                 # addresses below this are EEPROM
TABLE_SIZE = 252                # bytes of control table modelled (0..251)
INDIRECT_ADDRESS_BASE = 168     # Indirect Address 1..28, 2 bytes each
INDIRECT_DATA_BASE = 224        # Indirect Data 1..28, 1 byte each
INDIRECT_COUNT = 28


@dataclass(frozen=True)
class Item:
    """One control-table item. ``lo``/``hi``: inclusive static write range (None = any)."""

    address: int
    size: int
    name: str
    access: str                 # "R" or "RW"
    default: int | None
    lo: int | None
    hi: int | None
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


@dataclass(frozen=True)
class ModelTable:
    """The control table of one servo model."""

    name: str
    model_number: int
    items: dict[int, Item]                 # by address
    modes: tuple[int, ...] = ()            # operating modes the real model supports
    by_name: dict[str, Item] = field(default_factory=dict, repr=False, compare=False)
    owner: tuple[int, ...] = field(default=(), repr=False, compare=False)  # address → item address, -1 none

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


def _table(name: str, number: int, modes: tuple[int, ...], items: list[Item]) -> ModelTable:
    by_addr = {it.address: it for it in items}
    owner = [-1] * TABLE_SIZE
    for it in items:
        for a in range(it.address, it.address + it.size):
            if owner[a] != -1:
                raise RuntimeError(f"{name}: items overlap at address {a}")  # pragma: no cover
            owner[a] = it.address
    return ModelTable(name, number, dict(sorted(by_addr.items())), modes,
                      {it.name: it for it in items}, tuple(owner))


def _x_series(*, number: int, current: bool, current_limit: int, velocity_limit: int,
              temp_limit: int, v_max: int, v_min: int, v_lo: int, v_hi: int,
              gains: tuple[int, int, int, int, int], drive_mode_hi: int) -> list[Item]:
    vi, vp, pd, pi, pp = gains
    I = Item
    items = [
        # ---------------------------------------------------------------- EEPROM
        I(0, 2, "Model Number", "R", number, None, None),
        I(2, 4, "Model Information", "R", 0, None, None),
        I(6, 1, "Firmware Version", "R", 52, None, None),
        I(7, 1, "ID", "RW", 1, 0, 252),
        I(8, 1, "Baud Rate", "RW", 1, 0, 7),
        I(9, 1, "Return Delay Time", "RW", 250, 0, 254),
        I(10, 1, "Drive Mode", "RW", 0, 0, drive_mode_hi),
        I(11, 1, "Operating Mode", "RW", 3, 0, 16),
        I(12, 1, "Secondary ID", "RW", 255, 0, 255),
        I(13, 1, "Protocol Type", "RW", 2, 1, 2),
        I(20, 4, "Homing Offset", "RW", 0, -1_044_479, 1_044_479, True),
        I(24, 4, "Moving Threshold", "RW", 10, 0, 1023),
        I(31, 1, "Temperature Limit", "RW", temp_limit, 0, 100),
        I(32, 2, "Max Voltage Limit", "RW", v_max, v_lo, v_hi),
        I(34, 2, "Min Voltage Limit", "RW", v_min, v_lo, v_hi),
        I(36, 2, "PWM Limit", "RW", 885, 0, 885),
    ]
    if current:
        items.append(I(38, 2, "Current Limit", "RW", current_limit, 0, current_limit))
    items += [
        I(44, 4, "Velocity Limit", "RW", velocity_limit, 0, 1023),
        I(48, 4, "Max Position Limit", "RW", 4095, 0, 4095),
        I(52, 4, "Min Position Limit", "RW", 0, 0, 4095),
        I(60, 1, "Startup Configuration", "RW", 0, 0, 3),
        I(63, 1, "Shutdown", "RW", 52, 0, 255),
        # ---------------------------------------------------------------- RAM
        I(64, 1, "Torque Enable", "RW", 0, 0, 1),
        I(65, 1, "LED", "RW", 0, 0, 1),
        I(68, 1, "Status Return Level", "RW", 2, 0, 2),
        I(69, 1, "Registered Instruction", "R", 0, None, None),
        I(70, 1, "Hardware Error Status", "R", 0, None, None),
        I(76, 2, "Velocity I Gain", "RW", vi, 0, 16383),
        I(78, 2, "Velocity P Gain", "RW", vp, 0, 16383),
        I(80, 2, "Position D Gain", "RW", pd, 0, 16383),
        I(82, 2, "Position I Gain", "RW", pi, 0, 16383),
        I(84, 2, "Position P Gain", "RW", pp, 0, 16383),
        I(88, 2, "Feedforward 2nd Gain", "RW", 0, 0, 16383),
        I(90, 2, "Feedforward 1st Gain", "RW", 0, 0, 16383),
        I(98, 1, "Bus Watchdog", "RW", 0, 0, 127, True),
        I(100, 2, "Goal PWM", "RW", 885, -885, 885, True),
    ]
    if current:
        items.append(I(102, 2, "Goal Current", "RW", current_limit, -current_limit, current_limit, True))
    items += [
        I(104, 4, "Goal Velocity", "RW", 0, -1023, 1023, True),
        I(108, 4, "Profile Acceleration", "RW", 0, 0, 32767),
        I(112, 4, "Profile Velocity", "RW", 0, 0, 32767),
        I(116, 4, "Goal Position", "RW", 2048, -1_048_575, 1_048_575, True),
        I(120, 2, "Realtime Tick", "R", 0, None, None),
        I(122, 1, "Moving", "R", 0, None, None),
        I(123, 1, "Moving Status", "R", 0, None, None),
        I(124, 2, "Present PWM", "R", 0, None, None, True),
        I(126, 2, "Present Current" if current else "Present Load", "R", 0, None, None, True),
        I(128, 4, "Present Velocity", "R", 0, None, None, True),
        I(132, 4, "Present Position", "R", 2048, None, None, True),
        I(136, 4, "Velocity Trajectory", "R", 0, None, None, True),
        I(140, 4, "Position Trajectory", "R", 2048, None, None, True),
        I(144, 2, "Present Input Voltage", "R", v_max - 40 if current else 111, None, None),
        I(146, 1, "Present Temperature", "R", 30, None, None),
    ]
    for n in range(INDIRECT_COUNT):
        items.append(I(INDIRECT_ADDRESS_BASE + 2 * n, 2, f"Indirect Address {n + 1}", "RW",
                       INDIRECT_DATA_BASE + n, 64, TABLE_SIZE - 1))
    for n in range(INDIRECT_COUNT):
        items.append(I(INDIRECT_DATA_BASE + n, 1, f"Indirect Data {n + 1}", "RW", 0, None, None))
    return items


MODELS: dict[str, ModelTable] = {
    "XM430-W350": _table("XM430-W350", 1020, (0, 1, 3, 4, 5, 16), _x_series(
        number=1020, current=True, current_limit=1193, velocity_limit=200, temp_limit=80,
        v_max=160, v_min=95, v_lo=95, v_hi=160, gains=(1920, 100, 0, 0, 800), drive_mode_hi=13)),
    "XL430-W250": _table("XL430-W250", 1060, (1, 3, 4, 16), _x_series(
        number=1060, current=False, current_limit=0, velocity_limit=265, temp_limit=72,
        v_max=140, v_min=60, v_lo=60, v_hi=140, gains=(1000, 100, 4000, 0, 640), drive_mode_hi=13)),
    "XM540-W270": _table("XM540-W270", 1120, (0, 1, 3, 4, 5, 16), _x_series(
        number=1120, current=True, current_limit=2047, velocity_limit=128, temp_limit=80,
        v_max=160, v_min=95, v_lo=95, v_hi=160, gains=(1920, 100, 0, 0, 800), drive_mode_hi=15)),
}

BY_NUMBER: dict[int, ModelTable] = {t.model_number: t for t in MODELS.values()}
