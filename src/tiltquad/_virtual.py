"""Feasible sets of the virtual inputs, shared by trim and allocation.

Rotor i produces ``X_i = kp Ω_i² sin α_i`` along its arm and ``Z_i = kp Ω_i² cos α_i`` along z_B.
For a fixed ``Z_i`` the limits ``hypot(X_i, Z_i) <= Tm`` (``Tm = kp omega_max²``) and
``|atan2(X_i, Z_i)| <= A`` (``A = alpha_max``) leave ``X_i`` in a union of at most two closed
intervals; for an opposite pair with ``X_i - X_j = f`` the free "squeeze" ``x = X_i`` lies in the
intersection of two such sets, shifted. Intervals are tuples ``(lo, hi)``.
"""

from __future__ import annotations

import math

__all__ = ["limits", "rotor_set", "pair_set", "nearest"]

_HALF_PI = 0.5 * math.pi


def limits(A: float, Tm: float, tol: float = 0.0) -> tuple[float, float, float, float]:
    """``(A, tan A, Tm, tol)``: the tilt bound (rad), its tangent (inf from 90°), the thrust
    bound (N, may be inf) and a rounding tolerance (N) at ``Z = 0`` and ``|Z| = Tm``."""
    return (A, math.tan(A) if A < _HALF_PI else math.inf, Tm, tol)


def rotor_set(Z: float, lim) -> tuple[tuple[float, float], ...]:
    """Intervals of ``X`` with ``hypot(X, Z) <= Tm`` and ``|atan2(X, Z)| <= A``."""
    A, tanA, Tm, tol = lim
    if -tol <= Z < 0.0:
        Z = 0.0
    r = Tm * Tm - Z * Z
    if r < 0.0:
        if abs(Z) - Tm > tol:
            return ()
        r = 0.0
    Xt = math.sqrt(r)
    if Z > 0.0:
        L = min(Z * tanA, Xt)
        return ((-L, L),)
    if Z == 0.0:  # |α| = 90° unless X = 0 (then the rotor is stopped and α is free)
        return ((-Xt, Xt),) if A >= _HALF_PI else ((0.0, 0.0),)
    if A <= _HALF_PI:  # Z < 0: the thrust would point below the rotor plane
        return ()
    L = -Z * math.tan(math.pi - A)  # |α| = π - atan(|X| / |Z|) <= A  <=>  |X| >= L
    if L > Xt:
        return ()
    return ((-Xt, Xt),) if L == 0.0 else ((-Xt, -L), (L, Xt))


def pair_set(f: float, Zi: float, Zj: float, lim) -> list[tuple[float, float]]:
    """Feasible ``x = X_i`` of an opposite pair with ``X_i - X_j = f``."""
    Si = rotor_set(Zi, lim)
    if not Si:
        return []
    out = []
    for b0, b1 in rotor_set(Zj, lim):
        b0, b1 = b0 + f, b1 + f
        for a0, a1 in Si:
            lo, hi = max(a0, b0), min(a1, b1)
            if lo <= hi:
                out.append((lo, hi))
    return out


def nearest(intervals, t: float) -> float:
    """Point of a non-empty union of intervals nearest to ``t`` (the first one on a tie)."""
    best = None
    for lo, hi in intervals:
        p = min(max(t, lo), hi)
        if best is None or abs(p - t) < abs(best - t):
            best = p
    return best
