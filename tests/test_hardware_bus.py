"""The ServoBus contract on real servos: ``GIMBALCTL_TEST_BUS=dxl:///dev/ttyUSB0?baud=4000000``.

Skipped unless GIMBALCTL_TEST_BUS is set (see conftest.py). ``GIMBALCTL_TEST_CONFIG`` picks
the gimbal config (default: the shipped default, yaw-pitch-roll). The gimbal moves by a few
degrees around where it stands; keep it clear. Torque goes off after every test.
"""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import pytest

from gimbalctl import control_table as ct
from gimbalctl.bus import open_bus, parse_bus_url
from gimbalctl.config import load_config, resolve_config

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bus_contract import BusContract  # noqa: E402

pytestmark = pytest.mark.hardware


def _url() -> str:
    return os.environ.get("GIMBALCTL_TEST_BUS", "")


@pytest.fixture(scope="module")
def hw_config():
    return load_config(resolve_config(os.environ.get("GIMBALCTL_TEST_CONFIG")))


class TestHardwareContract(BusContract):
    """The same suite as on ``sim://`` and on the emulator, on the servos behind GIMBALCTL_TEST_BUS."""

    STEP = math.radians(10.0)   # as on the emulator: 8° leaves test_velocity_reported_while_moving no margin

    @pytest.fixture
    def bus(self, hw_config):
        b = open_bus(_url(), hw_config)
        yield b
        b.close()

    def latch_fault(self, bus, joint, bits):
        pytest.skip("a hardware error cannot be latched on demand on real servos")


def test_startup_found_the_configured_servos(hw_config):
    scheme, _path, _q = parse_bus_url(_url())
    with open_bus(_url(), hw_config) as bus:
        if scheme == "dxl":
            assert [s.id for s in bus.servos] == list(hw_config.ids)
            assert [s.model_number for s in bus.servos] == [j.model.model_number for j in hw_config.joints]
            assert bus.initial_positions is not None
        for k, j in enumerate(hw_config.joints):
            assert bus.read_register(k, ct.OPERATING_MODE) == j.mode
            assert bus.read_register(k, ct.RETURN_DELAY_TIME) == 0


def test_stuffed_value_written_and_read_back(hw_config):
    """−131073 (bytes FF FF FD FF) into Homing Offset with torque off, read back, restored."""
    with open_bus(_url(), hw_config) as bus:
        old = bus.read_register(0, ct.HOMING_OFFSET)
        try:
            bus.write_register(0, ct.HOMING_OFFSET, -131073)
            assert bus.read_register(0, ct.HOMING_OFFSET) == -131073
        finally:
            bus.write_register(0, ct.HOMING_OFFSET, old)
        assert bus.read_register(0, ct.HOMING_OFFSET) == old
