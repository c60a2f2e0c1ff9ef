"""Flights with a gain on every actuator command: the certified gain interval against the nonlinear loop.

A gain ``k`` on every actuator's command deviation from trim, ``u = u0 + k (u_cmd - u0)``, is
flown in :func:`tiltquad.simulate_batch` without changing the compiled loop: at the hover
reference ``u_cmd - u0 = -K_full [e; z]`` (:meth:`tiltquad.LQRController.gain_matrix`), so the gain
is exactly the controller with ``k K_full`` (the integrators' law ``ż = e_I`` is unchanged; the
actuator limits clip the scaled command, as they would clip a scaled actuator). Valid for a
constant reference equal to the design's trim, which is what :func:`gain_flights` flies.

The linear check (:func:`linear_gain_interval`): the real gains ``k`` for which the linear loop
closed with ``k`` on every channel, ``A - k B C``, is stable, found by a scan and bisection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._check import integer, positive
from ..control.lqr import LQRController
from ..params import VehicleParams
from ..state import STATE_NAMES
from .loop import LoopModel, as_lqr_controller, loop_model
from .margins import margins

__all__ = ["GainFlights", "gain_flights", "linear_gain_interval"]


class _ScaledGain(LQRController):
    """An LQRController whose batch law is ``k K_full`` (for :func:`tiltquad.simulate_batch` only)."""

    def __init__(self, base: LQRController, k: float) -> None:  # noqa: D107 - copies the base's state
        self.__dict__.update(base.__dict__)
        self._k = float(k)

    def gain_matrix(self):
        K, idx = super().gain_matrix()
        return self._k * K, idx


def _stable(lm: LoopModel, k: float) -> bool:
    e = np.linalg.eigvals(lm.A - k * lm.B @ lm.C)
    return bool(np.all(e.real < 0.0)) if lm.dt is None else bool(np.all(np.abs(e) < 1.0))


def linear_gain_interval(lm: LoopModel, *, k_max: float = 100.0, tol: float = 1e-9) -> tuple[float, float]:
    """The real simultaneous gain interval ``(k_lo, k_hi)`` around 1 of the linear loop ``lm``.

    ``A - k B C`` is stable for ``k`` in ``(k_lo, k_hi)`` (connected component containing 1;
    ``k_hi = inf`` if still stable at ``k_max``). Bisection to ``tol`` (relative).
    """
    if not _stable(lm, 1.0):
        return (1.0, 1.0)

    def edge(a: float, b: float) -> float:     # a stable, b unstable
        while abs(b - a) > tol * max(abs(a), 1e-12):
            mid = 0.5 * (a + b)
            a, b = (mid, b) if _stable(lm, mid) else (a, mid)
        return 0.5 * (a + b)

    ks = np.geomspace(1.0, k_max, 400)
    hi = next((k for k in ks if not _stable(lm, k)), None)
    k_hi = math.inf if hi is None else edge(float(ks[np.searchsorted(ks, hi) - 1]), float(hi))
    ks = np.geomspace(1.0, 1e-6, 400)
    lo = next((k for k in ks if not _stable(lm, k)), None)
    k_lo = 0.0 if lo is None else edge(float(ks[np.searchsorted(-ks, -lo) - 1]), float(lo))
    return k_lo, k_hi


@dataclass(frozen=True, kw_only=True, eq=False)
class GainFlights:
    """Flights over actuator gains ``k`` (read-only arrays, SI).

    Attributes
    ----------
    certified : (float, float)
        The simultaneous input disk gain interval flown.
    linear : (float, float)
        The linear loop's real simultaneous gain interval (:func:`linear_gain_interval`).
    k : (N,) array
    offsets : (N, 12) array
        Initial offsets from hover.
    converged : (N,) bool array
        Completed and, at ``t_final``, within the tolerances of hover.
    final_error : (N,) array
        Final position error, m.
    linear_outside : dict
        ``{"k_below": k, "stable_below": bool, "k_above": k, "stable_above": bool}``: the linear loop
        at gains 1 % outside the linear interval (both must be unstable).
    """

    certified: tuple[float, float]
    linear: tuple[float, float]
    k: np.ndarray = field(repr=False)
    offsets: np.ndarray = field(repr=False)
    converged: np.ndarray = field(repr=False)
    final_error: np.ndarray = field(repr=False)
    linear_outside: dict
    n_converged: int
    n_flights: int


def gain_flights(controller, params: VehicleParams, *, n: int = 1000, t_final: float = 8.0, dt: float = 2e-3,
                 offset_scale: float = 1.0, seed: int = 0, actuators="realistic", pos_tol: float = 0.05,
                 att_tol_deg: float = 1.0, rate_tol: float = 0.1, speed_tol: float = 0.1,
                 n_threads: int | None = None) -> GainFlights:
    """Fly ``n`` hovers with gains ``k`` spread over the certified interval and small initial offsets.

    Parameters
    ----------
    controller : LQRController or LQRDesign
    params : VehicleParams
    n : int
        Flights; ``k`` evenly spaced over ``[g_min, g_max]`` of :func:`margins` (ends included;
        a ``g_max = inf`` is flown up to 10).
    t_final, dt : float, s
    offset_scale : float
        Initial offsets uniform (seeded) in ``offset_scale ×`` (φ, θ, ψ ±5°; p, q, r ±0.2 rad/s;
        u, v, w ±0.2 m/s; xE, yE, zE ±0.2 m).
    actuators : "realistic" (default, as the margins' loop) or "ideal"
    pos_tol, att_tol_deg, rate_tol, speed_tol : float
        Convergence at ``t_final``: m, degrees, rad/s, m/s.

    Returns
    -------
    GainFlights
    """
    from ..sim.batch import simulate_batch
    from ..trim import hover

    ctrl = as_lqr_controller(controller, params)
    n = integer(n, "n", minimum=2, maximum=10**7)
    t_final, dt, offset_scale = positive(t_final, "t_final"), positive(dt, "dt"), positive(offset_scale, "offset_scale")
    m = margins(ctrl, params, actuators=actuators)
    g0, g1 = m.gain
    ks = np.linspace(g0, min(g1, 10.0), n)
    d = math.pi / 180.0
    half = offset_scale * np.array([0.2] * 3 + [5 * d] * 3 + [0.2] * 3 + [0.2] * 3)
    X = (2.0 * np.random.default_rng(seed).random((n, 12)) - 1.0) * half
    op = hover(params)
    cdt = ctrl.design.dt
    kw = {} if n_threads is None else {"n_threads": n_threads}
    res = simulate_batch(params, [_ScaledGain(ctrl, k) for k in ks], x0=op.x[None, :] + X, t_final=t_final, dt=dt,
                         controller_dt=cdt if cdt else dt, actuators=actuators, **kw)
    xf = res.final_state
    ia = [STATE_NAMES.index(s) for s in ("phi", "theta", "psi")]
    iw = [STATE_NAMES.index(s) for s in ("p", "q", "r")]
    iv = [STATE_NAMES.index(s) for s in ("u", "v", "w")]
    att = np.abs((xf[:, ia] - op.x[ia] + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
    conv = (res.completed & (res.final_position_error <= pos_tol) & (att <= att_tol_deg * d)
            & (np.abs(xf[:, iw]).max(axis=1) <= rate_tol) & (np.linalg.norm(xf[:, iv], axis=1) <= speed_tol))
    lm = loop_model(ctrl, params, actuators=actuators)
    lo, hi = linear_gain_interval(lm)
    outside = {"k_below": 0.99 * lo, "stable_below": _stable(lm, 0.99 * lo) if lo > 0 else None,
               "k_above": 1.01 * hi, "stable_above": _stable(lm, 1.01 * hi) if math.isfinite(hi) else None}
    for a in (ks, X, conv):
        a.setflags(write=False)
    return GainFlights(certified=(float(g0), float(g1)), linear=(lo, hi), k=ks, offsets=X, converged=conv,
                       final_error=np.asarray(res.final_position_error), linear_outside=outside,
                       n_converged=int(conv.sum()), n_flights=n)
