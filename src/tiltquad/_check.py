"""Argument checks shared by the public entry points: one-line errors that name the argument.

A number or array argument must be real (a ``complex`` is refused, never silently cast), finite
unless the caller says otherwise, and of the expected shape. This is the one set of validators of
the package: :func:`real_array`, :func:`real_vector`, :func:`rows` (arrays); :func:`real_number`,
:func:`positive`, :func:`nonnegative` (numbers); :func:`integer`, :func:`flag` and
:func:`instance`; :func:`time_grid` and :func:`steps_of` (a simulation's time grid). Each raises
``error`` (default :class:`~tiltquad.errors.InputError`) with one line naming ``name``; a caller
that owes its users another wording catches it and raises its own.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from .errors import InputError, shown

_F64 = np.dtype(np.float64)
_MULTIPLE_RTOL = 1e-9
#: Most integration steps one run may plan (``t_final / dt``; about a minute of RK4 per 10^6).
MAX_STEPS = 10**8
#: Smallest integration step, s.
MIN_DT = 1e-9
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
        if isinstance(value, (list, tuple)) and any(isinstance(v, (bool, np.bool_)) for v in value):
            # (numpy reads [True, 0, 6.0] as numbers; a bool array is refused below)
            raise error(f"{name} = {shown(value)}: must be real numbers, not bool")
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


def real_vector(value: Any, name: str, size: int, *, error: type[Exception] = InputError) -> list[float]:
    """``value`` as ``size`` finite floats (a list).

    Messages: ``"<name> = <value>: must be <size> real numbers"`` (not numbers, complex, ragged)
    or ``"... must be <size> finite real numbers"`` (wrong shape or non-finite).
    """
    try:
        a = real_array(value, name, finite=False, error=error)
    except error:
        raise error(f"{name} = {shown(value)}: must be {size} real numbers") from None
    out = a.tolist()
    if a.shape != (size,) or not all(map(math.isfinite, out)):
        raise error(f"{name} = {shown(value)}: must be {size} finite real numbers")
    return out


def rows(value: Any, name: str, width: int, *, n: int | None = None,
         error: type[Exception] = InputError) -> np.ndarray:
    """``(1, width)`` or ``(k, width)`` finite float64 rows from ``(width,)`` or ``(k, width)``.

    Parameters
    ----------
    value : array_like
        One row for every vehicle, or one row per vehicle.
    name : str
    width : int
        Entries per row.
    n : int, optional
        Number of vehicles: ``k`` must be 1 or ``n``.
    """
    try:
        a = real_array(value, name, finite=False, error=error)
    except error:
        raise error(f"{name} must be an array of shape ({width},) or (N, {width}), "
                    f"got {type(value).__name__}") from None
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != width or a.shape[0] < 1:
        raise error(f"{name} must have shape ({width},) or (N, {width}), got {np.shape(value)}")
    if n is not None and a.shape[0] not in (1, n):
        raise error(f"{name} has {a.shape[0]} rows, expected 1 or N = {n}")
    if not np.isfinite(a).all():
        i = int(np.argwhere(~np.isfinite(a))[0, 0])
        raise error(f"{name} must be finite (vehicle {i}: {shown(a[i].tolist())})")
    return a


def real_number(value: Any, name: str, *, finite: bool = True, error: type[Exception] = InputError) -> float:
    """``value`` as a float (int, float or numpy real scalar; bool and complex refused).

    ``finite=False`` admits ``±inf`` (a limit that may be absent) but still refuses NaN.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(f"{name} = {shown(value)}: must be a real number")
    try:
        out = float(value)
    except (TypeError, ValueError, OverflowError):
        raise error(f"{name} = {shown(value)}: must be a real number") from None
    if math.isnan(out) and not finite:
        raise error(f"{name} = {shown(value)}: must be a number")
    if finite and not math.isfinite(out):
        raise error(f"{name} = {shown(value)}: must be finite")
    return out


def positive(value: Any, name: str, *, finite: bool = True, error: type[Exception] = InputError) -> float:
    """:func:`real_number` that is ``> 0``: ``"<name> = <value>: must be > 0"``."""
    out = real_number(value, name, finite=finite, error=error)
    if not out > 0.0:
        raise error(f"{name} = {out!r}: must be > 0")
    return out


def nonnegative(value: Any, name: str, *, finite: bool = True, error: type[Exception] = InputError) -> float:
    """:func:`real_number` that is ``>= 0``: ``"<name> = <value>: must be >= 0"``."""
    out = real_number(value, name, finite=finite, error=error)
    if not out >= 0.0:
        raise error(f"{name} = {out!r}: must be >= 0")
    return out


def integer(value: Any, name: str, *, minimum: int | None = None, maximum: int | None = None,
            error: type[Exception] = InputError) -> int:
    """``value`` as an int (Python or numpy integer; bool refused) in ``[minimum, maximum]``.

    Message: ``"<name> = <value>: must be an integer >= <minimum> and <= <maximum>"``.
    """
    ok = not isinstance(value, bool) and isinstance(value, (int, np.integer))
    if not ok or (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        bound = "" if minimum is None else f" >= {minimum}"
        bound += "" if maximum is None else (" and" if bound else "") + f" <= {maximum}"
        raise error(f"{name} = {shown(value)}: must be an integer{bound}")
    return int(value)


def flag(value: Any, name: str, *, error: type[Exception] = InputError) -> bool:
    """``value`` if it is ``True`` or ``False``: ``"<name> = <value>: must be True or False"``."""
    if not isinstance(value, bool):
        raise error(f"{name} = {shown(value)}: must be True or False")
    return value


def instance(value: Any, cls: type, name: str, *, error: type[Exception] = InputError) -> Any:
    """``value`` if it is a ``cls``: ``"<name> must be a <cls>, got <type>"`` (``an`` before a vowel)."""
    if not isinstance(value, cls):
        article = "an" if cls.__name__[:1] in "AEIOU" else "a"
        raise error(f"{name} must be {article} {cls.__name__}, got {type(value).__name__}")
    return value


def steps_of(value: float, dt: float, name: str) -> int:
    """``value`` (s) as a whole number of steps ``dt`` (s), at most ``MAX_STEPS``; InputError if it is not one."""
    ratio = value / dt
    if ratio > MAX_STEPS * (1.0 + _MULTIPLE_RTOL):
        if name == "t_final":
            raise InputError(f"dt = {dt!r} s and t_final = {value!r} s make {ratio:.4g} steps; the limit is "
                             f"{MAX_STEPS:.0e} steps (take a larger dt or a shorter t_final)")
        raise InputError(f"{name} = {value!r} s is {ratio:.4g} steps of dt = {dt!r} s; the limit is {MAX_STEPS:.0e}")
    n = round(ratio)
    if n < 1 or abs(n * dt - value) > _MULTIPLE_RTOL * value:
        raise InputError(f"{name} = {value!r} s is not an integer multiple of dt = {dt!r} s")
    return int(n)


def time_grid(t_final, dt, controller_dt) -> tuple[float, float, int, float, int]:
    """Validated ``(t_final, dt, steps, controller period, steps per controller update)``.

    ``dt >= MIN_DT`` and at most ``MAX_STEPS`` steps (and controller periods of at most that
    many steps), so a typo cannot plan hours of work or exhaust memory.
    """
    t_final = positive(t_final, "t_final")
    dt = positive(dt, "dt")
    if dt < MIN_DT:
        raise InputError(f"dt = {dt!r} s is below the smallest step {MIN_DT:g} s")
    if dt > t_final * (1.0 + _MULTIPLE_RTOL):
        raise InputError(f"dt = {dt!r} s is longer than t_final = {t_final!r} s")
    n_steps = steps_of(t_final, dt, "t_final")
    cdt = dt if controller_dt is None else positive(controller_dt, "controller_dt")
    return t_final, dt, n_steps, cdt, steps_of(cdt, dt, "controller_dt")


def spin_signs(speeds, name: str, *, tol=0.0, what: str = "") -> None:
    """One-line InputError for the first rotor speed of the other spin sign than its rotor's
    (``state.SPIN_SIGNS``; 0 passes): ``speeds`` (..., 4) rad/s, ``tol`` (broadcast, rad/s) the
    slack, ``what`` appended to the message."""
    if type(speeds) is list and len(speeds) == 4 and type(tol) is float:  # one vehicle's floats: no numpy
        w0, w1, w2, w3 = speeds
        if (type(w0) is float and type(w1) is float and type(w2) is float and type(w3) is float
                and w0 >= -tol and w1 <= tol and w2 >= -tol and w3 <= tol):  # SPIN_SIGNS = (+, -, +, -)
            return  # (anything else, a refusal included, takes the array path below)
    from .state import SPIN_SIGNS

    w = np.asarray(speeds, dtype=np.float64)
    bad = np.argwhere(w * np.asarray(SPIN_SIGNS) < -np.asarray(tol))
    if bad.size:
        idx = tuple(int(k) for k in bad[0])
        r = idx[-1]
        raise InputError(f"{name}[{', '.join(map(str, idx))}] = {float(w[idx])!r} rad/s: rotor {r + 1} spins "
                         f"{'+-'[SPIN_SIGNS[r] < 0]} (SPIN_SIGNS)" + (f"; {what}" if what else ""))
