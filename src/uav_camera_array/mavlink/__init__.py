"""MAVLink 2 uplink to PX4 and ArduPilot: frames, geodesy, signing, link, uplink.

:class:`Uplink` (built from the ``mavlink_uplink`` node parameters,
:class:`UplinkParams`) takes :class:`~uav_camera_array.types.TrackEstimate` s in
the ENU ``map`` frame and sends ODOMETRY, VISION_POSITION_ESTIMATE /
VISION_SPEED_ESTIMATE, ATT_POS_MOCAP or GPS_INPUT in MAVLink's NED over a
self-healing pymavlink :class:`Link`, with optional MAVLink 2 signing.
Importing this package selects MAVLink 2 in pymavlink (``MAVLINK20=1``).
"""

from __future__ import annotations

from .frames import FrameError
from .geodesy import GeodesyError, GeodeticOrigin
from .link import Autopilot, Link, LinkError, LinkParams, parse_connection
from .signing import SigningError, SigningKey, load_key, parse_key, passphrase_to_key
from .timesync import TimeSync, TimesyncParams
from .uplink import MESSAGES, NODE_NAME, Uplink, UplinkError, UplinkParams

__all__ = [
    "MESSAGES",
    "NODE_NAME",
    "Autopilot",
    "FrameError",
    "GeodesyError",
    "GeodeticOrigin",
    "Link",
    "LinkError",
    "LinkParams",
    "SigningError",
    "SigningKey",
    "TimeSync",
    "TimesyncParams",
    "Uplink",
    "UplinkError",
    "UplinkParams",
    "load_key",
    "parse_connection",
    "parse_key",
    "passphrase_to_key",
]
