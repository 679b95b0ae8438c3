"""Opening the gimbal device's MAVLink link (issue 13's new-user trial): a UDP port already in use is
refused (exit 1), a TCP peer that is not there is a runtime fault (exit 1), pymavlink's ambiguous
``udp:`` is refused (exit 2), all before the bus opens; and the device counts as sent only what went
to a peer (``udpin`` sends nothing before one is heard)."""
from __future__ import annotations

import socket

import pytest

from gimbalctl.cli import main
from gimbalctl.errors import InputError, LinkError
from gimbalctl.kinematics import load_gimbal
from gimbalctl.mavlink.device import DeviceOptions, GimbalDevice
from gimbalctl.mavlink.link import Link, check_connect

from mavlink_clients import Client, M, free_udp_port

#: a bus that cannot open: a command that got as far as the bus would fail naming it
NO_BUS = "dxl:///dev/does-not-exist"


def _reuse_socket(port: int) -> socket.socket:
    """A listener as pymavlink and MAVProxy open one: SO_REUSEADDR, which lets others share the port."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", port))
    return s


def test_a_second_device_on_a_udp_port_in_use_is_refused():
    port = free_udp_port()
    first = Link(f"udpin:127.0.0.1:{port}")
    try:
        with pytest.raises(LinkError, match=rf"UDP port {port} is in use by PID \d+"):
            Link(f"udpin:127.0.0.1:{port}")
        with pytest.raises(OSError):             # nor may any other listener share it once bound
            _reuse_socket(port).close()
    finally:
        first.close()
    Link(f"udpin:127.0.0.1:{port}").close()      # free again once the first is closed


def test_the_command_exits_1_on_a_port_in_use_before_the_bus_opens(capsys):
    port = free_udp_port()
    holder = _reuse_socket(port)                 # e.g. another gimbalctl mavlink, or MAVProxy
    try:
        assert main(["mavlink", "--bus", NO_BUS, "--connect", f"udpin:127.0.0.1:{port}", "--max-time", "1"]) == 1
    finally:
        holder.close()
    err = capsys.readouterr().err
    assert f"UDP port {port} is in use" in err and "does-not-exist" not in err


def test_a_tcp_peer_that_is_not_there_exits_1_before_the_bus_opens(capsys):
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]                    # bound, not listening: connections are refused
    try:
        assert main(["mavlink", "--bus", NO_BUS, "--connect", f"tcp:127.0.0.1:{port}", "--max-time", "1"]) == 1
    finally:
        s.close()
    err = capsys.readouterr().err
    assert f"nothing accepts connections at 127.0.0.1:{port}" in err and "does-not-exist" not in err


def test_bare_udp_is_refused_as_ambiguous(capsys):
    with pytest.raises(InputError, match="udpin:127.0.0.1:14560 to listen.*udpout:127.0.0.1:14560 to send"):
        check_connect("udp:127.0.0.1:14560", False)
    assert main(["mavlink", "--bus", NO_BUS, "--connect", "udp:127.0.0.1:14560"]) == 2
    assert "ambiguous" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["mavlink", "--help"])
    assert "udp: is refused" in " ".join(capsys.readouterr().out.split())


def test_udpin_counts_as_sent_only_what_reached_a_peer():
    cfg, gimbal = load_gimbal(None)
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    dev = GimbalDevice(cfg, gimbal, link, DeviceOptions())
    peer = Client(port)
    try:
        for _ in range(3):
            dev.send_status(dev.clock())
        assert (dev.counts.status_sent, dev.counts.status_unsent) == (0, 3)
        assert "no autopilot or gimbal manager heard; 0 status sent (no peer heard on udpin:" in dev.summary()
        peer.heartbeat()                         # the autopilot's first message: now it can be answered
        msg = link.recv(10.0)
        assert msg is not None and msg.get_type() == "HEARTBEAT"
        dev._handle(msg)
        dev.send_status(dev.clock())
        assert peer.wait_for(lambda: bool(peer.statuses()), limit=10.0)
        me = peer.conn.port.getsockname()
        line = dev.summary()
        assert f"autopilot 1/1; sent 1 status to 127.0.0.1:{me[1]}" in line and "3 before a peer was heard" in line
        assert len(peer.statuses()) == 1 and peer.of("HEARTBEAT")[0].type == M.MAV_TYPE_GIMBAL
    finally:
        peer.close()
        link.close()


def test_a_listener_that_slipped_in_before_the_bind_is_found_after_it(monkeypatch):
    """Two devices started at once: the other binds (sharing, as pymavlink does) between the check
    before the bind and the bind; the check after it still refuses."""
    import gimbalctl.mavlink.link as link_mod

    port = free_udp_port()
    monkeypatch.setattr(link_mod, "_check_udp_free", lambda host, port: None)   # the check passed just before
    other = _reuse_socket(port)
    try:
        with pytest.raises(LinkError, match=rf"UDP port {port} is in use by PID \d+"):
            Link(f"udpin:127.0.0.1:{port}")
    finally:
        other.close()
    Link(f"udpin:127.0.0.1:{port}").close()
