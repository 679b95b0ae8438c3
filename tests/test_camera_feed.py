"""--view-camera: the sim's payload camera rendered offscreen and published on /gimbal/camera (a real Foxglove
WebSocket client decodes it; the MCAP recording holds it); refused off sim:// before anything moves; its
cost on the control loop's thread."""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from gimbalctl.camera_feed import CAMERA, DEFAULT_SIZE, CameraFeed  # noqa: E402
from gimbalctl.cli import main  # noqa: E402

from conftest import CONFIGS  # noqa: E402
from foxglove_client import channel_decoder, protobuf_decoder, receive_all  # noqa: E402
from test_view import _start_with_view  # noqa: E402

W, H = DEFAULT_SIZE


def _check_image(img) -> None:
    assert (img.width, img.height, img.encoding, img.step) == (W, H, "rgb8", 3 * W)
    a = np.frombuffer(img.data, dtype=np.uint8)
    assert a.size == W * H * 3
    assert a.reshape(H, W, 3).std() > 1.0          # a picture, not a blank buffer
    assert img.frame_id == "camera"


def test_camera_image_reaches_a_websocket_client_and_the_mcap(tmp_path):
    """The run waits for the subscription (--view-wait); the feed snapshots the first cycle at once and
    closing renders the snapshot waiting before the server stops: at least one frame arrives, whatever
    the timing."""
    p, port, rest = _start_with_view(tmp_path, "--view-camera", "10", "--record", "cam.mcap")
    try:
        _, channels, got = asyncio.run(receive_all(port, [CAMERA]))
        out, _ = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 0, (out, rest)
    assert channels[CAMERA]["schemaName"] == "foxglove.RawImage"
    dec = channel_decoder(channels[CAMERA])
    images = [dec(d) for t, _, d in got if t == CAMERA]
    assert images
    for img in images:
        _check_image(img)
    assert [ts for t, ts, _ in got] == sorted(ts for t, ts, _ in got)

    from mcap.reader import make_reader
    with open(tmp_path / "cam.mcap", "rb") as f:
        msgs = list(make_reader(f).iter_messages(topics=[CAMERA]))
    assert msgs
    schema = msgs[0][0]
    assert schema.name == "foxglove.RawImage" and schema.encoding == "protobuf"
    for _, _, m in msgs:
        _check_image(protobuf_decoder(schema.name, schema.data)(m.data))


@pytest.mark.parametrize("args, says", [
    (["--view-camera", "--view", "--bus", "dxl:///dev/null"], "not sim://"),
    (["--view-camera"], "add --view or --record FILE.mcap"),
    (["--view-camera", "--record", "r.csv"], "add --view or --record FILE.mcap"),
    (["--view-camera", "0", "--view"], "expected a rate"),
    (["--view-camera", "100", "--view"], "expected a rate"),
])
def test_view_camera_refused_before_moving(args, says, tmp_path, capsys):
    assert main(["point", "--euler", "ZYX:10,0,0", "--degrees", *args]) == 2
    assert says in capsys.readouterr().err
    assert not (tmp_path / "r.csv").exists()


def test_camera_cost_on_the_loop_thread():
    """The loop's side of a frame is a qpos copy into a slot (rendering is on the camera thread): bounded
    here at 200 µs a frame (measured: a few µs) and a compare on the other cycles; frames the camera
    thread has not taken yet are replaced (skipped), never queued."""
    import time

    from gimbalctl.bus import open_bus
    from gimbalctl.config import load_config

    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    bus = open_bus("sim://", cfg)
    try:
        feed = CameraFeed(bus.world, [], hz=50.0)
        z = (0.0, 0.0, 0.0)
        per_cycle = []
        try:
            for n in range(2000):            # 10 s of run time at 200 Hz: 500 frames due
                t0 = time.perf_counter_ns()
                feed.record(n / 200, (1.0, 0.0, 0.0, 0.0), z, z, z, 0.0, 0.0, False)
                per_cycle.append(time.perf_counter_ns() - t0)
        finally:
            feed.close()
        assert feed.snapshots == 500
        per_frame_us = feed.snapshot_ns / feed.snapshots / 1e3
        print(f"camera: {per_frame_us:.1f} µs a frame on the loop thread; median cycle "
              f"{np.median(per_cycle) / 1e3:.2f} µs; rendered {feed.rendered}, skipped {feed.skipped}")
        assert per_frame_us < 200
        assert feed.rendered >= 1 and feed.rendered + feed.skipped <= feed.snapshots
    finally:
        bus.close()
