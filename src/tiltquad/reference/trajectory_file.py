"""Pose trajectories from TOML files (``tiltquad fly TRAJECTORY.toml``), and flying them.

Format
------
::

    # Optional: the flight lasts this long, s (default: the last waypoint's time).
    duration = 8.0

    [[waypoint]]
    t = 0.0                            # s; the first waypoint is at 0, times strictly increase
    position = [0.0, 0.0, 1.0]         # m, inertial, z up
    attitude_deg = [0.0, 0.0, 0.0]     # roll, pitch, yaw (Z-Y-X Euler angles), deg

    [[waypoint]]
    t = 4.0
    position = [2.0, 0.0, 1.0]
    attitude_deg = [0.0, 20.0, 45.0]

2 to 200 waypoints. Position and attitude each follow a minimum-snap spline through the
waypoints (:func:`~tiltquad.reference.curves.min_snap`), at rest at the first and last one and
held after the last. ``attitude_deg`` may be left out of a waypoint: the attitude then keeps the
previous waypoint's (level at the first). Limits: times in [0, 600] s, at least 10 ms apart,
``|position|`` ≤ 1000 m, ``|roll|`` < 180°, ``|pitch|`` < 80° everywhere along the spline (the
Euler angles' singularity), ``|yaw|`` ≤ 3600°. Any other key, a wrong type or size, a non-finite number raises
:class:`~tiltquad.errors.InputError` in one line naming the file and the key. The flight starts
at rest at the first waypoint.
"""

from __future__ import annotations

import math
import os

import numpy as np

from .._choice import Choice
from .._check import real_number
from .._io import read_toml
from ..errors import InputError, shown
from .curves import MAX_WAYPOINTS, min_snap
from .pose import PoseTrajectory

__all__ = ["load_trajectory", "parse_trajectory", "fly_trajectory", "PoseScenario"]

_TOP = {"duration", "waypoint"}
_WAYPOINT = {"t", "position", "attitude_deg"}
_MAX_T = 600.0
#: Least time between waypoints, s: a spline through waypoints closer than a few controller
#: periods is a step the flight cannot resolve (1 ns apart, it "completed" with 2 samples).
MIN_SPACING = 0.01
_MAX_POS = 1000.0
_LIMITS_DEG = (180.0, 80.0, 3600.0)


class PoseScenario(Choice):
    """Names of full-pose flights in run folders."""

    __label__ = "pose scenario"
    POSE_CIRCLE = "pose-circle"
    POSE_INSPECT = "pose-inspect"
    FLY = "fly"  #: a trajectory file (``tiltquad fly``)


def _number(v, where: str) -> float:
    try:  # (it raised OverflowError, a traceback, for an integer past the float range)
        return real_number(v, where)
    except InputError:
        raise InputError(f"{where} = {shown(v)}: must be a finite number") from None


def _triple(v, where: str) -> list[float]:
    if not isinstance(v, list) or len(v) != 3:
        raise InputError(f"{where} = {shown(v)}: must be a list of 3 numbers")
    return [_number(x, f"{where}[{i}]") for i, x in enumerate(v)]


def parse_trajectory(data: dict, source: str = "trajectory") -> PoseTrajectory:
    """A :class:`PoseTrajectory` from parsed TOML ``data`` (module docstring); ``source`` names it."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: must be a TOML table")
    extra = sorted(set(data) - _TOP)
    if extra:
        raise InputError(f"{source}: unknown key {shown(extra[0])}; allowed: duration, waypoint")
    wps = data.get("waypoint")
    if not isinstance(wps, list) or not 2 <= len(wps) <= MAX_WAYPOINTS:
        raise InputError(f"{source}: needs 2 to {MAX_WAYPOINTS} [[waypoint]] tables, got {shown(wps)}")
    times, pos, att = [], [], []
    previous = [0.0, 0.0, 0.0]
    for k, wp in enumerate(wps):
        where = f"{source}: waypoint[{k}]"
        if not isinstance(wp, dict):
            raise InputError(f"{where}: must be a table")
        extra = sorted(set(wp) - _WAYPOINT)
        if extra:
            raise InputError(f"{where}: unknown key {shown(extra[0])}; allowed: t, position, attitude_deg")
        for key in ("t", "position"):
            if key not in wp:
                raise InputError(f"{where}: missing key {key!r}")
        t = _number(wp["t"], f"{where}.t")
        if not 0.0 <= t <= _MAX_T:
            raise InputError(f"{where}.t = {t!r}: must be in [0, {_MAX_T:g}] s")
        if times and t <= times[-1]:
            raise InputError(f"{where}.t = {t!r}: times must strictly increase (previous {times[-1]!r})")
        if times and t - times[-1] < MIN_SPACING:
            raise InputError(f"{where}.t = {t!r}: {t - times[-1]:.3g} s after the previous waypoint; waypoints must "
                             f"be at least {MIN_SPACING:g} s apart (5 controller periods at 500 Hz)")
        if not times and t != 0.0:
            raise InputError(f"{where}.t = {t!r}: the first waypoint must be at t = 0")
        p = _triple(wp["position"], f"{where}.position")
        if max(abs(v) for v in p) > _MAX_POS:
            raise InputError(f"{where}.position = {p!r:.80}: each coordinate must be within ±{_MAX_POS:g} m")
        a = _triple(wp["attitude_deg"], f"{where}.attitude_deg") if "attitude_deg" in wp else previous
        for name, v, lim in zip(("roll", "pitch", "yaw"), a, _LIMITS_DEG):
            strict = name != "yaw"  # |roll| < 180 and |pitch| < 80, |yaw| <= 3600 (module docstring)
            if not (abs(v) < lim if strict else abs(v) <= lim):
                raise InputError(f"{where}.attitude_deg {name} = {v!r}: |{name}| must be {'<' if strict else '<='} "
                                 f"{lim:g} deg")
        times.append(t)
        pos.append(p)
        att.append(a)
        previous = a
    duration = times[-1]
    if "duration" in data:
        duration = _number(data["duration"], f"{source}: duration")
        if not times[-1] <= duration <= _MAX_T:
            raise InputError(f"{source}: duration = {duration!r}: must be in [last waypoint time {times[-1]!r}, "
                             f"{_MAX_T:g}] s")
    try:
        return PoseTrajectory(min_snap(times, pos), min_snap(times, np.radians(att)), duration=duration)
    except InputError as e:
        raise InputError(f"{source}: {e}") from None


def load_trajectory(path: str | os.PathLike) -> PoseTrajectory:
    """Read and validate a trajectory file (module docstring)."""
    return parse_trajectory(read_toml(path, "trajectory file", InputError), os.fspath(path))


def fly_trajectory(trajectory: PoseTrajectory, params, *, locked_tilts: bool = False, actuators: str = "realistic",
                   dt: float = 1e-3, controller_dt: float = 2e-3, name: PoseScenario = PoseScenario.FLY,
                   description: str = "pose trajectory from a file", fidelity: str = "quasi-static", integral=(),
                   controller: str = "scheduled"):
    """Fly ``trajectory`` (see :func:`~tiltquad.reference.scenarios.run_pose`); a ScenarioResult.

    The duration is rounded up to a multiple of ``controller_dt``; every controller period is
    recorded; ``metrics`` are :func:`~tiltquad.reference.scenarios.pose_metrics`. ``controller``:
    ``"scheduled"`` (:class:`~tiltquad.control.schedule.TrackingController`) or ``"tvlqr"``
    (:class:`~tiltquad.control.schedule.TimeVaryingLQR` along the trajectory; not with
    ``locked_tilts`` or ``integral``).
    """
    if controller not in ("scheduled", "tvlqr") or (controller == "tvlqr" and (locked_tilts or integral)):
        raise InputError(f"controller = {str(controller)!r:.40}: must be 'scheduled', or 'tvlqr' without "
                         "locked tilts or integral action")
    from ..control.schedule import TrackingController
    from ..sim.scenarios import ScenarioResult, ScenarioSpec
    from ..sim.simulate import simulate
    from .feedforward import TrajectoryReference
    from .pose import quadcopter_trajectory
    from .scenarios import pose_metrics, pose_schedule

    flown = quadcopter_trajectory(trajectory, params) if locked_tilts else trajectory
    servo = None
    if fidelity != "quasi-static" and actuators != "ideal":  # "full" flies the second-order servo
        from .. import actuators as act

        servo = (act.DEFAULT_SERVO_OMEGA_N, act.DEFAULT_SERVO_ZETA)
    ref = TrajectoryReference(params, flown, lead=actuators != "ideal", locked_tilts=locked_tilts,
                              lead_step=controller_dt, servo=servo, full=servo is not None, pose=trajectory)
    t_final = math.ceil(trajectory.duration / controller_dt - 1e-9) * controller_dt
    if controller == "tvlqr":
        from ..control.schedule import TimeVaryingLQR

        ctrl = TimeVaryingLQR(params, ref, t_final=t_final, dt=controller_dt)
    else:
        ctrl = TrackingController(pose_schedule(params, dt=controller_dt, integral=integral,
                                                locked_tilts=locked_tilts))
    options = {} if fidelity == "quasi-static" else {"fidelity": fidelity}
    traj = simulate(params, ctrl, x0=ref(0.0).x, t_final=t_final, dt=dt, reference=ref, actuators=actuators,
                    controller_dt=controller_dt, record_every=int(round(controller_dt / dt)), **options)
    spec = ScenarioSpec(name=name, description=description, x0=ref(0.0).x, t_final=t_final, reference=ref)
    return ScenarioResult(spec=spec, controller="locked-tilt" if locked_tilts else controller, trajectory=traj,
                          metrics=pose_metrics(traj, trajectory, params), controller_object=ctrl)
