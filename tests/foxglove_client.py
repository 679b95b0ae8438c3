"""Test helpers: decoders built from the schemas a Foxglove server advertises or an MCAP file holds, and a
minimal Foxglove WebSocket client (websockets, subprotocol foxglove.sdk.v1).

The decoders are independent of gimbalctl's encoders: protobuf messages are decoded with google.protobuf
from the schema's FileDescriptorSet, ROS 2 CDR messages with mcap-ros2-support from the ros2msg text.
"""
from __future__ import annotations

import asyncio
import base64
import json
import struct
from typing import Any, Callable

import numpy as np

SUBPROTOCOL = "foxglove.sdk.v1"


def protobuf_decoder(name: str, data: bytes) -> Callable[[bytes], Any]:
    """bytes → message, for the protobuf schema ``name`` with FileDescriptorSet ``data``."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    return cls.FromString


def ros2_decoder(name: str, text: bytes) -> Callable[[bytes], Any]:
    """bytes → message object, for the ros2msg schema ``name`` (CDR encoding)."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    dec = DecoderFactory().decoder_for("cdr", Schema(id=1, name=name, encoding="ros2msg", data=text))
    assert dec is not None
    return dec


def decoder_for(schema_name: str, schema_encoding: str, data: bytes) -> Callable[[bytes], Any]:
    if schema_encoding == "protobuf":
        return protobuf_decoder(schema_name, data)
    if schema_encoding == "ros2msg":
        return ros2_decoder(schema_name, data)
    raise AssertionError(f"unexpected schema encoding {schema_encoding}")


def chain_quat(transforms: list[Any], child: str = "payload") -> np.ndarray:
    """Compose FrameTransforms from ``base`` down to ``child`` → (w, x, y, z) of R_base,child."""
    by_child = {t.child_frame_id: t for t in transforms}
    path = []
    frame = child
    while frame != "base":
        t = by_child[frame]
        path.append(t)
        frame = t.parent_frame_id
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for t in reversed(path):
        r = t.rotation
        q = quat_mul(q, np.array([r.w, r.x, r.y, r.z]))
    return q


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    """Unit quaternions a, b are the same rotation (q and −q)."""
    return abs(abs(float(np.dot(a, b))) - 1.0) < tol


async def receive_all(port: int, topics: list[str], timeout: float = 60.0) -> tuple[str, dict, list]:
    """Connect, subscribe to ``topics`` once they are all advertised, and collect messages until the server
    closes. Returns (subprotocol, {topic: advertised channel}, [(topic, log_time_ns, payload)])."""
    import websockets

    async def run() -> tuple[str, dict, list]:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                      max_size=None) as ws:
            channels: dict[str, dict] = {}
            while not all(t in channels for t in topics):
                msg = await ws.recv()
                if isinstance(msg, str):
                    m = json.loads(msg)
                    if m.get("op") == "advertise":
                        channels.update({c["topic"]: c for c in m["channels"]})
            subs = {i: t for i, t in enumerate(topics)}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]}))
            got = []
            try:
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, bytes) and msg[:1] == b"\x01":      # messageData
                        sub, ts = struct.unpack_from("<IQ", msg, 1)
                        got.append((subs[sub], ts, msg[13:]))
            except websockets.ConnectionClosed:
                pass
            return ws.subprotocol, channels, got

    return await asyncio.wait_for(run(), timeout)


def channel_decoder(channel: dict) -> Callable[[bytes], Any]:
    """The decoder of an advertised channel (binary schemas arrive base64-encoded)."""
    enc = channel["schemaEncoding"]
    data = base64.b64decode(channel["schema"]) if enc == "protobuf" else channel["schema"].encode()
    return decoder_for(channel["schemaName"], enc, data)
