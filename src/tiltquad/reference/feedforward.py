"""Feedforward by inverse dynamics: the inputs that make the model fly a pose trajectory exactly.

For a :class:`~tiltquad.reference.pose.PoseSample` the body must feel (eqs. 1–2 and 6)

    F = m (v̇_B + ω × v_B)            M = J ω̇ + ω × (J ω)

of which the rotors' thrust and drag torque (the allocatable part, :mod:`tiltquad.control.allocation`)
supply ``F - F_D - F_G`` and ``M - M_G``: drag ``F_D`` on the air-relative velocity
``v_B - Rᵀ w`` (``w`` the wind), gravity ``F_G`` and the gyroscopic moment ``M_G``. The
motion-dependent part comes from the model's own terms of :func:`tiltquad.model.body_wrench`
(``drag_force``, ``gravity_force``, ``gyroscopic_moment``), so the feedforward inverts exactly
the model the simulator flies.
``M_G`` depends on the rotor speeds and tilts, i.e. on the answer: a fixed-point iteration
(allocate, recompute ``M_G``, allocate again) converges in a few steps because the rotors'
momentum is small (``JM Ω`` against ``J ω̇``); it stops when the input changes by less than
1e-13 relative. The result satisfies ``tiltquad.dynamics(x_ref, u_ff) = ẋ_ref`` to rounding
whenever the allocation is exact (not saturated).

Actuator lag
------------
:func:`lead_command` turns the wanted *actual* input ``u_ff(t)`` into the command that first-order
actuators (:mod:`tiltquad.actuators`) track: ``c = u + τ u̇``, with ``τ = tau_up`` for a
rotor that speeds up, ``tau_down`` when it slows down, ``tau_servo`` for a tilt (the tilt-rate
limit is not inverted: :func:`tiltquad.reference.feasibility` reports where the trajectory
exceeds it). ``u̇`` is a central difference of the feedforward (step ``lead_step``, default 2 ms).
"""

from __future__ import annotations

import math

import numpy as np

from .._check import instance, positive, real_array
from ..control.allocation import Allocation, allocate
from ..control.base import Setpoint
from ..model import drag_force, gravity_force, gyroscopic_moment, rotation_matrix
from ..params import VehicleParams
from ..state import ALPHA, EULER, OMEGA, RATES
from .pose import PoseSample, PoseTrajectory

__all__ = ["feedforward", "rotor_wrench_needed", "lead_command", "TrajectoryReference", "MAX_ITERATIONS"]

#: Most fixed-point iterations on the gyroscopic moment.
MAX_ITERATIONS = 30
_TOL = 1e-10


def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def feedforward(params: VehicleParams, sample: PoseSample, *, wind=None, weights=None, guess=None,
                tol: float = 1e-13, locked_tilts: bool = False, moment_offset=None) -> Allocation:
    """The allocation whose input ``u`` (8,) makes the model follow ``sample`` exactly.

    Parameters
    ----------
    params : VehicleParams
    sample : PoseSample
    wind : (3,) array, optional
        Inertial air velocity at ``sample.t``, m/s; default still air.
    weights : (8,) array, optional
        Allocation weights (:func:`tiltquad.control.allocation.allocate`).
    guess : (8,) array, optional
        Starting input of the fixed-point iteration (e.g. the feedforward a moment earlier);
        default level hover. Changes the result only within ``tol``.
    tol : float
        Stop when an iteration changes the input by at most ``tol`` relative (default 1e-13).
    moment_offset : (3,) array, optional
        Added to the moment requested from the rotors, N m (the full-fidelity correction of
        :class:`TrajectoryReference`).
    locked_tilts : bool
        A standard quadcopter (tilts locked at 0): the horizontal body force is dropped from the
        request (it cannot be produced), so the allocation keeps every tilt at 0 and meets the
        vertical force and the moments exactly; the trajectory is then not flown exactly unless
        its attitude makes the horizontal force vanish (:func:`~tiltquad.reference.pose.quadcopter_trajectory`).

    Returns
    -------
    Allocation
        ``saturated`` is set when the trajectory asks for more than the actuators can give (then
        the model does not follow it exactly).
    """
    instance(params, VehicleParams, "params")
    instance(sample, PoseSample, "sample")
    P = params
    if moment_offset is not None:
        moment_offset = real_array(moment_offset, "moment_offset", 3)
    if guess is None:
        u = np.zeros(8)
        u[OMEGA] = np.multiply((1.0, -1.0, 1.0, -1.0), min(P.hover_speed, P.omega_max))
    else:
        u = np.array(real_array(guess, "guess", 8))
    alloc = None
    for _ in range(MAX_ITERATIONS):
        need = rotor_wrench_needed(P, sample, u, wind=wind, moment_offset=moment_offset)
        F_alloc = need[:3]
        if locked_tilts:
            F_alloc[:2] = 0.0
        alloc = allocate(F_alloc, need[3:], P, weights=weights, idle_alpha=u[ALPHA])
        change = np.max(np.abs(alloc.u - u))
        u = np.array(alloc.u)
        if change <= tol * max(1.0, np.max(np.abs(u))):
            break
    return alloc


def rotor_wrench_needed(params: VehicleParams, sample: PoseSample, u, *, wind=None, moment_offset=None) -> np.ndarray:
    """The rotor wrench ``[F, M]`` (6,), body frame, N and N m, that makes the model follow
    ``sample``: ``m (v̇_B + ω × v_B)`` and ``J ω̇ + ω × J ω`` (plus ``moment_offset``) minus what the
    model adds besides the rotors' thrust and drag torque (drag on the air-relative velocity,
    gravity, the gyroscopic moment of the rotors at the inputs ``u`` (8,)): the terms of
    :func:`tiltquad.model.body_wrench` other than the thrust and the rotor drag torque, from the
    model's own functions (``F_D + F_G`` and ``M_G``)."""
    P = params
    x = sample.state()
    w, vb = sample.omega, sample.velocity_body
    J = np.array([P.Jxx, P.Jyy, P.Jzz])
    F_need = P.m * (sample.velocity_body_dot + _cross(w, vb))
    M_need = J * sample.omega_dot + _cross(w, J * w)
    if moment_offset is not None:
        M_need = M_need + moment_offset
    u = np.asarray(u, dtype=np.float64)
    euler = x[EULER]
    v_rel = vb if wind is None else vb - rotation_matrix(euler).T @ np.asarray(wind, dtype=np.float64)
    F_rest = drag_force(v_rel, P) + gravity_force(euler[0], euler[1], P)
    M_rest = gyroscopic_moment(w, u[OMEGA], u[ALPHA], P)
    return np.concatenate([F_need - F_rest, M_need - M_rest])


def lead_command(params: VehicleParams, u: np.ndarray, u_dot: np.ndarray, *, tau_servo: float,
                 u_ddot=None, servo=None) -> np.ndarray:
    """Command ``c`` that the actuators turn into ``u`` (module docstring).

    Rotors: ``c = Ω + τ Ω̇``. Tilts: ``c = α + tau_servo α̇`` (first-order servo), or with
    ``servo = (ω_n, ζ)`` (rad/s, -; the second-order servo, ``α̈ = ω_n² (c - α) - 2 ζ ω_n α̇``)
    ``c = α + (2 ζ / ω_n) α̇ + α̈ / ω_n²``, which needs ``u_ddot`` (8,).
    """
    c = np.array(u, dtype=np.float64)
    for i in range(4):
        up = abs(u[i] + 1e-9 * u_dot[i]) > abs(u[i])
        c[i] += (params.tau_up if up else params.tau_down) * u_dot[i]
    if servo is None:
        c[ALPHA] += tau_servo * np.asarray(u_dot)[ALPHA]
    else:
        wn, zeta = servo
        c[ALPHA] += (2.0 * zeta / wn) * np.asarray(u_dot)[ALPHA] + np.asarray(u_ddot)[ALPHA] / (wn * wn)
    return c


class TrajectoryReference:
    """A :data:`~tiltquad.control.base.Reference` for :func:`tiltquad.simulate`: t -> Setpoint.

    ``Setpoint.x`` is the reference state ``[ω, η, v_B, p]`` and ``Setpoint.u`` the feedforward
    input, lead-compensated for actuator lag when ``lead`` (realistic actuators).

    Parameters
    ----------
    params : VehicleParams
    trajectory : PoseTrajectory
    lead : bool
        Add ``τ u̇`` (:func:`lead_command`); use with realistic actuators.
    tau_servo : float, s
        Servo time constant the lead assumes (default :data:`tiltquad.actuators.DEFAULT_TAU_SERVO`).
    locked_tilts : bool
        Feedforward for a standard quadcopter (tilts locked at 0): see :func:`feedforward`.
    lead_step : float, s
        Central-difference step of ``u̇`` and ``u̇̇`` (default the usual controller period, so
        that neighbouring updates share evaluations).
    servo : (float, float), optional
        ``(ω_n, ζ)`` of a second-order tilt servo (``fidelity="full"``); default first order.
    pose : PoseTrajectory, optional
        The pose the flight is judged against, when it differs from ``trajectory`` (the
        locked-tilt quadcopter flies another attitude); default ``trajectory``. Recorded in the
        run folder (``pose_reference.csv``) for the report's ghost vehicle and tracking errors.
    full : bool
        Correct the feedforward for the ``"full"`` fidelity's moment balance
        (:func:`tiltquad.fidelity.dynamics_full`: reaction torques, ``J(α)``): with the input
        rates from the central differences, the rotor moment is raised by ``J (ω̇_ref - ω̇_full)``
        three times. Not exact (the rates are the quasi-static feedforward's), but the residual
        is second order in those torques.
    """

    def __init__(self, params: VehicleParams, trajectory: PoseTrajectory, *, lead: bool = False,
                 tau_servo: float | None = None, locked_tilts: bool = False, lead_step: float = 2e-3,
                 servo=None, full: bool = False, pose: PoseTrajectory | None = None) -> None:
        from ..actuators import DEFAULT_TAU_SERVO

        instance(params, VehicleParams, "params")
        instance(trajectory, PoseTrajectory, "trajectory")
        self.params, self.trajectory, self.lead = params, trajectory, bool(lead)
        self.pose = trajectory if pose is None else instance(pose, PoseTrajectory, "pose")
        self.tau_servo = DEFAULT_TAU_SERVO if tau_servo is None else positive(tau_servo, "tau_servo")
        self.locked_tilts = bool(locked_tilts)
        self.lead_step = positive(lead_step, "lead_step")
        self.full = bool(full)
        self.servo = None if servo is None else (positive(servo[0], "servo omega_n"), positive(servo[1], "servo zeta"))
        # Memo of recent feedforwards by time (ns) and the warm start of the fixed point: both
        # change results only within the fixed point's tolerance _TOL.
        self._memo: dict[int, np.ndarray] = {}

    def inputs(self, t: float) -> np.ndarray:
        """Feedforward actual input at ``t`` (8,), to a relative 1e-10."""
        key = round(t * 1e9)
        u = self._memo.get(key)
        if u is None:
            guess = self._memo[next(reversed(self._memo))] if self._memo else None
            u = np.array(feedforward(self.params, self.trajectory.sample(t), guess=guess, tol=_TOL,
                                     locked_tilts=self.locked_tilts).u)
            if len(self._memo) >= 8:
                self._memo.pop(next(iter(self._memo)))
            self._memo[key] = u
        return u.copy()

    def __call__(self, t: float) -> Setpoint:
        """The reference at ``t`` (s)."""
        s = self.trajectory.sample(t)
        u = self.inputs(t)
        if self.lead:
            h = self.lead_step
            up, um = self.inputs(t + h), self.inputs(t - h)
            u_dot, u_ddot = (up - um) / (2.0 * h), (up - 2.0 * u + um) / (h * h)
            if self.full:
                u = self._full(s, u, u_dot, u_ddot)
            u = lead_command(self.params, u, u_dot, tau_servo=self.tau_servo, u_ddot=u_ddot, servo=self.servo)
        return Setpoint(x=s.state(), u=u)

    def _full(self, s: PoseSample, u, u_dot, u_ddot) -> np.ndarray:
        from ..fidelity import dynamics_full

        P = self.params
        J = np.array([P.Jxx, P.Jyy, P.Jzz])
        x, offset = s.state(), np.zeros(3)
        for _ in range(3):
            w_dot = dynamics_full(x, u, P, u_rate=u_dot, alpha_accel=u_ddot[ALPHA])[RATES]
            offset = offset + J * (s.omega_dot - w_dot)
            u = np.array(feedforward(P, s, guess=u, tol=_TOL, locked_tilts=self.locked_tilts,
                                     moment_offset=offset).u)
        return u


def feasibility(params: VehicleParams, trajectory: PoseTrajectory, *, step: float = 0.01) -> dict:
    """Where the trajectory's feedforward leaves the actuators' limits.

    Samples every ``step`` s; returns ``feasible`` (bool), ``saturated_times`` (s, list),
    ``first_message`` (the allocation's explanation at the first saturated sample, or ``""``),
    ``peak_speed_fraction`` (largest ``|Ω| / omega_max``), ``peak_tilt_deg`` and
    ``peak_tilt_rate`` (rad/s, finite differences, against ``tilt_rate_max``).
    """
    n = max(1, int(math.ceil(trajectory.duration / step)))
    times = np.linspace(0.0, trajectory.duration, n + 1)
    sat, msg, us = [], "", []
    for t in times:
        a = feedforward(params, trajectory.sample(float(t)))
        us.append(np.array(a.u))
        if a.saturated:
            sat.append(float(t))
            msg = msg or a.message
    U = np.array(us)
    rate = np.abs(np.diff(U[:, ALPHA], axis=0)).max() / (times[1] - times[0]) if n else 0.0
    return {"feasible": not sat and rate <= params.tilt_rate_max, "saturated_times": sat, "first_message": msg,
            "peak_speed_fraction": float(np.abs(U[:, OMEGA]).max() / params.omega_max),
            "peak_tilt_deg": float(np.degrees(np.abs(U[:, ALPHA]).max())), "peak_tilt_rate": float(rate)}
