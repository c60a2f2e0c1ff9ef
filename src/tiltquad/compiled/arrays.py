"""Per-vehicle arrays for the compiled kernels: ``(N, rows)`` views, strides, and their checks.

Every batched call takes its data per vehicle, ``(N, rows)`` float64 with one row per vehicle, or
one row ``(rows,)`` shared by all; :func:`vehicle_rows` is the one coercion of such arguments (for
the open-loop kernel and :func:`tiltquad.simulate_batch`). C addresses an array by element
strides (:func:`strides`), so views are passed without copies where their strides allow.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..params import VehicleParams
from ..state import MODEL_PARAM_NAMES

__all__ = ["vehicle_rows", "param_values", "param_vehicles", "soa_rows", "strides", "writable_target",
           "usable", "thread_count"]


def usable(a: np.ndarray, in_place: str | None = None) -> np.ndarray:
    """``a`` itself if C can address it by element strides, else a contiguous copy (or, for an
    array named ``in_place`` that must be written in place, a ValueError)."""
    if a.flags.aligned and all(st % 8 == 0 for st in a.strides):
        return a
    if in_place:
        raise ValueError(f"{in_place} must be addressable in place (aligned float64 elements)")
    return np.ascontiguousarray(a)


def vehicle_rows(value, rows: int, name: str, n: int | None = None, *, finite: bool = False,
                 empty: bool = True) -> np.ndarray:
    """``value`` given as ``(N, rows)``, ``(1, rows)`` or ``(rows,)`` as a float64 ``(N|1, rows)`` view.

    Parameters
    ----------
    value : array_like
    rows : int
        Components per vehicle.
    name : str
        The argument's name, for the one-line :class:`~tiltquad.errors.InputError`.
    n : int, optional
        The number of vehicles: one row is then broadcast to ``(n, rows)`` (a zero stride, no
        copy), any other count than 1 or ``n`` is refused. None: ``(1, rows)`` or ``(N, rows)``
        as given.
    finite : bool
        Refuse NaN and infinities (naming the first vehicle that has one).
    empty : bool
        Accept ``N = 0``.

    Returns
    -------
    ndarray (N|1, rows)
        No copy where C can address ``value`` as it is (:func:`usable`).
    """
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a real float64 array of shape (N, {rows}) or ({rows},), got "
                         f"{type(value).__name__}") from None
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != rows or (a.shape[0] < 1 and not empty):
        raise InputError(f"{name} must have shape (N, {rows}) or ({rows},), got {np.shape(value)}")
    if n is not None and a.shape[0] != n:
        if a.shape[0] != 1:
            raise InputError(f"{name} has {a.shape[0]} rows, expected 1 or N = {n}")
        a = np.broadcast_to(a, (n, rows))
    if finite and not np.all(np.isfinite(a)):
        i = int(np.argwhere(~np.isfinite(a))[0, 0])
        raise InputError(f"{name} must be finite (vehicle {i}: {a[i].tolist()})")
    return usable(a)


def param_values(p: VehicleParams) -> list[float]:
    """The model parameters of ``p`` in :data:`tiltquad.state.MODEL_PARAM_NAMES` order (SI)."""
    return [getattr(p, k) for k in MODEL_PARAM_NAMES]


def param_vehicles(params, n: int) -> np.ndarray:
    """Parameters as a (N, 12) view: a VehicleParams, a sequence of them, or an array (12,) or
    (N, 12) in :data:`tiltquad.state.MODEL_PARAM_NAMES` order."""
    if isinstance(params, VehicleParams):
        return vehicle_rows(param_values(params), len(MODEL_PARAM_NAMES), "params", n)
    if isinstance(params, (list, tuple)) and params and all(isinstance(p, VehicleParams) for p in params):
        return vehicle_rows([param_values(p) for p in params], len(MODEL_PARAM_NAMES), "params", n)
    return vehicle_rows(params, len(MODEL_PARAM_NAMES), "params", n)


def soa_rows(a, rows: int, name: str, n: int | None, *, in_place: bool = False) -> np.ndarray:
    """The (N, rows) view of a structure-of-arrays ndarray (rows, N) (any float64 strides)."""
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 2 and a.shape[0] == rows
            and (n is None or a.shape[1] == n)):
        want = f"({rows}, {'N' if n is None else n})"
        raise ValueError(f"{name} must be a float64 array of shape {want}, got "
                         f"{getattr(a, 'dtype', type(a).__name__)} {getattr(a, 'shape', '')}")
    return usable(a.T, name if in_place else None)


def strides(v: np.ndarray) -> tuple[int, int, int]:
    """(address, component stride, vehicle stride) in elements of an (N, rows) view."""
    return v.ctypes.data, v.strides[1] // 8, v.strides[0] // 8


def writable_target(v: np.ndarray, name: str, inputs) -> None:
    """Refuse an output ``v`` that is read-only, broadcast, or overlaps one of ``inputs``."""
    if not v.flags.writeable or (v.shape[0] > 1 and v.strides[0] == 0):
        raise ValueError(f"{name} must be a writable array with one row per vehicle")
    for other in inputs:
        if other is not None and np.may_share_memory(v, other):
            raise ValueError(f"{name} must not overlap the other arrays")


def thread_count(n_threads) -> int:
    """OpenMP threads for a kernel call: ``n_threads`` (an int >= 1), or 0 for the OpenMP
    default (all cores) when None."""
    if n_threads is None:
        return 0
    if isinstance(n_threads, bool) or not isinstance(n_threads, (int, np.integer)) or n_threads < 1:
        raise InputError(f"n_threads must be None or an int >= 1, got {n_threads!r}")
    return int(n_threads)
