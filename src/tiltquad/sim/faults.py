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
* ``hover_kind="relaxed"``: :class:`RelaxedHoverLQR` about the relaxed (spinning) hover.

After a *rotor* failure the only strict hover of the default vehicle is rolled (or pitched) 79.3°
(the drag torque of the opposite rotor must be balanced by tilting); flown from level hover the
LQI never reaches it (the vehicle tumbles in yaw and hits the ground ~1.3 s after the failure).
The relaxed hover (spin ~20 rad/s, attitude ~(6°, 7°), margin 0.29) is reached for all four
rotors, as mirror images of one flight (:class:`RelaxedHoverLQR` works on the body-frame up axis,
on which the vehicle's symmetries act linearly): no ground contact and 0.12° from the relaxed
attitude 5 s after the failure, but 2.70 m lost and 1.65 m from the hover point, through a
tumble (body z 127° from the vertical). docs/failures.md gives the numbers that limit the
transition (one-sided pitch authority without spin, the spin direction of the best hover).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..control.base import Controller, Setpoint
from ..errors import InputError
from ..params import VehicleParams
from ..state import ALPHA, EULER, INPUT_NAMES, POSITION, RATES, VELOCITY, ZE

__all__ = ["RotorFailure", "ServoStuck", "Fault", "check_faults", "apply_faults", "ReconfiguringController",
           "FAILURE_SCENARIOS", "failure_scenario", "run_failure_scenario", "RelaxedHoverLQR",
           "recovery_controller", "DETECTION_DELAY", "RELAXED_STATE_NAMES", "body_up", "relaxed_state",
           "relaxed_linearization"]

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


def check_faults(faults, dt: float, M: int) -> tuple[tuple[Fault, int], ...]:
    """Validated ``(fault, step)`` pairs; each fault's step a multiple of ``M`` (controller grid)."""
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


#: States of the relaxed-hover regulator: body rates, the body-frame components ``bx, by`` of the
#: inertial up axis, body velocity and height (ψ, xE, yE turn with the spin and are left out).
RELAXED_STATE_NAMES = ("p", "q", "r", "bx", "by", "u", "v", "w", "zE")


def body_up(phi: float, theta: float) -> np.ndarray:
    """The inertial up axis in the body frame, ``Rᵀ e_z = [-sin θ, sin φ cos θ, cos φ cos θ]`` (3,)
    (independent of ψ), for roll ``phi`` and pitch ``theta`` in rad."""
    return np.array([-math.sin(theta), math.sin(phi) * math.cos(theta), math.cos(phi) * math.cos(theta)])


def relaxed_state(x) -> np.ndarray:
    """The regulator's state ``[p q r bx by u v w zE]`` (9,) of a full state ``x`` (12,)."""
    x = np.asarray(x, dtype=np.float64)
    return np.concatenate([x[RATES], body_up(float(x[EULER][0]), float(x[EULER][1]))[:2], x[VELOCITY], x[ZE:ZE + 1]])


def relaxed_linearization(params: VehicleParams, x, u) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``(A (9, 9), B (9, 8))`` of the dynamics in :data:`RELAXED_STATE_NAMES` at ``(x, u)``.

    The body dynamics see the attitude only through gravity, ``-g b`` in ``v̇``; ``ḃ = b × ω``
    (a fixed inertial axis seen from the body), ``żE = b · v``, with ``bz = sqrt(1 - bx² - by²)``.
    The Euler-angle columns of the model's exact Jacobian are mapped to ``(bx, by)`` by the chain
    rule (``∂(bx, by)/∂(φ, θ)`` inverted; needs ``cos φ cos θ != 0``). In these coordinates the
    vehicle's mirror symmetries act linearly (``ω ↦ det S · S ω``, ``b ↦ S b``, ``v ↦ S v``), so an
    LQR with symmetric weights flies mirrored failures as mirror images (Euler angles do not)."""
    from .._generated import model_jacobian

    x = np.asarray(x, dtype=np.float64)
    A12, B12 = model_jacobian()(x, np.asarray(u, dtype=np.float64), params)
    phi, th = float(x[EULER][0]), float(x[EULER][1])
    bx, by, bz = body_up(phi, th)
    p, q, r = (float(c) for c in x[RATES])
    D = np.array([[0.0, -math.cos(th)], [math.cos(phi) * math.cos(th), -math.sin(phi) * math.sin(th)]])
    A, B = np.zeros((9, 9)), np.zeros((9, 8))
    for row, i in zip((0, 1, 2, 5, 6, 7), (0, 1, 2, 6, 7, 8)):      # ω̇ and v̇ rows of the model
        A[row, 0:3], A[row, 5:8] = A12[i, RATES], A12[i, VELOCITY]
        A[row, 3:5] = np.linalg.solve(D.T, A12[i, 3:5])
        B[row] = B12[i]
    A[3, 0:3], A[4, 0:3] = (0.0, -bz, by), (bz, 0.0, -bx)               # ḃx = by r - bz q
    A[3, 3:5] = (q * bx / bz, r + q * by / bz)                          # ḃy = bz p - bx r
    A[4, 3:5] = (-p * bx / bz - r, -p * by / bz)
    v = x[VELOCITY]
    A[8, 3:5] = v[:2] - v[2] * np.array([bx, by]) / bz
    A[8, 5:8] = (bx, by, bz)
    return A, B


class RelaxedHoverLQR(Controller):
    """Digital LQR about a relaxed (spinning) hover, on the states that do not turn with the spin.

    At a relaxed hover the body rates, the body-frame up axis ``b`` and the body velocity are
    constant while ``ψ`` grows; the body dynamics and ``żE`` do not depend on ``ψ``, ``xE`` or
    ``yE``, so the linearization on :data:`RELAXED_STATE_NAMES` (:func:`relaxed_linearization`) is
    time-invariant and an LQR (ZOH at ``dt``, Bryson weights equal across mirror-image axes, the
    lost actuator's column removed) regulates it. The horizontal position, which turns with ``ψ``,
    is held by an outer loop: a horizontal inertial velocity ``-k_p (p_I - p_ref)`` (at most
    1 m/s), rotated into the body frame with the measured attitude, is the body-velocity reference."""

    state_names: tuple[str, ...] = ()

    def __init__(self, params: VehicleParams, relaxed, lost: Sequence[int], position, *, dt: float,
                 k_p: float = 0.3, vertical_deviation: float = 0.7) -> None:
        from ..control.riccati import solve, zoh

        self.relaxed, self.k_p = relaxed, float(k_p)
        self.keep = [i for i in range(8) if i not in set(lost)]
        A, B = relaxed_linearization(params, relaxed.x, relaxed.u)
        Ad, Bd = zoh(A, B[:, self.keep], dt)
        tilt = math.radians(5.0)
        xdev = np.array([0.5, 0.5, 0.5, tilt, tilt, 1.0, 1.0, vertical_deviation, vertical_deviation])
        udev = np.array([100.0 if i < ALPHA.start else math.radians(20.0) for i in self.keep])
        self.K, _, self.poles = solve(Ad, Bd, np.diag(xdev**-2), np.diag(udev**-2), True, "the relaxed hover")
        self.x_ref = np.array(relaxed.x, dtype=np.float64)
        self.x_ref[POSITION] = np.asarray(position, dtype=np.float64)
        self.s_ref = relaxed_state(self.x_ref)

    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def __call__(self, t, x, z, ref, dt):
        from ..model import rotation_matrix

        x = np.asarray(x, dtype=np.float64)
        v = np.zeros(3)
        v[:2] = -self.k_p * (x[POSITION][:2] - self.x_ref[POSITION][:2])
        n = float(np.linalg.norm(v))
        if n > 1.0:
            v /= n
        target = self.s_ref.copy()
        target[5:8] = rotation_matrix(x[EULER]).T @ v
        u = np.array(self.relaxed.u, dtype=np.float64)
        u[self.keep] = u[self.keep] - self.K @ (relaxed_state(x) - target)
        return u, z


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
        Controller period of the recovery LQR (digital design), s.
    level : Setpoint
        The reference before the switch.
    actual_tilts : mapping rotor -> tilt (rad), optional
        The stuck servos' tilts (default: the level hover's tilt of that rotor).
    transition : float, s
        The reference attitude moves from the level one to the post-failure hover's along a
        minimum-jerk profile over this time after the switch (strict hover).
    hover_kind : {"strict", "relaxed"}
        Recover to the strict hover (LQI at it) or to the relaxed, spinning one
        (:class:`RelaxedHoverLQR`; the returned reference is then the relaxed state at the hover
        point, for the record).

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
    case = failed_hover(params, failed, stuck or None, relaxed=hover_kind == "relaxed")
    forced = {i - 1: 0.0 for i in failed}
    forced.update({ALPHA.start + k - 1: a for k, a in stuck.items()})
    t_switch = min(f.time for f in faults) + delay
    if hover_kind == "relaxed":
        if case.relaxed is None:
            raise InputError(f"no relaxed hover after {case.message[:80]}")
        ctrl = RelaxedHoverLQR(params, case.relaxed, sorted(forced), position, dt=dt if dt else 2e-3)
        spin = Setpoint(x=ctrl.x_ref, u=np.array(case.relaxed.u, dtype=np.float64))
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
                      reference=ref, holds=((t_final - 1.0, t_final, ref(t_final)),))
    m = metrics(traj, spec, params)
    m["recovery"] = recovery_metrics(traj, spec.x0[POSITION], case.strict.x if kind == "strict" else case.relaxed.x,
                                     faults[0].time + 5.0)
    m["recovery"].update(hover_kind=kind,
                         post_failure_margin=case.strict_margin if kind == "strict" else case.relaxed_margin)
    return ScenarioResult(spec=spec, controller=f"{controller} + reconfiguration", trajectory=traj, metrics=m,
                          controller_object=ctrl)
