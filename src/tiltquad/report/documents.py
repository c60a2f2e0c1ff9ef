"""Result folders that hold one JSON document and no flight: an envelope, a robustness study, an
allocation comparison. The report renders each as its own section; the static figures skip them.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from .allocation_section import is_allocation_dir, load_allocation
from .envelope_section import is_envelope_dir, load_envelope
from .robustness_section import is_robustness_dir, load_robustness

__all__ = ["DOCUMENTS", "document_loader"]

#: ``(is it one, load it)`` per kind, tried in this order.
DOCUMENTS = ((is_envelope_dir, load_envelope), (is_robustness_dir, load_robustness),
             (is_allocation_dir, load_allocation))


def document_loader(path: str | os.PathLike) -> Callable | None:
    """The loader of the folder ``path`` if it holds one of :data:`DOCUMENTS`, else ``None``."""
    return next((load for is_kind, load in DOCUMENTS if is_kind(path)), None)
