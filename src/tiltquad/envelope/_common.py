"""Shared helpers of :mod:`tiltquad.envelope`: input checks, fixed direction samples, kinds."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ..errors import InputError, shown

FREE, STUCK, FAILED = 0, 1, 2
SPAN_TOL = 1e-9
N_DIRS = 2000




def rotor_number(k) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= int(k) <= 4:
        raise InputError(f"rotor number {shown(k)}: must be an integer 1..4")
    return int(k)


def unit_sphere(n: int, dim: int, seed: int = 12) -> np.ndarray:
    """``n`` fixed pseudo-random unit vectors (n, dim), plus the ± coordinate axes first."""
    rng = np.random.default_rng(seed)
    y = rng.standard_normal((n, dim))
    y = np.concatenate([np.eye(dim), -np.eye(dim), y])
    return y / np.linalg.norm(y, axis=1, keepdims=True)


def decouple(N: np.ndarray, owner) -> np.ndarray | None:
    """A nullspace basis in which each rotor's variables depend on one coordinate, or None."""
    k = N.shape[1] if N.size else 0
    if k <= 1:
        return N if N.size else np.zeros((len(owner), 0))
    dirs = []
    for i in sorted(set(owner)):
        rows = N[[c for c, o in enumerate(owner) if o == i]]
        if np.abs(rows).max() <= 1e-12:
            continue
        _, sv, vt = np.linalg.svd(rows)
        if sv.size > 1 and sv[1] > 1e-10 * sv[0]:
            return None
        u = vt[0]
        if not any(abs(u @ d) > 1 - 1e-9 for d in dirs):
            dirs.append(u)
    if len(dirs) != k:
        return None
    C = np.linalg.inv(np.array(dirs))
    Nd = N @ C
    Nd[np.abs(Nd) < 1e-13] = 0.0
    return Nd


def fibonacci(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors (n, 3) on the sphere (deterministic)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    a = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(a), r * np.sin(a), z], -1)


def stuck_items(stuck_tilts) -> tuple[tuple[int, float], ...]:
    if stuck_tilts is None:
        return ()
    if not isinstance(stuck_tilts, Mapping):
        raise InputError(f"stuck_tilts = {shown(stuck_tilts)}: must be a mapping rotor -> tilt (rad)")
    return tuple(stuck_tilts.items())




def require_weight(params) -> None:
    """A hover needs a weight to hold: with ``m g = 0`` every hover is the zero wrench and the
    margins, in units of ``m g``, mean nothing; a one-line InputError."""
    if not params.m * params.g > 0.0:
        raise InputError(f"g = {params.g!r} m/s^2: a hover (and its margin, in units of the weight m g) needs "
                         "g > 0")
