"""matplotlib figures a library may draw: plain ``Figure`` objects, never pyplot's.

No backend is chosen or switched (a notebook's stays), no figure of the user's is touched or
redrawn, nothing needs closing; ``savefig`` renders with Agg (PNG) or the format's own backend.
They are drawn under :func:`style`: matplotlib's own defaults, not a ``matplotlibrc``'s (the
current folder's, the user's), so the files are the same wherever they are drawn and no
``text.usetex`` runs LaTeX; the user's settings are back on exit.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

from ._io import atomic_write_bytes

__all__ = ["figure", "style", "save"]


def figure(**kw):
    """A new ``matplotlib.figure.Figure`` (``kw``: ``figsize``, ``layout`` ...)."""
    from matplotlib.figure import Figure

    return Figure(**kw)


@contextlib.contextmanager
def style(rc: dict | None = None):
    """matplotlib's defaults (``style.context("default")``), then ``rc``, for the block."""
    import matplotlib
    import matplotlib.style

    with matplotlib.style.context("default"), matplotlib.rc_context(rc or {}):
        yield


def save(fig, path: str | os.PathLike, **kw) -> Path:
    """``fig.savefig`` into memory, then :func:`~tiltquad._io.atomic_write_bytes` to ``path`` (a
    temporary file and a rename: never half a file); ``kw`` go to ``savefig`` (``format``,
    ``dpi``, ``metadata`` ...)."""
    buf = io.BytesIO()
    fig.savefig(buf, **kw)
    return atomic_write_bytes(path, buf.getvalue())
