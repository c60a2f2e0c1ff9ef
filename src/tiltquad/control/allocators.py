"""Incremental allocation within the actuators' limits: angle, speed, servo rate and motor lag.

:func:`tiltquad.control.allocation.allocate` dispatches here for every method but ``"exact"``.

Variables
---------
Per rotor the normalised thrust ``τ_i = Ω_i² / omega_max²`` (in [0, 1]) and the tilt ``α_i``:
``y = (τ1..τ4, α1..α4)``. In ``y`` every actuator limit is a box, and the allocated wrench (thrust
force, thrust moment and rotor drag moment, the part :func:`allocate` allocates) is
``w(y) = V v(y)`` with ``v = Tm (τ sin α, τ cos α)`` the virtual inputs (``Tm = kp omega_max²``)
and ``V`` the constant 6×8 map of :mod:`tiltquad.control.allocation`: smooth, with the Jacobian
``B(y) = V ∂v/∂y`` in closed form.

The box (:func:`reach_box`) is the angle and speed limits and, when ``dt`` is given, what the
actuators reach from ``u_now`` within ``dt`` (commands at the limits):

* rotor speed, first order (``tau_up`` / ``tau_down``):
  ``|Ω_now| e^{-dt/tau_down} <= |Ω| <= omega_max - (omega_max - |Ω_now|) e^{-dt/tau_up}``;
* tilt, first order ``tau_servo`` with the rate limit ``tilt_rate_max``: the closed-form
  response to a constant command ``±alpha_max`` (:func:`servo_response`);

the time constants and the rate from an :class:`~tiltquad.actuators.Actuators` (the
``tiltquad.actuators`` dynamics, ``realistic``).

Methods
-------
``wls``
    Sequential QP: linearise at the current iterate, minimise
    ``|S (w(y_k) + B_k (y - y_k) - w_des)|² + γ |y - y_ref|² + μ |y - y_k|²`` over the box by a primal active-set
    method (Härkegård 2002, the WLS of aircraft allocation: at most 8 variables, bounds only),
    accept the step (or its half or quarter) only if it lowers the *nonlinear* cost, else damp
    and solve again, re-linearise;
    at most ``max_iterations`` linearisations. It stops when the demand is met (to the rounding
    floor), when an undamped step stalls, or out of reach: the linearisation held (the model gave
    the predicted error to 1e-7) and neither the damping nor the pull held the step short (their
    cost at most 1e-3 of the error). ``S`` = the priority weights over the wrench
    scales, ``y_ref`` = the least-norm virtual inputs of the demand (the minimum-thrust
    split), ``γ`` = :data:`REGULARISATION`, ``μ`` = :data:`PROXIMAL`.
``pinv-clip``
    ``y ← clip(y + B⁺ (w_des - w(y)))``, re-linearised the same number of times (so that inside
    the limits it converges to the exact answer, like ``wls``).
``sequential-desaturation``
    PX4's ``ControlAllocationSequentialDesaturation``, from its published description: the
    pseudo-inverse step, then, axis by axis from the lowest priority (lateral force, vertical
    force, yaw, roll, pitch), the actuators are moved along that axis' pseudo-inverse column by
    the gain that brings the most saturated ones back to their angle and speed limits (a second
    pass with half the gain), then the slew-rate limit (PX4 applies it after the allocation:
    here the clip to the reach in ``dt``); re-linearised like ``pinv-clip``.

Planned tilt reaction (``wls``, ``tilt_reaction=True``)
-----------------------------------------------------
Under the full model a tilting spinning rotor turns its angular momentum ``h_i = J_M Ω_i n_i``
and the body feels the tilt part of ``-ḣ``, ``-J_M Ω_i α̇_i ∂n_i/∂α_i``
(:mod:`tiltquad.control.allocation.controller`). Averaged over the period ``dt`` of a step from
``α_now`` to the planned ``α`` it is ``G (α - α_now)`` with the 3×4 map
:func:`tilt_reaction_map` (``G[:, i] = -J_M Ω_i,now ∂n_i/∂α_i(α_i,now) / dt``, N m/rad), and
``wls`` can plan with it: the allocated moment becomes ``w_M(y) + G (α - α_now)`` (an affine term,
its Jacobian ``G`` added to ``B``'s tilt columns), so a fast tilt step pays for the reaction
torque it will cause instead of meeting it one period later. Python only (weighted and strict).

Priorities
----------
``weighted`` (default): ``S = diag(1, 1, 10, 100, 100, 10)`` over ``(m g, m g, m g, m g l, m g l,
m g l)``. ``strict`` (``wls``): moments first, then vertical force, then lateral force, each
level solved exactly in the nullspace the previous ones leave (lexicographic, no weights:
:mod:`tiltquad.control.allocation.strict`); its reported error and step acceptance use the
weights :data:`STRICT_RATIO` apart. The baselines ignore the priority.

C twin
------
The weighted ``wls`` with a ``dt`` is also written in C, line by line (:mod:`tiltquad.compiled.
c_alloc`: same iterates up to rounding, same iteration bound); ``allocate(..., backend="c")``
and ``AllocationController(..., backend="c")`` use it. Any change to the algorithm here must be
made there too (``tests/test_alloc_c.py`` compares them).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.linalg.lapack import dgels as _dgels

from .._choice import Choice
from .._virtual import least_norm
from ..params import VehicleParams
from ..actuators import Actuators
from ..state import SPIN_SIGNS

__all__ = ["Method", "Priority", "REGULARISATION", "STRICT_RATIO", "reach_box", "planning_params", "servo_response",
           "servo_command", "rotor_command", "wrench_map", "solve", "priority_weights", "tilt_reaction_map"]

#: Weight of the preference toward the reference input, relative to the weighted wrench error.
REGULARISATION = 1e-10
#: Weight ``μ`` of the proximal term ``|y - y_k|²`` of each linearised QP (Levenberg-Marquardt
#: damping, keeps the step where the linearisation holds): initial, smallest, largest. ×0.1
#: after a full step that lowers the nonlinear cost; ×10 when only a halved or quartered step
#: does, or none (then the QP is solved again).
PROXIMAL = (1e-6, 1e-10, 1e6)
#: Weight ratio between consecutive strict priority levels of the reported (merit) error.
STRICT_RATIO = 1e4
_SIGNS = np.asarray(SPIN_SIGNS, dtype=float)
# Squared weighted wrench error under which the request counts as met (rounding floor).
_FLOOR = 1e-22


class Method(Choice):
    """Allocation method of :func:`~tiltquad.control.allocation.allocate`."""

    __label__ = "allocation method"
    EXACT = "exact"
    WLS = "wls"
    PINV_CLIP = "pinv-clip"
    SEQUENTIAL_DESATURATION = "sequential-desaturation"


class Priority(Choice):
    """How wrench components are traded when the demand is out of reach."""

    __label__ = "allocation priority"
    WEIGHTED = "weighted"
    STRICT = "strict"


def priority_weights(priority: Priority, params: VehicleParams) -> np.ndarray:
    """Per-component weights ``S`` (6,) of ``(F_x, F_y, F_z, M_x, M_y, M_z)``, 1/N and 1/(N m)."""
    f, m = params.m * params.g, params.m * params.g * params.l
    if priority is Priority.STRICT:
        r = STRICT_RATIO
        return np.array([1.0 / f, 1.0 / f, r / f, r * r / m, r * r / m, r * r / m])
    return np.array([1.0 / f, 1.0 / f, 10.0 / f, 100.0 / m, 100.0 / m, 10.0 / m])


def wrench_matrix(params: VehicleParams) -> np.ndarray:
    """The constant 6×8 map ``V``: virtual inputs ``(X1..X4, Z1..Z4)`` (N) → wrench (N, N m)."""
    c, l = params.b / params.kp, params.l
    return np.array([
        [1, 0, -1, 0, 0, 0, 0, 0],
        [0, 1, 0, -1, 0, 0, 0, 0],
        [0, 0, 0, 0, 1, 1, 1, 1],
        [-c, 0, c, 0, 0, l, 0, -l],
        [0, c, 0, -c, -l, 0, l, 0],
        [0, 0, 0, 0, -c, c, -c, c],
    ], dtype=float)


def wrench_map(y: np.ndarray, V: np.ndarray, Tm: float, jacobian: bool = True):
    """``w(y)`` (6,) and, if asked, ``B(y) = ∂w/∂y`` (6, 8) for ``y = (τ, α)`` (8,)."""
    tau, al = y[:4], y[4:]
    sa, ca = np.sin(al), np.cos(al)
    VX, VZ = V[:, :4], V[:, 4:]
    w = Tm * (VX @ (tau * sa) + VZ @ (tau * ca))
    if not jacobian:
        return w, None
    B = np.empty((6, 8))
    B[:, :4] = Tm * (VX * sa + VZ * ca)
    B[:, 4:] = Tm * (VX * (tau * ca) - VZ * (tau * sa))
    return w, B


# ------------------------------------------------------------------------ actuator reach
def servo_response(a: float, c: float, dt: float, ts: float, rmax: float) -> float:
    """Tilt after ``dt`` (s) from ``a`` under the constant command ``c`` (rad): first order ``ts``
    (s) with the rate limit ``rmax`` (rad/s), in closed form (``tiltquad.actuators`` dynamics)."""
    e = c - a
    band = rmax * ts
    if abs(e) <= band:
        return c - e * math.exp(-dt / ts)
    t1 = (abs(e) - band) / rmax  # time at the rate limit
    s = 1.0 if e > 0.0 else -1.0
    if t1 >= dt:
        return a + s * rmax * dt
    return c - s * band * math.exp(-(dt - t1) / ts)


def servo_command(a: float, target: float, dt: float, ts: float, rmax: float, amax: float) -> float:
    """The constant command (rad, within ``±amax``) that takes the servo from ``a`` to ``target``
    in ``dt``; the nearest reachable end when ``target`` is out of reach.

    The inverse of :func:`servo_response`. Below the rate limit it is linear. Above it, with the
    command ``c = a ± (band + rmax dt + band w)`` (``band = rmax ts``; ``w`` in ``[-dt/ts, 0]``,
    the rate-limited time ``dt + ts w``), the distance moved is ``rmax dt - band (e^w - 1 - w)``:
    ``e^w - 1 - w = ρ``, the shortfall ``ρ = (rmax dt - |target - a|) / band`` from the full
    reach (``ρ <= 0``: out of reach, ``w = 0``). That is solved by Newton from its series at the
    branch point (``w ≈ -p - p²/6 - ...``, ``p = √(2ρ)``, ``ρ < 2``) or its asymptote
    (``w ≈ -1 - ρ + e^(-1-ρ)``), at most 4 steps measured (the function is convex and decreasing:
    after the first step the iterates increase to the root; kept above ``-dt/ts``). Twin of
    ``tqa_servo_command`` (:mod:`tiltquad.compiled.c_alloc`), line by line.
    """
    d = target - a
    if d == 0.0:
        return a
    s = 1.0 if d > 0.0 else -1.0
    band, k = rmax * ts, 1.0 - math.exp(-dt / ts)
    if abs(d) <= band * k:
        c = a + d / k
    else:  # rate limited for dt + ts w, then first order
        rho, lo, w = (rmax * dt - abs(d)) / band, -dt / ts, 0.0
        if rho > 0.0:
            p = math.sqrt(2.0 * rho)
            if p < 2.0:
                w = -p * (1.0 + p * (1.0 / 6.0 + p * (1.0 / 36.0 + p * (1.0 / 270.0 + p / 4320.0))))
            else:
                w = -1.0 - rho + math.exp(-1.0 - rho)
            w = max(w, lo)
            for _ in range(8):
                em = math.expm1(w)
                step = (em - w - rho) / em
                w = max(w - step, lo)
                if abs(step) <= 1e-15 * (1.0 - w):
                    break
        c = a + s * (band + rmax * dt + band * w)
    return max(-amax, min(c, amax))


def rotor_command(w_now: float, w_target: float, dt: float, up: float, down: float, wmax: float) -> float:
    """Speed magnitude command (rad/s, in [0, wmax]) that takes ``|Ω|`` from ``w_now`` to
    ``w_target`` in ``dt`` through the first-order motor (``up``/``down`` time constants, s)."""
    tau = up if w_target > w_now else down
    c = w_now + (w_target - w_now) / (1.0 - math.exp(-dt / tau))
    return max(0.0, min(c, wmax))


@functools.lru_cache(maxsize=16)
def default_actuators(params: VehicleParams) -> Actuators:
    """``Actuators.realistic(params)``, built once per vehicle (validation costs ~30 µs)."""
    return Actuators.realistic(params)


def reach_box(u_now, params: VehicleParams, dt: float | None, act=None):
    """Lower and upper bounds (8,), (8,) on ``y = (τ, α)``: the limits, and the reach in ``dt``.

    ``u_now`` (8,) is the actual input (rad/s, rad); ``dt = None`` gives the absolute limits
    (``params.omega_max``, ``params.alpha_max``). ``act`` (a :class:`~tiltquad.actuators.
    Actuators`; default ``Actuators.realistic(params)``) gives ``tau_up``, ``tau_down``,
    ``tau_servo`` and ``tilt_rate_max``.
    """
    wmax, A = params.omega_max, params.alpha_max
    if dt is None:
        return np.array([0.0] * 4 + [-A] * 4), np.array([1.0] * 4 + [A] * 4)
    if act is None:
        act = default_actuators(params)
    un = np.asarray(u_now, float).tolist()
    kd, ku = math.exp(-dt / act.tau_down), math.exp(-dt / act.tau_up)
    r, ts = act.tilt_rate_max, act.tau_servo
    lo, hi = [0.0] * 8, [0.0] * 8
    for i in range(4):
        w0 = min(abs(un[i]), wmax)
        lo[i] = (w0 * kd / wmax) ** 2
        hi[i] = min(((wmax - (wmax - w0) * ku) / wmax) ** 2, 1.0)
        # from the actual tilt, past alpha_max too (a second-order servo's overshoot), within the
        # limits; one the servo cannot bring back within dt leaves the limit itself
        a0 = un[4 + i]
        lo[4 + i] = min(max(-A, servo_response(a0, -A, dt, ts, r)), A)
        hi[4 + i] = max(min(A, servo_response(a0, A, dt, ts, r)), -A)
    return np.array(lo), np.array(hi)


def planning_params(params: VehicleParams, act) -> VehicleParams:
    """``params`` with the actuators' ``omega_max`` and ``alpha_max``: the limits an allocation
    plans within are the actuators' (:class:`~tiltquad.actuators.Actuators`; by default the
    vehicle's own). ``act`` None: ``params``."""
    if act is None or (act.omega_max == params.omega_max and act.alpha_max == params.alpha_max):
        return params
    for name in ("omega_max", "alpha_max"):  # (the vehicle's check had named them as its own)
        if not math.isfinite(getattr(act, name)):
            from ..errors import InputError

            raise InputError(f"actuators.{name} = {getattr(act, name)!r}: an allocation plans within finite limits")
    return params.replace(omega_max=act.omega_max, alpha_max=act.alpha_max)


# ------------------------------------------------------------------------ solvers
def _bvls(A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray,
          max_iter: int = 40) -> tuple[np.ndarray, int]:
    """``min |A x - b|²`` over ``lo <= x <= hi`` by a primal active set, from the feasible ``x``.

    The first step, if it leaves the box, is projected onto it and the clipped variables fixed
    (a guess of the active set; the multipliers then release the wrong ones), the later ones stop
    at the first bound. Returns the solution and the number of active-set iterations. The
    equality subproblem on
    the free variables is solved by QR least squares on ``A`` (LAPACK ``dgels``; never the
    normal equations: ``AᵀA`` squares a condition number of up to ~1e8 here). ``A`` must have
    full column rank on every free set (the regularisation rows see to it); Fortran order
    (``A[:, free]`` is then handed to ``dgels`` without a copy).
    """
    n = x.size
    lo_l, hi_l = lo.tolist(), hi.tolist()
    xs = x.tolist()
    state = [(-1 if v <= l_ else (1 if v >= h_ else 0)) for v, l_, h_ in zip(xs, lo_l, hi_l)]
    for it in range(1, max_iter + 1):
        free = [i for i in range(n) if state[i] == 0]
        p = [0.0] * n
        if free:
            Af = A[:, free] if len(free) < n else A.copy(order="F")
            sol = _dgels(Af, b - A @ x, overwrite_a=1, overwrite_b=1)[1].tolist()
            for j, i in enumerate(free):
                p[i] = sol[j]
        t_min, k = 1.0, -1
        for i in free:
            pi = p[i]
            if pi > 0.0:
                ti = (hi_l[i] - xs[i]) / pi
            elif pi < 0.0:
                ti = (lo_l[i] - xs[i]) / pi
            else:
                continue
            if ti < t_min:
                t_min, k = ti, i
        if k >= 0 and it == 1:  # the first step leaves the box: project it, fix what it clips
            xs = [v + pi for v, pi in zip(xs, p)]
            for i in free:
                if xs[i] >= hi_l[i]:
                    xs[i], state[i] = hi_l[i], 1
                elif xs[i] <= lo_l[i]:
                    xs[i], state[i] = lo_l[i], -1
            x = np.array(xs)
            continue
        if k >= 0:  # blocked: move to the bound and fix it
            xs = [min(max(v + t_min * pi, l_), h_) for v, pi, l_, h_ in zip(xs, p, lo_l, hi_l)]
            state[k] = 1 if p[k] > 0.0 else -1
            xs[k] = hi_l[k] if p[k] > 0.0 else lo_l[k]
            x = np.array(xs)
            continue
        xs = [min(max(v + pi, l_), h_) for v, pi, l_, h_ in zip(xs, p, lo_l, hi_l)]
        x = np.array(xs)
        if len(free) == n:
            return x, it
        g = (A.T @ (A @ x - b)).tolist()  # optimal on the free set: multipliers of the fixed ones
        lam_min, k = 0.0, -1
        for i in range(n):
            if state[i] != 0 and lo_l[i] < hi_l[i]:
                lam = g[i] if state[i] < 0 else -g[i]
                if lam < lam_min:
                    lam_min, k = lam, i
        if k < 0 or lam_min >= -1e-12 * (1.0 + max(abs(v) for v in g)):
            return x, it
        state[k] = 0
    return x, max_iter


def _desaturation_gain(d: np.ndarray, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """PX4's ``computeDesaturationGain``: the gain along ``d`` that unsaturates ``u``."""
    k_min = k_max = 0.0
    for di, ui, li, hi_ in zip(d.tolist(), u.tolist(), lo.tolist(), hi.tolist()):
        if abs(di) < 1e-12:
            continue
        for bound in ((li,) if ui < li else ()) + ((hi_,) if ui > hi_ else ()):
            k = (bound - ui) / di
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


# Lowest priority first: F_x, F_y, F_z, M_z, M_x, M_y.
_DESAT_ORDER = (0, 1, 2, 5, 3, 4)


def _desaturate(y, P, e, lo, hi, lo_abs, hi_abs):
    """PX4's order: desaturate against the actuator limits, then the slew-rate limit (the box)."""
    u = y + P @ e
    for axis in _DESAT_ORDER:
        d = P[:, axis]
        u = u + _desaturation_gain(d, u, lo_abs, hi_abs) * d
        u = u + 0.5 * _desaturation_gain(d, u, lo_abs, hi_abs) * d
    return np.clip(u, lo, hi)


@functools.lru_cache(maxsize=32)
def _constants(params: VehicleParams, priority: Priority):
    """``(V, Tm, S, Tm V_X, Tm V_Z)`` of a vehicle and priority, computed once."""
    V = wrench_matrix(params)
    Tm = params.kp * params.omega_max ** 2
    return V, Tm, priority_weights(priority, params), Tm * V[:, :4], Tm * V[:, 4:]


def _wrench(y: np.ndarray, VX: np.ndarray, VZ: np.ndarray) -> np.ndarray:
    """``w(y)`` (6,) with ``VX = Tm V_X``, ``VZ = Tm V_Z`` (:func:`wrench_map`, fewer operations)."""
    tau, al = y[:4], y[4:]
    return VX @ (tau * np.sin(al)) + VZ @ (tau * np.cos(al))


def _wrench_jac(y: np.ndarray, VX: np.ndarray, VZ: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``w(y)`` (6,), and ``B(y)`` (6, 8) written into ``B``."""
    tau, al = y[:4], y[4:]
    sa, ca = np.sin(al), np.cos(al)
    Bt = B[:, :4]
    np.multiply(VX, sa, out=Bt)
    Bt += VZ * ca
    B[:, 4:] = (VX * ca - VZ * sa) * tau
    return Bt @ tau


def tilt_reaction_map(u_now, params: VehicleParams, dt: float) -> np.ndarray:
    """``G`` (3, 4), N m/rad: the period-average tilt reaction moment of a step of the tilts from
    ``u_now``'s (8,: rad/s, rad) to ``α`` within ``dt`` (s) is ``G (α - α_now)`` (module docstring;
    the rotor axes ``n_i`` of ``model.rotor_axes``: ``∂n_1/∂α = (cos α1, 0, -sin α1)``,
    ``∂n_2/∂α = (0, cos α2, -sin α2)``, ``∂n_3/∂α = (-cos α3, 0, -sin α3)``, ``∂n_4/∂α = (0, -cos α4,
    -sin α4)``); to first order in the step (``∂n/∂α`` at ``α_now``, ``Ω`` held at ``Ω_now``).

    Raises
    ------
    InputError
        ``u_now`` not 8 finite reals, ``dt`` not a finite number > 0.
    """
    from .._check import positive, real_number, real_vector

    un = np.array(real_vector(u_now, "u_now", 8))
    dt = positive(real_number(dt, "dt"), "dt")
    k = -params.JM * un[:4] / dt
    s, c = np.sin(un[4:]), np.cos(un[4:])
    G = np.zeros((3, 4))
    G[0, 0], G[0, 2] = k[0] * c[0], -k[2] * c[2]
    G[1, 1], G[1, 3] = k[1] * c[1], -k[3] * c[3]
    G[2] = -k * s
    return G


def _with_reaction(VX, VZ, G, alpha_now):
    """``(wrench(y), wrench_jac(y, B))`` of ``w(y) + (0, G (α - α_now))`` (module docstring)."""
    def wrench(y):
        w = _wrench(y, VX, VZ)
        w[3:] += G @ (y[4:] - alpha_now)
        return w

    def wrench_jac(y, B):
        w = _wrench_jac(y, VX, VZ, B)
        B[3:, 4:] += G
        w[3:] += G @ (y[4:] - alpha_now)
        return w

    return wrench, wrench_jac


def solve(method: Method, w_des: np.ndarray, y0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
          params: VehicleParams, priority: Priority, max_iterations: int, reaction=None):
    """The allocation in ``y``: ``(y, iterations, converged)`` from the feasible start ``y0``
    within the box ``[lo, hi]`` (:func:`reach_box`). ``reaction`` (``wls`` only): ``(G, α_now)``,
    the planned tilt reaction (:func:`tilt_reaction_map`, (3, 4) and (4,))."""
    V, Tm, S, VX, VZ = _constants(params, priority)
    y = np.minimum(np.maximum(y0, lo), hi)
    if method is not Method.WLS:
        lo_abs, hi_abs = reach_box(None, params, None)
        for k in range(1, max_iterations + 1):
            w, B = wrench_map(y, V, Tm)
            P = np.linalg.pinv(B)
            e = w_des - w
            y_new = (np.clip(y + P @ e, lo, hi) if method is Method.PINV_CLIP
                     else _desaturate(y, P, e, lo, hi, lo_abs, hi_abs))
            step = np.max(np.abs(y_new - y))
            y = y_new
            if step <= 1e-12:
                return y, k, True
        return y, max_iterations, False
    ref = _reference(w_des, lo, hi, params)
    if reaction is not None:
        wrench, wrench_jac = _with_reaction(VX, VZ, *reaction)
    else:
        wrench, wrench_jac = (lambda yy: _wrench(yy, VX, VZ)), (lambda yy, B: _wrench_jac(yy, VX, VZ, B))
    if priority is Priority.STRICT:
        from .allocation.strict import solve_strict  # (allocation imports this module)

        return solve_strict(w_des, y, lo, hi, params, S, wrench, wrench_jac, ref, max_iterations,
                            REGULARISATION, PROXIMAL)
    return _wls(w_des, y, lo, hi, S, wrench, wrench_jac, ref, max_iterations)


def _reference(w_des, lo, hi, params) -> np.ndarray:
    """``y_ref`` (8,): the least-norm virtual inputs of the demand, clipped to the box."""
    Tm = params.kp * params.omega_max ** 2
    X, Z = least_norm(w_des[:3], w_des[3:], params.b / params.kp, params.l)
    ref = np.empty(8)
    ref[:4] = np.hypot(X, Z) / Tm
    ref[4:] = np.arctan2(X, Z)
    return np.minimum(np.maximum(ref, lo), hi)


def _wls(w_des, y, lo, hi, S, wrench, wrench_jac, ref, max_iterations):
    """The sequential QP of ``wls`` (module docstring) from the feasible ``y``; ``wrench(y)`` → ``w``
    (6,), ``wrench_jac(y, B)`` → ``w`` with ``B`` (6, 8) filled."""

    def cost(yy, w):  # (wrench part, reference part)
        r = S * (w - w_des)
        q = yy - ref
        return float(r @ r), float(q @ q)

    B = np.empty((6, 8))
    w = wrench_jac(y, B)
    J = cost(y, w)
    # γ |y - ref|² + μ |y - y_k|² = (γ + μ) |y - (γ ref + μ y_k) / (γ + μ)|² + const: one block.
    # Fortran order: the active-set solver hands column subsets to LAPACK without a copy.
    A = np.zeros((14, 8), order="F")
    b = np.empty(14)
    diag = (np.arange(6, 14), np.arange(8))
    Sc = S[:, None]
    mu, pull = PROXIMAL[0], True
    for k in range(1, max_iterations + 1):
        As = A[:6]
        np.multiply(Sc, B, out=As)
        b[:6] = S * (w_des - w) + As @ y
        # The reference pulls in the first QP only (and until a step fails): the later ones polish.
        gamma = REGULARISATION if pull else 0.0
        sm = math.sqrt(gamma + mu)
        A[diag] = sm
        b[6:] = (gamma * ref + mu * y) / sm
        y_try, _ = _bvls(A, b, lo, hi, y)
        step = y_try - y
        moved = float(abs(step).max())
        if moved <= 1e-10:  # the QP (nearly) stays put: a stationary point of the linearisation
            w_try = wrench(y_try)
            return (y_try if cost(y_try, w_try)[0] < J[0] else y), k, True
        for t in (1.0, 0.5, 0.25):  # a short backtracking first: cheaper than a new QP
            y_try = y + t * step if t < 1.0 else y_try  # the box is convex: still inside it
            w_try = wrench(y_try)
            J_try = cost(y_try, w_try)
            # The wrench error comes first: a step toward the reference may not raise it (beyond
            # the rounding floor), whatever the regularisation would trade.
            if J_try[0] < J[0] or (J_try[0] <= max(J[0], _FLOOR) and J_try[1] < J[1]):
                break
        else:
            # the linearisation does not hold that far: damp more (Levenberg-Marquardt), and stop
            # pulling toward the reference (its nullspace moves are what the linearisation misses)
            mu *= 10.0
            pull = False
            if mu > PROXIMAL[2]:
                return y, k, True
            continue
        if t < 1.0:
            mu *= 10.0
        else:  # the linearised wrench error the QP predicted, to judge the linearisation, and
            # what its damping (and pull) cost there: a step held short by them is no sign of reach
            r = As @ y_try - b[:6]
            J_pred = float(r @ r)
            q = sm * y_try - b[6:]
            J_damp = float(q @ q)
        y, w, J, J_prev = y_try, w_try, J_try, J
        pull = False
        if t == 1.0:
            mu = max(0.1 * mu, PROXIMAL[1])
        if J[0] <= _FLOOR:
            return y, k, True
        if mu <= PROXIMAL[0] and J_prev[0] - J[0] <= 1e-9 * J_prev[0]:  # undamped and stalled
            return y, k, True
        if t == 1.0 and J[0] > 1e6 * _FLOOR and abs(J[0] - J_pred) <= 1e-7 * J[0] and J_damp <= 1e-3 * J[0]:
            return y, k, True  # out of reach and the linearisation held: another QP would not move
        w = wrench_jac(y, B)
    return y, max_iterations, False


def inputs_of(y: np.ndarray, params: VehicleParams) -> np.ndarray:
    """``u = (Ω, α)`` (8,) of ``y = (τ, α)``: ``Ω_i = s_i omega_max sqrt(τ_i)``."""
    u = np.empty(8)
    u[:4] = _SIGNS * params.omega_max * np.sqrt(np.clip(y[:4], 0.0, 1.0))
    u[4:] = y[4:]
    return u


def y_of(u, params: VehicleParams) -> np.ndarray:
    """``y = (τ, α)`` (8,) of ``u = (Ω, α)`` (8,)."""
    u = np.asarray(u, float)
    y = np.empty(8)
    with np.errstate(over="ignore"):  # a speed past 1e154 rad/s: inf, which the box then clips
        y[:4] = (u[:4] / params.omega_max) ** 2
    y[4:] = u[4:]
    return y


def allocate_incremental(method: Method, w_des: np.ndarray, u_now, params: VehicleParams, dt: float | None,
                         priority: Priority, act, max_iterations: int, backend: str = "python",
                         tilt_reaction: bool = False):
    """Solve one incremental allocation: ``(u, iterations, converged, active, wrench, X, Z, reaction)``.

    ``wrench`` (6,) is ``w(y)`` of the result (the model's allocated wrench, to rounding);
    ``X``, ``Z`` (4,) its virtual inputs, N. ``backend="c"``: the weighted ``wls`` in C
    (:mod:`tiltquad.compiled.c_alloc`, the twin of this module), where it is built.
    ``tilt_reaction`` (``wls`` in Python, ``dt`` given): plan with the tilt reaction of the step
    (module docstring); ``reaction`` (3,) is its moment ``G (α - α_now)``, N m (zeros otherwise).

    ``active`` is, per rotor, a tuple of the limit names it ends on among ``"omega_max"``,
    ``"alpha_max"``, ``"stopped"``, ``"omega_reach"`` and ``"tilt_reach"``.
    """
    kernel = _c_kernel() if backend == "c" else None
    if kernel is not None:
        from ..compiled.c_alloc import wls_one

        u, iterations, converged, lo, hi, w = wls_one(w_des.tolist(), u_now, _c_params(params, act), dt,
                                                     max_iterations, kernel)
        y = y_of(u, params)
    else:
        lo, hi = reach_box(u_now, params, dt, act)
        reaction = None
        if tilt_reaction:
            # from the actual tilts (an overshoot past alpha_max included), the box from them too;
            # but no nearer the box than the servo's rate limit moves in dt, where it cannot return
            # within dt (the box then is the limit itself): the planned rate stays within tilt_rate_max
            reach = (act if act is not None else default_actuators(params)).tilt_rate_max * dt
            a_now = np.clip(np.asarray(u_now, float)[4:], lo[4:] - reach, hi[4:] + reach)
            # speeds above omega_max read as omega_max, as everywhere u_now is read (a 1e300 rad/s
            # speed credited a 1e-300 rad tilt step with 0.02 N m)
            un = np.asarray(u_now, float).copy()
            un[:4] = np.clip(un[:4], -params.omega_max, params.omega_max)
            reaction = (tilt_reaction_map(un, params, dt), a_now)
        y, iterations, converged = solve(method, w_des, y_of(u_now, params), lo, hi, params, priority,
                                         max_iterations, reaction)
        if dt is None and method is Method.WLS:
            y, iterations, converged = _also_from_exact(w_des, y, iterations, converged, lo, hi, params, priority,
                                                        max_iterations)
        u, w = inputs_of(y, params), None
    tol = 1e-9
    active = []
    ys, los, his, amax = y.tolist(), lo.tolist(), hi.tolist(), params.alpha_max
    for i in range(4):
        names = []
        t, a = ys[i], ys[4 + i]
        if t >= 1.0 - tol:
            names.append("omega_max")
        elif t <= tol and los[i] <= tol:
            names.append("stopped")
        elif t >= his[i] - tol or t <= los[i] + tol:
            names.append("omega_reach")
        if t > tol:
            if abs(a) >= amax * (1.0 - tol):
                names.append("alpha_max")
            elif a >= his[4 + i] - tol or a <= los[4 + i] + tol:
                names.append("tilt_reach")
        active.append(tuple(names))
    _, Tm, _, VX, VZ = _constants(params, priority)
    tau, al = y[:4], y[4:]
    sa, ca = np.sin(al), np.cos(al)
    X, Z = Tm * tau * sa, Tm * tau * ca
    if w is None:
        w = VX @ (tau * sa) + VZ @ (tau * ca)
    m_reaction = np.zeros(3) if not tilt_reaction else reaction[0] @ (y[4:] - reaction[1])
    return u, iterations, converged, tuple(active), w, X, Z, m_reaction


def _also_from_exact(w_des, y, iterations, converged, lo, hi, params, priority, max_iterations):
    """``dt=None``: the whole range, where the problem is not convex (a tilt past 90° reverses a
    rotor's force: from hover the sequential QP never finds the flipped rotors of a downward force
    when ``alpha_max`` allows them). An end that leaves the demand unmet is set beside the one
    from the exact allocation's inputs (which meet every demand that allocation can), and the
    one with the smaller priority-weighted error is kept; ``iterations`` counts both."""
    _, _, S, VX, VZ = _constants(params, priority)

    def error(yy):
        r = S * (_wrench(yy, VX, VZ) - w_des)
        return float(r @ r)

    e = error(y)
    if e <= _FLOOR:
        return y, iterations, converged
    from .allocation.exact import allocate as exact  # (that module imports this one)

    start = np.minimum(np.maximum(y_of(exact(w_des[:3], w_des[3:], params).u, params), lo), hi)
    y2, k2, c2 = solve(Method.WLS, w_des, start, lo, hi, params, priority, max_iterations)
    return (y2, iterations + k2, c2) if error(y2) < e else (y, iterations + k2, converged)


_C_KERNEL: list = []


def _c_kernel():
    """The C allocator's library, or None (no compiler: the loader warned; Python is used);
    looked up once per process."""
    if not _C_KERNEL:
        from ..compiled.c_alloc import load_alloc_kernel
        from ..compiled.kernel import Backend

        k = load_alloc_kernel()
        _C_KERNEL.append(k if k.backend is Backend.C else None)
    return _C_KERNEL[0]


@functools.lru_cache(maxsize=32)
def _c_params(params: VehicleParams, act) -> np.ndarray:
    """The C allocator's parameter row of a vehicle and its actuators (read-only)."""
    from ..compiled.c_alloc import pack_params

    a = pack_params(params, act)
    a.setflags(write=False)
    return a


def weighted_error(u, w_des, params: VehicleParams, priority: Priority | str = "weighted") -> float:
    """``|S (w(u) - w_des)|``: the priority-weighted wrench error of inputs ``u`` (8,)."""
    V, Tm = wrench_matrix(params), params.kp * params.omega_max ** 2
    w, _ = wrench_map(y_of(u, params), V, Tm, jacobian=False)
    return float(np.linalg.norm(priority_weights(Priority(priority), params) * (w - np.asarray(w_des, float))))


def best_achievable(w_des, u_now, params: VehicleParams, dt: float | None, *, act=None,
                    priority: Priority | str = "weighted", starts=(), n_random: int = 6, seed: int = 0):
    """The smallest weighted wrench error over the same box, found offline (for tests, bench).

    ``scipy.optimize.least_squares`` (bounded trust region) on ``S (w(y) - w_des)`` from
    ``u_now``, the given ``starts`` (inputs, (8,) each) and ``n_random`` uniform points of the
    box. Returns ``(error, u)``.
    """
    from scipy.optimize import least_squares

    priority = Priority(priority)
    V, Tm = wrench_matrix(params), params.kp * params.omega_max ** 2
    S = priority_weights(priority, params)
    w_des = np.asarray(w_des, float)
    lo, hi = reach_box(u_now, params, dt, act)
    rng = np.random.default_rng(seed)
    y0s = [np.clip(y_of(u, params), lo, hi) for u in (u_now, *starts)]
    y0s += [rng.uniform(lo, hi) for _ in range(n_random)]
    fun = lambda y: S * (wrench_map(y, V, Tm, jacobian=False)[0] - w_des)
    jac = lambda y: S[:, None] * wrench_map(y, V, Tm)[1]
    best, best_y = math.inf, None
    for y0 in y0s:
        span = hi - lo
        y0 = np.clip(y0, lo + 1e-12 * span, hi - 1e-12 * span) if np.all(span > 0) else y0
        r = least_squares(fun, y0, jac=jac, bounds=(lo, hi + 1e-300), method="trf",
                          xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200)
        e = float(np.linalg.norm(r.fun))
        if e < best:
            best, best_y = e, np.clip(r.x, lo, hi)
    return best, inputs_of(best_y, params)
