"""The allocation controller: position and attitude loops, then :func:`allocate`.

Allocation controller
---------------------
:class:`AllocationController` commands position and attitude *independently* (the point of
thrust vectoring):

* **Position** (inertial frame): ``a_des = -k_p e_p - k_d e_v - k_i ∫e_p`` with ``e_p`` the
  position error and ``e_v = R v_B - R_d v_ref`` the inertial velocity error; the gains place
  the poles of each axis at ``(s + λ)(s² + 2ζωs + ω²)``: ``k_p = ω² + 2ζωλ``,
  ``k_d = 2ζω + λ``, ``k_i = λω²`` (``λ = integral_pole``; 0, the default, is PD and the
  controller keeps no integrator). The integrator only runs while the allocation is not
  saturated (conditional integration, against wind-up). The rotors must produce
  ``F_B = Rᵀ m (a_des + g e_z) - F_drag(v_B)`` (``model.drag_force`` on the current body
  velocity, still air assumed), rotated with the *current* attitude ``R``.
* **Attitude**: the desired attitude is the reference's ``(φ, θ, ψ)``, whatever the force.
  Error on SO(3) (Lee, Leok & McClamroch 2010): ``e_R = ½ vee(R_dᵀ R - Rᵀ R_d)``,
  ``e_ω = ω - Rᵀ R_d ω_d`` (``ω_d`` the reference body rates); ``e_R ≈`` the small rotation
  angle, so each body axis has natural frequency ω and damping ζ near the reference
  (``|e_R| = sin`` of the error angle: the restoring action weakens beyond 90°).
  ``α_des = -ω² e_R - 2ζω e_ω`` per axis and ``M = J α_des + ω × (J ω) - M_G(ω, u_prev)``:
  Euler's equation inverted, with the gyroscopic moment of the *previous command* ``u_prev``
  (kept in the controller state ``z``) compensated.
* **Default gains** (:class:`AllocationGains`): roll/pitch ω = 10 rad/s, ζ = 0.9 (4× slower
  than the motors, 1/tau_down = 40 rad/s); yaw ω = 4 rad/s, ζ = 0.9 (the yaw moment comes only
  from the drag torques, ``c = 0.016 m``: at hover this meets yaw errors up to 34° without
  saturating, where a 10 rad/s loop would saturate at 5°);
  position ω = 2.5 rad/s, ζ = 1 (critically damped, 1 m step settles to 2 cm in 2.3 s;
  4× slower than the attitude loop).

``ref.u`` (the trim input) is not used: the allocation computes the feedforward exactly.

Allocator
---------
``allocator="exact"`` (default) allocates with :func:`allocate` and leaves the limits to the
actuators (the simulator clips; the servos follow at their rate). The incremental allocators
(``"wls"``, ``"pinv-clip"``, ``"sequential-desaturation"``) allocate around the controller's
*estimate* of the actual inputs, bounded by what the modelled ``actuators`` reach in the
controller period: with ``realistic`` actuators the controller keeps that estimate in ``z``
(its actuator model propagated under its own commands, in closed form) and commands the input
that takes the actuators to the allocated one at the end of the period (the inverse of the
motor lag and of the rate-limited servo, within the limits); with ``ideal`` ones the estimate
is the previous command and only the angle and speed limits bound the step.

Tilt-gyroscopic compensation (``reaction_compensation=True``)
-------------------------------------------------------------
Under the full model a tilting spinning rotor turns its angular momentum ``h_i = J_M Ω_i n_i``
and the body feels ``-ḣ``; its tilt part ``-J_M Ω_i α̇_i ∂n_i/∂α_i`` (0.15 N m per rotor at hover
speed and 10 rad/s) is what keeps every allocator's dash 16-20° off level
(:mod:`tiltquad.sim.allocation_compare`). With ``reaction_compensation=True`` (second-order
planning servos only) the controller keeps an estimate of the actual ``Ω, α, α̇`` in ``z``
(12 more states: the planning actuators' own dynamics integrated under its saturated
commands, RK4 steps of at most 1 ms over the period; exact when they are the simulator's) and
adds ``+J_M Σ Ω_i α̇_i ∂n_i/∂α_i`` of that estimate to the moment it allocates. Measured, full
model (peak attitude error, exact / wls / sequential-desaturation): dash 20.05 / 16.59 / 16.63° ->
7.30 / 5.80 / 7.19°, pitch-step 20.77 / 12.82 / 142.0° -> 12.09 / 11.85 / 13.22° (near the loops'
own lag: 10.41° with ideal actuators). Python only: :func:`tiltquad.simulate_batch` refuses it.

``reaction_compensation="planned"`` (``allocator="wls"`` only) moves the compensation into the
allocation instead: the tilt part of ``-ḣ`` over the *coming* period depends on the tilt step
being allocated, so ``wls`` plans with its period average ``G (α - α_now)``
(``allocate(..., tilt_reaction=True)``, :mod:`tiltquad.control.allocators` "Planned tilt
reaction", around the same first-order actuator estimate ``u_prev`` the step is planned from)
and nothing is added to the moment; the controller keeps no second-order estimate. ``True`` is
``"rate"``, the compensation above. Once the reaction is in its model, the allocator also uses
it: a tilt step is a moment source (at hover, 0.297 of a requested 0.3 N m roll moment comes
from it within one 2 ms period; one period ahead only, the allocator does not see that the tilt
must stop again), so the tilts move faster and spend less on the lateral force.
Measured, full model (peak attitude error, peak position error, time at the tilt-rate limit):
dash 5.80°, 0.54 m, 4 % with "rate" -> 5.14°, 0.42 m, 16 % with "planned" (exact and
sequential-desaturation with "rate": 7.30°, 7.19°); pitch-step 11.85°, 0.054 m, 3 % -> 11.69°,
0.58 m, 23 %. The commands stay within the limits, but the second-order servo, driven at its rate
limit more often, overshoots alpha_max by 2.0 mrad (dash) and 7.0 mrad (pitch-step) where
"rate" keeps it within (:mod:`tiltquad.sim.allocation_compare`).

Motor lag under the full model
------------------------------
With planning actuators that have the second-order servo (``Actuators(servo="second-order")``,
what ``fidelity="full"`` flies) the controller commands the allocated rotor speeds themselves
instead of inverting the motor lag. The inverted command overdrives the motors within one period,
and under the full model the spin-up reaction torque ``J_M Ω̇`` it causes (up to 89 rad/s² per
rotor, docs/model.md §7) is not in the controller's moment balance: at hover the tilt commands then
grew from rounding to a ±50° limit cycle within 0.3 s (``wls``, measured), while without the
inversion they decay (``tests/test_alloc_compare.py``). The servos are still planned by their
first-order model (rate limit and reach), which the second-order servo follows closely enough.

C twin
------
``allocator="wls"`` (weighted priority, realistic planning actuators) is also written in C
(:mod:`tiltquad.compiled.c_alloc_ctrl`: this controller step, with the wls of
:mod:`tiltquad.compiled.c_alloc`), which :func:`tiltquad.simulate_batch` flies. Any change to
:meth:`AllocationController._step` or ``_incremental`` must be made there too
(``tests/test_batch_alloc.py`` compares them to 1e-12).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..._check import MIN_DT, instance, nonnegative, positive, real_array, real_number
from ...errors import InputError, shown
from ...model import drag_force, gyroscopic_moment, rotation_rows
from ...params import VehicleParams
from ...state import ALPHA, EULER, INPUT_NAMES, N_INPUTS, N_STATES, OMEGA, POSITION, RATES, SPIN_SIGNS, VELOCITY
from ...actuators import ActuatorModel, Actuators, ServoModel
from .. import allocators as _inc
from ..allocators import Method, Priority
from ..base import Setpoint
from .exact import Allocation, check_weights, allocate

#: Longest controller period, s (the LQR design's bound too: beyond it the laws are meaningless).
_MAX_PERIOD = 100.0

__all__ = ["AllocationGains", "AllocationController"]


# ---------------------------------------------------------------------------------- controller
@dataclass(frozen=True, kw_only=True)
class AllocationGains:
    """Gains of :class:`AllocationController` as natural frequencies (rad/s) and damping ratios.

    Attributes
    ----------
    attitude_omega, attitude_zeta : float
        Roll and pitch loops (body x and y): default 10 rad/s, 0.9.
    yaw_omega, yaw_zeta : float
        Yaw loop (body z): default 4 rad/s, 0.9 (the yaw moment is weak: drag torques only).
    position_omega, position_zeta : float
        Each inertial position axis: default 2.5 rad/s, 1.0.
    integral_pole : float
        ``λ`` ≥ 0, rad/s: the position poles are ``(s + λ)(s² + 2ζωs + ω²)``. 0 (default): no
        integral action and no integrator states.
    """

    attitude_omega: float = 10.0
    attitude_zeta: float = 0.9
    yaw_omega: float = 4.0
    yaw_zeta: float = 0.9
    position_omega: float = 2.5
    position_zeta: float = 1.0
    integral_pole: float = 0.0

    def __post_init__(self) -> None:
        for name in ("attitude_omega", "attitude_zeta", "yaw_omega", "yaw_zeta",
                     "position_omega", "position_zeta", "integral_pole"):
            value, label = getattr(self, name), f"AllocationGains.{name}"
            try:
                value = real_number(value, label)
            except InputError:
                raise InputError(f"{label} = {shown(value)}: must be a finite real number") from None
            check = nonnegative if name == "integral_pole" else positive
            object.__setattr__(self, name, check(value, label))

    @property
    def position_gains(self) -> tuple[float, float, float]:
        """``(k_p, k_d, k_i)`` of each position axis (1/s², 1/s, 1/s³)."""
        w, z, lam = self.position_omega, self.position_zeta, self.integral_pole
        return w * w + 2.0 * z * w * lam, 2.0 * z * w + lam, lam * w * w


_INTEGRAL_NAMES = ("int_xE", "int_yE", "int_zE")
#: The actuator estimate of ``reaction_compensation`` (last in z): Ω, α, α̇.
_ESTIMATE_NAMES = tuple(f"{n}_est" for n in INPUT_NAMES) + tuple(f"alpha_dot{i}_est" for i in range(1, 5))
# Layout of the controller state z: the previous command, then the position integrators.
_U_PREV = slice(0, N_INPUTS)
_INTEGRATORS = slice(N_INPUTS, N_INPUTS + 3)
_ESTIMATE = slice(-len(_ESTIMATE_NAMES), None)  # last, with reaction_compensation


class AllocationController:
    """Position and attitude commanded independently, through exact allocation.

    Implements :class:`~tiltquad.control.base.Controller`. The internal state ``z`` is the
    previous command ``u_prev`` (8, for the gyroscopic compensation and the tilt of a stopped
    rotor), followed by the three position integrators when ``gains.integral_pole > 0``.
    See the module docstring for the laws and the default gains.

    Parameters
    ----------
    params : VehicleParams
        The vehicle model the controller inverts.
    gains : AllocationGains, optional
    weights : array (8,), optional
        Allocation weights (see :func:`allocate`; ``exact`` only).
    allocator : Method or str
        ``"exact"`` (default), ``"wls"``, ``"pinv-clip"`` or ``"sequential-desaturation"``.
    priority : Priority or str
        Priority of the incremental allocators (``"weighted"`` or ``"strict"``).
    actuators : Actuators or "realistic" / "ideal"
        The actuator model the incremental allocators plan with (default ``"realistic"``, the
        simulator's default; pass the simulator's own :class:`Actuators` when it differs). Every
        allocator allocates within its ``omega_max`` and ``alpha_max`` (by default the vehicle's).
    backend : {"python", "c"}
        Where ``allocate`` solves the weighted ``wls`` (its ``backend``).
    reaction_compensation : bool or {"rate", "planned"}
        Compensate the tilt-gyroscopic moment of the full model (module docstring; needs
        second-order planning servos, ``Actuators.realistic(params, servo="second-order")``):
        ``True`` / ``"rate"`` adds the estimated actuators' current reaction to the moment;
        ``"planned"`` (``wls``) lets the allocation plan the reaction of its own tilt step.
    """

    def __init__(self, params: VehicleParams, *, gains: AllocationGains | None = None, weights=None,
                 allocator="exact", priority="weighted", actuators="realistic", backend="python",
                 reaction_compensation: bool | str = False) -> None:
        instance(params, VehicleParams, "params")
        if gains is None:
            gains = AllocationGains()
        if not isinstance(gains, AllocationGains):
            raise InputError(f"gains = {shown(gains)}: must be an AllocationGains")
        self.params = params
        self.gains = gains
        self.weights = None if weights is None else check_weights(weights)
        self.integral = gains.integral_pole > 0.0
        self.allocator = Method(allocator)
        if self.weights is not None and self.allocator is not Method.EXACT:  # (they were ignored)
            raise InputError(f"weights: an option of allocator 'exact' only (allocator {self.allocator.value!r})")
        self.priority = Priority(priority)
        if self.priority is not Priority.WEIGHTED and self.allocator is not Method.WLS:
            raise InputError(f"priority = {self.priority.value!r}: only allocator 'wls' solves the levels in order "
                             f"(got allocator {self.allocator.value!r})")
        self.actuators = Actuators.resolve(actuators, params)
        self._plan = _inc.planning_params(params, self.actuators)  # allocated within the actuators' limits
        if backend not in ("python", "c"):
            raise InputError(f"backend = {shown(backend)}: must be 'python' or 'c'")
        self.backend = backend
        mode = reaction_mode(reaction_compensation)
        if mode == "planned" and (self.allocator is not Method.WLS or backend != "python"):
            raise InputError(f"reaction_compensation='planned' needs allocator 'wls' and backend 'python' (got "
                             f"{self.allocator.value!r}, {backend!r})")
        #: ``""`` (none), ``"rate"`` or ``"planned"``; ``reaction_compensation`` is its truth.
        self.reaction_mode = mode
        self.reaction_compensation = bool(mode)
        if self.reaction_compensation and self.actuators.servo is not ServoModel.SECOND_ORDER:
            raise InputError("reaction_compensation needs second-order planning servos (the full model's): "
                             "actuators=Actuators.realistic(params, servo='second-order')")
        self._estimate = mode == "rate"
        self.state_names: tuple[str, ...] = tuple(f"{n}_prev" for n in INPUT_NAMES) + (
            _INTEGRAL_NAMES if self.integral else ()) + (_ESTIMATE_NAMES if self._estimate else ())

    def __repr__(self) -> str:
        comp = {"": "", "rate": ", reaction_compensation=True", "planned": ", reaction_compensation='planned'"}[
            self.reaction_mode]
        extra = "".join(f", {k}={v!r}" for k, v, default in (
            ("priority", self.priority.value, "weighted"), ("backend", self.backend, "python"),
            ("actuators", self.actuators.servo.value + " servos", ServoModel.FIRST_ORDER.value + " servos"))
            if v != default)
        return f"AllocationController(gains={self.gains!r}, allocator={self.allocator.value!r}{extra}{comp})"

    def initial_state(self) -> np.ndarray:
        """``u_prev`` = the level-hover command (speed capped at omega_max), integrators 0."""
        w = min(self.params.hover_speed, self._plan.omega_max)
        z = np.zeros(len(self.state_names))
        z[_U_PREV][OMEGA] = np.multiply(SPIN_SIGNS, w)
        if self._estimate:  # the actuators at hover, at rest
            z[_ESTIMATE][OMEGA] = z[_U_PREV][OMEGA]
        return z

    def __call__(self, t: float, x, z, ref: Setpoint, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Command ``u_cmd`` (8,) and the next internal state; see :meth:`step`."""
        _, u_cmd, z_next = self._step(t, x, z, ref, dt)
        return u_cmd, z_next

    def step(self, t: float, x, z, ref: Setpoint, dt: float) -> tuple[Allocation, np.ndarray]:
        """Like ``__call__`` but returns the whole :class:`Allocation` (saturation, limits).

        Parameters
        ----------
        t : float, s (unused: the laws are time-invariant)
        x : (12,) measured full state
        z : (8,) or (11,) internal state (``initial_state()`` at t = 0)
        ref : Setpoint — ``ref.x`` position, attitude, body velocity and rates wanted
        dt : float, s — controller period (integrates the position error)

        ``z_next`` starts with the next ``u_prev``: the command (``exact``), or the estimated
        actual input at ``t + dt`` (incremental allocators).
        """
        alloc, _, z_next = self._step(t, x, z, ref, dt)
        return alloc, z_next

    def _step(self, t, x, z, ref, dt):
        P, G = self.params, self.gains
        x = real_array(x, "x", finite=False)
        z = real_array(z, "z", finite=False)
        instance(ref, Setpoint, "ref")
        if x.shape != (N_STATES,):
            raise InputError(f"x must have shape (12,), got {x.shape}")
        if z.shape != (len(self.state_names),):
            raise InputError(f"z must have shape ({len(self.state_names)},), got {z.shape}")
        if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, (int, float, np.integer, np.floating)) \
                or not (MIN_DT <= dt <= _MAX_PERIOD):  # (NaN integrators; 1e-300 divided by zero)
            raise InputError(f"dt = {shown(dt)}: the controller period must be from {MIN_DT:g} to {_MAX_PERIOD:g} s")
        xs, rs = x.tolist(), ref.x.tolist()
        omega, vb = xs[RATES], xs[VELOCITY]
        R = rotation_rows(*xs[EULER])
        Rd = rotation_rows(*rs[EULER])

        # Position loop, inertial frame -> thrust force in the body frame.
        kp, kd, ki = G.position_gains
        vI = _mv(R, vb)
        vrI = _mv(Rd, rs[VELOCITY])
        ep = [a - b for a, b in zip(xs[POSITION], rs[POSITION])]
        zi = z[_INTEGRATORS].tolist() if self.integral else (0.0, 0.0, 0.0)
        a_des = [-kp * ep[i] - kd * (vI[i] - vrI[i]) - ki * zi[i] for i in range(3)]
        FI = [P.m * a_des[0], P.m * a_des[1], P.m * (a_des[2] + P.g)]
        FD = drag_force(vb, P).tolist()
        FB = [v - d for v, d in zip(_mtv(R, FI), FD)]

        # Attitude loop on SO(3): e_R = vee(E - Eᵀ)/2 with E = R_dᵀ R.
        E = [[Rd[0][i] * R[0][j] + Rd[1][i] * R[1][j] + Rd[2][i] * R[2][j] for j in range(3)]
             for i in range(3)]
        eR = (0.5 * (E[2][1] - E[1][2]), 0.5 * (E[0][2] - E[2][0]), 0.5 * (E[1][0] - E[0][1]))
        wd = _mtv(E, rs[RATES])  # Rᵀ R_d ω_d = Eᵀ ω_d
        ew = [omega[i] - wd[i] for i in range(3)]
        wn = (G.attitude_omega, G.attitude_omega, G.yaw_omega)
        ze = (G.attitude_zeta, G.attitude_zeta, G.yaw_zeta)
        acc = [-wn[i] * wn[i] * eR[i] - 2.0 * ze[i] * wn[i] * ew[i] for i in range(3)]
        J = (P.Jxx, P.Jyy, P.Jzz)
        Jw = [J[i] * omega[i] for i in range(3)]
        u_prev = z[_U_PREV]
        gyro = gyroscopic_moment(omega, u_prev[OMEGA], u_prev[ALPHA], P).tolist()
        p, q, r = omega
        wxJw = (q * Jw[2] - r * Jw[1], r * Jw[0] - p * Jw[2], p * Jw[1] - q * Jw[0])
        M = [J[i] * acc[i] + wxJw[i] - gyro[i] for i in range(3)]
        if self._estimate:
            est = z[_ESTIMATE].tolist()
            M = [m + h for m, h in zip(M, _tilt_hdot(P.JM, est[0:4], est[4:8], est[8:12]))]

        z_next = np.empty_like(z)
        if self.allocator is Method.EXACT:
            alloc = allocate(FB, M, self._plan, weights=self.weights, idle_alpha=u_prev[ALPHA])
            u_cmd = np.array(alloc.u)
            z_next[_U_PREV] = alloc.u
        else:
            alloc, u_cmd, z_next[_U_PREV] = self._incremental(FB, M, u_prev, dt)
        if self.integral:
            zi = z[_INTEGRATORS]
            z_next[_INTEGRATORS] = zi if alloc.saturated else zi + dt * np.asarray(ep)
        if self._estimate:
            z_next[_ESTIMATE] = _propagate(self.actuators, est, self.actuators.saturate_command(u_cmd.tolist())[0], dt)
        return alloc, u_cmd, z_next

    def _incremental(self, FB, M, u_now, dt):
        """Allocation, command and estimated actual input at ``t + dt`` (module docstring)."""
        P, act = self.params, self.actuators
        if act.kind is ActuatorModel.IDEAL:
            alloc = allocate(FB, M, self._plan, u_now=u_now, method=self.allocator, priority=self.priority)
            return alloc, np.array(alloc.u), alloc.u
        alloc = allocate(FB, M, P, u_now=u_now, dt=dt, method=self.allocator, priority=self.priority,
                         actuators=act, backend=self.backend, tilt_reaction=self.reaction_mode == "planned")
        target, now = alloc.u.tolist(), u_now.tolist()
        cmd, est = [0.0] * 8, [0.0] * 8
        wmax, A, r = act.omega_max, act.alpha_max, act.tilt_rate_max
        invert = act.servo is not ServoModel.SECOND_ORDER  # see "Motor lag under the full model"
        for i in range(4):
            s, w0 = SPIN_SIGNS[i], min(abs(now[i]), wmax)
            c = (_inc.rotor_command(w0, abs(target[i]), dt, act.tau_up, act.tau_down, wmax) if invert
                 else min(abs(target[i]), wmax))
            tau = act.tau_up if c > w0 else act.tau_down
            cmd[i], est[i] = s * c, s * (c + (w0 - c) * math.exp(-dt / tau))
            a0 = min(max(now[4 + i], -A), A)
            cmd[4 + i] = _inc.servo_command(a0, target[4 + i], dt, act.tau_servo, r, A)
            est[4 + i] = _inc.servo_response(a0, cmd[4 + i], dt, act.tau_servo, r)
        return alloc, np.array(cmd), est


def reaction_mode(value) -> str:
    """``reaction_compensation`` (True, False, ``"rate"``, ``"planned"``; numpy bools too) as
    ``""`` (none), ``"rate"`` or ``"planned"``; anything else a one-line :class:`InputError`."""
    if isinstance(value, str) and value in ("rate", "planned"):
        return str(value)
    if isinstance(value, (bool, np.bool_)):
        return "rate" if value else ""
    raise InputError(f"reaction_compensation = {shown(value)}: must be True, False, 'rate' or 'planned'")


def _tilt_hdot(JM: float, Om, al, ald) -> list[float]:
    """``J_M Σ Ω_i α̇_i ∂n_i/∂α_i`` (N m, body frame): the tilt part of ``ḣ``, with the rotor axes
    ``n_1 = (sin α1, 0, cos α1)``, ``n_2 = (0, sin α2, cos α2)``, ``n_3 = (-sin α3, 0, cos α3)``,
    ``n_4 = (0, -sin α4, cos α4)`` (``model.rotor_axes``)."""
    w = [JM * o * d for o, d in zip(Om, ald)]
    s, c = [math.sin(a) for a in al], [math.cos(a) for a in al]
    return [w[0] * c[0] - w[2] * c[2], w[1] * c[1] - w[3] * c[3], -(((w[0] * s[0] + w[1] * s[1]) + w[2] * s[2]) + w[3] * s[3])]


def _propagate(act: Actuators, y: list[float], c: list[float], dt: float) -> list[float]:
    """The actuator state ``y`` (12: Ω, α, α̇) after ``dt`` under the saturated command ``c``: RK4
    steps of at most 1 ms of :meth:`Actuators.rates`."""
    n = max(1, math.ceil(dt / 1e-3 - 1e-9))
    h = dt / n
    for _ in range(n):
        k1 = act.rates(y, c)
        k2 = act.rates([a + 0.5 * h * k for a, k in zip(y, k1)], c)
        k3 = act.rates([a + 0.5 * h * k for a, k in zip(y, k2)], c)
        k4 = act.rates([a + h * k for a, k in zip(y, k3)], c)
        y = [a + h / 6.0 * (((p + 2.0 * q) + 2.0 * r) + w) for a, p, q, r, w in zip(y, k1, k2, k3, k4)]
    return y


def _mv(R, v):
    return [R[i][0] * v[0] + R[i][1] * v[1] + R[i][2] * v[2] for i in range(3)]


def _mtv(R, v):
    return [R[0][i] * v[0] + R[1][i] * v[1] + R[2][i] * v[2] for i in range(3)]
