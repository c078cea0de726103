"""Link faults on real sockets and a real (pseudo-terminal) serial port: reported,
reconnected with back-off, no exception escaping, fresh estimates only after.
"""

from __future__ import annotations

import os
import socket
import time

import pytest

from uav_camera_array import config
from uav_camera_array.mavlink import (
    Link,
    LinkError,
    LinkParams,
    Uplink,
    UplinkParams,
    parse_connection,
)
from uav_camera_array.mavlink.link import mavlink2
from uav_camera_array.mavlink.peer import AutopilotPeer
from uav_camera_array.types import TrackEstimate

HEARTBEAT = mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def est(stamp: float) -> TrackEstimate:
    return TrackEstimate(stamp, 1, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), [[0.0] * 6] * 6)


def poll_until(obj, condition, timeout: float, submit: Uplink | None = None) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if submit is not None:
            submit.submit(est(time.time()))
        obj.poll()
        if condition():
            return True
        time.sleep(0.005)
    return False


@pytest.mark.parametrize(
    "text, device, baud",
    [
        ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14540", 921600),
        ("udpin:0.0.0.0:14550", "udpin:0.0.0.0:14550", 921600),
        ("tcp:localhost:5760", "tcp:localhost:5760", 921600),
        ("/dev/ttyACM0,57600", "/dev/ttyACM0", 57600),
        ("/dev/serial/by-id/usb-Holybro,115200", "/dev/serial/by-id/usb-Holybro", 115200),
        ("/dev/ttyUSB0", "/dev/ttyUSB0", 921600),
    ],
)
def test_connection_strings_pymavlink_accepts(text, device, baud):
    assert parse_connection(text) == (device, baud)


@pytest.mark.parametrize(
    "text",
    ["", "udpout:127.0.0.1", "udpin::14550", "tcp:host:port", "/dev/ttyUSB0,fast", "mqtt:host:1"],
)
def test_malformed_connection_strings_are_refused_naming_the_parameter(text):
    with pytest.raises(LinkError, match="link.connection"):
        parse_connection(text)


def test_udp_peer_gone_is_reported_and_traffic_resumes_with_fresh_estimates_only():
    port = free_port()
    params = {
        "link": {
            "connection": f"udpout:127.0.0.1:{port}",
            "heartbeat_timeout": 0.3,
            "reconnect_after": 0.6,
            "backoff_initial": 0.05,
        },
        "timesync": {"enabled": False},
        "max_age": 0.1,
    }
    up = Uplink(config.from_parameters(UplinkParams, params, "test"))
    with up:
        with AutopilotPeer(f"udpin:127.0.0.1:{port}") as first:
            assert poll_until(up, lambda: up.link.alive(), 3.0, submit=up)
            assert first.wait_for("ODOMETRY")
        # The autopilot is gone: reported as lost, then the connection is reopened.
        assert poll_until(up, lambda: up.status()["level"] == 1, 2.0, submit=up)
        assert "no autopilot HEARTBEAT" in up.status()["message"]
        assert poll_until(up, lambda: up.link.reconnects >= 1, 2.0, submit=up)
        assert "silent" in up.status()["values"]["last_error"]
        back_at = time.time()
        with AutopilotPeer(f"udpin:127.0.0.1:{port}") as second:
            assert poll_until(up, lambda: up.link.alive(), 3.0, submit=up)
            assert poll_until(up, lambda: len(second.received("ODOMETRY")) >= 5, 2.0, submit=up)
            stamps = [m.time_usec * 1e-6 for m in second.received("ODOMETRY")]
        assert up.status()["values"]["link_faults"] != "0"
    assert min(stamps) >= back_at - 0.1 - 0.01  # nothing older than max_age was replayed


def test_udpin_waits_for_the_autopilot_and_answers_where_it_spoke_from():
    port = free_port()
    params = {"link": {"connection": f"udpin:127.0.0.1:{port}"}, "timesync": {"enabled": False}}
    up = Uplink(config.from_parameters(UplinkParams, params, "test"))
    with up, AutopilotPeer(f"udpout:127.0.0.1:{port}") as autopilot:
        # Until the autopilot speaks we have nowhere to send; then it gets everything.
        assert poll_until(up, lambda: up.link.alive(), 3.0, submit=up)
        assert poll_until(up, lambda: autopilot.received("ODOMETRY"), 3.0, submit=up)
        assert poll_until(up, lambda: autopilot.received("HEARTBEAT"), 0.5)  # sent on first contact


def test_tcp_port_closed_is_reported_and_retried_with_doubling_backoff():
    port = free_port(socket.SOCK_STREAM)
    clock = FakeClock()
    link = Link(
        LinkParams(connection=f"tcp:127.0.0.1:{port}", backoff_initial=0.1, backoff_max=0.4),
        clock=clock,
    )
    attempts = []
    for _ in range(120):  # 1.2 s of polling in 10 ms steps, nothing listening
        before = link.faults
        link.poll()
        if link.faults > before:
            attempts.append(round(clock.t - 1000.0, 3))
        clock.t += 0.01
    assert "Connection refused" in link.last_error and not link.is_open
    # First try at once, then after 0.1, 0.2, 0.4, 0.4 ... s (10 ms polling grain).
    gaps = [b - a for a, b in zip(attempts, attempts[1:])]
    expected = [0.1, 0.2] + [0.4] * (len(gaps) - 2)
    assert len(gaps) >= 4
    assert gaps == pytest.approx(expected, abs=0.011)
    with AutopilotPeer(f"tcpin:127.0.0.1:{port}") as peer:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not link.alive():
            link.poll()
            link.send(HEARTBEAT)
            clock.t += 0.05
            time.sleep(0.01)
        assert link.is_open and link.alive()
        assert link.autopilot.name == "px4" and peer.wait_for("HEARTBEAT")
    link.close()


def test_tcp_peer_closing_the_connection_is_a_fault_not_a_silent_dead_socket():
    port = free_port(socket.SOCK_STREAM)
    with AutopilotPeer(f"tcpin:127.0.0.1:{port}"):
        link = Link(LinkParams(connection=f"tcp:127.0.0.1:{port}"))
        assert link.open()
        assert poll_until(link, lambda: link.alive(), 3.0)
    # the peer's close() shut the accepted socket: our next read sees EOF
    assert poll_until(link, lambda: not link.is_open, 2.0)
    assert "peer closed the connection" in link.last_error
    assert link.faults == 1
    link.close()


def test_a_message_that_cannot_be_encoded_is_refused_without_dropping_the_link():
    with AutopilotPeer() as peer:
        link = Link(LinkParams(connection=f"udpout:127.0.0.1:{peer.port}"))
        assert link.open()
        too_big = mavlink2.MAVLink_heartbeat_message(18, 8, 0, 2**40, 4, 3)  # custom_mode is uint32
        assert not link.send(too_big)
        assert link.is_open and link.faults == 0 and link.encode_errors == 1
        assert "cannot encode HEARTBEAT" in link.last_error
        assert link.send(HEARTBEAT) and peer.wait_for("HEARTBEAT")
        link.close()


def test_missing_serial_device_is_reported_without_raising():
    link = Link(LinkParams(connection="/dev/ttyNO_SUCH_PORT,57600"))
    assert not link.open()
    assert link.poll() == [] and not link.send(HEARTBEAT)
    assert "/dev/ttyNO_SUCH_PORT" in link.last_error and link.faults == 1


def test_serial_port_that_vanishes_is_reported_and_reopened_when_it_returns(tmp_path):
    # A pseudo-terminal stands for a USB serial adapter; a symlink stands for its
    # stable /dev/serial/by-id name, which points at a new node after re-plugging.
    alias = tmp_path / "ttyAUTOPILOT"
    master, slave = os.openpty()
    alias.symlink_to(os.ttyname(slave))
    link = Link(LinkParams(connection=f"{alias},57600", backoff_initial=0.05), clock=time.monotonic)
    try:
        assert link.open()
        assert link.send(HEARTBEAT)
        assert os.read(master, 64)[0] == 0xFD  # a MAVLink 2 frame reached the "autopilot"
        os.close(master)  # unplugged
        assert poll_until(link, lambda: link.faults >= 1, 2.0)
        assert not link.is_open and "receive failed" in link.last_error
        os.close(slave)
        master, slave = os.openpty()  # plugged back in, new device node
        alias.unlink()
        alias.symlink_to(os.ttyname(slave))
        assert poll_until(link, lambda: link.is_open, 3.0)
        assert link.send(HEARTBEAT) and os.read(master, 64)[0] == 0xFD
        assert link.reconnects >= 1
    finally:
        link.close()
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass
