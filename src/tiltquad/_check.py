"""Argument checks shared by the public entry points: one-line errors that name the argument.

A number or array argument must be real (a ``complex`` is refused, never silently cast), finite
unless the caller says otherwise, and of the expected shape.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from .errors import InputError, shown

_F64 = np.dtype(np.float64)
_REAL_KINDS = "iuf"  # integer, unsigned, float; not bool, complex, strings or bytes


def real_array(value: Any, name: str, size: int | None = None, *, finite: bool = True,
               error: type[Exception] = InputError) -> np.ndarray:
    """``value`` as a float64 array (not copied if it already is one).

    Parameters
    ----------
    value : array_like
        Real numbers (int or float; bool, complex, str and non-numeric objects are refused).
    name : str
        The argument's name, for the message.
    size : int, optional
        Require shape ``(size,)``.
    finite : bool
        Refuse NaN and infinities.
    error : exception class
        Raised with one line naming ``name`` (default :class:`~tiltquad.errors.InputError`).
    """
    if type(value) is np.ndarray and value.dtype is _F64:
        a = value
    else:
        try:
            a = np.asarray(value)
        except (TypeError, ValueError, OverflowError):  # ragged lists and the like
            raise error(f"{name} = {shown(value)}: must be real numbers") from None
        if a.dtype.kind == "O":
            try:
                a = a.astype(np.float64)
            except (TypeError, ValueError, OverflowError):
                raise error(f"{name} = {shown(value)}: must be real numbers") from None
        elif a.dtype.kind not in _REAL_KINDS:
            what = "complex" if a.dtype.kind == "c" else a.dtype.name
            raise error(f"{name} = {shown(value)}: must be real numbers, not {what}")
        else:
            a = a.astype(np.float64, copy=False)
    if size is not None and a.shape != (size,):
        raise error(f"{name} must have shape ({size},), got {a.shape}")
    if finite and not np.isfinite(a).all():
        raise error(f"{name} must be finite, got {shown(a.tolist())}")
    return a


def real_number(value: Any, name: str, *, error: type[Exception] = InputError) -> float:
    """``value`` as a finite float (int, float or numpy real scalar; bool and complex refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(f"{name} = {shown(value)}: must be a real number")
    try:
        out = float(value)
    except (TypeError, ValueError, OverflowError):
        raise error(f"{name} = {shown(value)}: must be a real number") from None
    if not math.isfinite(out):
        raise error(f"{name} = {shown(value)}: must be finite")
    return out
