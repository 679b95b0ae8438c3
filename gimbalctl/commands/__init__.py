"""Sub-commands of ``gimbalctl``: one module per area, each with ``register(subparsers)``."""
from __future__ import annotations

import argparse


def add_config_option(p: argparse.ArgumentParser, help: str | None = None) -> None:
    """``--config/-c C``: a TOML path or the name of a shipped config."""
    p.add_argument("--config", "-c", metavar="C", default=None,
                   help=help or "gimbal config: a TOML path or a shipped config name (default: yaw-pitch-roll)")
