"""The frames of DESIGN.md against hand-derived cases (gimbalctl/frames.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gimbalctl import frames, so3
from gimbalctl.errors import InputError


def _R(q):
    return np.asarray(so3.quat_to_matrix(np.asarray(q, dtype=float)))


def test_optical_mount_matches_design():
    # columns: the camera's axes in the payload frame (z forward, x right, y down)
    assert np.allclose(_R(frames.BODIES["optical"]), [[0, 0, 1], [-1, 0, 0], [0, -1, 0]])


def test_ned_and_enu_worlds():
    assert np.allclose(_R(frames.WORLDS["ned"]), np.diag([1, -1, -1]))
    # ENU's east axis is NWU's -y, north is +x
    assert np.allclose(_R(frames.WORLDS["enu"]) @ [1, 0, 0], [0, -1, 0])
    assert np.allclose(_R(frames.WORLDS["enu"]) @ [0, 1, 0], [1, 0, 0])
    for name in ("ned", "enu", "nwu"):
        v = (0.3, -0.2, 0.9)
        assert np.allclose(frames.vector_from(name, v), _R(frames.WORLDS[name]) @ v)
    assert np.allclose(frames.vector_from("frd", (1, 2, 3)), _R(frames.BODIES["frd"]) @ (1, 2, 3))


def test_ned_attitude_round_trip_and_meaning():
    # a vehicle yawed 90° to the east (NED yaw +90°): its nose points east = NWU -y
    q_ned = so3.euler_to_quat(np.array([math.pi / 2, 0.0, 0.0]), "ZYX")
    q_EB = frames.from_ned(tuple(q_ned))
    assert np.allclose(_R(q_EB) @ [1, 0, 0], [0, -1, 0])
    # pitched nose-up 10° in NED (positive pitch): the nose rises, +z in NWU
    q_up = frames.from_ned(tuple(so3.euler_to_quat(np.array([0.0, math.radians(10), 0.0]), "ZYX")))
    assert (_R(q_up) @ [1, 0, 0])[2] == pytest.approx(math.sin(math.radians(10)))
    back = frames.to_ned(q_EB)
    assert so3.quat_distance(np.array(back), q_ned) < 1e-12


def test_earth_target_seen_from_base():
    q_EB = tuple(so3.euler_to_quat(np.array([0.4, -0.2, 0.1]), "ZYX"))
    q_EP = tuple(so3.euler_to_quat(np.array([-1.0, 0.3, 0.0]), "ZYX"))
    q_BP = frames.payload_in_base(q_EB, q_EP)
    assert np.allclose(_R(q_EB).T @ _R(q_EP), _R(q_BP))
    assert so3.quat_distance(np.array(frames.payload_in_earth(q_EB, q_BP)), np.array(q_EP)) < 1e-12


def test_to_project_optical_camera():
    # an optical camera at identity in an ENU world looks along ENU's +z... i.e. straight up
    q = frames.to_project(np.array([1.0, 0, 0, 0]), "enu", "optical")
    assert np.allclose(_R(q) @ [1, 0, 0], [0, 0, 1])


def test_unknown_names():
    with pytest.raises(InputError, match="unknown world frame 'xyz'"):
        frames.world("xyz")
    with pytest.raises(InputError, match="unknown body frame"):
        frames.body("camera")
    with pytest.raises(InputError):
        frames.vector_from("up", (0, 0, 1))


def test_pushed_base_keeps_the_newest():
    from gimbalctl.base_attitude import BaseSample, PushedBase
    src = PushedBase()
    assert src.latest() is None
    src.push(BaseSample(1.0, (1.0, 0.0, 0.0, 0.0)))
    src.push(BaseSample(0.5, (0.0, 1.0, 0.0, 0.0)))      # late: dropped
    assert src.latest().t == 1.0 and src.count == 1
    src.push(BaseSample(2.0, (0.0, 1.0, 0.0, 0.0), (0.1, 0.0, 0.0)))
    assert src.latest().w_B == (0.1, 0.0, 0.0) and src.count == 2
