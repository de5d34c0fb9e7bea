"""Stage timers: totals per run and per-frame latencies (DESIGN §3.3 timing keys)."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["StageTimer"]


class StageTimer:
    """``with timer("ff3d"): ...`` accumulates seconds per stage, both per run and for the current frame.

    GPU plugins must synchronise before leaving a timed block (DESIGN §5).
    """

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)
        self.frame: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self.totals[stage] += dt
            self.frame[stage] += dt

    def add(self, stage: str, seconds: float) -> None:
        self.totals[stage] += seconds
        self.frame[stage] += seconds

    def new_frame(self) -> dict[str, float]:
        """Return the finished frame's stage times and start a new frame."""
        done = dict(self.frame)
        self.frame = defaultdict(float)
        return done
