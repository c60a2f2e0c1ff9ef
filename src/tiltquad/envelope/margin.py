"""The wrench margin: ``min over unit d of h(d) - d·w`` on the sphere of the set's span.

``h`` (the support function, a sum over rotors of 2-D sector supports) is convex, positively
homogeneous and smooth except on the *kink* hyperplanes ``ℓ·d = 0`` where a rotor's support point
jumps along a flat edge of its sector (or its segment). The minimiser lies in the relative
interior of a *piece*: the intersection of at most one kink hyperplane per rotor (or of the whole
nullspace ``G_iᵀ d = 0`` of a rotor), restricted to which ``h`` is smooth. So:

1. every piece carries a fixed sample of unit directions with their support values (precomputed
   once per set); ``φ = h - d·w`` of all samples is one matrix product per batch of wrenches;
2. the best sample of each of the ``n_starts`` best pieces starts a Riemannian Newton iteration on
   that piece's sphere, with the analytic gradient and Hessian of ``h`` (each rotor in the smooth
   part of its sector adds the rank-one ``Tm/|g| (G g⊥)(G g⊥)ᵀ``; an edge or a segment adds none),
   Levenberg-damped and with a backtracking line search, until the Riemannian gradient is < 1e-12;
3. the least value over the starts is the margin.

Each result is a value of ``φ`` at a unit direction, so it is an upper bound on the exact
minimum; it is the exact minimum when the best piece is among the starts (tested:
``test_envelope.py::test_margin_is_the_inscribed_ball``, the ball of radius ``0.999 margin``
lies inside, the point at ``1.001 margin`` along the normal lies outside).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from ._common import FAILED, FREE, N_DIRS, STUCK, unit_sphere

__all__ = ["margin_scaled"]

_N_STARTS = 6
_NEWTON_ITERS = 25
_GRAD_TOL = 1e-12
_MAX_STEP = 0.3    # rad on the sphere
_DAMPED_ITERS = 2   # after these, a row whose full Newton step fails stops
_STEPS = 0.5 ** np.arange(5.0)   # the line search's step fractions


def _kinks(ws):
    """Rows ``ℓ`` (n, 6) (scaled directions) of the kink hyperplanes and their rotor (n,)."""
    rows, owner = [], []
    sA, cA = ws._sA, ws._cA
    for i in range(4):
        G = ws._Gs[i]
        if ws._kinds[i] == STUCK:
            a = ws._tilt0[i]
            rows.append(G @ np.array([math.sin(a), math.cos(a)]))
            owner.append(i)
        elif ws._kinds[i] == FREE:
            if cA > 1e-12:            # two edges through the origin
                rows += [G @ np.array([cA, -sA]), G @ np.array([cA, sA])]
                owner += [i, i]
            elif cA > -1.0 + 1e-12:   # the flat side Z = 0 (90 deg) or the hull's chord
                rows.append(G[:, 0])
                owner.append(i)
    return (np.array(rows) if rows else np.zeros((0, 6))), owner


def _pieces(ws, basis: np.ndarray):
    """All pieces within span(basis) (6, r), concatenated: sample directions Y (N, 6), their
    support values (N,), each piece's first sample index (p,) and projector (p, 6, 6). Cached."""
    key = basis.shape[1]
    cache = ws.__dict__.setdefault("_piece_cache", {})
    if key in cache:
        return cache[key]
    L, owner = _kinks(ws)
    per_rotor: dict[int, list[int]] = {}
    for j, o in enumerate(owner):
        per_rotor.setdefault(o, []).append(j)
    choices = [[None] + [(j,) for j in per_rotor.get(i, [])] + [("zero", i)]
               for i in range(4) if ws._kinds[i] != FAILED]
    Ys, starts, projs, seen = [], [], [], []
    n = 0
    for combo in itertools.product(*choices):
        rows = []
        for c in combo:
            if c is None:
                continue
            rows += [ws._Gs[c[1]][:, 0], ws._Gs[c[1]][:, 1]] if c[0] == "zero" else [L[c[0]]]
        if rows:
            _, sv, vt = np.linalg.svd(np.array(rows) @ basis)
            rk = int(np.sum(sv > 1e-9 * max(sv[0], 1e-300)))
            sub = vt[rk:].T
        else:
            sub = np.eye(basis.shape[1])
        q = sub.shape[1]
        if q == 0:
            continue
        B6 = basis @ sub
        P6 = B6 @ B6.T
        if any(np.allclose(P6, o, atol=1e-9) for o in seen):
            continue
        seen.append(P6)
        Y = unit_sphere(N_DIRS if q == basis.shape[1] else 40 * q, q, seed=12 + len(starts)) @ B6.T
        Ys.append(Y)
        starts.append(n)
        projs.append(P6)
        n += len(Y)
    Y = np.concatenate(Ys)
    out = (Y, ws._support_scaled(Y), np.array(starts), np.array(projs))
    cache[key] = out
    return out


def _derivs(ws, D: np.ndarray):
    """Gradient (B, 6) and Hessian (B, 6, 6) of the support ``h`` at scaled directions D (B, 6).

    All free rotors at once: a rotor whose ``g = G_iᵀ d`` lies inside its sector's cone has the
    support point ``Tm g/|g|`` and the Hessian ``Tm/|g| (G g⊥)(G g⊥)ᵀ``; on an edge ray ``u`` the
    point is ``Tm u`` (zero Hessian); a stuck servo's segment gives ``Tm u₀`` where ``g·u₀ > 0``."""
    Tm, sA, cA = ws._Tm, ws._sA, ws._cA
    Gf, Us = ws._Gf, ws._Us
    n = Gf.shape[1] // 2
    GX, GZ = Gf[:, :n], Gf[:, n:]
    g = D @ Gf
    gx, gz = g[:, :n], g[:, n:]
    norm = np.sqrt(gx * gx + gz * gz)
    inside = (gz >= norm * cA) & (norm > 0.0)
    nz = np.where(inside, norm, 1.0)
    on_edge = ~inside & (np.abs(gx) * sA + gz * cA > 0.0)
    px = np.where(inside, gx / nz, np.where(on_edge, np.where(gx >= 0.0, sA, -sA), 0.0))
    pz = np.where(inside, gz / nz, np.where(on_edge, cA, 0.0))
    grad = Tm * (px @ GX.T + pz @ GZ.T)
    V = (-gz / nz)[:, :, None] * GX.T[None] + (gx / nz)[:, :, None] * GZ.T[None]      # (B, n, 6)
    c = np.where(inside, Tm / nz, 0.0)
    H = np.einsum("bn,bni,bnj->bij", c, V, V)
    if Us.shape[1]:
        grad = grad + Tm * (D @ Us > 0.0) @ Us.T
    return grad, H


def _norm(x: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(x, axis=-1)`` (the same arithmetic) without its per-call overhead."""
    return np.sqrt(np.add.reduce(x * x, axis=-1))


def _newton(ws, d: np.ndarray, w: np.ndarray, Pj: np.ndarray, iters: int, k: int):
    """Riemannian Newton on the unit sphere of range(Pj) (batched): returns (φ (B,), d (B, 6)).

    Rows come in groups of ``k`` starts per wrench. A row stops when its Riemannian gradient is
    below 1e-12, when no backtracking step decreases φ, or, after ``_DAMPED_ITERS`` iterations,
    when its full (trust-region clipped) Newton step fails and it is not its group's best: near
    its minimum a row on the minimiser's piece converges quadratically with full steps; one that
    does not is heading for its piece's boundary, i.e. another (lower-dimensional) piece, which
    has its own start. The group's best row always continues."""
    eye = np.eye(6)
    f = ws._support_scaled(d) - np.einsum("bi,bi->b", d, w)
    act = np.arange(len(d))
    for it in range(iters):
        if act.size == 0:
            break
        da, wa, Pa, fa = d[act], w[act], Pj[act], f[act]
        grad, H = _derivs(ws, da)
        e = np.einsum("bij,bj->bi", Pa, grad - wa)
        r = e - np.einsum("bi,bi->b", da, e)[:, None] * da
        rn = _norm(r)
        go = rn > _GRAD_TOL
        Pt = Pa - da[:, :, None] * da[:, None, :]
        Hr = Pt @ H @ Pt - fa[:, None, None] * Pt
        v = -np.linalg.solve(Hr + 1e-10 * Pt + (eye - Pt), r[:, :, None])[:, :, 0]
        v = np.einsum("bij,bj->bi", Pt, v)
        bad = ~(np.einsum("bi,bi->b", v, r) < 0.0) | ~np.isfinite(v).all(axis=1)
        v[bad] = -r[bad]
        vn = _norm(v)
        v *= (np.minimum(vn, _MAX_STEP) / np.maximum(vn, 1e-300))[:, None]   # a trust region
        # The backtracking steps 1, 1/2, ..., 1/16 of all rows in one batch; each row takes the
        # first step that decreases φ (the sequential search's choice: the same values).
        dn = da[None] + _STEPS[:, None, None] * v[None]                 # (5, b, 6)
        dn /= _norm(dn)[..., None]
        fn = ws._support_scaled(dn.reshape(-1, 6)).reshape(dn.shape[:2]) - np.einsum("sbi,bi->sb", dn, wa)
        ok = go[None] & (fn < (fa - 1e-14 * (1.0 + np.abs(fa)))[None])
        moved = ok.any(axis=0)
        full = ok[0]
        first = np.argmax(ok, axis=0)
        rows_m = np.nonzero(moved)[0]
        da[rows_m], fa[rows_m] = dn[first[rows_m], rows_m], fn[first[rows_m], rows_m]
        d[act], f[act] = da, fa
        keep = moved if it < _DAMPED_ITERS else full
        lead = np.zeros(len(f), dtype=bool)
        lead[np.arange(0, len(f), k) + f.reshape(-1, k).argmin(axis=1)] = True
        act = act[(keep | lead[act]) & moved]
    return f, d


def margin_scaled(ws, W: np.ndarray, basis: np.ndarray, *, n_starts: int = _N_STARTS,
                  iters: int = _NEWTON_ITERS, chunk: int = 512):
    """``min over unit d in span(basis) of h(d) - d·w`` for scaled wrenches W (B, 6).

    Returns ``(margin (B,), d (B, 6))``, ``d`` the minimising unit direction (scaled)."""
    Y, hY, starts, projs = _pieces(ws, basis)
    pid = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(Y))))
    k = min(n_starts, len(starts))
    out, dout = np.empty(W.shape[0]), np.empty(W.shape)
    for s in range(0, W.shape[0], chunk):
        w = W[s:s + chunk]
        phi = hY[None, :] - w @ Y.T                                       # (b, N)
        best = np.minimum.reduceat(phi, starts, axis=1)                  # (b, p)
        top = np.argpartition(best, k - 1, axis=1)[:, :k] if k < len(starts) else \
            np.broadcast_to(np.arange(len(starts)), best.shape)
        b = w.shape[0]
        rows = np.repeat(np.arange(b), k)
        piece = top.reshape(-1)
        # the best sample within each chosen piece: the first index where φ equals its piece's least
        first = np.minimum.reduceat(np.where(phi == best[:, pid], np.arange(len(Y)), len(Y)), starts, axis=1)
        idx = first[rows, piece]
        f, d = _newton(ws, Y[idx].copy(), w[rows], projs[piece], iters, k)
        f = f.reshape(b, k)
        j = np.argmin(f, axis=1)
        out[s:s + b] = f[np.arange(b), j]
        dout[s:s + b] = d.reshape(b, k, 6)[np.arange(b), j]
    return out, dout
