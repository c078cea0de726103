"""Cost of the MAVLink uplink per estimate, and a sustained 200 Hz stream, measured in this run.

1. Per-message encode+send cost of ``Uplink.submit`` (frame conversion, covariance
   rotation, safety gates, encoding, UDP send) against pymavlink's own raw
   ``mav.<message>_send`` of the same message with precomputed NED values, to the
   same loopback socket; unsigned and signed. Printed as ratios (ours / raw).
2. A sustained 200 Hz stream of ODOMETRY to a receiver in another process
   (a real pymavlink udpin parser): send lateness against the 5 ms schedule
   (a backlog would show as lateness growing over the run), interval jitter,
   the receiver's count against what was sent and its inter-arrival jitter.

Run: python benchmarks/mavlink_send.py [--quick]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from uav_camera_array import config  # noqa: E402
from uav_camera_array.mavlink import Uplink, UplinkParams  # noqa: E402
from uav_camera_array.mavlink.frames import covariance_enu_to_ned, upper_triangle  # noqa: E402
from uav_camera_array.mavlink.signing import parse_key  # noqa: E402
from uav_camera_array.types import TrackEstimate  # noqa: E402

KEY = parse_key("benchmark passphrase")
RATE = 200.0


class Tick:
    """Monotonic clock that moves 2 ms per read, so the uplink's rate limit never holds."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 0.002
        return self.t


def sink() -> tuple[socket.socket, int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s, s.getsockname()[1]


def covariance() -> np.ndarray:
    a = np.random.default_rng(0).normal(size=(6, 6)) * 0.05
    return a @ a.T + np.eye(6) * 0.01


def raw_sender(port: int, messages: list[str], signed: bool):
    """pymavlink alone, values already in NED and MAVLink layout."""
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=197, dialect="common"
    )
    if signed:
        conn.setup_signing(KEY.secret, sign_outgoing=True, link_id=0)
    m = conn.mav
    cov = covariance_enu_to_ned(covariance())
    pose = [
        float(v)
        for v in upper_triangle(
            np.block([[cov[:3, :3], np.zeros((3, 3))], [np.zeros((3, 3)), np.eye(3) * 10]])
        )
    ]
    twist = [
        float(v)
        for v in upper_triangle(
            np.block([[cov[3:, 3:], np.zeros((3, 3))], [np.zeros((3, 3)), np.eye(3) * 10]])
        )
    ]
    vel9 = [float(v) for v in cov[3:, 3:].ravel()]
    q = [1.0, 0.0, 0.0, 0.0]

    def send() -> None:
        usec = int(time.time() * 1e6)
        for name in messages:
            if name == "odometry":
                m.odometry_send(
                    usec, 1, 1, 2.0, 1.0, -3.0, q, 0.2, 0.1, -0.3, 0, 0, 0, pose, twist, 0, 2, 80
                )
            elif name == "vision_position_estimate":
                m.vision_position_estimate_send(usec, 2.0, 1.0, -3.0, 0, 0, 0, pose, 0)
            elif name == "vision_speed_estimate":
                m.vision_speed_estimate_send(usec, 0.2, 0.1, -0.3, vel9, 0)
            elif name == "gps_input":
                m.gps_input_send(
                    usec,
                    0,
                    0,
                    100000,
                    2400,
                    3,
                    473977419,
                    85455938,
                    500.0,
                    0.1,
                    0.1,
                    0.2,
                    0.1,
                    -0.3,
                    0.1,
                    0.1,
                    0.1,
                    12,
                    0,
                )

    return send, conn


def our_sender(port: int, messages: list[str], signed: bool):
    params = {
        "link": {"connection": f"udpout:127.0.0.1:{port}"},
        "messages": messages,
        "max_rate": 1000.0,
        "max_age": 3600.0,  # one estimate object reused for every call
        "timesync": {"enabled": False},
        "origin": {
            "enabled": True,
            "latitude": 47.3977419,
            "longitude": 8.5455938,
            "height": 500.0,
        },
    }
    up = Uplink(
        config.from_parameters(UplinkParams, params, "benchmark"),
        clock=Tick(),
        signing_key=KEY if signed else None,
    )
    up.start()
    # Built once: the ROS message -> TrackEstimate conversion is the node's, not ours.
    estimate = TrackEstimate(time.time(), 1, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), covariance())

    def send() -> None:
        if up.submit(estimate) != "sent":
            raise RuntimeError("benchmark estimate was not sent: " + repr(up.counters))

    return send, up


def per_call(fns, n: int, repeat: int) -> list[float]:
    """Best-of-``repeat`` mean seconds per call of each fn over ``n`` calls, alternating."""
    best = [np.inf] * len(fns)
    for fn in fns:
        for _ in range(50):
            fn()
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best[i] = min(best[i], (time.perf_counter() - t0) / n)
    return best


def bench_cost(n: int, repeat: int) -> None:
    print("1. encode+send cost per estimate (mean of best run), ours vs pymavlink raw send")
    print(f"   {'messages':44s} {'signed':6s} {'raw us':>8s} {'ours us':>8s} {'ratio':>6s}")
    s, port = sink()
    try:
        for messages in (
            ["odometry"],
            ["vision_position_estimate", "vision_speed_estimate"],
            ["gps_input"],
        ):
            for signed in (False, True):
                raw, conn = raw_sender(port, messages, signed)
                ours, up = our_sender(port, messages, signed)
                t_raw, t_ours = per_call([raw, ours], n, repeat)
                conn.close()
                up.close()
                label = "+".join(messages)
                print(
                    f"   {label:44s} {str(signed):6s} {t_raw * 1e6:8.1f} {t_ours * 1e6:8.1f} {t_ours / t_raw:6.2f}"
                )
    finally:
        s.close()


def receiver(port_queue, result_queue, duration: float) -> None:
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common")
    port_queue.put(conn.port.getsockname()[1])
    arrivals = []
    end = time.monotonic() + duration
    while time.monotonic() < end:
        m = conn.recv_match(type="ODOMETRY", blocking=True, timeout=0.05)
        if m is not None:
            arrivals.append((time.monotonic(), m.time_usec))
    result_queue.put(arrivals)


def bench_stream(seconds: float) -> None:
    print(f"2. sustained {RATE:.0f} Hz ODOMETRY for {seconds:.0f} s to a receiver process")
    ctx = mp.get_context("spawn")
    port_q, result_q = ctx.Queue(), ctx.Queue()
    proc = ctx.Process(target=receiver, args=(port_q, result_q, seconds + 3.0))
    proc.start()
    port = port_q.get(timeout=20)
    params = {
        "link": {"connection": f"udpout:127.0.0.1:{port}"},
        "max_rate": 1000.0,  # the limiter is not what is measured here
        "timesync": {"enabled": False},
    }
    up = Uplink(config.from_parameters(UplinkParams, params, "benchmark"))
    up.start()
    cov = covariance()
    n = int(seconds * RATE)
    lateness = np.zeros(n)
    held: list[int] = []
    send_at = np.zeros(n)
    t0 = time.monotonic() + 0.1
    cpu = 0.0
    for k in range(n):
        due = t0 + k / RATE
        while True:
            remaining = due - time.monotonic()
            if remaining <= 0:
                break
            if remaining > 0.0015:
                time.sleep(remaining - 0.001)
        start = time.monotonic()
        c0 = time.thread_time()
        result = up.submit(
            TrackEstimate(time.time(), 1, (k * 0.01, 0.0, 10.0), (2.0, 0.0, 0.0), cov)
        )
        up.poll()
        cpu += time.thread_time() - c0
        send_at[k] = start
        lateness[k] = start - due
        if result != "sent":
            held.append(k)
    status = up.status()
    up.close()
    arrivals = result_q.get(timeout=seconds + 20)
    proc.join(timeout=10)
    got = len(arrivals)
    sent = up.counters.messages.get("odometry", 0)
    iv = np.diff(send_at) * 1e3
    late = lateness * 1e3
    q = n // 4
    print(
        f"   sent {sent} of {n} scheduled; receiver decoded {got} ({got / max(sent, 1) * 100:.2f} %)"
    )
    print(
        f"   send lateness vs schedule, ms: median {np.median(late):.3f}, p99 {np.percentile(late, 99):.3f}, "
        f"max {late.max():.3f}; first quarter mean {late[:q].mean():.3f}, last quarter mean {late[-q:].mean():.3f}"
    )
    print(
        f"   send interval, ms: mean {iv.mean():.4f} (target {1e3 / RATE:.1f}), std {iv.std():.4f}, "
        f"min {iv.min():.3f}, max {iv.max():.3f}"
    )
    if got > 1:
        ai = np.diff([a for a, _ in arrivals]) * 1e3
        print(
            f"   receiver inter-arrival, ms: mean {ai.mean():.4f}, std {ai.std():.4f}, max {ai.max():.3f}"
        )
    print(
        f"   rate limiter (1 kHz) held {len(held)} estimates that the scheduler delivered < 1 ms after "
        f"the previous one (each replaced by the next, never queued)"
    )
    print(
        f"   sender CPU in submit()+poll(): {cpu / n * 1e6:.1f} us per estimate "
        f"({cpu / seconds * 100:.2f} % of one core)"
    )
    print(
        f"   uplink status: level {status['level']} '{status['message']}', superseded {status['values']['superseded']}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, 3 s stream")
    args = parser.parse_args()
    load = os.getloadavg()
    print(
        f"machine: {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (others' work skews the figures)"
    )
    bench_cost(n=500 if args.quick else 2000, repeat=3 if args.quick else 7)
    bench_stream(3.0 if args.quick else 10.0)


if __name__ == "__main__":
    main()
