"""The full-pose scenarios' trajectories (``pose-circle``, ``pose-inspect``) and their controllers.

=============== ==============================================================================
pose-circle     horizontal circle of radius 1 m at 1 m/s at 1 m height (period 2π s), pitch
                ``θ = 20° sin t``, yaw turning a full circle ``ψ = t`` (1 rad/s); flown from
                the trajectory's own state at t = 0 (already moving) for 6.3 s
pose-inspect    from level hover, pitch to 30° (0.5–2.5 s, toward a wall ahead along x_I),
                then translate 3 m along the wall (y_I, 3–8 s) holding the 30° pitch, hold
                to 10 s; position and attitude are minimum-snap splines
=============== ==============================================================================

:func:`pose_schedule` is the default gain schedule for them: discrete (controller period) full
LQR designs on φ ∈ {-20, -10, 0, 10, 20}° × θ ∈ {-40, -30, ..., 40}°, cached per vehicle, with
Bryson's maximum position deviation :data:`POSE_MAX_DEVIATION` (4 cm instead of the set-point
designs' 0.75 m: tracking to a centimetre needs a stiff position loop). Measured on
``pose-circle`` (``"full"``, LQI, ``uncertainty-default``, 128 flights per row, success = RMS
position error <= 3 cm):

====================================  =========  =========  =========  =====================
uncertainty flown                      0.75 m     5 cm       4 cm       3 cm
====================================  =========  =========  =========  =====================
parameters only                        22 %       100 %      100 %      100 %
wind only (disc of 2 m/s)              11 %       100 %      100 %      100 %
all but the ±0.2 m start offsets        0 %       100 %      100 %      100 % (max 1.2 cm)
start offsets only                      6 %        28 %       31 %       35 %, some diverge
all of it                               0 %        22 %       29 %       33 %, some diverge
====================================  =========  =========  =========  =====================

(0.75 m and 5 cm: 64 flights. At 4 cm over 1000 flights, all of it: 21.8 %, Wilson
[19.4, 24.5] %.) These flights are commanded the trajectory from t = 0, so the start offsets
count as tracking error; their floor is :func:`tiltquad.montecarlo.special.pose_rms_floor`.
Joined from each start over 2 s (:class:`~tiltquad.reference.JoinedReference`, the campaign's
default), all of it succeeds on 1000 of 1000 (RMS max 1.87 cm).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..params import VehicleParams
from ..state import ALPHA, EULER, OMEGA, POSITION
from .curves import Harmonic, circle, min_snap
from .pose import PoseTrajectory, quadcopter_trajectory

__all__ = ["pose_circle", "pose_inspect", "pose_schedule", "pose_metrics", "run_pose", "POSE_SCENARIOS",
           "SCHEDULE_PHI_DEG", "SCHEDULE_THETA_DEG", "POSE_MAX_DEVIATION"]

SCHEDULE_PHI_DEG = (-20.0, -10.0, 0.0, 10.0, 20.0)
SCHEDULE_THETA_DEG = tuple(float(v) for v in range(-40, 41, 10))
_CACHE: dict = {}
#: Bryson maximum deviations of the pose schedules (the rest: the LQR defaults), SI.
POSE_MAX_DEVIATION = {"xE": 0.04, "yE": 0.04, "zE": 0.04}
#: The full-pose scenario names.
POSE_SCENARIOS = ("pose-circle", "pose-inspect")


def pose_circle() -> tuple[PoseTrajectory, float]:
    """The ``pose-circle`` trajectory and its flight duration, s."""
    pos = circle(center=(0.0, 0.0, 1.0), radius=1.0, speed=1.0, phase=-0.5 * math.pi)
    att = Harmonic(offset=0.0, rate=(0.0, 0.0, 1.0), amplitude=(0.0, math.radians(20.0), 0.0),
                   omega=(0.0, 1.0, 0.0), phase=0.0)
    return PoseTrajectory(pos, att, duration=6.3), 6.3


def pose_inspect() -> tuple[PoseTrajectory, float]:
    """The ``pose-inspect`` trajectory and its flight duration, s."""
    # Rest-to-rest splines hold their end values outside their spans.
    pos = min_snap([3.0, 8.0], [[0.0, 0.0, 1.0], [0.0, 3.0, 1.0]])
    att = min_snap([0.5, 2.5], [[0.0, 0.0, 0.0], [0.0, math.radians(30.0), 0.0]])
    return PoseTrajectory(pos, att, duration=10.0), 10.0


def pose_schedule(params: VehicleParams, *, dt: float | None = 2e-3, integral=(), locked_tilts: bool = False):
    """The default :class:`~tiltquad.control.schedule.GainSchedule` (module docstring), cached."""
    from ..control.schedule import GainSchedule

    key = (params, dt, tuple(integral), bool(locked_tilts))
    if key not in _CACHE:
        if locked_tilts:
            _CACHE[key] = GainSchedule.locked_tilt(params, integral=integral, dt=dt, max_deviation=POSE_MAX_DEVIATION)
        else:
            _CACHE[key] = GainSchedule.build(params, np.radians(SCHEDULE_PHI_DEG), np.radians(SCHEDULE_THETA_DEG),
                                             integral=integral, dt=dt, max_deviation=POSE_MAX_DEVIATION)
        if len(_CACHE) > 8:
            _CACHE.pop(next(iter(_CACHE)))
    return _CACHE[key]


def pose_metrics(traj, trajectory: PoseTrajectory, params: VehicleParams) -> dict:
    """Tracking measures of a flight against the *pose* trajectory (not ``traj.reference``).

    rms_position_error_m, max_position_error_m
        ``|p - p_ref|`` over the recorded samples.
    rms_attitude_error_deg, max_attitude_error_deg
        The rotation angle between the flown and the reference attitude,
        ``2 asin(‖R - R_ref‖_F / √8)`` (on SO(3), independent of the Euler angles).
    saturated_fraction
        Largest fraction of the flight any one actuator's command was clipped.
    bounds_violated
        Whether an actual actuator value left ``|Ω| <= omega_max`` or ``|α| <= alpha_max`` (the
        simulator saturates commands, so this checks the model, not the controller).
    tilt_rate_limited_fraction
        Fraction of samples at which some tilt moved at its rate limit (±0.1 %).
    status
    """
    from ..model import rotation_matrix

    t, x = traj.t, traj.x
    ref = [trajectory.sample(float(tk)) for tk in t]
    ep = np.linalg.norm(x[:, POSITION] - np.array([r.position for r in ref]), axis=1)
    R = rotation_matrix(x[:, EULER])
    Rr = np.array([r.rotation for r in ref])
    ang = 2.0 * np.arcsin(np.clip(np.linalg.norm(R - Rr, axis=(1, 2)) / math.sqrt(8.0), 0.0, 1.0))
    u = traj.u
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    rates = np.abs(np.diff(u[:, ALPHA], axis=0)) / np.diff(t)[:, None] if len(t) > 1 else np.zeros((0, 4))
    eps = 1e-9
    return {
        "rms_position_error_m": float(np.sqrt(np.mean(ep**2))),
        "max_position_error_m": float(ep.max()),
        "rms_attitude_error_deg": float(np.degrees(np.sqrt(np.mean(ang**2)))),
        "max_attitude_error_deg": float(np.degrees(ang.max())),
        "saturated_fraction": float(np.max(traj.saturation_time) / duration) if duration > 0 else 0.0,
        "bounds_violated": bool(np.any(np.abs(u[:, OMEGA]) > params.omega_max * (1 + eps))
                                or np.any(np.abs(u[:, ALPHA]) > params.alpha_max * (1 + eps))),
        "tilt_rate_limited_fraction": float(np.mean(np.any(rates >= 0.999 * params.tilt_rate_max, axis=1)))
        if len(rates) else 0.0,
        "peak_tilt_deg": float(np.degrees(np.abs(u[:, ALPHA]).max())),
        "status": str(getattr(traj.status, "value", traj.status)),
    }


def run_pose(name: str, params: VehicleParams, *, locked_tilts: bool = False, integral=(),
             actuators: str = "realistic", fidelity: str = "quasi-static", dt: float = 1e-3,
             controller_dt: float = 2e-3, controller: str = "scheduled"):
    """Fly a full-pose scenario; returns ``(trajectory, metrics)`` (:func:`pose_metrics`).

    ``controller="tvlqr"`` replaces the scheduled gains by the time-varying LQR along the
    trajectory (:class:`~tiltquad.control.schedule.TimeVaryingLQR`), for comparison.

    The tilt-rotor vehicle flies the pose with :class:`~tiltquad.control.schedule.TrackingController`
    on :func:`pose_schedule` and the exact feedforward (lead-compensated for realistic
    actuators). ``locked_tilts`` flies the same position and heading as a standard quadcopter
    (tilts locked at 0, :meth:`GainSchedule.locked_tilt`) with the attitude its thrust direction
    dictates (:func:`~tiltquad.reference.pose.quadcopter_trajectory`); its metrics are still
    measured against the pose, so its attitude error is what it cannot hold.
    """
    from .trajectory_file import PoseScenario, fly_trajectory

    builders = {"pose-circle": pose_circle, "pose-inspect": pose_inspect}
    if name not in builders:
        raise InputError(f"pose scenario {str(name)!r:.80} is not one of {', '.join(POSE_SCENARIOS)}")
    trajectory, _ = builders[name]()
    r = fly_trajectory(trajectory, params, locked_tilts=locked_tilts, actuators=actuators, dt=dt,
                       controller_dt=controller_dt, name=PoseScenario(name), description=f"full-pose scenario {name}",
                       fidelity=fidelity, integral=integral, controller=controller)
    return r.trajectory, r.metrics
