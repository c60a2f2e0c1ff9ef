"""Exact control allocation through the virtual inputs; :func:`allocate` also dispatches to the
incremental methods of :mod:`tiltquad.control.allocators` (``u_now``, ``dt``, ``method``).

Allocation
----------
In the *virtual inputs* ``X_i = kp Ω_i² sin α_i`` and ``Z_i = kp Ω_i² cos α_i`` (N) the part of
the body wrench that does not depend on the body's motion — thrust force (eq. 3), thrust moment
(eq. 7) and rotor drag moment (eq. 15), i.e. ``model.thrust_force + model.thrust_moment +
model.rotor_drag_moment`` — is exactly linear (derivation in :mod:`tiltquad.trim`). With
``c = b / kp`` (m) and the spin signs ``s = (+1, -1, +1, -1)`` fixed:

    F_x = X1 - X3            M_x = l (Z2 - Z4) - c (X1 - X3)
    F_y = X2 - X4            M_y = l (Z3 - Z1) + c (X2 - X4)
    F_z = Z1 + Z2 + Z3 + Z4  M_z = -c (Z1 - Z2 + Z3 - Z4)

The gyroscopic moment, drag and weight are *not* allocated: the controller compensates them.
For ``b > 0`` the 6×8 map has rank 6 and its structure gives everything in closed form:

* the four ``Z_i`` are fixed by ``(F_z, M_x + c F_x, M_y - c F_y, M_z)`` (a tilt along the arm
  adds no moment about the CG);
* the differences ``X1 - X3 = F_x`` and ``X2 - X4 = F_y`` are fixed;
* the 2-D nullspace is the pair of *squeeze* modes ``X1 + X3`` and ``X2 + X4`` (opposite rotors
  tilting against each other), one free scalar per opposite pair (1, 3) and (2, 4).

**Weighted least squares.** ``weights`` ``w`` (8,), positive, for ``X1..X4, Z1..Z4`` (default
all 1) define the cost ``Σ w_k v_k²`` over the virtual inputs ``v = (X, Z)``. Its minimiser on
the map is, pair by pair, ``X_i = w_j f / (w_i + w_j)``, ``X_j = X_i - f`` (``f = F_x`` or
``F_y``; equal weights give the least-norm split ``±f/2``, the same point as
``trim(objective="min-thrust")``). The ``Z`` weights matter only when ``b = 0``.

**Limits.** Per rotor ``T_i = hypot(X_i, Z_i) <= Tmax = kp omega_max²`` and
``|α_i| = |atan2(X_i, Z_i)| <= alpha_max``; the spin signs (rotors 1, 3 ``Ω >= 0``, 2, 4
``Ω <= 0``) hold by construction, ``Ω_i = s_i sqrt(T_i / kp)`` (a rotor reaches the spin limit
when it stops). For the fixed ``Z_i`` each limit leaves a union of at most two intervals of
``X_i``, so each pair's feasible squeeze is a union of intervals, computed exactly; the cost is
a 1-D convex quadratic there, so the constrained optimum is the feasible point nearest the
unconstrained one. When that set is not empty for both pairs the request is met *exactly*
(``saturated`` false) — possibly with limits active, which ``active_limits`` reports.
Finally ``Ω_i = s_i sqrt(hypot(X_i, Z_i) / kp)``, ``α_i = atan2(X_i, Z_i)``. No iteration,
no optimiser: about 20 µs per call (saturated: ~0.1 ms, the level-4 bisection).

**Saturation (infeasible requests).** Otherwise the wrench is reduced by *priority*, each level
as little as possible while every higher level is kept (a deterministic, documented choice):

1. roll and pitch moment ``(M_x, M_y)`` — scaled by ``s_rp`` in [0, 1] (direction kept): the
   attitude is what keeps the vehicle flyable;
2. vertical body force ``F_z`` — clipped into the interval in which level 1 is feasible (it
   may be *raised*: a roll or pitch moment needs thrust on the rotors that push);
3. yaw moment ``M_z`` — scaled by ``s_yaw``: the yaw authority ``c`` is 1/10 of the arm, so a
   yaw demand is costly and must neither starve roll and pitch nor make the vehicle climb or
   sink;
4. horizontal body force ``(F_x, F_y)`` — scaled by ``s_h`` (direction kept), the lowest
   priority: the attitude stays under control and only the translation slows down.

Levels 1–3 use the rotor limits ``0 <= Z_i <= Tmax`` with the tilts at zero (linear bounds,
closed form); level 4 bisects ``s_h`` on the exact limits (for ``alpha_max <= 90°`` the
attainable set is convex, so this is the largest feasible scale; for ``alpha_max > 90°`` it is
a feasible one). ``message`` gives the scales and the clip; ``force``/``moment`` are the
achieved values, evaluated on the nonlinear model functions.

Degenerate cases
----------------
* ``Z_i < 0`` would need ``|α_i| > 90°`` (thrust pointing below the rotor plane): infeasible
  with the default ``alpha_max = 90°``. This, not thrust, bounds a hovering pure pitch or roll
  at ``tan θ = l / (2c)`` (79.34° on the default vehicle): the drag torque of the tilted pair,
  ``c F_x``, is balanced by a thrust difference ``Z2 - Z4`` of the other pair until one of its
  ``Z`` reaches zero.
* Squeeze nullspace: ``X1 + X3`` and ``X2 + X4`` change no wrench component; the weights choose
  them (equal weights: least thrust, equal and opposite tilts of a pair), the limits may move
  them (e.g. a rotor with little ``Z`` cannot take half of a large ``F_x`` within
  ``alpha_max < 90°``, so its partner takes more).
* ``b = 0``: no yaw moment exists (rank 5): ``M_z`` is not produced (``saturated`` is set when
  it was requested) and the nullspace is 3-D, the extra direction being ``(Z1 + Z3) -
  (Z2 + Z4)``. Its weighted least-squares value (equal weights: ``Z1 + Z3 = Z2 + Z4``, the limit
  ``b → 0⁺`` of the rank-6 solution) is used, moved just enough to keep every ``Z_i`` in
  ``[0, Tmax]`` when that is possible.
* A rotor with zero thrust has an undefined tilt: it gets ``idle_alpha`` (default 0; the
  controller passes its previous tilt so that the servo does not move needlessly).
"""


from __future__ import annotations

import math
from dataclasses import dataclass, fields as dataclass_fields
from functools import cached_property

import numpy as np

from ..._choice import Choice
from ..._virtual import inputs, limits, nearest, pair_set, z_of
from ..._check import instance, integer, positive, real_array, real_number, real_vector, spin_signs
from ...errors import InputError, shown
from ...model import rotor_drag_moment, thrust_force, thrust_moment
from ...params import VehicleParams
from ...actuators import ActuatorModel, Actuators
from ...state import ALPHA, OMEGA
from .. import allocators as _inc
from ..allocators import Method, Priority

__all__ = ["Limit", "AllocationStatus", "Method", "Priority", "Allocation", "allocate"]

_HALF_PI = 0.5 * math.pi
# Opposite rotor pairs (0-based): rotors 1 and 3 tilt along x_B, rotors 2 and 4 along y_B.
_PAIRS = ((0, 2), (1, 3))
# Relative tolerance (of Tmax) under which a Z at a bound counts as on it (rounding only).
_TOL = 1e-13
# Relative closeness to a limit reported as "active".
_ACTIVE = 1e-9


class Limit(Choice):
    """An actuator limit a rotor sits on after allocation."""

    __label__ = "actuator limit"

    #: ``|Ω_i| = omega_max`` (thrust ``kp omega_max²``).
    OMEGA_MAX = "omega_max"
    #: ``|α_i| = alpha_max``.
    ALPHA_MAX = "alpha_max"
    #: ``Ω_i = 0``: the rotor is stopped and its spin sign forbids reversing it.
    STOPPED = "stopped (spin sign)"
    #: The rotor speed is as far as the motor lag lets it move in ``dt`` (incremental methods).
    OMEGA_REACH = "rotor speed reach in dt"
    #: The tilt is as far as the servo (rate limit, lag) moves in ``dt`` (incremental methods).
    TILT_REACH = "tilt reach in dt"


_LIMIT_NAMES = {"omega_max": Limit.OMEGA_MAX, "alpha_max": Limit.ALPHA_MAX, "stopped": Limit.STOPPED,
                "omega_reach": Limit.OMEGA_REACH, "tilt_reach": Limit.TILT_REACH}


class AllocationStatus(Choice):
    """Outcome of :func:`allocate`."""

    __label__ = "allocation status"
    EXACT = "exact"                        #: the request is met (on the nonlinear model)
    SATURATED = "saturated"                #: the request is out of reach: see ``unallocated``
    ITERATION_LIMIT = "iteration limit"    #: an incremental method stopped at its iteration bound


@dataclass(frozen=True, kw_only=True, eq=False)
class Allocation:
    """Result of :func:`allocate`.

    Attributes
    ----------
    u : ndarray (8,)
        ``Ω1..Ω4`` (signed, rad/s) and ``α1..α4`` (rad), within every limit; read-only.
    X, Z : ndarray (4,)
        Virtual inputs ``kp Ω_i² sin α_i`` and ``kp Ω_i² cos α_i``, N; read-only.
    force_requested, moment_requested : ndarray (3,)
        The request, body frame, N and N m; read-only.
    saturated : bool
        True when the request could not be met (reduced by priority, see the module docstring).
    active_limits : tuple of 4 tuples of Limit
        Per rotor, the limits it sits on (may be non-empty when ``saturated`` is false).
    message : str
        One human-readable line: exact, or which priority levels were reduced and how much.
    params : VehicleParams
        The vehicle the allocation is for.
    method : Method
        The method that produced it (``exact`` by default).
    iterations : int
        Linearisations (incremental methods; 0 for ``exact``).
    status : AllocationStatus
        ``exact``, ``saturated`` (``saturated`` true) or ``iteration limit``.
    tilt_reaction : ndarray (3,)
        The planned tilt reaction moment ``G (α - α_now)``, N m, that ``wls`` with
        ``tilt_reaction=True`` counts toward the requested moment (:mod:`tiltquad.control.
        allocators`); zeros otherwise; read-only.

    ``wrench`` (6,) is ``(force, moment)``; ``unallocated`` (6,) the request minus it and minus
    ``tilt_reaction`` (never silent: non-zero exactly when the request was not met). ``force`` and ``moment`` (the achieved values) are evaluated on first access on the
    nonlinear model functions, so that :func:`allocate` stays cheap inside a control loop.
    """

    u: np.ndarray
    X: np.ndarray
    Z: np.ndarray
    force_requested: np.ndarray
    moment_requested: np.ndarray
    saturated: bool
    active_limits: tuple[tuple[Limit, ...], ...]
    message: str
    params: VehicleParams
    method: Method = Method.EXACT
    iterations: int = 0
    status: AllocationStatus | None = None
    tilt_reaction: np.ndarray = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.status is None:
            object.__setattr__(self, "status", AllocationStatus.SATURATED if self.saturated else AllocationStatus.EXACT)
        for name, size in (("u", 8), ("X", 4), ("Z", 4), ("force_requested", 3), ("moment_requested", 3),
                           ("tilt_reaction", 3)):
            a = np.array(real_array(getattr(self, name), f"Allocation.{name}", size, finite=False))
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @classmethod
    def _computed(cls, **fields) -> "Allocation":
        """An Allocation of values :func:`allocate` computed itself (every field given; the arrays
        float64 of their sizes, made for this result and shared with no caller): the arrays frozen
        in place (a view copied first, so that no writeable base lies behind it), the checks of
        ``__post_init__`` skipped (with its copies they cost ~15 µs of a ~100 µs call inside a
        control loop)."""
        a = object.__new__(cls)
        for name in _FIELDS:
            v = fields[name]
            if name in _ARRAYS:
                if v.base is not None:
                    v = v.copy()
                v.setflags(write=False)
            object.__setattr__(a, name, v)
        return a

    def _summary(self) -> list[tuple[str, str]]:
        from ..._display import num

        return [("method", self.method.value), ("status", self.status.value), ("iterations", str(self.iterations)),
                ("max |unallocated|", num(float(np.max(np.abs(self.unallocated))), 3)),
                ("Omega", "(" + ", ".join(num(float(v), 4) for v in self.u[OMEGA]) + ") rad/s"),
                ("alpha", "(" + ", ".join(num(float(np.degrees(v)), 3) for v in self.u[ALPHA]) + ") deg")]

    def __repr__(self) -> str:
        from ..._display import summary_repr
        return summary_repr(self)

    def _repr_html_(self) -> str:
        from ..._display import summary_html
        return summary_html(self)

    @cached_property
    def force(self) -> np.ndarray:
        """Achieved thrust force, body frame, N (3,): ``model.thrust_force(Ω, α)``."""
        a = thrust_force(self.u[OMEGA], self.u[ALPHA], self.params)
        a.setflags(write=False)
        return a

    @cached_property
    def moment(self) -> np.ndarray:
        """Achieved ``model.thrust_moment + model.rotor_drag_moment``, body frame, N m (3,)."""
        a = (thrust_moment(self.u[OMEGA], self.u[ALPHA], self.params)
             + rotor_drag_moment(self.u[OMEGA], self.u[ALPHA], self.params))
        a.setflags(write=False)
        return a

    @cached_property
    def wrench(self) -> np.ndarray:
        """Achieved ``(force, moment)`` (6,), N and N m, on the nonlinear model."""
        a = np.concatenate([self.force, self.moment])
        a.setflags(write=False)
        return a

    @cached_property
    def unallocated(self) -> np.ndarray:
        """Requested minus achieved wrench (6,), N and N m (the achieved moment with ``tilt_reaction``)."""
        a = np.concatenate([self.force_requested, self.moment_requested - self.tilt_reaction]) - self.wrench
        a.setflags(write=False)
        return a

    @property
    def Omega(self) -> np.ndarray:
        """Signed rotor speeds, rad/s (4,)."""
        return self.u[OMEGA]

    @property
    def alpha(self) -> np.ndarray:
        """Tilts, rad (4,)."""
        return self.u[ALPHA]


_FIELDS = tuple(f.name for f in dataclass_fields(Allocation))
_ARRAYS = frozenset(("u", "X", "Z", "force_requested", "moment_requested", "tilt_reaction"))


# ---------------------------------------------------------------------------------- allocate
def allocate(force, moment, params: VehicleParams, *, weights=None, idle_alpha=None, u_now=None,
             dt=None, method=None, priority="weighted", actuators=None,
             max_iterations: int | None = None, backend: str = "python", tilt_reaction: bool = False) -> Allocation:
    """Rotor speeds and tilts producing a body force and moment, within the actuator limits.

    Parameters
    ----------
    force : array (3,)
        Desired thrust force, body frame, N (what ``model.thrust_force`` returns).
    moment : array (3,)
        Desired ``model.thrust_moment + model.rotor_drag_moment``, body frame, N m. The
        gyroscopic moment is not part of it.
    params : VehicleParams
    weights : array (8,), optional
        Positive weights of ``X1..X4, Z1..Z4`` in the least-squares cost (default all 1).
    idle_alpha : array (4,), optional
        Tilts, rad, given to rotors with zero thrust (their tilt is undefined); default 0; clipped to
        ``±alpha_max`` (the allocation controller passes the previous tilts, which a servo's
        overshoot may carry past it).
    u_now : array (8,), optional
        The actual inputs now (rad/s, rad): the linearisation point of the incremental methods.
        Each speed has its rotor's spin sign (``SPIN_SIGNS``) or is 0; one above the actuators'
        ``omega_max`` is read as ``omega_max`` (no actual speed exceeds it). A tilt may lie past
        ``alpha_max`` (a servo's overshoot): the step starts from it.
    dt : float, optional
        Time, s, the incremental methods may use to move the actuators (servo rate and lag,
        motor lag); ``None``: only the angle and speed limits bound them.
    method : Method or str, optional
        ``"exact"`` (default without ``u_now``), ``"wls"`` (default with it), ``"pinv-clip"``,
        ``"sequential-desaturation"``: see :mod:`tiltquad.control.allocators`. Only ``exact``
        uses ``weights`` and ``idle_alpha``.
    priority : Priority or str
        ``"weighted"`` or ``"strict"`` (``wls``: moments, then vertical force, then lateral force,
        each level exactly in the nullspace of the previous; :mod:`.strict`).
    actuators : Actuators, optional
        The actuator dynamics behind the reach in ``dt`` (``tau_up``, ``tau_down``,
        ``tau_servo``, ``tilt_rate_max``); default ``Actuators.realistic(params)``.
    max_iterations : int, optional
        Bound on the linearisations of the incremental methods (1 to 10000); default 8 with a
        ``dt`` (a step the actuators make in ``dt``), 30 without (a step across the whole range:
        from hover, 5 % of reachable demands need more than 8). ``priority="strict"``: the bound of
        each of its solves; where the moments or the vertical force stay unmet it solves three
        more stages (:func:`~tiltquad.control.allocation.strict.solve_strict`), so ``iterations``
        can reach ``4 max_iterations``. ``wls`` without ``dt``: where the end leaves the demand
        unmet, a second solve starts from the exact allocation's inputs (the whole range is not
        convex), and ``iterations`` counts both.
    backend : {"python", "c"}
        ``"c"``: the weighted ``wls`` with a ``dt`` runs in C (:mod:`tiltquad.compiled.c_alloc`,
        the twin of the Python solver: same iterates up to rounding, see there; built on first use, ~8 s;
        Python where no compiler works, with the loader's warning). Other methods, ``strict``
        and ``dt=None`` stay in Python.
    tilt_reaction : bool
        ``wls`` with ``dt`` only, Python: count the tilt reaction moment of the planned step,
        ``-J_M Σ Ω_i (α_i - α_i,now)/dt ∂n_i/∂α_i`` (its period average under the full model),
        toward the requested moment (:mod:`tiltquad.control.allocators`, "Planned tilt
        reaction"); the result's ``tilt_reaction``.

    Returns
    -------
    Allocation
        ``exact``: exact when feasible; otherwise reduced by priority (roll/pitch moment kept
        first, then vertical force, then yaw moment, then horizontal force), ``saturated`` set
        (module docstring). Incremental methods: the inputs the actuators are to reach within
        ``dt``; ``saturated`` when ``unallocated`` is not zero (1e-9 relative).

    Raises
    ------
    InputError
        Malformed ``force``, ``moment``, ``weights`` or ``idle_alpha``; ``params`` not a
        :class:`VehicleParams`; an option of another method (``weights``/``idle_alpha`` with an
        incremental method; ``u_now``, ``dt``, ``actuators``, ``max_iterations`` or ``priority=
        "strict"`` with ``"exact"``).
    """
    instance(params, VehicleParams, "params")
    fx, fy, fz = real_vector(force, "force", 3)
    mx, my, mz = real_vector(moment, "moment", 3)
    method = Method.EXACT if method is None and u_now is None else Method("wls" if method is None else method)
    if method is not Method.EXACT:
        if weights is not None or idle_alpha is not None:
            given = " and ".join(n for n, v in (("weights", weights), ("idle_alpha", idle_alpha)) if v is not None)
            raise InputError(f"{given}: options of method 'exact' only (method {method.value!r})")
        return _incremental(method, (fx, fy, fz, mx, my, mz), params, u_now, dt, priority, actuators,
                            max_iterations, backend, tilt_reaction)
    if not isinstance(tilt_reaction, (bool, np.bool_)) or tilt_reaction:
        raise InputError(f"tilt_reaction = {shown(tilt_reaction)}: only method 'wls' with u_now and dt plans the "
                         "tilt reaction")
    if backend not in ("python", "c"):
        raise InputError(f"backend = {shown(backend)}: must be 'python' or 'c'")
    given = [n for n, v in (("u_now", u_now), ("dt", dt), ("actuators", actuators), ("max_iterations", max_iterations))
             if v is not None]
    if given:
        raise InputError(f"{', '.join(given)}: options of the incremental methods, not of method 'exact'")
    if Priority(priority) is not Priority.WEIGHTED:
        raise InputError("priority 'strict' is an option of method 'wls'; 'exact' reduces by its own fixed order")
    w = _DEFAULT_WEIGHTS if weights is None else check_weights(weights)
    idle = (0.0, 0.0, 0.0, 0.0) if idle_alpha is None else real_vector(idle_alpha, "idle_alpha", 4)
    P = params
    c, l = P.b / P.kp, P.l
    Tm = P.kp * P.omega_max * P.omega_max
    A = P.alpha_max
    tol = _TOL * Tm
    lim = limits(A, Tm, tol)

    Z = z_of(fx, fy, fz, mx, my, mz, c, l, w, Tm)
    sets = _feasible(fx, fy, Z, lim)
    yaw_missing = c == 0.0 and mz != 0.0
    if sets is not None:
        f = (fx, fy)
        notes = []
    else:
        f, Z, sets, notes = _prioritized(fx, fy, fz, mx, my, mz, c, l, w, lim)
    if yaw_missing:
        notes.append(f"yaw moment {mz:.4g} N m not available (b = 0)")
    X = [0.0] * 4
    for (i, j), fp, feas in zip(_PAIRS, f, sets):
        x = nearest(feas, w[j] * fp / (w[i] + w[j]))
        X[i], X[j] = x, x - fp
    Z = [0.0 if -tol <= z < 0.0 else z for z in Z]  # rounding at the Z = 0 bound
    u, T = inputs(X, Z, P, idle)
    active = _active(u, T, Tm, A)
    if notes:
        message = "saturated: " + "; ".join(notes)
    else:
        message = "exact"
    if any(active):
        message += "; active limits: " + ", ".join(
            f"rotor {k + 1} {lim_.value}" for k, a in enumerate(active) for lim_ in a)
    return Allocation(
        u=u, X=X, Z=Z, force_requested=(fx, fy, fz), moment_requested=(mx, my, mz),
        saturated=bool(notes), active_limits=active, message=message, params=P,
    )


_DEFAULT_WEIGHTS = (1.0,) * 8


def _incremental(method, w, P, u_now, dt, priority, act, max_iterations, backend="python",
                 tilt_reaction=False) -> Allocation:
    """:func:`allocate` for the methods of :mod:`tiltquad.control.allocators`."""
    if u_now is None:
        raise InputError(f"method {method.value!r} needs u_now (the actual inputs)")
    u_now = real_vector(u_now, "u_now", 8)
    if dt is not None:
        dt = positive(real_number(dt, "dt"), "dt")
    if act is None:
        act = _inc.default_actuators(P)
    elif not isinstance(act, Actuators) or act.kind is not ActuatorModel.REALISTIC:
        raise InputError(f"actuators = {shown(act)}: must be a realistic Actuators (its lags bound the step)")
    plan = _inc.planning_params(P, act)  # the actuators' omega_max and alpha_max
    # actual speeds turn each rotor its own way (reversed ones read as reachable)
    spin_signs(u_now[:4], "u_now", tol=1e-9 * plan.omega_max, what="an actual speed of the other sign cannot be")
    max_iterations = ((8 if dt is not None else 30) if max_iterations is None
                      else integer(max_iterations, "max_iterations", minimum=1, maximum=10_000))
    priority = Priority(priority)
    if priority is not Priority.WEIGHTED and method is not Method.WLS:
        raise InputError(f"priority = {priority.value!r}: only method 'wls' solves the levels in order "
                         f"({method.value!r} is a baseline with its own fixed order)")
    if backend not in ("python", "c"):
        raise InputError(f"backend = {shown(backend)}: must be 'python' or 'c'")
    if not isinstance(tilt_reaction, (bool, np.bool_)):
        raise InputError(f"tilt_reaction = {shown(tilt_reaction)}: must be True or False")
    if tilt_reaction and (method is not Method.WLS or dt is None or backend != "python"):
        raise InputError(f"tilt_reaction=True needs method 'wls', a dt and backend 'python' (got {method.value!r}, "
                         f"dt = {shown(dt)}, backend {backend!r})")
    in_c = backend == "c" and method is Method.WLS and priority is Priority.WEIGHTED and dt is not None
    w_des = np.array(w, dtype=float)
    u, its, converged, names, w_got, X, Z, m_re = _inc.allocate_incremental(
        method, w_des, u_now, plan, dt, priority, act, max_iterations, "c" if in_c else "python", bool(tilt_reaction))
    active = tuple(tuple(_LIMIT_NAMES[n] for n in r) for r in names)
    # the model's value to rounding; ``Allocation.unallocated`` evaluates the model
    got = w_got.tolist()
    if tilt_reaction:
        got[3:] = [g + r for g, r in zip(got[3:], m_re.tolist())]
    miss = [r - g for r, g in zip(w, got)]
    scale = 1e-9 * max(P.m * P.g, abs(w[0]), abs(w[1]), abs(w[2]))
    saturated = max(abs(v) for v in miss[:3]) > scale or max(abs(v) for v in miss[3:]) > scale * P.l
    status = (AllocationStatus.SATURATED if saturated else AllocationStatus.EXACT) if converged \
        else AllocationStatus.ITERATION_LIMIT
    message = f"{method.value}: {status.value}, {its} linearisations"
    if saturated:
        message += ", unallocated " + ", ".join(f"{v:.3g}" for v in miss)
    if any(active):
        message += "; active limits: " + ", ".join(
            f"rotor {k + 1} {lim_.value}" for k, r in enumerate(active) for lim_ in r)
    return Allocation._computed(u=u, X=X, Z=Z, force_requested=w_des[:3], moment_requested=w_des[3:],
                                saturated=saturated, active_limits=active, message=message, params=P, method=method,
                                iterations=its, status=status, tilt_reaction=m_re)


def check_weights(weights) -> tuple[float, ...]:
    w = tuple(real_vector(weights, "weights", 8))
    if not all(v > 0.0 for v in w):
        raise InputError(f"weights = {list(w)!r}: must all be > 0 (X1..X4, Z1..Z4)")
    return w


def _feasible(fx, fy, Z, lim):
    """Both pairs' feasible squeeze sets, or None when one is empty."""
    s13 = pair_set(fx, Z[0], Z[2], lim)
    if not s13:
        return None
    s24 = pair_set(fy, Z[1], Z[3], lim)
    if not s24:
        return None
    return s13, s24


def _max_scale(a, m, Tm: float) -> float:
    """Largest ``s`` in [0, 1] such that some ``F_z`` puts every ``a_i F_z + s m_i`` in [0, Tm].

    Such an ``F_z`` exists iff ``max_i(-s m_i / a_i) <= min_j((Tm - s m_j) / a_j)``, i.e.
    ``s (a_i m_j - a_j m_i) <= a_i Tm`` for all ``i ≠ j`` (``a_i > 0``): closed form.
    """
    s = 1.0
    for i in range(4):
        for j in range(4):
            if i != j:
                den = a[i] * m[j] - a[j] * m[i]
                if den > 0.0:
                    s = min(s, a[i] * Tm / den)
    return s


def _prioritized(fx, fy, fz, mx, my, mz, c, l, w, lim):
    """The saturated path: reduce the request level by level (module docstring)."""
    Tm = lim[2]
    a = z_of(0.0, 0.0, 1.0, 0.0, 0.0, 0.0, c, l, w)
    m_rp = z_of(0.0, 0.0, 0.0, mx, my, 0.0, c, l, w)
    m_yaw = z_of(0.0, 0.0, 0.0, 0.0, 0.0, mz, c, l, w) if c > 0.0 else (0.0,) * 4
    s_rp = _max_scale(a, m_rp, Tm)
    k = tuple(s_rp * v for v in m_rp)
    lo = max(-kv / av for kv, av in zip(k, a))
    hi = min((Tm - kv) / av for kv, av in zip(k, a))
    fz2 = min(max(fz, lo), hi)
    # Yaw last among the Z levels: with F_z fixed each Z_i is linear in the yaw scale.
    s_yaw = 1.0
    for av, kv, mv in zip(a, k, m_yaw):
        z0 = av * fz2 + kv
        if mv > 0.0:
            s_yaw = min(s_yaw, max(Tm - z0, 0.0) / mv)
        elif mv < 0.0:
            s_yaw = min(s_yaw, max(z0, 0.0) / -mv)
    mx2, my2, mz2 = s_rp * mx, s_rp * my, s_yaw * mz

    def at(s):
        Z = z_of(s * fx, s * fy, fz2, mx2, my2, mz2, c, l, w)
        return Z, _feasible(s * fx, s * fy, Z, lim)

    Z, sets = at(1.0)
    s_h = 1.0
    if sets is None:
        lo_s, hi_s = 0.0, 1.0
        Z, sets = at(0.0)
        while hi_s - lo_s > 1e-12:
            mid = 0.5 * (lo_s + hi_s)
            Zm, sm = at(mid)
            if sm is None:
                hi_s = mid
            else:
                lo_s, Z, sets = mid, Zm, sm
        s_h = lo_s
        if sets is None:  # defensive: rounding defeated the bounds; stop every tilt
            Z = tuple(min(max(z, 0.0), Tm) for z in Z)
            sets, s_h = ([(0.0, 0.0)], [(0.0, 0.0)]), 0.0
    notes = []
    if s_rp < 1.0:
        notes.append(f"roll/pitch moment scaled by {s_rp:.4g}")
    if c > 0.0 and s_yaw < 1.0:
        notes.append(f"yaw moment scaled by {s_yaw:.4g}")
    if fz2 != fz:
        notes.append(f"vertical force {fz:.4g} N clipped to {fz2:.4g} N")
    if s_h < 1.0:
        notes.append(f"horizontal force scaled by {s_h:.4g}")
    return (s_h * fx, s_h * fy), Z, sets, notes


def _active(u, T, Tm: float, A: float) -> tuple[tuple[Limit, ...], ...]:
    """Per rotor, the limits it sits on (thrusts ``T`` N, tilts ``u[4:8]`` rad)."""
    active = []
    for k in range(4):
        act = []
        if T[k] > 0.0:
            if T[k] >= Tm * (1.0 - _ACTIVE):
                act.append(Limit.OMEGA_MAX)
            if abs(u[4 + k]) >= A * (1.0 - _ACTIVE):
                act.append(Limit.ALPHA_MAX)
        if T[k] <= _TOL * Tm:
            act.append(Limit.STOPPED)
        active.append(tuple(act))
    return tuple(active)
