"""The uplink as an autopilot's MAVLink parser sees it (real pymavlink on loopback UDP).

Every test runs a real pymavlink receiver (``AutopilotPeer``, udpin on an
ephemeral port, heartbeating like PX4 or ArduPilot) and decodes what the
uplink sent. Numbers go through float32 on the wire, so equality is checked to
float32 resolution (relative 1e-7, i.e. well below a micrometre at these scales).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from uav_camera_array import config
from uav_camera_array.mavlink import GeodeticOrigin, Uplink, UplinkError, UplinkParams
from uav_camera_array.mavlink.frames import covariance_enu_to_ned, from_upper_triangle
from uav_camera_array.mavlink.peer import AutopilotPeer, mav
from uav_camera_array.types import TrackEstimate

F32 = dict(rtol=2e-7, atol=1e-9)


class FakeClock:
    """Monotonic seconds we advance by hand; ``wall`` is the same clock as Unix time."""

    def __init__(self, start: float = 100.0) -> None:
        self.t = start

    def __call__(self) -> float:
        return self.t

    def wall(self) -> float:
        return 1.7e9 + self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def spd_covariance(seed: int = 0) -> np.ndarray:
    """A full 6x6 SPD covariance with distinct off-diagonal terms (catches index mix-ups)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(6, 6)) * 0.1
    return a @ a.T + np.diag([0.01, 0.02, 0.03, 0.04, 0.05, 0.06])


def estimate(stamp: float, position=(1.0, 2.0, 3.0), velocity=(0.1, 0.2, 0.3), cov=None, track=1):
    return TrackEstimate(stamp, track, position, velocity, spd_covariance() if cov is None else cov)


def make_uplink(peer: AutopilotPeer, clock=None, **overrides) -> Uplink:
    params = {
        "link": {"connection": f"udpout:127.0.0.1:{peer.port}"},
        "timesync": {"enabled": False},
    }
    for key, value in overrides.items():
        params[key] = value
    kwargs = {"clock": clock, "wall": clock.wall} if clock is not None else {}
    return Uplink(config.from_parameters(UplinkParams, params, "test"), **kwargs)


def run_until(uplink: Uplink, condition, timeout: float = 3.0, est_factory=None) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if est_factory is not None:
            uplink.submit(est_factory())
        uplink.poll()
        if condition():
            return True
        time.sleep(0.005)
    return False


@pytest.fixture
def peer():
    with AutopilotPeer() as p:
        yield p


def test_odometry_carries_ned_position_velocity_and_rotated_covariance(peer):
    cov = spd_covariance()
    stamp = time.time()
    with make_uplink(peer, max_sigma=10.0) as up:
        assert up.submit(estimate(stamp, cov=cov)) == "sent"
        (odo,) = peer.wait_for("ODOMETRY")
    assert odo.time_usec == int(round(stamp * 1e9)) // 1000
    assert (odo.frame_id, odo.child_frame_id) == (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_NED)
    np.testing.assert_allclose([odo.x, odo.y, odo.z], [2.0, 1.0, -3.0], **F32)  # north, east, down
    np.testing.assert_allclose([odo.vx, odo.vy, odo.vz], [0.2, 0.1, -0.3], **F32)
    assert list(odo.q) == [1.0, 0.0, 0.0, 0.0]
    ned = covariance_enu_to_ned(cov)
    pose = from_upper_triangle(odo.pose_covariance)
    twist = from_upper_triangle(odo.velocity_covariance)
    np.testing.assert_allclose(pose[:3, :3], ned[:3, :3], **F32)
    np.testing.assert_allclose(twist[:3, :3], ned[3:, 3:], **F32)
    np.testing.assert_allclose(np.diag(pose)[3:], [10.0] * 3)  # attitude_variance: unmeasured
    assert odo.estimator_type == mav.MAV_ESTIMATOR_TYPE_VISION
    sigma = np.sqrt(np.trace(cov[:3, :3]) / 3.0)
    assert odo.quality == round(100 * (1 - sigma / 10.0))
    assert odo.reset_counter == 0


def test_covariance_triangle_is_row_major_upper_right_as_the_spec_says(peer):
    # Only P[north, down] (NED) non-zero besides the diagonal: in the 21-element
    # layout row 0 is (0,0)..(0,5), so (0,2) is index 2 and (2,2) index 11.
    cov = np.diag([0.04, 0.09, 0.16, 0.01, 0.01, 0.01])
    cov[1, 2] = cov[2, 1] = 0.05  # ENU north-up = NED north-(-down)
    with make_uplink(peer) as up:
        up.submit(estimate(time.time(), cov=cov))
        (odo,) = peer.wait_for("ODOMETRY")
    tri = np.array(odo.pose_covariance)
    np.testing.assert_allclose(tri[[0, 6, 11]], [0.09, 0.04, 0.16], **F32)
    np.testing.assert_allclose(tri[2], -0.05, **F32)
    assert np.count_nonzero(tri[[1, 3, 4, 5, 7, 8, 9, 10, 12, 13, 14]]) == 0


def test_vision_position_and_speed_estimates_carry_ned_and_covariances(peer):
    cov = spd_covariance(1)
    stamp = time.time()
    with make_uplink(
        peer, messages=["vision_position_estimate", "vision_speed_estimate"], max_sigma=10.0
    ) as up:
        up.submit(estimate(stamp, cov=cov))
        (vpe,) = peer.wait_for("VISION_POSITION_ESTIMATE")
        (vse,) = peer.wait_for("VISION_SPEED_ESTIMATE")
    ned = covariance_enu_to_ned(cov)
    assert vpe.usec == vse.usec == int(round(stamp * 1e9)) // 1000
    np.testing.assert_allclose([vpe.x, vpe.y, vpe.z], [2.0, 1.0, -3.0], **F32)
    assert (vpe.roll, vpe.pitch, vpe.yaw) == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(from_upper_triangle(vpe.covariance)[:3, :3], ned[:3, :3], **F32)
    np.testing.assert_allclose([vse.x, vse.y, vse.z], [0.2, 0.1, -0.3], **F32)
    np.testing.assert_allclose(np.reshape(vse.covariance, (3, 3)), ned[3:, 3:], **F32)


def test_att_pos_mocap_carries_ned_position(peer):
    with make_uplink(peer, messages=["att_pos_mocap"], max_sigma=10.0) as up:
        up.submit(estimate(time.time()))
        (m,) = peer.wait_for("ATT_POS_MOCAP")
    np.testing.assert_allclose([m.x, m.y, m.z], [2.0, 1.0, -3.0], **F32)
    assert list(m.q) == [1.0, 0.0, 0.0, 0.0]
    ned = covariance_enu_to_ned(spd_covariance())
    np.testing.assert_allclose(from_upper_triangle(m.covariance)[:3, :3], ned[:3, :3], **F32)


def test_gps_input_is_geodetic_from_the_origin_with_accuracies_from_covariance(peer):
    origin = {
        "enabled": True,
        "latitude": 55.0,
        "longitude": 5.0,
        "height": 200.0,
        "geoid_separation": 40.0,
    }
    gps = {"fix_type": 6, "satellites_visible": 20, "ignore_flags": 4, "uere": 2.0, "gps_id": 1}
    cov = np.diag([0.04, 0.09, 0.16, 0.01, 0.04, 0.09])
    pos_enu = (812.5, -433.25, 61.0)
    stamp = time.time()
    with make_uplink(peer, messages=["gps_input"], origin=origin, gps_input=gps) as up:
        up.submit(estimate(stamp, position=pos_enu, velocity=(3.0, 4.0, -1.0), cov=cov))
        (g,) = peer.wait_for("GPS_INPUT")
    ref = GeodeticOrigin(55.0, 5.0, 200.0)
    lat, lon, h = ref.enu_to_geodetic(np.array(pos_enu))
    assert abs(g.lat - lat * 1e7) <= 0.5 and abs(g.lon - lon * 1e7) <= 0.5  # degE7 rounding
    assert g.alt == pytest.approx(h - 40.0, abs=1e-4)  # MSL = ellipsoidal - N (float32 of ~221 m)
    # Back to ENU from the decoded integers: within the 1.1 cm of a 1e-7 degree step.
    back = ref.geodetic_to_enu(g.lat / 1e7, g.lon / 1e7, g.alt + 40.0)
    np.testing.assert_allclose(back, pos_enu, atol=0.011)
    vn_ve_vd = ref.velocity_enu_to_ned_at([3.0, 4.0, -1.0], lat, lon)
    np.testing.assert_allclose([g.vn, g.ve, g.vd], vn_ve_vd, rtol=1e-6)
    assert abs(g.vn - 4.0) < 2e-3 and abs(g.ve - 3.0) < 2e-3  # 1 km from origin: ~0.01 deg of turn
    assert g.horiz_accuracy == pytest.approx(np.sqrt(0.04 + 0.09), rel=1e-6)
    assert g.vert_accuracy == pytest.approx(0.4, rel=1e-6)
    assert g.speed_accuracy == pytest.approx(np.sqrt(0.14), rel=1e-6)
    assert g.hdop == pytest.approx(np.sqrt(0.13) / 2.0, rel=1e-6)
    assert (g.fix_type, g.satellites_visible, g.ignore_flags, g.gps_id, g.yaw) == (6, 20, 4, 1, 0)
    gps_seconds = stamp - 315964800 + 18
    assert g.time_week == int(gps_seconds // 604800)
    assert abs(g.time_week_ms - (gps_seconds % 604800) * 1000) <= 1


def test_set_gps_global_origin_goes_to_the_autopilot_once_it_is_heard(peer):
    origin = {"enabled": True, "latitude": 47.3977419, "longitude": 8.5455938, "height": 535.0}
    with make_uplink(peer, origin=origin) as up:
        assert run_until(up, lambda: peer.counts["SET_GPS_GLOBAL_ORIGIN"] >= 1)
        run_until(up, lambda: False, timeout=0.3)
    (o,) = peer.received("SET_GPS_GLOBAL_ORIGIN")
    assert (o.target_system, o.latitude, o.longitude, o.altitude) == (
        1,
        473977419,
        85455938,
        535000,
    )


def test_heartbeat_says_onboard_controller_with_configured_ids(peer):
    with make_uplink(
        peer, link={"connection": f"udpout:127.0.0.1:{peer.port}", "source_system": 7}
    ) as up:
        hb = peer.wait_for("HEARTBEAT")[0]
        assert run_until(up, lambda: up.link.alive())
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (
        7,
        mav.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
    )
    assert up.link.autopilot.name == "px4"


def test_ardupilot_heartbeat_selects_the_frames_its_odometry_handler_accepts():
    with AutopilotPeer(autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA) as peer, make_uplink(peer) as up:
        assert run_until(up, lambda: up.link.alive())
        up.submit(estimate(time.time()))
        (odo,) = peer.wait_for("ODOMETRY")
    # GCS_MAVLINK::handle_odometry returns early unless LOCAL_FRD / BODY_FRD.
    assert (odo.frame_id, odo.child_frame_id) == (mav.MAV_FRAME_LOCAL_FRD, mav.MAV_FRAME_BODY_FRD)
    np.testing.assert_allclose([odo.vx, odo.vy, odo.vz], [0.2, 0.1, -0.3], **F32)  # q = identity


def test_rate_limit_sends_at_most_max_rate_and_always_the_newest(peer):
    clock = FakeClock()
    # Binary-exact steps (1/256 s) so the 1/16 s interval is hit exactly, not by rounding.
    with make_uplink(peer, clock=clock, max_rate=16.0) as up:
        for i in range(256):  # 256 Hz for one second
            up.submit(estimate(clock.wall(), position=(float(i), 0.0, 0.0)))
            up.poll()
            clock.advance(1 / 256)
        sent = up.counters.sent
        got = peer.wait_for("ODOMETRY", count=sent)
    assert sent == 16  # one every 1/16 s over 1 s
    assert len(got) == sent
    assert up.counters.superseded + up.counters.sent + int(up.pending) == 256
    usec = np.array([m.time_usec for m in got], dtype=np.int64)
    assert np.min(np.diff(usec)) >= 62500 - 1  # 1/16 s, to the microsecond rounding
    assert [m.y for m in got] == [float(i) for i in range(0, 256, 16)]  # ENU x -> NED y: newest


def test_stale_estimates_are_dropped_and_counted(peer):
    clock = FakeClock()
    with make_uplink(peer, clock=clock, max_age=0.1) as up:
        assert up.submit(estimate(clock.wall() - 0.5)) == "stale"
        assert up.submit(estimate(clock.wall() + 0.5)) == "stale"  # clocks disagree
        assert up.submit(estimate(clock.wall() - 0.05)) == "sent"
        peer.wait_for("ODOMETRY")
        time.sleep(0.05)
        assert up.status()["values"]["dropped_stale"] == "2"
    assert len(peer.received("ODOMETRY")) == 1


def test_held_estimate_that_goes_stale_is_not_sent(peer):
    clock = FakeClock()
    with make_uplink(peer, clock=clock, max_rate=1.0, max_age=0.2) as up:
        assert up.submit(estimate(clock.wall())) == "sent"
        clock.advance(0.1)
        assert up.submit(estimate(clock.wall())) == "held"
        clock.advance(0.95)  # rate allows again, but the held one is 0.95 s old
        up.poll()
        assert up.counters.dropped_stale == 1
    assert len(peer.wait_for("ODOMETRY", count=2, timeout=0.3)) == 1


def test_estimates_with_sigma_above_the_limit_are_dropped(peer):
    with make_uplink(peer, max_sigma=0.5) as up:
        wide = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])  # sigma 1 m
        assert up.submit(estimate(time.time(), cov=wide)) == "sigma"
        assert up.counters.dropped_sigma == 1
        assert up.submit(estimate(time.time(), cov=wide * 0.01)) == "sent"
        peer.wait_for("ODOMETRY")


@pytest.mark.parametrize(
    "position, cov_scale",
    [
        ((np.nan, 0.0, 0.0), 1.0),
        ((0.0, np.inf, 0.0), 1.0),
        ((0.0, 0.0, 1e39), 1.0),
        ((0.0, 0.0, 0.0), np.nan),
    ],
    ids=["nan-position", "inf-position", "float32-overflow", "nan-covariance"],
)
def test_non_finite_values_are_never_sent(peer, position, cov_scale):
    with make_uplink(peer, max_sigma=1e40) as up:
        assert (
            up.submit(estimate(time.time(), position=position, cov=spd_covariance() * cov_scale))
            == "nonfinite"
        )
        up.submit(estimate(time.time()))
        (odo,) = peer.wait_for("ODOMETRY")
    values = [
        odo.x,
        odo.y,
        odo.z,
        odo.vx,
        odo.vy,
        odo.vz,
        *odo.pose_covariance,
        *odo.velocity_covariance,
    ]
    assert np.all(np.isfinite(values))
    assert up.counters.dropped_nonfinite == 1


def test_pose_only_input_marks_velocity_unknown(peer):
    origin = {"enabled": True, "latitude": 55.0, "longitude": 5.0, "height": 200.0}
    messages = ["odometry", "vision_position_estimate", "vision_speed_estimate", "gps_input"]
    with make_uplink(
        peer, messages=messages, origin=origin, send_velocity=False, input_topic="/uav/pose_cov"
    ) as up:
        up.submit(estimate(time.time(), velocity=(0.0, 0.0, 0.0)))
        (odo,) = peer.wait_for("ODOMETRY")
        (gps,) = peer.wait_for("GPS_INPUT")
        peer.wait_for("VISION_POSITION_ESTIMATE")
    assert np.array(odo.velocity_covariance)[[0, 6, 11]].min() >= 1e6  # (1000 m/s)^2: unknown
    ignored = mav.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ | mav.GPS_INPUT_IGNORE_FLAG_VEL_VERT
    assert gps.ignore_flags & ignored == ignored
    assert peer.received("VISION_SPEED_ESTIMATE") == []


def test_zero_covariance_is_floored_not_sent_as_perfect(peer):
    with make_uplink(peer, min_position_sigma=0.02, min_velocity_sigma=0.1) as up:
        up.submit(estimate(time.time(), cov=np.zeros((6, 6))))
        (odo,) = peer.wait_for("ODOMETRY")
    np.testing.assert_allclose(np.array(odo.pose_covariance)[[0, 6, 11]], 0.02**2, **F32)
    np.testing.assert_allclose(np.array(odo.velocity_covariance)[[0, 6, 11]], 0.1**2, **F32)


def test_track_switch_increments_reset_counter_and_track_filter_drops_others(peer):
    with make_uplink(peer, max_rate=1000.0) as up:
        up.submit(estimate(time.time(), track=1))
        time.sleep(0.002)
        up.submit(estimate(time.time(), track=2))
        got = peer.wait_for("ODOMETRY", count=2)
    assert [m.reset_counter for m in got] == [0, 1]
    with make_uplink(peer, track_id=5) as up:
        assert up.submit(estimate(time.time(), track=4)) == "track"
        assert up.counters.dropped_track == 1


def test_timesync_puts_estimates_on_the_autopilot_clock(peer):
    params = {"timesync": {"enabled": True, "interval": 0.05, "max_rtt": 0.05}}
    up = Uplink(
        config.from_parameters(
            UplinkParams, {"link": {"connection": f"udpout:127.0.0.1:{peer.port}"}, **params}
        )
    )
    with up:
        assert run_until(up, lambda: up.timesync.converged, timeout=3.0)
        stamp = time.time()
        boot_at_stamp_us = peer.boot_ns() / 1000.0
        up.submit(estimate(stamp))
        (odo,) = peer.wait_for("ODOMETRY")
    # The peer's clock is ns since it started (like an autopilot's boot time), Unix
    # time is ~1.7e18 ns ahead: the stamp must land on the peer's clock, within the
    # round trip (bounded by max_rtt) plus the few ms between the two reads above.
    assert abs(odo.time_usec - boot_at_stamp_us) < 50_000 + 5_000
    assert up.status()["values"]["timesync_converged"] == "true"


def test_status_reports_link_state_and_counts(peer):
    with make_uplink(peer) as up:
        assert up.status()["level"] in (1, 2)  # nothing heard yet
        assert run_until(up, lambda: up.link.alive(), est_factory=lambda: estimate(time.time()))
        st = up.status()
    assert st["level"] == 0 and st["message"].startswith("sending to px4")
    assert all(isinstance(v, str) for v in st["values"].values())
    assert int(st["values"]["estimates_sent"]) >= 1
    assert st["values"]["autopilot_system"] == "1"


def test_parameters_that_do_not_fit_together_are_refused():
    with pytest.raises(UplinkError, match="gps_input needs a WGS-84 origin"):
        UplinkParams(messages=("gps_input",))
    with pytest.raises(config.ConfigError, match="test: .*gps_input needs a WGS-84 origin"):
        config.from_parameters(UplinkParams, {"messages": ["gps_input"]}, "test")
    with pytest.raises(config.ConfigError, match="messages: unknown message 'gps'"):
        config.from_parameters(UplinkParams, {"messages": ["gps"]}, "test")
    with pytest.raises(
        config.ConfigError, match="send_velocity: must be false for pose-only input"
    ):
        config.from_parameters(UplinkParams, {"input_topic": "/uav/pose_cov"}, "test")
    with pytest.raises(config.ConfigError, match="link.connection"):
        config.from_parameters(UplinkParams, {"link": {"connection": "udpout:localhost"}}, "test")


def test_an_unreadable_signing_key_file_names_the_parameter(tmp_path):
    """A passphrase written into key_file itself (instead of a file holding it) is read
    as a path; the error says which parameter holds it, one line."""
    from uav_camera_array.mavlink.signing import SigningError

    params = config.from_parameters(
        UplinkParams, {"signing": {"key_file": str(tmp_path / "my passphrase")}}, "test"
    )
    with pytest.raises(SigningError, match=r"^signing\.key_file: .*my passphrase: cannot read"):
        Uplink(params)
