"""The uplink: track estimates in, MAVLink position/velocity to the autopilot out.

:class:`Uplink` is everything the ``mavlink_uplink`` node and the ``uplink``
command do; the node only converts ROS messages to :class:`TrackEstimate` and
publishes :meth:`Uplink.status` on ``/diagnostics``::

    uplink = Uplink.from_parameters(params)     # the node's ROS parameters
    uplink.start()
    uplink.submit(estimate)                     # each /uav/odom message
    uplink.poll()                               # from a timer, >= 20 Hz
    status = uplink.status()                    # diagnostics dict

What goes out, per ``messages``: ODOMETRY (PX4's preferred external-vision
input), VISION_POSITION_ESTIMATE and VISION_SPEED_ESTIMATE (ArduPilot
ExternalNav, PX4), ATT_POS_MOCAP, GPS_INPUT (geodetic position from the
configured WGS-84 origin). Positions and velocities are converted from the ROS
``map`` frame (ENU) to MAVLink local NED, covariances rotated with them.

Frame ids of ODOMETRY follow what each autopilot's receiver accepts:
PX4's ``MavlinkReceiver::handle_message_odometry`` takes pose in
MAV_FRAME_LOCAL_NED and velocity in MAV_FRAME_LOCAL_NED (child_frame_id);
ArduPilot's ``GCS_MAVLINK::handle_odometry`` drops anything but frame_id
MAV_FRAME_LOCAL_FRD with child_frame_id MAV_FRAME_BODY_FRD and rotates the
velocity by ``q``. We measure no attitude, so ``q`` is the identity with a
large attitude variance and body FRD velocity equals NED velocity. The
autopilot must therefore not take yaw from external vision (PX4: clear bit 3 of
EKF2_EV_CTRL; ArduPilot: EK3_SRC1_YAW other than ExternalNav).

Safety: nothing non-finite is ever sent; an estimate older than ``max_age``
(by the estimate stamp against ``wall()``), with a position sigma above
``max_sigma`` or from another track than ``track_id`` is dropped and counted;
estimates go out at most at ``max_rate`` (a faster one waits as the single
pending estimate and is replaced by newer ones, so there is never a backlog).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import config
from ..config import param
from ..errors import UserError
from ..types import TrackEstimate
from .frames import TRIU6_DIAGONAL, state_enu_to_ned
from .geodesy import GeodeticOrigin
from .link import Link, LinkParams, mavlink2
from .signing import SigningError, SigningKey, load_key
from .timesync import TimeSync, TimesyncParams

log = logging.getLogger(__name__)
mav = mavlink2

NODE_NAME = "mavlink_uplink"
MESSAGES = (
    "odometry",
    "vision_position_estimate",
    "vision_speed_estimate",
    "att_pos_mocap",
    "gps_input",
)
ESTIMATOR_TYPES = {
    "naive": mav.MAV_ESTIMATOR_TYPE_NAIVE,
    "vision": mav.MAV_ESTIMATOR_TYPE_VISION,
    "vio": mav.MAV_ESTIMATOR_TYPE_VIO,
    "mocap": mav.MAV_ESTIMATOR_TYPE_MOCAP,
}
# GPS epoch 1980-01-06T00:00:00Z as Unix time; GPS time = UTC + leap seconds.
GPS_EPOCH_UNIX = 315964800
SECONDS_PER_WEEK = 604800
_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)
_FLOAT32_MAX = float(np.finfo(np.float32).max)
# Variance standing for "not measured" where MAVLink offers only NaN for that and we
# never send NaN: (1000 m/s)^2 makes any estimator ignore the value beside it.
UNKNOWN_VARIANCE = 1.0e6
_DIAG6 = np.arange(6)
_TRIU6 = np.triu_indices(6)  # the spec's row-major upper-right triangle (frames.upper_triangle)


class UplinkError(UserError, ValueError):
    """Uplink parameters do not fit together; the message names the parameter."""


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class SigningParams:
    """MAVLink 2 signing (``signing.*``)."""

    key_file: str = param(
        "",
        "file holding the 32-byte key as 64 hex digits, or a passphrase hashed with SHA-256 as "
        "MAVProxy's 'signing setup' does; empty = no signing",
    )
    link_id: int = param(0, "MAVLink 2 signing link id of this connection", min=0, max=255)
    refuse_unsigned: bool = param(
        False, "drop unsigned incoming messages (RADIO_STATUS excepted, radios cannot sign)"
    )


@dataclass(frozen=True)
class OriginParams:
    """WGS-84 point of the ENU ``map`` origin (``origin.*``)."""

    enabled: bool = param(
        False, "an origin is configured: send SET_GPS_GLOBAL_ORIGIN, allow gps_input"
    )
    latitude: float = param(0.0, "origin latitude, degrees (WGS-84)", min=-90.0, max=90.0)
    longitude: float = param(0.0, "origin longitude, degrees (WGS-84)", min=-180.0, max=180.0)
    height: float = param(0.0, "origin ellipsoidal height above WGS-84, m")
    geoid_separation: float = param(
        0.0,
        "geoid height N at the origin, m: MSL altitude = ellipsoidal height - N (MAVLink wants MSL)",
    )
    send_global_origin: bool = param(
        True, "send SET_GPS_GLOBAL_ORIGIN whenever the autopilot is (re)found"
    )


@dataclass(frozen=True)
class GpsInputParams:
    """GPS_INPUT fields we cannot measure (``gps_input.*``)."""

    gps_id: int = param(0, "GPS instance id on the autopilot", min=0, max=255)
    fix_type: int = param(3, "GPS_FIX_TYPE to report (3 = 3D fix, 6 = RTK fixed)", min=0, max=8)
    satellites_visible: int = param(12, "satellite count to report", min=0, max=255)
    ignore_flags: int = param(
        0, "GPS_INPUT_IGNORE_FLAGS bitmask of fields the autopilot should ignore", min=0, max=255
    )
    uere: float = param(
        1.0, "m of range error per unit of DOP: hdop = horizontal accuracy / uere", min=0.001
    )
    leap_seconds: int = param(
        18, "GPS - UTC leap seconds for time_week / time_week_ms", min=0, max=100
    )


@dataclass(frozen=True)
class OdometryParams:
    """ODOMETRY specifics (``odometry.*``)."""

    frames: str = param(
        "auto",
        "frame ids: px4 (LOCAL_NED / LOCAL_NED), ardupilot (LOCAL_FRD / BODY_FRD), auto = by the "
        "autopilot's heartbeat (px4 until one is heard)",
        choices=("auto", "px4", "ardupilot"),
    )
    estimator_type: str = param(
        "vision",
        "MAV_ESTIMATOR_TYPE to report (PX4 fuses naive/vision/vio as external vision)",
        choices=tuple(ESTIMATOR_TYPES),
    )


@dataclass(frozen=True)
class UplinkParams:
    """Every parameter of node ``mavlink_uplink`` (config/mavlink_uplink.yaml)."""

    link: LinkParams = param(LinkParams(), "connection to the autopilot")
    messages: tuple[str, ...] = param(
        ["odometry"], f"what to send per estimate, any of: {', '.join(MESSAGES)}"
    )
    max_rate: float = param(30.0, "Hz: estimates are sent at most this often", min=0.1, max=1000.0)
    heartbeat_rate: float = param(1.0, "Hz of our own HEARTBEAT", min=0.1, max=50.0)
    max_age: float = param(
        0.25, "s: estimates older than this (stamp vs now) are dropped", min=0.001
    )
    max_sigma: float = param(
        1.0, "m: estimates with a larger 1-sigma position error are dropped", min=0.0
    )
    min_position_sigma: float = param(
        0.01, "m: floor on the sent position standard deviations", min=0.0
    )
    min_velocity_sigma: float = param(
        0.05, "m/s: floor on the sent velocity standard deviations", min=0.0
    )
    attitude_variance: float = param(
        10.0, "rad^2 sent as the variance of the (unmeasured, identity) attitude", min=0.0
    )
    send_velocity: bool = param(
        True, "send velocity (false for pose-only input: speed messages skipped)"
    )
    track_id: int = param(-1, "only this track id goes out; -1 = any", min=-1)
    input_topic: str = param(
        "/uav/odom", "ROS node only: nav_msgs/Odometry (or /uav/pose_cov) to subscribe"
    )
    poll_rate: float = param(
        50.0, "ROS node only: Hz of the timer that calls poll()", min=1.0, max=1000.0
    )
    odometry: OdometryParams = param(OdometryParams(), "ODOMETRY options")
    origin: OriginParams = param(OriginParams(), "WGS-84 origin of the map frame")
    gps_input: GpsInputParams = param(GpsInputParams(), "GPS_INPUT options")
    signing: SigningParams = param(SigningParams(), "MAVLink 2 signing")
    timesync: TimesyncParams = param(TimesyncParams(), "TIMESYNC with the autopilot")

    def __post_init__(self) -> None:
        if not self.messages:
            raise UplinkError("messages: empty; choose at least one of " + ", ".join(MESSAGES))
        for name in self.messages:
            if name not in MESSAGES:
                raise UplinkError(
                    f"messages: unknown message {name!r} (known: {', '.join(MESSAGES)})"
                )
        if self.send_velocity and self.input_topic.rstrip("/").endswith("pose_cov"):
            # A pose carries no velocity: sending its zeros with a small variance
            # would tell the autopilot it is standing still.
            raise UplinkError(
                f"send_velocity: must be false for pose-only input (input_topic {self.input_topic})"
            )
        if "gps_input" in self.messages and not self.origin.enabled:
            raise UplinkError("messages: gps_input needs a WGS-84 origin (origin.enabled: true)")


# --------------------------------------------------------------------------- the uplink


@dataclass
class Counters:
    """What happened to the estimates handed to :meth:`Uplink.submit`."""

    received: int = 0
    sent: int = 0
    dropped_stale: int = 0
    dropped_sigma: int = 0
    dropped_nonfinite: int = 0
    dropped_track: int = 0
    superseded: int = 0  # held by the rate limit, then replaced by a newer estimate
    send_failed: int = 0
    messages: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class _Prepared:
    """One estimate converted to MAVLink units and frames, validated finite."""

    stamp: float
    track_id: int
    sigma: float
    pos_ned: tuple[float, float, float]
    vel_ned: tuple[float, float, float]
    pose_cov: tuple[float, ...]  # 21
    vel_cov21: tuple[float, ...]  # 21
    vel_cov9: tuple[float, ...]  # 9
    cov_ned: np.ndarray  # 6x6 with floors applied


class Uplink:
    """Sends track estimates to an autopilot; see the module docstring.

    ``clock``: monotonic seconds (rates, time-outs). ``wall``: seconds in the clock of
    the estimate stamps (ROS time in the node, Unix time by default); it stamps
    TIMESYNC and signing and measures estimate age. Raises :class:`UplinkError`
    or :class:`~uav_camera_array.mavlink.signing.SigningError` for unusable
    parameters; after construction no method raises on link trouble.
    """

    def __init__(
        self,
        params: UplinkParams,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        signing_key: SigningKey | None = None,
    ) -> None:
        self.params = params
        self._clock = clock
        self._wall = wall
        if signing_key is None and params.signing.key_file:
            try:
                signing_key = load_key(params.signing.key_file)
            except SigningError as exc:
                # Name the parameter: a passphrase put in key_file itself reads as a path.
                raise SigningError(f"signing.key_file: {exc}") from None
        self._key_fingerprint = signing_key.fingerprint if signing_key else ""
        self.link = Link(
            params.link,
            signing_key=signing_key,
            link_id=params.signing.link_id,
            refuse_unsigned=params.signing.refuse_unsigned,
            clock=clock,
            wall=wall,
        )
        o = params.origin
        self.origin = GeodeticOrigin(o.latitude, o.longitude, o.height) if o.enabled else None
        self.timesync = TimeSync(params.timesync)
        self.counters = Counters()
        self._messages = tuple(dict.fromkeys(params.messages))
        self._floors = (
            np.array([params.min_position_sigma] * 3 + [params.min_velocity_sigma] * 3) ** 2
        )
        # Attitude (pose) and angular-rate (twist) blocks: unmeasured, large variance.
        self._pose_template = np.zeros((6, 6))
        self._pose_template[3:, 3:] = np.eye(3) * params.attitude_variance
        self._min_interval = 1.0 / params.max_rate
        self._hb_interval = 1.0 / params.heartbeat_rate
        self._last_send: float | None = None
        self._last_heartbeat_sent: float | None = None
        self._pending: _Prepared | None = None
        self._reset_counter = 0
        self._last_track: int | None = None
        self._origin_sent_for: int | None = None  # Link.opens count the origin was sent on
        self._last_autopilot: tuple[int, int] | None = None
        self._started = False
        self._was_alive = False

    @classmethod
    def from_parameters(
        cls,
        params: Mapping[str, Any] | None,
        source: str = NODE_NAME,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> Uplink:
        """Build from a (nested or dotted) parameter mapping, as the node declares them.

        Raises :class:`~uav_camera_array.config.ConfigError` naming ``source`` and the
        parameter, or :class:`~uav_camera_array.mavlink.signing.SigningError` for a bad
        key file.
        """
        return cls(config.from_parameters(UplinkParams, params, source), clock=clock, wall=wall)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Open the link and send the first HEARTBEAT. Never raises (a failed open retries)."""
        self._started = True
        self.link.open()
        self._heartbeat(self._clock())

    def close(self) -> None:
        """Close the link; never raises."""
        self.link.close()

    def __enter__(self) -> Uplink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ estimates

    def submit(self, estimate: TrackEstimate) -> str:
        """Offer one estimate; returns what became of it.

        ``"sent"``; ``"held"`` (rate limit: goes out from :meth:`poll` unless a newer one
        replaces it); ``"stale"``, ``"sigma"``, ``"nonfinite"``, ``"track"`` (dropped and
        counted); ``"failed"`` (the link could not send). Never raises on link trouble.
        """
        c = self.counters
        c.received += 1
        if self.params.track_id >= 0 and estimate.track_id != self.params.track_id:
            c.dropped_track += 1
            return "track"
        prepared = self._prepare(estimate)
        if prepared is None:
            c.dropped_nonfinite += 1
            return "nonfinite"
        if prepared.sigma > self.params.max_sigma:
            c.dropped_sigma += 1
            return "sigma"
        if not self._fresh(prepared.stamp):
            c.dropped_stale += 1
            return "stale"
        now = self._clock()
        if self._last_send is not None and now - self._last_send < self._min_interval:
            if self._pending is not None:
                c.superseded += 1
            self._pending = prepared
            return "held"
        if self._pending is not None:
            c.superseded += 1
            self._pending = None
        return self._send_estimate(prepared, now)

    def poll(self) -> int:
        """Service the link, HEARTBEAT, TIMESYNC, origin and a held estimate.

        Call it often (the node's timer, >= 20 Hz). Returns how many messages went out.
        Never raises on link trouble.
        """
        if not self._started:
            self.start()
        now = self._clock()
        before = sum(self.counters.messages.values())
        for msg in self.link.poll():
            self._on_message(msg)
        ap = self.link.autopilot
        key = (ap.system, ap.component) if ap else None
        if key != self._last_autopilot:
            self._last_autopilot = key
            self.timesync.reset()
        alive = self.link.is_open and self.link.alive(now)
        # Announce ourselves at once when the autopilot appears: on udpin it is the
        # first moment we know where to send.
        if (
            self._last_heartbeat_sent is None
            or now - self._last_heartbeat_sent >= self._hb_interval
            or (alive and not self._was_alive)
        ):
            self._heartbeat(now)
        self._was_alive = alive
        if alive:
            if self.timesync.request_due(now):
                tc1, ts1 = self.timesync.make_request(self._wall_ns())
                self._send("timesync", mav.MAVLink_timesync_message(tc1, ts1))
            self._maybe_send_origin()
        if self._pending is not None and (
            self._last_send is None or now - self._last_send >= self._min_interval
        ):
            pending, self._pending = self._pending, None
            if self._fresh(pending.stamp):
                self._send_estimate(pending, now)
            else:
                self.counters.dropped_stale += 1
        return sum(self.counters.messages.values()) - before

    def flush(self, timeout: float = 0.5) -> None:
        """Poll until the estimate held by the rate limit went out (or ``timeout`` s passed)."""
        deadline = self._clock() + timeout
        while self._pending is not None and self._clock() < deadline:
            self.poll()
            time.sleep(min(self._min_interval / 4.0, 0.005))

    @property
    def pending(self) -> bool:
        """An estimate is waiting for the rate limit."""
        return self._pending is not None

    # ------------------------------------------------------------------ status

    def status(self) -> dict[str, Any]:
        """Diagnostics: ``{"name", "hardware_id", "level", "message", "values"}``.

        ``level`` follows diagnostic_msgs/DiagnosticStatus: 0 OK (autopilot heard,
        estimates going out), 1 WARN (link up but no autopilot heartbeat, or no
        estimate sent in the last second), 2 ERROR (connection down). ``values`` maps
        str to str; the signing key appears only as a fingerprint.
        """
        now = self._clock()
        link = self.link
        c = self.counters
        ap = link.autopilot
        alive = link.alive(now)
        recent = self._last_send is not None and now - self._last_send <= 1.0
        if not link.is_open:
            level, message = 2, f"connection down: {link.last_error or 'not open'}"
        elif not alive:
            level, message = (
                1,
                "no autopilot heartbeat" + (f" ({link.last_error})" if link.last_error else ""),
            )
        elif not recent:
            level, message = 1, "autopilot connected, no estimate sent in the last second"
        else:
            level, message = 0, f"sending to {ap.name if ap else 'autopilot'}"
        values: dict[str, Any] = {
            "connection": self.params.link.connection,
            "link_open": link.is_open,
            "link_alive": alive,
            "autopilot": ap.name if ap else "",
            "autopilot_system": ap.system if ap else "",
            "autopilot_component": ap.component if ap else "",
            "heartbeat_age": f"{now - link.last_heartbeat:.2f}"
            if link.last_heartbeat is not None
            else "",
            "messages": ",".join(self._messages),
            "odometry_frames": self._odometry_convention(),
            "estimates_received": c.received,
            "estimates_sent": c.sent,
            "dropped_stale": c.dropped_stale,
            "dropped_sigma": c.dropped_sigma,
            "dropped_nonfinite": c.dropped_nonfinite,
            "dropped_track": c.dropped_track,
            "superseded": c.superseded,
            "send_failed": c.send_failed,
            "last_sent_age": f"{now - self._last_send:.3f}" if self._last_send is not None else "",
            "reset_counter": self._reset_counter,
            "link_faults": link.faults,
            "reconnects": link.reconnects,
            "last_error": link.last_error,
            "timesync_converged": self.timesync.converged,
            "timesync_offset_ns": self.timesync.offset_ns,
            "timesync_rtt_ns": self.timesync.rtt_ns if self.timesync.rtt_ns is not None else "",
            "signing": bool(self._key_fingerprint),
            "signing_key_fingerprint": self._key_fingerprint,
            "unsigned_rejected": link.unsigned_rejected,
            "bad_data": link.bad_data,
            "encode_errors": link.encode_errors,
        }
        values.update({f"sent_{k}": v for k, v in sorted(c.messages.items())})
        values.update(link.signing_counters())
        return {
            "name": f"{NODE_NAME}: MAVLink",
            "hardware_id": self.params.link.connection,
            "level": level,
            "message": message,
            "values": {k: _text(v) for k, v in values.items()},
        }

    # ------------------------------------------------------------------ conversion

    def _prepare(self, est: TrackEstimate) -> _Prepared | None:
        with np.errstate(invalid="ignore", over="ignore"):
            return self._prepare_finite(est)

    def _prepare_finite(self, est: TrackEstimate) -> _Prepared | None:
        state = np.empty(6)
        state[:3] = est.position
        state[3:] = est.velocity
        ned, cov = state_enu_to_ned(state, est.covariance)
        cov = 0.5 * (cov + cov.T)
        cov[_DIAG6, _DIAG6] = np.maximum(cov[_DIAG6, _DIAG6], self._floors)
        stamp = float(est.stamp)
        # Finite in float64 and still finite once packed as float32.
        if not (
            math.isfinite(stamp)
            and np.isfinite(ned).all()
            and np.isfinite(cov).all()
            and np.abs(ned).max() <= _FLOAT32_MAX
            and np.abs(cov).max() <= _FLOAT32_MAX
        ):
            return None
        pose6 = self._pose_template.copy()
        pose6[:3, :3] = cov[:3, :3]
        twist6 = self._pose_template.copy()
        twist6[:3, :3] = cov[3:, 3:]
        c = est.covariance
        sigma = math.sqrt(max(c[0, 0] + c[1, 1] + c[2, 2], 0.0) / 3.0)
        pos, vel = ned[:3].tolist(), ned[3:].tolist()
        return _Prepared(
            stamp=stamp,
            track_id=int(est.track_id),
            sigma=sigma,
            pos_ned=(pos[0], pos[1], pos[2]),
            vel_ned=(vel[0], vel[1], vel[2]),
            pose_cov=tuple(pose6[_TRIU6].tolist()),
            vel_cov21=tuple(twist6[_TRIU6].tolist()),
            vel_cov9=tuple(cov[3:, 3:].ravel().tolist()),
            cov_ned=cov,
        )

    def _fresh(self, stamp: float) -> bool:
        age = self._wall() - stamp
        # A stamp from the future beyond max_age means clocks disagree: not usable either.
        return -self.params.max_age <= age <= self.params.max_age

    def _time_usec(self, stamp: float) -> int | None:
        ns = int(round(stamp * 1e9))
        if self.timesync.converged:
            ns = self.timesync.to_autopilot_ns(ns)
        usec = ns // 1000
        return usec if 0 <= usec < 2**64 else None

    def _odometry_convention(self) -> str:
        frames = self.params.odometry.frames
        if frames != "auto":
            return frames
        ap = self.link.autopilot
        return (
            "ardupilot"
            if ap is not None and ap.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
            else "px4"
        )

    def _quality(self, sigma: float) -> int:
        # MAVLink ODOMETRY.quality: 1 (worst) .. 100 (best); 0 would mean "unknown".
        if self.params.max_sigma <= 0:
            return 100
        return min(100, max(1, round(100.0 * (1.0 - sigma / self.params.max_sigma))))

    def _build(self, e: _Prepared, usec: int) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        x, y, z = e.pos_ned
        vx, vy, vz = e.vel_ned if self.params.send_velocity else (0.0, 0.0, 0.0)
        reset = self._reset_counter
        for name in self._messages:
            if name == "odometry":
                if self._odometry_convention() == "ardupilot":
                    frame, child = mav.MAV_FRAME_LOCAL_FRD, mav.MAV_FRAME_BODY_FRD
                else:
                    frame, child = mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_NED
                vel_cov = list(e.vel_cov21)
                if not self.params.send_velocity:
                    vel_cov = [0.0] * 21
                    for i in TRIU6_DIAGONAL:
                        vel_cov[i] = UNKNOWN_VARIANCE
                msg = mav.MAVLink_odometry_message(
                    usec,
                    frame,
                    child,
                    x,
                    y,
                    z,
                    _IDENTITY_Q,
                    vx,
                    vy,
                    vz,
                    0.0,
                    0.0,
                    0.0,
                    list(e.pose_cov),
                    vel_cov,
                    reset,
                    ESTIMATOR_TYPES[self.params.odometry.estimator_type],
                    self._quality(e.sigma),
                )
            elif name == "vision_position_estimate":
                msg = mav.MAVLink_vision_position_estimate_message(
                    usec, x, y, z, 0.0, 0.0, 0.0, list(e.pose_cov), reset
                )
            elif name == "vision_speed_estimate":
                if not self.params.send_velocity:
                    continue
                msg = mav.MAVLink_vision_speed_estimate_message(
                    usec, vx, vy, vz, list(e.vel_cov9), reset
                )
            elif name == "att_pos_mocap":
                msg = mav.MAVLink_att_pos_mocap_message(
                    usec, _IDENTITY_Q, x, y, z, list(e.pose_cov)
                )
            else:
                msg = self._gps_input(e, usec)
                if msg is None:
                    continue
            out.append((name, msg))
        return out

    def _gps_input(self, e: _Prepared, usec: int) -> Any:
        assert self.origin is not None  # UplinkParams guarantees it
        g = self.params.gps_input
        enu = np.array([e.pos_ned[1], e.pos_ned[0], -e.pos_ned[2]])
        lat, lon, h = self.origin.enu_to_geodetic(enu)
        lat, lon, h = float(lat), float(lon), float(h)
        vel_enu = np.array([e.vel_ned[1], e.vel_ned[0], -e.vel_ned[2]])
        vn, ve, vd = (float(v) for v in self.origin.velocity_enu_to_ned_at(vel_enu, lat, lon))
        if not self.params.send_velocity:
            vn = ve = vd = 0.0
        cov = e.cov_ned
        # Accuracies: horizontal DRMS sqrt(s_n^2 + s_e^2), vertical and 3-D speed RMS.
        horiz = math.sqrt(cov[0, 0] + cov[1, 1])
        vert = math.sqrt(cov[2, 2])
        speed = math.sqrt(cov[3, 3] + cov[4, 4] + cov[5, 5])
        flags = g.ignore_flags
        if not self.params.send_velocity:
            flags |= (
                mav.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ
                | mav.GPS_INPUT_IGNORE_FLAG_VEL_VERT
                | mav.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY
            )
        gps_s = max(e.stamp - GPS_EPOCH_UNIX + g.leap_seconds, 0.0)
        week = int(gps_s // SECONDS_PER_WEEK)
        week_ms = int(round((gps_s - week * SECONDS_PER_WEEK) * 1000.0))
        if week_ms >= SECONDS_PER_WEEK * 1000:
            week, week_ms = week + 1, week_ms - SECONDS_PER_WEEK * 1000
        if week > 0xFFFF:
            return None
        return mav.MAVLink_gps_input_message(
            usec,
            g.gps_id,
            flags,
            week_ms,
            week,
            g.fix_type,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            h - self.params.origin.geoid_separation,
            horiz / g.uere,
            vert / g.uere,
            vn,
            ve,
            vd,
            speed,
            horiz,
            vert,
            g.satellites_visible,
            0,
        )

    # ------------------------------------------------------------------ sending

    def _send_estimate(self, e: _Prepared, now: float) -> str:
        usec = self._time_usec(e.stamp)
        if usec is None:
            self.counters.dropped_nonfinite += 1
            return "nonfinite"
        if self._last_track is not None and e.track_id != self._last_track:
            # A different track is a different estimate history: tell the EKF to reset.
            self._reset_counter = (self._reset_counter + 1) % 256
        self._last_track = e.track_id
        ok = True
        for name, msg in self._build(e, usec):
            ok = self._send(name, msg) and ok
        self._last_send = now
        if ok:
            self.counters.sent += 1
            return "sent"
        self.counters.send_failed += 1
        return "failed"

    def _send(self, name: str, msg: Any) -> bool:
        if not self.link.send(msg):
            return False
        self.counters.messages[name] = self.counters.messages.get(name, 0) + 1
        return True

    def _heartbeat(self, now: float) -> None:
        self._last_heartbeat_sent = now
        self._send(
            "heartbeat",
            mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_ONBOARD_CONTROLLER,
                mav.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mav.MAV_STATE_ACTIVE,
                3,
            ),
        )

    def _maybe_send_origin(self) -> None:
        o = self.params.origin
        if (
            self.origin is None
            or not o.send_global_origin
            or self._origin_sent_for == self.link.opens
        ):
            return
        ap = self.link.autopilot
        target = self.params.link.target_system or (ap.system if ap else 0)
        usec = self._time_usec(self._wall()) or 0
        msg = mav.MAVLink_set_gps_global_origin_message(
            target,
            int(round(o.latitude * 1e7)),
            int(round(o.longitude * 1e7)),
            int(round((o.height - o.geoid_separation) * 1000.0)),
            usec,
        )
        if self._send("set_gps_global_origin", msg):
            self._origin_sent_for = self.link.opens
            log.info(
                "sent SET_GPS_GLOBAL_ORIGIN %.7f %.7f to system %d", o.latitude, o.longitude, target
            )

    def _on_message(self, msg: Any) -> None:
        if msg.get_type() != "TIMESYNC":
            return
        ap = self.link.autopilot
        if ap is not None and msg.get_srcSystem() != ap.system:
            return
        now_ns = self._wall_ns()
        if msg.tc1 == 0:
            if self.params.timesync.answer and self.params.timesync.enabled:
                tc1, ts1 = self.timesync.answer(msg.ts1, now_ns)
                self._send("timesync", mav.MAVLink_timesync_message(tc1, ts1))
        else:
            self.timesync.on_answer(msg.tc1, msg.ts1, now_ns)

    def _wall_ns(self) -> int:
        return int(round(self._wall() * 1e9))


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)
