"""The numpy backend of :func:`tiltquad.simulate_batch`, for machines without a working C compiler.

:func:`run_numpy` runs the loop of the compiled kernel (:mod:`tiltquad.sim.batch.c_loop`) on
arrays ``(rows, N)`` over the N vehicles, phase by phase in the same order of operations (except
FMA contraction and sin/cos), so it agrees with the C backend to rounding (``tests/test_batch.py``
compares the two at 1e-12), both fidelities (``"full"``: :func:`numpy_rhs_full`, the same SymPy
expressions the C is printed from); about 500x slower. It returns the same outputs as
:func:`tiltquad.sim.batch.c_backend.run_c`, the metrics reduced exactly as the C reduces them.
"""

from __future__ import annotations

import functools

import numpy as np

from ...compiled.fallback import numpy_rhs
from ...reference.join import apply_join
from ...state import SPIN_SIGNS
from ..events import COS_THETA_MIN, DIVERGENCE_BOUND
from ..scenarios import SETTLE_BAND
from . import c_loop
from .problem import Problem

__all__ = ["run_numpy"]

_TWO_PI = 2.0 * np.pi
_FMAX = np.finfo(float).max


def _nmax(m, v):
    """max(m, v) as the C ``tqb_max``: a NaN already in ``m`` stays."""
    t = np.where(m >= v, m, v)
    return np.where(m != m, m, t)


class _Loop:
    """The per-vehicle state of the closed loop as ``(rows, N)`` arrays (names as in the C)."""

    def __init__(self, P: Problem):
        self.P, self.rhs = P, numpy_rhs()
        n, nz = P.n, P.nz
        bc = lambda a: np.broadcast_to(a, (n, a.shape[-1])).T.copy()  # noqa: E731  (rows, N)
        self.Y = bc(P.y0)  # x0 and the initial actuator values
        self.prm, act, self.G, self.wc = bc(P.prm), bc(P.act), bc(P.gain), bc(P.wc)  # G: law rows (nlaw, N)
        self.G2 = bc(P.gain2) if P.gain2 is not None else None
        self.KSW = bc(P.ksw)[0] if P.ksw is not None else None
        self.FS = bc(P.fs) if P.fs is not None else np.full((8, n), np.inf)
        self.FV = np.zeros((4, n))
        self.SQ, self.NSQ, self.MZN = np.zeros(n), np.zeros(n), np.full(n, -np.inf)
        self.SNAPK = bc(P.snap)[0] if P.snap is not None else np.full(n, -1.0)
        self.SN = np.full((12, n), np.nan)
        self.wmax, self.amax, self.tup, self.tdown, self.tserv, self.rmax = act[:6]  # tup, tdown, tserv: reciprocals
        self.sat_on = act[6] != 0.0
        if P.full:  # second-order servo gains, the model's parameters with JM_t
            self.skp, self.s2zw = act[7], act[8]
            self.pf, self.rhs_full = np.concatenate([self.prm, act[9:10]]), numpy_rhs_full()
        self.spin = np.array(SPIN_SIGNS)[:, None]
        self.C, self.UC, self.CL = np.zeros((8, n)), np.zeros((8, n)), np.zeros((8, n), dtype=bool)
        self.Z, self.ZH = np.zeros((nz, n)), np.zeros((nz, n))
        self.RUN, self.FIN = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
        self.ST, self.EV, self.KL = np.zeros(n), np.full(n, -1.0), np.zeros(n)
        self.MPE, self.LOUT, self.MPHI, self.MTH = np.zeros(n), np.full(n, -1.0), np.zeros(n), np.zeros(n)
        self.MAL, self.TPREV, self.SAT = np.zeros((4, n)), np.zeros((4, n)), np.zeros((8, n))
        self.EFF, self.EFFC, self.OS = np.zeros(n), np.zeros(n), np.full(n, -np.inf)
        H = P.hold_k.shape[0]
        self.HP, self.HA = np.full((H, n), -np.inf), np.full((H, n), -np.inf)
        self.rec = None
        if P.rec_every:
            self.rec = tuple(np.full((n, P.n_rec, c), np.nan) for c in (12, 8, 8, max(nz, 1)))

    # ------------------------------------------------------------------ the controller update
    def update(self, k: int, REF) -> np.ndarray:
        """The controller at sample ``k``; returns the vehicles whose update was committed."""
        P, n, nz = self.P, self.P.n, self.P.nz
        if P.gt is not None:  # the law of this update, shared
            self.G = np.broadcast_to(P.gt[min(k // P.m, P.gt.shape[0] - 1)][:, None], self.G.shape).copy()
        if self.G2 is not None:  # vehicles past their switch step fly the second law
            self.G = np.where(float(k) >= self.KSW, self.G2, self.G)
        ncol = 12 + nz
        gain = self.G[:8 * ncol].reshape(8, ncol, n)
        fm, uo, zon = self.G[8 * ncol:8 * ncol + 8], self.G[8 * ncol + 8:8 * ncol + 16], self.G[8 * ncol + 16:]
        E = self.Y[:12] - REF[:12]
        d = E[3:6]
        E[3:6] = d - _TWO_PI * np.rint(d / _TWO_PI)
        acc = np.zeros((8, n))
        for c in range(12):
            acc = acc + gain[:, c] * E[c]
        UN = (REF[12:20] * fm + uo) - acc
        if nz:
            acc = np.zeros((8, n))
            for mm in range(nz):
                acc = acc + gain[:, 12 + mm] * self.Z[mm]
            UN = UN - acc
        ZN = np.where(zon != 0.0, self.Z + P.cdt * E[P.int_idx], self.Z) if nz else self.Z
        sw = self.spin * UN[:4]
        cw = np.where(sw < 0.0, 0.0, np.where(sw > self.wmax, self.spin * self.wmax, UN[:4]))
        ca = np.where(UN[4:] < -self.amax, -self.amax, np.where(UN[4:] > self.amax, self.amax, UN[4:]))
        cnew = np.where(self.sat_on, np.concatenate([cw, ca]), UN)
        bad = ~(np.all(np.abs(UN) <= _FMAX, axis=0) & np.all(np.abs(ZN) <= _FMAX, axis=0))
        run = self.RUN.copy()
        cf = self._faults(k, cnew, run)
        self.UC[:, run], self.C[:, run], self.CL[:, run] = UN[:, run], cf[:, run], (cnew != UN)[:, run]
        commit = run & ~bad
        div = run & bad
        self.ST[div], self.EV[div], self.FIN[div], self.RUN[div] = 1.0, float(k), True, False
        if nz:
            self.ZH[:, commit], self.Z[:, commit] = self.Z[:, commit], ZN[:, commit]
        return commit

    def _faults(self, k: int, c: np.ndarray, run: np.ndarray) -> np.ndarray:
        """The saturated command ``c`` (8, N) with the active faults (sim.faults.apply_faults)."""
        kk, FS = float(k), self.FS
        cf = c.copy()
        cf[:4] = np.where(kk >= FS[:4], 0.0, c[:4])
        src = self.Y[16:20] if self.P.realistic else c[4:]
        self.FV = np.where(run & (kk == FS[4:]), src, self.FV)
        cf[4:] = np.where(kk >= FS[4:], self.FV, c[4:])
        return cf

    # ------------------------------------------------------------------ the sample
    def sample(self, k: int, REF, commit, last: bool) -> None:
        """Reduce the metrics of sample ``k`` and record it."""
        P, Y, dt = self.P, self.Y, self.P.dt
        on = self.RUN | self.FIN
        dp = Y[9:12] - REF[9:12]
        pe = np.sqrt(dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2])
        self.MPE = np.where(on, _nmax(self.MPE, pe), self.MPE)
        cs = on & (k % P.m == 0 or last)
        self.SQ, self.NSQ = np.where(cs, self.SQ + pe * pe, self.SQ), np.where(cs, self.NSQ + 1.0, self.NSQ)
        self.MZN = np.where(on, _nmax(self.MZN, -Y[11]), self.MZN)
        self.SN = np.where(on & (float(k) == self.SNAPK), Y[:12], self.SN)
        self.LOUT = np.where(on & (pe >= SETTLE_BAND), float(k), self.LOUT)
        self.MPHI = np.where(on, _nmax(self.MPHI, np.abs(Y[3])), self.MPHI)
        self.MTH = np.where(on, _nmax(self.MTH, np.abs(Y[4])), self.MTH)
        ua = Y[12:20] if P.realistic else self.C
        self.MAL = np.where(on, _nmax(self.MAL, np.abs(ua[4:])), self.MAL)
        T = self.prm[3] * (ua[:4] * ua[:4])
        TP = self.TPREV
        s = (((T[0] + TP[0]) + (T[1] + TP[1])) + (T[2] + TP[2])) + (T[3] + TP[3])
        dtk = float(k) * dt - float(k - 1) * dt
        term = 0.5 * s * dtk
        e1 = self.EFF + term
        err = np.where(np.abs(self.EFF) >= np.abs(term), (self.EFF - e1) + term, (term - e1) + self.EFF)
        add = on & (k > 0)
        self.EFF, self.EFFC = np.where(add, e1, self.EFF), np.where(add, self.EFFC + err, self.EFFC)
        self.TPREV = np.where(on, T, self.TPREV)
        if P.os_mode:
            o = REF[9:12] if P.os_mode == 2 else P.os[:3, None]
            sg = -1.0 if P.os_mode == 2 else 1.0
            ov = sg * (((Y[9] - o[0]) * P.os[3] + (Y[10] - o[1]) * P.os[4]) + (Y[11] - o[2]) * P.os[5])
            self.OS = np.where(on, _nmax(self.OS, ov), self.OS)
        self.KL = np.where(on, float(k), self.KL)
        for hd in range(P.hold_k.shape[0]):
            if P.hold_k[hd, 0] <= k <= P.hold_k[hd, 1]:
                sp = P.hold_sp[hd]
                dp = Y[9:12] - sp[:3, None]
                hpe = np.sqrt(dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2])
                att = np.abs((Y[3:6] - sp[3:6, None] + np.pi) % _TWO_PI - np.pi)
                am = _nmax(_nmax(att[0], att[1]), att[2])
                self.HP[hd] = np.where(on, _nmax(self.HP[hd], hpe), self.HP[hd])
                self.HA[hd] = np.where(on, _nmax(self.HA[hd], am), self.HA[hd])
        rec = self.rec
        if rec is not None and (k % P.rec_every == 0 or last):
            row = P.n_rec - 1 if last else k // P.rec_every
            rec[0][on, row] = Y[:12, on].T
            rec[1][on, row] = self.UC[:, on].T
            rec[2][on, row] = ua[:, on].T
            if P.nz:
                zk = np.where((~commit & (k % P.m == 0))[None, :], self.Z, self.ZH)
                rec[3][on, row] = zk[:, on].T
        self.FIN[:] = False

    # ------------------------------------------------------------------ one RK4 step
    def _f_real(self, y, w):
        out = np.empty_like(y)
        out[:12] = self.rhs(y[:12], y[12:20], self.prm, w)
        a, c = y[12:20], self.C
        out[12:16] = (c[:4] - a[:4]) * np.where(np.abs(c[:4]) > np.abs(a[:4]), self.tup, self.tdown)
        d = (c[4:] - a[4:]) * self.tserv
        out[16:20] = np.where(d < -self.rmax, -self.rmax, np.where(d > self.rmax, self.rmax, d))
        return out

    def _f_full(self, y, w):
        """The 24-state system of fidelity "full" (c_bodies.rates_full, then tq_rhs_full)."""
        a, ad, c = y[12:20], y[20:24], self.C
        r = np.empty((12, y.shape[1]))
        r[:4] = (c[:4] - a[:4]) * np.where(np.abs(c[:4]) > np.abs(a[:4]), self.tup, self.tdown)
        r[4:8] = ad
        d = self.skp * (c[4:] - a[4:])
        d = np.where(d < -self.rmax, -self.rmax, np.where(d > self.rmax, self.rmax, d))
        r[8:12] = self.s2zw * (d - ad)
        out = np.empty_like(y)
        out[:12] = self.rhs_full(y[:12], a, r[:8], r[8:12], self.pf, w)
        out[12:24] = r
        return out

    def _f_ideal(self, y, w):
        return self.rhs(y[:12], self.C, self.prm, w)

    def step(self, k: int) -> None:
        """One RK4 step from sample ``k``, then the divergence / singularity / ground checks."""
        P = self.P
        dt, h6, hh = P.dt, P.dt / 6.0, 0.5 * P.dt
        wt = P.wt[k].reshape(3, 3) if P.wt is not None else np.zeros((3, 3))
        w = [self.wc + wt[s_][:, None] for s_ in range(3)]
        y = self.Y if P.realistic else self.Y[:12]
        f = self._f_full if P.full else self._f_real if P.realistic else self._f_ideal
        k1 = f(y, w[0])
        k2 = f(y + hh * k1, w[1])
        k3 = f(y + hh * k2, w[1])
        k4 = f(y + dt * k3, w[2])
        yn = y + h6 * (((k1 + 2.0 * k2) + 2.0 * k3) + k4)
        ok = np.all(np.abs(yn) <= DIVERGENCE_BOUND, axis=0)
        run = self.RUN.copy()
        keep = run & ok
        y[:, keep] = yn[:, keep]
        self.SAT = self.SAT + np.where(keep, self.CL, False)
        div = run & ~ok
        sing = keep & (np.abs(np.cos(yn[4])) < COS_THETA_MIN)
        gnd = keep & ~sing & P.ground & (yn[11] < 0.0)
        stop = div | sing | gnd
        self.ST = np.where(div, 1.0, np.where(sing, 2.0, np.where(gnd, 3.0, self.ST)))
        self.EV = np.where(stop, float(k + 1), self.EV)
        self.RUN = self.RUN & ~stop
        self.FIN = self.FIN | sing | gnd

    # ------------------------------------------------------------------ outputs
    def outputs(self):
        P, n, H = self.P, self.P.n, self.P.hold_k.shape[0]
        met = np.empty((n, c_loop.NMET + 2 * H))
        M = c_loop.MET
        for name, val in (("status", self.ST), ("event_step", self.EV), ("last_step", self.KL),
                          ("max_pos_err", self.MPE), ("last_outside", self.LOUT), ("max_abs_phi", self.MPHI),
                          ("max_abs_theta", self.MTH), ("effort", self.EFF), ("effort_c", self.EFFC),
                          ("overshoot", self.OS), ("sq_pos_err", self.SQ), ("n_sq", self.NSQ),
                          ("neg_min_ze", self.MZN)):
            met[:, M[name]] = val
        met[:, M["max_abs_alpha"]:M["max_abs_alpha"] + 4] = self.MAL.T
        met[:, M["sat_steps"]:M["sat_steps"] + 8] = self.SAT.T
        met[:, M["snapshot"]:M["snapshot"] + 12] = self.SN.T
        met[:, M["hold"]:M["hold"] + H] = self.HP.T
        met[:, M["hold"] + H:M["hold"] + 2 * H] = self.HA.T
        if not P.realistic:
            self.Y[12:20] = self.C
        return self.Y.T, self.Z.T, self.UC.T, met, self.rec


@functools.lru_cache(maxsize=None)
def numpy_rhs_full():
    """:func:`tiltquad.symbolic.rhs_full` through :func:`sympy.lambdify` (numpy, cse) on rows:
    ``f(x (12, N), u (8, N), u_rate (8, N), alpha_accel (4, N), params + JM_t (13, N), wind (3, N))
    -> (12, N)``; the twin of the C ``tq_rhs_full`` printed from the same expressions."""
    import sympy as sp

    from ... import symbolic

    S = symbolic.symbols()
    f = sp.lambdify((S.state, S.inputs, S.u_rate, S.alpha_accel, S.full_params, S.wind), list(symbolic.rhs_full()),
                    modules="numpy", cse=True)

    def rhs(x, u, ur, aa, pf, w):
        out = np.empty_like(x)
        for k, row in enumerate(f(x, u, ur, aa, pf, w)):
            out[k] = row
        return out

    return rhs


def run_numpy(P: Problem):
    """The closed loop of ``P`` on numpy arrays: the outputs of :func:`~tiltquad.sim.batch.c_backend.run_c`."""
    loop = _Loop(P)
    n = P.n
    with np.errstate(all="ignore"):
        for k in range(P.n_steps + 1):
            last = k == P.n_steps
            if P.reft is not None:  # per-vehicle reference tables
                rows = np.clip(k + P.rsel[:, 1].astype(np.int64), 0, P.reft.shape[1] - 1)
                REF = np.broadcast_to(P.reft[P.rsel[:, 0].astype(np.int64), rows], (n, 20)).T
            else:
                REF = np.broadcast_to(P.ref[k if P.ref.shape[0] > 1 else 0], (n, 20)).T
            if P.jt is not None:  # the join, as the C loop adds it
                rows = np.array(REF.T)
                apply_join(rows, P.jt[k], P.jd)
                REF = rows.T
            commit = np.zeros(n, dtype=bool)
            if not last and k % P.m == 0:
                commit = loop.update(k, REF)
            loop.sample(k, REF, commit, last)
            if last:
                break
            loop.step(k)
            if not (loop.RUN | loop.FIN).any():
                break
    return loop.outputs()
