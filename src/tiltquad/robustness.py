"""Certified robustness of the LQR/LQI loops: disk margins and a certified region of attraction.

Disk margins (:func:`margins`)
------------------------------
The loop is broken at the 8 actuator commands (``at="input"``) or at the 12 measured states
(``at="output"``) of the linear closed loop at the design's operating point:

* plant: the exact full 12-state Jacobians ``A, B`` of :func:`tiltquad.model.dynamics` at the
  design's ``(x0, u0)`` (a seed design's ``r = ψ = 0``), for the vehicle ``params`` given;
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
  ``K`` and, for seed designs, the yaw loop along the yaw direction), with LQI integrators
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

Certified region of attraction (:func:`certified_region`)
--------------------------------------------------------
``V(ξ) = ξᵀ P ξ`` on the closed-loop state ``ξ = [x - x0 (12); z]``, ``P`` the cost-to-go of the
linear closed loop under the design's weights, ``A_clᵀ P + P A_cl = -(Q + Kᵀ R K)`` (discrete:
``A_clᵀ P A_cl - P = -(Q + Kᵀ R K)``): for a full design ``P`` *is* the Riccati solution ``S``; a
seed design adds ``r`` and ``ψ`` with their Bryson weights (the yaw loop's). The nonlinear
closed loop is ``ẋ = f(x, sat(u))`` (ideal actuators, commands clipped to the limits with the
spin sign kept), ``ż = e_I``; for a discrete design the check is ``V(F(ξ)) < V(ξ)`` for the
one-period map ``F`` (command held, RK4). See :func:`certified_region` for the bound.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from ._choice import Choice
from .control.lqr import LQRController, LQRDesign
from .control.riccati import zoh
from .errors import InputError
from .params import VehicleParams
from .sim.actuators import ActuatorModel, Actuators
from .state import INPUT_NAMES, SPIN_SIGNS, STATE_NAMES, seed_to_full

__all__ = ["LoopAt", "LoopModel", "Margins", "Region", "loop_model", "loop_margins", "margins", "worst_perturbation", "disk_gain",
           "certified_region"]

_N_OMEGA = 1200
_OMEGA_MIN, _OMEGA_MAX = 1e-3, 1e4
_MAX_OMEGA_POINTS = 1_000_000
_D_MAX = 25.0  # bound on |log D|: scalings up to e^25 ~ 7e10


class LoopAt(Choice):
    """Where the loop is broken."""

    __label__ = "loop point"

    INPUT = "input"    #: at the 8 actuator commands
    OUTPUT = "output"  #: at the 12 measured states


# ------------------------------------------------------------------------------ the loop
@dataclass(frozen=True, kw_only=True, eq=False)
class LoopModel:
    """The broken loop ``L`` as a state-space model (``D = 0``), negative-feedback convention.

    Attributes
    ----------
    A : (n, n) array, B : (n, p) array, C : (p, n) array
        Continuous (``dt is None``) or discrete (per sample) matrices; states: the 12 body states,
        the 8 actuator states (realistic actuators), the integrators.
    dt : float or None
        Sample time of a discrete loop, s.
    channel_names : tuple of str
        The ``p`` broken channels (:data:`tiltquad.INPUT_NAMES` or :data:`tiltquad.STATE_NAMES`).
    state_names : tuple of str
    actuators : str
        How the actuators were modelled (one line).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt: float | None
    channel_names: tuple[str, ...]
    state_names: tuple[str, ...]
    actuators: str = ""
    at: LoopAt = LoopAt.INPUT

    def __post_init__(self) -> None:
        for name in ("A", "B", "C"):
            a = np.array(getattr(self, name), dtype=np.float64)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        n, p = len(self.state_names), len(self.channel_names)
        for name, shape in (("A", (n, n)), ("B", (n, p)), ("C", (p, n))):
            if getattr(self, name).shape != shape or not np.all(np.isfinite(getattr(self, name))):
                raise InputError(f"LoopModel.{name} must be finite with shape {shape}, got {getattr(self, name).shape}")
        if self.dt is not None and not (isinstance(self.dt, numbers.Real) and math.isfinite(self.dt) and self.dt > 0):
            raise InputError(f"LoopModel.dt={self.dt!r}: must be None or a finite number of seconds > 0")
        object.__setattr__(self, "at", LoopAt(self.at))

    def __repr__(self) -> str:
        kind = "continuous" if self.dt is None else f"discrete, dt={self.dt!r} s"
        return f"LoopModel({len(self.channel_names)} channels, {len(self.state_names)} states, {kind})"

    def closed_loop_poles(self) -> np.ndarray:
        """Eigenvalues of ``A - B C`` (the nominal closed loop), rad/s or per sample."""
        return np.linalg.eigvals(self.A - self.B @ self.C)

    def stable(self) -> bool:
        p = self.closed_loop_poles()
        return bool(np.all(p.real < 0.0)) if self.dt is None else bool(np.all(np.abs(p) < 1.0))

    def frequency_response(self, omega) -> np.ndarray:
        """``L`` at ``s = jω`` (or ``z = e^{jω dt}``), shape ``(len(omega), p, p)``, complex."""
        w = np.asarray(omega, dtype=np.float64).reshape(-1)
        s = 1j * w if self.dt is None else np.exp(1j * w * self.dt)
        n = self.A.shape[0]
        X = np.linalg.solve(s[:, None, None] * np.eye(n) - self.A, np.broadcast_to(self.B, (w.size,) + self.B.shape))
        return self.C @ X

    def sensitivity(self, omega) -> np.ndarray:
        """``S = (I + L)^{-1} = I - C (sI - (A - B C))^{-1} B`` at ``jω`` (``e^{jω dt}``), ``(len(omega), p, p)``.

        Evaluated on the closed loop (stable, well conditioned), not by inverting ``I + L``, which
        loses ~1e-6 at 1e-3 rad/s next to the plant's free integrators.
        """
        w = np.asarray(omega, dtype=np.float64).reshape(-1)
        s = 1j * w if self.dt is None else np.exp(1j * w * self.dt)
        n, p = self.A.shape[0], self.C.shape[0]
        X = np.linalg.solve(s[:, None, None] * np.eye(n) - (self.A - self.B @ self.C),
                            np.broadcast_to(self.B, (w.size,) + self.B.shape))
        return np.eye(p) - self.C @ X

    def to_statespace(self):
        """A python-control ``StateSpace`` (``dt`` set for a discrete loop), named signals."""
        import control

        return control.ss(self.A, self.B, self.C, np.zeros((self.C.shape[0], self.B.shape[1])),
                          0 if self.dt is None else self.dt, states=list(self.state_names),
                          inputs=list(self.channel_names), outputs=list(self.channel_names))


def _controller(obj, params: VehicleParams) -> LQRController:
    if not isinstance(params, VehicleParams):
        raise InputError(f"params must be VehicleParams, got {type(params).__name__}")
    if isinstance(obj, LQRController):
        return obj
    if isinstance(obj, LQRDesign):
        return LQRController(obj, params)
    raise InputError(f"expected an LQRDesign or LQRController, got {type(obj).__name__}")


def _plant(ctrl: LQRController, params: VehicleParams):
    """Full Jacobians at the design's operating point, the full gain, the integrator selector."""
    from ._generated import model_jacobian
    d = ctrl.design
    x0 = seed_to_full(d.x0) if len(d.x0) == 10 else np.asarray(d.x0, dtype=np.float64)
    A, B = model_jacobian()(x0, d.u0, params)
    K, int_idx = ctrl.gain_matrix()
    C_I = np.zeros((len(int_idx), 12))
    C_I[np.arange(len(int_idx)), int_idx] = 1.0
    return x0, np.asarray(A), np.asarray(B), K, C_I


def _actuator_model(actuators, params: VehicleParams) -> tuple[np.ndarray | None, str]:
    """Per-input time constants (None: ideal) and a one-line description."""
    act = Actuators.resolve(actuators, params)
    if act.kind is ActuatorModel.IDEAL:
        return None, "ideal (no lag)"
    tau_m = 0.5 * (act.tau_up + act.tau_down)
    tau = np.array([tau_m] * 4 + [act.tau_servo] * 4)
    return tau, (f"realistic: rotor lag tau = {tau_m:.4g} s (mean of tau_up {act.tau_up:.4g}, tau_down "
                 f"{act.tau_down:.4g}), servo lag {act.tau_servo:.4g} s (rate limit inactive at small signal)")


def loop_model(design_or_controller, params: VehicleParams, *, at: LoopAt | str = LoopAt.INPUT,
               actuators: Actuators | ActuatorModel | str = ActuatorModel.REALISTIC) -> LoopModel:
    """The linear loop of an LQR/LQI design broken at the actuator inputs or the measured states.

    Parameters
    ----------
    design_or_controller : LQRDesign or LQRController
        A design is wrapped in ``LQRController(design, params)`` (default yaw loop).
    params : VehicleParams
        The vehicle whose Jacobians at the design's operating point form the plant.
    at : {"input", "output"}
    actuators : "realistic" (default), "ideal" or Actuators
        See the module docstring (mean rotor time constant, first-order servo).

    Returns
    -------
    LoopModel
        Input loop ``L_i = K_ctrl P`` (8 x 8), output loop ``L_o = P K_ctrl`` (12 x 12).
    """
    ctrl = _controller(design_or_controller, params)
    at = LoopAt(at)
    _, A, B, K, C_I = _plant(ctrl, params)
    tau, desc = _actuator_model(actuators, params)
    n_i = C_I.shape[0]
    if tau is None:  # plant states x, input c
        Ap, Bp, Cx = A, B, np.eye(12)
        names = list(STATE_NAMES)
    else:            # plant states [x, a]
        Ap = np.block([[A, B], [np.zeros((8, 12)), -np.diag(1.0 / tau)]])
        Bp = np.vstack([np.zeros((12, 8)), np.diag(1.0 / tau)])
        Cx = np.hstack([np.eye(12), np.zeros((12, 8))])
        names = list(STATE_NAMES) + [f"{s} (actual)" for s in INPUT_NAMES]
    names += list(ctrl.state_names)
    Kx, Kz = K[:, :12], K[:, 12:]
    dt = ctrl.design.dt
    n_p = Ap.shape[0]
    if dt is not None:
        Ap, Bp = zoh(Ap, Bp, dt)
        Zi, Ci = np.eye(n_i), dt * C_I   # z_{k+1} = z_k + dt e_I
    else:
        Zi, Ci = np.zeros((n_i, n_i)), C_I
    Z = np.zeros
    if at is LoopAt.INPUT:  # input c, output K [x; z]
        AL = np.block([[Ap, Z((n_p, n_i))], [Ci @ Cx, Zi]])
        BL = np.vstack([Bp, Z((n_i, 8))])
        CL = np.hstack([Kx @ Cx, Kz])
        channels = INPUT_NAMES
    else:                   # input: the measurement fed to the controller, output x
        AL = np.block([[Ap, Bp @ Kz], [Z((n_i, n_p)), Zi]])
        BL = np.vstack([Bp @ Kx, Ci])
        CL = np.hstack([Cx, Z((12, n_i))])
        channels = STATE_NAMES
    return LoopModel(A=AL, B=BL, C=CL, dt=dt, channel_names=tuple(channels), state_names=tuple(names),
                     actuators=desc, at=at)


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


def _disk(alpha, skew: float):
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
            omega=None, actuators: Actuators | ActuatorModel | str = ActuatorModel.REALISTIC) -> Margins:
    """Disk margins, loop-at-a-time and simultaneous, at the actuator inputs or measured states.

    Parameters
    ----------
    design_or_controller : LQRDesign or LQRController
        Continuous or discrete LQR/LQI, seed (with its yaw loop) or full layout.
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

    Returns
    -------
    Margins

    Raises
    ------
    InputError
        Bad design/controller, params, ``at``, ``skew`` or ``omega`` (one line).
    """
    return loop_margins(loop_model(design_or_controller, params, at=at, actuators=actuators), skew=skew, omega=omega)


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
    gmin, gmax, ph = _disk(alpha, skew)
    lalpha = 1.0 / loop_mu
    lg0, lg1, lph = _disk(lalpha, skew)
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


class _ClosedLoop:
    """The nonlinear closed loop on ξ = [x - x0; z] and its quadratic Lyapunov function."""

    def __init__(self, ctrl: LQRController, params: VehicleParams, substeps: int) -> None:
        import scipy.linalg as sla

        from .control.base import angle_error

        self._angle_error = angle_error
        d = ctrl.design
        self.params, self.dt, self.substeps = params, d.dt, substeps
        self.x0, A, B, self.K, C_I = _plant(ctrl, params)
        self.u0 = np.asarray(d.u0, dtype=np.float64)
        self.int_idx = np.array([int(np.argmax(row)) for row in C_I], dtype=int)
        n_i = C_I.shape[0]
        n = 12 + n_i
        self.names = STATE_NAMES + tuple(ctrl.state_names)
        # Weights on ξ: the design's Q on its states, Bryson weights on r, ψ for a seed design.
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
        from .model import dynamics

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

    ctrl = _controller(controller_or_design, params)
    for name, v, lo in (("n_samples", n_samples, 16), ("n_probes", n_probes, 16), ("substeps", substeps, 1)):
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not lo <= v <= 2**24:
            raise InputError(f"{name}={v!r}: must be an integer in [{lo}, {2**24}]")
    for name, v, lo in (("safety", safety, 1.0), ("tol", tol, 1e-6)):
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or not v >= lo:
            raise InputError(f"{name}={v!r}: must be a finite number >= {lo}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise InputError(f"seed={seed!r}: must be an integer >= 0")
    cl = _ClosedLoop(ctrl, params, int(substeps))
    n = cl.n
    lam = cl.decay
    m = int(math.ceil(math.log2(n_samples)))
    evals = 0

    # 1. Smallest sampled level where h >= 0 (radial scan on quasi-random directions).
    dirs = _ball(2048, n, 1.0, qmc.Sobol(n + 1, scramble=True, seed=seed).random_base2(11))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radii = np.geomspace(1e-3, 1e3, 121)
    s_fail = radii[-1]
    for s in radii:
        h, _ = cl.remainder(s * dirs)
        evals += len(dirs)
        if not np.all(h < 0.0):
            s_fail = float(s)
            break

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
        while hi - lo > tol * hi:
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
