"""The one progress bar of long runs (a simulation's time, a Monte Carlo campaign's flights):
:class:`tqdm.tqdm` on stderr, drawn only on a terminal."""

from __future__ import annotations

import sys
from typing import TextIO

__all__ = ["Progress"]

# " 52%|#####     | t = 5.2 / 10 s  (00:03)" and " 52%|#####     | 5200/10000 flights  830.00 flights/s  ETA 00:06"
_FORMATS = {
    "s": "{l_bar}{bar}| t = {n:.4g} / {total:g} s  ({elapsed})",
    "flights": "{l_bar}{bar}| {n}/{total} flights  {rate_fmt}  ETA {remaining}",
}


class Progress:
    """A progress bar of ``total`` (seconds of simulated time, ``unit="s"``, or ``"flights"``).

    Drawn only if ``enabled`` and ``stream`` (default stderr) is a terminal, once the run has
    lasted ``delay`` seconds (so short runs print nothing), redrawn at most every ``interval``
    seconds; :meth:`close` (or leaving a ``with`` block) erases it.

    Parameters
    ----------
    total : float
        The value at the end.
    initial : float
        The value at the start (a resumed campaign's flights already flown).
    unit : "s" or "flights"
    enabled : bool
    stream : file, optional
    delay, interval : float, s
    """

    def __init__(self, total: float, *, initial: float = 0, unit: str = "s", enabled: bool = True,
                 stream: TextIO | None = None, delay: float = 1.0, interval: float = 0.1) -> None:
        from tqdm import tqdm

        stream = sys.stderr if stream is None else stream
        isatty = getattr(stream, "isatty", None)
        self.enabled = bool(enabled) and bool(isatty and isatty())
        self._bar = tqdm(total=total, initial=initial, file=stream, disable=not self.enabled, leave=False,
                         delay=delay, mininterval=interval, unit=f" {unit}", bar_format=_FORMATS[unit],
                         dynamic_ncols=True)

    def update(self, value: float) -> None:
        """Report that the run has reached ``value`` (cheap when nothing is drawn)."""
        if self.enabled:
            self._bar.update(value - self._bar.n)

    def advance(self, step: float) -> None:
        """Report ``step`` more (flights)."""
        if self.enabled:
            self._bar.update(step)

    def close(self) -> None:
        """Erase the bar if it was drawn."""
        self._bar.close()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
