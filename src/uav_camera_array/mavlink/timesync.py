"""TIMESYNC with the autopilot: our clock -> the autopilot's clock.

MAVLink TIMESYNC (https://mavlink.io/en/services/timesync.html): a request
carries ``tc1 = 0`` and ``ts1`` = the sender's time in ns; the answer carries
``tc1`` = the responder's time in ns and echoes ``ts1``. From a round trip
sent at our t1 and answered at our t3, the autopilot's clock is ahead of ours by
``tc1 - (t1 + t3) / 2`` (symmetric-delay assumption). Among the last few
answers the one with the shortest round trip has the least queueing asymmetry,
so its offset is used; answers slower than ``max_rtt`` are discarded, and an
offset that jumps by more than a second means the autopilot rebooted: the
history restarts from that sample.

When we answer the autopilot's own requests, we answer in the same time base
our ``time_usec`` fields use (our clock shifted by the offset once synced), so
PX4's own timesync filter, which maps companion stamps into its clock, sees an
offset of ~0 and does not shift our stamps a second time.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from ..config import param

_REBOOT_JUMP_NS = 1_000_000_000


@dataclass(frozen=True)
class TimesyncParams:
    """TIMESYNC settings (``timesync.*``)."""

    enabled: bool = param(
        True, "exchange TIMESYNC with the autopilot and stamp estimates in its clock"
    )
    interval: float = param(1.0, "s between our TIMESYNC requests", min=0.05)
    max_rtt: float = param(0.05, "s: answers with a longer round trip are discarded", min=0.001)
    answer: bool = param(True, "answer the autopilot's TIMESYNC requests (PX4 sends them)")
    min_samples: int = param(3, "good answers needed before the autopilot clock is used", min=1)


class TimeSync:
    """Offset estimator; feed it our clock in ns, read :attr:`offset_ns` when :attr:`converged`."""

    def __init__(self, params: TimesyncParams, history: int = 8) -> None:
        self.params = params
        self._pending: deque[int] = deque(maxlen=32)
        self._samples: deque[tuple[int, int]] = deque(maxlen=history)  # (rtt, offset)
        self.good = 0
        self.rejected = 0
        self.resets = 0
        self._next_request: float | None = None

    @property
    def converged(self) -> bool:
        return len(self._samples) >= self.params.min_samples

    @property
    def offset_ns(self) -> int:
        """Autopilot clock minus ours (ns) from the lowest-RTT recent answer; 0 before any."""
        if not self._samples:
            return 0
        return min(self._samples)[1]

    @property
    def rtt_ns(self) -> int | None:
        return min(self._samples)[0] if self._samples else None

    def reset(self) -> None:
        """Forget everything (new connection or a different autopilot)."""
        self._pending.clear()
        self._samples.clear()
        self.resets += 1

    def request_due(self, now_s: float) -> bool:
        """True when a new request should go out (monotonic seconds)."""
        if not self.params.enabled:
            return False
        if self._next_request is None or now_s >= self._next_request:
            self._next_request = now_s + self.params.interval
            return True
        return False

    def make_request(self, our_ns: int) -> tuple[int, int]:
        """(tc1, ts1) of a request stamped ``our_ns``."""
        self._pending.append(our_ns)
        return 0, our_ns

    def on_answer(self, tc1: int, ts1: int, our_ns: int) -> bool:
        """Take an answer (``tc1 != 0``) received at ``our_ns``; True if it was ours and usable."""
        if ts1 not in self._pending:
            return False
        self._pending.remove(ts1)
        rtt = our_ns - ts1
        if rtt < 0 or rtt > self.params.max_rtt * 1e9:
            self.rejected += 1
            return False
        offset = tc1 - (ts1 + our_ns) // 2
        if self._samples and abs(offset - self.offset_ns) > _REBOOT_JUMP_NS:
            self._samples.clear()
            self.resets += 1
        self._samples.append((rtt, offset))
        self.good += 1
        return True

    def answer(self, ts1: int, our_ns: int) -> tuple[int, int]:
        """(tc1, ts1) answering a request, in the time base our stamps use."""
        return self.to_autopilot_ns(our_ns), ts1

    def to_autopilot_ns(self, our_ns: int) -> int:
        """Our clock (ns) -> the autopilot's, once converged; unchanged before."""
        return our_ns + self.offset_ns if self.converged else our_ns
