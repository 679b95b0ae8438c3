"""The live view (--view): a real WebSocket client speaking the Foxglove protocol against a sim:// run in
a subprocess; the options and the missing-package error, checked before anything moves; the encoders
against independent decoders; the layout file."""
from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from gimbalctl.channels import STATE, STATE_MSG, STATE_SCHEMA_NAME, TF, CycleEncoder, decode_state  # noqa: E402
from gimbalctl.cli import main  # noqa: E402
from gimbalctl.config import load_config  # noqa: E402
from gimbalctl.kinematics import Gimbal  # noqa: E402

from conftest import CONFIGS, GIMBALCTL, REPO  # noqa: E402
from foxglove_client import (channel_decoder, chain_quat, protobuf_decoder, quat_mul,  # noqa: E402
                             receive_all, ros2_decoder, same_rotation)

CFG = load_config(CONFIGS / "yaw-pitch-roll.toml")
GIMBAL = Gimbal.from_config(CFG)
TOPICS = [TF, STATE, "/gimbal/target", "/gimbal/scene"]


def _start_with_view(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, int, list[str]]:
    """`gimbalctl point --view --view-port 0 --view-wait …` in a subprocess; returns it, its port (from the
    line it prints) and a list its later stderr lines are collected into."""
    p = subprocess.Popen([GIMBALCTL, "point", "--euler", "ZYX:40,25,10", "--degrees", "--max-speed", "90",
                          "--view", "--view-port", "0", "--view-wait", *extra],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    assert p.stderr is not None
    port = None
    for line in p.stderr:
        if line.startswith("view: ws://"):
            port = int(line.split()[1].rsplit(":", 1)[1])
            break
    assert port is not None, p.communicate(timeout=30)
    rest: list[str] = []
    threading.Thread(target=lambda: rest.extend(p.stderr), daemon=True).start()  # type: ignore[arg-type]
    return p, port, rest


def test_live_view_tf_is_the_fk_of_the_published_joints(tmp_path):
    """A client subscribes (the run waits for it), receives /tf, the state, the target and the scene until
    the run ends; every /tf is the FK of the measured joints of the state sent with it, the target frame
    is the commanded orientation, the live state equals the recording's for the same cycle, and the
    publisher sent fewer frames than the loop ran cycles (it drops, never queues)."""
    p, port, err = _start_with_view(tmp_path, "--record", "live.mcap")
    try:
        proto, channels, got = asyncio.run(receive_all(port, TOPICS))
        out, _ = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 0, (out, err)
    assert proto == "foxglove.sdk.v1"
    assert channels[STATE]["schemaName"] == STATE_SCHEMA_NAME and channels[STATE]["encoding"] == "cdr"
    assert channels[TF]["schemaName"] == "foxglove.FrameTransforms"
    dec = {t: channel_decoder(channels[t]) for t in TOPICS}
    by_time: dict[int, dict[str, bytes]] = {}
    for topic, ts, data in got:
        by_time.setdefault(ts, {})[topic] = data
    # The run starts at the first subscription; the others of the same request land a moment later,
    # and stopping the server may cut the last frame: from the first complete frame to the one before
    # the last, every frame carries all three per-cycle channels.
    per_cycle = (TF, STATE, "/gimbal/target")
    frames = sorted(by_time.items())
    first = next(i for i, (_, m) in enumerate(frames) if all(t in m for t in per_cycle))
    pairs = frames[first:-1]
    assert len(pairs) >= 10 and all(all(t in m for t in per_cycle) for _, m in pairs)
    for ts, m in pairs:
        state = dec[STATE](m[STATE])
        tf = dec[TF](m[TF])
        assert {t.timestamp.seconds * 10**9 + t.timestamp.nanos for t in tf.transforms} == {ts}
        q_meas = np.radians(state.meas_deg)
        assert same_rotation(chain_quat(list(tf.transforms), "payload"), GIMBAL.fk_quat(q_meas))
        assert same_rotation(chain_quat(list(tf.transforms), "target"), np.array(state.target_q))
        pose = dec["/gimbal/target"](m["/gimbal/target"]).pose.orientation
        assert same_rotation(np.array([pose.w, pose.x, pose.y, pose.z]), np.array(state.target_q))
        assert decode_state(m[STATE])["meas_deg"] == tuple(state.meas_deg)   # ours agrees with mcap_ros2's
    cycles = [dec[STATE](m[STATE]).cycle for _, m in pairs]
    assert cycles == sorted(cycles) and len(set(cycles)) == len(cycles)
    n_cycles = int(out.split(" cycles")[0].rsplit("(", 1)[1])
    assert len(cycles) < n_cycles and max(cycles) < n_cycles
    scene = [dec["/gimbal/scene"](d) for t, _, d in got if t == "/gimbal/scene"]
    assert scene and {e.frame_id for e in scene[0].entities} >= {"base", "yaw_link", "payload", "target"}

    # the recording of the same run holds the same state bytes for the cycles the client saw
    from mcap.reader import make_reader
    with open(tmp_path / "live.mcap", "rb") as f:
        recorded = [m.data for _, c, m in make_reader(f).iter_messages(topics=[STATE])]
    assert len(recorded) == n_cycles
    live_by_cycle = {dec[STATE](m[STATE]).cycle: m[STATE] for _, m in pairs}
    for n, data in live_by_cycle.items():
        assert recorded[n] == data


def test_view_without_a_client_runs_and_says_where(tmp_path):
    """No client: the run goes at real time on sim:// and the URL is printed; nothing waits."""
    p = subprocess.run([GIMBALCTL, "point", "--euler", "ZYX:10,0,0", "--degrees", "--duration", "0.3",
                        "--view", "--view-port", "0"], capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "view: ws://127.0.0.1:" in p.stderr
    speed = float(p.stdout.split("× real time")[0].rsplit(", ", 1)[1])
    assert speed <= 1.05            # paced to the wall clock (sim:// alone runs tens of times faster)


# --------------------------------------------------------------------------- refused before moving

@pytest.fixture
def no_bus(monkeypatch):
    """Fail the test if a command opens the bus (the commands open it through the API)."""
    from gimbalctl import api, bus

    opened = []
    fail = lambda *a, **k: opened.append(a) or pytest.fail("bus opened")  # noqa: E731
    monkeypatch.setattr(api, "open_bus", fail)
    monkeypatch.setattr(bus, "open_bus", fail)
    return opened


@pytest.mark.parametrize("argv, message", [
    (["--view", "--view-host", "0.0.0.0"], "--view-allow-remote"),
    (["--view", "--view-port", "70000"], "--view-port"),
    (["--view-port", "9000"], "only with --view"),
])
def test_view_options_refused_before_moving(argv, message, no_bus, capsys):
    assert main(["home", *argv]) == 2
    assert message in capsys.readouterr().err
    assert not no_bus


def test_view_port_in_use_is_refused_before_moving(no_bus, capsys):
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:
        assert main(["home", "--view", "--view-port", str(s.getsockname()[1])]) == 2
    finally:
        s.close()
    err = capsys.readouterr().err
    assert "gimbalctl: error: --view: cannot listen on 127.0.0.1:" in err
    assert not no_bus


@pytest.mark.parametrize("argv, what", [(["--view"], "--view"), (["--record", "run.mcap"], "MCAP recording")])
def test_missing_view_packages_named_before_moving(argv, what, monkeypatch, no_bus, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "foxglove", None)      # import foxglove → ImportError
    assert main(["home", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gimbalctl: error:") and what in err
    assert "foxglove-sdk" in err and ".venv/bin/pip install -e '.[view]'" in err
    assert not no_bus and not (tmp_path / "run.mcap").exists()


def test_gimbalctl_runs_without_the_view_packages(tmp_path):
    code = ("import sys; sys.modules['foxglove'] = None; sys.modules['mcap'] = None; "
            "from gimbalctl.cli import main; "
            "sys.exit(main(['point', '--euler', 'ZYX:20,10,0', '--degrees', '--duration', '0.3', "
            "'--record', 'r.csv']) or main(['plot', 'r.csv', '-o', 'r.png']))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "r.png").exists()


# --------------------------------------------------------------------------- encoders

def test_encoders_decode_with_the_schemas():
    """/tf, /gimbal/target and /gimbal/state bytes decode with google.protobuf (the SDK's descriptors) and
    mcap-ros2-support (our ros2msg text) to what was encoded."""
    from foxglove.messages import FrameTransforms, PoseInFrame

    tf_dec = protobuf_decoder("foxglove.FrameTransforms", FrameTransforms.get_schema().data)
    pose_dec = protobuf_decoder("foxglove.PoseInFrame", PoseInFrame.get_schema().data)
    st_dec = ros2_decoder(STATE_SCHEMA_NAME, STATE_MSG.encode())
    enc = CycleEncoder(CFG, 200.0)
    rng = np.random.default_rng(15)
    for k in range(50):
        q = tuple(rng.uniform([j.min for j in CFG.joints], [j.max for j in CFG.joints]))
        target = tuple(GIMBAL.fk_quat(np.array(q) + 0.01))
        ns = int(rng.integers(0, 2**62)) if k else 1_700_000_000_000_000_000    # nanos 0: field left out
        tf = tf_dec(enc.tf(ns, q, target))
        assert sorted((t.parent_frame_id, t.child_frame_id) for t in tf.transforms) == sorted([
            ("base", "yaw_link"), ("yaw_link", "pitch_link"), ("pitch_link", "roll_link"),
            ("roll_link", "payload"), ("base", "target")])
        assert all(t.timestamp.seconds * 10**9 + t.timestamp.nanos == ns for t in tf.transforms)
        assert same_rotation(chain_quat(list(tf.transforms)), GIMBAL.fk_quat(q))
        assert same_rotation(chain_quat(list(tf.transforms), "target"), np.array(target))
        o = pose_dec(enc.target(ns, target))
        assert o.frame_id == "base" and np.allclose([o.pose.orientation.w, o.pose.orientation.x,
                                                     o.pose.orientation.y, o.pose.orientation.z], target)
        fault = "" if k % 2 else f"servo 2 (pitch) 0x20 overload {k}"
        data = enc.state(k, 0.005 * k, None if k % 3 == 0 else 0.004 * k, target, q, q, q, (0.1, -0.2, 0.3),
                         0.01, 12e-6, k % 5 == 0, fault)
        s = st_dec(data)
        ours = decode_state(data)
        assert s.cycle == ours["cycle"] == k and s.fault == ours["fault"] == fault
        assert s.overrun == ours["overrun"] == (k % 5 == 0)
        assert math.isnan(s.traj_t_s) == (k % 3 == 0)
        np.testing.assert_allclose(s.meas_deg, np.degrees(q))
        np.testing.assert_allclose(s.cmd_vel_deg_s, 0.0)
        np.testing.assert_allclose(s.vel_deg_s, np.degrees([0.1, -0.2, 0.3]))
        lo, hi = np.array([j.min for j in CFG.joints]), np.array([j.max for j in CFG.joints])
        np.testing.assert_allclose(s.margin_deg, np.degrees(np.minimum(np.array(q) - lo, hi - np.array(q))))
        assert tuple(s.margin_deg) == ours["margin_deg"]


# --------------------------------------------------------------------------- the layout

def test_layout_file_is_the_generated_one_and_uses_published_topics():
    layout_dir = REPO / "layouts"
    sys.path.insert(0, str(layout_dir))
    try:
        import make_layout
    finally:
        sys.path.remove(str(layout_dir))
    text = (layout_dir / "gimbalctl.json").read_text()
    assert json.loads(text) == json.loads(make_layout.layout_json())
    topics = set()

    def walk(x):
        if isinstance(x, dict):
            for k, v in x.items():
                if isinstance(v, str) and v.startswith("/"):
                    topics.add(v.split(".")[0])
                if isinstance(k, str) and k.startswith("/"):
                    topics.add(k)
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(json.loads(text))
    assert topics and topics <= {TF, STATE, "/gimbal/target", "/gimbal/scene", "/gimbal/log"}
    assert "payload" in text and (REPO / "README.md").read_text().count("layouts/gimbalctl.json") >= 1


def test_camera_frame_when_the_config_has_a_mount():
    """A config with a camera mount (R_PC, here the optical convention) adds payload → camera to /tf."""
    from types import SimpleNamespace

    from foxglove.messages import FrameTransforms

    r_pc = (0.5, -0.5, 0.5, -0.5)          # columns of [[0,0,1],[-1,0,0],[0,-1,0]]: z forward, x right, y down
    cfg = SimpleNamespace(joints=CFG.joints, joint_names=CFG.joint_names, camera=SimpleNamespace(quat=r_pc))
    tf = protobuf_decoder("foxglove.FrameTransforms", FrameTransforms.get_schema().data)(
        CycleEncoder(cfg, 200.0).tf(123, (0.2, 0.3, -0.1), (1.0, 0.0, 0.0, 0.0)))
    q = chain_quat(list(tf.transforms), "camera")
    assert same_rotation(q, quat_mul(GIMBAL.fk_quat((0.2, 0.3, -0.1)), np.array(r_pc)))
