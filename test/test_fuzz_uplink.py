"""Random estimates through the uplink to a real pymavlink peer: never a crash, never a NaN on the wire.

Seeded. Positions from centimetres to 1e8 m, velocities to 1e5 m/s, NaN and
infinite components, negative, zero and NaN covariances, stamps in the past,
the future and far behind, clock steps back and forth, every message kind
with and without TIMESYNC. Each submit must return one of its documented
outcomes; every message the peer decodes must be well-formed (no BAD_DATA)
and carry only finite numbers.
"""

from __future__ import annotations

import logging
import math
import time
import warnings

import numpy as np
import pytest

from uav_camera_array import config
from uav_camera_array.mavlink import Uplink, UplinkParams
from uav_camera_array.mavlink.peer import AutopilotPeer
from uav_camera_array.types import TrackEstimate

OUTCOMES = {"sent", "held", "stale", "sigma", "nonfinite", "track", "failed"}
KINDS = (
    "odometry",
    "vision_position_estimate",
    "vision_speed_estimate",
    "att_pos_mocap",
    "gps_input",
)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def wall(self) -> float:
        return 1.7e9 + self.t


def _estimate(rng: np.random.Generator, wall: float) -> TrackEstimate | None:
    kind = int(rng.integers(0, 8))
    pos = rng.normal(0, rng.choice([1, 100, 1e4, 1e8]), 3)
    vel = rng.normal(0, rng.choice([0.1, 10, 1e5]), 3)
    a = rng.normal(size=(6, 6)) * rng.choice([1e-3, 0.1, 10])
    cov = a @ a.T
    if kind == 1:
        pos[rng.integers(0, 3)] = np.nan
    elif kind == 2:
        vel[0] = np.inf
    elif kind == 3:
        cov = -cov
    elif kind == 4:
        cov[:] = 0
    elif kind == 5:
        cov[0, 1] = np.nan
    stamp = wall + float(rng.choice([0, -0.1, -1, 0.05, -1e9]))
    try:
        return TrackEstimate(stamp, int(rng.integers(0, 3)), pos, vel, cov)
    except ValueError:  # refused at construction: never reaches the uplink
        return None


@pytest.mark.parametrize("seed", [1, 2])
def test_uplink_sends_only_finite_well_formed_messages(seed):
    rng = np.random.default_rng(seed)
    outcomes = set()
    with warnings.catch_warnings(), AutopilotPeer() as peer:
        warnings.simplefilter("error", RuntimeWarning)
        logging.disable(logging.WARNING)
        try:
            for _ in range(3):
                picked = rng.choice(KINDS, size=int(rng.integers(1, 4)), replace=False)
                params = {
                    "link": {"connection": f"udpout:127.0.0.1:{peer.port}"},
                    "timesync": {"enabled": bool(rng.random() < 0.5)},
                    "messages": [str(m) for m in picked],
                    "origin": {
                        "enabled": True,
                        "latitude": float(rng.uniform(-89, 89)),
                        "longitude": float(rng.uniform(-179, 179)),
                        "height": float(rng.uniform(-100, 3000)),
                    },
                    "max_rate": float(rng.uniform(1, 200)),
                }
                clock = Clock()
                uplink = Uplink(
                    config.from_parameters(UplinkParams, params, "fuzz"),
                    clock=clock,
                    wall=clock.wall,
                )
                uplink.start()
                for _ in range(120):
                    clock.t += float(rng.choice([0.001, 0.01, 0.03, -0.01, 0.5, 0.0]))
                    est = _estimate(rng, clock.wall())
                    if est is None:
                        continue
                    outcome = uplink.submit(est)
                    assert outcome in OUTCOMES
                    outcomes.add(outcome)
                    uplink.poll()
                for _ in range(5):  # what the rate limit still holds goes out
                    clock.t += 0.1
                    uplink.poll()
                uplink.close()
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline and not peer.received("ODOMETRY"):
                time.sleep(0.01)
            time.sleep(0.1)  # the last datagrams
        finally:
            logging.disable(logging.NOTSET)
        got = peer.received()
    assert {"sent", "nonfinite", "sigma", "stale"} <= outcomes
    assert got and not [m for m in got if m.get_type() == "BAD_DATA"]
    for m in got:
        for field, value in m.to_dict().items():
            for x in value if isinstance(value, list) else [value]:
                assert not (isinstance(x, float) and not math.isfinite(x)), (m.get_type(), field)
