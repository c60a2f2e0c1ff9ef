"""Batched closed-loop simulation of N vehicles at once: :func:`simulate_batch` -> :class:`BatchResult`.

The same closed loop as :func:`tiltquad.simulate` (whose module docstring specifies the step
logic exactly) — RK4 at ``dt``, an affine controller every ``controller_dt`` with zero-order hold
(LQR/LQI, the scheduled :class:`~tiltquad.control.schedule.TrackingController`, the
:class:`~tiltquad.control.schedule.TimeVaryingLQR`; :mod:`~tiltquad.sim.batch.laws`),
saturation with the spin sign kept, actuator faults and reconfiguration
(:mod:`~tiltquad.sim.batch.faults`), realistic actuators (first-order rotors with ``tau_up`` /
``tau_down``, rate-limited tilt servos) as 8 extra states (12 with the second-order servos of
fidelity ``"full"``), wind evaluated at each RK4 stage time, divergence / singularity / ground
events — for N vehicles, each with its own parameters, initial state, steady wind, controller
gains and faults (shared values broadcast), in float64. Every vehicle
agrees with ``tq.simulate`` to rounding (``tests/test_batch.py``: within 1e-12, typically 1e-14),
and a vehicle's result is bitwise the same whatever the other vehicles and the thread count.

Memory is O(N) by default: per-vehicle final state, status, event time and metrics reduced on the
fly (those of :func:`tiltquad.sim.scenarios.metrics`); trajectories only with ``record_every``,
their size ``N * T * (12 + 8 + 8 + n_z) * 8`` bytes checked against ``max_memory`` first. Inputs
are packed by :mod:`tiltquad.sim.batch.problem`, run by :mod:`~tiltquad.sim.batch.c_backend`
(compiled, cached) or :mod:`~tiltquad.sim.batch.numpy_backend` (no compiler). Measured design
notes and figures: ``docs/performance.md``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from ...compiled.kernel import Backend
from ...control.allocation import AllocationController
from ...control.base import Setpoint
from ...errors import InputError
from ...control.lqr import LQRController
from ...control.schedule import TimeVaryingLQR, TrackingController
from ...params import VehicleParams
from ...reference.join import apply_join
from ...actuators import ActuatorModel, Actuators
from ..scenarios import ScenarioSpec
from . import c_loop
from .c_backend import load_batch_kernel, loads, run_c
from .faults import Recovery
from .numpy_backend import run_numpy
from .problem import Problem, pack
from .result import STATUS, BatchResult

__all__ = ["simulate_batch", "DEFAULT_MAX_MEMORY"]

#: Default limit of the recorded trajectories' memory, bytes (2 GiB).
DEFAULT_MAX_MEMORY = 2 * 1024**3


def simulate_batch(
    params: VehicleParams | Sequence[VehicleParams],
    controller: LQRController | TrackingController | TimeVaryingLQR | AllocationController | Sequence,
    *,
    x0,
    t_final: float,
    dt: float,
    controller_dt: float | None = None,
    reference: Setpoint | Callable[[float], Setpoint] | None = None,
    wind=None,
    actuators: Actuators | ActuatorModel | str = ActuatorModel.REALISTIC,
    ground: bool = False,
    u0=None,
    scenario: ScenarioSpec | None = None,
    record_every: int | None = None,
    max_memory: int = DEFAULT_MAX_MEMORY,
    n_threads: int | None = None,
    backend: str | None = None,
    fidelity: str = "quasi-static",
    faults=None,
    recovery: Recovery | None = None,
    snapshot_time=None,
) -> BatchResult:
    """Fly N vehicles in closed loop at once, as :func:`tiltquad.simulate` flies one.

    Parameters
    ----------
    params : VehicleParams or sequence of N
    controller : LQRController or sequence of N, or a TrackingController / TimeVaryingLQR, or AllocationController(s)
        LQR gains per vehicle (all with the same integrated states;
        :func:`~tiltquad.sim.batch.problem.full_gain_matrix`), or one scheduled / time-varying
        controller for all, its gains tabulated per controller update along the shared
        ``reference`` (:mod:`tiltquad.sim.batch.laws`; pose scenarios: :func:`~tiltquad.sim.batch.pose.pose_batch`),
        or one or N :class:`~tiltquad.control.allocation.AllocationController` with
        ``allocator="wls"`` (weighted, realistic planning actuators; all with or all without
        integrators): its step in C (:mod:`tiltquad.compiled.c_alloc_ctrl`, the twin of the Python
        step with ``backend="c"``) per vehicle at each update, each controller inverting its own
        ``params``; compiled backend, either fidelity, faults but no ``recovery``.
    x0 : array (12,) or (N, 12)
        Initial full states (SI); ``|cos θ| >= COS_THETA_MIN``, ``zE >= 0`` if ``ground``.
    t_final : float, s (a multiple of ``dt``)
    dt : float, s
        RK4 step and sample period.
    controller_dt : float, s, optional
        Controller period, a multiple of ``dt`` (default ``dt``); a discrete design must be run at
        its own ``dt``.
    reference : Setpoint, callable t -> Setpoint or JoinedReference, optional
        Shared by all vehicles; default: each vehicle's level hover at the origin. Sampled at
        every sample time (a :class:`~tiltquad.reference.TrajectoryReference` once per grid,
        memoised: it is pure and costs ~5 ms a sample). A
        :class:`~tiltquad.reference.JoinedReference` with one offset per vehicle (or one for
        all) joins the shared base from each start: the loop adds each vehicle's join to the
        base at every step (what ``tq.simulate`` flies with that vehicle's JoinedReference);
        not with ``faults`` or ``recovery``.
    wind : None, array (3,) or (N, 3), callable t -> (3,), or (steady, callable)
        Inertial air velocity, m/s (see :mod:`tiltquad.sim.batch.problem`).
    actuators : "ideal", "realistic" or Actuators
        A name builds each vehicle's actuators from its parameters (``Actuators.ideal`` /
        ``Actuators.realistic``); an :class:`Actuators` is shared.
    ground : bool
        Stop a vehicle with status ``ground`` when ``zE < 0``.
    u0 : array (8,) or (N, 8), optional
        Initial actual actuator values ``Ω1..Ω4`` (rad/s), ``α1..α4`` (rad) (realistic actuators
        only; saturated); default: the reference's input at ``t = 0`` saturated (each vehicle's
        hover input with the default reference), as :func:`tiltquad.simulate`.
    scenario : ScenarioSpec, optional
        Reduce this scenario's overshoot and hold-window metrics on the fly (for
        :meth:`BatchResult.metrics`); it sets nothing else of the run.
    record_every : int, optional
        Keep the trajectories at every n-th sample (and the flight's last); default: none (O(N)
        memory). A vehicle that stops early between two kept samples ends at the one before its
        stop (unlike ``tq.simulate``, which keeps the stop sample): its state at the stop is
        ``final_state``, its time ``last_time``.
    max_memory : int, bytes
        Largest memory the recorded trajectories may take (checked before running).
    n_threads : int, optional
        OpenMP threads (default: all cores).
    backend : {"c", "numpy"}, optional
        See :func:`~tiltquad.sim.batch.c_backend.load_batch_kernel`.
    fidelity : {"quasi-static", "full"}
        As :func:`tiltquad.simulate`: ``"full"`` flies realistic actuators with the second-order
        tilt servo and the rotor and tilt reaction torques (both backends).
    faults : None, list of RotorFailure / ServoStuck, or a sequence of N such lists
        Applied as ``tq.simulate`` applies them (:mod:`tiltquad.sim.faults`: to the held saturated
        command at every update from the fault's step on). One list is shared by all vehicles, N
        entries (a list, a fault or None) give each its own, e.g.
        :func:`~tiltquad.sim.batch.faults.vehicle_faults` (Monte Carlo over failure time and rotor).
    recovery : Recovery, optional
        Reconfigure after each vehicle's faults as :func:`tiltquad.sim.faults.recovery_controller`
        (:class:`~tiltquad.sim.batch.faults.Recovery`): the nominal LQR until the first fault plus
        the detection delay, then the recovery LQI (lost actuator forced) with its reference, per
        vehicle. Only affine recoveries (``hover_kind="strict"``); needs ``reference=None`` (the
        reference before the switch is ``recovery.level``).
    snapshot_time : float or array (N,), s, optional
        Keep each vehicle's state at this time (e.g. 5 s after its failure):
        :attr:`BatchResult.snapshot_state`.

    Returns
    -------
    BatchResult

    Raises
    ------
    InputError
        Malformed options (one line naming the value), inconsistent N, too much memory requested.
    TrimError
        With the default reference, a vehicle that cannot hover (``sqrt(m g / (4 kp)) > omega_max``).

    Notes
    -----
    Of ``tq.simulate``'s options, the adaptive integrators, ``progress`` and controllers
    other than the affine ones and the ``wls`` allocation controller above are not available here; the events of
    a run are its terminal status and time (no per-actuator saturation events, the saturation
    times are kept). Callable winds and references are sampled in Python (~3 and ~1 calls per
    step), so they are shared by all vehicles.
    """
    t_start = time.perf_counter()
    P = pack(params, controller, x0=x0, t_final=t_final, dt=dt, controller_dt=controller_dt, reference=reference,
             wind=wind, actuators=actuators, ground=ground, scenario=scenario, record_every=record_every,
             max_memory=max_memory, n_threads=n_threads, u0=u0, fidelity=fidelity, faults=faults, recovery=recovery,
             snapshot_time=snapshot_time)
    n_loaded = loads()
    loaded = load_batch_kernel(backend=backend)
    fresh = loads() > n_loaded  # this call loaded (and maybe compiled) the kernel
    if loaded.backend is Backend.C:
        y, z, uc, met, rec = run_c(loaded.kernel, P)
    elif P.alloc:
        raise InputError(f"backend = {loaded.backend.value!r}: simulate_batch flies the AllocationController in the "
                         f"compiled kernel only ({loaded.reason or 'numpy requested'})")
    else:
        y, z, uc, met, rec = run_numpy(P)
    return _result(P, y, z, uc, met, rec, loaded, fresh, t_start)


def _reference_rows(P: Problem, k: np.ndarray) -> np.ndarray:
    """(N, 20): each vehicle's reference ``[x, u]`` at its sample ``k`` (N,)."""
    n = P.n
    if P.reft is not None:
        sel = np.broadcast_to(P.rsel, (n, 2)).astype(np.int64)
        return P.reft[sel[:, 0], np.clip(k + sel[:, 1], 0, P.reft.shape[1] - 1)]
    ref = P.ref
    r_idx = k if ref.shape[0] > 1 else np.zeros(n, dtype=np.int64)
    v_idx = np.arange(n) if ref.shape[1] > 1 else np.zeros(n, dtype=np.int64)
    rows = ref[r_idx, v_idx]
    if P.jt is not None:
        apply_join(rows, P.jt[k], P.jd)
    return rows


def _result(P: Problem, y, z, uc, met, rec, loaded, fresh, t_start) -> BatchResult:
    Mr = c_loop.MET
    t_rec, ref, scenario, t_final = P.t_rec, P.ref, P.scenario, P.t_final
    actuators = "realistic" if P.realistic else "ideal"
    n, dt, H = P.n, P.dt, P.hold_k.shape[0]
    col = lambda name, width=None: met[:, Mr[name]] if width is None else met[:, Mr[name]:Mr[name] + width]  # noqa: E731
    status = np.array([s.value for s in STATUS])[col("status").astype(np.int64)]
    ev = col("event_step")
    event_time = np.where(ev >= 0, ev * dt, np.nan)
    kl = col("last_step").astype(np.int64)
    last_time = kl * dt
    final_state, final_act = y[:, :12], y[:, 12:20]  # views: no copies of (N, k) arrays
    # the reference position at each vehicle's last sample (ref: (1 | n_steps + 1, 1 | N, 20))
    final_err = np.linalg.norm(final_state[:, 9:12] - _reference_rows(P, kl)[:, 9:12], axis=1)
    lo = col("last_outside")
    sat_time = col("sat_steps", 8) * dt
    effort = np.where(kl > 0, col("effort") + col("effort_c"), 0.0)
    overshoot = hold_pos = hold_att = None
    if scenario is not None:
        # sim.scenarios.metrics: max(0.0, max over samples) and builtin max over the windows
        # (max(a, b) keeps a unless b > a, so a NaN never wins)
        os_max = col("overshoot")
        overshoot = np.where(os_max > 0.0, os_max, 0.0) if P.os_mode else np.zeros(n)
        hold_pos, hold_att = np.zeros(n), np.zeros(n)
        for h in range(H):
            hp, ha = met[:, Mr["hold"] + h], met[:, Mr["hold"] + H + h]
            hold_pos = np.where(hp > hold_pos, hp, hold_pos)
            hold_att = np.where(ha > hold_att, ha, hold_att)
    traj = {}
    if rec is not None:
        ks = np.rint(t_rec / dt).astype(np.int64)
        if P.reft is not None:
            rows = np.clip(ks[None, :] + P.rsel[:, 1:2].astype(np.int64), 0, P.reft.shape[1] - 1)
            reference = P.reft[np.broadcast_to(P.rsel[:, :1].astype(np.int64), rows.shape), rows][..., :12]
            reference = np.broadcast_to(reference, (n,) + reference.shape[1:])
        else:
            reference = ref[ks if ref.shape[0] > 1 else np.zeros(t_rec.size, dtype=np.int64), :, :12]
            if P.jt is not None:  # (T, N, 12): each vehicle's joined reference
                reference = np.repeat(reference, P.jd.shape[0], axis=1)
                apply_join(reference, P.jt[ks][:, None, :], P.jd[None])
                reference = reference[:, 0] if reference.shape[1] == 1 else reference.transpose(1, 0, 2)
            else:
                reference = reference[:, 0]
        traj = dict(t=t_rec, x=rec[0], u_cmd=rec[1], u=rec[2], z=rec[3][:, :, :P.nz], reference=reference)
    settings = {
        "t_final": t_final, "dt": dt, "controller_dt": P.cdt, "actuators": actuators, "ground": P.ground,
        "record_every": P.rec_every or None, "n_threads": P.nthreads or None,
        "scenario": None if scenario is None else str(scenario.name),
    }
    return BatchResult(
        n=n, t_final=t_final, dt=dt, controller_dt=P.cdt, actuators=actuators, status=status,
        event_time=event_time, last_time=last_time, final_state=final_state, final_actuators=final_act,
        final_command=uc, final_z=z, saturation_time=sat_time,
        final_position_error=final_err, max_position_error=col("max_pos_err"),
        last_outside_time=np.where(lo >= 0, lo * dt, np.nan), max_abs_phi=col("max_abs_phi"),
        max_abs_theta=col("max_abs_theta"), max_abs_alpha=col("max_abs_alpha", 4), thrust_impulse=effort,
        rms_position_error=np.sqrt(col("sq_pos_err") / np.maximum(col("n_sq"), 1.0)), min_altitude=-col("neg_min_ze"),
        snapshot_state=None if P.snap is None else col("snapshot", 12),
        overshoot=overshoot, hold_position_error=hold_pos, hold_attitude_error=hold_att,
        z_names=P.z_names, backend=loaded.backend.value, compile_seconds=loaded.compile_seconds if fresh else 0.0,
        load_seconds=loaded.load_seconds if fresh else 0.0, wall_seconds=time.perf_counter() - t_start, settings=settings,
        _scenario=scenario, **traj,
    )
