"""gimbalctl: SO(3) trajectories, singularity-robust decomposition and streaming for three-axis Dynamixel gimbals.

``gimbalctl.connect(bus=..., config=...)`` opens a gimbal session (see :mod:`gimbalctl.api`).
"""
from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["connect", "Session", "LiveHandle", "State", "Move", "Interrupted", "__version__"]


def __getattr__(name: str) -> Any:
    # the API is imported on first use, so `import gimbalctl` stays light (no numpy/MuJoCo until needed)
    if name in ("connect", "Session", "LiveHandle", "State", "Move", "Interrupted", "Cycle", "Plan", "plan_play",
                "check"):
        from . import api
        return getattr(api, name)
    if name == "live":         # the live target inputs (stdin/UDP readers)
        import importlib
        return importlib.import_module(f"{__name__}.live")
    raise AttributeError(f"module 'gimbalctl' has no attribute {name!r}")
