"""The LQR family: continuous and discrete LQR, LQI (integral action), and a controller.

Design
------
:func:`lqr` solves the infinite-horizon regulator for a :class:`~tiltquad.linearize.LinearModel`
``δẋ = A δx + B δu``: it minimises ``∫ (δxᵀ Q δx + δuᵀ R δu) dt`` (continuous) or
``Σ_k (δx_kᵀ Q δx_k + δu_kᵀ R δu_k)`` on the zero-order-hold discretization (``dt`` given),
with scipy's Riccati solvers. **Sign convention**: the gain ``K`` (m, n + n_int) acts as

    u = u0 - K (x - x0)          (LQR)
    u = u0 - K [x - x_ref; z]    (LQI, ``z`` the integrators)

so the closed loop is ``A - B K`` (continuous, eigenvalues in the left half-plane) or
``Ad - Bd K`` (discrete, inside the unit circle).

Weights (Bryson's rule)
-----------------------
Unless ``Q`` / ``R`` are given, ``Q = diag(1 / x_max²)`` and ``R = diag(1 / u_max²)``, with the
maximum acceptable deviation of every state, integrator and input from
:data:`DEFAULT_MAX_DEVIATION` and :func:`default_input_deviation` (``max_deviation`` overrides
them by name). The defaults, and why:

=============  ===========  ============================================================
name           x_max        reason
=============  ===========  ============================================================
p, q, r        0.5 rad/s    ~29°/s: brisk, and slow enough that the fastest closed-loop
                            poles (~19 rad/s) stay below the motors' bandwidth
                            (``1/tau_down`` = 40 rad/s) and the tilt-servo rate limit
phi, theta     2°           thrust vectoring: translate with the body level (a 2 m
                            repositioning step tilts the body < 1°), lateral force comes
                            from the rotor tilts; 2° rather than 1.5° gives the 500 Hz
                            LQI a simultaneous input disk gain margin of [0.476, 2.10]
                            (1.5°: [0.518, 1.93], short of [0.5, 2]; tiltquad.margins)
psi            10°          heading matters less than roll/pitch, and yaw is weakly
                            actuated (drag torque only): a tighter weight makes yaw steps
                            swing the rotor speeds by hundreds of rad/s
u, v, w        1 m/s        a brisk walk, inside the linear drag regime
xE, yE, zE     0.75 m       a typical repositioning error; a 1 m error settles to 1 cm in
                            ~4 s (slowest pole ~1.0 rad/s)
int_<name>     x_max · 1 s  integrators: a bias of x_max held for T_I = 1 s
                            (:data:`DEFAULT_INTEGRAL_TIME`); removes a 2 m/s wind's
                            offset in ~5 s with every mode ζ ≥ 0.7
Omega_i        ⅛ headroom   ``(1/8) min(omega_max - |Ω0_i|, |Ω0_i|)`` (~50 rad/s at hover):
                            keeps the thrust linearization ``kp Ω²`` within ~6 % and leaves
                            room for thrust, roll, pitch and yaw demands to share a rotor
alpha_i        20°          ``min(20°, alpha_max - |α0_i|)``: ``sin`` and ``cos`` of the
                            tilt stay within 2 % and 6 % of their linearization
=============  ===========  ============================================================

With these the default level-hover reduced design (default vehicle) is well damped (every mode
ζ ≥ 0.85), its fastest pole is at ~19 rad/s (``-18.8 ± 4.2j``) and its slowest at ``-1.03 ± 0.63j`` rad/s (the
vertical channel). LQI adds integrator modes near ``-0.86 ± 0.80j``. Note that LQI necessarily
overshoots a *step* of the reference: the integrator state must return to its trim value, so
the error's integral over the manoeuvre is zero; use it to hold a point against disturbances,
or move the reference smoothly.

Integral action (LQI)
---------------------
``integral`` names states whose error is integrated, ``ż_i = x_i - x_ref,i`` (names ``int_xE``
...). Continuous: the design model is ``[[A, 0], [C_I, 0]]``, ``[[B], [0]]``. Discrete: the
controller updates ``z_{k+1} = z_k + dt (x_{i,k} - x_ref,i)`` (forward Euler, the error
sampled with the state), and the design model is exactly that,
``[[Ad, 0], [dt C_I, I]]``, ``[[Bd], [0]]``, so the sampled closed loop *is* the design.

Yaw in reduced designs
----------------------
The reduced 10-state model (eq. 19) has no ``r`` and ``ψ``. :class:`LQRController` regulates them with a
separate loop on the decoupled ``(r, ψ)`` subsystem of the full model at the same operating
point, acting along the *yaw direction* ``d`` (:func:`yaw_direction`): the input direction that
changes ``ṙ`` by 1 rad/s² and none of the ten reduced states' derivatives,
``B_red d = 0``, ``B_r d = 1`` (the least-norm such ``d`` after scaling each input by its
maximum deviation). At level hover it is ``d = -(Jzz / (8 b Ω_h)) (1, 1, 1, 1, 0, 0, 0, 0)``
(≈ -24.8 rad/s per rad/s² for the default vehicle): equal changes of the *signed* speeds raise
``|Ω|`` on the counter-clockwise rotors 1, 3 and lower it on 2, 4, so the yaw drag torque
changes while the total thrust (``δT = 2 kp Ω_h Σ s_i δΩ_i = 0``), roll and pitch moments do
not, to first order; the tilt "squeeze" modes, which do not move ``ṙ`` either, get no share.
To second order the thrust grows by ``4 kp δΩ²``, which the reduced-state loop sees as a ``zE`` error
(a 30° yaw step moves the default vehicle ~6 cm vertically). Its gains come from a 2-state LQR on
``(ṙ, ψ̇) = A_yaw (r, ψ) + B_yaw v`` (Bryson with ``r``, ``ψ`` from the table and
``v_max = min_j u_max,j / |d_j|``), discrete when the design is.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .._check import instance, positive, real_array
from .._display import num, summary_html, summary_repr
from ..errors import InputError, shown
from ..linearize import Layout, LinearModel, linearize
from ..params import VehicleParams
from ..state import EULER, INPUT_NAMES, PSI, REDUCED_INDEX, STATE_NAMES, YAW_RATE, reduced_to_full
from .base import Setpoint, angle_error
from .riccati import solve, zoh
from .weights import (DEFAULT_INTEGRAL_TIME, DEFAULT_MAX_DEVIATION, DEFAULT_TILT_DEVIATION, SPEED_HEADROOM_FRACTION,
                      bryson, check_weight, default_input_deviation, deviation_table)

__all__ = [
    "DEFAULT_MAX_DEVIATION", "DEFAULT_INTEGRAL_TIME", "DEFAULT_TILT_DEVIATION", "SPEED_HEADROOM_FRACTION",
    "LQRDesign", "LQRController", "lqr", "design_default", "default_input_deviation", "yaw_direction",
]

_IR, _IPSI = YAW_RATE, PSI  # gain_matrix's names for state.YAW_RATE and state.PSI



def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


# ------------------------------------------------------------------------------ the design result
@dataclass(frozen=True, kw_only=True, eq=False)
class LQRDesign:
    """A solved LQR / LQI design; every array is a read-only copy.

    Attributes
    ----------
    K : (m, n_d) array
        State-feedback gain, ``u = u0 - K (x_d - x_d0)`` with ``x_d = [x; z]``
        (``n_d = n + n_int``); SI units (rad/s or rad of input per unit of state).
    S : (n_d, n_d) array
        Stabilizing solution of the continuous (``dt is None``) or discrete algebraic Riccati
        equation; ``δx_dᵀ S δx_d`` is the optimal cost-to-go.
    poles : (n_d,) complex array
        Closed-loop eigenvalues, ``eig(A_d - B_d K)``, sorted by decreasing real part
        (continuous, rad/s) or decreasing modulus (discrete, per step); the first is the slowest.
    A, B : (n_d, n_d) and (n_d, m) arrays
        The design model the Riccati equation was solved for: augmented with the integrators and,
        for ``dt``, the zero-order-hold discretization.
    Q : (n_d, n_d) array, R : (m, m) array
        The weights used.
    state_names : tuple of str
        ``x_d``'s names: the model's states, then ``int_<name>`` per integrator.
    input_names : tuple of str
    x0 : (n,) array, u0 : (m,) array
        The operating point, in the model's layout.
    states : Layout
        ``reduced`` (10 states) or ``full`` (12).
    integral : tuple of str
        The integrated state names (``()`` for plain LQR).
    dt : float or None
        Sample time of the discrete design, s; ``None`` for a continuous design.
    max_deviation : Mapping[str, float]
        The Bryson maximum deviations in effect for every full-state, integrator and input
        name (the default table with the overrides applied); weights given explicitly as ``Q``
        or ``R`` take precedence over them. The reduced designs' yaw loop reads ``r`` and ``psi``.
    linear_model : LinearModel
    """

    K: np.ndarray
    S: np.ndarray
    poles: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    x0: np.ndarray
    u0: np.ndarray
    states: Layout
    integral: tuple[str, ...]
    dt: float | None
    max_deviation: Mapping[str, float] = field(repr=False)
    linear_model: LinearModel = field(repr=False)

    def __post_init__(self) -> None:
        for name in ("K", "S", "A", "B", "Q", "R", "x0", "u0"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        poles = np.array(self.poles, dtype=np.complex128)
        poles.setflags(write=False)
        object.__setattr__(self, "poles", poles)
        object.__setattr__(self, "states", Layout(self.states))
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "input_names", tuple(self.input_names))
        object.__setattr__(self, "integral", tuple(self.integral))
        object.__setattr__(self, "max_deviation", MappingProxyType(dict(self.max_deviation)))
        n_d, m = len(self.state_names), len(self.input_names)
        want = {"K": (m, n_d), "S": (n_d, n_d), "A": (n_d, n_d), "B": (n_d, m), "Q": (n_d, n_d),
                "R": (m, m), "poles": (n_d,)}
        for name, shape in want.items():
            if getattr(self, name).shape != shape:
                raise InputError(f"LQRDesign.{name} has shape {getattr(self, name).shape}, expected {shape}")

    def __repr__(self) -> str:
        p = self.slowest_pole
        kind = "continuous" if self.dt is None else f"discrete, dt={self.dt!r} s"
        return (f"LQRDesign({self.states.value}, {len(self.state_names)} states, integral={self.integral!r}, "
                f"{kind}, slowest pole {p.real:.4g}{p.imag:+.4g}j)")

    @property
    def discrete(self) -> bool:
        """True for a discrete-time design (``dt`` set)."""
        return self.dt is not None

    @property
    def slowest_pole(self) -> complex:
        """The least damped-in-time closed-loop pole (largest real part / modulus)."""
        return complex(self.poles[0])

    def _summary(self) -> list[tuple[str, str]]:
        p = self.continuous_poles()
        slow, fast = p[np.argmax(p.real)], p[np.argmin(p.real)]
        return [("states", f"{self.states.value} ({len(self.linear_model.state_names)})"),
                ("integral", " ".join(self.integral) or "none"),
                ("dt", "continuous" if self.dt is None else f"{num(self.dt)} s"),
                ("K", f"{self.K.shape[0]}x{self.K.shape[1]}"),
                ("slowest pole", f"{num(slow)} rad/s"), ("fastest pole", f"{num(fast)} rad/s")]

    __repr__ = summary_repr
    _repr_html_ = summary_html

    def continuous_poles(self) -> np.ndarray:
        """Closed-loop poles in rad/s: ``poles`` or, for a discrete design, ``log(z) / dt``."""
        if self.dt is None:
            return self.poles.copy()
        return np.log(self.poles.astype(np.complex128)) / self.dt

    def to_dict(self) -> dict:
        """JSON-ready data: names, SI units, row-major nested lists, poles as ``[re, im]``."""
        return {
            "states": self.states.value, "state_names": list(self.state_names),
            "input_names": list(self.input_names), "integral": list(self.integral), "dt": self.dt,
            "convention": "u = u0 - K (x - x0)" + (" with x = [x; z]" if self.integral else ""),
            "K": self.K.tolist(), "S": self.S.tolist(), "Q": self.Q.tolist(), "R": self.R.tolist(),
            "poles": [[float(z.real), float(z.imag)] for z in self.poles],
            "x0": self.x0.tolist(), "u0": self.u0.tolist(),
            "max_deviation": dict(self.max_deviation),
        }


#: Sample times a discrete design accepts, s: beyond them the zero-order hold of the vehicle's
#: modes (~1 to 20 rad/s) overflows or rounds to the identity, and the Riccati solver fails.
DT_RANGE = (1e-6, 100.0)


def _check_dt(dt) -> float | None:
    if dt is None:
        return None
    try:
        dt = positive(dt, "dt")
    except InputError:
        raise InputError(f"dt={shown(dt)}: the sample time must be a finite number of seconds > 0") from None
    if not DT_RANGE[0] <= dt <= DT_RANGE[1]:
        raise InputError(f"dt={shown(dt)}: the sample time must be from {DT_RANGE[0]:g} to {DT_RANGE[1]:g} s")
    return dt


def _check_integral(integral, state_names: tuple[str, ...]) -> tuple[str, ...]:
    if integral is None:
        return ()
    if isinstance(integral, str):
        integral = (integral,)
    try:
        names = tuple(integral)
    except TypeError:
        raise InputError(f"integral={shown(integral)}: expected a sequence of state names") from None
    for name in names:
        if not isinstance(name, str) or name not in state_names:
            raise InputError(f"integral: {shown(name)} is not a state of this model ({', '.join(state_names)})")
    dup = [n for i, n in enumerate(names) if n in names[:i]]
    if dup:
        raise InputError(f"integral: {dup[0]!r} is named twice")
    return names


# ------------------------------------------------------------------------------ public design API
def lqr(
    linear_model: LinearModel,
    *,
    Q=None,
    R=None,
    integral: Sequence[str] | None = None,
    dt: float | None = None,
    max_deviation: Mapping[str, float] | None = None,
    params: VehicleParams | None = None,
) -> LQRDesign:
    """Linear-quadratic regulator (optionally with integral action, optionally discrete).

    Parameters
    ----------
    linear_model : LinearModel
        From :func:`tiltquad.linearize`; ``n`` = 10 (reduced) or 12 (full) states, ``m`` = 8 inputs.
    Q : (n_d, n_d) array_like, optional
        State weight for ``[x; z]`` (``n_d = n + len(integral)``), symmetric positive
        semidefinite. Default: Bryson, ``diag(1 / x_max²)``.
    R : (m, m) array_like, optional
        Input weight, symmetric positive definite. Default: Bryson, ``diag(1 / u_max²)``.
    integral : sequence of str, optional
        State names whose error is integrated (LQI), e.g. ``("xE", "yE", "zE")``; the design
        gains the integrator states ``int_<name>`` (units: the state's times s).
    dt : float, optional
        Sample time, s (> 0): design the discrete regulator on the zero-order-hold
        discretization for a digital controller at ``1/dt`` Hz. Default: continuous.
    max_deviation : mapping of str to float, optional
        Bryson maximum deviations overriding :data:`DEFAULT_MAX_DEVIATION` and the input
        defaults, by state (any of the 12 full names), integrator (``int_<name>``) or input
        name, SI units. An overridden state also scales its integrator's default. Naming a
        state or integrator of the model when ``Q`` is given, or an input when ``R`` is given,
        raises (it would have no effect); ``r`` and ``psi`` of a reduced model set its yaw loop.
        With ``R`` given, the recorded input deviations are ``1/sqrt(diag R)``.
    params : VehicleParams, optional
        Supplies ``omega_max`` and ``alpha_max`` for the default input deviations; default: the
        default vehicle (:meth:`VehicleParams.default`). Pass the vehicle the model came from.

    Returns
    -------
    LQRDesign
        ``u = u0 - K [x - x0; z]``; closed loop ``A - B K`` or ``Ad - Bd K`` stable.

    Raises
    ------
    InputError
        Malformed, asymmetric or indefinite ``Q``/``R``; ``dt`` not a positive finite number;
        an ``integral`` name that is not a state of the model; an unknown ``max_deviation`` name;
        no stabilizing Riccati solution (``(A, B)`` not stabilizable). One line, naming the value.
    """
    if not isinstance(linear_model, LinearModel):
        raise InputError(f"linear_model must be a tiltquad LinearModel, got {type(linear_model).__name__}")
    if params is not None and not isinstance(params, VehicleParams):
        raise InputError(f"params must be a VehicleParams or None, got {type(params).__name__}")
    lin = linear_model
    dt = _check_dt(dt)
    integral = _check_integral(integral, lin.state_names)
    n, m = len(lin.state_names), len(lin.input_names)
    n_int = len(integral)
    n_d = n + n_int
    names = lin.state_names + tuple("int_" + s for s in integral)
    Q_given, R_given = Q is not None, R is not None
    if Q_given:
        Q = check_weight(Q, n_d, "Q", definite=False)
    if R_given:
        R = check_weight(R, m, "R", definite=True)
    table = deviation_table(lin, integral, params, max_deviation, Q_given=Q_given, R=R)
    if not Q_given:
        Q = bryson(table, names, "Q")
    if not R_given:
        R = bryson(table, lin.input_names, "R")

    C_int = np.zeros((n_int, n))
    for k, s in enumerate(integral):
        C_int[k, lin.state_names.index(s)] = 1.0
    if dt is None:
        A = np.block([[lin.A, np.zeros((n, n_int))], [C_int, np.zeros((n_int, n_int))]])
        B = np.vstack([lin.B, np.zeros((n_int, m))])
    else:
        Ad, Bd = zoh(lin.A, lin.B, dt)
        # Exactly the controller's update z_{k+1} = z_k + dt (x_k - x_ref).
        A = np.block([[Ad, np.zeros((n, n_int))], [dt * C_int, np.eye(n_int)]])
        B = np.vstack([Bd, np.zeros((n_int, m))])
    what = f"the {lin.states.value} model" + (f" with integrators on {', '.join(integral)}" if integral else "")
    K, S, poles = solve(A, B, Q, R, dt is not None, what)
    return LQRDesign(K=K, S=S, poles=poles, A=A, B=B, Q=Q, R=R, state_names=names,
                     input_names=lin.input_names, x0=lin.x0, u0=lin.u0, states=lin.states,
                     integral=integral, dt=dt, max_deviation=table, linear_model=lin)


def design_default(
    params: VehicleParams,
    op,
    *,
    states: Layout | str = Layout.REDUCED,
    integral: Sequence[str] | None = None,
    dt: float | None = None,
    max_deviation: Mapping[str, float] | None = None,
) -> LQRDesign:
    """Linearize at ``op`` (:func:`tiltquad.linearize`) and design with the Bryson defaults.

    Parameters
    ----------
    params : VehicleParams
    op : OperatingPoint
        From :func:`tiltquad.trim` or :func:`tiltquad.hover`.
    states : {"reduced", "full"}
    integral, dt, max_deviation
        As in :func:`lqr`.
    """
    return lqr(linearize(params, op, states=states), integral=integral, dt=dt,
               max_deviation=max_deviation, params=params)


def yaw_direction(B_full, *, input_scale=None) -> np.ndarray:
    """The input direction that drives yaw alone: ``B_red d = 0`` and ``B_r d = 1``.

    Parameters
    ----------
    B_full : (12, 8) array
        Input matrix of the full linear model (rows :data:`tiltquad.STATE_NAMES`).
    input_scale : (8,) array, optional
        Positive per-input scales (e.g. the Bryson maximum deviations); ``d`` minimises
        ``‖d / input_scale‖`` among the solutions. Default: ones (plain least norm).

    Returns
    -------
    (8,) array
        ``d``, in input units per rad/s² of yaw acceleration ``ṙ``.

    Raises
    ------
    InputError
        If no input direction changes ``ṙ`` without changing a reduced state's derivative (the
        reduced-state rows of ``B`` span the ``r`` row), e.g. with ``b = 0`` at hover.
    """
    B_full = real_array(B_full, "B_full")
    if B_full.shape != (12, 8):
        raise InputError(f"B_full has shape {B_full.shape}, expected (12, 8)")
    w = np.ones(8) if input_scale is None else real_array(input_scale, "input_scale", finite=False)
    if w.shape != (8,) or not np.all(np.isfinite(w)) or not np.all(w > 0):
        raise InputError(f"input_scale must be 8 finite numbers > 0, got {shown(input_scale)}")
    M = np.vstack([B_full[list(REDUCED_INDEX)], B_full[YAW_RATE]])
    e = np.zeros(11)
    e[-1] = 1.0
    d = w * (np.linalg.pinv(M * w) @ e)
    # Fails when the r row lies in the span of the reduced-state rows: then pinv returns a compromise.
    if not np.all(np.isfinite(d)) or abs(B_full[YAW_RATE] @ d - 1.0) > 1e-9 or \
            np.abs(M[:-1] @ d).max() > 1e-9 * max(1.0, np.abs(M[:-1] * w).max() * np.abs(d / w).max()):
        raise InputError("the reduced design's yaw loop needs an input that changes the yaw acceleration "
                         "without disturbing the reduced states, and none does here (no yaw authority? b = 0 "
                         "removes the rotors' drag torque; `tiltquad analyze --states full` shows what is "
                         "controllable)")
    return d


# ------------------------------------------------------------------------------ the controller
class LQRController:
    """State feedback ``u = u_ref - K [x - x_ref; z]`` implementing :class:`~tiltquad.control.base.Controller`.

    Parameters
    ----------
    design : LQRDesign
    params : VehicleParams
        The vehicle; used for the yaw loop of reduced designs (full linear model at the operating
        point ``x0`` with ``r = ψ = 0``; the body dynamics do not depend on ``ψ``).
    yaw_gains : (2,) array_like, optional
        Reduced designs only: ``(k_r, k_ψ)`` of the yaw loop ``v = -(k_r (r - r_ref) + k_ψ (ψ - ψ_ref))``
        (``v`` the yaw acceleration, rad/s², commanded along :func:`yaw_direction`). Default: LQR on
        the ``(r, ψ)`` subsystem, Bryson weights (see the module docstring), discrete for a
        discrete design.

    Attributes
    ----------
    design : LQRDesign
    state_names : tuple of str
        The integrators' names (``int_<name>``), ``()`` without integral action.
    yaw_direction : (8,) array or None
        ``d`` for reduced designs, ``None`` for full designs.
    yaw_gains : (2,) array or None
        ``(k_r, k_ψ)``, ``None`` for full designs.

    Notes
    -----
    Euler-angle errors are wrapped to (-π, π] (:func:`~tiltquad.control.base.angle_error`), also
    inside the integrators. The integrators advance by forward Euler with the controller period,
    ``z_next = z + dt (x_I - x_ref,I)``; a discrete design must be run at its own ``dt``.
    ``x`` and ``z`` may carry leading batch axes.
    """

    def __init__(self, design: LQRDesign, params: VehicleParams, *, yaw_gains=None) -> None:
        instance(design, LQRDesign, "design")
        if not isinstance(params, VehicleParams):
            raise InputError(f"params must be VehicleParams, got {type(params).__name__}")
        if not set(design.linear_model.state_names) <= set(STATE_NAMES) or design.input_names != INPUT_NAMES:
            raise InputError("LQRController needs a design on the vehicle's named states and inputs "
                             f"(got states {design.linear_model.state_names}, inputs {design.input_names})")
        self.design = design
        self.params = params
        self.state_names: tuple[str, ...] = tuple("int_" + s for s in design.integral)
        layout = design.linear_model.state_names
        self._idx = np.array([STATE_NAMES.index(s) for s in layout])
        self._int_idx = np.array([STATE_NAMES.index(s) for s in design.integral], dtype=int)
        n = len(layout)
        self._Kx = design.K[:, :n]
        self._Kz = design.K[:, n:]
        self.yaw_direction: np.ndarray | None = None
        self.yaw_gains: np.ndarray | None = None
        if design.states is Layout.REDUCED:
            self.yaw_direction, gains = self._yaw_loop(design, params)
            if yaw_gains is not None:
                try:
                    gains = np.array(real_array(yaw_gains, "yaw_gains", 2))
                except InputError:
                    raise InputError(f"yaw_gains must be two finite numbers (k_r, k_psi), got {shown(yaw_gains)}") from None
            self.yaw_direction.setflags(write=False)
            gains.setflags(write=False)
            self.yaw_gains = gains
        elif yaw_gains is not None:
            raise InputError("yaw_gains apply to reduced (10-state) designs only; a full design regulates yaw itself")

    def _summary(self) -> list[tuple[str, str]]:
        d = self.design
        kind = ("LQI" if d.integral else "LQR") + (" continuous" if d.dt is None else f" digital, dt {num(d.dt)} s")
        yaw = "none (full design)" if self.yaw_gains is None else (
            f"k_r {num(self.yaw_gains[0])}, k_psi {num(self.yaw_gains[1])}")
        return [("design", f"{kind}, {d.states.value} states"), ("integral", " ".join(d.integral) or "none"),
                ("yaw loop", yaw), ("vehicle m", f"{num(self.params.m)} kg")]

    __repr__ = summary_repr
    _repr_html_ = summary_html

    @staticmethod
    def _yaw_loop(design: LQRDesign, params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
        from .._generated import model_jacobian

        x_full = reduced_to_full(design.x0)
        A, B = model_jacobian()(x_full, design.u0, params)
        u_dev = np.array([design.max_deviation[s] for s in design.input_names])
        d = yaw_direction(B, input_scale=u_dev)
        sub = [YAW_RATE, PSI]
        A_y = A[np.ix_(sub, sub)]
        B_y = (B[sub] @ d).reshape(2, 1)
        nz = np.abs(d) > 1e-12 * np.abs(d).max()
        v_max = float(np.min(u_dev[nz] / np.abs(d[nz])))
        Q_y = np.diag([1.0 / design.max_deviation["r"] ** 2, 1.0 / design.max_deviation["psi"] ** 2])
        R_y = np.array([[1.0 / v_max**2]])
        if design.dt is not None:
            A_y, B_y = zoh(A_y, B_y, design.dt)
        K_y, _, _ = solve(A_y, B_y, Q_y, R_y, design.dt is not None, "the yaw (r, psi) subsystem")
        return d, K_y[0].copy()

    def gain_matrix(self) -> tuple[np.ndarray, np.ndarray]:
        """This law as one matrix on the full 12-state error (what a batched or compiled loop runs).

        The controller commands ``u = ref.u - K [e_layout; z]`` plus, for reduced designs, the yaw loop
        ``v d`` with ``v = -(k_r e_r + k_ψ e_ψ)``; all of it is linear in the full error
        ``e = x - ref.x`` (Euler angles wrapped to (-π, π]) and the integrators ``z``::

            u = ref.u - K_full [e; z]          z_next = z + dt_c e[int_index]

        with ``K_full[:, layout] = K_x``, ``K_full[:, 12:] = K_z`` and, for reduced designs,
        ``K_full[:, r] = k_r d`` and ``K_full[:, ψ] = k_ψ d`` (``d`` the yaw direction).

        Returns
        -------
        K_full : ndarray (8, 12 + n_int)
            Rad/s or rad of input per unit of state (SI), columns :data:`tiltquad.STATE_NAMES`
            then :attr:`state_names`.
        int_index : ndarray (n_int,) of int
            The full-state index integrated by each integrator.
        """
        d = self.design
        layout = [STATE_NAMES.index(s) for s in d.linear_model.state_names]
        n = len(layout)
        K = np.zeros((8, 12 + len(d.integral)))
        K[:, layout] = d.K[:, :n]
        K[:, 12:] = d.K[:, n:]
        if self.yaw_direction is not None:
            K[:, _IR] += self.yaw_gains[0] * self.yaw_direction
            K[:, _IPSI] += self.yaw_gains[1] * self.yaw_direction
        return K, np.array([STATE_NAMES.index(s) for s in d.integral], dtype=np.int64)

    def initial_state(self) -> np.ndarray:
        """Integrators at t = 0: zeros, shape ``(len(state_names),)``."""
        return np.zeros(len(self.state_names))

    def __call__(self, t: float, x, z, ref: Setpoint, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Command for the next controller period.

        Parameters
        ----------
        t : float, s (unused: the law is time-invariant)
        x : (..., 12) array, measured full state
        z : (..., n_int) array, integrators
        ref : Setpoint
            ``ref.x`` (12,) desired full state, ``ref.u`` (8,) feedforward input.
        dt : float, s
            Controller period; must equal ``design.dt`` for a discrete design.

        Returns
        -------
        u_cmd : (..., 8) array
            ``ref.u - K [e; z]`` (+ the yaw loop along ``d`` for reduced designs), unsaturated.
        z_next : (..., n_int) array
            ``z + dt e_I``.
        """
        # NaN may pass (a batch of vehicles, some diverged); complex or text may not.
        x = real_array(x, "x", finite=False)
        z = real_array(z, "z", finite=False)
        instance(ref, Setpoint, "ref")
        if isinstance(dt, bool) or not isinstance(dt, (float, int, np.floating, np.integer)):
            raise InputError(f"dt = {shown(dt)}: must be a real number of seconds")
        if x.shape[-1:] != (12,):
            raise InputError(f"x must be a full state of 12 numbers, got shape {x.shape}")
        if z.shape[-1:] != (len(self.state_names),):
            raise InputError(f"z must have {len(self.state_names)} entries ({', '.join(self.state_names) or 'none'}), "
                             f"got shape {z.shape}")
        dt_design = self.design.dt
        if dt_design is not None and not math.isclose(dt, dt_design, rel_tol=1e-9, abs_tol=0.0):
            raise InputError(f"controller period dt={dt!r} differs from the discrete design's dt={dt_design!r}")
        e = x - ref.x
        e[..., EULER] = angle_error(x[..., EULER], ref.x[EULER])
        u = ref.u - e[..., self._idx] @ self._Kx.T
        if self.state_names:
            u = u - z @ self._Kz.T
        if self.yaw_direction is not None:
            v = -(self.yaw_gains[0] * e[..., YAW_RATE] + self.yaw_gains[1] * e[..., PSI])
            u = u + v[..., None] * self.yaw_direction
        z_next = z + dt * e[..., self._int_idx]
        return u, z_next
