"""Submodules as attributes of their package, imported on first use (PEP 562).

``import tiltquad`` imports no submodule (:mod:`tiltquad` names are lazy), so ``tq.control.schedule``
exists only once something has imported it; each package's ``__getattr__`` imports it then, so
attribute access never depends on what happened to be imported before.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from types import ModuleType


def submodule(package: str, name: str) -> ModuleType:
    """The module ``package.name``; AttributeError when there is none (as for any missing name)."""
    if not name.startswith("__"):
        try:
            return importlib.import_module(f"{package}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{package}.{name}":
                raise
    raise AttributeError(f"module {package!r} has no attribute {name!r}")


def submodules(package: str) -> Callable[[str], ModuleType]:
    """The ``__getattr__`` of ``package`` (its ``__name__``): :func:`submodule` of that package."""
    def __getattr__(name: str) -> ModuleType:
        return submodule(package, name)

    return __getattr__
