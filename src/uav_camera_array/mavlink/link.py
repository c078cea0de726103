"""One MAVLink 2 connection to the autopilot that survives faults.

Wraps any pymavlink connection string (``udpout:HOST:PORT``, ``udpin:HOST:PORT``,
``tcp:HOST:PORT``, a serial device ``/dev/ttyUSB0`` or ``/dev/ttyUSB0,57600``)
and adds what pymavlink leaves to its caller:

- no exception escapes :meth:`Link.send` or :meth:`Link.poll`: an error closes
  the connection, is recorded in :attr:`Link.last_error` and counted, and the
  connection is reopened with exponential back-off;
- a peer that goes silent (no autopilot HEARTBEAT for ``reconnect_after``
  seconds) also triggers a reopen, because a dead TCP peer or a re-enumerated
  USB serial port only comes back on a fresh handle;
- the link is *alive* while an autopilot HEARTBEAT arrived within
  ``heartbeat_timeout``; that heartbeat also tells which autopilot it is;
- MAVLink 2 signing (optional) is set up on every (re)opened connection, with
  outgoing timestamps kept monotonic across reconnects.
"""

from __future__ import annotations

import logging
import os
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

# pymavlink picks the wire protocol from this variable when it loads a dialect.
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ..config import param  # noqa: E402
from ..errors import UserError  # noqa: E402
from .signing import SigningKey, make_unsigned_filter, refresh_timestamp, signing_timestamp  # noqa: E402

log = logging.getLogger(__name__)

DIALECT = "common"
_NETWORK_PREFIXES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:")
# Heartbeat senders that are not flight controllers: GCS, companion computers,
# cameras, gimbals, ADS-B, radios, etc. never make the link "alive".
_NOT_AUTOPILOT_TYPES = frozenset({6, 18, 26, 27, 30, 31, 32, 33, 34, 36, 37, 38, 39})
MAV_AUTOPILOT_INVALID = mavlink2.MAV_AUTOPILOT_INVALID
AUTOPILOT_NAMES = {
    0: "generic",
    3: "ardupilot",
    12: "px4",
}


class LinkError(UserError, ValueError):
    """A connection string or link parameter is unusable; names the parameter."""


@dataclass(frozen=True)
class LinkParams:
    """How to reach the autopilot and when to give up on a silent one."""

    connection: str = param(
        "udpin:127.0.0.1:14540",
        "pymavlink connection string: udpout:HOST:PORT (we send first), udpin:HOST:PORT "
        "(we listen), tcp:HOST:PORT, or a serial device /dev/ttyUSB0[,BAUD]",
    )
    baud: int = param(921600, "serial baud rate when the connection string gives none", min=1200)
    source_system: int = param(
        1, "our MAVLink system id (a companion uses the vehicle's)", min=1, max=255
    )
    source_component: int = param(
        197, "our MAVLink component id (197 = MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)", min=1, max=255
    )
    target_system: int = param(
        0, "autopilot system id to follow; 0 = the first autopilot heard", min=0, max=255
    )
    heartbeat_timeout: float = param(
        3.0, "s without an autopilot HEARTBEAT before the link counts as lost", min=0.1
    )
    reconnect_after: float = param(
        5.0, "s of autopilot silence after which the connection is closed and reopened", min=0.5
    )
    backoff_initial: float = param(
        0.5, "s before the first reconnect attempt after a fault", min=0.01
    )
    backoff_max: float = param(8.0, "s: ceiling of the doubling reconnect back-off", min=0.01)
    connect_timeout: float = param(
        2.0, "s a TCP connect may block before it counts as failed", min=0.05
    )

    def __post_init__(self) -> None:
        parse_connection(self.connection, self.baud)
        if self.backoff_max < self.backoff_initial:
            raise LinkError(
                f"link.backoff_max: {self.backoff_max} is below link.backoff_initial {self.backoff_initial}"
            )


def parse_connection(connection: str, baud: int = 921600) -> tuple[str, int]:
    """Split a connection string into (pymavlink device, baud).

    ``/dev/ttyACM0,115200`` -> (``/dev/ttyACM0``, 115200); network strings pass
    unchanged. Raises :class:`LinkError` naming ``link.connection`` when a
    network string lacks HOST:PORT or the port is not a number in 0..65535.
    """
    text = connection.strip()
    if not text:
        raise LinkError(
            "link.connection: empty; expected e.g. udpout:127.0.0.1:14540 or /dev/ttyUSB0,57600"
        )
    for prefix in _NETWORK_PREFIXES:
        if text.startswith(prefix):
            host, sep, port = text[len(prefix) :].rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
                raise LinkError(f"link.connection: {connection!r}: expected {prefix}HOST:PORT")
            return text, baud
    device, sep, rate = text.rpartition(",")
    if sep:
        if not rate.isdigit() or int(rate) <= 0:
            raise LinkError(
                f"link.connection: {connection!r}: baud after ',' must be a positive integer"
            )
        return device, int(rate)
    if ":" in text and not text.startswith(("/", "COM")):
        raise LinkError(
            f"link.connection: {connection!r}: unknown scheme (use udpin:, udpout:, tcp: or a serial device)"
        )
    return text, baud


@dataclass(frozen=True)
class Autopilot:
    """What the autopilot's HEARTBEAT says about it."""

    system: int
    component: int
    autopilot: int  # MAV_AUTOPILOT
    vehicle_type: int  # MAV_TYPE

    @property
    def name(self) -> str:
        return AUTOPILOT_NAMES.get(self.autopilot, f"autopilot {self.autopilot}")


class _PeerClosed(ConnectionError):
    """pymavlink saw EOF or a reset on a stream socket (it would otherwise keep quiet)."""


class Link:
    """A self-healing pymavlink connection; see the module docstring.

    ``clock``: monotonic seconds (time-outs, back-off); ``wall``: Unix seconds (signing
    timestamps). Both injectable for tests. Construction never touches the network;
    :meth:`poll` opens the connection when due.
    """

    def __init__(
        self,
        params: LinkParams,
        signing_key: SigningKey | None = None,
        link_id: int = 0,
        refuse_unsigned: bool = False,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.params = params
        self.device, self.baud = parse_connection(params.connection, params.baud)
        self._key = signing_key
        self._link_id = link_id
        self._refuse_unsigned = refuse_unsigned
        self._clock = clock
        self._wall = wall
        self.conn: Any = None
        self.autopilot: Autopilot | None = None
        self.last_heartbeat: float | None = None  # clock time of the last autopilot HEARTBEAT
        self.last_error = ""
        self.faults = 0
        self.reconnects = 0
        self.opens = 0
        self.unsigned_rejected = 0
        self.bad_data = 0
        self.encode_errors = 0
        self.received = 0
        self._opened_at: float | None = None
        self._next_attempt = 0.0
        self._backoff = params.backoff_initial
        self._last_sign_ts = 0
        self._was_alive = False
        self._silence_grace = 0.0

    # ------------------------------------------------------------------ state

    @property
    def is_open(self) -> bool:
        return self.conn is not None

    def alive(self, now: float | None = None) -> bool:
        """True while an autopilot HEARTBEAT arrived within ``heartbeat_timeout``."""
        if self.conn is None or self.last_heartbeat is None:
            return False
        now = self._clock() if now is None else now
        return now - self.last_heartbeat <= self.params.heartbeat_timeout

    @property
    def signing(self) -> bool:
        return self._key is not None

    def signing_counters(self) -> dict[str, int]:
        """pymavlink's incoming-signature counters of the current connection."""
        if self.conn is None:
            return {}
        s = self.conn.mav.signing
        return {
            "good_signatures": s.goodsig_count,
            "bad_signatures": s.badsig_count,
            "unsigned_rejected": s.reject_count,
        }

    # ------------------------------------------------------------------ open / close

    def open(self) -> bool:
        """Try to open the connection once now; False (and a scheduled retry) on failure."""
        now = self._clock()
        self.close()
        try:
            conn = self._connect()
        except Exception as exc:  # noqa: BLE001 - any failure to open is a link fault
            self._fault(f"cannot open {self.params.connection}: {_describe(exc)}", now)
            return False
        if not isinstance(conn.mav, mavlink2.MAVLink):
            conn.close()
            self._fault(
                f"{self.params.connection}: pymavlink did not load the MAVLink 2 dialect", now
            )
            return False
        self.conn = conn
        self.opens += 1
        self._opened_at = now
        self.last_heartbeat = None
        if self._key is not None:
            ts = max(signing_timestamp(self._wall()), self._last_sign_ts + 1)
            conn.setup_signing(
                self._key.secret,
                sign_outgoing=True,
                allow_unsigned_callback=make_unsigned_filter(
                    self._refuse_unsigned, self._count_unsigned
                ),
                initial_timestamp=ts,
                link_id=self._link_id,
            )
        self._hook_stream_faults(conn)
        log.info("opened MAVLink connection %s", self.params.connection)
        return True

    def close(self) -> None:
        """Close the connection if open; never raises."""
        conn, self.conn = self.conn, None
        if conn is None:
            return
        if self._key is not None:
            self._last_sign_ts = max(self._last_sign_ts, conn.mav.signing.timestamp)
        try:
            conn.close()
        except Exception:  # noqa: BLE001, S110 - closing a broken handle may fail; it is gone either way
            pass

    def _connect(self) -> Any:
        kwargs = dict(
            source_system=self.params.source_system,
            source_component=self.params.source_component,
            dialect=DIALECT,
            autoreconnect=False,
        )
        # Other code in the process (MAVProxy's modules, for one) may have switched
        # pymavlink's global dialect to MAVLink 1; this variable decides at connect.
        os.environ["MAVLINK20"] = "1"
        if self.device.startswith(("tcp:", "tcpin:")):
            # pymavlink's TCP connect blocks with the socket default time-out and
            # retries with sleeps; one bounded attempt keeps the caller's loop live.
            previous = socket.getdefaulttimeout()
            socket.setdefaulttimeout(self.params.connect_timeout)
            try:
                return mavutil.mavlink_connection(self.device, retries=0, **kwargs)
            finally:
                socket.setdefaulttimeout(previous)
        if any(self.device.startswith(p) for p in _NETWORK_PREFIXES):
            return mavutil.mavlink_connection(self.device, **kwargs)
        return mavutil.mavlink_connection(self.device, baud=self.baud, **kwargs)

    def _hook_stream_faults(self, conn: Any) -> None:
        # pymavlink's mavtcp prints and swallows EOF/reset unless autoreconnect is
        # set, leaving a dead socket that reads empty forever: make them faults.
        def closed() -> None:
            raise _PeerClosed("peer closed the connection")

        if hasattr(conn, "handle_eof"):
            conn.handle_eof = closed
            conn.handle_disconnect = closed

    def _fault(self, message: str, now: float) -> None:
        self.faults += 1
        self.last_error = message
        self.close()
        self._next_attempt = now + self._backoff
        log.warning("MAVLink link fault: %s (retry in %.1f s)", message, self._backoff)
        self._backoff = min(self._backoff * 2.0, self.params.backoff_max)

    def _count_unsigned(self, _msg_id: int) -> None:
        self.unsigned_rejected += 1

    # ------------------------------------------------------------------ traffic

    def send(self, msg: Any) -> bool:
        """Encode and send a pymavlink message object; False when the link is down or failed."""
        conn = self.conn
        if conn is None:
            return False
        try:
            if self._key is not None:
                refresh_timestamp(conn.mav, self._wall())
            conn.mav.send(msg)
        except (struct.error, OverflowError, TypeError, ValueError) as exc:
            # A field that does not fit its wire type: this message's fault, not the link's.
            self.encode_errors += 1
            self.last_error = f"cannot encode {msg.get_type()}: {_describe(exc)}"
            log.error("MAVLink %s", self.last_error)
            return False
        except Exception as exc:  # noqa: BLE001 - a send failure is a link fault, never a crash
            self._fault(f"send failed on {self.params.connection}: {_describe(exc)}", self._clock())
            return False
        if getattr(conn, "portdead", False):
            self._fault(f"serial port {self.device} is gone", self._clock())
            return False
        return True

    def poll(self, max_messages: int = 200) -> list[Any]:
        """Service the link: reopen when due, read what arrived, track the autopilot.

        Returns the messages received (HEARTBEATs included), oldest first. Never raises.
        """
        now = self._clock()
        if self.conn is None:
            if now >= self._next_attempt:
                if self.opens:
                    self.reconnects += 1
                self.open()
            return []
        out: list[Any] = []
        conn = self.conn
        try:
            for _ in range(max_messages):
                msg = conn.recv_msg()
                if msg is None:
                    break
                if msg.get_type() == "BAD_DATA":
                    self.bad_data += 1
                    continue
                self.received += 1
                if msg.get_type() == "HEARTBEAT":
                    self._on_heartbeat(msg, now)
                out.append(msg)
        except Exception as exc:  # noqa: BLE001 - a receive failure is a link fault
            self._fault(f"receive failed on {self.params.connection}: {_describe(exc)}", now)
            return out
        if getattr(conn, "portdead", False):
            self._fault(f"serial port {self.device} is gone", now)
            return out
        alive = self.alive(now)
        if self._was_alive and not alive:
            self.last_error = f"no autopilot HEARTBEAT for {self.params.heartbeat_timeout:g} s"
            log.warning("MAVLink link lost: %s", self.last_error)
        self._was_alive = alive
        since = self.last_heartbeat if self.last_heartbeat is not None else self._opened_at
        if since is not None and now - since > self.params.reconnect_after + self._silence_grace:
            # Reopen at once (no gap in sending), but space repeated reopens of a
            # peer that stays silent by the growing back-off.
            grace = self._backoff
            self._fault(
                f"autopilot silent for {now - since:.1f} s; reopening {self.params.connection}", now
            )
            self._silence_grace = grace
            self.reconnects += 1
            self.open()
        return out

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.type in _NOT_AUTOPILOT_TYPES:
            return
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        target = self.params.target_system or (self.autopilot.system if self.autopilot else 0)
        if target and sysid != target:
            return
        if self.last_heartbeat is None or not self.alive(now):
            log.info(
                "autopilot heartbeat: system %d component %d (%s)",
                sysid,
                compid,
                AUTOPILOT_NAMES.get(msg.autopilot, msg.autopilot),
            )
        self.autopilot = Autopilot(sysid, compid, int(msg.autopilot), int(msg.type))
        self.last_heartbeat = now
        self._backoff = self.params.backoff_initial
        self._silence_grace = 0.0


def _describe(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text.splitlines()[0]
