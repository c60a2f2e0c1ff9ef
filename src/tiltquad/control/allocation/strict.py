"""Strict priorities of the ``wls`` allocator: lexicographic, each level in the nullspace of the previous.

:func:`tiltquad.control.allocators.solve` calls :func:`solve_strict` for ``method="wls",
priority="strict"``. Variables ``y = (τ, α)`` (8,) in the reach box ``[lo, hi]`` as in
:mod:`tiltquad.control.allocators`.

Each linearisation at ``y_k`` (``w(y) ≈ w_k + B_k (y - y_k)``) is solved level by level
(:data:`LEVELS`): moments ``(M_x, M_y, M_z)``, then the vertical force ``F_z``, then the lateral
force ``(F_x, F_y)``, each component scaled by ``1/(m g l)`` or ``1/(m g)``:

1. ``y₁ = argmin |A₁ y - b₁|²`` over the box;
2. ``y₂ = argmin |A₂ y - b₂|²`` over the box *and* ``A₁ y = A₁ y₁``: the optimal set of a convex
   least-squares problem over a box is exactly the box points with the same ``A₁ y``, so level 2
   moves only in the nullspace level 1 leaves (its linearised residual is kept, not traded);
3. ``y₃`` likewise under ``A₁ y = A₁ y₁, A₂ y = A₂ y₂``;
4. the tie-break, ``min |y - (γ ref + μ y_k)/(γ + μ)|²`` under all three equalities (the same
   reference and proximal terms as the weighted ``wls``): unique.

Each level is a least-squares problem with equality constraints and bounds, solved by a primal
active set (:func:`lsei_box`): on the free variables the step lies in the nullspace of the
equality rows (SVD, rank tolerance 1e-10 on unit-scaled rows) and is the minimum-norm least-squares
step there; fixed variables are released by their multipliers (equality multipliers by least
squares). The linearisation is re-solved at the new point (sequential QP); a step is accepted
when it lowers the strict priority-weighted error (:func:`~tiltquad.control.allocators.
priority_weights`, 1e4 per level: the merit only, the solution is lexicographic); if it does not,
the levels are solved once more at the trial point (a second-order correction: the curvature
error a step leaves in a higher level weighs 1e4-1e8 times a lower level's gain in the merit,
although the next linearisation removes it) and that point is taken if it lowers the error; else
the box trust region around ``y_k`` shrinks. At a fixed point the moments are met as well as the box
allows on the nonlinear model, the vertical force as well as that leaves, and so on.

That fixed point is one of the nonlinear path the lower levels' demands led to: where it leaves
the moments or the vertical force unmet, the levels are solved once more in stages (the moments
alone, then with the vertical force, then all, each from the last) and the lexically best end is
kept (:func:`solve_strict`). A hostile review found a lateral demand that had stopped the yaw
moment 2.4e-3 N m short although the moments alone were reachable
(``tests/test_alloc_strict.py``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["LEVELS", "lsei_box", "solve_strict"]

#: Wrench component indices per priority level, highest first: moments, vertical, lateral force.
LEVELS = ((3, 4, 5), (2,), (0, 1))
_RANK_TOL = 1e-10
# Squared scaled error under which a level counts as met (rounding floor).
_FLOOR = 1e-22
# Squared scaled error under which two ends tie on a level: each component within 1e-9 of its
# scale, what allocate reports as met (an end at 9e-20 lost to one at 2e-33 on the moments, and the
# moments-only stage, 17 N short of the vertical force, was returned for a demand exact meets).
_MET = 1e-18


def _nullspace(E: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n, k) of the nullspace of ``E`` (r, n); rows scaled to unit norm first."""
    n = E.shape[1]
    if E.shape[0] == 0 or n == 0:
        return np.eye(n)
    norms = np.sqrt(np.einsum("ij,ij->i", E, E))
    keep = norms > 0.0
    if not keep.any():
        return np.eye(n)
    En = E[keep] / norms[keep, None]
    _, s, vt = np.linalg.svd(En)
    rank = int(np.sum(s > _RANK_TOL * s[0]))
    return vt[rank:].T


def lsei_box(A: np.ndarray, b: np.ndarray, E: np.ndarray | None, lo: np.ndarray, hi: np.ndarray,
             x: np.ndarray, max_iter: int = 60) -> np.ndarray:
    """``min |A x - b|²`` over ``lo <= x <= hi`` keeping ``E x`` at its value at the start.

    ``A`` (m, n), ``b`` (m,), ``E`` (r, n) or None, bounds and the feasible start ``x`` (n,).
    Primal active set (module docstring); ``A`` may be rank-deficient on a free set (the
    minimum-norm step is taken). Returns the solution (n,).
    """
    n = x.size
    x = np.minimum(np.maximum(x, lo), hi)
    state = np.where(x <= lo, -1, np.where(x >= hi, 1, 0))
    state[lo >= hi] = -1
    for _ in range(max_iter):
        free = np.flatnonzero(state == 0)
        p = np.zeros(n)
        if free.size:
            N = np.eye(free.size) if E is None else _nullspace(E[:, free])
            if N.shape[1]:
                M = A[:, free] @ N
                z = np.linalg.lstsq(M, b - A @ x, rcond=1e-12)[0]
                p[free] = N @ z
        pf = p[free]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(pf > 0.0, (hi[free] - x[free]) / pf, np.where(pf < 0.0, (lo[free] - x[free]) / pf, np.inf))
        j = int(np.argmin(t)) if free.size else -1
        if j >= 0 and t[j] < 1.0:  # blocked: move to the bound and fix it
            i = free[j]
            x = np.minimum(np.maximum(x + t[j] * p, lo), hi)
            state[i] = 1 if p[i] > 0.0 else -1
            x[i] = hi[i] if p[i] > 0.0 else lo[i]
            continue
        x = np.minimum(np.maximum(x + p, lo), hi)
        g = A.T @ (A @ x - b)
        lam = g.copy()
        if E is not None and free.size:
            nu = np.linalg.lstsq(E[:, free].T, -g[free], rcond=1e-12)[0]
            lam += E.T @ nu
        fixed = (state != 0) & (lo < hi)
        viol = np.where(fixed, np.where(state < 0, lam, -lam), 0.0)
        k = int(np.argmin(viol))
        if viol[k] >= -1e-12 * (1.0 + float(np.max(np.abs(g)))):
            return x
        state[k] = 0
    return x


def _scales(params) -> np.ndarray:
    f, m = params.m * params.g, params.m * params.g * params.l
    return np.array([1.0 / f, 1.0 / f, 1.0 / f, 1.0 / m, 1.0 / m, 1.0 / m])


def _level_costs(y, w_des, wrench, S0) -> tuple[float, ...]:
    """Squared scaled error of each level (:data:`LEVELS`) at ``y``, on the nonlinear model."""
    r = S0 * (wrench(y) - w_des)
    return tuple(float(np.sum(r[list(rows)] ** 2)) for rows in LEVELS)


def _lexically_better(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Level costs ``a`` better than ``b``: the first level that differs beyond rounding decides
    (two costs both within :data:`_MET`, met as allocate reports it, do not differ)."""
    for ca, cb in zip(a, b):
        if ca <= _MET and cb <= _MET:
            continue
        if abs(ca - cb) > 1e-9 * max(ca, cb) + _FLOOR:
            return ca < cb
    return False


def solve_strict(w_des, y, lo, hi, params, S_merit, wrench, wrench_jac, ref, max_iterations: int,
                 regularisation: float, proximal: tuple[float, float, float]):
    """The lexicographic sequential QP from the feasible ``y`` (8,): ``(y, iterations, converged)``.

    ``S_merit`` (6,) the strict priority weights (step acceptance); ``wrench(y)`` → ``w`` (6,),
    ``wrench_jac(y, B)`` → ``w`` with ``B`` (6, 8) filled; ``ref`` (8,) the reference input.

    All levels are solved at once (:func:`_sequential_qp`). Where that leaves the moments or the
    vertical force unmet, the sequential QP can have stopped where a lower level's demand led it
    (a stationary point of the nonlinear path, not of the levels above): the levels are then
    solved once more in stages, the moments alone, then with the vertical force, then all, each
    from the last, and the lexically best of the four ends is returned (its level costs on the
    nonlinear model compared from the moments down). At most ``4 max_iterations``
    linearisations; ``iterations`` counts them all.
    """
    args = (lo, hi, params, wrench, wrench_jac, ref, max_iterations, regularisation, proximal)
    y1, its, conv = _sequential_qp(w_des, y, S_merit, LEVELS, *args)
    S0 = _scales(params)
    best = (_level_costs(y1, w_des, wrench, S0), y1, conv)
    if best[0][0] <= _MET and best[0][1] <= _MET:
        return y1, its, conv
    ys = y
    for n in (1, 2, 3):
        levels = LEVELS[:n]
        kept = [i for rows in levels for i in rows]
        S_n = np.zeros(6)
        S_n[kept] = S_merit[kept]
        ys, k, c = _sequential_qp(w_des, ys, S_n, levels, *args)
        its += k
        costs = _level_costs(ys, w_des, wrench, S0)
        if _lexically_better(costs, best[0]):
            best = (costs, ys, c)
    return best[1], its, best[2]


def _sequential_qp(w_des, y, S_merit, levels, lo, hi, params, wrench, wrench_jac, ref, max_iterations: int,
                   regularisation: float, proximal: tuple[float, float, float]):
    """The sequential QP of ``levels`` (a leading part of :data:`LEVELS`) from ``y``; the merit
    ``S_merit`` (zero on the rows of the levels left out)."""
    S0 = _scales(params)
    B = np.empty((6, 8))
    w = wrench_jac(y, B)

    def merit(yy, ww):
        r = S_merit * (ww - w_des)
        q = yy - ref
        return float(r @ r), float(q @ q)

    def better(Jn, Jo):  # the wrench error first; the reference only where that holds (at the floor)
        return Jn[0] < Jo[0] or (Jn[0] <= max(Jo[0], _FLOOR) and Jn[1] < Jo[1])

    J = merit(y, w)
    radius = float(np.max(hi - lo))
    mu, pull = proximal[0], True

    def qp(y0, w0, B0, tlo, thi, gamma):
        """The levels and the tie-break of the linearisation at ``y0`` (module docstring)."""
        A = S0[:, None] * B0
        b = S0 * (w_des - w0) + A @ y0
        x, E = y0.copy(), None
        for rows in levels:
            rows = list(rows)
            x = lsei_box(A[rows], b[rows], E, tlo, thi, x)
            E = A[rows] if E is None else np.vstack([E, A[rows]])
        sm = math.sqrt(gamma + mu)
        return lsei_box(sm * np.eye(8), (gamma * ref + mu * y0) / sm, E, tlo, thi, x)

    B2 = np.empty((6, 8))
    for k in range(1, max_iterations + 1):
        tlo, thi = np.maximum(lo, y - radius), np.minimum(hi, y + radius)
        x = qp(y, w, B, tlo, thi, regularisation if pull else 0.0)
        step = x - y
        moved = float(np.max(np.abs(step)))
        if moved <= 1e-12:
            return y, k, True
        w_try = wrench(x)
        J_try = merit(x, w_try)
        if not better(J_try, J):
            # Second-order correction: the step's curvature error in a higher level (1e4 per level
            # in the merit) can outweigh a lower level's gain although the next linearisation
            # removes it; re-solve at the trial point within the same region before shrinking.
            # Taken only where it leaves y (a correction back onto y, better by rounding alone,
            # would pass for a stall below and end the solve).
            w2 = wrench_jac(x, B2)
            x2 = qp(x, w2, B2, tlo, thi, 0.0)
            moved2 = float(np.max(np.abs(x2 - y)))
            if moved2 > 1e-9:
                w2 = wrench(x2)
                J2 = merit(x2, w2)
                if better(J2, J):
                    x, w_try, J_try, moved = x2, w2, J2, moved2
        if better(J_try, J):
            y, w, J_prev, J = x, w_try, J, J_try
            pull = False
            radius = max(radius, 2.0 * moved)
            if J[0] <= _FLOOR:
                return y, k, True
            if J_prev[0] - J[0] <= 1e-12 * J_prev[0] and moved <= 1e-9:
                return y, k, True
            w = wrench_jac(y, B)
        else:  # the linearisation does not hold that far: shrink the trust region
            radius = 0.25 * moved
            pull = False
            if radius <= 1e-12:
                return y, k, True
    return y, max_iterations, False
