"""Hardware-facing behaviour of ``dxl://`` against the emulator (issue 16): servos answer only at
their own baud, so ``scan`` lists each once; a port is opened exclusively, and a second open is
refused naming the process that holds it."""
from __future__ import annotations

import os

import pytest

from gimbalctl import control_table as ct
from gimbalctl.bus import open_bus
from gimbalctl.cli import main
from gimbalctl.dxl import usb
from gimbalctl.dxl.port import DynamixelPort
from gimbalctl.dxl.scan import scan
from gimbalctl.errors import BusError, PortInUseError
from gimbalctl_sim.emulator import Emulator, line_baud

pytestmark = pytest.mark.usefixtures("fast_thread_switch")

TIMEOUT_MS = 100


@pytest.fixture
def emu(config):
    with Emulator(config) as e:
        yield e


def _set_baud(emu: Emulator, k: int, baud: int) -> None:
    with emu.lock:
        assert emu.servos[k].write(ct.BAUD_RATE.address, bytes((ct.BAUD_CODES[baud],))) in (0, None)


# --------------------------------------------------------------------------- baud

def test_emulator_reads_the_baud_the_client_set_on_the_pty(emu):
    for baud in (57_600, 1_000_000, 4_000_000):
        dp = DynamixelPort(emu.port, baud)
        dp.open()
        try:
            assert line_baud(emu._slave) == baud
        finally:
            dp.close()


def test_scan_lists_each_servo_once_at_its_own_baud(emu, capsys):
    """Three servos at the config's 4 Mbps: the default scan (4M, 1M, 57600) finds three, not nine."""
    assert main(["scan", "--port", emu.port, "--ids", "0-12"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    assert [(r[0], r[1]) for r in rows] == [("4000000", "1"), ("4000000", "2"), ("4000000", "3")]
    assert emu.stats["baud_mismatch"] > 0     # the 1M and 57600 pings were garbage to them


def test_scan_reports_the_baud_each_servo_answered_at(emu):
    _set_baud(emu, 2, 57_600)                 # servo 3 left at the factory rate
    found = scan(emu.port, [4_000_000, 1_000_000, 57_600], range(0, 13), timeout_ms=TIMEOUT_MS)
    assert [(f.baud, f.id) for f in found] == [(4_000_000, 1), (4_000_000, 2), (57_600, 3)]
    found = scan(emu.port, [1_000_000], range(0, 13), method="broadcast")
    assert found == []                        # nobody at 1M, broadcast ping included


def test_a_bus_at_another_baud_finds_no_servo(emu, config):
    with pytest.raises(BusError):
        open_bus(f"dxl://{emu.port}?baud=1000000&timeout_ms={TIMEOUT_MS}&retries=0", config)
    with open_bus(f"dxl://{emu.port}?baud=4000000&timeout_ms={TIMEOUT_MS}", config) as bus:
        assert len(bus.read_state().positions) == 3


# --------------------------------------------------------------------------- exclusive

def test_second_open_is_refused_naming_the_holder_and_the_first_goes_on(emu, config):
    url = f"dxl://{emu.port}?timeout_ms={TIMEOUT_MS}"
    with open_bus(url, config) as first:
        before = emu.stats["packets"]
        with pytest.raises(PortInUseError) as ei:
            open_bus(url, config)
        assert f"port in use by PID {os.getpid()}" in str(ei.value)
        assert ei.value.pid == os.getpid()
        assert emu.stats["packets"] == before  # the refused open sent nothing on the line
        st = first.read_state()                # the first still works
        assert len(st.positions) == 3
        first.write_goals(st.positions)
        assert len(first.read_state().positions) == 3
    with open_bus(url, config) as again:      # released on close
        again.read_state()


def test_cli_status_on_a_port_in_use_exits_1(emu, config, capsys):
    with open_bus(f"dxl://{emu.port}?timeout_ms={TIMEOUT_MS}", config) as first:
        assert main(["status", "--bus", f"dxl://{emu.port}"]) == 1
        err = capsys.readouterr().err
        assert "port in use by PID" in err and "error" in err
        assert main(["scan", "--port", emu.port, "--ids", "1-3"]) == 1
        assert "port in use by PID" in capsys.readouterr().err
        first.read_state()


def test_holder_lookup_falls_back_to_another_process(tmp_path):
    proc = tmp_path / "proc"
    proc.mkdir()
    (proc / "locks").write_text("")
    assert usb.port_holder("/nonexistent/port", proc=str(proc)) is None
    assert usb.describe_holder(None) == "another process"
    port = tmp_path / "ttyFAKE"
    port.write_text("")
    (proc / "4242" / "fd").mkdir(parents=True)
    os.symlink(str(port), proc / "4242" / "fd" / "3")
    (proc / "4242" / "cmdline").write_bytes(b"/usr/bin/python3\0/x/bin/gimbalctl\0play\0a.csv\0")
    assert usb.port_holder(str(port), proc=str(proc)) == 4242
    assert usb.describe_holder(4242, proc=str(proc)) == "PID 4242 (gimbalctl play a.csv)"
    st = os.stat(port)
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    (proc / "locks").write_text(f"1: FLOCK  ADVISORY  WRITE 777 {dev} 0 EOF\n")
    assert usb.port_holder(str(port), proc=str(proc)) == 777
