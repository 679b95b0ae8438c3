"""What installed distributions plug into gimbalctl, through entry points (python-can's way).

Two groups, declared in a distribution's ``pyproject.toml``:

* ``[project.entry-points."gimbalctl.buses"]`` — ``scheme = "module:Class"``: a
  :class:`~gimbalctl.bus.ServoBus` backend for URLs ``scheme://…``, imported when a bus of that
  scheme is opened (:func:`gimbalctl.bus.open_bus`);
* ``[project.entry-points."gimbalctl.commands"]`` — ``name = "module"``: a module with
  ``register(sub)`` that adds sub-commands to ``gimbalctl`` (:mod:`gimbalctl.cli`).

gimbalctl declares its own ``dxl`` backend this way, and the simulated hardware its ``sim``
backend and the ``emulate`` command, so gimbalctl never names the simulator. The installed
entry points are read once per process.
"""
from __future__ import annotations

import functools
from importlib.metadata import EntryPoint
from importlib.metadata import entry_points as _installed_entry_points
from types import MappingProxyType
from typing import Mapping

__all__ = ["BUSES", "COMMANDS", "entry_points"]

#: entry-point group of bus backends: name = URL scheme, value = "module:Class"
BUSES = "gimbalctl.buses"
#: entry-point group of command modules: name = the module's name in ``--help`` order, value = "module"
COMMANDS = "gimbalctl.commands"


@functools.cache
def entry_points(group: str) -> Mapping[str, EntryPoint]:
    """The entry points of ``group`` that installed distributions declare, by name (read once)."""
    return MappingProxyType({ep.name: ep for ep in _installed_entry_points(group=group)})
