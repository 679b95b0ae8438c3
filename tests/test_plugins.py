"""Bus backends and extra commands plug in through entry points; gimbalctl never names the simulator."""
from __future__ import annotations

import ast
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from gimbalctl import bus, cli, plugins
from gimbalctl.config import load_config
from gimbalctl.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
SIM = "gimbalctl_sim"


def _names_sim(name: str | None) -> bool:
    return name is not None and (name == SIM or name.startswith(SIM + "."))


def test_no_module_of_gimbalctl_imports_or_names_the_simulator():
    """By the AST of every module file under gimbalctl/ (imports inside functions, docstrings and
    every other string literal included): the simulator plugs into gimbalctl, never the reverse."""
    files = sorted((ROOT / "gimbalctl").rglob("*.py"))
    assert len(files) > 30
    found = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            where = f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', '?')}"
            if isinstance(node, ast.Import):
                found += [f"{where}: import {a.name}" for a in node.names if _names_sim(a.name)]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and _names_sim(node.module):
                found.append(f"{where}: from {node.module} import …")
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and SIM in node.value:
                found.append(f"{where}: string {node.value[:60]!r}")
    assert not found, "\n".join(found)


def test_backends_are_the_installed_entry_points():
    eps = plugins.entry_points(plugins.BUSES)
    assert eps["dxl"].value == "gimbalctl.dxl.bus:DynamixelBus"
    assert eps["sim"].value == "gimbalctl_sim.simbus:SimBus"
    assert {"dxl", "sim"} <= set(bus.backends())
    assert plugins.entry_points(plugins.BUSES) is eps          # read once


def test_sim_backend_opens_through_its_entry_point():
    cfg = load_config(ROOT / "configs" / "yaw-pitch-roll.toml")
    with bus.open_bus("sim://", cfg) as b:
        assert type(b).__module__ == "gimbalctl_sim.simbus" and b.is_open


def test_unknown_scheme_names_the_known_ones():
    cfg = load_config(ROOT / "configs" / "yaw-pitch-roll.toml")
    known = ", ".join(bus.backends())
    assert "dxl" in known and "sim" in known
    with pytest.raises(InputError, match=f"bus URL 'can://x': unknown scheme 'can'; known: {known}$"):
        bus.open_bus("can://x", cfg)
    with pytest.raises(InputError, match=f"expected SCHEME://.*known schemes: {known}$"):
        bus.parse_bus_url("/dev/ttyUSB0")


def test_register_backend_adds_a_scheme_at_run_time(monkeypatch):
    monkeypatch.setattr(bus, "_REGISTERED", {})
    opened = []

    class Fake:
        def __init__(self, config, **options):
            self.options = options

        def open(self):
            opened.append(self.options)
            return self

    bus.register_backend("fake", Fake)
    assert "fake" in bus.backends()
    cfg = load_config(ROOT / "configs" / "yaw-pitch-roll.toml")
    assert isinstance(bus.open_bus("fake://here?x=1", cfg), Fake)
    assert opened == [{"path": "here", "x": "1"}]


def test_emulate_is_the_simulators_command():
    eps = plugins.entry_points(plugins.COMMANDS)
    assert eps["emulate"].value == "gimbalctl_sim.cli"
    names = [name for name, _ in cli._command_modules()]
    assert names == sorted(names) and "emulate" in names and "control" in names
    parser = cli.build_parser()
    sub = parser._defaults["_commands"]
    assert sub["emulate"].get_default("func").__module__ == "gimbalctl_sim.cli"
    assert importlib.util.find_spec("gimbalctl.commands.emulate") is None


def test_a_broken_command_plugin_is_left_out_with_a_warning(monkeypatch, capsys):
    from importlib.metadata import EntryPoint
    broken = EntryPoint(name="zzz", value="no_such_module_for_gimbalctl", group=plugins.COMMANDS)
    real = dict(plugins.entry_points(plugins.COMMANDS))
    monkeypatch.setattr(cli, "entry_points", lambda group: {**real, "zzz": broken})
    parser = cli.build_parser()
    assert "zzz" not in parser._defaults["_commands"] and "emulate" in parser._defaults["_commands"]
    err = capsys.readouterr().err
    assert "gimbalctl: warning: commands zzz = 'no_such_module_for_gimbalctl' cannot be loaded" in err


def test_help_lists_emulate():
    out = subprocess.run([sys.executable, "-m", "gimbalctl.cli", "--help"], capture_output=True, text=True,
                         check=True).stdout
    assert "    emulate   serve emulated Dynamixel servos on a pseudo-terminal\n" in out
