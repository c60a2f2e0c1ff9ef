"""Actuator faults in the simulator and the controller that flies through them (issue 12, item 4).

Faults
------
:class:`RotorFailure` (rotor ``k`` stops at time ``t``) and :class:`ServoStuck` (servo ``k``
freezes at time ``t`` at the tilt it has then). :func:`tiltquad.simulate` applies them to the
*held saturated command* at every controller update from the fault's step on, so the actuator
models do the physics:

* a stopped rotor is commanded ``Ω = 0``: with realistic actuators its speed decays with the
  motor's spin-down time constant ``tau_down``; with ideal ones it stops at once;
* a stuck servo is commanded its own actual tilt at the fault time (realistic actuators: the
  first-order, rate-limited servo then stays exactly there; ideal: the last command).

The raw controller command is recorded unchanged (``Trajectory.u_cmd``); the actual values show
the fault. A fault time must lie on the controller grid (a multiple of ``controller_dt``).

Reconfiguration
---------------
:func:`recovery_controller` returns a :class:`ReconfiguringController`: the nominal controller
until ``t + detection_delay`` (default 20 ms), then a controller for the post-failure hover from
:func:`tiltquad.envelope.failed_hover`, with the lost actuator dropped from the allocation (its
command forced to the fault's value):

* ``hover_kind="strict"``: an LQI designed at the strict hover (the lost actuator's Bryson
  deviation made negligible), the reference attitude moving to it along a minimum-jerk profile;
* ``hover_kind="relaxed"`` (rotor failures): :class:`RelaxedHoverController` to the relaxed
  (spinning) hover that spins the way the drag torque turns the vehicle (``failed_hover(...,
  spin="natural")``).

After a *rotor* failure the only strict hover of the default vehicle is rolled (or pitched) 79.3°
(the drag torque of the opposite rotor must be balanced by tilting); flown from level hover the
LQI never reaches it (the vehicle tumbles in yaw and hits the ground ~1.3 s after the failure).
The relaxed hover (rotor 1 lost: +34.9 rad/s, attitude (0.10°, 7.49°), margin 0.291) is
reached for all four rotors, as images of one flight under the vehicle's symmetries: 5 s after
the failure 2.5 mm of altitude lost, 0.19 m from the hover point and 0.91° from the hover's roll
and pitch, the body z axis never more than 34° from the vertical (targets 1 m, 0.3 m, 2°).
docs/failures.md gives the physics (a 5-dimensional reachable wrench, one-sided pitch until the
vehicle spins) and the Monte Carlo over the default uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..control.base import Controller, Setpoint
from ..errors import InputError
from ..params import VehicleParams
from ..state import ALPHA, EULER, INPUT_NAMES, POSITION, RATES, VELOCITY

__all__ = ["RotorFailure", "ServoStuck", "Fault", "check_faults", "apply_faults", "ReconfiguringController",
           "FAILURE_SCENARIOS", "failure_scenario", "run_failure_scenario", "RelaxedHoverController",
           "RELAXED_WEIGHTS", "recovery_controller", "DETECTION_DELAY", "body_up"]

#: Default time between a fault and the controller's reconfiguration, s.
DETECTION_DELAY = 0.02


def _rotor(k) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= int(k) <= 4:
        raise InputError(f"fault rotor {repr(k)[:80]}: must be an integer 1..4")
    return int(k)


def _time(t) -> float:
    try:
        v = float(t)
    except (TypeError, ValueError):
        raise InputError(f"fault time {repr(t)[:80]}: must be a number of seconds") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise InputError(f"fault time {v!r} s: must be finite and >= 0")
    return v


@dataclass(frozen=True)
class RotorFailure:
    """Rotor ``rotor`` (1..4) stops at ``time`` (s)."""

    rotor: int
    time: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotor", _rotor(self.rotor))
        object.__setattr__(self, "time", _time(self.time))


@dataclass(frozen=True)
class ServoStuck:
    """Servo ``rotor`` (1..4) freezes at ``time`` (s) at its tilt at that time."""

    rotor: int
    time: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotor", _rotor(self.rotor))
        object.__setattr__(self, "time", _time(self.time))


Fault = RotorFailure | ServoStuck


def check_faults(faults, dt: float, M: int, n_steps: int) -> tuple[tuple[Fault, int], ...]:
    """Validated ``(fault, step)`` pairs; each fault's step a multiple of ``M`` (controller grid)
    and before the flight's last step ``n_steps`` (a fault at or after ``t_final`` would never act)."""
    if faults is None:
        return ()
    if isinstance(faults, (RotorFailure, ServoStuck)):
        faults = [faults]
    try:
        items = list(faults)
    except TypeError:
        raise InputError(f"faults = {repr(faults)[:80]}: must be a list of RotorFailure / ServoStuck") from None
    out = []
    for f in items:
        if not isinstance(f, (RotorFailure, ServoStuck)):
            raise InputError(f"fault {repr(f)[:80]}: must be a RotorFailure or a ServoStuck")
        k = round(f.time / dt)
        if abs(k * dt - f.time) > 1e-9 * max(1.0, f.time) or k % M:
            raise InputError(f"fault time {f.time!r} s: must be a multiple of the controller period {M * dt!r} s")
        if k >= n_steps:
            raise InputError(f"fault time {f.time!r} s: at or after the end of the flight (t_final = "
                             f"{n_steps * dt:.6g} s), so it would never act")
        out.append((f, k))
    return tuple(out)


def apply_faults(faults: tuple[tuple[Fault, int], ...], k: int, c: list[float], actual: Sequence[float] | None,
                 frozen: dict) -> None:
    """Override the held command ``c`` (8, in place) at update step ``k`` for the active faults.

    ``actual`` holds the actuator values ``a`` (8) at step k (None for ideal actuators: the
    command before this update, in ``frozen``, is used); ``frozen`` remembers stuck tilts."""
    for f, kf in faults:
        if k < kf:
            continue
        i = f.rotor - 1
        if isinstance(f, RotorFailure):
            c[i] = 0.0
        else:
            j = ALPHA.start + i
            if j not in frozen:
                frozen[j] = float(actual[j]) if actual is not None else float(frozen.get(("prev", j), c[j]))
            c[j] = frozen[j]


class ReconfiguringController(Controller):
    """``nominal`` before ``t_switch``, ``recovery`` from then on (state: both, concatenated).

    The recovery's command entries in ``forced`` (index -> value) are overridden: the lost
    actuator is dropped from the allocation."""

    def __init__(self, nominal: Controller, recovery: Controller, t_switch: float, forced: dict[int, float]):
        self.nominal, self.recovery, self.t_switch = nominal, recovery, float(t_switch)
        self.forced = dict(forced)
        self._n1 = len(tuple(nominal.state_names))
        self.state_names = tuple("nominal." + s for s in nominal.state_names) + tuple(
            "recovery." + s for s in recovery.state_names)

    def initial_state(self) -> np.ndarray:
        return np.concatenate([np.asarray(self.nominal.initial_state(), float).reshape(-1),
                               np.asarray(self.recovery.initial_state(), float).reshape(-1)])

    def __call__(self, t, x, z, ref, dt):
        z1, z2 = z[..., :self._n1], z[..., self._n1:]
        if t < self.t_switch - 1e-12:
            u, z1n = self.nominal(t, x, z1, ref, dt)
            return u, np.concatenate([np.asarray(z1n, float), z2], axis=-1)
        u, z2n = self.recovery(t, x, z2, ref, dt)
        u = np.array(u, dtype=np.float64)
        for i, v in self.forced.items():
            u[..., i] = v
        return u, np.concatenate([z1, np.asarray(z2n, float)], axis=-1)


def body_up(phi: float, theta: float) -> np.ndarray:
    """The inertial up axis in the body frame, ``Rᵀ e_z = [-sin θ, sin φ cos θ, cos φ cos θ]`` (3,)
    (independent of ψ), for roll ``phi`` and pitch ``theta`` in rad."""
    return np.array([-math.sin(theta), math.sin(phi) * math.cos(theta), math.cos(phi) * math.cos(theta)])


#: Default weights of :class:`RelaxedHoverController`'s allocation, per N of lateral force, of
#: vertical force, and per N m / l of the strong and of the weak horizontal moment (module
#: docstring of the class); the yaw moment has none.
RELAXED_WEIGHTS = (0.5, 5.0, 30.0, 3.0)
_INTEGRAL_BOUND = 1.0     # m s: the position integrator's clamp


class RelaxedHoverController(Controller):
    """Flies a vehicle that has lost rotors to a relaxed (spinning) hover and holds it there.

    After a rotor stops, the wrenches the others reach span 5 of 6 dimensions: one linear
    combination is fixed by the rest (rotor 1 lost: ``Mz = c Fz - (2c/l)(My - c Fy)``, with
    ``c = b/kp``), so the yaw moment cannot be commanded and the drag torque spins the vehicle
    up, and the moment about the axis the lost rotor's thrust acted on (``My`` for rotors 1 and
    3, ``Mx`` for 2 and 4) is one-sided without spin (``My >= c Fy``: the other sign costs
    lateral force). The law, every period, in the body frame, with ``b = Rᵀ e_z`` and the spin
    ``r_s = ω · b``:

    * **Position** (inertial): ``a = -ω_p² e - 2 ω_p v - k_ip ∫ s e`` horizontally
      (``|a_h| <= a_max``), ``-ω_z² e_z - 2 ω_z v_z - k_ip ∫ s e_z`` vertically, at least
      ``-g/2`` (the force never points down: that would turn the vehicle over; the integral,
      clamped at 1 m s, runs only as the vehicle spins: it takes out the wind and the thrust
      coefficient's error); ``F_I = m (a + g e_z)``.
    * **Spin blend** ``s``: the smoothstep of ``|r_s|`` from ``spin_blend[0]`` to
      ``spin_blend[1]`` (rad/s). At ``s = 0`` (not yet spinning) the rotor tilts point the force
      anywhere: ``F_B = Rᵀ F_I``, and the body is held level. At ``s = 1`` the force is
      ``|F_I|`` along the hover's body axis ``b*`` and the attitude loop turns ``b*`` onto
      ``F_I``: the position is held by tilting the spin axis (Mueller & D'Andrea 2014), and the
      body-frame tilt commands stay steady instead of turning with the spin (5.6 Hz at
      35 rad/s, faster than 10 rad/s servos follow). ``F_B = (1 - s) Rᵀ F_I + s |F_I| b_ref -
      F_drag(v_B)``.
    * **Reduced attitude**: target ``b_ref = unit((1 - s) e_z + s b*)``, measured
      ``n = Rᵀ unit((1 - s) e_z + s F̂_I)``; ``ω_d = r_s n + k_1 b_ref × n`` (the spin left
      free), ``ω̇_d = k_2 (ω_d - ω + k_ib ∫ s (ω_d - ω)_⊥)``, ``M = J ω̇_d + ω × J ω -
      M_G(ω, u_prev)`` (the rotors' gyroscopic moment at the previous command, kept in ``z``;
      ``⊥``: across ``n``; the integral, clamped at ``rate_bound``, takes out the inversion's
      error ``r² ΔJ`` of a mis-known inertia, 0.13 N m at 33 rad/s for 10 %).
    * **Allocation**: the working rotors' forces ``f`` (tangential and axial for a free servo,
      the thrust along the frozen direction for a stuck one) minimise
      ``|W (G f - [F_B, M])|² + 1e-12 |f|²`` with axial components in ``[0, T_max]``,
      tangential in ``[-T_max, T_max]`` (``scipy.optimize.lsq_linear``, bvls), ``G`` the
      wrench map of :func:`tiltquad.envelope.wrench_set`, and have no component in the null
      space of ``G`` (forces that cancel, such as opposite tangential forces of rotors 2 and 4:
      projected out, so the solution is unique); then each rotor's thrust is capped at
      ``T_max`` and its tilt at ``±alpha_max``. ``W``: :data:`RELAXED_WEIGHTS` (lateral force,
      vertical force, strong and weak moment; yaw 0). The weak moment's weight is what trades
      the body's pitch-up just after the failure against lateral force: 6× the lateral force's
      is the measured sweet spot (2× tumbles, 18× tumbles; docs/failures.md).

    The relaxed hover is a closed-loop equilibrium (``b = b_ref = b*``, ``ω = r b*``, the force
    ``m g b*``); its spin settles where the fixed combination gives zero yaw moment. The law is
    equivariant under the vehicle's symmetries, so the four single failures fly as images of one
    flight (``tests/test_faults.py``).

    Parameters
    ----------
    params : VehicleParams
        The vehicle the controller is designed for.
    relaxed : RelaxedHover
        The post-failure hover (its body-frame axis ``b*`` is the target).
    failed_rotors : sequence of int
        Rotor numbers 1..4 that no longer produce thrust.
    position : 3 floats, m
        The hover point.
    stuck_tilts : mapping rotor -> tilt (rad), optional
    weights : 4 floats, optional
        :data:`RELAXED_WEIGHTS` by default.
    omega_p, omega_z : float, rad/s
        Horizontal and vertical position bandwidths (critically damped).
    k_1, k_2 : float, 1/s
        Reduced-attitude and rate gains.
    spin_blend : (float, float), rad/s
    a_max : float, m/s²
    k_ip : float, 1/s³
        Position integral gain.
    k_ib, rate_bound : float, 1/s and rad
        Gain and clamp of the integral across the spin axis.

    The controller state ``z`` (14,) is the previous command (8), the position integral (3) and
    the rate integral (3).
    """

    def __init__(self, params: VehicleParams, relaxed, failed_rotors: Sequence[int], position, *,
                 stuck_tilts: dict[int, float] | None = None, weights=RELAXED_WEIGHTS, omega_p: float = 1.5,
                 omega_z: float = 2.0, k_1: float = 8.0, k_2: float = 35.0, spin_blend=(5.0, 15.0),
                 a_max: float = 4.0, k_ip: float = 0.5, k_ib: float = 1.0, rate_bound: float = 0.3) -> None:
        from collections.abc import Mapping

        from .._check import instance, nonnegative, positive, real_number, real_vector
        from ..envelope import wrench_set
        from ..envelope.relaxed import RelaxedHover

        instance(params, VehicleParams, "params")
        instance(relaxed, RelaxedHover, "relaxed")
        try:
            failed = tuple(sorted({_rotor(k) for k in failed_rotors}))
        except TypeError:
            raise InputError(f"failed_rotors = {failed_rotors!r:.60}: must be rotor numbers 1..4") from None
        if not failed:
            raise InputError("RelaxedHoverController needs at least one failed rotor")
        if len(failed) == 4:
            raise InputError("failed_rotors = (1, 2, 3, 4): no rotor left to fly on")
        if any(float(relaxed.u[k - 1]) != 0.0 for k in failed):
            raise InputError(f"relaxed: the hover spins rotor(s) {failed} that failed (a hover of another case)")
        if stuck_tilts is not None and not isinstance(stuck_tilts, Mapping):
            raise InputError(f"stuck_tilts = {stuck_tilts!r:.60}: must be a mapping rotor -> tilt (rad)")
        stuck = {_rotor(k): real_number(v, f"stuck tilt of rotor {k}") for k, v in (stuck_tilts or {}).items()}
        ws = wrench_set(params, failed_rotors=failed, stuck_tilts=stuck or None)
        w = real_vector(weights, "weights", 4)
        if (any(isinstance(v, (bool, np.bool_)) for v in weights) or min(w) < 0.0 or w[1] == 0.0
                or max(w[2], w[3]) == 0.0):
            raise InputError(f"weights = {weights!r:.60}: must be 4 numbers >= 0 (lateral force, vertical force, "
                             "strong moment, weak moment), the vertical force's and a moment's > 0")
        self.params, self.relaxed = params, relaxed
        self.omega_p, self.omega_z = positive(omega_p, "omega_p"), positive(omega_z, "omega_z")
        self.k_1, self.k_2, self.a_max = positive(k_1, "k_1"), positive(k_2, "k_2"), positive(a_max, "a_max")
        self.k_ip, self.k_ib = nonnegative(k_ip, "k_ip"), nonnegative(k_ib, "k_ib")
        self.rate_bound = positive(rate_bound, "rate_bound")
        lo, hi = real_vector(spin_blend, "spin_blend", 2)
        if not 0.0 <= lo < hi:
            raise InputError(f"spin_blend = {spin_blend!r:.60}: must be 0 <= low < high, rad/s")
        self.spin_blend = (lo, hi)
        self.position = np.array(real_vector(position, "position", 3))
        self.b_star = np.asarray(relaxed.axis, dtype=np.float64)
        weak = {0 if k in (2, 4) else 1 for k in failed}      # the moment each lost thrust acted on
        mw = [w[3] if i in weak else w[2] for i in (0, 1)]
        self._W = np.array([w[0], w[0], w[1], mw[0] / params.l, mw[1] / params.l, 0.0])
        Tm = ws._Tm
        cols, lo_b, hi_b, self._rotors = [], [], [], []
        for i in range(4):
            if i + 1 in failed:
                continue
            G = np.asarray(ws._G[i], dtype=np.float64)
            if i + 1 in stuck:
                a0 = stuck[i + 1]
                cols.append(G @ np.array([math.sin(a0), math.cos(a0)]))
                lo_b.append(0.0), hi_b.append(Tm)
                self._rotors.append((i, a0))
            else:
                cols += [G[:, 0], G[:, 1]]
                lo_b += [-Tm, 0.0]
                hi_b += [Tm, Tm]
                self._rotors.append((i, None))
        self._G = np.column_stack(cols)
        _, sv, Vt = np.linalg.svd(self._G)
        self._null = Vt[int(np.sum(sv > 1e-10 * sv[0])):].T        # forces that make no wrench
        self._A = np.vstack([self._W[:, None] * self._G, 1e-6 * np.eye(self._G.shape[1])])
        self._bounds = (np.array(lo_b), np.array(hi_b))
        self._J = np.diag([params.Jxx, params.Jyy, params.Jzz])
        self._Tm = Tm
        self.state_names = (tuple(f"u_prev.{n}" for n in INPUT_NAMES) + ("int_xE", "int_yE", "int_zE")
                            + ("int_p", "int_q", "int_r"))

    def initial_state(self) -> np.ndarray:
        return np.zeros(14)

    def __call__(self, t, x, z, ref, dt):
        FB, M, z_next = self.wrench_demand(x, z, dt)
        u = self.allocate(FB, M)
        z_next[:8] = u
        return u, z_next

    def wrench_demand(self, x, z, dt: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(force (3,) N, moment (3,) N m, z_next (14,))``: what the law asks of the rotors at
        state ``x`` (12,) with controller state ``z`` (14,: previous command, position and
        attitude integrals), the integrals advanced by ``dt`` s (class docstring; the yaw moment
        is not allocated)."""
        from ..model import drag_force, gyroscopic_moment, rotation_matrix

        P = self.params
        x = np.asarray(x, dtype=np.float64)
        om, vb = x[RATES], x[VELOCITY]
        R = rotation_matrix(x[EULER])
        z = np.array(z, dtype=np.float64)
        e, v = x[POSITION] - self.position, R @ vb
        ez = np.array([0.0, 0.0, 1.0])
        b = R.T @ ez
        spin = float(om @ b)
        lo, hi = self.spin_blend
        s = min(1.0, max(0.0, (abs(spin) - lo) / (hi - lo)))
        s = s * s * (3.0 - 2.0 * s)
        z[8:11] = np.clip(z[8:11] + dt * s * e, -_INTEGRAL_BOUND, _INTEGRAL_BOUND)
        wp, wz = self.omega_p, self.omega_z
        acc = np.array([-wp * wp * e[0] - 2 * wp * v[0], -wp * wp * e[1] - 2 * wp * v[1],
                        -wz * wz * e[2] - 2 * wz * v[2]]) - self.k_ip * z[8:11]
        acc[2] = max(acc[2], -0.5 * P.g)            # never ask for a force pointing down
        ah = math.hypot(acc[0], acc[1])
        if ah > self.a_max:
            acc[:2] *= self.a_max / ah
        FI = P.m * (acc + np.array([0.0, 0.0, P.g]))
        b_ref = (1.0 - s) * ez + s * self.b_star
        b_ref /= np.linalg.norm(b_ref)
        nI = (1.0 - s) * ez + s * FI / np.linalg.norm(FI)
        n = R.T @ (nI / np.linalg.norm(nI))
        FB = (1.0 - s) * (R.T @ FI) + s * np.linalg.norm(FI) * b_ref - drag_force(vb, P)
        om_d = spin * n + self.k_1 * np.cross(b_ref, n)
        de = om_d - om
        z[11:14] = np.clip(z[11:14] + dt * s * (de - (de @ n) * n), -self.rate_bound, self.rate_bound)
        M = (self._J @ (self.k_2 * (de + self.k_ib * z[11:14])) + np.cross(om, self._J @ om)
             - gyroscopic_moment(om, z[:4], z[4:8], P))
        return FB, M, z

    def allocate(self, force, moment) -> np.ndarray:
        """Inputs (8,) of the working rotors for the body ``force`` (3,) N and ``moment`` (3,) N m
        (the weighted bounded least squares of the class docstring); the lost rotors get 0."""
        from scipy.optimize import lsq_linear

        from ..state import SPIN_SIGNS

        P = self.params
        w = np.concatenate([np.asarray(force, dtype=np.float64), np.asarray(moment, dtype=np.float64)])
        rhs = np.concatenate([self._W * w, np.zeros(self._G.shape[1])])
        f = lsq_linear(self._A, rhs, bounds=self._bounds, method="bvls", tol=1e-14).x
        f = np.clip(f - self._null @ (self._null.T @ f), *self._bounds)   # least norm: unique, equivariant
        u = np.zeros(8)
        k = 0
        for i, a0 in self._rotors:
            if a0 is None:
                ft, fa = float(f[k]), float(f[k + 1])
                k += 2
                T, al = math.hypot(ft, fa), math.atan2(ft, fa)
            else:
                T, al = float(f[k]), a0
                k += 1
            u[i] = SPIN_SIGNS[i] * math.sqrt(min(T, self._Tm) / P.kp)
            u[ALPHA.start + i] = min(P.alpha_max, max(-P.alpha_max, al))
        return u


def recovery_controller(params: VehicleParams, nominal: Controller, faults: Iterable[Fault], *,
                        position, detection_delay: float = DETECTION_DELAY, dt: float | None = None,
                        level: Setpoint, actual_tilts: dict[int, float] | None = None, transition: float = 0.5,
                        hover_kind: str = "strict"):
    """``(controller, reference, case)`` for flying through ``faults`` (module docstring).

    Parameters
    ----------
    params : VehicleParams
    nominal : Controller
        Flies until the fault is detected.
    faults : RotorFailure / ServoStuck, one or more
        Their earliest time plus ``detection_delay`` is the switch time.
    position : 3 floats, m
        The hover point to hold after the failure.
    detection_delay : float, s
    dt : float, optional
        Controller period of the strict hover's LQI (digital design), s (the relaxed hover's
        controller is a continuous law evaluated every period).
    level : Setpoint
        The reference before the switch.
    actual_tilts : mapping rotor -> tilt (rad), optional
        The stuck servos' tilts (default: the level hover's tilt of that rotor).
    transition : float, s
        The reference attitude moves from the level one to the post-failure hover's along a
        minimum-jerk profile over this time after the switch (strict hover).
    hover_kind : {"strict", "relaxed"}
        Recover to the strict hover (LQI at it) or to the relaxed, spinning one in the direction
        the drag torque spins the vehicle up (:class:`RelaxedHoverController`; the returned
        reference is then the relaxed state at the hover point, for the record).

    Returns
    -------
    (ReconfiguringController, callable t -> Setpoint, FailureCase)
    """
    from ..control.lqr import LQRController, design_default
    from ..envelope import failed_hover

    faults = list(faults)
    if not faults:
        raise InputError("recovery_controller needs at least one fault")
    delay = _time(detection_delay)
    failed = tuple(sorted({f.rotor for f in faults if isinstance(f, RotorFailure)}))
    stuck = {f.rotor: float((actual_tilts or {}).get(f.rotor, level.u[ALPHA.start + f.rotor - 1]))
             for f in faults if isinstance(f, ServoStuck)}
    if hover_kind not in ("strict", "relaxed"):
        raise InputError(f"hover_kind {hover_kind!r:.80}: must be 'strict' or 'relaxed'")
    if hover_kind == "relaxed" and not failed:
        raise InputError("hover_kind 'relaxed' needs a failed rotor (a stuck servo alone leaves a strict hover)")
    case = failed_hover(params, failed, stuck or None, relaxed=hover_kind == "relaxed",
                        spin="natural" if hover_kind == "relaxed" else "any")
    forced = {i - 1: 0.0 for i in failed}
    forced.update({ALPHA.start + k - 1: a for k, a in stuck.items()})
    t_switch = min(f.time for f in faults) + delay
    if hover_kind == "relaxed":
        if case.relaxed is None:
            raise InputError(f"no relaxed hover after {case.message[:80]}")
        ctrl = RelaxedHoverController(params, case.relaxed, failed, position, stuck_tilts=stuck)
        x_ref = np.array(case.relaxed.x, dtype=np.float64)
        x_ref[POSITION] = ctrl.position
        spin = Setpoint(x=x_ref, u=np.array(case.relaxed.u, dtype=np.float64))
        return (ReconfiguringController(nominal, ctrl, t_switch, forced),
                lambda t: level if t < t_switch - 1e-12 else spin, case)
    if case.strict is None:
        raise InputError(f"no strict hover after {case.message[:80]}: recovery needs one")
    op = case.strict
    from ..control.weights import DEFAULT_TILT_DEVIATION, SPEED_HEADROOM_FRACTION

    u_op = np.asarray(op.u, dtype=np.float64)
    dev = {}
    for i, name in enumerate(INPUT_NAMES):   # Bryson input deviations; ~0 for the lost actuator
        if i in forced:
            dev[name] = 1e-6
        elif i < ALPHA.start:
            head = min(params.omega_max - abs(u_op[i]), abs(u_op[i]))
            dev[name] = max(SPEED_HEADROOM_FRACTION * head, 1e-3 * params.omega_max)
        else:
            dev[name] = DEFAULT_TILT_DEVIATION
    design = design_default(params, op, states="full", integral=("xE", "yE", "zE"), dt=dt, max_deviation=dev)
    ctrl = LQRController(design, params)
    x_ref = np.array(op.x, dtype=np.float64)
    x_ref[POSITION] = np.asarray(position, dtype=np.float64)
    after = Setpoint(x=x_ref, u=np.array(op.u, dtype=np.float64))
    e0, e1 = np.asarray(level.x[EULER], dtype=np.float64), np.asarray(op.x[EULER], dtype=np.float64)

    def reference(t: float) -> Setpoint:
        if t < t_switch - 1e-12:
            return level
        if t >= t_switch + transition:
            return after
        s = (t - t_switch) / transition              # minimum-jerk move of the attitude
        f = s**3 * (10 - 15 * s + 6 * s * s)
        x = after.x.copy()
        x[EULER] = e0 + f * (e1 - e0)
        return Setpoint(x=x, u=after.u)

    return ReconfiguringController(nominal, ctrl, t_switch, forced), reference, case


# ------------------------------------------------------------------ failure scenarios
# Out of the Scenario enum, like the allocation scenarios (the Monte Carlo tolerances, report
# criteria and the CLI's lists iterate over Scenario).
#: ``rotor-failure``: hover at 3 m, rotor K stops at 1 s; ``servo-stuck``: servo K freezes at 1 s.
FAILURE_SCENARIOS = ("rotor-failure", "servo-stuck")


def failure_scenario(name: str, params: VehicleParams, *, rotor: int = 1, t_fault: float = 1.0,
                     altitude: float = 3.0, t_final: float = 6.0):
    """``(ScenarioSpec, [fault])``: level hover at ``altitude`` (m), the fault at ``t_fault`` (s).

    The spec's reference is the level hover (:func:`run_failure_scenario` replaces it by the
    recovery reference); its hold window is the last second."""
    from ..trim import hover
    from .scenarios import ScenarioSpec

    if name not in FAILURE_SCENARIOS:
        raise InputError(f"unknown failure scenario {name!r:.80}; choices: 'rotor-failure', 'servo-stuck'")
    k = _rotor(rotor)
    hv = hover(params)
    x0 = np.array(hv.x, dtype=np.float64)
    x0[POSITION] = (0.0, 0.0, float(altitude))
    level = Setpoint(x=x0, u=hv.u)
    fault = RotorFailure(k, t_fault) if name == "rotor-failure" else ServoStuck(k, t_fault)
    what = f"rotor {k} stops" if name == "rotor-failure" else f"servo {k} freezes"
    spec = ScenarioSpec(name=name, description=f"hover at {altitude:g} m, {what} at {t_fault:g} s", x0=x0,
                        t_final=float(t_final), reference=lambda t: level, holds=((t_final - 1.0, t_final, level),))
    return spec, [fault]


def recovery_metrics(traj, start, hover_x, t_eval: float) -> dict:
    """Recovery measures of a flight ``traj`` (Trajectory) at ``t_eval`` (s; its last sample if it
    stopped earlier): ``start`` (3,) m the hover point, ``hover_x`` (12,) the post-failure hover.

    ``attitude_error_deg``: the larger of the roll and pitch differences, each wrapped to
    (-180°, 180°]; ``tilt_error_deg``: the angle between the body-frame up axes of the flight and
    of the hover (no Euler angles); ``max_tilt_deg``: the largest angle between the body z axis and
    the vertical over the flight (> 90° is a tumble); ``spin_rate_rad_s``: ``|ω|`` at ``t_eval``.
    A relaxed hover has zero velocity (its thrust axis through the CG is vertical), so its circle
    has zero radius and ``position_error_m`` is the distance to the hover point."""
    t, x = traj.t, traj.x
    i = int(np.argmin(np.abs(t - t_eval)))
    hov = np.asarray(hover_x, dtype=np.float64)
    d = (x[i, EULER][:2] - hov[EULER][:2] + math.pi) % (2.0 * math.pi) - math.pi
    b, bh = body_up(*x[i, EULER][:2]), body_up(*hov[EULER][:2])
    bz = np.cos(x[:, EULER][:, 0]) * np.cos(x[:, EULER][:, 1])
    loss = float(start[2] - x[:, POSITION][:, 2].min())
    pos_err = float(np.linalg.norm(x[i, POSITION] - start))
    att_err = float(np.degrees(np.abs(d)).max())
    contact = traj.status.value == "ground"
    return {"ground_contact": contact, "altitude_loss_m": loss, "evaluated_at_s": float(t[i]),
            "position_error_m": pos_err, "attitude_error_deg": att_err,
            "tilt_error_deg": float(np.degrees(math.acos(min(1.0, max(-1.0, float(b @ bh)))))),
            "max_tilt_deg": float(np.degrees(np.arccos(np.clip(bz, -1.0, 1.0))).max()),
            "spin_rate_rad_s": float(np.linalg.norm(x[i, RATES])), "status": traj.status.value,
            "post_failure_attitude_deg": np.degrees(hov[EULER][:2]).tolist(),
            "targets_met": bool(not contact and traj.completed and loss <= 1.0 and pos_err <= 0.3 and att_err <= 2.0)}


def run_failure_scenario(name: str, params: VehicleParams, *, rotor: int = 1, controller: str = "lqi",
                         detection_delay: float = DETECTION_DELAY, dt: float = 1e-3, controller_dt: float = 2e-3,
                         actuators="realistic", t_final: float = 6.0, record_every: int = 1,
                         hover_kind: str | None = None):
    """Fly a failure scenario with reconfiguration (:func:`recovery_controller`) and measure it.

    Returns a :class:`~tiltquad.sim.scenarios.ScenarioResult` whose metrics add ``recovery``:
    ``ground_contact``, ``altitude_loss_m`` (3 m minus the lowest altitude), ``position_error_m``
    and ``attitude_error_deg`` (roll/pitch, against the post-failure hover) 5 s after the
    failure (or at the run's end if it stopped earlier; the roll/pitch differences wrapped),
    ``post_failure_attitude_deg``, ``tilt_error_deg``, ``max_tilt_deg``, ``spin_rate_rad_s``,
    ``status`` (:func:`recovery_metrics`) and ``targets_met`` (no contact, loss <= 1 m, <= 0.3 m,
    <= 2 deg). ``hover_kind`` defaults to
    "relaxed" for a rotor failure (the strict hover, rolled 79°, is not reached from level
    flight: see the module docstring) and "strict" for a stuck servo."""
    from .scenarios import ScenarioResult, make_controller, metrics
    from .simulate import simulate

    spec, faults = failure_scenario(name, params, rotor=rotor, t_final=t_final)
    level = spec.reference(0.0)
    nominal = make_controller(controller, params, dt=controller_dt)
    kind = hover_kind or ("relaxed" if name == "rotor-failure" else "strict")
    ctrl, ref, case = recovery_controller(params, nominal, faults, position=spec.x0[POSITION],
                                          detection_delay=detection_delay, dt=controller_dt, level=level,
                                          hover_kind=kind)
    traj = simulate(params, ctrl, x0=spec.x0, t_final=spec.t_final, dt=dt, controller_dt=controller_dt,
                    reference=ref, actuators=actuators, ground=True, faults=faults, record_every=record_every)
    spec = type(spec)(name=spec.name, description=spec.description, x0=spec.x0, t_final=spec.t_final,
                      reference=ref, holds=((t_final - 1.0, t_final, ref(t_final)),),
                      hold_yaw=kind == "strict")  # a relaxed hover spins: yaw is not held
    m = metrics(traj, spec, params)
    m["recovery"] = recovery_metrics(traj, spec.x0[POSITION], case.strict.x if kind == "strict" else case.relaxed.x,
                                     faults[0].time + 5.0)
    m["recovery"].update(hover_kind=kind,
                         post_failure_margin=case.strict_margin if kind == "strict" else case.relaxed_margin)
    return ScenarioResult(spec=spec, controller=f"{controller} + reconfiguration", trajectory=traj, metrics=m,
                          controller_object=ctrl)
