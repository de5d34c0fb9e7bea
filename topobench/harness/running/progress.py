"""Progress of ``bench`` on stderr: live bars on a terminal, the plain lines of a log when piped.

On a terminal (stderr a TTY, ``CI`` unset, ``TERM`` not ``dumb``) each counted stage — world generation, the
shared stages of a grid, descriptors, localization — is a tqdm bar with its rate and ETA, and a grid has a
``runs`` bar counting finished, failed and skipped runs; every finished, failed or skipped run is printed as
a line *above* the bars, so it stays visible. Piped, the same calls print the plain lines of a log (a stage
every 20 s and at its end; one line per run), which is what scripts and CI read. ``quiet`` prints nothing.

One printer is the process's current one (:func:`set_current`): datasets created outside a run are bound to it
(:func:`~topobench.harness.running.runner.bound_dataset`), so a synthetic world generated on first use reports
there and ``--quiet`` and the live bars apply to it too.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import IO, Any

__all__ = ["ProgressPrinter", "current", "set_current", "is_live"]


def is_live(stream: IO[str]) -> bool:
    """Whether ``stream`` gets live bars: a terminal, outside CI, whose TERM can move the cursor."""
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        return False
    return bool(tty) and not os.environ.get("CI") and os.environ.get("TERM", "") != "dumb"


class ProgressPrinter:
    """Stage counters, shared-stage steps, run outcomes and free lines, as bars or as plain lines.

    ``sink``: a callable that receives each plain line instead of ``stream`` (never live), e.g. the ``line``
    argument of the executors. ``live`` forces the mode (default: :func:`is_live` of ``stream``).
    """

    OUTCOMES = ("ok", "failed", "skipped")

    def __init__(self, stream: IO[str] | None = None, quiet: bool = False, *, live: bool | None = None,
                 sink: Callable[[str], None] | None = None, interval_s: float = 20.0) -> None:
        self.stream = stream or sys.stderr
        self.sink = sink
        self.tty = False if sink is not None else (is_live(self.stream) if live is None else live)
        self.quiet = quiet
        self.interval_s = interval_s
        self._last: dict[str, float] = {}
        self._bars: dict[str, Any] = {}
        self._t0: dict[str, float] = {}
        self._grid: Any = None
        self.counts = dict.fromkeys(self.OUTCOMES, 0)

    # ------------------------------------------------------------------------------------------ output
    def line(self, text: str) -> None:
        """A line that stays: above the live bars on a terminal."""
        if self.quiet:
            return
        if self.sink is not None:
            self.sink(text)
        elif self.tty:
            from tqdm import tqdm

            tqdm.write(text, file=self.stream)
        else:
            self.stream.write(text + "\n")
            self.stream.flush()

    # ----------------------------------------------------------------------------------- stage counters
    def __call__(self, label: str, done: int, total: int) -> None:
        """``done`` of ``total`` items of the stage ``label`` (the runner's and the generator's callback)."""
        if self.quiet:
            return
        if self.tty:
            self._bar(label, done, total)
            return
        now = time.monotonic()
        if done >= total or now - self._last.get(label, 0) > self.interval_s:
            self._last[label] = now
            self.line(f"  {label}: {done}/{total}")

    def step(self, label: str, done: int, total: int, text: str) -> None:
        """One step of a shared stage: the bar ``label`` on a terminal, else the plain line ``text``."""
        if self.quiet:
            return
        if self.tty:
            self._bar(label, done, total)
        elif text:
            self.line(text)

    def _bar(self, label: str, done: int, total: int) -> None:
        from tqdm import tqdm

        bar = self._bars.get(label)
        if bar is None:
            # below the grid bar; closed when full and replaced by one summary line that stays
            bar = tqdm(total=total, desc=f"  {label}", file=self.stream, leave=False, unit="it", smoothing=0.1,
                       position=len(self._bars) + (self._grid is not None), **self._width())
            self._bars[label] = bar
            self._t0[label] = time.perf_counter()
        bar.total = max(total, done)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()
            del self._bars[label]
            el = time.perf_counter() - self._t0.pop(label)
            rate = f", {total / el:.1f}/s" if el > 0 else ""
            self.line(f"  {label}: {done}/{total} in {el:.1f} s{rate}")

    # ----------------------------------------------------------------------------------------- the grid
    def grid_start(self, total: int, skipped: int = 0) -> None:
        """A grid of ``total`` runs begins, ``skipped`` of them already finished (resume)."""
        self.counts = dict.fromkeys(self.OUTCOMES, 0)
        self.counts["skipped"] = skipped
        if self.tty and not self.quiet:
            from tqdm import tqdm

            self._grid = tqdm(total=total, initial=skipped, desc="runs", unit="run", file=self.stream,
                              leave=True, smoothing=0.0, position=0, **self._width())
            self._postfix()

    def run_done(self, outcome: str, text: str) -> None:
        """A run ended (``ok``, ``failed`` or ``skipped``): its line stays; the grid bar counts it."""
        if outcome not in self.counts:
            raise ValueError(f"unknown run outcome {outcome!r}; expected one of {self.OUTCOMES}")
        self.counts[outcome] += 1
        self.line(text)
        if self._grid is not None:
            self._postfix(refresh=False)
            self._grid.update(1)

    def _width(self) -> dict[str, Any]:
        """Follow the terminal's size; a terminal that reports none (a fresh pty, some consoles) gets
        ``COLUMNS`` × ``LINES`` or 80 × 24 (tqdm would hide every bar of a zero-line screen)."""
        import shutil

        try:
            size = os.get_terminal_size(self.stream.fileno())
            if size.columns > 0 and size.lines > 0:
                return {"dynamic_ncols": True}
        except (AttributeError, OSError, ValueError):
            pass
        size = shutil.get_terminal_size((80, 24))
        return {"ncols": size.columns, "nrows": size.lines}

    def _postfix(self, refresh: bool = True) -> None:
        c = self.counts
        self._grid.set_postfix_str(f"{c['ok']} ok, {c['failed']} failed, {c['skipped']} skipped", refresh=refresh)

    def close(self) -> None:
        """Close every open bar (the grid bar stays on the screen with its final counts)."""
        for bar in self._bars.values():
            bar.close()
        self._bars.clear()
        if self._grid is not None:
            self._grid.close()
            self._grid = None


_CURRENT: ProgressPrinter | None = None


def set_current(printer: ProgressPrinter | None) -> None:
    """Make ``printer`` the process's current printer (``None``: back to a default one)."""
    global _CURRENT
    _CURRENT = printer


def current() -> ProgressPrinter:
    """The process's current printer: the command's, or a default one on stderr."""
    global _CURRENT
    if _CURRENT is None:
        _CURRENT = ProgressPrinter()
    return _CURRENT
