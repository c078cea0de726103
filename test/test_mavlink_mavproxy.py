"""MAVProxy (the PyPI package, as a separate process) routing between the uplink and
an autopilot: what arrives is what a direct link delivers, signatures survive the
hop, and a receiver that restarts mid-stream gets traffic again.

MAVProxy runs headless: ``--daemon`` (no interactive shell, needs no terminal),
``--nowait`` (no waiting for a heartbeat at start), ``--no-state`` (no logs or
state files), ``--default-modules=`` (routing only), ``--mav20``.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from uav_camera_array import config
from uav_camera_array.mavlink import Uplink, UplinkParams
from uav_camera_array.mavlink.frames import covariance_enu_to_ned, from_upper_triangle
from uav_camera_array.mavlink.peer import AutopilotPeer
from uav_camera_array.mavlink.signing import parse_key
from uav_camera_array.types import TrackEstimate

pytest.importorskip("MAVProxy")
# An installed MAVProxy can still fail to start (e.g. its 'future' dependency missing
# from a venv); the router would then die silently and every test time out.
_start = subprocess.run(
    [sys.executable, "-c", "import MAVProxy.mavproxy"], capture_output=True, text=True
)
if _start.returncode != 0:
    pytest.skip(
        "MAVProxy cannot start: " + (_start.stderr.strip().splitlines() or ["?"])[-1],
        allow_module_level=True,
    )

F32 = dict(rtol=2e-7, atol=1e-9)


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    """MAVProxy with its master on udpin:IN and an output to udpout:OUT; yields (IN, OUT)."""
    port_in, port_out = free_udp_port(), free_udp_port()
    log = (tmp_path_factory.mktemp("mavproxy") / "mavproxy.log").open("w")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=udpin:127.0.0.1:{port_in}",
            f"--out=udpout:127.0.0.1:{port_out}",
            "--daemon",
            "--nowait",
            "--no-state",
            "--default-modules=",
            "--mav20",
        ],
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
        cwd=tmp_path_factory.mktemp("mavproxy_cwd"),
    )
    try:
        yield port_in, port_out
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        log.close()


def uplink_to(port: int, **extra) -> Uplink:
    params = {
        "link": {"connection": f"udpout:127.0.0.1:{port}"},
        "timesync": {"enabled": False},
        **extra,
    }
    return Uplink(config.from_parameters(UplinkParams, params, "test"))


def stream_until(up: Uplink, condition, timeout: float, make=None) -> bool:
    deadline = time.monotonic() + timeout
    i = 0
    while time.monotonic() < deadline:
        up.submit(
            make(i)
            if make
            else TrackEstimate(time.time(), 1, (1, 2, 3), (0, 0, 0), np.eye(6) * 0.01)
        )
        up.poll()
        if condition():
            return True
        i += 1
        time.sleep(0.01)
    return False


def test_messages_arrive_through_mavproxy_intact(router):
    port_in, port_out = router
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6)) * 0.05
    cov = a @ a.T + np.eye(6) * 0.01
    sent = {}

    def make(i: int) -> TrackEstimate:
        e = TrackEstimate(time.time(), 1, (i * 0.5, -2.0, 7.25), (1.5, -0.5, 0.25), cov)
        sent[int(round(e.stamp * 1e9)) // 1000] = e
        return e

    with AutopilotPeer(f"udpin:127.0.0.1:{port_out}") as peer:
        with uplink_to(port_in, messages=["odometry", "vision_speed_estimate"]) as up:
            # MAVProxy needs a moment to start; then our heartbeat reaches the peer,
            # the peer's comes back through MAVProxy and the link is alive.
            assert stream_until(
                up, lambda: up.link.alive() and len(peer.received("ODOMETRY")) >= 10, 15.0, make
            )
        got = peer.received("ODOMETRY")
    ned = covariance_enu_to_ned(cov)
    for odo in got:
        e = sent[odo.time_usec]
        np.testing.assert_allclose(
            [odo.x, odo.y, odo.z], [e.position[1], e.position[0], -e.position[2]], **F32
        )
        np.testing.assert_allclose([odo.vx, odo.vy, odo.vz], [-0.5, 1.5, -0.25], **F32)
        np.testing.assert_allclose(
            from_upper_triangle(odo.pose_covariance)[:3, :3], ned[:3, :3], **F32
        )
        assert (odo.get_srcSystem(), odo.get_srcComponent()) == (1, 197)
    assert up.link.autopilot is not None and up.link.autopilot.name == "px4"


def test_signed_traffic_passes_mavproxy_with_valid_signatures(router):
    port_in, port_out = router
    key = parse_key("router passphrase")
    with AutopilotPeer(f"udpin:127.0.0.1:{port_out}", signing_key=key) as peer:
        up = uplink_to(port_in)
        up = Uplink(up.params, signing_key=key)
        with up:
            assert stream_until(up, lambda: len(peer.received("ODOMETRY")) >= 5, 10.0)
        counters = peer.signing_counters()
    assert counters["bad"] == 0 and counters["good"] >= 5


def test_receiver_restart_mid_stream_and_traffic_resumes(router):
    port_in, port_out = router
    with uplink_to(
        port_in, link={"connection": f"udpout:127.0.0.1:{port_in}", "heartbeat_timeout": 1.5}
    ) as up:
        with AutopilotPeer(f"udpin:127.0.0.1:{port_out}") as first:
            assert stream_until(
                up, lambda: up.link.alive() and len(first.received("ODOMETRY")) >= 5, 15.0
            )
        # Receiver down: heartbeats stop coming back through MAVProxy.
        assert stream_until(up, lambda: not up.link.alive(), 5.0)
        assert up.status()["level"] == 1
        restarted_at = time.time()
        with AutopilotPeer(f"udpin:127.0.0.1:{port_out}") as second:
            assert stream_until(
                up, lambda: up.link.alive() and len(second.received("ODOMETRY")) >= 5, 10.0
            )
            resumed = second.received("ODOMETRY")
        assert up.status()["level"] == 0
    assert all(m.time_usec * 1e-6 >= restarted_at - up.params.max_age for m in resumed)
