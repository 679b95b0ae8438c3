"""The default bus (issue 16): ``--bus`` > ``$GIMBALCTL_BUS`` > the config's ``[bus] url``, in the CLI
and the API alike; ``scan`` takes ``--bus`` as every other command does (``--port`` stays an alias)."""
from __future__ import annotations

import pytest

import gimbalctl
from gimbalctl.bus import default_bus
from gimbalctl.cli import main
from gimbalctl.config import load_config, parse_config, resolve_config
from gimbalctl.errors import InputError
from gimbalctl_sim.emulator import Emulator

pytestmark = pytest.mark.usefixtures("fast_thread_switch")


def _cfg_with_url(url: str):
    import tomllib
    data = tomllib.loads(resolve_config(None).read_text())
    data["bus"]["url"] = url
    return parse_config(data, "cfg.toml")


def test_precedence_flag_then_environment_then_config(monkeypatch):
    cfg = _cfg_with_url("sim://?from=config")
    assert default_bus(None, cfg) == "sim://?from=config"
    monkeypatch.setenv("GIMBALCTL_BUS", "sim://?from=env")
    assert default_bus(None, cfg) == "sim://?from=env"
    assert default_bus("sim://?from=flag", cfg) == "sim://?from=flag"
    monkeypatch.setenv("GIMBALCTL_BUS", "  ")          # empty: as if unset
    assert default_bus(None, cfg) == "sim://?from=config"
    with pytest.raises(InputError, match="--bus: empty URL"):
        default_bus("", cfg)
    monkeypatch.setenv("GIMBALCTL_BUS", "/dev/ttyUSB0")
    with pytest.raises(InputError, match="GIMBALCTL_BUS='/dev/ttyUSB0' \\(environment\\)"):
        default_bus(None, cfg)


@pytest.fixture
def emu(config):
    with Emulator(config) as e:
        yield e


def test_status_and_api_use_the_environment_bus(emu, monkeypatch, capsys):
    url = f"dxl://{emu.port}?timeout_ms=100"
    monkeypatch.setenv("GIMBALCTL_BUS", url)
    assert main(["status"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"bus {url} ") and "yaw" in out
    with gimbalctl.connect() as g:                      # the API: the same precedence
        assert g.url == url
        assert len(g.read().joints) == 3
    with gimbalctl.connect(bus="sim://") as g:          # bus= beats the environment
        assert g.url == "sim://"


def test_bad_environment_bus_is_bad_input(monkeypatch, capsys):
    monkeypatch.setenv("GIMBALCTL_BUS", "ttyUSB0")
    assert main(["home"]) == 2
    assert "GIMBALCTL_BUS='ttyUSB0' (environment)" in capsys.readouterr().err
    assert main(["home", "--bus", "sim://"]) == 0       # --bus beats the environment


def test_scan_takes_bus_port_and_the_environment(emu, monkeypatch, capsys):
    for opt in ("--bus", "--port"):
        assert main(["scan", opt, f"dxl://{emu.port}?baud=4000000", "--ids", "1-3"]) == 0
        rows = [r.split() for r in capsys.readouterr().out.splitlines()[1:]]
        assert [r[1] for r in rows] == ["1", "2", "3"]
    monkeypatch.setenv("GIMBALCTL_BUS", f"dxl://{emu.port}?baud=4000000")
    assert main(["scan", "--ids", "1-3"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 4
    assert main(["scan", "--bus", "sim://"]) == 2
    assert "--bus 'sim://': scan needs a serial port or a dxl:// URL" in capsys.readouterr().err
