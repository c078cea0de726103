"""What the nodes report on ``/diagnostics``: rates, latency, drops (no rclpy).

A :class:`StreamHealth` follows one input stream of a node (one camera's
images, the observations, ...): messages in, messages dropped and why, time
spent processing each, and how old each message's data was when its result
went out (``latency``: the node's clock minus the message stamp). ``status()``
gives the plain dict :func:`uav_camera_array.messages.diagnostics_to_msg`
takes. Levels: ERROR when the stream has been silent for ``stale_after``
seconds (it had delivered before, or was expected from the start), WARN when
messages were dropped in the last window, OK otherwise.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

OK, WARN, ERROR, STALE = 0, 1, 2, 3


class StreamHealth:
    """Counters and windowed statistics of one stream (thread safe)."""

    def __init__(
        self,
        name: str,
        hardware_id: str = "",
        window: float = 5.0,
        stale_after: float = 2.0,
        expect_input: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.name = name
        self.hardware_id = hardware_id
        self.window = window
        self.stale_after = stale_after
        self.expect_input = expect_input
        self.clock = clock
        self.received = 0
        self.published = 0
        self.dropped: Counter[str] = Counter()
        self._events: deque[tuple[float, float, float]] = deque()  # (t, processing, latency)
        self._drops: deque[float] = deque()
        self._started = clock()
        self._last: float | None = None
        self._lock = threading.Lock()

    def receive(self) -> None:
        """One message arrived."""
        with self._lock:
            self.received += 1
            self._last = self.clock()

    def done(self, processing_s: float, latency_s: float = math.nan, published: int = 1) -> None:
        """A message was handled in ``processing_s``; its data was ``latency_s`` old on output."""
        now = self.clock()
        with self._lock:
            self.published += published
            self._events.append((now, processing_s, latency_s))
            self._trim(now)

    def drop(self, reason: str) -> None:
        """A message was dropped (``reason``: a short key, e.g. ``size``, ``decode``)."""
        now = self.clock()
        with self._lock:
            self.dropped[reason] += 1
            self._drops.append(now)
            self._trim(now)

    def _trim(self, now: float) -> None:
        while self._events and now - self._events[0][0] > self.window:
            self._events.popleft()
        while self._drops and now - self._drops[0] > self.window:
            self._drops.popleft()

    def rate(self) -> float:
        """Handled messages per second over the window."""
        now = self.clock()
        with self._lock:
            self._trim(now)
            span = min(self.window, now - self._started)
            return len(self._events) / span if span > 0 else 0.0

    def status(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """A status dict for :func:`~uav_camera_array.messages.diagnostics_to_msg`."""
        now = self.clock()
        rate = self.rate()
        with self._lock:
            self._trim(now)
            proc = [e[1] for e in self._events]
            lat = [e[2] for e in self._events if math.isfinite(e[2])]
            recent_drops = len(self._drops)
            silent = now - (self._last if self._last is not None else self._started)
            last = self._last
        values: dict[str, Any] = {
            "received": self.received,
            "published": self.published,
            "dropped": sum(self.dropped.values()),
            "rate_hz": float(rate),
            "processing_mean_ms": 1e3 * float(sum(proc) / len(proc)) if proc else 0.0,
            "processing_max_ms": 1e3 * float(max(proc)) if proc else 0.0,
            "latency_mean_ms": 1e3 * float(sum(lat) / len(lat)) if lat else 0.0,
            "latency_max_ms": 1e3 * float(max(lat)) if lat else 0.0,
        }
        values.update({f"dropped.{k}": v for k, v in sorted(self.dropped.items())})
        if extra:
            values.update(extra)
        if (last is not None or self.expect_input) and silent > self.stale_after:
            level = ERROR
            message = f"no input for {silent:.1f} s" if last is not None else "no input yet"
        elif recent_drops:
            level = WARN
            message = f"{recent_drops} dropped in the last {self.window:g} s"
        else:
            level = OK
            message = f"{rate:.1f} Hz" if last is not None else "idle"
        return {
            "name": self.name,
            "level": level,
            "message": message,
            "hardware_id": self.hardware_id,
            "values": values,
        }


class Stopwatch:
    """``with Stopwatch() as sw: ...; sw.seconds`` (perf_counter)."""

    def __enter__(self) -> Stopwatch:
        self._t0 = time.perf_counter()
        self.seconds = 0.0
        return self

    def __exit__(self, *exc: object) -> None:
        self.seconds = time.perf_counter() - self._t0
