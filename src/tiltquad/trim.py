"""Operating points (trim) of the tilt-rotor quadcopter: hover, tilted hover, steady flight.

A trim point holds the body at a constant attitude ``(φ, θ, ψ)`` while it moves at a constant
inertial velocity ``v_I`` in still air: body rates ``p = q = r = 0``, body velocity
``[u, v, w] = Rᵀ v_I``, and every derivative of :func:`tiltquad.model.dynamics` is zero except
the position rates, which equal ``v_I``. The residual of that condition is evaluated on the
nonlinear model and must be at most :data:`RESIDUAL_TOL` = 1e-9.

Method
------
With zero rates the gyroscopic moment vanishes. In the *virtual inputs*
``X_i = kp Ω_i² sin α_i`` and ``Z_i = kp Ω_i² cos α_i`` (N) the thrust force, thrust moment and
rotor drag moment ``-b Ω_i|Ω_i| n_i = -(b/kp) s_i (X_i e_radial,i + Z_i e_z)`` (spin signs
``s = (+1, -1, +1, -1)``) are exactly linear: with ``c = b/kp`` (m),

    F_x = X1 - X3            M_x = l (Z2 - Z4) - c (X1 - X3)
    F_y = X2 - X4            M_y = l (Z3 - Z1) + c (X2 - X4)
    F_z = Z1 + Z2 + Z3 + Z4  M_z = -c (Z1 - Z2 + Z3 - Z4)

The required wrench is ``F = -(F_drag + F_gravity)``, ``M = 0``. The 6×8 map has rank 6 for
``b > 0`` and its structure gives the pseudo-inverse in closed form: the four ``Z_i`` are
*fixed* by the wrench (a tilt along the arm adds no moment about the CG), and so are the
differences ``X1 - X3 = F_x`` and ``X2 - X4 = F_y``. The 2-D nullspace is the pair of
"squeeze" modes ``X1 + X3`` and ``X2 + X4`` (opposite rotors tilting against each other).
Everything then separates into two independent one-dimensional problems, one per opposite pair
(1, 3) and (2, 4), in the free variable ``x = X_i`` with ``X_j = x - f``:

* limits per rotor: ``T_i = hypot(X_i, Z_i) <= kp omega_max²`` and
  ``|α_i| = |atan2(X_i, Z_i)| <= alpha_max``; for fixed ``Z_i`` each is a union of at most two
  intervals of ``X_i``, so the feasible ``x`` is a union of intervals, computed exactly;
* ``min-thrust`` minimises ``Σ T_i² = Σ (X_i² + Z_i²)`` (a power proxy): ``x = f/2`` (the
  least-norm solution), else the nearest feasible point;
* ``min-tilt`` minimises the largest tilt ``max |α_i|``, pair by pair, ties broken by least
  thrust: ``X_i ∝ Z_i`` (equal tilts ``atan(|f| / (Z_i + Z_j))``) when both ``Z`` are positive,
  else a bisection on the tilt bound. Minimax rather than ``Σ α_i²``, which is not convex in
  ``x``: beyond 37.4° of equal pair tilt (``u atan u > 1/2``, ``u = tan α``) the equal split is
  a local *maximum* of ``Σ α_i²``, which then tilts one rotor more than its partner, with two
  mirror optima for a pure pitch. ``Σ X_i²`` would be ``min-thrust`` again (the ``Z_i`` are
  fixed).

Finally ``Ω_i = s_i sqrt(T_i / kp)``, ``α_i = atan2(X_i, Z_i)``; the map is exact, so the
residual is rounding only. Should it exceed the tolerance, Newton steps in ``(X, Z)`` with the
same closed-form pseudo-inverse polish the point, else :class:`~tiltquad.errors.TrimError`.
Level hover has the closed form ``|Ω_i| = sqrt(m g / (4 kp))``, ``α_i = 0`` (:func:`hover`).

Degenerate cases
----------------
* Because the ``Z_i`` are fixed, and ``Z1 - Z3 = c F_y / l``, ``Z2 - Z4 = c F_x / l``, a pair
  that tilts has ``Z_i = Z_j`` unless the other force component is non-zero too: the two
  objectives give the same point unless ``F_x ≠ 0`` and ``F_y ≠ 0`` (e.g. roll and pitch).
* The drag torque of the rotors along their tilted axes is cancelled by that thrust difference
  of the *other* pair. At large attitudes one
  ``Z`` becomes negative: that rotor would have to tilt beyond 90°. With ``alpha_max = 90°``
  this bounds a pure pitch or roll hover at ``tan θ = l / (2c)`` (79.3° for the default
  vehicle); thrust is not the limit there.
* ``b = 0``: the yaw equation is void and the nullspace is 3-D; the solver keeps
  ``Z1 + Z3 = Z2 + Z4`` (the least-norm choice and the limit ``b → 0⁺``).
* A rotor with zero thrust gets ``Ω = 0`` and ``α = 0``.
* ``|θ| >= 90°`` is rejected: the Z-Y-X Euler angles are singular there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ._choice import Choice
from ._display import num, span, summary_html, summary_repr
from ._virtual import inputs, least_norm, limits, nearest, pair_set
from ._check import instance, real_array, real_number, real_vector, spin_signs
from .errors import InputError, TrimError, TrimInputError, shown
from .model import dynamics, rotation_rows
from .params import VehicleParams
from .state import ALPHA, EULER, INPUT_NAMES, N_STATES, OMEGA, POSITION, PSI, RATES, STATE_NAMES, VELOCITY

__all__ = ["Objective", "TrimStatus", "OperatingPoint", "TrimInputError", "RESIDUAL_TOL", "trim", "hover"]

#: Largest accepted trim residual, max |ẋ - ẋ_required| over the 12 derivatives (SI units).
RESIDUAL_TOL = 1e-9

_HALF_PI = 0.5 * math.pi
# Opposite rotor pairs (0-based): rotors 1 and 3 tilt along x_B, rotors 2 and 4 along y_B.
_PAIRS = ((0, 2), (1, 3))


class Objective(Choice):
    """What :func:`trim` minimises over the 2-D family of inputs that hold the trim point."""

    __label__ = "trim objective"
    __error__ = TrimInputError

    #: ``Σ T_i² = Σ (kp Ω_i²)²``, N²: a power proxy; the least-norm solution when no limit binds.
    MIN_THRUST = "min-thrust"
    #: ``max |α_i|``, rad, per opposite pair; ties broken by least ``Σ T_i²``.
    MIN_TILT = "min-tilt"


class TrimStatus(Choice):
    """How a trim point was reached (failure raises :class:`~tiltquad.errors.TrimError`)."""

    __label__ = "trim status"

    #: The objective's unconstrained optimum, inside every actuator limit.
    CONVERGED = "converged"
    #: Optimal under the actuator limits, with at least one limit active.
    AT_LIMIT = "converged at an actuator limit"


@dataclass(frozen=True, kw_only=True, eq=False)
class OperatingPoint:
    """A trim point of the full 12-state model, validated at construction.

    Attributes
    ----------
    x : ndarray (12,)
        State ``p q r φ θ ψ u v w xE yE zE`` (rad/s, rad, m/s, m); read-only copy.
    u : ndarray (8,)
        Input ``Ω1..Ω4`` (signed, rad/s), ``α1..α4`` (rad); read-only copy.
    residual : float
        ``max |dynamics(x, u) - ẋ_required|`` on the nonlinear model (mixed SI units).
    objective : Objective
    objective_value : float
        ``Σ T_i²`` in N² for ``min-thrust``, ``max |α_i|`` in rad for ``min-tilt``.
    status : TrimStatus
    message : str
        One human-readable line: method and active limits.
    attitude : tuple of 3 float
        Requested ``(φ, θ, ψ)``, rad.
    velocity : tuple of 3 float
        Requested inertial velocity, m/s (equal to the position rates at the point).
    """

    x: np.ndarray
    u: np.ndarray
    residual: float
    objective: Objective
    objective_value: float
    status: TrimStatus
    message: str
    attitude: tuple[float, float, float]
    velocity: tuple[float, float, float]

    def _summary(self) -> list[tuple[str, str]]:
        deg = ", ".join(num(math.degrees(a), 4) for a in self.x[EULER])
        return [("status", self.status.value), ("residual", num(self.residual, 3)),
                ("attitude", f"({deg}) deg"), ("velocity", f"({', '.join(num(v, 4) for v in self.velocity)}) m/s"),
                ("|Omega|", span(np.abs(self.u[OMEGA]), "rad/s")),
                ("alpha", span(np.degrees(self.u[ALPHA]), "deg")),
                ("objective", f"{self.objective.value} {num(self.objective_value)}")]

    __repr__ = summary_repr
    _repr_html_ = summary_html

    def __post_init__(self) -> None:
        for name, size in (("x", 12), ("u", 8)):
            a = np.array(real_array(getattr(self, name), f"OperatingPoint.{name}", size))  # always a copy
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        for name in ("residual", "objective_value"):
            object.__setattr__(self, name, real_number(getattr(self, name), f"OperatingPoint.{name}"))
        if self.residual < 0.0:
            raise InputError(f"OperatingPoint.residual must be >= 0, got {self.residual!r}")
        object.__setattr__(self, "objective", Objective(self.objective))
        try:
            object.__setattr__(self, "status", TrimStatus(self.status))
        except (ValueError, TypeError):
            raise InputError(f"OperatingPoint.status = {shown(self.status)}: unknown; choices: "
                             + ", ".join(repr(s.value) for s in TrimStatus)) from None
        if not isinstance(self.message, str):
            raise InputError(f"OperatingPoint.message = {shown(self.message)}: must be a string")
        object.__setattr__(self, "attitude", _vec3(self.attitude, "OperatingPoint.attitude"))
        object.__setattr__(self, "velocity", _vec3(self.velocity, "OperatingPoint.velocity"))
        # the point is one: its attitude is the state's, its objective a magnitude, each speed of its
        # rotor's spin sign (the limits and the residual need the vehicle: tq.linearize measures it)
        d = np.asarray(self.attitude) - self.x[EULER]
        if np.abs((d + math.pi) % (2.0 * math.pi) - math.pi).max() > 1e-9:
            raise InputError(f"OperatingPoint.attitude = {tuple(round(a, 12) for a in self.attitude)} rad differs from "
                             f"the state's Euler angles {tuple(round(float(a), 12) for a in self.x[EULER])}")
        if self.objective_value < 0.0:
            raise InputError(f"OperatingPoint.objective_value = {self.objective_value!r}: must be >= 0 "
                             "(a sum of squared thrusts or a largest |tilt|)")
        spin_signs(self.u[OMEGA], "OperatingPoint.u")

    @property
    def Omega(self) -> np.ndarray:
        """Signed rotor speeds ``Ω1..Ω4``, rad/s, shape (4,) (read-only view)."""
        return self.u[OMEGA]

    @property
    def alpha(self) -> np.ndarray:
        """Tilts ``α1..α4``, rad, shape (4,) (read-only view)."""
        return self.u[ALPHA]

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-ready data in SI units, every vector with its names."""
        return {
            "x": dict(zip(STATE_NAMES, self.x.tolist())),
            "u": dict(zip(INPUT_NAMES, self.u.tolist())),
            "residual": self.residual,
            "objective": self.objective.value,
            "objective_value": self.objective_value,
            "status": self.status.value,
            "message": self.message,
            "attitude": dict(zip(("phi", "theta", "psi"), self.attitude)),
            "velocity": dict(zip(("vx", "vy", "vz"), self.velocity)),
        }


# ---------------------------------------------------------------------------------- public API
def hover(params: VehicleParams) -> OperatingPoint:
    """Level hover in closed form: ``Ω = sqrt(m g / (4 kp)) (+1, -1, +1, -1)`` rad/s, ``α = 0``.

    Parameters
    ----------
    params : VehicleParams

    Returns
    -------
    OperatingPoint
        At ``x = 0`` with objective ``min-thrust`` (value ``(m g)² / 4``, N²).

    Raises
    ------
    TrimError
        If ``sqrt(m g / (4 kp)) > omega_max``.
    InputError
        If ``params`` is not a :class:`VehicleParams`.
    """
    return _hover(_check_params(params), Objective.MIN_THRUST)


def trim(
    params: VehicleParams,
    *,
    attitude: Sequence[float] = (0.0, 0.0, 0.0),
    velocity: Sequence[float] = (0.0, 0.0, 0.0),
    objective: Objective | str = Objective.MIN_THRUST,
) -> OperatingPoint:
    """Operating point holding a constant attitude and inertial velocity (still air).

    Parameters
    ----------
    params : VehicleParams
    attitude : 3 floats
        Z-Y-X Euler angles ``(φ, θ, ψ)``, rad, with ``|θ| < π/2``.
    velocity : 3 floats
        Inertial velocity ``v_I``, m/s (z up).
    objective : Objective or str
        ``"min-thrust"`` (default) or ``"min-tilt"``; see :class:`Objective`.

    Returns
    -------
    OperatingPoint
        ``x = [0, 0, 0, φ, θ, ψ, Rᵀ v_I, 0, 0, 0]`` and the optimal ``u``; every derivative of
        the 12-state model is zero except the position rates, which equal ``v_I``, to
        :data:`RESIDUAL_TOL`.

    Raises
    ------
    TrimInputError
        Malformed attitude or velocity, ``|θ| >= 90°``, a speed above :data:`MAX_SPEED`, or an
        unknown objective.
    TrimError
        No input within ``alpha_max`` and ``omega_max`` holds the point; the one-line message
        names the binding limit, the required value and the limit. Also if the residual cannot
        be brought below :data:`RESIDUAL_TOL`.
    InputError
        If ``params`` is not a :class:`VehicleParams`.
    """
    _check_params(params)
    objective = Objective(objective)
    att = _vec3(attitude, "attitude", error=TrimInputError)
    vel = _vec3(velocity, "velocity", error=TrimInputError)
    if math.hypot(*vel) > MAX_SPEED:
        raise TrimInputError(f"velocity = [{vel[0]:g}, {vel[1]:g}, {vel[2]:g}] m/s: faster than {MAX_SPEED:g} m/s "
                             "(the drag model and the thrust limits lose meaning long before)")
    phi, theta, psi = att
    if not abs(theta) < _HALF_PI:
        raise TrimInputError(
            f"attitude theta = {math.degrees(theta):.4g} deg: |theta| must be < 90 deg "
            "(the Z-Y-X Euler angles are singular there)"
        )
    if phi == 0.0 and theta == 0.0 and vel == (0.0, 0.0, 0.0):
        return _hover(params, objective, psi=psi)
    return _trim_general(params, att, vel, objective)


# ---------------------------------------------------------------------------------- internals
def _trim_general(P: VehicleParams, att, vel, objective: Objective) -> OperatingPoint:
    """:func:`trim` for validated inputs, without the level-hover shortcut."""
    phi, theta, psi = att
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    R = rotation_rows(phi, theta, psi)  # body velocity Rᵀ v_I
    vb = tuple(R[0][k] * vel[0] + R[1][k] * vel[1] + R[2][k] * vel[2] for k in range(3))
    # Required thrust force = -(drag + weight), body frame, N (model.drag_force, gravity_force).
    mg = P.m * P.g
    f = (P.kdx * vb[0] - mg * st, P.kdy * vb[1] + mg * sp * ct, P.kdz * vb[2] + mg * cp * ct)
    c = P.b / P.kp
    X, Z = least_norm(f, (0.0, 0.0, 0.0), c, P.l)

    Tmax = P.kp * P.omega_max**2
    feasible = [pair_set(f[i], Z[i], Z[j], limits(P.alpha_max, Tmax)) for i, j in _PAIRS]
    if not (feasible[0] and feasible[1]):
        failures = [_pair_failure(i, j, f[i], Z[i], Z[j], P, Tmax)
                    for (i, j), feas in zip(_PAIRS, feasible) if not feas]
        raise TrimError(f"{_describe(att, vel)}: " + "; ".join(failures))

    X = list(X)
    for (i, j), feas in zip(_PAIRS, feasible):
        xi = _solve_pair(feas, f[i], Z[i], Z[j], P.alpha_max, Tmax, objective)
        X[i], X[j] = xi, xi - f[i]
    u = np.array(inputs(X, Z, P)[0])

    x = np.zeros(N_STATES)
    x[EULER], x[VELOCITY] = att, vb
    target = np.zeros(N_STATES)
    target[POSITION] = vel
    u, residual, steps = _polish(x, u, target, P)
    return _result(x, u, residual, objective, steps, att, vel, P)


def _vec3(value, name: str, *, error: type[Exception] = InputError) -> tuple[float, float, float]:
    return tuple(real_vector(value, name, 3, error=error))  # type: ignore[return-value]


def _check_params(params: Any) -> VehicleParams:
    return instance(params, VehicleParams, "params")


#: Fastest trim velocity, m/s (a bound on the input: beyond it the forces overflow the search).
MAX_SPEED = 1000.0


def _describe(att, vel) -> str:
    a = " ".join(f"{n}={math.degrees(v):.6g}" for n, v in zip(("phi", "theta", "psi"), att))
    s = f"trim at attitude {a} deg"
    if any(vel):
        s += f", velocity [{vel[0]:g}, {vel[1]:g}, {vel[2]:g}] m/s"
    return s


def _hover(params: VehicleParams, objective: Objective, psi: float = 0.0) -> OperatingPoint:
    P = params
    w = P.hover_speed
    if w > P.omega_max:
        raise TrimError(
            f"level hover needs |Omega| = {w:.1f} rad/s on every rotor but omega_max = "
            f"{P.omega_max:.1f} rad/s (m g = {P.m * P.g:.4g} N, thrust-to-weight "
            f"{P.thrust_to_weight:.3g})"
        )
    u = np.array([w, -w, w, -w, 0.0, 0.0, 0.0, 0.0])
    x = np.zeros(N_STATES)
    x[PSI] = psi
    residual = float(np.max(np.abs(dynamics(x, u, P))))
    if residual > RESIDUAL_TOL:  # only for absurd parameter magnitudes
        raise TrimError(f"level hover residual {residual:.3g} exceeds {RESIDUAL_TOL:g}")
    T = P.kp * w * w
    value = 4.0 * T * T if objective is Objective.MIN_THRUST else 0.0
    return OperatingPoint(
        x=x, u=u, residual=residual, objective=objective, objective_value=value,
        status=TrimStatus.CONVERGED, message="level hover, closed form sqrt(m g / (4 kp))",
        attitude=(0.0, 0.0, psi), velocity=(0.0, 0.0, 0.0),
    )


def _contains(intervals, x: float) -> bool:
    return any(lo <= x <= hi for lo, hi in intervals)


def _bisect(feasible: Callable[[float], bool], lo: float, hi: float) -> float:
    """Smallest value in ``[lo, hi]`` with ``feasible`` true, to rounding; ``feasible(hi)`` holds.

    ``feasible`` is monotone (the limits' sets are nested), so bisection finds the bound.
    """
    if feasible(lo):
        return lo
    while True:
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            return hi
        if feasible(mid):
            hi = mid
        else:
            lo = mid


def _solve_pair(feas, f, Zi, Zj, A, Tm, objective) -> float:
    """Optimal ``x = X_i`` (``X_j = x - f``) of a pair whose feasible set ``feas`` is not empty."""
    if objective is Objective.MIN_THRUST:
        x = 0.5 * f  # least norm; else the nearest feasible point (the cost is |x - f/2|-monotone)
        return x if _contains(feas, x) else nearest(feas, x)
    if Zi > 0.0 and Zj > 0.0:  # equal tilts atan(|f| / (Zi + Zj)) minimise the larger one
        x = Zi * f / (Zi + Zj)
        if _contains(feas, x):
            return x
    # Smallest tilt bound that still admits a solution, then the least thrust at that bound.
    a = _bisect(lambda a: bool(pair_set(f, Zi, Zj, limits(a, Tm))), 0.0, A)
    return nearest(pair_set(f, Zi, Zj, limits(a, Tm)), 0.5 * f)


def _pair_failure(i, j, f, Zi, Zj, P: VehicleParams, Tmax: float) -> str:
    """One clause saying which limit stops the pair (i, j) and by how much."""
    rotors = f"rotors {i + 1} and {j + 1}"
    amax = math.degrees(P.alpha_max)
    below = [k + 1 for k, z in ((i, Zi), (j, Zj)) if z < 0.0]
    if below and P.alpha_max <= _HALF_PI:
        k = below[0]
        z = Zi if k == i + 1 else Zj
        return (f"rotor {k} must tilt more than 90 deg (the force and moment balance fixes its "
                f"thrust component along z_B at {z:.3g} N) but alpha_max = {amax:.1f} deg")
    a_free = _bisect(lambda a: bool(pair_set(f, Zi, Zj, limits(a, math.inf))), 0.0, math.pi)
    if a_free > P.alpha_max:
        return f"{rotors} need a tilt of {math.degrees(a_free):.1f} deg but alpha_max = {amax:.1f} deg"
    t_hi = max(math.hypot(0.5 * f, Zi), math.hypot(0.5 * f, Zj))
    t_free = _bisect(lambda t: bool(pair_set(f, Zi, Zj, limits(math.pi, t))), 0.0, t_hi)
    if t_free > Tmax:
        return (f"{rotors} need |Omega| = {math.sqrt(t_free / P.kp):.6g} rad/s but "
                f"omega_max = {P.omega_max:.1f} rad/s")
    a_lim = _bisect(lambda a: bool(pair_set(f, Zi, Zj, limits(a, Tmax))), 0.0, math.pi)
    return (f"{rotors} need a tilt of {math.degrees(a_lim):.1f} deg to stay within omega_max = "
            f"{P.omega_max:.1f} rad/s but alpha_max = {amax:.1f} deg")


def _polish(x: np.ndarray, u: np.ndarray, target: np.ndarray, P: VehicleParams, steps: int = 3):
    """Newton steps in ``(X, Z)`` on the nonlinear model until the residual is within tolerance.

    With zero rates ``v̇ = F / m`` and ``J ω̇ = M``, so the residual gives the wrench error, and
    the wrench is linear in ``(X, Z)``: one step of the closed-form pseudo-inverse removes it.
    """
    c = P.b / P.kp
    for n in range(steps + 1):
        r = dynamics(x, u, P) - target
        residual = float(np.max(np.abs(r)))
        if residual <= RESIDUAL_TOL:
            return u, residual, n
        if n == steps:
            break
        T = P.kp * u[OMEGA] ** 2
        X = T * np.sin(u[ALPHA])
        Z = T * np.cos(u[ALPHA])
        dF = -P.m * r[VELOCITY]
        p_dot, q_dot, r_dot = r[RATES]
        dM = (-P.Jxx * p_dot, -P.Jyy * q_dot, -P.Jzz * r_dot)
        dX, dZ = least_norm(dF, dM, c, P.l)
        u = np.array(inputs(X + dX, Z + dZ, P)[0])
    raise TrimError(f"trim residual {residual:.3g} exceeds {RESIDUAL_TOL:g} after {steps} Newton steps")


def _result(x, u, residual, objective, steps, att, vel, P) -> OperatingPoint:
    ul = u.tolist()
    Omega, alpha = ul[OMEGA], ul[ALPHA]
    if objective is Objective.MIN_THRUST:
        value = sum((P.kp * w * w) ** 2 for w in Omega)
    else:
        value = max(map(abs, alpha))
    active = [f"alpha{k + 1}" for k in range(4) if abs(alpha[k]) >= P.alpha_max * (1.0 - 1e-9)]
    active += [f"Omega{k + 1}" for k in range(4) if abs(Omega[k]) >= P.omega_max * (1.0 - 1e-9)]
    if active:
        status = TrimStatus.AT_LIMIT
        message = f"{objective.value} optimum with active limits: {', '.join(active)}"
    else:
        status = TrimStatus.CONVERGED
        message = f"{objective.value} optimum in closed form, no limit active"
    if steps:
        message += f"; polished with {steps} Newton step{'s' if steps > 1 else ''}"
    return OperatingPoint(
        x=x, u=u, residual=residual, objective=objective, objective_value=value,
        status=status, message=message, attitude=att, velocity=vel,
    )
