"""The full-pose scenarios in :func:`tiltquad.simulate_batch`: :func:`pose_batch` -> :class:`PoseBatch`.

Builds what :func:`tiltquad.reference.scenarios.run_pose` (through
:func:`~tiltquad.reference.trajectory_file.fly_trajectory`) flies — the lead-compensated
:class:`~tiltquad.reference.TrajectoryReference`, the
:class:`~tiltquad.control.schedule.TrackingController` on the default schedule (or the
:class:`~tiltquad.control.schedule.TimeVaryingLQR`), the start at the trajectory's own state and
the duration rounded up to the controller grid — so that a Monte Carlo flies N perturbed
vehicles along it in one call: ``pb = pose_batch("pose-circle", P); res = pb.run(vehicles)``.
The reference is sampled once per grid and the gain table once (both memoised), so repeated
chunks of a campaign pay for neither again.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ...errors import InputError
from ...params import VehicleParams

__all__ = ["PoseBatch", "pose_batch", "MEMO_SIZE"]

#: How many pose_batch results are kept (by their arguments).
MEMO_SIZE = 4
_MEMO: OrderedDict = OrderedDict()


@dataclass(frozen=True)
class PoseBatch:
    """A pose scenario ready for :func:`tiltquad.simulate_batch` (see :func:`pose_batch`).

    Attributes
    ----------
    name : str
    controller : TrackingController or TimeVaryingLQR
    reference : TrajectoryReference
        Callable ``t -> Setpoint`` (state along the pose, feedforward input).
    trajectory : PoseTrajectory
        The pose itself (what :func:`~tiltquad.reference.scenarios.pose_metrics` measures against).
    x0 : ndarray (12,)
        The trajectory's state at t = 0.
    t_final, dt, controller_dt : float, s
    actuators : str
    fidelity : str
    """

    name: str
    controller: object
    reference: object
    trajectory: object
    x0: np.ndarray
    t_final: float
    dt: float
    controller_dt: float
    actuators: str = "realistic"
    fidelity: str = "quasi-static"

    def run(self, params, *, x0=None, **options):
        """``simulate_batch(params, controller, x0=x0 or self.x0, t_final=..., dt=..., controller_dt=...,
        reference=..., actuators=..., fidelity=..., **options)`` -> BatchResult, with this scenario's
        values unless ``options`` overrides them (e.g. a shorter ``t_final``, ``wind``,
        ``n_threads``); ``params`` one VehicleParams or N, ``x0`` (12,) or (N, 12) (default the
        trajectory's start for all)."""
        from .simulate import simulate_batch

        kw = dict(t_final=self.t_final, dt=self.dt, controller_dt=self.controller_dt, reference=self.reference,
                  actuators=self.actuators, fidelity=self.fidelity)
        kw.update(options)
        return simulate_batch(params, self.controller, x0=self.x0 if x0 is None else x0, **kw)


def pose_batch(name: str, params: VehicleParams, *, fidelity: str = "quasi-static", dt: float = 1e-3,
               controller_dt: float = 2e-3, integral=(), controller: str = "scheduled",
               locked_tilts: bool = False, actuators: str = "realistic", t_final: float | None = None) -> PoseBatch:
    """``pose-circle`` / ``pose-inspect`` as :func:`~tiltquad.reference.scenarios.run_pose`
    flies them for ``params`` (the design vehicle): the same reference, controller, start and
    grid (``tests/test_batch_tracking.py`` checks the flight against ``run_pose``'s).

    The last :data:`MEMO_SIZE` results are kept by their arguments: the same call returns the same
    PoseBatch, whose reference table (the batch's ~6,300 feedforward samples, ~10 ms each under
    ``"full"``) is then sampled once for every campaign along it in this process.

    Parameters
    ----------
    name : "pose-circle" or "pose-inspect"
    params : VehicleParams
        The vehicle the feedforward and the gains are designed for.
    fidelity : "quasi-static" or "full"
        ``"full"``: second-order servos in the lead compensation and the full-fidelity
        feedforward correction (``TrajectoryReference(full=True)``).
    dt, controller_dt : float, s
    integral : () or ("xE", "yE", "zE")
        LQI integrators of the schedule.
    controller : "scheduled" or "tvlqr"
    locked_tilts : bool
        The standard quadcopter's flight (tilts locked at 0, attitude from its thrust direction).
    actuators : "realistic" or "ideal"
    t_final : float, s, optional
        Fly only this long (rounded up to the controller grid); default the whole trajectory
        (6.3 s, 10 s). Also the time-varying LQR's horizon (its design costs ~10 ms a step).
    """
    if not isinstance(params, VehicleParams):
        raise InputError(f"params must be a VehicleParams, got {type(params).__name__}")
    integral = tuple(integral)  # once: an iterator would be used up by the key
    try:
        key = (name, params, fidelity, dt, controller_dt, integral, controller, locked_tilts, actuators, t_final)
        hash(key)
    except TypeError:
        key = None
    hit = _MEMO.get(key) if key is not None else None
    if hit is not None:
        _MEMO.move_to_end(key)
        return hit
    pb = _build(name, params, fidelity=fidelity, dt=dt, controller_dt=controller_dt, integral=integral,
                controller=controller, locked_tilts=locked_tilts, actuators=actuators, t_final=t_final)
    if key is not None:
        _MEMO[key] = pb
        while len(_MEMO) > MEMO_SIZE:
            _MEMO.popitem(last=False)
    return pb


def _build(name, params, *, fidelity, dt, controller_dt, integral, controller, locked_tilts, actuators,
           t_final) -> PoseBatch:
    from ...actuators import DEFAULT_SERVO_OMEGA_N, DEFAULT_SERVO_ZETA
    from ...control.schedule import TimeVaryingLQR, TrackingController
    from ...reference.feedforward import TrajectoryReference
    from ...reference.pose import quadcopter_trajectory
    from ...reference.scenarios import pose_circle, pose_inspect, pose_schedule

    builders = {"pose-circle": pose_circle, "pose-inspect": pose_inspect}
    if name not in builders:
        raise InputError(f"pose scenario {str(name)!r:.80} is not one of {', '.join(builders)}")
    if controller not in ("scheduled", "tvlqr") or (controller == "tvlqr" and (locked_tilts or integral)):
        raise InputError(f"controller = {str(controller)!r:.40}: must be 'scheduled', or 'tvlqr' without "
                         "locked tilts or integral action")
    trajectory, _ = builders[name]()
    flown = quadcopter_trajectory(trajectory, params) if locked_tilts else trajectory
    servo = (DEFAULT_SERVO_OMEGA_N, DEFAULT_SERVO_ZETA) if fidelity != "quasi-static" and actuators != "ideal" else None
    ref = TrajectoryReference(params, flown, lead=actuators != "ideal", locked_tilts=locked_tilts,
                              lead_step=controller_dt, servo=servo, full=servo is not None)
    duration = trajectory.duration if t_final is None else float(t_final)
    if not (math.isfinite(duration) and 0.0 < duration <= trajectory.duration):
        raise InputError(f"t_final = {t_final!r:.40}: must be in (0, {trajectory.duration:g}] s")
    t_final = math.ceil(duration / controller_dt - 1e-9) * controller_dt
    if controller == "tvlqr":
        ctrl = TimeVaryingLQR(params, ref, t_final=t_final, dt=controller_dt)
    else:
        ctrl = TrackingController(pose_schedule(params, dt=controller_dt, integral=integral, locked_tilts=locked_tilts))
    x0 = np.array(ref(0.0).x)
    x0.setflags(write=False)
    return PoseBatch(name=name, controller=ctrl, reference=ref, trajectory=trajectory, x0=x0, t_final=t_final,
                     dt=dt, controller_dt=controller_dt, actuators=actuators, fidelity=fidelity)
