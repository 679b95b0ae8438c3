"""gimbalctl.trajectory.formats: the registry (name, suffixes → reader, writer) drives reading,
writing, format detection and the messages that list the formats."""
from __future__ import annotations

import numpy as np
import pytest

from gimbalctl.errors import InputError, TrajectoryError
from gimbalctl.trajectory import (FORMATS, Trajectory, detect_format, format_trajectory, parse_trajectory,
                                  read_trajectory, write_trajectory)
from gimbalctl.trajectory.formats import REGISTRY


def _traj() -> Trajectory:
    g = np.random.default_rng(11)
    q = g.normal(size=(7, 4))
    return Trajectory(np.cumsum(g.uniform(0.1, 1.0, 7)), q / np.linalg.norm(q, axis=1, keepdims=True))


def test_names_and_suffixes_are_unique_and_formats_follow_the_registry():
    assert FORMATS == tuple(f.name for f in REGISTRY) == ("csv", "tum", "json", "euroc", "mcap", "kitti")
    suffixes = [s for f in REGISTRY for s in f.suffixes]
    assert len(set(suffixes)) == len(suffixes)
    assert all(s.startswith(".") and s == s.lower() for s in suffixes)


@pytest.mark.parametrize("spec", [f for f in REGISTRY if f.write is not None], ids=lambda f: f.name)
def test_every_format_round_trips_by_name_and_by_suffix(spec, tmp_path):
    traj = _traj()
    back = parse_trajectory(format_trajectory(traj, spec.name), fmt=spec.name)
    assert back.fmt == spec.name
    np.testing.assert_array_equal(back.times, traj.times)
    np.testing.assert_array_equal(back.quats, traj.quats)
    for suffix in spec.suffixes:
        path = tmp_path / f"t{suffix}"
        write_trajectory(traj, path)
        assert detect_format(path) == spec.name
        got = read_trajectory(path)
        assert got.fmt == spec.name and got.lines is not None
        np.testing.assert_array_equal(got.quats, traj.quats)


def test_messages_list_the_registered_formats():
    with pytest.raises(InputError, match=r"format: expected one of csv, tum, json, euroc, mcap, kitti, got 'xml'"):
        parse_trajectory("", fmt="xml")
    with pytest.raises(TrajectoryError, match=r"use \.csv, \.tum/\.txt, \.json or \.mcap, or name it \(fmt=/--from\)"):
        detect_format("f.dat", "")
    with pytest.raises(InputError, match=r"use \.csv, \.tum/\.txt, \.json or \.mcap, or name it \(--to\)"):
        write_trajectory(_traj(), "out.dat")
