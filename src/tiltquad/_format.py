"""Plain-text rendering for people: aligned tables and named matrices (no computing here)."""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np


def table(rows: Sequence[Sequence[object]], header: Sequence[str] | None = None) -> str:
    """Aligned text table: numbers right-aligned, everything else left-aligned."""
    raw = ([list(header)] if header is not None else []) + [list(r) for r in rows]
    cells = [[_cell(c) for c in r] for r in raw]
    widths = [max(len(r[i]) for r in cells) for i in range(len(cells[0]))]
    lines = []
    for r_raw, r in zip(raw, cells):
        lines.append("  ".join(c.rjust(w) if _is_number(v) else c.ljust(w)
                               for v, c, w in zip(r_raw, r, widths)).rstrip())
    if header is not None:
        lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def matrix(M: np.ndarray, row_names: Sequence[str], col_names: Sequence[str], *, fmt: str = "{: .4g}") -> str:
    """A matrix with its row and column names; exact zeros print as '0'."""
    M = np.asarray(M)
    body = [[name] + [("0" if v == 0 else fmt.format(v).strip()) for v in row] for name, row in zip(row_names, M)]
    head = [""] + list(col_names)
    widths = [max(len(str(r[i])) for r in body + [head]) for i in range(len(head))]
    lines = ["  ".join(str(c).rjust(w) if i else str(c).ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
             for r in [head] + body]
    return "\n".join(lines)


def complex_str(z, digits: int = 4) -> str:
    """A real or complex number, compactly ('-0.3676', '0', '1.2±3.4j' style without the pair)."""
    z = complex(z)
    re = 0.0 if abs(z.real) < 1e-14 else z.real
    if abs(z.imag) < 1e-14:
        return f"{re:.{digits}g}"
    return f"{re:.{digits}g}{z.imag:+.{digits}g}j"


def to_json(data: object) -> str:
    """JSON with numpy arrays as (nested) lists and numpy scalars as Python numbers."""
    return json.dumps(data, indent=2, default=_default, allow_nan=False)


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot serialise {type(o).__name__}")


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.number)) and not isinstance(v, bool)


def _cell(v) -> str:
    if isinstance(v, float) or isinstance(v, np.floating):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)) and v and all(isinstance(e, (int, float, np.number)) for e in v):
        return "[" + ", ".join(_cell(e) for e in v) + "]"  # a pair of angles, not 17 digits each
    return str(v)
