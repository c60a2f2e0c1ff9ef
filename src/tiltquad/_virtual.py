"""The virtual-input algebra shared by trim and allocation: the wrench map, its closed-form
inverse, the feasible sets, and the way back to rotor speeds and tilts.

Rotor i produces ``X_i = kp Ω_i² sin α_i`` along its arm and ``Z_i = kp Ω_i² cos α_i`` along z_B.
For a fixed ``Z_i`` the limits ``hypot(X_i, Z_i) <= Tm`` (``Tm = kp omega_max²``) and
``|atan2(X_i, Z_i)| <= A`` (``A = alpha_max``) leave ``X_i`` in a union of at most two closed
intervals; for an opposite pair with ``X_i - X_j = f`` the free "squeeze" ``x = X_i`` lies in the
intersection of two such sets, shifted. Intervals are tuples ``(lo, hi)``.

The body thrust force and the thrust plus rotor drag moment are linear in ``(X, Z)`` (derivation
in :mod:`tiltquad.trim`): with ``c = b / kp`` (m) and the arm ``l``, the four ``Z_i`` are fixed
by ``(F_z, M_x + c F_x, M_y - c F_y, M_z)`` (:func:`z_of`), the differences ``X1 - X3 = F_x`` and
``X2 - X4 = F_y`` are fixed, and the squeezes ``X1 + X3``, ``X2 + X4`` are free
(:func:`least_norm` sets them to zero). :func:`inputs` maps ``(X, Z)`` back to ``u = [Ω, α]``.
"""

from __future__ import annotations

import math

from .state import SPIN_SIGNS

__all__ = ["limits", "rotor_set", "pair_set", "nearest", "z_of", "least_norm", "inputs"]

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


def z_of(fx, fy, fz, mx, my, mz, c: float, l: float, w=None, Tm: float | None = None):
    """The four ``Z_i`` (N) of the body force ``(fx, fy, fz)`` (N) and moment ``(mx, my, mz)`` (N m).

    Linear in the wrench unless ``Tm`` is given (``c = 0`` only). For ``c > 0`` they are unique.
    For ``c = 0`` the free direction ``(Z1 + Z3) - (Z2 + Z4)`` is 0 without weights (the
    least-norm choice and the limit ``b → 0⁺``); with ``w`` (8 weights of ``X1..X4, Z1..Z4``) it
    takes its weighted least-squares value, then (if ``Tm`` is given) the value nearest to it that
    keeps every ``Z_i`` in ``[0, Tm]``, when one exists.
    """
    h24 = 0.5 * (mx + c * fx) / l   # (Z2 - Z4) / 2
    h31 = 0.5 * (my - c * fy) / l   # (Z3 - Z1) / 2
    q = 0.25 * fz
    if c > 0.0:
        e = -0.25 * mz / c          # ((Z1 + Z3) - (Z2 + Z4)) / 4
    elif w is None:
        e = 0.0
    else:
        z0 = (q - h31, q + h24, q + h31, q - h24)
        e = -(w[4] * z0[0] - w[5] * z0[1] + w[6] * z0[2] - w[7] * z0[3]) / (w[4] + w[5] + w[6] + w[7])
        if Tm is not None:
            lo = max(-z0[0], -z0[2], z0[1] - Tm, z0[3] - Tm)
            hi = min(Tm - z0[0], Tm - z0[2], z0[1], z0[3])
            if lo <= hi:
                e = min(max(e, lo), hi)
    return (q + e - h31, q - e + h24, q + e + h31, q - e - h24)


def least_norm(F, M, c: float, l: float):
    """Least-norm ``(X, Z)`` (4-tuples, N) producing body thrust force ``F`` and moment ``M``.

    The closed-form pseudo-inverse of the 6×8 map (``X1 + X3 = 0``, ``X2 + X4 = 0``; for
    ``c = 0`` also ``Z1 + Z3 = Z2 + Z4``).
    """
    fx, fy, fz = F
    X = (0.5 * fx, 0.5 * fy, -0.5 * fx, -0.5 * fy)
    return X, z_of(fx, fy, fz, M[0], M[1], M[2], c, l)


def inputs(X, Z, params, idle=(0.0, 0.0, 0.0, 0.0)) -> tuple[list[float], list[float]]:
    """``u = [Ω, α]`` (8 floats) and the thrusts ``T_i = hypot(X_i, Z_i)`` (N) of virtual inputs.

    ``Ω_i = s_i sqrt(T_i / kp)`` and ``α_i = atan2(X_i, Z_i)``, rounding at an active limit clamped
    to it (ulps); a rotor with zero thrust gets ``Ω_i = 0`` and the tilt ``idle[i]`` (rad, clamped
    to ``alpha_max``).
    """
    kp, wmax, A = params.kp, params.omega_max, params.alpha_max
    u = [0.0] * 8
    T = [0.0] * 4
    for k in range(4):
        T[k] = t = math.hypot(X[k], Z[k])
        if t > 0.0:
            u[k] = SPIN_SIGNS[k] * min(math.sqrt(t / kp), wmax)
            a = math.atan2(X[k], Z[k])
        else:
            a = idle[k]
        u[4 + k] = max(-A, min(a, A))
    return u, T
