"""Named flight scenarios and their metrics: the vehicle's headline abilities, measured.

Each :class:`Scenario` fixes an initial state, a reference trajectory (a :class:`Setpoint` per
time: the desired full state and its trim input as feedforward), optional wind, and a duration.
:func:`run_scenario` flies it on the nonlinear model with a named controller and returns the
trajectory and :func:`metrics`.

=================== ==========================================================================
scenario            what it shows
=================== ==========================================================================
hover-recovery      start at rest with φ = θ = 20° and 1 m position error; back to hover
translate-level     move 2 m along y_I with the body level (tilted rotors push it sideways)
translate-level-x   the same along x_I
tilted-hover        hold position pitched 10° (0–5 s), then rolled 10° (5–10 s)
square              four 2 m waypoints, body level, 2 s per side
gust                hover through a 3 m/s lateral 1-cosine gust (use the LQI controller)
=================== ==========================================================================

Moves follow a minimum-jerk profile (position, velocity feedforward in the reference) so the
reference is smooth; the input feedforward is the trim of the setpoint's attitude.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._check import real_number
from .._choice import Choice
from ..control.base import Controller, Setpoint
from ..params import VehicleParams
from ..errors import InputError, shown
from ..state import ALPHA, EULER, OMEGA, PHI, POSITION, RATES, THETA, VELOCITY
from ..trim import hover, trim
from .result import Trajectory
from .simulate import simulate
from .wind import Gust1Cosine

__all__ = ["Scenario", "ControllerKind", "ScenarioSpec", "ScenarioResult", "scenario", "make_controller",
           "run_scenario", "metrics", "SETTLE_BAND", "POSE_SCENARIOS", "run_pose_scenario",
           "ALLOCATION_SCENARIOS", "allocation_scenario"]

_DEG = math.pi / 180.0
#: Position band (m) that defines "settled".
SETTLE_BAND = 0.02


class Scenario(Choice):

    __label__ = "scenario"
    HOVER_RECOVERY = "hover-recovery"
    TRANSLATE_LEVEL = "translate-level"
    TRANSLATE_LEVEL_X = "translate-level-x"
    TILTED_HOVER = "tilted-hover"
    SQUARE = "square"
    GUST = "gust"


class ControllerKind(Choice):

    __label__ = "controller"
    LQR = "lqr"                #: reduced-layout LQR at hover + separate yaw loop
    LQI = "lqi"                #: the same with integral action on xE, yE, zE
    ALLOCATION = "allocation"  #: position/attitude loops + exact virtual-input allocation


@dataclass(frozen=True, kw_only=True)
class ScenarioSpec:
    """A scenario: initial state ``x0`` (12,), ``reference(t) -> Setpoint``, wind, duration (s),
    and ``holds``: time windows ``(t0, t1, setpoint)`` in which the reference is constant and
    settled behaviour is judged (``hold_yaw=False``: yaw is not held there, e.g. a relaxed hover
    spinning about the vertical, and the hold attitude error counts roll and pitch only)."""

    name: Scenario
    description: str
    x0: np.ndarray
    t_final: float
    reference: Callable[[float], Setpoint]
    wind: Any = None
    holds: tuple[tuple[float, float, Setpoint], ...] = ()
    move: np.ndarray | None = None  # commanded displacement (3,), m, for overshoot
    hold_yaw: bool = True

    def __repr__(self) -> str:  # no reference-function address, no arrays
        from .._display import MAX_REPR

        text = (f"ScenarioSpec(name={getattr(self.name, 'value', self.name)}, t_final={self.t_final:g} s, "
                f"holds={len(self.holds)}, wind={'yes' if self.wind is not None else 'no'}, "
                f"description={self.description!r})")
        return text if len(text) <= MAX_REPR else text[:MAX_REPR - 4] + "...)"


@dataclass(frozen=True, kw_only=True)
class ScenarioResult:
    spec: ScenarioSpec
    controller: str
    trajectory: Trajectory
    metrics: dict[str, Any] = field(default_factory=dict)
    controller_object: Controller | None = field(default=None, compare=False, repr=False)

    def _summary(self) -> list[tuple[str, str]]:
        from .._display import num

        m = self.metrics
        out = [("scenario", str(getattr(self.spec.name, "value", self.spec.name))), ("controller", self.controller),
               ("status", str(m.get("status", self.trajectory.status.value)))]
        for key, label in (("final_position_error_m", "final position error [m]"),
                           ("settling_time_s", "settling time [s]"), ("overshoot_m", "overshoot [m]"),
                           ("saturated_fraction", "saturated fraction")):
            if key in m:
                out.append((label, num(m[key])))
        return out

    def __repr__(self) -> str:
        from .._display import summary_repr
        return summary_repr(self)

    def _repr_html_(self) -> str:
        from .._display import summary_html
        return summary_html(self)


def _min_jerk(s: float) -> tuple[float, float]:
    """Minimum-jerk profile on s in [0, 1]: position fraction and its derivative (per unit s)."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s), 30 * s * s * (1 - s) ** 2


def _moving(base: Setpoint, waypoints: list[tuple[float, float, np.ndarray, np.ndarray]]) -> Callable[[float], Setpoint]:
    """Reference through ``(t0, t1, p0, p1)`` segments (minimum jerk), holding the last point.

    The body stays at ``base``'s attitude (level); the body-frame velocity feedforward is
    ``Rᵀ v_I`` with ``R`` the level attitude at ``base`` (yaw 0, so equal to ``v_I``).
    """
    def ref(t: float) -> Setpoint:
        p, v = waypoints[0][2], np.zeros(3)
        for t0, t1, p0, p1 in waypoints:
            if t >= t0:
                f, df = _min_jerk((t - t0) / (t1 - t0))
                p = p0 + f * (p1 - p0)
                v = (df / (t1 - t0)) * (p1 - p0) if t < t1 else np.zeros(3)
        x = base.x.copy()
        x[VELOCITY] = v
        x[POSITION] = p
        return Setpoint(x=x, u=base.u)
    return ref


def scenario(name: Scenario | str, params: VehicleParams, *, tilt_deg: float = 10.0) -> ScenarioSpec:
    """The named scenario for this vehicle (trim points computed with its parameters).

    ``tilt_deg`` sets the attitude of ``tilted-hover`` (10° by default); the trim raises
    :class:`~tiltquad.errors.TrimError` when the vehicle cannot hold it; a malformed argument
    raises :class:`~tiltquad.errors.InputError`.
    """
    name = Scenario(name)
    tilt_deg = real_number(tilt_deg, "tilt_deg")
    hv = hover(params)
    level = Setpoint(x=hv.x, u=hv.u)
    x0 = hv.x.copy()
    if name is Scenario.HOVER_RECOVERY:
        x0[PHI], x0[THETA] = 20 * _DEG, 20 * _DEG
        x0[POSITION] = [0.6, 0.6, math.sqrt(1 - 0.72)]  # 1 m from the hover point
        return ScenarioSpec(name=name, description="recover from phi = theta = 20 deg and 1 m position error",
                            x0=x0, t_final=6.0, reference=lambda t: level, holds=((5.0, 6.0, level),))
    if name in (Scenario.TRANSLATE_LEVEL, Scenario.TRANSLATE_LEVEL_X):
        d = np.array([0.0, 2.0, 0.0]) if name is Scenario.TRANSLATE_LEVEL else np.array([2.0, 0.0, 0.0])
        ref = _moving(level, [(0.5, 4.5, np.zeros(3), d)])
        end = ref(8.0)
        axis = "y_I" if d[1] else "x_I"
        return ScenarioSpec(name=name, description=f"move 2 m along {axis} holding the body level",
                            x0=x0, t_final=8.0, reference=ref, holds=((7.0, 8.0, end),), move=d)
    if name is Scenario.TILTED_HOVER:
        a = trim(params, attitude=(0.0, tilt_deg * _DEG, 0.0))
        b = trim(params, attitude=(tilt_deg * _DEG, 0.0, 0.0))
        sa, sb = Setpoint(x=a.x, u=a.u), Setpoint(x=b.x, u=b.u)
        return ScenarioSpec(name=name, description=f"hold position pitched {tilt_deg:g} deg, then rolled {tilt_deg:g} deg",
                            x0=x0, t_final=10.0, reference=lambda t: sa if t < 5.0 else sb,
                            holds=((3.0, 5.0, sa), (8.0, 10.0, sb)))
    if name is Scenario.SQUARE:
        corners = [np.zeros(3), np.array([2.0, 0, 0]), np.array([2.0, 2.0, 0]), np.array([0, 2.0, 0]), np.zeros(3)]
        segs = [(2.0 * k, 2.0 * k + 2.0, corners[k], corners[k + 1]) for k in range(4)]
        ref = _moving(level, segs)
        return ScenarioSpec(name=name, description="four 2 m waypoints, body level, 2 s each",
                            x0=x0, t_final=10.0, reference=ref, holds=((9.0, 10.0, ref(10.0)),))
    gust = Gust1Cosine(amplitude=(0.0, 3.0, 0.0), start=1.0, duration=2.0)
    return ScenarioSpec(name=name, description="hover through a 3 m/s lateral 1-cosine gust (1-3 s)",
                        x0=x0, t_final=10.0, reference=lambda t: level, wind=gust, holds=((8.0, 10.0, level),))


def make_controller(kind: ControllerKind | str, params: VehicleParams, *, dt: float | None = None,
                    max_deviation: Mapping[str, float] | None = None, fidelity: str = "quasi-static",
                    reaction_compensation: bool | None = None, actuators="realistic") -> Controller:
    """A controller by name, designed at the level hover of ``params``.

    ``dt`` (s) designs the LQR family for a digital controller at ``1/dt`` Hz (ZOH
    discretization); ``None`` designs in continuous time. ``max_deviation`` overrides Bryson's
    maximum deviations of the LQR family (:func:`tiltquad.lqr`; names of states and inputs, SI).
    ``fidelity`` is the model the controller will fly: under ``"full"`` the allocation
    controller plans with the second-order servos and, unless ``reaction_compensation=False``,
    compensates the tilt-gyroscopic moment (:class:`~tiltquad.control.allocation.AllocationController`;
    ``None`` = on under ``"full"``, off otherwise), with ``actuators`` (the simulator's, resolved
    as ``"full"`` resolves them) as its model of the servos and motors.
    """
    from ..actuators import Actuators, ServoModel
    from ..control.allocation import AllocationController
    from ..control.lqr import LQRController, design_default
    from ..fidelity import Fidelity

    kind = ControllerKind(kind)
    if kind is ControllerKind.ALLOCATION:
        if max_deviation is not None:  # (it was silently ignored)
            raise InputError("max_deviation: the LQR family's weights; the allocation controller has none "
                             "(its gains: AllocationGains)")
        full = Fidelity(fidelity) is Fidelity.FULL
        if reaction_compensation is not None and not isinstance(reaction_compensation, bool):
            raise InputError(f"reaction_compensation = {shown(reaction_compensation)}: must be True, False or None")
        if not full:
            if reaction_compensation:
                raise InputError("reaction_compensation is for fidelity 'full' (the quasi-static model has no "
                                 "tilt-gyroscopic moment)")
            return AllocationController(params)
        act = Actuators.resolve(actuators, params, servo=ServoModel.SECOND_ORDER)
        return AllocationController(params, actuators=act, reaction_compensation=reaction_compensation is not False)
    if reaction_compensation is not None:  # the LQR has none to switch (it was silently ignored)
        raise InputError(f"reaction_compensation = {shown(reaction_compensation)}: only the allocation controller "
                         f"compensates the tilt-gyroscopic moment (controller {kind.value!r})")
    integral = ("xE", "yE", "zE") if kind is ControllerKind.LQI else None
    design = design_default(params, hover(params), states="reduced", integral=integral, dt=dt,
                            max_deviation=max_deviation)
    return LQRController(design, params)


def run_scenario(name: Scenario | str, params: VehicleParams, *, controller: ControllerKind | str = "lqr",
                 actuators="realistic", dt: float = 1e-3, controller_dt: float = 2e-3,
                 integrator="rk4", tilt_deg: float = 10.0, progress: bool = False,
                 max_deviation: Mapping[str, float] | None = None, record_every: int = 1,
                 fidelity: str = "quasi-static", reaction_compensation: bool | None = None) -> ScenarioResult:
    """Fly a scenario on the nonlinear model and measure it.

    Defaults: RK4 at 1 kHz, a digital controller at 500 Hz designed for that rate, realistic
    actuators (rotor lag, tilt-rate limit, saturation). ``max_deviation`` tunes the LQR family
    (:func:`make_controller`); ``record_every`` keeps every k-th step in the trajectory;
    ``fidelity`` is the model's (:func:`simulate`: ``"full"`` flies realistic actuators with
    the second-order tilt servo; the allocation controller then compensates the tilt-gyroscopic
    moment unless ``reaction_compensation=False``, :func:`make_controller`).
    """
    spec = scenario(name, params, tilt_deg=tilt_deg)
    ctrl = make_controller(controller, params, dt=controller_dt, max_deviation=max_deviation, fidelity=fidelity,
                           reaction_compensation=reaction_compensation, actuators=actuators)
    traj = simulate(params, ctrl, x0=spec.x0, t_final=spec.t_final, dt=dt, reference=spec.reference,
                    wind=spec.wind, actuators=actuators, integrator=integrator, controller_dt=controller_dt,
                    progress=progress, record_every=record_every, fidelity=fidelity)
    return ScenarioResult(spec=spec, controller=str(ControllerKind(controller).value), trajectory=traj,
                          metrics=metrics(traj, spec, params), controller_object=ctrl)


def metrics(traj: Trajectory, spec: ScenarioSpec, params: VehicleParams) -> dict[str, Any]:
    """Scalar measures of a flight (SI units; angles in degrees where the key says ``_deg``).

    final_position_error_m
        ``|p(T) - p_ref(T)|``.
    settling_time_s
        First time after which the position error stays below :data:`SETTLE_BAND` (2 cm) to the
        end of the run (``None`` if it never does).
    overshoot_m
        Largest travel past the target along the commanded move (moves only, else past the
        reference along the initial error direction), ≥ 0.
    max_abs_phi_deg, max_abs_theta_deg, max_abs_alpha_deg
        Largest ``|φ|``, ``|θ|`` and tilt ``|α_i|`` (actual actuator values) over the flight.
    hold_position_error_m, hold_attitude_error_deg
        Largest position / Euler-angle error inside the scenario's hold windows (settled
        behaviour; roll and pitch only where the scenario leaves yaw free, ``spec.hold_yaw``);
        ``None`` where the flight ended early, did not reach a window (a shorter ``t_final``) or
        the scenario has none.
    peak_position_error_m
        Largest position error over the whole flight.
    control_effort_Ns
        Thrust impulse ``∫ Σ kp Ω_i² dt``, N s (the actual speeds; thrust ∝ power^(2/3)).
    saturated_fraction
        Largest fraction of the flight any one actuator spent saturated.
    status
        The simulator's status.
    """
    t, x, ref = traj.t, traj.x, traj.reference
    pos_err = np.linalg.norm(x[:, POSITION] - ref[:, POSITION], axis=1)
    outside = np.nonzero(pos_err >= SETTLE_BAND)[0]
    settled = traj.completed and (outside.size == 0 or outside[-1] < len(t) - 1)
    settling = (0.0 if outside.size == 0 else float(t[outside[-1] + 1])) if settled else None
    if spec.move is not None:
        d = spec.move / np.linalg.norm(spec.move)
        target = spec.x0[POSITION] + spec.move
        overshoot = max(0.0, float(np.max((x[:, POSITION] - target) @ d)))
    else:
        e0 = spec.x0[POSITION] - ref[0, POSITION]
        n0 = np.linalg.norm(e0)
        overshoot = max(0.0, float(np.max(-(x[:, POSITION] - ref[:, POSITION]) @ (e0 / n0)))) if n0 > 0 else 0.0
    # a flight that ended early, a hold window it never reached (a shorter t_final) or no window:
    # nothing held, None, never a perfect 0
    hold_pos = hold_att = None
    windows = [(t >= t0 - 1e-12) & (t <= t1 + 1e-12) for t0, t1, _ in spec.holds]
    if traj.completed and windows and all(w.any() for w in windows):
        hold_pos, hold_att = 0.0, 0.0
        for w, (_, _, sp) in zip(windows, spec.holds):
            hold_pos = max(hold_pos, float(np.max(np.linalg.norm(x[w, POSITION] - sp.x[POSITION], axis=1))))
            att = np.abs((x[w, EULER] - sp.x[EULER] + np.pi) % (2 * np.pi) - np.pi)[:, :3 if spec.hold_yaw else 2]
            hold_att = max(hold_att, float(np.degrees(att.max())))
    T = params.kp * traj.u[:, OMEGA] ** 2
    effort = float(np.sum(0.5 * (T[1:] + T[:-1]).sum(axis=1) * np.diff(t))) if len(t) > 1 else 0.0
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    return {
        "final_position_error_m": float(pos_err[-1]),
        "settling_time_s": settling,
        "overshoot_m": overshoot,
        "max_abs_phi_deg": float(np.degrees(np.max(np.abs(x[:, PHI])))),
        "max_abs_theta_deg": float(np.degrees(np.max(np.abs(x[:, THETA])))),
        "max_abs_alpha_deg": float(np.degrees(np.max(np.abs(traj.u[:, ALPHA])))),
        "hold_position_error_m": hold_pos,
        "hold_attitude_error_deg": hold_att,
        "peak_position_error_m": float(pos_err.max()),
        "control_effort_Ns": effort,
        "saturated_fraction": float(np.max(traj.saturation_time) / duration) if duration > 0 else 0.0,
        "status": str(traj.status.value if hasattr(traj.status, "value") else traj.status),
    }


# ------------------------------------------------------------------ full-pose scenarios (issue 15)
# Kept out of the Scenario enum for now: Monte Carlo tolerances, report criteria and the CLI's
# scenario lists iterate over Scenario and have no entries for them yet.
#: Full-pose scenarios: ``pose-circle`` and ``pose-inspect`` (:mod:`tiltquad.reference.scenarios`).
POSE_SCENARIOS = ("pose-circle", "pose-inspect")


def run_pose_scenario(name: str, params: VehicleParams, *, locked_tilts: bool = False, actuators="realistic",
                      fidelity: str = "quasi-static", dt: float = 1e-3, controller_dt: float = 2e-3,
                      integral=()) -> ScenarioResult:
    """Fly ``pose-circle`` or ``pose-inspect`` with feedforward and scheduled LQR feedback
    (``locked_tilts``: the standard-quadcopter comparison); see :func:`tiltquad.reference.scenarios.run_pose`.

    ``metrics`` holds :func:`tiltquad.reference.scenarios.pose_metrics` (errors against the pose).
    """
    from ..reference.scenarios import pose_circle, pose_inspect
    from ..reference.trajectory_file import PoseScenario, fly_trajectory

    name = PoseScenario(name).value
    if name not in POSE_SCENARIOS:
        raise InputError(f"unknown pose scenario {shown(name)}; choices: {', '.join(POSE_SCENARIOS)}")
    trajectory, _ = {"pose-circle": pose_circle, "pose-inspect": pose_inspect}[name]()
    return fly_trajectory(trajectory, params, locked_tilts=locked_tilts, actuators=actuators, dt=dt,
                          controller_dt=controller_dt, name=PoseScenario(name), description=f"full-pose scenario {name}",
                          fidelity=fidelity, integral=integral)


# ------------------------------------------------------------------ allocation scenarios (issue 14)
# Out of the Scenario enum like the pose scenarios above (Monte Carlo tolerances, report criteria
# and the CLI's lists iterate over Scenario). Both make the servo rate (10 rad/s) bind.
#: ``dash``: 2 m along y_I in 1 s, body level; ``pitch-step``: 0 to 45 deg pitch in 0.3 s, holding position.
ALLOCATION_SCENARIOS = ("dash", "pitch-step")


def allocation_scenario(name: str, params: VehicleParams) -> ScenarioSpec:
    """The ``dash`` or ``pitch-step`` scenario (minimum-jerk profiles starting at t = 0.5 s)."""
    if name not in ALLOCATION_SCENARIOS:
        raise InputError(f"unknown allocation scenario {shown(name)}; choices: 'dash', 'pitch-step'")
    hv = hover(params)
    level = Setpoint(x=hv.x, u=hv.u)
    if name == "dash":
        d = np.array([0.0, 2.0, 0.0])
        ref = _moving(level, [(0.5, 1.5, np.zeros(3), d)])
        return ScenarioSpec(name=name, description="dash 2 m along y_I in 1 s holding the body level",
                            x0=hv.x.copy(), t_final=3.0, reference=ref, holds=((2.5, 3.0, ref(3.0)),), move=d)
    theta, t0, span = 45.0 * _DEG, 0.5, 0.3
    op = trim(params, attitude=(0.0, theta, 0.0))
    end = Setpoint(x=op.x, u=op.u)

    def pitch(t: float) -> Setpoint:
        f, df = _min_jerk((t - t0) / span)
        x = hv.x.copy()
        x[THETA], x[RATES] = f * theta, (0.0, df * theta / span, 0.0)
        return Setpoint(x=x, u=hv.u if t < t0 else op.u)
    return ScenarioSpec(name=name, description="pitch 0 to 45 deg in 0.3 s holding position", x0=hv.x.copy(),
                        t_final=2.0, reference=pitch, holds=((1.5, 2.0, end),))
