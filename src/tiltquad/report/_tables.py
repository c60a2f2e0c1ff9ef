"""Tables the report draws from result files, bounded: at most :data:`MAX_TABLE_ROWS` rows and
:data:`MAX_TEXT` characters of a name or a message (the page keeps its own size, whatever a file holds)."""

from __future__ import annotations

from collections.abc import Mapping

__all__ = ["MAX_TABLE_ROWS", "MAX_TEXT", "capped", "rows"]

#: Rows of one table read from a file, and characters of one name or message, shown in the page
#: (a file's thousands more are counted in a last row, not drawn: the page stays its own size).
MAX_TABLE_ROWS, MAX_TEXT = 200, 300


def capped(items, what: str, **blank) -> tuple[list, dict | None]:
    """The first :data:`MAX_TABLE_ROWS` of ``items`` (a mapping's items, or a list) and, when
    more were given, a last row ``{**blank, <first key>: "… N more <what> not shown"}``."""
    items = list(items.items()) if isinstance(items, Mapping) else list(items)
    more = len(items) - MAX_TABLE_ROWS
    if more <= 0:
        return items, None
    key = next(iter(blank))
    return items[:MAX_TABLE_ROWS], {**blank, key: f"… {more} more {what} not shown"}


def rows(items, make, what: str, **blank) -> list:
    """``[make(item) ...]`` for the first :data:`MAX_TABLE_ROWS` items (None results dropped), and
    the "more not shown" row of :func:`capped`."""
    head, note = capped(items, what, **blank)
    out = [r for r in (make(x) for x in head) if r is not None]
    return out + ([note] if note else [])
