"""Sub-commands of ``gimbalctl``: one module per area.

Each module that defines commands exposes ``register(sub)`` (``sub``: the sub-parsers of the
top-level parser) and one handler per command, ``cmd_<name>(args) -> int`` (the exit code).
The options several commands share are declared and read in :mod:`.options`; what is not
CLI-specific (playback sources, sampling and solving a trajectory) lives outside this package,
in :mod:`gimbalctl.sources`.
"""
