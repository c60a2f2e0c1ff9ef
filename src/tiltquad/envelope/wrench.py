"""The attainable rotor wrench set (issue 12, item 1); see :mod:`tiltquad.envelope` for the model."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from .._check import real_array
from ..errors import InputError, shown
from ..model import COS_GAMMA, SIN_GAMMA
from ..params import VehicleParams
from ..state import SPIN_SIGNS
from ._common import FAILED, FREE, SPAN_TOL, STUCK, decouple, fibonacci, rotor_number, stuck_items
from .margin import margin_scaled

__all__ = ["WrenchSet", "wrench_set"]


def _wrenches(w, name: str) -> np.ndarray:
    """``w`` as a float64 array (..., 6) of finite values, else a one-line InputError naming it."""
    w = real_array(w, name, finite=False)
    if w.shape[-1:] != (6,):
        raise InputError(f"{name} has shape {w.shape}: must be (..., 6)")
    bad = np.argwhere(~np.isfinite(w))
    if bad.size:
        i = tuple(int(k) for k in bad[0])
        raise InputError(f"{name}[{', '.join(map(str, i))}] = {float(w[i])!r}: must be finite")
    return w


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
            raise InputError(f"params = {shown(P)}: must be a VehicleParams")
        failed = tuple(sorted({rotor_number(k) for k in self.failed_rotors}))
        stuck = {}
        for k, a in self.stuck_tilts:
            k = rotor_number(k)
            try:
                a = float(a)
            except (TypeError, ValueError):
                raise InputError(f"stuck tilt of rotor {k} = {shown(a)}: must be a real number (rad)") from None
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
        kinds = [FAILED if i + 1 in failed else STUCK if i + 1 in stuck else FREE for i in range(4)]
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
            if kinds[i] == FREE:
                cols += [Gs[i, :, 0], Gs[i, :, 1]]
                owner += [i, i]
            elif kinds[i] == STUCK:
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
        set_(self, "_N", decouple(N, owner))
        free = [i for i in range(4) if kinds[i] == FREE]
        set_(self, "_Gf", np.concatenate([Gs[free, :, 0].T, Gs[free, :, 1].T], axis=1))  # (X1.., Z1..)
        set_(self, "_Us", np.array([Gs[i] @ np.array([math.sin(tilt0[i]), math.cos(tilt0[i])])
                                    for i in range(4) if kinds[i] == STUCK]).reshape(-1, 6).T)

    # ------------------------------------------------------------------ support function
    def _rotor_support(self, i: int, g: np.ndarray, point: bool):
        """σ_i(g) (...) and, if ``point``, the maximiser (..., 2) of rotor i for 2-vectors g."""
        Tm, kind = self._Tm, self._kinds[i]
        gx, gz = g[..., 0], g[..., 1]
        if kind == STUCK:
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
        if not point:   # all rotors at once (the hot path of the margin's line search)
            g = ds @ self._Gf
            n = g.shape[-1] // 2
            gx, gz = g[..., :n], g[..., n:]
            norm = np.sqrt(gx * gx + gz * gz)
            edge = np.maximum(np.abs(gx) * self._sA + gz * self._cA, 0.0)   # the better edge ray
            h = np.where(gz >= norm * self._cA, norm, edge).sum(axis=-1)
            if self._Us.shape[1]:
                h = h + np.maximum(ds @ self._Us, 0.0).sum(axis=-1)
            return self._Tm * h
        h = np.zeros(ds.shape[:-1])
        p = np.zeros(ds.shape) if point else None
        for i in range(4):
            if self._kinds[i] == FAILED:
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
        d = _wrenches(d, "d")
        ds = (d * self.scale).reshape(-1, 6)
        h = np.empty(ds.shape[0])
        for s in range(0, ds.shape[0], 16384):   # cache-sized blocks
            h[s:s + 16384] = self._support_scaled(ds[s:s + 16384])
        return h.reshape(d.shape[:-1])

    # ------------------------------------------------------------------ exact feasibility
    def _interval_plan(self):
        """Per working rotor, what :meth:`_intervals` needs that does not depend on the wrench:
        ``(col, m, j, bj, cons, free, bb)`` with ``cons`` the half-planes ``(q, r0, q·bj)`` (the
        bound is ``r0 - tol Tm``). Cached on the set."""
        plan = self.__dict__.get("_plan")
        if plan is not None:
            return plan
        N, Tm = self._N, self._Tm
        k = N.shape[1]
        plan, col = [], 0
        for i in range(4):
            kind = self._kinds[i]
            if kind == FAILED:
                continue
            m = 2 if kind == FREE else 1
            b = N[col:col + m]                                   # (m, k), one non-zero column
            j = int(np.argmax(np.abs(b).sum(axis=0))) if k else -1
            bj = b[:, j] if k and np.abs(b).sum() > 1e-14 else np.zeros(m)
            if kind == STUCK:
                cons = [(np.array([1.0]), 0.0), (np.array([-1.0]), -Tm)]
            elif self._cA >= 0.0:   # alpha_max <= 90 deg: the two edge half-planes through 0
                cons = [(np.array([-self._cA, self._sA]), 0.0), (np.array([self._cA, self._sA]), 0.0)]
            else:                   # the convex hull: the chord Z >= Tm cos A
                cons = [(np.array([0.0, 1.0]), Tm * self._cA)]
            plan.append((col, m, j, bj, [(q, r0, float(q @ bj)) for q, r0 in cons], kind == FREE, float(bj @ bj)))
            col += m
        self.__dict__["_plan"] = plan
        return plan

    def _intervals(self, w: np.ndarray, tol: float):
        """Exact feasibility of ``A v = w`` for a batch w (B, 6): (ok (B,), v_p (B, n), lo, hi (B, k))."""
        ws = w / self.scale
        A, n = self._A, self._A.shape[1]
        B = ws.shape[0]
        if n == 0:
            return np.linalg.norm(ws, axis=1) <= tol, np.zeros((B, 0)), np.zeros((B, 0)), np.zeros((B, 0))
        vp = ws @ self._pinv.T
        r = vp @ A.T - ws
        ok = np.sqrt(np.add.reduce(r * r, axis=1)) <= max(tol, SPAN_TOL)   # np.linalg.norm's arithmetic
        k = self._N.shape[1]
        lo = np.full((B, k), -np.inf)
        hi = np.full((B, k), np.inf)
        Tm = self._Tm
        tolN = tol * Tm
        for col, m, j, bj, cons, free, bb in self._interval_plan():
            a = vp[:, col:col + m]
            for q, r0, qb in cons:                               # q·(a + z b) >= r
                qa, r = a @ q, r0 - tolN
                if abs(qb) <= 1e-14:
                    ok &= qa >= r
                elif qb > 0:
                    lo[:, j] = np.maximum(lo[:, j], (r - qa) / qb)
                else:
                    hi[:, j] = np.minimum(hi[:, j], (r - qa) / qb)
            if free:   # disc |a + z b| <= Tm
                R2 = (Tm + tolN) ** 2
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
        w = _wrenches(w, "w")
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
            if self._kinds[i] == FREE:
                f[i] = v[col:col + 2]
                col += 2
            elif self._kinds[i] == STUCK:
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
            if kind == FAILED:
                continue
            if kind == STUCK:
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
    def _margin_split(self, w):
        w = _wrenches(w, "w")
        flat = w.reshape(-1, 6) / self.scale
        out, dirs = np.empty(flat.shape[0]), np.zeros(flat.shape)
        if self.dim == 0:
            n = np.linalg.norm(flat, axis=1)
            dirs = flat / np.where(n > 0, n, 1.0)[:, None]
            return -n, dirs, w.shape[:-1]
        Q = self._Q
        inspan = np.linalg.norm(flat - (flat @ Q) @ Q.T, axis=1) <= SPAN_TOL
        for mask, basis in ((inspan, Q), (~inspan, np.eye(6))):
            if mask.any():
                out[mask], dirs[mask] = margin_scaled(self, flat[mask], basis)
        return out, dirs, w.shape[:-1]

    def margin(self, w) -> np.ndarray:
        """Signed distance from ``w`` to the set's (relative) boundary, scaled metric, shape (...).

        Positive inside, negative outside; units of the scale (``m g`` for forces, ``l m g`` for
        moments). The definition is in :mod:`tiltquad.envelope`, the method (samples on the
        smooth pieces of the support function, then Riemannian Newton) in
        :mod:`tiltquad.envelope.margin`.

        Parameters
        ----------
        w : array (..., 6)
            Wrenches, N and N m.
        """
        out, _, shape = self._margin_split(w)
        return out.reshape(shape)

    def nearest_normal(self, w) -> tuple[float, np.ndarray]:
        """``(margin, d)`` for one wrench (6,): the unit normal ``d`` (scaled coordinates, (6,))
        at the boundary point nearest to ``w``, which is ``w + margin * d * scale``."""
        out, dirs, _ = self._margin_split(np.asarray(w, dtype=np.float64).reshape(1, 6))
        return float(out[0]), dirs[0]
    # ------------------------------------------------------------------ slices
    def _slice(self, fixed_rows, fixed_values, free_rows, n_dirs: int, n_arc: int):
        from scipy.optimize import linprog
        V, nv = self._polytope(n_arc)
        dirs = fibonacci(n_dirs)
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
        raise InputError(f"failed_rotors = {shown(failed_rotors)}: must be a sequence of rotor numbers") from None
    return WrenchSet(params=params, failed_rotors=failed, stuck_tilts=stuck_items(stuck_tilts))


