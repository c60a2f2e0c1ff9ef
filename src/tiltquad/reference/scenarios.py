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
LQR designs on φ ∈ {-20, -10, 0, 10, 20}° × θ ∈ {-40, -30, ..., 40}°, cached per vehicle.
"""

from __future__ import annotations

import math

import numpy as np

from ..params import VehicleParams
from .curves import Harmonic, circle, min_snap
from .pose import PoseTrajectory

__all__ = ["pose_circle", "pose_inspect", "pose_schedule", "SCHEDULE_PHI_DEG", "SCHEDULE_THETA_DEG"]

SCHEDULE_PHI_DEG = (-20.0, -10.0, 0.0, 10.0, 20.0)
SCHEDULE_THETA_DEG = tuple(float(v) for v in range(-40, 41, 10))
_CACHE: dict = {}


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
            _CACHE[key] = GainSchedule.locked_tilt(params, integral=integral, dt=dt)
        else:
            _CACHE[key] = GainSchedule.build(params, np.radians(SCHEDULE_PHI_DEG), np.radians(SCHEDULE_THETA_DEG),
                                             integral=integral, dt=dt)
        if len(_CACHE) > 8:
            _CACHE.pop(next(iter(_CACHE)))
    return _CACHE[key]
