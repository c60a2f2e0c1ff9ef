"""Short text and HTML summaries of result objects (``__repr__``, ``_repr_html_`` for notebooks).

A result class defines ``_summary(self) -> list[tuple[str, str]]`` (a few labelled, already
formatted values: no arrays, addresses or function reprs) and takes the two methods from here::

    __repr__ = summary_repr
    _repr_html_ = summary_html

(Assigned in the class body, so ``@dataclass`` keeps them instead of generating its own repr.)
"""

from __future__ import annotations

import html
import math

import numpy as np

__all__ = ["MAX_REPR", "num", "span", "summary_repr", "summary_html"]

#: Longest ``repr`` of a result object, characters.
MAX_REPR = 399


def num(v, digits: int = 4) -> str:
    """A number in ``digits`` significant digits (``"nan"``, ``"inf"`` as such; ``None`` as ``"-"``)."""
    if v is None:
        return "-"
    if isinstance(v, complex | np.complexfloating):
        return f"{v.real:.{digits}g}{v.imag:+.{digits}g}j"
    v = float(v)
    return f"{v:.{digits}g}" if math.isfinite(v) else str(v)


def span(values, unit: str = "", digits: int = 4) -> str:
    """``"lo..hi unit"`` of the finite values (``"v unit"`` when all equal, ``"-"`` when none)."""
    a = np.asarray(values, dtype=np.float64).ravel()
    a = a[np.isfinite(a)]
    if a.size == 0:
        return "-"
    lo, hi = float(a.min()), float(a.max())
    text = num(lo, digits) if lo == hi else f"{num(lo, digits)}..{num(hi, digits)}"
    return f"{text} {unit}".rstrip()


def summary_repr(self) -> str:
    """``Name(key=value, ...)`` from ``self._summary()``, cut to :data:`MAX_REPR` characters."""
    text = f"{type(self).__name__}(" + ", ".join(f"{k}={v}" for k, v in self._summary()) + ")"
    return text if len(text) <= MAX_REPR else text[:MAX_REPR - 4] + "...)"


def summary_html(self) -> str:
    """A two-column HTML table (escaped) of ``self._summary()``, captioned with the class name."""
    rows = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th><td style='text-align:left'>"
                   f"{html.escape(v)}</td></tr>" for k, v in self._summary())
    return f"<table><caption style='text-align:left'><b>{html.escape(type(self).__name__)}</b></caption>{rows}</table>"
