"""A small progress line on stderr for long offline work (no extra dependency).

Shows done/total, rate and, when the work has a timeline, the speed against real
time. Quiet when stderr is not a terminal unless ``force`` is set, and always
leaves the final line so logs show what was done.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

# ``callback(stage, done, total, unit)``: ``done`` of ``total`` (None: not known) ``unit``
# of the named stage are finished. Library functions that take a long time accept one
# so that they stay free of printing; commands pass a :class:`StageProgress`.
StageCallback = Callable[[str, int, int | None, str], None]


class Progress:
    """``with Progress("replay", total=n) as p: p.update(1, sim_time=t)``."""

    def __init__(
        self,
        label: str,
        total: float | None = None,
        unit: str = "it",
        stream: TextIO | None = None,
        force: bool = False,
        interval: float = 0.25,
    ) -> None:
        self.label = label
        self.total = total
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.live = force or bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval
        self.done = 0.0
        self.sim_start: float | None = None
        self.sim_now: float | None = None
        self._t0 = time.perf_counter()
        self._last = 0.0

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, n: float = 1, sim_time: float | None = None) -> None:
        self.done += n
        if sim_time is not None:
            if self.sim_start is None:
                self.sim_start = sim_time
            self.sim_now = sim_time
        now = time.perf_counter()
        if self.live and now - self._last >= self.interval:
            self._last = now
            self.stream.write("\r" + self.line() + "\x1b[K")
            self.stream.flush()

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self._t0

    @property
    def realtime_factor(self) -> float | None:
        """Recorded time covered per wall second (2.0 = twice as fast as real time)."""
        if self.sim_start is None or self.sim_now is None or self.elapsed <= 0:
            return None
        return (self.sim_now - self.sim_start) / self.elapsed

    def line(self) -> str:
        el = self.elapsed
        rate = self.done / el if el > 0 else 0.0
        if self.total:
            frac = min(self.done / self.total, 1.0)
            bar = "#" * int(frac * 24)
            text = f"{self.label} [{bar:<24}] {self.done:.0f}/{self.total:.0f} {self.unit}"
        else:
            text = f"{self.label} {self.done:.0f} {self.unit}"
        text += f" {rate:.1f} {self.unit}/s {el:.1f}s"
        rt = self.realtime_factor
        if rt is not None:
            text += f" {rt:.2f}x real time"
        return text

    def close(self) -> None:
        if self.live:
            self.stream.write("\r" + self.line() + "\x1b[K\n")
            self.stream.flush()


class StageProgress:
    """A :data:`StageCallback` drawing one :class:`Progress` line per stage.

    ``with StageProgress("selfcal") as cb: self_calibrate(..., progress=cb)``. The
    first report of a stage opens its line (``"<label> <stage>"``), a report of
    another stage closes it, leaving its final line; ``stream`` and ``force`` are
    as for :class:`Progress` (quiet unless the stream is a terminal or forced).
    """

    def __init__(self, label: str, stream: TextIO | None = None, force: bool = False) -> None:
        self.label = label
        self.stream = stream
        self.force = force
        self.stage: str | None = None
        self.bar: Progress | None = None

    def __enter__(self) -> StageProgress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __call__(self, stage: str, done: int, total: int | None = None, unit: str = "it") -> None:
        if self.bar is None or stage != self.stage:
            self.close()
            self.stage = stage
            self.bar = Progress(
                f"{self.label} {stage}", total, unit, stream=self.stream, force=self.force
            )
        self.bar.total = total
        self.bar.update(done - self.bar.done)

    def close(self) -> None:
        """Leave the current stage's final line (if one is drawn)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
