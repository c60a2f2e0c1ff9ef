"""A dependency-free progress line for long simulations (stderr, terminals only)."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """``[#####.....] 52%  t = 5.2 / 10 s`` on one ``\\r``-rewritten line of ``stream``.

    Shown only if ``enabled``, the stream is a terminal, and the run has lasted more than
    ``delay`` seconds (so short runs print nothing); redrawn at most every ``interval`` seconds;
    :meth:`close` erases it.
    """

    def __init__(self, total: float, *, enabled: bool = True, stream: TextIO | None = None,
                 delay: float = 1.0, interval: float = 0.1, width: int = 30) -> None:
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(enabled) and bool(isatty and isatty())
        self.total, self.delay, self.interval, self.width = float(total), delay, interval, width
        self.start = time.monotonic()
        self.next_draw = self.start + delay
        self.shown = False
        self.calls = 0

    def update(self, t: float) -> None:
        """Report that the simulation has reached time ``t`` (cheap when nothing is drawn)."""
        if not self.enabled:
            return
        self.calls += 1
        if self.calls % 64:
            return
        now = time.monotonic()
        if now < self.next_draw:
            return
        self.next_draw = now + self.interval
        frac = min(max(t / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        n = int(round(frac * self.width))
        self.stream.write(f"\r[{'#' * n}{'.' * (self.width - n)}] {100 * frac:3.0f}%  t = {t:.4g} / {self.total:g} s"
                          f"  ({now - self.start:.1f} s)")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        """Erase the line if it was drawn."""
        if self.shown:
            self.stream.write("\r" + " " * (self.width + 48) + "\r")
            self.stream.flush()
            self.shown = False
