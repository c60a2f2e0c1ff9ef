"""The strict-hover envelope over roll and pitch (issue 12, item 2)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, shown
from ..params import VehicleParams
from ._common import fibonacci, require_weight
from .wrench import WrenchSet, wrench_set

__all__ = ["HoverEnvelope", "hover_envelope"]


@dataclass(frozen=True, kw_only=True, eq=False)
class HoverEnvelope:
    """Strict hovers over a (φ, θ) grid.

    Attributes
    ----------
    phi, theta : ndarray (n,), (m,)
        Grid of roll and pitch, rad: the multiples of ``step_deg`` within -90° to 90°.
    feasible : ndarray (n, m) of bool
        A strict hover exists at ``(phi[i], theta[j])`` within the limits (exact test).
    margin : ndarray (n, m)
        Its wrench margin (scaled metric, see :class:`WrenchSet`); NaN where infeasible.
    pitch_range, roll_range : (float, float) or None
        Feasible interval of θ at φ = 0 and of φ at θ = 0, rad, boundaries by bisection on the
        exact test (to 1e-12 rad); None if the line holds no strict hover at the grid points.
    max_pitch, max_roll : float or None
        The largest ``|θ|`` (resp. ``|φ|``) of those intervals, rad.
    best_attitude : (float, float) or None
        ``(φ, θ)`` of the largest margin, rad: over the grid, or for a lower-dimensional hover set
        (after a failure) over that set (see :func:`failed_hover`).
    best_margin : float
        Its margin (NaN if none).
    hover_dim : int
        Dimension of the set of hover thrust directions: 2 nominally, 1 after one failure (the
        grid then holds strict hovers only to rounding), 0 for two adjacent failures, -1 none.
    """

    phi: np.ndarray
    theta: np.ndarray
    feasible: np.ndarray
    margin: np.ndarray
    pitch_range: tuple[float, float] | None
    roll_range: tuple[float, float] | None
    max_pitch: float | None
    max_roll: float | None
    best_attitude: tuple[float, float] | None
    best_margin: float
    hover_dim: int

    def __post_init__(self) -> None:
        for name in ("phi", "theta", "feasible", "margin"):
            a = np.array(getattr(self, name))
            a.setflags(write=False)
            object.__setattr__(self, name, a)


def _bisect_edge(ok, a_in: float, a_out: float) -> float:
    """Boundary between a feasible ``a_in`` and an infeasible ``a_out`` of the predicate ``ok``."""
    for _ in range(200):
        mid = 0.5 * (a_in + a_out)
        if mid in (a_in, a_out):
            break
        if ok(mid):
            a_in = mid
        else:
            a_out = mid
    return a_in


def _line_range(ws: WrenchSet, ok_line, grid: np.ndarray, feas_line: np.ndarray):
    """Feasible interval around the level attitude along one grid line (θ or φ), or None."""
    if not feas_line.any():
        return None
    idx = np.flatnonzero(feas_line)
    i0 = idx[np.argmin(np.abs(grid[idx]))]
    lo_i, hi_i = i0, i0
    while lo_i > 0 and feas_line[lo_i - 1]:
        lo_i -= 1
    while hi_i < len(grid) - 1 and feas_line[hi_i + 1]:
        hi_i += 1
    lo = grid[lo_i] if lo_i == 0 else _bisect_edge(ok_line, grid[lo_i], grid[lo_i - 1])
    hi = grid[hi_i] if hi_i == len(grid) - 1 else _bisect_edge(ok_line, grid[hi_i], grid[hi_i + 1])
    return (float(lo), float(hi))


#: Finest grid step of :func:`hover_envelope`, degrees (721 x 721 attitudes).
MIN_STEP_DEG = 0.25


def hover_envelope(params: VehicleParams, *, failed_rotors: Iterable[int] = (), stuck_tilts=None,
                   step_deg: float = 1.0) -> HoverEnvelope:
    """Where a strict hover exists over roll and pitch in [-90°, 90°], and with which margin.

    Parameters
    ----------
    params : VehicleParams
    failed_rotors, stuck_tilts
        As :func:`wrench_set`.
    step_deg : float
        Grid step, degrees, in [:data:`MIN_STEP_DEG`, 90]; the grid is ``k step_deg`` within ±90°.

    Returns
    -------
    HoverEnvelope
        Yaw does not matter (the hover wrench depends on φ and θ only). For the nominal vehicle
        ``max_pitch = max_roll = atan(l kp / (2 b))`` when thrust allows (79.34°, default vehicle).
    """
    try:
        step = float(step_deg)
    except (TypeError, ValueError):
        raise InputError(f"step_deg = {shown(step_deg)}: must be a real number") from None
    if not (math.isfinite(step) and MIN_STEP_DEG <= step <= 90.0):  # (1e-3 asked numpy for 241 GiB)
        raise InputError(f"step_deg = {step!r}: must be in [{MIN_STEP_DEG:g}, 90] (a map of 0.25° takes minutes)")
    ws = wrench_set(params, failed_rotors=failed_rotors, stuck_tilts=stuck_tilts)
    require_weight(params)
    n = int(math.floor(90.0 / step * (1.0 + 1e-12)))  # within ±90° (round() gave ±120° for a 60° step)
    grid = np.radians(np.linspace(-n * step, n * step, 2 * n + 1))
    PH, TH = np.meshgrid(grid, grid, indexing="ij")
    W = ws.hover_wrench(PH, TH).reshape(-1, 6)
    feas = ws.contains(W)
    marg = np.full(W.shape[0], np.nan)
    if feas.any():
        marg[feas] = ws.margin(W[feas])
    feas = feas.reshape(PH.shape)
    marg = marg.reshape(PH.shape)
    i0 = n  # index of 0 in the grid
    pr = _line_range(ws, lambda t: bool(ws.contains(ws.hover_wrench(0.0, t), tol=0.0)), grid, feas[i0, :])
    rr = _line_range(ws, lambda p: bool(ws.contains(ws.hover_wrench(p, 0.0), tol=0.0)), grid, feas[:, i0])
    dim = hover_basis(ws).shape[1] - 1
    if dim == 2 and np.isfinite(marg).any():
        k = int(np.nanargmax(marg))
        best, best_m = (float(PH.flat[k]), float(TH.flat[k])), float(marg.flat[k])
    else:
        s = best_strict(ws)
        best, best_m = (s[0], float(s[1])) if s is not None else (None, math.nan)
        if best is not None:
            best = (best[0], best[1])
    return HoverEnvelope(
        phi=grid, theta=grid, feasible=feas, margin=marg, pitch_range=pr, roll_range=rr,
        max_pitch=None if pr is None else max(abs(pr[0]), abs(pr[1])),
        max_roll=None if rr is None else max(abs(rr[0]), abs(rr[1])),
        best_attitude=best, best_margin=best_m, hover_dim=dim,
    )


def hover_basis(ws: WrenchSet) -> np.ndarray:
    """Orthonormal basis (3, q) of the forces F with (F, 0) in the set's span (scaled coordinates)."""
    Q = ws._Q
    C = (np.eye(6) - Q @ Q.T)[:, :3]
    _, sv, vt = np.linalg.svd(C)
    r = int(np.sum(sv > 1e-10))
    return vt[r:].T


def _attitude_of(Fhat: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (rad) whose ``Rᵀ e_z`` is the unit body vector ``Fhat``."""
    theta = -math.asin(max(-1.0, min(1.0, float(Fhat[0]))))
    phi = math.atan2(float(Fhat[1]), float(Fhat[2]))
    return phi, theta


def best_strict(ws: WrenchSet):
    """``((φ, θ), margin)`` of the largest-margin strict hover, searched over the unit hover
    forces in the span (a point pair, a circle of 1440 or a sphere of 3,000 samples, a finer local
    sample around the best, then a pattern search on the sphere down to 1e-8 rad), or None."""
    Bf = hover_basis(ws)
    q = Bf.shape[1]
    if q == 0:
        return None
    mg = ws.params.m * ws.params.g

    def evaluate(Fh):
        W = np.concatenate([mg * Fh, np.zeros_like(Fh)], -1)
        ok = ws.contains(W)
        m = np.full(len(Fh), -np.inf)
        if ok.any():
            m[ok] = ws.margin(W[ok])
        return m

    if q == 1:
        Fh = np.array([Bf[:, 0], -Bf[:, 0]])
    elif q == 2:
        a = np.linspace(0, 2 * math.pi, 1440, endpoint=False)
        Fh = np.cos(a)[:, None] * Bf[:, 0] + np.sin(a)[:, None] * Bf[:, 1]
    else:
        Fh = fibonacci(3000)
    m = evaluate(Fh)
    k = int(np.argmax(m))
    if not np.isfinite(m[k]):
        return None
    if q >= 2:  # finer local sample around the best
        spread = 2 * math.pi / 1440 if q == 2 else 0.03
        rng = np.random.default_rng(3)
        loc = Fh[k] + spread * rng.standard_normal((400, 3)) @ (Bf @ Bf.T)
        loc /= np.linalg.norm(loc, axis=1, keepdims=True)
        ml = evaluate(loc)
        j = int(np.argmax(ml))
        if ml[j] > m[k]:
            Fh, m, k = loc, ml, j
        best, m_best = _pattern_search(evaluate, Fh[k], float(m[k]), Bf, rng)
        return _attitude_of(best), m_best
    return _attitude_of(Fh[k]), float(m[k])


def _pattern_search(evaluate, F0, m0, Bf, rng, *, step=0.01, stop=1e-8, n_random=8, max_rounds=200):
    """Maximise ``evaluate`` (batched, unit hover forces in the span of ``Bf``) from ``F0``: each
    round tries the tangent axes both ways and ``n_random`` random tangent directions at radius
    ``step`` (rad), moves to the best if it improves, else halves ``step``; stops below ``stop``.
    (The sample grids alone left the nominal vehicle's optimum, level by symmetry, 0.13° off.)"""
    F, m = F0 / np.linalg.norm(F0), m0
    for _ in range(max_rounds):
        if step < stop:
            break
        T = Bf - np.outer(F, F @ Bf)                      # the span's directions tangent at F
        U, sv, _ = np.linalg.svd(T, full_matrices=False)
        T = U[:, sv > 1e-9]
        dirs = np.concatenate([T.T, -T.T, rng.standard_normal((n_random, T.shape[1])) @ T.T])
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        cand = np.cos(step) * F + np.sin(step) * dirs
        mc = evaluate(cand)
        j = int(np.argmax(mc))
        if mc[j] > m:
            F, m = cand[j] / np.linalg.norm(cand[j]), float(mc[j])
        else:
            step *= 0.5
    return F, m


