"""The sampled region of attraction of hover (:func:`sampled_region`).

Initial states ``x0 = hover + δ`` are flown for ``t_final`` on the nonlinear model in
:func:`tiltquad.simulate_batch` (reference: the hover, integrators start at 0). A flight
**recovers** when it completes (no divergence, Euler singularity or limit event) and at
``t_final`` its attitude is within ``att_tol_deg`` of level, its body rates below ``rate_tol``
and its speed below ``speed_tol`` (the position then returns on the linear loop's time scale).

The samples, in this order:

* axis sweeps: each of the 12 states alone, ``n_axis`` offsets evenly spaced on ``(0, axis span]``
  each side (:data:`DEFAULT_AXIS_SPANS`: φ, ψ ±180°, θ ±85°, rates ±40 rad/s, velocities ±20 m/s,
  positions ±20 m);
* pair maps: ``map_size × map_size`` grids on the planes of :data:`MAPS` (``(φ, θ)``,
  ``(θ, u)``, ``(φ, p)``, ``(xE, u)``), the other offsets 0;
* the rest: the first points of a scrambled Sobol sequence (seeded, ``2^k ≥`` their number) filling
  the box of ``spans``.

Default spans: ``φ`` ±90°, ``θ`` ±85° (``|cos θ| ≥ 0.05``, the simulator's Euler guard), ``ψ``
±90°, rates ±8 rad/s, velocities ±5 m/s, positions ±3 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._check import integer, positive
from ..errors import InputError
from ..params import VehicleParams
from ..state import STATE_NAMES
from .loop import as_lqr_controller

__all__ = ["MAPS", "DEFAULT_SPANS", "DEFAULT_AXIS_SPANS", "SampledRegion", "sampled_region"]

_D = math.pi / 180.0
#: Half-widths of the sampled box, SI (rad, rad/s, m/s, m).
DEFAULT_SPANS = {"p": 8.0, "q": 8.0, "r": 8.0, "phi": 90 * _D, "theta": 85 * _D, "psi": 90 * _D,
                 "u": 5.0, "v": 5.0, "w": 5.0, "xE": 3.0, "yE": 3.0, "zE": 3.0}
#: Half-widths of the axis sweeps, SI (wider than the box, to find each axis's edge).
DEFAULT_AXIS_SPANS = {"p": 40.0, "q": 40.0, "r": 40.0, "phi": 180 * _D, "theta": 85 * _D, "psi": 180 * _D,
                      "u": 20.0, "v": 20.0, "w": 20.0, "xE": 20.0, "yE": 20.0, "zE": 20.0}
#: The planes of the pair maps.
MAPS = (("phi", "theta"), ("theta", "u"), ("phi", "p"), ("xE", "u"))


@dataclass(frozen=True, kw_only=True, eq=False)
class SampledRegion:
    """Recovered initial offsets (read-only arrays; SI units).

    Attributes
    ----------
    offsets : (N, 12) array
        Every sampled initial offset from hover.
    recovered : (N,) bool array
    status : (N,) str array
        The simulator's status of each flight.
    axis_reach : dict of str to (float, float)
        Per state: the largest offsets ``(below, above)`` such that every swept offset of that
        state alone between 0 and it recovered (negative, positive).
    maps : dict of str to dict
        Per plane ``"a-b"``: ``{"a": (m,) values, "b": (m,) values, "recovered": (m, m) bool}``
        (rows: ``a``, columns: ``b``).
    spans, axis_spans : dict of str to float
    fraction : float
        Recovered fraction of the quasi-random part of the box.
    n_flights : int
    seconds : float
        Wall time of the flights, s.
    """

    offsets: np.ndarray = field(repr=False)
    recovered: np.ndarray = field(repr=False)
    status: np.ndarray = field(repr=False)
    axis_reach: dict = field(repr=False)
    maps: dict = field(repr=False)
    spans: dict = field(repr=False)
    axis_spans: dict = field(repr=False)
    fraction: float
    n_flights: int
    seconds: float

    def to_dict(self) -> dict:
        """JSON-ready summary (no per-flight arrays, maps as lists)."""
        return {"n_flights": self.n_flights, "fraction": self.fraction, "seconds": self.seconds, "spans": self.spans, "axis_spans": self.axis_spans,
                "axis_reach": {k: list(v) for k, v in self.axis_reach.items()},
                "maps": {k: {kk: np.asarray(vv).tolist() for kk, vv in v.items()} for k, v in self.maps.items()}}


def _reach(values: np.ndarray, ok: np.ndarray) -> float:
    """Largest |value| such that every swept value of that sign up to it recovered (values sorted by |.|)."""
    order = np.argsort(np.abs(values))
    v, good = values[order], ok[order]
    bad = np.nonzero(~good)[0]
    if bad.size == 0:
        return float(v[-1])
    return float(v[bad[0] - 1]) if bad[0] > 0 else 0.0


def sampled_region(controller, params: VehicleParams, *, n: int = 10**6, t_final: float = 3.0, dt: float = 2e-3,
                   spans=None, axis_spans=None, n_axis: int = 200, map_size: int = 101, seed: int = 0, actuators="ideal",
                   att_tol_deg: float = 5.0, rate_tol: float = 1.0, speed_tol: float = 1.0, chunk: int = 100_000,
                   n_threads: int | None = None) -> SampledRegion:
    """Fly ``n`` initial offsets from hover and summarise the recovered set (see the module docstring).

    Parameters
    ----------
    controller : LQRController or LQRDesign
        A discrete design runs at its own ``dt`` (then ``dt`` must divide it).
    params : VehicleParams
    n : int
        Flights in all (≥ the axis sweeps and maps: ``24 n_axis + 4 map_size²``).
    t_final, dt : float, s
        Flight time and RK4 step.
    spans : dict of str to float, optional
        Half-widths of the box and the maps (SI), overriding :data:`DEFAULT_SPANS` per state.
    axis_spans : dict of str to float, optional
        Half-widths of the axis sweeps, overriding :data:`DEFAULT_AXIS_SPANS` per state.
    n_axis, map_size : int
    seed : int
        Scrambled Sobol seed.
    actuators : "ideal" (default: the certified region's model), "realistic" or Actuators
    att_tol_deg, rate_tol, speed_tol : float
        Recovery tolerances at ``t_final``: degrees, rad/s, m/s.
    chunk : int
        Flights per batch call (bounds the memory).
    n_threads : int, optional

    Returns
    -------
    SampledRegion
    """
    import time

    from scipy.stats import qmc

    from ..sim.batch import simulate_batch
    from ..trim import hover

    ctrl = as_lqr_controller(controller, params)
    sp, ax = dict(DEFAULT_SPANS), dict(DEFAULT_AXIS_SPANS)
    for label, table, given in (("spans", sp, spans), ("axis_spans", ax, axis_spans)):
        for k, v in (given or {}).items():
            if k not in table:
                raise InputError(f"{label}: unknown state {k!r}; known: {', '.join(STATE_NAMES)}")
            table[k] = positive(v, f"{label}[{k!r}]")
    n_axis, map_size = integer(n_axis, "n_axis", minimum=1), integer(map_size, "map_size", minimum=2)
    fixed = 24 * n_axis + len(MAPS) * map_size**2
    n = integer(n, "n", minimum=fixed + 1, maximum=10**8)
    chunk = integer(chunk, "chunk", minimum=1)
    t_final, dt = positive(t_final, "t_final"), positive(dt, "dt")
    half = np.array([sp[s] for s in STATE_NAMES])
    half_axis = np.array([ax[s] for s in STATE_NAMES])
    blocks = []
    steps = np.arange(1, n_axis + 1) / n_axis
    for i in range(12):                               # axis sweeps: -, +
        for sign in (-1.0, 1.0):
            b = np.zeros((n_axis, 12))
            b[:, i] = sign * half_axis[i] * steps
            blocks.append(b)
    grids = {}
    for a, b_ in MAPS:
        ia, ib = STATE_NAMES.index(a), STATE_NAMES.index(b_)
        va, vb = np.linspace(-half[ia], half[ia], map_size), np.linspace(-half[ib], half[ib], map_size)
        A, B = np.meshgrid(va, vb, indexing="ij")
        g = np.zeros((map_size**2, 12))
        g[:, ia], g[:, ib] = A.ravel(), B.ravel()
        grids[f"{a}-{b_}"] = (a, b_, va, vb)
        blocks.append(g)
    m_bulk = n - fixed
    sob = qmc.Sobol(12, scramble=True, seed=seed).random_base2(max(0, math.ceil(math.log2(m_bulk))))[:m_bulk]
    blocks.append((2.0 * sob - 1.0) * half)
    X = np.concatenate(blocks)
    op = hover(params)
    cdt = ctrl.design.dt
    ok = np.zeros(n, dtype=bool)
    status = np.empty(n, dtype=object)
    kw = {} if n_threads is None else {"n_threads": n_threads}
    ia = [STATE_NAMES.index(s) for s in ("phi", "theta", "psi")]
    iw = [STATE_NAMES.index(s) for s in ("p", "q", "r")]
    iv = [STATE_NAMES.index(s) for s in ("u", "v", "w")]
    t0 = time.perf_counter()
    for s in range(0, n, chunk):
        x0 = op.x[None, :] + X[s:s + chunk]
        res = simulate_batch(params, ctrl, x0=x0, t_final=t_final, dt=dt, controller_dt=cdt if cdt else dt,
                             actuators=actuators, **kw)
        xf = res.final_state
        att = np.abs((xf[:, ia] - op.x[ia] + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
        good = (res.completed & (att <= att_tol_deg * _D) & (np.abs(xf[:, iw]).max(axis=1) <= rate_tol)
                & (np.linalg.norm(xf[:, iv], axis=1) <= speed_tol))
        ok[s:s + chunk] = good
        status[s:s + chunk] = np.asarray(res.status, dtype=str)
    seconds = time.perf_counter() - t0
    reach, k = {}, 0
    for i, name in enumerate(STATE_NAMES):
        lo = _reach(X[k:k + n_axis, i], ok[k:k + n_axis])
        hi = _reach(X[k + n_axis:k + 2 * n_axis, i], ok[k + n_axis:k + 2 * n_axis])
        reach[name] = (lo, hi)
        k += 2 * n_axis
    maps = {}
    for key, (a, b_, va, vb) in grids.items():
        maps[key] = {a: va, b_: vb, "recovered": ok[k:k + map_size**2].reshape(map_size, map_size)}
        k += map_size**2
    for arr in (X, ok):
        arr.setflags(write=False)
    return SampledRegion(offsets=X, recovered=ok, status=status.astype(str), axis_reach=reach, maps=maps, spans=sp, axis_spans=ax,
                         fraction=float(ok[fixed:].mean()), n_flights=n, seconds=seconds)
