"""Certified region of attraction (:func:`certified_region`).
``V(ξ) = ξᵀ P ξ`` on the closed-loop state ``ξ = [x - x0 (12); z]``, ``P`` the cost-to-go of the
linear closed loop under the design's weights, ``A_clᵀ P + P A_cl = -(Q + Kᵀ R K)`` (discrete:
``A_clᵀ P A_cl - P = -(Q + Kᵀ R K)``): for a full design ``P`` *is* the Riccati solution ``S``; a
reduced-layout design adds ``r`` and ``ψ`` with their Bryson weights (the yaw loop's). The nonlinear
closed loop is ``ẋ = f(x, sat(u))`` (ideal actuators, commands clipped to the limits with the
spin sign kept), ``ż = e_I``; for a discrete design the check is ``V(F(ξ)) < V(ξ)`` for the
one-period map ``F`` (command held, RK4). See :func:`certified_region` for the bound.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from ..control.lqr import LQRController
from ..control.riccati import zoh
from ..errors import InputError
from ..params import VehicleParams
from ..state import SPIN_SIGNS, STATE_NAMES
from .loop import as_lqr_controller, full_plant

__all__ = ["Region", "certified_region"]


# ------------------------------------------------------------------------------ region of attraction
@dataclass(frozen=True, kw_only=True, eq=False)
class Region:
    """A certified level set ``{ξ : ξᵀ P ξ ≤ c}`` of the closed-loop Lyapunov function.

    Attributes
    ----------
    c : float
        Certified level (0 if nothing could be certified).
    c_sampled : float
        Largest level below which every sample had ``dV/dt < 0`` (no gap bound: not certified).
    P : (n, n) array
        The Lyapunov matrix on ``ξ = [x - x0; z]``.
    state_names : tuple of str
    discrete : bool
        ``True``: the check is ``V(F(ξ)) - V(ξ) < 0`` per controller period (rates below per period).
    n_samples : int
        Samples in the certified ball (per bisection step; ``n_evaluations`` counts all).
    n_evaluations : int
        Closed-loop evaluations in total (samples, probes' neighbours excluded, gradients included).
    worst_rate : float
        Largest sampled ``(dV/dt) / V`` inside the certified set, 1/s (discrete: ``ΔV / V`` per period).
    worst_dVdt : float
        Largest sampled ``dV/dt`` (per period for discrete designs) inside the certified set.
    decay_rate : float
        ``λ_min``: the slowest linear decay ``min ξᵀ(Q + KᵀRK)ξ / ξᵀPξ`` (1/s, or per period).
    remainder_max : float
        Largest sampled nonlinear remainder ``r`` in the certified ball (same units as ``decay_rate``).
    lipschitz : float
        Estimated Lipschitz constant of the nonlinear remainder ``r`` in the normalized
        coordinates ``η = Lᵀ ξ`` (``P = L Lᵀ``).
    gap : float
        Estimated covering radius of the samples in the certified ball (``η`` units, √V).
    safety : float
        Factor applied to ``lipschitz * gap``.
    axis_offsets : dict of str to float
        ``sqrt(c / P_ii)``: the largest offset of each state alone (the others at hover) inside.
    extents : dict of str to float
        ``sqrt(c (P⁻¹)_ii)``: the largest value of each state anywhere in the set.
    """

    c: float
    c_sampled: float
    P: np.ndarray = field(repr=False)
    state_names: tuple[str, ...]
    discrete: bool
    n_samples: int
    n_evaluations: int
    worst_rate: float
    worst_dVdt: float
    decay_rate: float
    remainder_max: float
    lipschitz: float
    gap: float
    safety: float
    axis_offsets: dict = field(repr=False)
    extents: dict = field(repr=False)

    def __repr__(self) -> str:
        per = "period" if self.discrete else "s"
        return (f"Region(c={self.c:.4g} (sampled {self.c_sampled:.4g}), {self.n_samples} samples, worst "
                f"dV/V={self.worst_rate:.3g} /{per}, decay {self.decay_rate:.3g} /{per}, L={self.lipschitz:.3g}, "
                f"gap={self.gap:.3g})")


def _saturate(u: np.ndarray, params: VehicleParams) -> np.ndarray:
    s = np.array(SPIN_SIGNS, dtype=np.float64)
    out = np.empty_like(u)
    out[..., :4] = s * np.clip(s * u[..., :4], 0.0, params.omega_max)
    out[..., 4:] = np.clip(u[..., 4:], -params.alpha_max, params.alpha_max)
    return out


class ClosedLoop:
    """The nonlinear closed loop on ξ = [x - x0; z] and its quadratic Lyapunov function."""

    def __init__(self, ctrl: LQRController, params: VehicleParams, substeps: int) -> None:
        import scipy.linalg as sla

        from ..control.base import angle_error

        self._angle_error = angle_error
        d = ctrl.design
        self.params, self.dt, self.substeps = params, d.dt, substeps
        self.x0, A, B, self.K, C_I = full_plant(ctrl, params)
        self.u0 = np.asarray(d.u0, dtype=np.float64)
        self.int_idx = np.array([int(np.argmax(row)) for row in C_I], dtype=int)
        n_i = C_I.shape[0]
        n = 12 + n_i
        self.names = STATE_NAMES + tuple(ctrl.state_names)
        # Weights on ξ: the design's Q on its states, Bryson weights on r, ψ for a reduced-layout design.
        idx = [STATE_NAMES.index(s) for s in d.linear_model.state_names] + list(range(12, n))
        Q = np.zeros((n, n))
        Q[np.ix_(idx, idx)] = d.Q
        for s in ("r", "psi"):
            i = STATE_NAMES.index(s)
            if s not in d.linear_model.state_names:
                Q[i, i] = 1.0 / d.max_deviation[s] ** 2
        Qcl = Q + self.K.T @ d.R @ self.K
        if d.dt is None:
            Acl = np.block([[A - B @ self.K[:, :12], -B @ self.K[:, 12:]], [C_I, np.zeros((n_i, n_i))]])
            P = sla.solve_continuous_lyapunov(Acl.T, -Qcl)
        else:
            Ad, Bd = zoh(A, B, d.dt)
            Acl = np.block([[Ad - Bd @ self.K[:, :12], -Bd @ self.K[:, 12:]], [d.dt * C_I, np.eye(n_i)]])
            P = sla.solve_discrete_lyapunov(Acl.T, Qcl)
        self.P = 0.5 * (P + P.T)
        self.Qcl = Qcl
        self.L = np.linalg.cholesky(self.P)            # P = L Lᵀ
        self.Linv_T = np.linalg.inv(self.L).T          # ξ = L⁻ᵀ η
        self.decay = float(sla.eigh(Qcl, self.P, eigvals_only=True)[0])
        self.n = n

    def command(self, xi):
        e = xi[..., :12].copy()
        e[..., 3:6] = self._angle_error(self.x0[3:6] + xi[..., 3:6], self.x0[3:6])
        u = self.u0 - e @ self.K[:, :12].T - xi[..., 12:] @ self.K[:, 12:].T
        return _saturate(u, self.params), e

    def change(self, xi):
        """dV/dt (continuous) or V(F(ξ)) - V(ξ) (discrete), for ξ (..., n)."""
        from ..model import dynamics

        u, e = self.command(xi)
        if self.dt is None:
            xidot = np.concatenate([dynamics(self.x0 + xi[..., :12], u, self.params), e[..., self.int_idx]], axis=-1)
            return 2.0 * np.einsum("...i,ij,...j->...", xi, self.P, xidot)
        x = self.x0 + xi[..., :12]
        h = self.dt / self.substeps
        f = lambda y: dynamics(y, u, self.params)  # noqa: E731
        for _ in range(self.substeps):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        nxt = np.concatenate([x - self.x0, xi[..., 12:] + self.dt * e[..., self.int_idx]], axis=-1)
        return self.V(nxt) - self.V(xi)

    def V(self, xi):
        return np.einsum("...i,ij,...j->...", xi, self.P, xi)

    def remainder(self, eta):
        """(h, r) at normalized points η (…, n), η ≠ 0: h = ΔV/V, r = h + ξᵀQ_clξ / V."""
        xi = eta @ self.Linv_T.T
        V = np.einsum("...i,...i->...", eta, eta)
        h = self.change(xi) / V
        return h, h + np.einsum("...i,ij,...j->...", xi, self.Qcl, xi) / V


def _ball(n_points: int, dim: int, radius: float, rng_or_sobol) -> np.ndarray:
    """Points uniform in the ``dim``-ball of ``radius`` from uniforms (n, dim + 1) in [0, 1)."""
    from scipy.special import ndtri

    U = rng_or_sobol
    g = ndtri(np.clip(U[:, :dim], 1e-12, 1 - 1e-12))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return g * (radius * U[:, dim:] ** (1.0 / dim))


def _check_region_args(*, n_samples, n_probes, substeps, safety, tol, seed) -> None:
    """Raise :class:`InputError` (one line naming the value) for a bad :func:`certified_region` option."""
    for name, v, lo in (("n_samples", n_samples, 16), ("n_probes", n_probes, 16), ("substeps", substeps, 1)):
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not lo <= v <= 2**24:
            raise InputError(f"{name}={v!r}: must be an integer in [{lo}, {2**24}]")
    for name, v, lo in (("safety", safety, 1.0), ("tol", tol, 1e-6)):
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or not v >= lo:
            raise InputError(f"{name}={v!r}: must be a finite number >= {lo}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise InputError(f"seed={seed!r}: must be an integer >= 0")


def _first_failure(cl: ClosedLoop, seed: int) -> tuple[float, int]:
    """Radial scan of ``|η|`` in 121 geometric steps over [1e-3, 1e3] along 2048 scrambled-Sobol
    directions (seeded): the first radius where some direction has ``h ≥ 0`` (the last radius if
    none), and the number of loop evaluations spent."""
    from scipy.stats import qmc

    n = cl.n
    dirs = _ball(2048, n, 1.0, qmc.Sobol(n + 1, scramble=True, seed=seed).random_base2(11))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radii = np.geomspace(1e-3, 1e3, 121)
    s_fail = radii[-1]
    evals = 0
    for s in radii:
        h, _ = cl.remainder(s * dirs)
        evals += len(dirs)
        if not np.all(h < 0.0):
            s_fail = float(s)
            break
    return s_fail, evals


def certified_region(controller_or_design, params: VehicleParams, *, n_samples: int = 2**14,
                     n_probes: int = 4096, seed: int = 0, safety: float = 1.5, substeps: int = 2,
                     tol: float = 0.02) -> Region:
    """The largest level ``c`` of ``V = ξᵀ P ξ`` certified to decrease along the nonlinear loop.

    Parameters
    ----------
    controller_or_design : LQRController or LQRDesign
    params : VehicleParams
        The vehicle (its model, limits ``omega_max``, ``alpha_max``); ideal actuators.
    n_samples : int
        Quasi-random (scrambled Sobol, seeded) samples of the ball checked per bisection step.
    n_probes : int
        Independent uniform points (seeded) used to estimate the samples' covering radius.
    seed : int
    safety : float
        Factor (≥ 1) applied to the Lipschitz-times-gap term.
    substeps : int
        RK4 steps per controller period for discrete designs.
    tol : float
        Relative precision of the bisection on ``sqrt(c)``.

    Returns
    -------
    Region

    Notes
    -----
    In ``η = Lᵀ ξ`` (``V = |η|²``) write ``h(η) = ΔV / V = -η̂ᵀ Q̃ η̂ + r(η)``, the first term
    the linear loop's exact decay (``Q̃ = L⁻¹ (Q + KᵀRK) L⁻ᵀ``, at least ``λ_min``), ``r`` the
    nonlinear remainder, ``O(|η|)`` and Lipschitz (clipping included). A ball ``|η|² ≤ c`` is
    certified when, on ``N`` samples of it with covering radius ``g`` and ``|∇r| ≤ L_r``::

        max_samples r + safety · L_r · g < λ_min

    (then ``h < 0`` at every point within ``g`` of a sample, i.e. everywhere). ``L_r`` is the
    largest ``|∇r|`` at the samples (forward differences of step ``1e-6 √c``); ``g`` the largest
    distance from ``n_probes`` independent uniform points of the ball to their nearest sample.
    Both are *estimates* (the true maxima may lie between the points), hence ``safety``.
    ``c`` is found by bisection on ``√c`` below the smallest sampled level where ``h ≥ 0``.
    """
    from scipy.spatial import cKDTree
    from scipy.stats import qmc

    ctrl = as_lqr_controller(controller_or_design, params)
    _check_region_args(n_samples=n_samples, n_probes=n_probes, substeps=substeps, safety=safety, tol=tol, seed=seed)
    cl = ClosedLoop(ctrl, params, int(substeps))
    n = cl.n
    lam = cl.decay
    m = int(math.ceil(math.log2(n_samples)))

    # 1. Smallest sampled level where h >= 0 (radial scan on quasi-random directions).
    s_fail, evals = _first_failure(cl, seed)

    sobol = qmc.Sobol(n + 1, scramble=True, seed=seed + 1).random_base2(m)
    probes_u = np.random.default_rng(seed + 2).random((int(n_probes), n + 1))
    unit_pts = _ball(len(sobol), n, 1.0, sobol)
    unit_probes = _ball(len(probes_u), n, 1.0, probes_u)
    g_unit = float(cKDTree(unit_pts).query(unit_probes)[0].max())  # covering radius of the unit ball
    fd = 1e-6

    def check(s: float):
        nonlocal evals
        eta = s * unit_pts
        eta = eta[np.linalg.norm(eta, axis=1) > 1e-9 * s]
        h, r = cl.remainder(eta)
        evals += len(eta)
        stats = {"h_max": float(h.max()), "r_max": float(r.max()), "dVdt_max": float((h * (eta**2).sum(1)).max())}
        if not (np.all(h < 0.0) and stats["r_max"] < lam):
            return False, stats, math.inf
        step = fd * s
        grad = np.empty_like(eta)
        for j in range(n):
            e2 = eta.copy()
            e2[:, j] += step
            grad[:, j] = (cl.remainder(e2)[1] - r) / step
        evals += n * len(eta)
        L = float(np.linalg.norm(grad, axis=1).max())
        bound = stats["r_max"] + safety * L * g_unit * s
        stats["L"] = L
        return bool(bound < lam), stats, bound

    lo, hi, best = 0.0, s_fail, None
    ok, st, _ = check(hi)
    if ok:
        lo, best = hi, st
    else:
        # (nothing certified down to 1e-12 of the scan's radius: c = 0, not an endless halving)
        while hi - lo > tol * hi and hi > 1e-12 * s_fail:
            mid = 0.5 * (lo + hi)
            ok, st, _ = check(mid)
            if ok:
                lo, best = mid, st
            else:
                hi = mid
    # Uncertified sampled level: the largest |η| below which every sample (dense, on the scan's
    # ball) decreases.
    eta = s_fail * unit_pts
    h, _ = cl.remainder(eta)
    evals += len(eta)
    rad = np.linalg.norm(eta, axis=1)
    bad = rad[~(h < 0.0)]
    c_sampled = float(min(bad.min(), s_fail) ** 2) if bad.size else float(s_fail**2)
    c = lo**2
    Pinv = np.linalg.inv(cl.P)
    names = cl.names
    return Region(
        c=c, c_sampled=c_sampled, P=cl.P, state_names=names, discrete=cl.dt is not None, n_samples=len(unit_pts),
        n_evaluations=evals, worst_rate=best["h_max"] if best else math.nan,
        worst_dVdt=best["dVdt_max"] if best else math.nan, decay_rate=lam,
        remainder_max=best["r_max"] if best else math.nan, lipschitz=best["L"] if best else math.nan, gap=g_unit * lo, safety=float(safety),
        axis_offsets={s: math.sqrt(c / cl.P[i, i]) for i, s in enumerate(names)},
        extents={s: math.sqrt(c * Pinv[i, i]) for i, s in enumerate(names)},
    )
