"""Certified robustness of the LQR/LQI loops: disk margins and a certified region of attraction.

Disk margins (:func:`margins`)
------------------------------
The loop is broken at the 8 actuator commands (``at="input"``) or at the 12 measured states
(``at="output"``) of the linear closed loop at the design's operating point:

* plant: the exact full 12-state Jacobians ``A, B`` of :func:`tiltquad.model.dynamics` at the
  design's ``(x0, u0)`` (a reduced-layout design's ``r = ψ = 0``), for the vehicle ``params`` given;
* actuators (``actuators="realistic"``, the default): each rotor speed a first-order lag with
  the **mean** time constant ``τ_m = (tau_up + tau_down) / 2`` (the motor switches between
  the two with the sign of the change, so a small sinusoid sees each half of the time), each
  tilt servo a first-order lag ``tau_servo``. The servo's rate limit ``tilt_rate_max`` is a
  large-signal effect: about rest its linearization is the identity (the clip has slope 1
  inside the limit), so it does not enter the margins; it stays linear for tilt-command
  oscillations of amplitude ``a`` at ``ω`` while ``a ω / |1 + jωτ_s| < tilt_rate_max``. To use
  another motor lag (e.g. the slower ``tau_down``) pass an :class:`~tiltquad.sim.Actuators`
  with ``tau_up = tau_down`` set to it. ``actuators="ideal"``: no lag;
* controller: the whole law of :class:`~tiltquad.control.lqr.LQRController` as one gain on the
  full state and the integrators (:meth:`tiltquad.LQRController.gain_matrix`: the design's
  ``K`` and, for reduced-layout designs, the yaw loop along the yaw direction), with LQI integrators
  ``ż = x_I - x_ref,I``;
* discrete designs (``design.dt``): sample-and-hold. Plant and actuator states are discretised
  exactly by zero-order hold over ``dt``; the controller samples the state, holds its command
  for one period and updates its integrators by ``z_{k+1} = z_k + dt e_I`` (the simulator's
  law, no computational delay); the loop is evaluated at ``z = e^{jω dt}``, ``0 < ω ≤ π/dt``.

With ``L`` the loop (negative feedback), ``S = (I + L)^{-1}`` and skew ``σ``, the disk margin
is ``α = 1 / max_ω μ(S + (σ - 1)/2 I)`` for diagonal complex perturbations (python-control's
``disk_margins`` and MATLAB's ``diskmargin`` conventions): every channel may change, at the
same time and independently, by a gain ``f = (1 + δ(1 - σ)/2) / (1 - δ(1 + σ)/2)`` with
``|δ| < α`` (``σ = 0``: ``f`` and ``1/f`` alike) without destabilising the loop, provided the
nominal loop is stable. Real ``f`` span the gain interval ``[(1 - α(1-σ)/2)/(1 + α(1+σ)/2),
(1 + α(1-σ)/2)/(1 - α(1+σ)/2)]`` and unit-modulus ``f`` the phase margin
``arccos((1 + g_min g_max)/(g_min + g_max))``.

* loop-at-a-time (one channel perturbed, the others nominal): exactly
  ``α_i = 1 / max_ω |S_ii + (σ - 1)/2|``;
* simultaneous (all channels): ``μ`` is bounded above by ``min_D σ_max(D M D⁻¹)`` over positive
  diagonal ``D`` (exact for ≤ 3 channels, an upper bound beyond, so ``α`` is a certified lower
  bound of the true margin). The minimisation is convex in ``log D`` (Sezginer & Overton 1990);
  every frequency gets Osborne's balancing (a valid bound within ~0.3 % here), and wherever that
  bound could reach the worst case, BFGS on ``log D`` with the exact gradient
  ``σ (|u|² - |v|²)`` (``u, v`` the top singular vectors) minimises it, warm-started along the
  frequency grid. A lower bound of ``μ`` at the worst frequency (largest spectral radius of
  ``Q M`` over diagonal unitary ``Q``, from the singular vectors) gives ``alpha_upper``: a
  diagonal complex perturbation of that size destabilises the loop, so the true simultaneous
  disk margin lies in ``[alpha, alpha_upper]``.

Without ``omega`` the grid is 1,200 log-spaced frequencies from 1e-3 rad/s to 1e4 rad/s
(continuous) or to the Nyquist frequency ``π/dt`` (discrete), and the worst frequency of each
margin is then refined by a bounded scalar search between its grid neighbours; with ``omega``
given, exactly that grid is used (python-control's behaviour).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..params import VehicleParams
from ..actuators import ActuatorModel, Actuators
from .loop import LoopAt, LoopModel, loop_model

__all__ = ["Margins", "loop_margins", "margins", "worst_perturbation", "disk_gain"]

_N_OMEGA = 1200
_OMEGA_MIN, _OMEGA_MAX = 1e-3, 1e4
_MAX_OMEGA_POINTS = 1_000_000
_D_MAX = 25.0  # bound on |log D|: scalings up to e^25 ~ 7e10


# ------------------------------------------------------------------------------ mu bounds
def _scaled(M: np.ndarray, d: np.ndarray) -> np.ndarray:
    e = np.exp(d)
    return e[..., :, None] * M / e[..., None, :]


def _osborne(M: np.ndarray, iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Frobenius-balancing log-scalings of ``|M|`` (batched) and the bound ``σ_max(D M D⁻¹)``."""
    A = np.abs(M)
    d = np.zeros(M.shape[:-1])
    diag2 = np.abs(np.diagonal(M, axis1=-2, axis2=-1)) ** 2
    tiny = 1e-300
    for _ in range(iterations):
        N2 = _scaled(A, d) ** 2
        rows = np.maximum(N2.sum(-1) - diag2, tiny)
        cols = np.maximum(N2.sum(-2) - diag2, tiny)
        d = d + np.clip(0.25 * (np.log(cols) - np.log(rows)), -2.0, 2.0)
        d = np.clip(d - d[..., :1], -_D_MAX, _D_MAX)
    return d, np.linalg.svd(_scaled(M, d), compute_uv=False)[..., 0]


def _mu_upper(M: np.ndarray, d0: np.ndarray) -> tuple[float, np.ndarray]:
    """``min_D σ_max(D M D⁻¹)`` over positive diagonal D (D_0 = 1), BFGS on log D from ``d0``."""
    import scipy.optimize as so

    n = M.shape[0]
    if n == 1:
        return float(abs(M[0, 0])), np.zeros(1)

    # log D = D_MAX tanh(x / D_MAX): bounded, since a reducible M (decoupled channels) drives
    # the optimal D to infinity.
    def f(x):
        t = np.tanh(x / _D_MAX)
        N = _scaled(M, np.concatenate([[0.0], _D_MAX * t]))
        U, s, Vh = np.linalg.svd(N)
        g = s[0] * (np.abs(U[:, 0]) ** 2 - np.abs(Vh[0]) ** 2)
        return s[0], g[1:] * (1.0 - t * t)

    d0 = np.clip(d0[1:] - d0[0], -0.999 * _D_MAX, 0.999 * _D_MAX)
    x0 = _D_MAX * np.arctanh(d0 / _D_MAX)
    f0 = f(x0)[0]
    res = so.minimize(f, x0, jac=True, method="BFGS", options={"gtol": 1e-12 * max(1.0, f0), "maxiter": 2000})
    best = min(f0, float(res.fun))
    x = res.x if res.fun <= f0 else x0
    return best, np.concatenate([[0.0], _D_MAX * np.tanh(x / _D_MAX)])


def _mu_lower(M: np.ndarray, d: np.ndarray) -> tuple[float, np.ndarray]:
    """A lower bound ``ρ(Q M)`` over diagonal unitary Q, and the destabilising ``Δ = Q e^{-jφ} / ρ``.

    Starts from the phases ``arg v - arg u`` of the top singular vectors of the optimally scaled
    ``D M D⁻¹`` (exact when the top singular value is simple there), then refines them locally.
    """
    import scipy.optimize as so

    U, s, Vh = np.linalg.svd(_scaled(M, d))
    theta0 = np.angle(Vh[0].conj()) - np.angle(U[:, 0])

    def rho(theta):
        lam = np.linalg.eigvals(np.exp(1j * theta)[:, None] * M)
        return -float(np.abs(lam).max())

    res = so.minimize(rho, theta0, method="Nelder-Mead" if M.shape[0] <= 2 else "BFGS",
                      options={"maxiter": 400})
    theta = res.x if res.fun < rho(theta0) else theta0
    lam = np.linalg.eigvals(np.exp(1j * theta)[:, None] * M)
    k = int(np.abs(lam).argmax())
    r = float(abs(lam[k]))
    return r, np.exp(1j * (theta - np.angle(lam[k]))) / r


def disk_interval(alpha, skew: float):
    """Gain interval (g_min, g_max) and phase margin (deg) of disk margin(s) ``alpha``."""
    a = np.asarray(alpha, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        den_max = 1.0 - 0.5 * a * (1.0 + skew)
        gmin = (1.0 - 0.5 * a * (1.0 - skew)) / (1.0 + 0.5 * a * (1.0 + skew))
        gmax = np.where(den_max > 0.0, (1.0 + 0.5 * a * (1.0 - skew)) / den_max, np.inf)
        c = np.where(np.isfinite(gmax), (1.0 + gmin * gmax) / (gmin + gmax), gmin)
    phase = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    return np.maximum(gmin, 0.0), gmax, phase


# ------------------------------------------------------------------------------ margins result
@dataclass(frozen=True, kw_only=True, eq=False)
class Margins:
    """Disk margins of a loop, loop-at-a-time per channel and simultaneous (read-only arrays).

    Attributes
    ----------
    at : LoopAt
    skew : float
    channel_names : tuple of str
        ``p`` channels (8 inputs or 12 states).
    stable : bool
        Nominal closed loop stable; if not, every margin is 0 (gain interval ``(1, 1)``).
    alpha : float
        Simultaneous disk margin (certified lower bound: D-scaled upper bound of μ).
    alpha_upper : float
        From the lower bound of μ at the worst frequency: a diagonal perturbation of this size
        destabilises, so the true simultaneous margin is in ``[alpha, alpha_upper]``.
    gain : (float, float)
        Simultaneous gain interval ``(g_min, g_max)`` (``g_max`` may be ``inf``).
    phase_deg : float
        Simultaneous disk phase margin, degrees.
    omega : float
        Frequency of the simultaneous worst case, rad/s.
    loop_alpha, loop_phase_deg, loop_omega : (p,) arrays
        Loop-at-a-time disk margin, phase margin (deg) and worst frequency (rad/s) per channel.
    loop_gain : (p, 2) array
        Loop-at-a-time gain intervals.
    frequencies : (F,) array
        The grid, rad/s (refined worst frequencies are not added to it).
    alpha_curve : (F,) array
        Simultaneous disk margin at each grid frequency (each value a certified lower bound; the
        D-scaling is optimised where the value could be the worst, Osborne-balanced elsewhere).
    loop_alpha_curve : (F, p) array
        Loop-at-a-time disk margin per frequency and channel (exact).
    dt : float or None
        Sample time of a discrete loop, s.
    actuators : str
        How the actuators were modelled.
    closed_loop_pole : complex
        The least stable nominal closed-loop pole (discrete: ``log(z)/dt``), rad/s.
    """

    at: LoopAt
    skew: float
    channel_names: tuple[str, ...]
    stable: bool
    alpha: float
    alpha_upper: float
    gain: tuple[float, float]
    phase_deg: float
    omega: float
    loop_alpha: np.ndarray
    loop_gain: np.ndarray
    loop_phase_deg: np.ndarray
    loop_omega: np.ndarray
    frequencies: np.ndarray = field(repr=False)
    alpha_curve: np.ndarray = field(repr=False)
    loop_alpha_curve: np.ndarray = field(repr=False)
    dt: float | None
    actuators: str = field(repr=False)
    closed_loop_pole: complex = field(repr=False)

    def __post_init__(self) -> None:
        for name in ("loop_alpha", "loop_gain", "loop_phase_deg", "loop_omega", "frequencies", "alpha_curve",
                     "loop_alpha_curve"):
            a = np.array(getattr(self, name), dtype=np.float64)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def __repr__(self) -> str:
        k = int(np.argmin(self.loop_alpha)) if self.loop_alpha.size else 0
        g0, g1 = self.gain
        return (f"Margins({self.at.value}, skew={self.skew:g}, {'stable' if self.stable else 'UNSTABLE'}: "
                f"simultaneous alpha={self.alpha:.4g} gain [{g0:.4g}, {g1:.4g}] phase {self.phase_deg:.3g} deg "
                f"at {self.omega:.4g} rad/s; worst loop {self.channel_names[k]} alpha={self.loop_alpha[k]:.4g} "
                f"at {self.loop_omega[k]:.4g} rad/s)")

    def to_dict(self) -> dict:
        """JSON-ready data (``inf`` as the string ``"inf"``), SI units, degrees for phases."""
        def num(v):
            v = float(v)
            return v if math.isfinite(v) else ("inf" if v > 0 else ("-inf" if v < 0 else "nan"))
        return {
            "at": self.at.value, "skew": self.skew, "dt": self.dt, "actuators": self.actuators,
            "stable": self.stable, "alpha": num(self.alpha), "alpha_upper": num(self.alpha_upper),
            "gain": [num(g) for g in self.gain], "phase_deg": num(self.phase_deg), "omega": num(self.omega),
            "loops": {n: {"alpha": num(a), "gain": [num(g) for g in gi], "phase_deg": num(p), "omega": num(w)}
                      for n, a, gi, p, w in zip(self.channel_names, self.loop_alpha, self.loop_gain,
                                                self.loop_phase_deg, self.loop_omega)},
            "frequencies": self.frequencies.tolist(), "alpha_curve": [num(v) for v in self.alpha_curve],
        }

    def table(self) -> str:
        """A plain-text table: one row per channel, then the simultaneous margin."""
        rows = [f"{'channel':<10} {'alpha':>8} {'gain min':>9} {'gain max':>9} {'phase deg':>9} {'at rad/s':>9}"]
        for n, a, (g0, g1), p, w in zip(self.channel_names, self.loop_alpha, self.loop_gain, self.loop_phase_deg,
                                       self.loop_omega):
            rows.append(f"{n:<10} {a:>8.4f} {g0:>9.4f} {g1:>9.4g} {p:>9.2f} {w:>9.4g}")
        g0, g1 = self.gain
        rows.append(f"{'all':<10} {self.alpha:>8.4f} {g0:>9.4f} {g1:>9.4g} {self.phase_deg:>9.2f} {self.omega:>9.4g}")
        return "\n".join(rows)


def _check_skew(skew) -> float:
    if isinstance(skew, bool) or not isinstance(skew, numbers.Real) or not math.isfinite(skew):
        raise InputError(f"skew={skew!r}: must be a finite real number")
    return float(skew)


def _check_omega(omega, dt: float | None) -> np.ndarray | None:
    if omega is None:
        return None
    try:
        w = np.array(omega, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"omega must be a sequence of frequencies in rad/s, got {str(omega)[:80]!r}") from None
    if w.size == 0 or w.size > _MAX_OMEGA_POINTS:
        raise InputError(f"omega has {w.size} frequencies; expected 1 to {_MAX_OMEGA_POINTS}")
    if not np.all(np.isfinite(w)) or not np.all(w > 0.0):
        raise InputError("omega must hold finite frequencies > 0 rad/s")
    if dt is not None and w.max() > math.pi / dt * (1.0 + 1e-12):
        raise InputError(f"omega up to {w.max():.6g} rad/s exceeds the Nyquist frequency pi/dt = {math.pi / dt:.6g} rad/s")
    return w


def margins(design_or_controller, params: VehicleParams, *, at: LoopAt | str = LoopAt.INPUT, skew: float = 0.0,
            omega=None, actuators: Actuators | ActuatorModel | str = ActuatorModel.REALISTIC,
            operating_point=None) -> Margins:
    """Disk margins, loop-at-a-time and simultaneous, at the actuator inputs or measured states.

    Parameters
    ----------
    design_or_controller : LQRDesign or LQRController
        Continuous or discrete LQR/LQI, reduced (with its yaw loop) or full layout.
    params : VehicleParams
        The vehicle linearised at the design's operating point.
    at : {"input", "output"}
        Break the loop at the 8 actuator commands or at the 12 measured states.
    skew : float
        Disk skew ``σ``: 0 balanced (``S - T``)/2, 1 on ``S``, -1 on ``T``.
    omega : array_like, optional
        Frequency grid, rad/s (> 0; discrete: ≤ π/dt). Default: 1,200 log-spaced points with
        the worst case refined between grid points (see the module docstring).
    actuators : "realistic" (default), "ideal" or Actuators
    operating_point : OperatingPoint, optional
        Linearise the plant there (default: the design's operating point); see :func:`loop_model`.

    Returns
    -------
    Margins

    Raises
    ------
    InputError
        Bad design/controller, params, ``at``, ``skew`` or ``omega`` (one line).
    """
    lm = loop_model(design_or_controller, params, at=at, actuators=actuators, operating_point=operating_point)
    return loop_margins(lm, skew=skew, omega=omega)


def loop_margins(lm: LoopModel, *, skew: float = 0.0, omega=None) -> Margins:
    """Disk margins of any :class:`LoopModel` (e.g. a textbook SISO loop); see :func:`margins`."""
    import scipy.optimize as so

    if not isinstance(lm, LoopModel):
        raise InputError(f"expected a LoopModel, got {type(lm).__name__}")
    skew = _check_skew(skew)
    at = lm.at
    w_user = _check_omega(omega, lm.dt)
    if w_user is None:
        top = _OMEGA_MAX if lm.dt is None else math.pi / lm.dt
        w = np.logspace(math.log10(_OMEGA_MIN), math.log10(top), _N_OMEGA)
    else:
        w = w_user
    p = len(lm.channel_names)
    poles = lm.closed_loop_poles()
    cpoles = poles if lm.dt is None else np.log(poles.astype(np.complex128)) / lm.dt
    worst_pole = complex(cpoles[np.argmax(cpoles.real)])
    eye = np.eye(p)
    shift = 0.5 * (skew - 1.0)

    def Mat(ws):
        return lm.sensitivity(ws) + shift * eye

    common = dict(at=at, skew=skew, channel_names=lm.channel_names, frequencies=w, dt=lm.dt,
                  actuators=lm.actuators, closed_loop_pole=worst_pole)
    if not lm.stable():
        z = np.zeros(p)
        return Margins(stable=False, alpha=0.0, alpha_upper=0.0, gain=(1.0, 1.0), phase_deg=0.0, omega=math.nan,
                       loop_alpha=z, loop_gain=np.ones((p, 2)), loop_phase_deg=z, loop_omega=np.full(p, np.nan),
                       alpha_curve=np.zeros(w.size), loop_alpha_curve=np.zeros((w.size, p)), **common)
    M = Mat(w)
    # Loop at a time: exact, |S_ii + (σ-1)/2|.
    diag = np.abs(np.diagonal(M, axis1=1, axis2=2))
    k_loop = diag.argmax(axis=0)
    loop_mu, loop_w = diag.max(axis=0), w[k_loop].copy()
    # Simultaneous: Osborne bound everywhere, optimal D where it could be the maximum.
    d_all, mu_curve = _osborne(M)
    order = np.argsort(-mu_curve)
    best, k_best, d_best = -1.0, int(order[0]), d_all[order[0]]
    d_prev = d_all[order[0]]
    for k in order:
        if mu_curve[k] <= best:
            break
        mu_k, d_k = _mu_upper(M[k], d_prev if best >= 0 else d_all[k])
        mu_curve[k] = mu_k
        d_prev = d_k
        if mu_k > best:
            best, k_best, d_best = mu_k, int(k), d_k
    mu_sim, w_sim = best, float(w[k_best])
    if w_user is None:  # refine the worst frequencies between grid neighbours
        lo_hi = lambda k: (math.log(w[max(k - 1, 0)]), math.log(w[min(k + 1, w.size - 1)]))  # noqa: E731
        for i in range(p):
            a, b = lo_hi(int(k_loop[i]))
            if b > a:
                r = so.minimize_scalar(lambda lw: -abs(Mat(np.exp(lw))[0, i, i]), bounds=(a, b), method="bounded",
                                       options={"xatol": 1e-10})
                if -r.fun > loop_mu[i]:
                    loop_mu[i], loop_w[i] = -r.fun, math.exp(r.x)
        a, b = lo_hi(k_best)
        state = {"d": d_best}

        def neg(lw):
            mu, state["d"] = _mu_upper(Mat(np.exp(lw))[0], state["d"])
            return -mu
        if b > a:
            r = so.minimize_scalar(neg, bounds=(a, b), method="bounded", options={"xatol": 1e-8})
            if -r.fun > mu_sim:
                mu_sim, w_sim = -r.fun, math.exp(r.x)
                d_best = _mu_upper(Mat(w_sim)[0], d_best)[1]
    M_worst = Mat(w_sim)[0]
    mu_lo, _ = _mu_lower(M_worst, d_best)
    alpha = 1.0 / mu_sim
    gmin, gmax, ph = disk_interval(alpha, skew)
    lalpha = 1.0 / loop_mu
    lg0, lg1, lph = disk_interval(lalpha, skew)
    return Margins(stable=True, alpha=alpha, alpha_upper=1.0 / max(mu_lo, 1e-300), gain=(float(gmin), float(gmax)),
                   phase_deg=float(ph), omega=w_sim, loop_alpha=lalpha, loop_gain=np.stack([lg0, lg1], axis=1),
                   loop_phase_deg=lph, loop_omega=loop_w, alpha_curve=1.0 / mu_curve, loop_alpha_curve=1.0 / diag,
                   **common)


def worst_perturbation(m: Margins, design_or_controller, params: VehicleParams, *,
                       actuators=ActuatorModel.REALISTIC) -> np.ndarray:
    """The diagonal complex ``δ`` (p,) of the μ lower bound at ``m.omega``: ``|δ_i| = m.alpha_upper``,
    and the channel gains ``f(δ_i)`` put a closed-loop pole at ``j m.omega`` (``e^{j ω dt}``)."""
    lm = loop_model(design_or_controller, params, at=m.at, actuators=actuators)
    return _worst_delta(lm, m)


def _worst_delta(lm: LoopModel, m: Margins) -> np.ndarray:
    p = len(lm.channel_names)
    M = lm.sensitivity([m.omega])[0] + 0.5 * (m.skew - 1.0) * np.eye(p)
    d, _ = _osborne(M[None])
    _, d = _mu_upper(M, d[0])
    return _mu_lower(M, d)[1]


def disk_gain(delta, skew: float) -> np.ndarray:
    """Channel gain ``f(δ) = (1 + δ(1 - σ)/2) / (1 - δ(1 + σ)/2)`` of a disk perturbation ``δ``."""
    delta = np.asarray(delta)
    return (1.0 + delta * (1.0 - skew) / 2.0) / (1.0 - delta * (1.0 + skew) / 2.0)
