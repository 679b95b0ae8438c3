"""Shared test set-up.

* MuJoCo appends fatal errors to MUJOCO_LOG.TXT in the working directory: every
  test runs with a temporary working directory so nothing lands in the repo.
* MUJOCO_GL defaults to egl (headless rendering).
* GIMBALCTL_BUS (a user's default bus) is removed for every test.
* SIGINT is made deliverable even when the suite was started with it ignored.
* Hardware tests are marked ``hardware`` and skipped unless GIMBALCTL_TEST_BUS
  names a port (e.g. ``dxl:///dev/ttyUSB0?baud=4000000``).
"""
from __future__ import annotations

import math
import os
import signal
import sys
from pathlib import Path

import pytest

from gimbalctl.config import GimbalConfig, load_config

os.environ.setdefault("MUJOCO_GL", "egl")

# A suite started in the background of a non-interactive shell (`make test &`, some CI runners)
# inherits SIGINT ignored, and so would every child it starts: the Ctrl-C tests would then wait for
# an interrupt that can never arrive. A Python handler here is reset to the default on exec, so
# children get a deliverable SIGINT too.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

REPO = Path(__file__).resolve().parent.parent
CONFIGS = REPO / "configs"
TRAJECTORIES = REPO / "trajectories"
#: the installed command line of this environment
GIMBALCTL = str(Path(sys.executable).parent / "gimbalctl")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "hardware: needs real servos (GIMBALCTL_TEST_BUS=dxl://...)")
    config.addinivalue_line("markers", "slow: takes more than a few seconds")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("GIMBALCTL_TEST_BUS"):
        return
    skip = pytest.mark.skip(reason="hardware test: set GIMBALCTL_TEST_BUS=dxl:///dev/ttyUSB0?baud=...")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _tmp_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    # a developer's default bus (real servos) must never be what a test drives
    monkeypatch.delenv("GIMBALCTL_BUS", raising=False)


@pytest.fixture
def repo() -> Path:
    return REPO


@pytest.fixture
def default_config_path() -> Path:
    return CONFIGS / "yaw-pitch-roll.toml"


@pytest.fixture
def config() -> GimbalConfig:
    """The default config, loaded."""
    return load_config(CONFIGS / "yaw-pitch-roll.toml")


@pytest.fixture
def fast_thread_switch():
    """An emulator serving from a thread of the test process (beside a busy-polling client) gets the
    GIL promptly: switch threads every 0.2 ms instead of 5 ms."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0002)
    yield
    sys.setswitchinterval(old)


def write_swing(path: Path, t0: float = 0.0) -> Path:
    """A 2 s, 100 Hz trajectory file from ``t0`` s: yaw 60·(1 − cos 3.5t)° (too fast near its end for
    the limits: --retime slows it), pitch 10·t²°; starts at rest, ends moving (--smooth eases its clock)."""
    rows = ["t,qw,qx,qy,qz"]
    for i in range(201):
        t = i * 0.01
        yaw, pit = math.radians(60 * (1 - math.cos(3.5 * t))), math.radians(10 * t * t)
        cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pit / 2), math.sin(pit / 2)
        rows.append(f"{t0 + t:.3f},{cy * cp:.9f},{-sy * sp:.9f},{cy * sp:.9f},{sy * cp:.9f}")   # Rz(yaw)·Ry(pit)
    path.write_text("\n".join(rows) + "\n")
    return path
