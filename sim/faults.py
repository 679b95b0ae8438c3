"""Faults injected into the Protocol 2.0 emulator (:mod:`gimbalctl_sim.emulator`).

Fault SPEC grammar (``--faults`` and the ``faults=`` argument)::

    SPEC   := FAULT ("," FAULT)*
    FAULT  := KIND (":" KEY "=" VALUE)*
    KIND   := drop | crc | delay | hwerror | disconnect
    KEY    := id     servo id it applies to (default: every servo)
            | p      probability per reply, 0..1 (default 1)
            | at     start, seconds after the emulator started (default 0)
            | until  end, seconds after start (default: never)   | for  duration (s), = until - at
            | count  at most this many times (default: unlimited)
            | ms     delay: extra milliseconds before the reply (required for delay)
            | bits   hwerror: Hardware Error Status bits to latch, e.g. 0x20 (default 0x20, overload)

* ``drop``       — the servo executes the instruction but its reply is lost.
* ``crc``        — the reply goes out with a corrupted CRC (in a fast-read reply: that servo's
                   segment CRC).
* ``delay``      — the reply goes out ``ms`` milliseconds late.
* ``hwerror``    — at time ``at`` the servo latches Hardware Error Status ``bits`` (once):
                   Alert bit on every reply, torque off for bits in Shutdown; only Reboot clears.
* ``disconnect`` — the servo (every servo without ``id``) neither hears nor answers while
                   active: instructions are not executed. The world keeps running, so an armed
                   bus watchdog fires.

Example: ``drop:id=2:p=0.5,hwerror:id=3:bits=0x20:at=2.0,disconnect:at=5``. A malformed SPEC
raises :class:`gimbalctl.errors.InputError` naming the bad part. Randomness (``p``) uses a
``random.Random(seed)``.
"""
from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from gimbalctl.errors import InputError

__all__ = ["Fault", "FaultSet", "parse_faults", "FAULT_KINDS"]

FAULT_KINDS = ("drop", "crc", "delay", "hwerror", "disconnect")

@dataclass(frozen=True)
class Fault:
    """One injected fault; see the module docstring for what each kind does."""

    kind: str
    id: int | None = None
    p: float = 1.0
    at: float = 0.0
    until: float | None = None
    count: int | None = None
    ms: float = 0.0
    bits: int = 0x20

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise InputError(f"fault kind {self.kind!r}: expected one of {', '.join(FAULT_KINDS)}")
        if self.id is not None and not 0 <= self.id <= 252:
            raise InputError(f"fault {self.kind}: id={self.id} outside 0..252")
        if not 0.0 <= self.p <= 1.0:
            raise InputError(f"fault {self.kind}: p={self.p} outside 0..1")
        if self.at < 0:
            raise InputError(f"fault {self.kind}: at={self.at} is negative")
        if self.until is not None and self.until < self.at:
            raise InputError(f"fault {self.kind}: until={self.until} is before at={self.at}")
        if self.count is not None and self.count < 1:
            raise InputError(f"fault {self.kind}: count={self.count}: expected at least 1")
        if self.kind == "delay" and not self.ms > 0:
            raise InputError("fault delay: needs ms=MILLISECONDS > 0")
        if self.kind == "hwerror" and not 0 < self.bits <= 0xFF:
            raise InputError(f"fault hwerror: bits=0x{self.bits:X}: expected 0x01..0xFF")

    @classmethod
    def parse(cls, text: str) -> "Fault":
        """One FAULT of the SPEC grammar, e.g. ``"drop:id=2:p=0.5"``."""
        return _parse_fault(text, text)

    def active(self, t: float) -> bool:
        """Whether the fault's time window contains ``t`` (seconds after start)."""
        return t >= self.at and (self.until is None or t < self.until)

    def applies(self, servo_id: int) -> bool:
        return self.id is None or self.id == servo_id


_FAULT_KEYS = {"id": int, "p": float, "at": float, "until": float, "for": float, "count": int,
               "ms": float, "bits": int}
_KEYS_FOR = {"drop": {"id", "p", "at", "until", "for", "count"},
             "crc": {"id", "p", "at", "until", "for", "count"},
             "delay": {"id", "p", "at", "until", "for", "count", "ms"},
             "hwerror": {"id", "at", "bits"},
             "disconnect": {"id", "at", "until", "for"}}


def _parse_fault(part: str, where: str) -> Fault:
    fields = part.strip().split(":")
    kind = fields[0].strip().lower()
    if kind not in FAULT_KINDS:
        raise InputError(f"fault {where!r}: unknown kind {kind!r}; expected one of {', '.join(FAULT_KINDS)}")
    kw: dict[str, Any] = {}
    for f in fields[1:]:
        key, eq, value = f.partition("=")
        key, value = key.strip().lower(), value.strip()
        if not eq or not key or not value:
            raise InputError(f"fault {where!r}: {f!r} is not KEY=VALUE")
        if key not in _FAULT_KEYS:
            raise InputError(f"fault {where!r}: unknown key {key!r}; "
                             f"{kind} takes {', '.join(sorted(_KEYS_FOR[kind]))}")
        if key not in _KEYS_FOR[kind]:
            raise InputError(f"fault {where!r}: {kind} does not take {key!r}; "
                             f"it takes {', '.join(sorted(_KEYS_FOR[kind]))}")
        if key in kw or (key in ("until", "for") and ("until" in kw or "for" in kw)):
            raise InputError(f"fault {where!r}: {key!r} given twice (or both until and for)")
        try:
            kw[key] = int(value, 0) if _FAULT_KEYS[key] is int else float(value)
        except ValueError:
            what = "an integer" if _FAULT_KEYS[key] is int else "a number"
            raise InputError(f"fault {where!r}: {key}={value!r} is not {what}") from None
        if _FAULT_KEYS[key] is float and kw[key] != kw[key]:
            raise InputError(f"fault {where!r}: {key}={value!r} is not a number")
    if "for" in kw:
        kw["until"] = kw.get("at", 0.0) + kw.pop("for")
    try:
        return Fault(kind, **kw)
    except InputError as e:
        raise InputError(f"fault {where!r}: {e}") from None


def parse_faults(spec: str | Fault | Sequence[Fault | str] | None) -> list[Fault]:
    """The SPEC grammar (module docstring) → faults. Also takes Fault objects or a list."""
    if spec is None:
        return []
    if isinstance(spec, Fault):
        return [spec]
    if isinstance(spec, str):
        parts = [p for p in spec.split(",")]
        if not spec.strip():
            return []
        out = []
        for i, p in enumerate(parts, 1):
            if not p.strip():
                raise InputError(f"fault SPEC {spec!r}: part {i} is empty")
            out.append(_parse_fault(p, p.strip()))
        return out
    out = []
    for f in spec:
        out.extend(parse_faults(f))
    return out


@dataclass
class _FaultState:
    fault: Fault
    used: int = 0
    fired: bool = False


class FaultSet:
    """The faults of one emulator, with their counters and one ``random.Random(seed)``.

    Times are seconds after the emulator started; ``ids`` are the servo ids that exist
    (a fault for any other id is refused: a typo would silently do nothing).
    """

    def __init__(self, ids: Iterable[int], seed: int | None = 0):
        self.ids = frozenset(ids)
        self._states: list[_FaultState] = []
        self._rng = random.Random(seed)

    def add(self, spec: str | Fault | Sequence[Fault | str] | None) -> None:
        """Add the faults of ``spec`` (SPEC text, Fault objects or a list)."""
        faults = parse_faults(spec)
        for f in faults:
            if f.id is not None and f.id not in self.ids:
                raise InputError(f"fault {f.kind}:id={f.id}: no servo with id {f.id}; the config's ids are "
                                 f"{', '.join(str(i) for i in sorted(self.ids))}")
        self._states.extend(_FaultState(f) for f in faults)

    def clear(self) -> None:
        """Remove every fault."""
        self._states.clear()

    def fire_timed(self, t: float, servos: Iterable[Any]) -> None:
        """Latch each ``hwerror`` whose time has come (once) in the firmware models it applies to."""
        for st in self._states:
            f = st.fault
            if f.kind == "hwerror" and not st.fired and t >= f.at:
                st.fired = True
                for fw in servos:
                    if f.applies(fw.id):
                        fw.latch_error(f.bits)

    def hit(self, kind: str, servo_id: int, t: float) -> Fault | None:
        """The first active fault of ``kind`` for ``servo_id`` that fires at ``t`` (it is counted)."""
        for st in self._states:
            f = st.fault
            if f.kind != kind or not f.applies(servo_id) or not f.active(t):
                continue
            if f.count is not None and st.used >= f.count:
                continue
            if f.p < 1.0 and self._rng.random() >= f.p:
                continue
            st.used += 1
            return f
        return None

    def disconnected(self, servo_id: int, t: float) -> bool:
        """True while a ``disconnect`` fault applies to ``servo_id``."""
        return any(st.fault.kind == "disconnect" and st.fault.applies(servo_id) and st.fault.active(t)
                   for st in self._states)
