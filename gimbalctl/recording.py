"""A recording read back (CSV or MCAP): its columns, metadata and faults — the type both readers return."""
from __future__ import annotations

import numpy as np

__all__ = ["Recording"]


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
