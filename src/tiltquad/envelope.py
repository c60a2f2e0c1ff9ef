"""The vehicle's envelope: attainable wrench sets, the strict-hover envelope, hover after failures.

Wrench set
----------
Quasi-static, body frame, rotor wrench only (no gravity, drag or gyroscopic term), order
``[Fx, Fy, Fz, Mx, My, Mz]`` (N, N m). Rotor i's force lies in its tilt plane,
``f_i = X_i e_i + Z_i e_z`` (``e_i`` along arm i), with ``(X_i, Z_i) = T (sin α, cos α)``,
``0 <= T <= Tm = kp omega_max²``, ``|α| <= alpha_max``: a circular sector. Its wrench is linear
in ``(X_i, Z_i)``: ``w_i = G_i [X_i, Z_i]`` with the arm moment ``r_i × f_i = l Z_i (e_i × e_z)``
and the drag torque ``-b Ω_i|Ω_i| n_i = -(b/kp) s_i f_i`` (spin signs ``s = (+1, -1, +1, -1)``).
The set is the Minkowski sum of the images ``G_i C_i``; its support function is the closed-form
sum ``h(d) = Σ σ_i(G_iᵀ d)``, where ``σ`` of the sector at the 2-vector ``g`` is ``Tm |g|`` if the
angle of ``g`` lies within ``±alpha_max``, else ``Tm max(0, g·u₊, g·u₋)`` for the edge rays
``u± = (±sin A, cos A)``. A stuck servo leaves the segment ``T u₀`` (``σ = Tm max(0, g·u₀)``); a
failed rotor contributes nothing. For ``alpha_max > 90°`` the sector is not convex and the set
described is the convex hull of the attainable wrenches (``contains`` tests the hull: each rotor's
hull is the disc cut by the chord ``Z >= Tm cos A``).

Margin metric
-------------
Wrenches are scaled by ``s = [m g, m g, m g, l m g, l m g, l m g]`` (forces by the weight, moments
by the weight at arm length; ``Tm`` replaces ``m g`` when ``g = 0``). ``margin(w)`` is the signed
Euclidean distance, in that scaled metric, from ``w`` to the boundary of the set *relative to its
linear span* ``S``: after a rotor failure the set is lower-dimensional (5-D for one failure: the
drag-torque balance couples ``My`` to ``Fy``, ``Fz`` and ``Mz``), and its relative interior is
what a controller can use. For ``w`` in ``S`` (to 1e-9) the margin is
``min over unit d in S of h(d) - d·w``, positive inside; for ``w`` off the span (or outside) it is
``min over all unit d``, i.e. minus the distance to the set. The minimum over the sphere is found
by the best of 2,000 fixed directions (seeded) and a batched projected-subgradient descent with
backtracking. This is an upper bound on the exact value, accurate in tests to 1e-3 of the weight
(``test_envelope.py::test_margin_is_the_inscribed_ball``: every point of the ball of radius
``0.999 margin`` tested is inside, the point at ``1.001 margin`` along the found normal is
outside).

Feasibility (``contains`` and the hover maps) is exact instead: ``A v = w`` with the virtual
inputs ``v`` of the working rotors, solved on the nullspace of ``A`` (dimension 2 nominally: the
"squeeze" modes of the opposite pairs, which separate; 1 after a failure or with a stuck servo;
0 for two adjacent failures), each rotor's sector giving one interval of the free coordinate.
A nullspace that does not separate (``b = 0``) falls back to an LP on a 256-gon inner
approximation of each sector.

Hover
-----
A strict hover has zero rates and velocity, so the drag and gyroscopic terms vanish and the rotor
wrench must equal ``(Rᵀ [0, 0, m g], 0)``, which depends on ``(φ, θ)`` only. A relaxed hover
(Mueller & D'Andrea, ICRA 2014) spins at a constant body rate ``ω`` about the thrust axis, which
stays vertical: the net force is zero (``F_T = m g`` along ``ω``) and Euler's equation with the
gyroscopic term of :mod:`tiltquad.model` balances, ``M_T + M_F = ω × (J ω + h)``. The model has no
aerodynamic damping of body rotation, so the rotor torque along ``ω`` must vanish; when the two
remaining rotors are an opposite pair (same spin) it is ``-(b/kp) s |F|² != 0``: no relaxed hover.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .model import COS_GAMMA, SIN_GAMMA, dynamics
from .params import VehicleParams
from .state import SPIN_SIGNS
from .trim import RESIDUAL_TOL, Objective, OperatingPoint, TrimStatus

__all__ = ["WrenchSet", "wrench_set", "HoverEnvelope", "hover_envelope", "RelaxedHover",
           "FailureCase", "failed_hover", "failure_table"]

_FREE, _STUCK, _FAILED = 0, 1, 2
_SPAN_TOL = 1e-9
_N_DIRS = 2000


def _short(v) -> str:
    s = repr(v)
    return s if len(s) <= 80 else s[:77] + "..."


def _rotor_number(k) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= int(k) <= 4:
        raise InputError(f"rotor number {_short(k)}: must be an integer 1..4")
    return int(k)


def _unit_sphere(n: int, dim: int, seed: int = 12) -> np.ndarray:
    """``n`` fixed pseudo-random unit vectors (n, dim), plus the ± coordinate axes first."""
    rng = np.random.default_rng(seed)
    y = rng.standard_normal((n, dim))
    y = np.concatenate([np.eye(dim), -np.eye(dim), y])
    return y / np.linalg.norm(y, axis=1, keepdims=True)


@dataclass(frozen=True, kw_only=True, eq=False)
class WrenchSet:
    """The attainable rotor wrench set of a vehicle, possibly with failed rotors or stuck servos.

    Build it with :func:`wrench_set`. Wrenches are ``[Fx, Fy, Fz, Mx, My, Mz]`` in the body frame
    (N, N m); see the module docstring for the model, the margin metric and its accuracy.

    Attributes
    ----------
    params : VehicleParams
    failed_rotors : tuple of int
        Rotor numbers 1..4 that produce nothing, sorted.
    stuck_tilts : tuple of (int, float)
        ``(rotor, tilt in rad)`` of frozen servos, sorted.
    scale : ndarray (6,)
        The metric's scale ``[m g]*3 + [l m g]*3`` (N, N m).
    dim : int
        Dimension of the set's linear span.
    """

    params: VehicleParams
    failed_rotors: tuple[int, ...] = ()
    stuck_tilts: tuple[tuple[int, float], ...] = ()
    scale: np.ndarray = field(init=False)
    dim: int = field(init=False)

    def __post_init__(self) -> None:
        P = self.params
        if not isinstance(P, VehicleParams):
            raise InputError(f"params = {_short(P)}: must be a VehicleParams")
        failed = tuple(sorted({_rotor_number(k) for k in self.failed_rotors}))
        stuck = {}
        for k, a in self.stuck_tilts:
            k = _rotor_number(k)
            try:
                a = float(a)
            except (TypeError, ValueError):
                raise InputError(f"stuck tilt of rotor {k} = {_short(a)}: must be a real number (rad)") from None
            if not (math.isfinite(a) and abs(a) <= P.alpha_max * (1.0 + 1e-12)):
                raise InputError(f"stuck tilt of rotor {k} = {a!r} rad: must be within +-alpha_max = "
                                 f"{P.alpha_max!r} rad")
            if k in failed:
                raise InputError(f"rotor {k} is both failed and stuck; give it once")
            stuck[k] = max(-P.alpha_max, min(a, P.alpha_max))
        set_ = object.__setattr__
        set_(self, "failed_rotors", failed)
        set_(self, "stuck_tilts", tuple(sorted(stuck.items())))
        F0 = P.m * P.g if P.m * P.g > 0 else P.kp * P.omega_max**2
        scale = np.array([F0] * 3 + [P.l * F0] * 3)
        scale.setflags(write=False)
        set_(self, "scale", scale)
        kinds = [_FAILED if i + 1 in failed else _STUCK if i + 1 in stuck else _FREE for i in range(4)]
        tilt0 = [stuck.get(i + 1, 0.0) for i in range(4)]
        set_(self, "_kinds", tuple(kinds))
        set_(self, "_tilt0", tuple(tilt0))
        c = P.b / P.kp
        G = np.zeros((4, 6, 2))
        for i in range(4):
            e = np.array([COS_GAMMA[i], SIN_GAMMA[i], 0.0])
            ez = np.array([0.0, 0.0, 1.0])
            s = SPIN_SIGNS[i]
            G[i, :, 0] = np.concatenate([e, -c * s * e])
            G[i, :, 1] = np.concatenate([ez, P.l * np.array([SIN_GAMMA[i], -COS_GAMMA[i], 0.0]) - c * s * ez])
        Gs = G / scale[None, :, None]           # maps (X, Z) to the scaled wrench
        set_(self, "_G", G)
        set_(self, "_Gs", Gs)
        A_ = P.alpha_max
        set_(self, "_sA", math.sin(A_))
        set_(self, "_cA", math.cos(A_))
        set_(self, "_Tm", P.kp * P.omega_max**2)
        # The linear map of the working rotors' variables: (X, Z) for a free rotor, T for a stuck one.
        cols, owner = [], []
        for i in range(4):
            if kinds[i] == _FREE:
                cols += [Gs[i, :, 0], Gs[i, :, 1]]
                owner += [i, i]
            elif kinds[i] == _STUCK:
                cols.append(Gs[i] @ np.array([math.sin(tilt0[i]), math.cos(tilt0[i])]))
                owner.append(i)
        A = np.array(cols).T if cols else np.zeros((6, 0))
        U, sv, Vt = np.linalg.svd(A) if cols else (np.eye(6), np.zeros(0), np.zeros((0, 0)))
        r = int(np.sum(sv > 1e-12 * (sv[0] if sv.size else 1.0)))
        set_(self, "dim", r)
        set_(self, "_A", A)
        set_(self, "_owner", tuple(owner))
        set_(self, "_Q", U[:, :r])
        set_(self, "_pinv", (Vt[:r].T / sv[:r]) @ U[:, :r].T if r else np.zeros((A.shape[1], 6)))
        N = Vt[r:].T if cols else np.zeros((0, 0))
        set_(self, "_N", _decouple(N, owner))
        # Fixed sample of directions in the span (reduced coordinates) and their support values.
        if r:
            Y = _unit_sphere(_N_DIRS, r)
            set_(self, "_Y", Y)
            set_(self, "_hY", self._support_scaled(Y @ self._Q.T))
            Y6 = _unit_sphere(_N_DIRS, 6)
            set_(self, "_Y6", Y6)
            set_(self, "_hY6", self._support_scaled(Y6))

    # ------------------------------------------------------------------ support function
    def _rotor_support(self, i: int, g: np.ndarray, point: bool):
        """σ_i(g) (...) and, if ``point``, the maximiser (..., 2) of rotor i for 2-vectors g."""
        Tm, kind = self._Tm, self._kinds[i]
        gx, gz = g[..., 0], g[..., 1]
        if kind == _STUCK:
            a = self._tilt0[i]
            u = (math.sin(a), math.cos(a))
            val = gx * u[0] + gz * u[1]
            pos = val > 0.0
            h = Tm * np.where(pos, val, 0.0)
            if not point:
                return h, None
            return h, np.stack([np.where(pos, Tm * u[0], 0.0), np.where(pos, Tm * u[1], 0.0)], -1)
        sA, cA = self._sA, self._cA
        norm = np.sqrt(gx * gx + gz * gz)
        inside = gz >= norm * cA
        ep = gx * sA + gz * cA
        em = gz * cA - gx * sA
        edge = np.maximum(np.maximum(ep, em), 0.0)
        h = Tm * np.where(inside, norm, edge)
        if not point:
            return h, None
        safe = np.where(norm > 0.0, norm, 1.0)
        px = np.where(inside, gx / safe, np.where(edge > 0.0, np.where(ep >= em, sA, -sA), 0.0))
        pz = np.where(inside, gz / safe, np.where(edge > 0.0, cA, 0.0))
        px = np.where(inside & (norm == 0.0), 0.0, px)
        pz = np.where(inside & (norm == 0.0), 0.0, pz)
        return h, Tm * np.stack([px, pz], -1)

    def _support_scaled(self, ds: np.ndarray, point: bool = False):
        """Support of the scaled set at scaled directions ``ds`` (..., 6); optionally the point."""
        h = np.zeros(ds.shape[:-1])
        p = np.zeros(ds.shape) if point else None
        for i in range(4):
            if self._kinds[i] == _FAILED:
                continue
            g = ds @ self._Gs[i]
            hi, fi = self._rotor_support(i, g, point)
            h = h + hi
            if point:
                p = p + fi @ self._Gs[i].T
        return (h, p) if point else h

    def support(self, d) -> np.ndarray:
        """Support function ``h(d) = max over the set of d·w``, shape (...).

        Parameters
        ----------
        d : array (..., 6)
            Directions in wrench space (1/N, 1/(N m)); need not be unit.
        """
        d = np.asarray(d, dtype=np.float64)
        if d.shape[-1:] != (6,):
            raise InputError(f"d has shape {d.shape}: must be (..., 6)")
        return self._support_scaled(d * self.scale)

    # ------------------------------------------------------------------ exact feasibility
    def _intervals(self, w: np.ndarray, tol: float):
        """Exact feasibility of ``A v = w`` for a batch w (B, 6): (ok (B,), v_p (B, n), lo, hi (B, k))."""
        ws = w / self.scale
        A, n = self._A, self._A.shape[1]
        B = ws.shape[0]
        if n == 0:
            return np.linalg.norm(ws, axis=1) <= tol, np.zeros((B, 0)), np.zeros((B, 0)), np.zeros((B, 0))
        vp = ws @ self._pinv.T
        ok = np.linalg.norm(vp @ A.T - ws, axis=1) <= max(tol, _SPAN_TOL)
        N = self._N
        k = N.shape[1]
        lo = np.full((B, k), -np.inf)
        hi = np.full((B, k), np.inf)
        Tm = self._Tm
        tolN = tol * Tm
        col = 0
        for i in range(4):
            kind = self._kinds[i]
            if kind == _FAILED:
                continue
            m = 2 if kind == _FREE else 1
            a = vp[:, col:col + m]
            b = N[col:col + m]                                   # (m, k), one non-zero column
            j = int(np.argmax(np.abs(b).sum(axis=0))) if k else -1
            bj = b[:, j] if k and np.abs(b).sum() > 1e-14 else np.zeros(m)
            cons = []                                            # (q, r): q·(a + z b) >= r
            if kind == _STUCK:
                cons = [(np.array([1.0]), -tolN), (np.array([-1.0]), -Tm - tolN)]
            else:
                if self._cA >= 0.0:   # alpha_max <= 90 deg: the two edge half-planes through 0
                    cons = [(np.array([-self._cA, self._sA]), -tolN), (np.array([self._cA, self._sA]), -tolN)]
                else:                 # the convex hull: the chord Z >= Tm cos A
                    cons = [(np.array([0.0, 1.0]), Tm * self._cA - tolN)]
            for q, r in cons:
                qa, qb = a @ q, float(q @ bj)
                if abs(qb) <= 1e-14:
                    ok &= qa >= r
                elif qb > 0:
                    lo[:, j] = np.maximum(lo[:, j], (r - qa) / qb)
                else:
                    hi[:, j] = np.minimum(hi[:, j], (r - qa) / qb)
            if kind == _FREE:   # disc |a + z b| <= Tm
                R2 = (Tm + tolN) ** 2
                bb = float(bj @ bj)
                aa = np.einsum("ij,ij->i", a, a)
                if bb <= 1e-28:
                    ok &= aa <= R2
                else:
                    ab = a @ bj
                    disc = ab * ab - bb * (aa - R2)
                    ok &= disc >= 0.0
                    sq = np.sqrt(np.maximum(disc, 0.0))
                    lo[:, j] = np.maximum(lo[:, j], (-ab - sq) / bb)
                    hi[:, j] = np.minimum(hi[:, j], (-ab + sq) / bb)
            col += m
        ok &= np.all(lo <= hi, axis=1)
        return ok, vp, lo, hi

    def contains(self, w, *, tol: float = 1e-9) -> np.ndarray:
        """Whether each wrench lies in the set (exactly, to ``tol`` relative), shape (...).

        Parameters
        ----------
        w : array (..., 6)
            Wrenches ``[Fx, Fy, Fz, Mx, My, Mz]``, N and N m.
        tol : float
            Slack: scaled-metric distance to the span, and N per rotor over ``Tm``.
        """
        w = np.asarray(w, dtype=np.float64)
        if w.shape[-1:] != (6,):
            raise InputError(f"w has shape {w.shape}: must be (..., 6)")
        flat = w.reshape(-1, 6)
        if self._N is None:
            ok = np.array([self._lp_contains(x, tol) for x in flat], dtype=bool)
        else:
            ok = self._intervals(flat, tol)[0]
        return ok.reshape(w.shape[:-1])

    def _inputs_for(self, w: np.ndarray, *, tol: float = 1e-9):
        """Virtual inputs ``(X_i, Z_i)`` (4, 2) producing ``w`` (6,), the free coordinates at the
        middle of their feasible intervals; None if infeasible."""
        if self._N is None:
            return None
        ok, vp, lo, hi = self._intervals(w[None], tol)
        if not ok[0]:
            return None
        z = np.where(np.isfinite(lo[0]) & np.isfinite(hi[0]), 0.5 * (lo[0] + hi[0]),
                     np.where(np.isfinite(lo[0]), lo[0], np.where(np.isfinite(hi[0]), hi[0], 0.0)))
        v = vp[0] + self._N @ z
        f = np.zeros((4, 2))
        col = 0
        for i in range(4):
            if self._kinds[i] == _FREE:
                f[i] = v[col:col + 2]
                col += 2
            elif self._kinds[i] == _STUCK:
                T = min(max(v[col], 0.0), self._Tm)
                f[i] = T * np.array([math.sin(self._tilt0[i]), math.cos(self._tilt0[i])])
                col += 1
        return f

    def _lp_contains(self, w: np.ndarray, tol: float) -> bool:
        from scipy.optimize import linprog
        V, nv = self._polytope(256)
        ws = w / self.scale
        res = linprog(np.zeros(V.shape[1]), A_ub=nv, b_ub=np.ones(nv.shape[0]), A_eq=V, b_eq=ws,
                      bounds=(0, None), method="highs")
        return res.status == 0

    def _polytope(self, n_arc: int):
        """Scaled wrenches of the inner polygons' vertices (6, nvar) and the rows Σλ <= 1."""
        cols, rows = [], []
        for i in range(4):
            kind = self._kinds[i]
            if kind == _FAILED:
                continue
            if kind == _STUCK:
                a = self._tilt0[i]
                pts = self._Tm * np.array([[math.sin(a), math.cos(a)]])
            else:
                ang = np.linspace(-self.params.alpha_max, self.params.alpha_max, n_arc + 1)
                pts = self._Tm * np.stack([np.sin(ang), np.cos(ang)], -1)
            rows.append((len(cols), len(cols) + len(pts)))
            cols += list(pts @ self._Gs[i].T)
        V = np.array(cols).T
        nv = np.zeros((len(rows), V.shape[1]))
        for r, (a, b) in enumerate(rows):
            nv[r, a:b] = 1.0
        return V, nv

    # ------------------------------------------------------------------ margin
    def margin(self, w, *, iters: int = 30) -> np.ndarray:
        """Signed distance from ``w`` to the set's (relative) boundary, scaled metric, shape (...).

        Positive inside, negative outside; units of the scale (``m g`` for forces, ``l m g`` for
        moments), see the module docstring for the definition and the accuracy (~1e-3).

        Parameters
        ----------
        w : array (..., 6)
            Wrenches, N and N m.
        iters : int
            Subgradient iterations after the best of the 2,000 sampled directions.
        """
        w = np.asarray(w, dtype=np.float64)
        if w.shape[-1:] != (6,):
            raise InputError(f"w has shape {w.shape}: must be (..., 6)")
        flat = (w.reshape(-1, 6) / self.scale)
        out = np.empty(flat.shape[0])
        if self.dim == 0:
            return -np.linalg.norm(flat, axis=1).reshape(w.shape[:-1])
        Q = self._Q
        off = np.linalg.norm(flat - (flat @ Q) @ Q.T, axis=1)
        inspan = off <= _SPAN_TOL
        for mask, basis, Y, hY in ((inspan, Q, self._Y, self._hY), (~inspan, np.eye(6), self._Y6, self._hY6)):
            if mask.any():
                out[mask] = self._min_sphere(flat[mask], basis, Y, hY, iters)
        return out.reshape(w.shape[:-1])

    def _min_sphere(self, ws, basis, Y, hY, iters, chunk: int = 2048):
        res = np.empty(ws.shape[0])
        for s in range(0, ws.shape[0], chunk):
            res[s:s + chunk] = self._min_sphere_chunk(ws[s:s + chunk], basis, Y, hY, iters)[0]
        return res

    def _kinks(self) -> np.ndarray:
        """Rows ``ℓ`` (n, 6), scaled directions: ``ℓ·d = 0`` where a rotor's support point jumps
        (across a flat edge of its sector or its segment), i.e. where ``h`` is not smooth."""
        rows, owner = [], []
        sA, cA = self._sA, self._cA
        for i in range(4):
            G = self._Gs[i]
            if self._kinds[i] == _STUCK:
                a = self._tilt0[i]
                rows.append(G @ np.array([math.sin(a), math.cos(a)]))
                owner.append(i)
            elif self._kinds[i] == _FREE:
                if cA > 1e-12:   # two edges through the origin
                    rows += [G @ np.array([cA, -sA]), G @ np.array([cA, sA])]
                    owner += [i, i]
                elif cA > -1.0 + 1e-12:  # the flat side Z = 0 (90 deg) or the hull's chord
                    rows.append(G[:, 0])
                    owner.append(i)
        object.__setattr__(self, "_kink_owner", tuple(owner))
        return np.array(rows) if rows else np.zeros((0, 6))

    def _descend(self, y, best, wq, basis, iters, Pj=None):
        """Backtracking projected-(sub)gradient descent of φ on the unit sphere (batched).
        ``Pj`` (B, r, r), optional: projectors onto subspaces the iterates must stay in."""
        eta = np.full(len(y), 0.3)
        for _ in range(iters):
            h, p = self._support_scaled(y @ basis.T, point=True)
            g = p @ basis - wq
            if Pj is not None:
                g = np.einsum("bij,bj->bi", Pj, g)
            t = g - np.sum(g * y, axis=1, keepdims=True) * y
            tn = np.linalg.norm(t, axis=1)
            if not np.any(tn * eta > 1e-13):
                break
            yn = y - (eta / np.maximum(tn, 1e-300))[:, None] * t * np.minimum(tn, 1.0)[:, None]
            yn /= np.linalg.norm(yn, axis=1, keepdims=True)
            phin = self._support_scaled(yn @ basis.T) - np.sum(yn * wq, axis=1)
            better = phin < best
            y[better], best[better] = yn[better], phin[better]
            eta = np.where(better, np.minimum(eta * 2.0, 1.0), eta * 0.3)
        return best, y

    def _pieces(self, basis: np.ndarray):
        """The smooth pieces of ``h`` on the sphere of span(basis): for every subset of kink
        hyperplanes (at most one per rotor), an orthonormal basis (6, q) of their intersection
        within span(basis), with fixed sample directions and their support values. Cached."""
        key = basis.shape[1]
        cache = self.__dict__.setdefault("_piece_cache", {})
        if key in cache:
            return cache[key]
        import itertools
        L = self._kinks()
        per_rotor = {}
        for j, row in enumerate(L):
            per_rotor.setdefault(self._kink_owner[j], []).append(j)
        # per rotor: no kink, one of its edge kinks, or its whole sector (G_iᵀ d = 0)
        choices = [[None] + [(j,) for j in per_rotor.get(i, [])] + [("zero", i)]
                   for i in range(4) if self._kinds[i] != _FAILED]
        out, seen = [], []
        for combo in itertools.product(*choices):
            rows = []
            for c in combo:
                if c is None:
                    continue
                if c[0] == "zero":
                    rows += [self._Gs[c[1]][:, 0], self._Gs[c[1]][:, 1]]
                else:
                    rows.append(L[c[0]])
            if rows:
                M = np.array(rows) @ basis
                _, sv, vt = np.linalg.svd(M)
                rk = int(np.sum(sv > 1e-9 * max(sv[0], 1e-300)))
                sub = vt[rk:].T                       # (r, q)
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
            Y = _unit_sphere(_N_DIRS if q == basis.shape[1] else 40 * q, q, seed=12 + len(out))
            out.append((B6, Y, self._support_scaled(Y @ B6.T)))
        cache[key] = out
        return out

    def _min_sphere_chunk(self, ws, basis, Y, hY, iters):
        """min over unit d in span(basis) of φ(d) = h(d) - d·ws, batched; returns (φ, d (B, 6)).

        ``h`` is smooth except on the kink hyperplanes (:meth:`_kinks`); on every intersection
        of them the best sampled direction is refined by descent, and the least value is kept.
        """
        best = np.full(ws.shape[0], np.inf)
        dbest = np.zeros_like(ws)
        for B6, Yp, hYp in self._pieces(basis):
            wq = ws @ B6
            phi = hYp[None, :] - wq @ Yp.T
            j = np.argmin(phi, axis=1)
            y, b = Yp[j].copy(), phi[np.arange(len(j)), j]
            b, y = self._descend(y, b, wq, B6, iters)
            better = b < best
            best[better], dbest[better] = b[better], (y @ B6.T)[better]
        return best, dbest

    def nearest_normal(self, w) -> tuple[float, np.ndarray]:
        """``(margin, d)`` for one wrench (6,): the unit normal ``d`` (scaled coordinates, (6,))
        at the boundary point nearest to ``w``, which is ``w + margin * d * scale``."""
        w = np.asarray(w, dtype=np.float64).reshape(1, 6) / self.scale
        Q = self._Q
        if np.linalg.norm(w - (w @ Q) @ Q.T) <= _SPAN_TOL:
            m, d = self._min_sphere_chunk(w, Q, None, None, 200)
        else:
            m, d = self._min_sphere_chunk(w, np.eye(6), None, None, 100)
        return float(m[0]), d[0]

    # ------------------------------------------------------------------ slices
    def _slice(self, fixed_rows, fixed_values, free_rows, n_dirs: int, n_arc: int):
        from scipy.optimize import linprog
        V, nv = self._polytope(n_arc)
        dirs = _fibonacci(n_dirs)
        pts = []
        Aeq = V[list(fixed_rows)]
        beq = np.asarray(fixed_values) / self.scale[list(fixed_rows)]
        for d in dirs:
            res = linprog(-(d @ V[list(free_rows)]), A_ub=nv, b_ub=np.ones(nv.shape[0]), A_eq=Aeq, b_eq=beq,
                          bounds=(0, None), method="highs")
            if res.status != 0:
                return np.zeros((0, 3))
            pts.append(V[list(free_rows)] @ res.x * self.scale[list(free_rows)])
        return np.array(pts)

    def force_slice(self, n_dirs: int = 200, *, n_arc: int = 128) -> np.ndarray:
        """Boundary points of the forces reachable at zero moment, N, shape (n_dirs, 3).

        For each of ``n_dirs`` directions ``d`` (a Fibonacci sphere) the force maximising ``d·F``
        subject to ``M = 0``, by an LP (HiGHS) over an inner ``n_arc``-gon approximation of each
        sector (radial error ``1 - cos(alpha_max / n_arc)``, 7.5e-5 for 90° and 128). Empty
        (0, 3) if no force but zero is reachable at zero moment... or the LP is infeasible.
        """
        return self._slice((3, 4, 5), (0.0, 0.0, 0.0), (0, 1, 2), int(n_dirs), int(n_arc))

    def moment_slice(self, n_dirs: int = 200, *, n_arc: int = 128) -> np.ndarray:
        """Boundary points of the moments reachable at the hover force ``[0, 0, m g]``, N m,
        shape (n_dirs, 3), as :meth:`force_slice`; (0, 3) if that force is not reachable."""
        P = self.params
        return self._slice((0, 1, 2), (0.0, 0.0, P.m * P.g), (3, 4, 5), int(n_dirs), int(n_arc))

    # ------------------------------------------------------------------ helpers for hover
    def hover_wrench(self, phi, theta) -> np.ndarray:
        """Rotor wrench of a strict hover at roll ``phi``, pitch ``theta`` (rad), (..., 6):
        ``F = Rᵀ [0, 0, m g] = m g [-sin θ, sin φ cos θ, cos φ cos θ]``, ``M = 0``."""
        phi, theta = np.broadcast_arrays(np.asarray(phi, float), np.asarray(theta, float))
        mg = self.params.m * self.params.g
        ct = np.cos(theta)
        z = np.zeros_like(ct)
        return np.stack([-mg * np.sin(theta), mg * np.sin(phi) * ct, mg * np.cos(phi) * ct, z, z, z], -1)


def _decouple(N: np.ndarray, owner) -> np.ndarray | None:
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


def _fibonacci(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors (n, 3) on the sphere (deterministic)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    a = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(a), r * np.sin(a), z], -1)


def _stuck_items(stuck_tilts) -> tuple[tuple[int, float], ...]:
    if stuck_tilts is None:
        return ()
    if not isinstance(stuck_tilts, Mapping):
        raise InputError(f"stuck_tilts = {_short(stuck_tilts)}: must be a mapping rotor -> tilt (rad)")
    return tuple(stuck_tilts.items())


def wrench_set(params: VehicleParams, *, failed_rotors: Iterable[int] = (), stuck_tilts=None) -> WrenchSet:
    """The attainable rotor wrench set (quasi-static, body frame), see :class:`WrenchSet`.

    Parameters
    ----------
    params : VehicleParams
    failed_rotors : iterable of int
        Rotor numbers 1..4 that are stopped.
    stuck_tilts : mapping int -> float, optional
        Rotor number -> frozen tilt, rad, within ``±alpha_max``.

    Raises
    ------
    InputError
        A rotor number outside 1..4, a tilt out of range, or a rotor both failed and stuck.
    """
    try:
        failed = tuple(failed_rotors)
    except TypeError:
        raise InputError(f"failed_rotors = {_short(failed_rotors)}: must be a sequence of rotor numbers") from None
    return WrenchSet(params=params, failed_rotors=failed, stuck_tilts=_stuck_items(stuck_tilts))


# ====================================================================================== hover
@dataclass(frozen=True, kw_only=True, eq=False)
class HoverEnvelope:
    """Strict hovers over a (φ, θ) grid.

    Attributes
    ----------
    phi, theta : ndarray (n,), (m,)
        Grid of roll and pitch, rad, each from -90° to 90° in ``step_deg``.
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


def hover_envelope(params: VehicleParams, *, failed_rotors: Iterable[int] = (), stuck_tilts=None,
                   step_deg: float = 1.0) -> HoverEnvelope:
    """Where a strict hover exists over roll and pitch in [-90°, 90°], and with which margin.

    Parameters
    ----------
    params : VehicleParams
    failed_rotors, stuck_tilts
        As :func:`wrench_set`.
    step_deg : float
        Grid step, degrees, in (0, 90].

    Returns
    -------
    HoverEnvelope
        Yaw does not matter (the hover wrench depends on φ and θ only). For the nominal vehicle
        ``max_pitch = max_roll = atan(l kp / (2 b))`` when thrust allows (79.34°, default vehicle).
    """
    try:
        step = float(step_deg)
    except (TypeError, ValueError):
        raise InputError(f"step_deg = {_short(step_deg)}: must be a real number") from None
    if not (math.isfinite(step) and 0.0 < step <= 90.0):
        raise InputError(f"step_deg = {step!r}: must be in (0, 90]")
    ws = wrench_set(params, failed_rotors=failed_rotors, stuck_tilts=stuck_tilts)
    n = int(round(90.0 / step))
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
    dim = _hover_basis(ws).shape[1] - 1
    if dim == 2 and np.isfinite(marg).any():
        k = int(np.nanargmax(marg))
        best, best_m = (float(PH.flat[k]), float(TH.flat[k])), float(marg.flat[k])
    else:
        s = _best_strict(ws)
        best, best_m = (s[0], float(s[1])) if s is not None else (None, math.nan)
        if best is not None:
            best = (best[0], best[1])
    return HoverEnvelope(
        phi=grid, theta=grid, feasible=feas, margin=marg, pitch_range=pr, roll_range=rr,
        max_pitch=None if pr is None else max(abs(pr[0]), abs(pr[1])),
        max_roll=None if rr is None else max(abs(rr[0]), abs(rr[1])),
        best_attitude=best, best_margin=best_m, hover_dim=dim,
    )


def _hover_basis(ws: WrenchSet) -> np.ndarray:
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


def _best_strict(ws: WrenchSet):
    """``((φ, θ), margin)`` of the largest-margin strict hover, searched over the unit hover
    forces in the span (a point pair, a circle of 1440 or a sphere of 3,000 samples, then a
    finer local sample around the best), or None."""
    Bf = _hover_basis(ws)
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
        Fh = _fibonacci(3000)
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
    return _attitude_of(Fh[k]), float(m[k])


# ====================================================================================== failures
@dataclass(frozen=True, kw_only=True, eq=False)
class RelaxedHover:
    """A relaxed hover: constant body rates about the vertical thrust axis (Mueller & D'Andrea).

    Attributes
    ----------
    x : ndarray (12,)
        State at ψ = 0: rates ``ω = spin_rate * axis``, attitude, zero velocity and position.
    u : ndarray (8,)
        Inputs; failed rotors 0, stuck tilts at their value.
    spin_rate : float
        Rate about the axis, rad/s (signed).
    axis : ndarray (3,)
        Unit spin axis in the body frame (equal to the thrust direction; vertical in the
        inertial frame).
    residual : float
        ``max |ẋ|`` over the rates, velocity and position derivatives (the Euler angles turn).
    margin : float
        Wrench margin of the rotor wrench in the same metric as :meth:`WrenchSet.margin`.
    """

    x: np.ndarray
    u: np.ndarray
    spin_rate: float
    axis: np.ndarray
    residual: float
    margin: float

    def __post_init__(self) -> None:
        for name in ("x", "u", "axis"):
            a = np.array(getattr(self, name), dtype=np.float64)
            a.setflags(write=False)
            object.__setattr__(self, name, a)


@dataclass(frozen=True, kw_only=True, eq=False)
class FailureCase:
    """Hover after a failure: the best strict hover and a relaxed (spinning) hover, if any.

    Attributes
    ----------
    failed_rotors : tuple of int
    stuck_tilts : tuple of (int, float)
    strict : OperatingPoint or None
        Largest-margin strict hover (residual <= 1e-9, failed rotors' inputs zero).
    strict_margin : float
        Its margin (NaN if none).
    relaxed : RelaxedHover or None
    relaxed_margin : float
    message : str
        One line: what was found, or why nothing was.
    """

    failed_rotors: tuple[int, ...]
    stuck_tilts: tuple[tuple[int, float], ...]
    strict: OperatingPoint | None
    strict_margin: float
    relaxed: RelaxedHover | None
    relaxed_margin: float
    message: str

    @property
    def kind(self) -> str:
        """``"strict"``, ``"relaxed"``, ``"strict+relaxed"`` or ``"none"``."""
        parts = [n for n, v in (("strict", self.strict), ("relaxed", self.relaxed)) if v is not None]
        return "+".join(parts) or "none"

    def to_dict(self) -> dict:
        """JSON-ready summary (SI units)."""
        d = {"failed_rotors": list(self.failed_rotors), "stuck_tilts": dict(self.stuck_tilts),
             "kind": self.kind, "message": self.message,
             "strict_margin": None if self.strict is None else self.strict_margin,
             "relaxed_margin": None if self.relaxed is None else self.relaxed_margin}
        if self.strict is not None:
            d["strict"] = self.strict.to_dict()
        if self.relaxed is not None:
            d["relaxed"] = {"spin_rate": self.relaxed.spin_rate, "axis": self.relaxed.axis.tolist(),
                            "u": self.relaxed.u.tolist(), "x": self.relaxed.x.tolist(),
                            "residual": self.relaxed.residual}
        return d


def _u_from_forces(ws: WrenchSet, f: np.ndarray) -> np.ndarray:
    """Inputs ``[Ω, α]`` from rotor forces ``(X_i, Z_i)`` (4, 2), clamped to the limits (ulps)."""
    P = ws.params
    u = np.zeros(8)
    for i in range(4):
        if ws._kinds[i] == _FAILED:
            continue
        T = math.hypot(f[i, 0], f[i, 1])
        u[i] = SPIN_SIGNS[i] * min(math.sqrt(T / P.kp), P.omega_max)
        if ws._kinds[i] == _STUCK:
            u[4 + i] = ws._tilt0[i]
        else:
            a = math.atan2(f[i, 0], f[i, 1]) if T > 0.0 else 0.0
            u[4 + i] = max(-P.alpha_max, min(a, P.alpha_max))
    return u


def _strict_point(ws: WrenchSet):
    s = _best_strict(ws)
    if s is None:
        return None, math.nan
    (phi, theta), m = s
    w = ws.hover_wrench(phi, theta)
    f = ws._inputs_for(w)
    if f is None:
        return None, math.nan
    u = _u_from_forces(ws, f)
    x = np.zeros(12)
    x[3], x[4] = phi, theta
    residual = float(np.max(np.abs(dynamics(x, u, ws.params))))
    if residual > RESIDUAL_TOL:
        return None, math.nan
    P = ws.params
    value = float(sum((P.kp * w_ * w_) ** 2 for w_ in u[:4]))
    active = [f"alpha{k + 1}" for k in range(4) if ws._kinds[k] == _FREE and abs(u[4 + k]) >= P.alpha_max * (1 - 1e-9)]
    active += [f"Omega{k + 1}" for k in range(4) if abs(u[k]) >= P.omega_max * (1 - 1e-9)]
    desc = _case_label(ws)
    op = OperatingPoint(
        x=x, u=u, residual=residual, objective=Objective.MIN_THRUST, objective_value=value,
        status=TrimStatus.AT_LIMIT if active else TrimStatus.CONVERGED,
        message=f"largest-margin strict hover with {desc}" + (f"; active limits: {', '.join(active)}" if active else ""),
        attitude=(phi, theta, 0.0), velocity=(0.0, 0.0, 0.0),
    )
    return op, m


def _case_label(ws: WrenchSet) -> str:
    parts = []
    if ws.failed_rotors:
        parts.append("rotor" + ("s " if len(ws.failed_rotors) > 1 else " ")
                     + " and ".join(map(str, ws.failed_rotors)) + " failed")
    for k, a in ws.stuck_tilts:
        parts.append(f"servo {k} stuck at {math.degrees(a):.1f} deg")
    return ", ".join(parts) or "no failure"


def _relaxed_point(ws: WrenchSet, *, n_starts: int = 8):
    """A relaxed hover by SLSQP on :func:`tiltquad.model.dynamics` (multi-start), or (None, why)."""
    from scipy.optimize import minimize

    P = ws.params
    work = [i for i in range(4) if ws._kinds[i] != _FAILED]
    free = [i for i in work if ws._kinds[i] == _FREE]
    if not work:
        return None, "no rotor left"
    spins = {SPIN_SIGNS[i] for i in work}
    if len(work) == 2 and abs(work[0] - work[1]) == 2 and len(spins) == 1:
        return None, (f"rotors {work[0] + 1} and {work[1] + 1} spin the same way: their drag torque along "
                      "the thrust is -(b/kp) s |F|^2 != 0 and the model has no aerodynamic damping of "
                      "body rotation to balance it")
    nW, nF = len(work), len(free)

    def unpack(z):
        u = np.zeros(8)
        for k, i in enumerate(work):
            u[i] = SPIN_SIGNS[i] * z[k] * P.omega_max
        for k, i in enumerate(free):
            u[4 + i] = z[nW + k]
        for i in work:
            if ws._kinds[i] == _STUCK:
                u[4 + i] = ws._tilt0[i]
        phi, theta, rate = z[nW + nF], z[nW + nF + 1], z[nW + nF + 2]
        axis = np.array([-math.sin(theta), math.cos(theta) * math.sin(phi), math.cos(theta) * math.cos(phi)])
        x = np.zeros(12)
        x[0:3] = rate * axis
        x[3], x[4] = phi, theta
        return x, u, rate, axis

    sc = np.array([1.0 / P.Jxx, 1.0 / P.Jyy, 1.0 / P.Jzz, 1 / P.g if P.g else 1, 1 / P.g if P.g else 1, 1 / P.g if P.g else 1])

    def eqs(z):
        x, u, _, _ = unpack(z)
        xd = dynamics(x, u, P)
        return np.concatenate([xd[0:3], xd[6:9]]) / sc

    bounds = [(0.0, 1.0)] * nW + [(-P.alpha_max, P.alpha_max)] * nF + [(-math.pi, math.pi), (-0.5 * math.pi, 0.5 * math.pi), (-200.0, 200.0)]
    rng = np.random.default_rng(7)
    best = None
    for s in range(n_starts):
        z0 = np.concatenate([rng.uniform(0.3, 0.9, nW), rng.uniform(-1, 1, nF) * min(P.alpha_max, 1.2),
                             [rng.uniform(-math.pi, math.pi), rng.uniform(-1.2, 1.2),
                              (1 if s % 2 else -1) * rng.uniform(2.0, 60.0)]])
        res = minimize(lambda z: float(np.sum(z[:nW] ** 4)), z0, method="SLSQP", bounds=bounds,
                       constraints=[{"type": "eq", "fun": eqs}], options={"maxiter": 300, "ftol": 1e-14})
        z = res.x
        if np.max(np.abs(eqs(z))) > 1e-7:
            continue
        z = _newton_polish(eqs, z, bounds)
        x, u, rate, axis = unpack(z)
        xd = dynamics(x, u, P)
        residual = float(max(np.abs(xd[0:3]).max(), np.abs(xd[6:12]).max()))
        if residual > RESIDUAL_TOL or abs(rate) < 1e-3:
            continue
        if np.any(np.abs(u[:4]) > P.omega_max * (1 + 1e-12)) or np.any(np.abs(u[4:]) > P.alpha_max * (1 + 1e-12)):
            continue
        T = P.kp * u[:4] ** 2
        f = np.stack([T * np.sin(u[4:]), T * np.cos(u[4:])], -1)
        w = sum(ws._G[i] @ f[i] for i in work)
        m = float(ws.margin(w))
        if best is None or m > best[1]:
            best = (RelaxedHover(x=x, u=u, spin_rate=rate, axis=axis, residual=residual, margin=m), m)
    if best is None:
        return None, f"no constant-rate equilibrium found from {n_starts} starts (SLSQP on the model)"
    return best[0], ""


def _newton_polish(eqs, z, bounds, steps: int = 8):
    """Least-norm Gauss-Newton steps on the equality residual (finite-difference Jacobian)."""
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    for _ in range(steps):
        r = eqs(z)
        if np.max(np.abs(r)) < 1e-13:
            break
        J = np.empty((r.size, z.size))
        for k in range(z.size):
            h = 1e-7 * max(1.0, abs(z[k]))
            zp, zm = z.copy(), z.copy()
            zp[k] += h
            zm[k] -= h
            J[:, k] = (eqs(zp) - eqs(zm)) / (2 * h)
        z = np.clip(z - np.linalg.lstsq(J, r, rcond=None)[0], lo, hi)
    return z


def failed_hover(params: VehicleParams, failed_rotors: Iterable[int] = (), stuck_tilts=None) -> FailureCase:
    """Hover after rotor failures or stuck servos: the largest-margin strict hover, and a relaxed
    (spinning) hover, each where one exists.

    Parameters
    ----------
    params : VehicleParams
    failed_rotors : iterable of int
        Stopped rotors, numbers 1..4 (their inputs are zero).
    stuck_tilts : mapping int -> float, optional
        Frozen servos: rotor number -> tilt, rad.

    Returns
    -------
    FailureCase
        ``strict`` is an :class:`~tiltquad.trim.OperatingPoint` (model residual <= 1e-9, every
        input within its limits), ``relaxed`` a :class:`RelaxedHover`; ``message`` says which
        exist and, if neither, why.
    """
    ws = wrench_set(params, failed_rotors=failed_rotors, stuck_tilts=stuck_tilts)
    strict, sm = _strict_point(ws)
    relaxed, why = _relaxed_point(ws)
    label = _case_label(ws)
    parts = []
    if strict is not None:
        phi, theta = strict.attitude[0], strict.attitude[1]
        parts.append(f"strict hover at roll {math.degrees(phi):.2f} deg, pitch {math.degrees(theta):.2f} deg, "
                     f"margin {sm:.4f}")
    else:
        dim = _hover_basis(ws).shape[1]
        parts.append("no strict hover" + (": at zero moment the rotors can produce no net force direction"
                                           if dim == 0 else " within the limits"))
    if relaxed is not None:
        parts.append(f"relaxed hover spinning at {relaxed.spin_rate:.2f} rad/s, margin {relaxed.margin:.4f}")
    else:
        parts.append(f"no relaxed hover ({why})")
    return FailureCase(failed_rotors=ws.failed_rotors, stuck_tilts=ws.stuck_tilts, strict=strict,
                       strict_margin=sm, relaxed=relaxed,
                       relaxed_margin=math.nan if relaxed is None else relaxed.margin,
                       message=f"{label}: " + "; ".join(parts))


def failure_table(params: VehicleParams) -> list[FailureCase]:
    """All single-rotor failures (4), double failures (6) and each servo stuck at 0 and at
    ``±alpha_max`` (12): 22 :class:`FailureCase` rows, in that order."""
    rows = [failed_hover(params, (k,)) for k in range(1, 5)]
    rows += [failed_hover(params, (a, b)) for a in range(1, 5) for b in range(a + 1, 5)]
    A = params.alpha_max
    rows += [failed_hover(params, (), {k: t}) for k in range(1, 5) for t in (0.0, A, -A)]
    return rows
