"""A small stand-in autopilot on a real pymavlink connection, for bench work.

:class:`AutopilotPeer` listens (``udpin:127.0.0.1:0`` picks a free port),
records every message it decodes, sends an autopilot HEARTBEAT at 1 Hz once it
knows where its peer is, and answers TIMESYNC requests from its own boot clock
the way PX4 and ArduPilot do. The loopback tests and the benchmark use it as
the far end of the uplink; the ``uplink`` command can be pointed at one to see
what a recording would send.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from .signing import SigningKey  # noqa: E402


class AutopilotPeer:
    """A receiving MAVLink endpoint that behaves like an autopilot on the wire.

    ``signing_key``: verify incoming signatures with it (and sign what we send);
    ``accept_unsigned``: with a key, whether unsigned messages still pass.
    Thread-safe reads via :meth:`received`. Always :meth:`close` it (or use ``with``).
    """

    def __init__(
        self,
        connection: str = "udpin:127.0.0.1:0",
        system: int = 1,
        component: int = 1,
        autopilot: int = mav.MAV_AUTOPILOT_PX4,
        heartbeat: bool = True,
        answer_timesync: bool = True,
        signing_key: SigningKey | None = None,
        accept_unsigned: bool = False,
        link_id: int = 0,
    ) -> None:
        os.environ["MAVLINK20"] = "1"
        self.conn = mavutil.mavlink_connection(
            connection, source_system=system, source_component=component, dialect="common"
        )
        if signing_key is not None:
            self.conn.setup_signing(
                signing_key.secret,
                sign_outgoing=True,
                allow_unsigned_callback=(lambda _m, _i: True)
                if accept_unsigned
                else (lambda _m, _i: False),
                link_id=link_id,
            )
        self.autopilot = autopilot
        self.heartbeat = heartbeat
        self.answer_timesync = answer_timesync
        self._boot = time.monotonic_ns()
        self._lock = threading.Lock()
        self._messages: list[tuple[float, Any]] = []
        self.counts: Counter[str] = Counter()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_hb = 0.0

    @property
    def port(self) -> int:
        """The local UDP port (for ``udpout:127.0.0.1:PORT`` on our side)."""
        sock = getattr(self.conn, "listen", None) or self.conn.port
        return int(sock.getsockname()[1])

    def boot_ns(self) -> int:
        """The peer's clock: ns since it started, like an autopilot's boot time."""
        return time.monotonic_ns() - self._boot

    # ------------------------------------------------------------------ running

    def start(self) -> AutopilotPeer:
        self._thread = threading.Thread(target=self._run, name="autopilot-peer", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        try:
            self.conn.close()
        except OSError:
            pass

    def __enter__(self) -> AutopilotPeer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            got = self.step()
            if not got:
                self._stop.wait(0.001)

    def step(self) -> int:
        """Read everything waiting, answer, heartbeat; returns the number of messages read."""
        n = 0
        while True:
            try:
                msg = self.conn.recv_msg()
            except OSError:
                break
            if msg is None:
                break
            n += 1
            now = time.monotonic()
            kind = msg.get_type()
            with self._lock:
                self.counts[kind] += 1
                if kind == "BAD_DATA":  # counted only: received() is what decoded
                    continue
                self._messages.append((now, msg))
            if kind == "TIMESYNC" and msg.tc1 == 0 and self.answer_timesync:
                self.conn.mav.timesync_send(self.boot_ns(), msg.ts1)
        now = time.monotonic()
        if self.heartbeat and self._has_peer() and now - self._last_hb >= 1.0:
            self._last_hb = now
            self.send_heartbeat()
        return n

    def _has_peer(self) -> bool:
        # A listening endpoint can only answer once someone has reached it.
        if getattr(self.conn, "udp_server", False):
            return bool(self.conn.clients)
        if hasattr(self.conn, "listen"):  # tcpin
            return self.conn.port is not None
        return True

    def send_heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(
            mav.MAV_TYPE_QUADROTOR,
            self.autopilot,
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            0,
            mav.MAV_STATE_STANDBY,
        )

    # ------------------------------------------------------------------ reading

    def received(self, kind: str | None = None) -> list[Any]:
        """Messages decoded so far, oldest first (only ``kind`` if given)."""
        with self._lock:
            return [m for _, m in self._messages if kind is None or m.get_type() == kind]

    def received_with_times(self, kind: str) -> list[tuple[float, Any]]:
        """(monotonic arrival time, message) of every ``kind`` message so far."""
        with self._lock:
            return [(t, m) for t, m in self._messages if m.get_type() == kind]

    def wait_for(self, kind: str, count: int = 1, timeout: float = 5.0) -> list[Any]:
        """Block until ``count`` messages of ``kind`` arrived or ``timeout`` s passed."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.received(kind)
            if len(got) >= count:
                return got
            time.sleep(0.005)
        return self.received(kind)

    def signing_counters(self) -> dict[str, int]:
        s = self.conn.mav.signing
        return {"good": s.goodsig_count, "bad": s.badsig_count, "rejected_unsigned": s.reject_count}
