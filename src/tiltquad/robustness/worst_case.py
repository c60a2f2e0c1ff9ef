"""The worst case inside a Monte Carlo uncertainty box (:func:`worst_case`).

The box
    Each sampled variable of the :class:`~tiltquad.montecarlo.Uncertainty` spans the support of
    its (truncated) distribution: a uniform its range, a normal ``mean ± tail_sigma · std`` and a
    log-normal ``median · exp(± tail_sigma · sigma)``, each cut to its ``bounds``. A horizontal
    wind disc of radius ``R`` spans ``[-R, R]²`` and a point outside the disc is pulled radially
    onto it. Vehicles the parameters cannot build (or that cannot hover) are rejected.

The metrics (the controller is fixed: its gains do not change with the vehicle)
    ``"disk_margin"``: the simultaneous input disk margin ``α`` of the loop rebuilt at the
    perturbed vehicle's level hover (its Jacobians, its actuators' lags, the controller's gain
    matrix) on a fixed ``n_omega``-point grid; minimised. Only the ``params`` entries matter.
    ``"final_error"``: the final position error (m) of ``scenario`` flown on the nonlinear model
    in :func:`tiltquad.simulate_batch` with the sampled vehicle, initial offset and wind;
    maximised. A flight that ends early (divergence, limits) counts as the worst (``inf``).

The search
    ``n_samples`` Monte Carlo draws (:func:`tiltquad.montecarlo.sampling.draw_samples`, seeded)
    are evaluated; the ``n_seeds`` worst form the initial population of
    ``scipy.optimize.differential_evolution`` (``best1bin``, deferred updating, one batch of
    flights per generation, no polishing); then the coordinates within 10 % of the box's width from
    a bound are moved onto it and that point is kept if it is worse. Each step keeps the best point
    so far, so the result is never better than the worst sample it started from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._check import integer, positive
from .._choice import Choice
from ..errors import InputError, TiltquadError
from ..params import VehicleParams
from ..actuators import Actuators
from .loop import as_lqr_controller
from .margins import Margins, margins

__all__ = ["WorstMetric", "WorstCase", "worst_case"]

_BAD = 1e6  # objective of a vehicle that cannot be built or hover


class WorstMetric(Choice):
    """What :func:`worst_case` makes worst."""

    __label__ = "worst-case metric"

    DISK_MARGIN = "disk_margin"  #: smallest simultaneous input disk margin
    FINAL_ERROR = "final_error"  #: largest final position error of a scenario (nonlinear flights)


@dataclass(frozen=True, kw_only=True, eq=False)
class WorstCase:
    """The worst point found in the uncertainty box.

    Attributes
    ----------
    metric : WorstMetric
    names : tuple of str
        The searched columns (``param_<name>``, ``dx0_<state>``, ``wind_x/y/z``; SI).
    lower, upper : (d,) arrays
        The box.
    vertex : dict of str to float
        The worst point found.
    value : float
        Its metric: ``α`` (disk margin) or the final position error, m (``inf``: flight failed).
    start, start_value
        The worst Monte Carlo sample and its metric.
    sample_values : (n_samples,) array
        The metric of every Monte Carlo sample.
    at_bounds : tuple of str
        Columns of ``vertex`` on a face of the box (within 0.1 % of its width).
    n_evaluations : int
        Metric evaluations in all (samples included).
    method : str
        How it was found (one line).
    margins : Margins or None
        Disk margins at the vertex on the default (refined) grid, for ``"disk_margin"``.
    """

    metric: WorstMetric
    names: tuple[str, ...]
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)
    vertex: dict
    value: float
    start: dict = field(repr=False)
    start_value: float
    sample_values: np.ndarray = field(repr=False)
    at_bounds: tuple[str, ...]
    n_evaluations: int
    method: str = field(repr=False)
    margins: Margins | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """JSON-ready (``inf`` as the string ``"inf"``)."""
        num = lambda v: float(v) if math.isfinite(v) else "inf"  # noqa: E731
        return {"metric": self.metric.value, "value": num(self.value), "vertex": self.vertex,
                "start_value": num(self.start_value), "start": self.start, "at_bounds": list(self.at_bounds),
                "box": {n: [float(a), float(b)] for n, a, b in zip(self.names, self.lower, self.upper)},
                "n_samples": int(self.sample_values.size), "n_evaluations": self.n_evaluations, "method": self.method,
                "margins": None if self.margins is None else self.margins.to_dict()}


def _box(uncertainty, nominal: VehicleParams, tail_sigma: float, params_only: bool):
    """Searched column names and their bounds."""
    from ..montecarlo.sampling import DistKind

    dists = uncertainty.resolve(nominal)
    keys = [f"param_{k}" for k, _ in uncertainty.params] + [f"dx0_{k}" for k, _ in uncertainty.initial] \
        + [f"wind_{a}" for a, _ in uncertainty.wind]
    names, lo, hi = [], [], []
    for key, r in zip(keys, dists):
        if r.kind is DistKind.UNIFORM:
            a, b = r.a, r.b
        elif r.kind is DistKind.NORMAL:
            a, b = r.a - tail_sigma * r.b, r.a + tail_sigma * r.b
        else:
            a, b = r.a * math.exp(-tail_sigma * r.b), r.a * math.exp(tail_sigma * r.b)
        names.append(key)
        lo.append(max(a, r.lo))
        hi.append(min(b, r.hi))
    if uncertainty.wind_disc is not None:
        for a in ("wind_x", "wind_y"):
            if a in names:
                del lo[names.index(a)], hi[names.index(a)], names[names.index(a)]
            names.append(a)
            lo.append(-uncertainty.wind_disc)
            hi.append(uncertainty.wind_disc)
    keep = [i for i, n in enumerate(names) if not params_only or n.startswith("param_")]
    return tuple(names[i] for i in keep), np.array([lo[i] for i in keep]), np.array([hi[i] for i in keep])


class _Evaluator:
    """The metric on points ``v`` (m, d) of the box."""

    def __init__(self, ctrl, nominal, names, metric, uncertainty, spec, omega, dt, n_threads):
        self.ctrl, self.nominal, self.names, self.metric = ctrl, nominal, names, metric
        self.disc = uncertainty.wind_disc
        self.spec, self.omega, self.dt, self.n_threads = spec, omega, dt, n_threads
        self.count = 0

    def vehicle(self, v: np.ndarray) -> VehicleParams | None:
        ch = {n[6:]: float(x) for n, x in zip(self.names, v) if n.startswith("param_")}
        try:
            return self.nominal.replace(**ch) if ch else self.nominal
        except TiltquadError:
            return None

    def alpha(self, v: np.ndarray, omega=None) -> tuple[float, Margins | None]:
        from ..trim import hover

        P = self.vehicle(v)
        if P is None:
            return math.nan, None
        try:
            op = hover(P)
        except TiltquadError:
            return math.nan, None
        m = margins(self.ctrl, P, omega=omega, actuators=Actuators.realistic(P), operating_point=op)
        return float(m.alpha), m

    def __call__(self, V: np.ndarray) -> np.ndarray:
        V = np.atleast_2d(V)
        self.count += len(V)
        if self.metric is WorstMetric.DISK_MARGIN:
            return np.array([self.alpha(v, self.omega)[0] for v in V])
        return self._errors(V)

    def _errors(self, V: np.ndarray) -> np.ndarray:
        from ..sim.batch import simulate_batch

        out = np.full(len(V), math.nan)
        plist = [self.vehicle(v) for v in V]
        ok = [i for i, P in enumerate(plist) if P is not None]
        dx0, wind = np.zeros((len(ok), 12)), np.zeros((len(ok), 3))
        from ..state import STATE_NAMES

        for j, n in enumerate(self.names):
            if n.startswith("dx0_"):
                dx0[:, STATE_NAMES.index(n[4:])] = V[ok, j]
            elif n.startswith("wind_"):
                wind[:, "xyz".index(n[5:])] = V[ok, j]
        if self.disc is not None:  # pull points outside the disc onto it
            r = np.hypot(wind[:, 0], wind[:, 1])
            s = np.where(r > self.disc, self.disc / np.maximum(r, 1e-300), 1.0)
            wind[:, :2] *= s[:, None]
        if not ok:
            return out
        spec, cdt = self.spec, self.ctrl.design.dt
        w = wind if spec.wind is None else (wind, spec.wind)
        kw = {} if self.n_threads is None else {"n_threads": self.n_threads}
        res = simulate_batch([plist[i] for i in ok], self.ctrl, x0=spec.x0[None, :] + dx0, t_final=spec.t_final,
                             dt=self.dt, controller_dt=cdt if cdt is not None else self.dt,
                             reference=spec.reference, wind=w, **kw)
        err = np.where(res.completed, res.final_position_error, math.inf)
        out[ok] = err
        return out


def _objective(values: np.ndarray, sign: float) -> np.ndarray:
    """``sign * value``; an invalid vehicle (nan) is avoided, a failed flight (inf) is the worst."""
    return np.where(np.isnan(values), _BAD, np.where(np.isinf(values), -_BAD, sign * values))


def worst_case(controller, params: VehicleParams, uncertainty=None, *, metric: WorstMetric | str = "disk_margin",
               scenario: str = "hover-recovery", n_samples: int = 256, n_seeds: int = 16, maxiter: int = 20,
               seed: int = 0, tail_sigma: float = 3.0, n_omega: int = 300, dt: float = 1e-3,
               n_threads: int | None = None) -> WorstCase:
    """The vehicle (and, for ``"final_error"``, initial offset and wind) in the box that is worst.

    Parameters
    ----------
    controller : LQRController or LQRDesign
        Fixed gains (a design is wrapped with the nominal ``params``).
    params : VehicleParams
        The nominal vehicle, around which relative entries of the uncertainty are taken.
    uncertainty : Uncertainty, optional
        Default: the ``uncertainty-default`` preset.
    metric : {"disk_margin", "final_error"}
    scenario : str
        Scenario flown for ``"final_error"`` (:func:`tiltquad.sim.scenarios.scenario`).
    n_samples : int
        Monte Carlo draws evaluated first (seed ``seed``).
    n_seeds : int
        The worst draws that seed the differential evolution (≥ 5).
    maxiter : int
        Generations of differential evolution (0: the Monte Carlo only).
    seed : int
    tail_sigma : float
        Half-width of an unbounded normal / log-normal dimension, standard deviations.
    n_omega : int
        Log-spaced frequencies of the disk-margin search grid (1e-3 rad/s to 1e4 rad/s or π/dt).
    dt : float
        RK4 step of the flights, s (the controller runs at its design's ``dt``, else at ``dt``).
    n_threads : int, optional
        OpenMP threads of the batch.

    Returns
    -------
    WorstCase
    """
    import scipy.optimize as so

    from ..montecarlo.sampling import draw_samples
    from ..montecarlo.uncertainty import Uncertainty
    from ..sim.scenarios import scenario as make_scenario

    ctrl = as_lqr_controller(controller, params)
    if uncertainty is None:
        uncertainty = Uncertainty.preset("default")
    if not isinstance(uncertainty, Uncertainty):
        raise InputError(f"uncertainty must be an Uncertainty, got {type(uncertainty).__name__}")
    metric = WorstMetric(metric)
    n_samples = integer(n_samples, "n_samples", minimum=5, maximum=10**6)
    n_seeds = integer(n_seeds, "n_seeds", minimum=5, maximum=n_samples)
    maxiter = integer(maxiter, "maxiter", minimum=0, maximum=10**4)
    seed = integer(seed, "seed", minimum=0)
    tail_sigma, dt = positive(tail_sigma, "tail_sigma"), positive(dt, "dt")
    n_omega = integer(n_omega, "n_omega", minimum=10, maximum=100_000)
    disk = metric is WorstMetric.DISK_MARGIN
    names, lo, hi = _box(uncertainty, params, tail_sigma, params_only=disk)
    if not names:
        raise InputError(f"uncertainty {uncertainty.source!r} samples nothing that {metric.value} depends on")
    spec = make_scenario(scenario, params)
    top = 1e4 if ctrl.design.dt is None else math.pi / ctrl.design.dt
    omega = np.logspace(-3, math.log10(top), n_omega)
    ev = _Evaluator(ctrl, params, names, metric, uncertainty, spec, omega, dt, n_threads)
    s = draw_samples(uncertainty, params, spec.x0, seed=seed, start=0, stop=n_samples)
    V0 = np.clip(np.column_stack([s.inputs[n] for n in names]), lo, hi)
    vals = ev(V0)
    sign = 1.0 if disk else -1.0                     # minimise sign * value
    obj = _objective(vals, sign)
    order = np.argsort(obj, kind="stable")
    k0 = int(order[0])
    best_v, best_obj = V0[k0].copy(), float(obj[k0])
    how = f"{n_samples} Monte Carlo samples (seed {seed})"
    free = hi > lo
    if maxiter > 0 and free.any():
        init = V0[order[:n_seeds]][:, free]

        def f(X):                                    # X: (d_free, S) (scipy's vectorized layout)
            full = np.repeat(V0[k0][None, :], X.shape[1], axis=0)
            full[:, free] = X.T
            return _objective(ev(full), sign)

        r = so.differential_evolution(f, list(zip(lo[free], hi[free])), init=init, maxiter=maxiter, tol=0.0,
                                      seed=seed, polish=False, vectorized=True, updating="deferred")
        if float(r.fun) < best_obj:
            best_v[free], best_obj = r.x, float(r.fun)
        how += (f", then differential evolution (best1bin, {n_seeds} worst samples as the initial population, "
                f"{r.nit} generations, {ev.count - n_samples} evaluations)")
    # The worst points found sit near corners: try the point with every coordinate within 10 % of
    # the box's width from a bound moved onto it.
    frac = (best_v - lo) / np.maximum(hi - lo, 1e-300)
    snap = np.where(frac < 0.1, lo, np.where(frac > 0.9, hi, best_v))
    if np.any(snap != best_v):
        o = float(_objective(ev(snap[None, :]), sign)[0])
        if o < best_obj:
            best_v, best_obj = snap, o
            how += "; then the nearest corner of the near-bound coordinates (better)"
        else:
            how += "; the nearest corner of the near-bound coordinates was milder (kept the search's point)"
    value = sign * best_obj if abs(best_obj) < _BAD else math.inf
    m = ev.alpha(best_v)[1] if disk else None
    width = np.maximum(hi - lo, 1e-300)
    at_b = tuple(n for n, v, a, b, w in zip(names, best_v, lo, hi, width) if min(v - a, b - v) <= 1e-3 * w)
    start_value = float(vals[k0])
    return WorstCase(metric=metric, names=names, lower=lo, upper=hi, vertex=dict(zip(names, best_v.tolist())),
                     value=float(value), start=dict(zip(names, V0[k0].tolist())), start_value=start_value,
                     sample_values=vals, at_bounds=at_b, n_evaluations=ev.count, method=how, margins=m)
