"""Stage timers: totals per run and per-frame latencies (DESIGN §3.3 timing keys)."""

from __future__ import annotations

import time
from collections import defaultdict

__all__ = ["StageTimer"]


class StageTimer:
    """``with timer("ff3d"): ...`` accumulates seconds per stage, both per run and for the current frame.

    GPU plugins must synchronise before leaving a timed block (DESIGN §5).
    """

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)
        self.frame: dict[str, float] = defaultdict(float)

    def __call__(self, stage: str) -> _Stage:
        return _Stage(self, stage)

    def add(self, stage: str, seconds: float) -> None:
        self.totals[stage] += seconds
        self.frame[stage] += seconds

    def new_frame(self) -> dict[str, float]:
        """Return the finished frame's stage times and start a new frame."""
        done = dict(self.frame)
        self.frame = defaultdict(float)
        return done


class _Stage:
    """One timed block of :class:`StageTimer` (a plain context manager: a frame enters a dozen of them, and a
    generator-based one costs several times more per block)."""

    __slots__ = ("timer", "stage", "t0")

    def __init__(self, timer: StageTimer, stage: str) -> None:
        self.timer, self.stage = timer, stage

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        dt = time.perf_counter() - self.t0
        self.timer.totals[self.stage] += dt
        self.timer.frame[self.stage] += dt
