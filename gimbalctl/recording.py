"""A recording read back (CSV or MCAP): its columns, metadata and faults — the type both readers return —
and the one rule telling a gimbalctl MCAP recording from a ROS 2 bag (:func:`mcap_is_recording`)."""
from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["Recording", "mcap_is_recording"]


def mcap_is_recording(summary: Any) -> bool:
    """Whether an MCAP file's summary (``mcap`` reader's ``get_summary()``) is a gimbalctl recording: it has
    gimbalctl's state channel (:data:`gimbalctl.channels.STATE`); a ROS 2 bag has only other topics."""
    from .channels import STATE

    return any(c.topic == STATE for c in summary.channels.values())


class Recording:
    """A recording read back: ``columns`` (name → float array), ``meta`` (comment key: value)."""

    def __init__(self, columns: dict[str, np.ndarray], meta: dict[str, str], faults: list[str],
                 fault_times: list[float] | None = None):
        self.columns = columns
        self.meta = meta
        self.faults = faults
        self.fault_times = fault_times if fault_times is not None else []   # t_s of each entry of faults

    @property
    def joint_names(self) -> list[str]:
        return [c[4:-4] for c in self.columns if c.startswith("cmd_") and c.endswith("_deg")]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.columns.get("t_s", ()))
