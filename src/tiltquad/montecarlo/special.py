"""Monte Carlo campaigns of the special flights: a rotor failure (issue 12) and ``pose-circle`` (issue 15).

Both fly the default uncertainty (``uncertainty-default``: vehicle parameters, initial offsets and
a steady wind, :func:`~tiltquad.montecarlo.sampling.draw_samples`, sample ``i`` fixed by the seed
and ``i``) on a controller designed once for the nominal vehicle, in memory (no run folder), and
return a :class:`SpecialCampaign`: one column per measure, one row per sample, and a summary with
the rate and its Wilson interval.

:func:`failure_campaign`
    Hover at 3 m (:func:`~tiltquad.sim.faults.failure_scenario`); each sample's rotor ``K``
    (uniform over ``rotors``) stops at ``t_f`` (uniform in ``fault_window``, on the 10 ms grid);
    the controller learns of it after the detection delay and reconfigures
    (:func:`~tiltquad.sim.faults.recovery_controller`, designed on the nominal vehicle). Measured
    as :func:`~tiltquad.sim.faults.run_failure_scenario` measures: at ``t_f + after`` (5 s) the
    distance to the hover point and the roll/pitch error to the post-failure hover attitude, the
    altitude lost (3 m minus the lowest recorded altitude, samples every 10 ms), ground contact up
    to then. *Recovered* = no contact, loss <= 1 m, <= 0.3 m, <= 2° (the issue's targets);
    *survived* = no ground contact up to ``t_f + after``. Engines: ``"batch"``
    (:func:`tiltquad.simulate_batch` with ``faults`` and ``recovery``: the strict hover only, an
    affine law) and ``"loop"`` (one :func:`tiltquad.simulate` per sample: strict or relaxed).
    Quasi-static fidelity (faults need the first-order servo).
:func:`pose_campaign`
    ``pose-circle`` (or ``pose-inspect``) with the scheduled gains (LQI on the position by default)
    through :func:`~tiltquad.sim.batch.pose.pose_batch`, ``fidelity="full"`` by default, realistic
    actuators. Each flight starts at the trajectory's start plus its sampled offsets and, by
    default, flies the trajectory joined from there over :data:`POSE_JOIN_S` (2 s,
    :class:`~tiltquad.reference.JoinedReference`: what a planner commands to a vehicle that is
    not on its trajectory); ``join=0`` commands the trajectory itself from t = 0, so the start
    offset counts as tracking error. *Success* = completed with an RMS position error against
    the commanded reference (over the controller updates, :attr:`BatchResult.rms_position_error`)
    <= ``tol`` (3 cm). The summary gives the throughput in vehicle-steps/s of the compiled batch
    (integrated steps over the wall time of the calls).

Measured (default vehicle, ``uncertainty-default``, seed 0, 2 shared cores under load)
    Rotor failure, batch, strict recovery, 1000 flights: 0 recovered, 0 survived (927 ground
    contacts, 73 Euler singularities: the 79° strict hover is not reached from level flight).
    Loop, relaxed recovery (:class:`~tiltquad.sim.faults.RelaxedHoverController`, the default),
    300 flights: 49 recovered (16.3 %, Wilson [12.6, 20.9] %), 293 survived (97.7 %, [95.3,
    98.9] %); altitude loss p50 0.10 m, p90 0.25 m; position p50 0.31 m; attitude p50 3.3°. The
    wind and the parameter errors limit it: a spinning hover leans its axis by
    ``atan(kd |w| / (m g))`` (column ``lean_for_wind_deg``, p50 3.0°); 50 % recover where that
    is below 1°, none above 4° (docs/failures.md). ``pose-circle``, scheduled LQI, ``"full"``, 1000 flights
    (``bench/bench_pose.py --campaign 1000``, 2-core AVX2 machine): joined over 2 s, 1000 of
    1000 succeed (Wilson [99.6, 100] %; RMS p50 1.01 cm, max 1.87 cm), 5.15 M vehicle-steps/s
    (median of 4; 5.18 M unjoined in the same run: the join costs nothing measurable). From
    t = 0 (``join=0``): 218 of 1000 (21.8 %, Wilson [19.4, 24.5] %; RMS p50 3.9 cm, max 6.9 cm)
    against a ceiling of 99.3 % (below); with the set-point designs' Bryson position deviation
    (0.75 m) instead of :data:`~tiltquad.reference.scenarios.POSE_MAX_DEVIATION` (4 cm) 0.1 %.
    The table in :mod:`tiltquad.reference.scenarios` splits the unjoined failures: every flight
    without the ±0.2 m start offsets succeeds (max 1.5 cm), the offsets are what fails.

Floor and ceiling (:func:`pose_rms_floor`)
    No controller can close a start offset ``e0`` faster than the rotors' whole thrust allows;
    the campaign gives each flight that floor (``rms_floor_m``) and the share of flights whose
    floor is within the tolerance (``success_ceiling``). On ``uncertainty-default`` (10^5 draws,
    seed 0) the floor's p50 is 1.72 cm, p99 2.94 cm, max 3.48 cm: 99.3 % can succeed *at best*,
    with ideal actuators and the thrust pointing anywhere at once. Real flights sit at about
    twice their floor (hover LQR from the same offsets, ideal actuators: 1.7-2.3x,
    ``tests/test_pose_floor.py``), and at twice the floor only 36 % of the start offsets
    fit in 3 cm (68 % at 1.5x): unjoined, the ≥ 99 % target of issue 15 would need a start within
    ~0.1 m of the trajectory, not better gains. Joined (the default), the start position is on
    the commanded reference (the join does not absorb velocity offsets; the default uncertainty
    has none), so this floor does not apply.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._check import integer, nonnegative
from .._display import num, summary_html, summary_repr
from ..errors import InputError
from ..params import VehicleParams
from ..state import EULER, POSITION, VELOCITY
from .sampling import draw_samples
from .stats import wilson_interval
from .uncertainty import Uncertainty

__all__ = ["SpecialCampaign", "failure_campaign", "pose_campaign", "pose_rms_floor", "RECORD_DT", "POSE_SUCCESS_TOL",
           "POSE_JOIN_S",
           "FULLER_COST"]

#: Sample period of the failure campaign's recorded flights (altitude loss, evaluation time), s.
RECORD_DT = 0.01
#: Success of a pose flight: RMS position error at most this, m (issue 15).
POSE_SUCCESS_TOL = 0.03
#: Default join of a pose campaign: each flight's trajectory joined from its start over this long, s.
POSE_JOIN_S = 2.0
#: ``min ∫ e² dt`` over ``ë = a``, ``|a| <= 1``, from ``e = 1``, ``ė = 0`` (Fuller's problem):
#: 0.7640 by the discretised convex problem (``tests/test_pose_floor.py`` solves it again), rounded
#: down; the bang-bang correction with one switch costs 0.7667.
FULLER_COST = 0.76
_TARGETS = {"altitude_loss_m": 1.0, "position_error_m": 0.3, "attitude_error_deg": 2.0}


@dataclass(frozen=True, kw_only=True, eq=False)
class SpecialCampaign:
    """A finished special campaign.

    Attributes
    ----------
    name : str
        ``"rotor-failure"`` or the pose scenario's name.
    columns : mapping str -> ndarray (n,)
        Per sample: the sampled inputs (``param_*``, ``dx0_*``, ``wind_*``) and the measures
        (SI; angles in deg), ``status`` (str) and the success flags.
    summary : dict
        JSON-ready: ``n``, ``rate`` and ``wilson_95`` of the success flag, the per-group rates,
        percentiles, ``timing``.
    """

    name: str
    columns: Mapping[str, np.ndarray]
    summary: Mapping[str, Any]

    def _summary(self) -> list[tuple[str, str]]:
        lo, hi = self.summary["wilson_95"]
        return [("name", self.name), ("n", str(self.summary["n"])),
                (self.summary["success_label"], f"{100 * self.summary['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"),
                ("elapsed", f"{num(self.summary['timing']['wall_s'], 3)} s")]

    __repr__ = summary_repr
    _repr_html_ = summary_html


def _rate(flags: np.ndarray) -> dict[str, Any]:
    k, n = int(np.count_nonzero(flags)), int(flags.size)
    return {"k": k, "n": n, "rate": k / n if n else 0.0, "wilson_95": list(wilson_interval(k, n))}


def _params(params) -> VehicleParams:
    P = VehicleParams.default() if params is None else params
    if not isinstance(P, VehicleParams):
        raise InputError(f"params must be a VehicleParams, got {type(P).__name__}")
    return P


def _setup(n, P: VehicleParams, uncertainty, seed, x0):
    """(n, seed, uncertainty, samples) checked and drawn around the start ``x0`` (12,)."""
    n = integer(n, "n", minimum=1, maximum=10**7)
    seed = integer(seed, "seed", minimum=0)
    unc = Uncertainty.preset("default") if uncertainty is None else uncertainty
    if not isinstance(unc, Uncertainty):
        raise InputError(f"uncertainty must be an Uncertainty (or None for uncertainty-default), got {type(unc).__name__}")
    return n, seed, unc, draw_samples(unc, P, x0, seed=seed, start=0, stop=n)


def _fault_draws(seed: int, n: int, rotors: tuple[int, ...], window: tuple[float, float]):
    """(rotor (n,) int, fault time (n,) s on the RECORD_DT grid): one stream of the seed, two
    doubles per sample, so sample ``i`` depends only on ``seed`` and ``i``."""
    u = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(12,)))).random((n, 2))
    rotor = np.asarray(rotors, dtype=np.int64)[np.minimum((u[:, 0] * len(rotors)).astype(np.int64), len(rotors) - 1)]
    lo, hi = window
    t = np.round((lo + u[:, 1] * (hi - lo)) / RECORD_DT) * RECORD_DT
    return rotor, np.clip(t, lo, hi)


def _measure(t, x, status: str, event_time: float, t_fault: float, after: float, start, hover_att) -> dict:
    """Recovery measures of one flight at ``t_eval = t_fault + after``: ``t`` (T,) s and ``x``
    (T, 12) its recorded samples up to its last one, ``start`` (3,) m the hover point,
    ``hover_att`` (2,) rad the post-failure roll and pitch. A flight that stopped before
    ``t_eval`` is measured at its last sample and has not survived."""
    t_eval = t_fault + after
    upto = t <= t_eval + 1e-9
    i = int(np.flatnonzero(upto)[-1])
    reached = bool(t[-1] >= t_eval - 1e-9)
    contact = status == "ground" and event_time <= t_eval + 1e-9
    pos = float(np.linalg.norm(x[i, POSITION] - start))
    d = x[i, EULER][:2] - hover_att
    att = float(np.degrees(np.abs((d + math.pi) % (2.0 * math.pi) - math.pi)).max())  # wrapped, as recovery_metrics
    loss = float(start[2] - x[upto, 11].min())
    survived = reached and not contact
    ok = (survived and loss <= _TARGETS["altitude_loss_m"] and pos <= _TARGETS["position_error_m"]
          and att <= _TARGETS["attitude_error_deg"])
    return {"ground_contact": bool(contact), "altitude_loss_m": loss, "position_error_m": pos, "attitude_error_deg": att,
            "evaluated_at_s": float(t[i]), "survived": bool(survived), "recovered": bool(ok)}


def failure_campaign(n: int, *, params: VehicleParams | None = None, uncertainty: Uncertainty | None = None,
                     seed: int = 0, rotors=(1, 2, 3, 4), fault_window=(0.5, 1.5), hover_kind: str = "relaxed",
                     engine: str | None = None, controller: str = "lqi", detection_delay: float | None = None,
                     after: float = 5.0, dt: float = 1e-3, controller_dt: float = 2e-3, chunk_size: int = 512,
                     n_threads: int | None = None, workers: int = 1) -> SpecialCampaign:
    """Monte Carlo of a rotor failure in hover (module docstring).

    Parameters
    ----------
    n : int
        Samples.
    params : VehicleParams, optional
        The nominal vehicle (design of the controllers and of the recovery); default preset.
    uncertainty : Uncertainty, optional
        Default ``uncertainty-default``.
    seed : int
    rotors : sequence of ints in 1..4
        The failed rotor is uniform over these.
    fault_window : (float, float), s
        The failure time is uniform in it (on the 10 ms grid).
    hover_kind : "strict" or "relaxed"
        The post-failure hover: ``"relaxed"`` (default; the only one reached from level flight,
        loop engine only) or ``"strict"`` (the 79° hover: every flight is lost, module docstring).
    engine : "batch" or "loop", optional
        Default: ``"loop"`` for the relaxed hover, ``"batch"`` for the strict one.
    controller : "lqi" or "lqr"
        The nominal controller.
    detection_delay : float, s, optional
        Default :data:`~tiltquad.sim.faults.DETECTION_DELAY` (20 ms).
    after : float, s
        Evaluation time after the failure.
    dt, controller_dt : float, s
    chunk_size : int
        Vehicles per batch call (bounds the recorded memory, ~60 kB a vehicle).
    n_threads : int, optional
    workers : int
        Loop engine: local processes flying the samples (1: in this process). The columns do not
        depend on it.

    Returns
    -------
    SpecialCampaign
        Columns: the samples, ``rotor``, ``fault_time_s``, ``status``, the measures of the module
        docstring, ``survived``, ``recovered``, and with a wind ``lean_for_wind_deg`` (``atan(kd |w| / (m g))``,
        the lean a hover needs against the sample's wind). Summary: ``rate`` (recovered), ``survived``,
        ``per_rotor`` (both rates), ``hover_kind``, ``engine``, ``timing``.
    """
    from ..sim.faults import DETECTION_DELAY, failure_scenario
    from .entry import WORKERS_MAX

    if engine is None and hover_kind in ("strict", "relaxed"):
        engine = "loop" if hover_kind == "relaxed" else "batch"
    if engine not in ("batch", "loop"):
        raise InputError(f"engine = {str(engine)!r:.40}: must be 'batch' or 'loop'")
    if hover_kind not in ("strict", "relaxed") or (engine == "batch" and hover_kind != "strict"):
        raise InputError(f"hover_kind = {str(hover_kind)!r:.40}: 'strict' (either engine) or 'relaxed' (engine 'loop')")
    rotors = tuple(int(integer(r, "rotor", minimum=1, maximum=4)) for r in rotors)
    lo, hi = (float(v) for v in fault_window)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
        raise InputError(f"fault_window = {fault_window!r:.60}: must be 0 < low <= high, s")
    delay = DETECTION_DELAY if detection_delay is None else float(detection_delay)
    P = _params(params)
    spec, _ = failure_scenario("rotor-failure", P)
    n, seed, unc, s = _setup(n, P, uncertainty, seed, spec.x0)
    rotor, t_fault = _fault_draws(seed, n, rotors, (lo, hi))
    t0 = time.perf_counter()
    fly = _fly_failures_batch if engine == "batch" else _fly_failures_loop
    rows, steps = fly(P, s, unc.has_wind, spec, rotor, t_fault, dict(
        hover_kind=hover_kind, controller=controller, delay=delay, after=after, dt=dt, controller_dt=controller_dt,
        chunk_size=integer(chunk_size, "chunk_size", minimum=1), n_threads=n_threads, t_final=hi + after,
        workers=integer(workers, "workers", minimum=1, maximum=WORKERS_MAX)))
    wall = time.perf_counter() - t0
    cols: dict[str, np.ndarray] = {**s.inputs, "rotor": rotor, "fault_time_s": t_fault}
    for key in rows[0]:
        cols[key] = np.array([r[key] for r in rows])
    # the tilt a hover needs against the sample's steady wind, atan(kd |w_h| / (m g)): a spinning
    # (relaxed) hover cannot meet it with the rotor tilts, so its axis leans by that much
    if unc.has_wind:
        cols["lean_for_wind_deg"] = np.array([math.degrees(math.atan(0.5 * (q.kdx + q.kdy) * math.hypot(w[0], w[1])
                                                                     / (q.m * q.g))) for q, w in zip(s.params, s.wind)])
    summary = {"n": n, "success_label": "recovered", **_rate(cols["recovered"]),
               "survived": _rate(cols["survived"]), "hover_kind": hover_kind, "engine": engine,
               "controller": controller, "fault_window_s": [lo, hi], "detection_delay_s": delay, "after_s": after,
               "targets": dict(_TARGETS),
               "per_rotor": {str(k): {"recovered": _rate(cols["recovered"][rotor == k]),
                                      "survived": _rate(cols["survived"][rotor == k])} for k in rotors},
               "timing": {"wall_s": wall, "vehicle_steps": steps, "vehicle_steps_per_s": steps / wall if wall > 0 else None}}
    return SpecialCampaign(name="rotor-failure", columns=cols, summary=summary)


def _hover_attitudes(P: VehicleParams, rotors, kind: str) -> dict[int, np.ndarray]:
    """Post-failure hover roll and pitch (rad) of the nominal vehicle per failed rotor."""
    from ..envelope import failed_hover

    out = {}
    for k in sorted(set(int(r) for r in rotors)):
        case = failed_hover(P, (k,), None, relaxed=kind == "relaxed", spin="natural" if kind == "relaxed" else "any")
        op = case.strict if kind == "strict" else case.relaxed
        if op is None:
            raise InputError(f"no {kind} hover after rotor {k} fails: {case.message[:80]}")
        out[k] = np.asarray(op.x[EULER][:2], dtype=np.float64)
    return out


def _fly_failures_batch(P, s, has_wind, spec, rotor, t_fault, o):
    from ..sim.batch import simulate_batch
    from ..sim.batch.faults import Recovery, vehicle_faults
    from ..sim.scenarios import make_controller

    level, start = spec.reference(0.0), np.asarray(spec.x0[POSITION], dtype=np.float64)
    nominal = make_controller(o["controller"], P, dt=o["controller_dt"])
    rec = Recovery(params=P, level=level, position=tuple(start), detection_delay=o["delay"], hover_kind="strict")
    att = _hover_attitudes(P, rotor, "strict")
    every = round(RECORD_DT / o["dt"])
    rows, steps = [], 0
    kw = {} if o["n_threads"] is None else {"n_threads": o["n_threads"]}
    for a in range(0, len(rotor), o["chunk_size"]):
        b = min(a + o["chunk_size"], len(rotor))
        res = simulate_batch(list(s.params[a:b]), nominal, x0=spec.x0[None, :] + s.dx0[a:b], t_final=o["t_final"],
                             dt=o["dt"], controller_dt=o["controller_dt"], wind=s.wind[a:b] if has_wind else None,
                             actuators="realistic", ground=True, faults=vehicle_faults("rotor", rotor[a:b], t_fault[a:b]),
                             recovery=rec, record_every=every, **kw)
        steps += res.vehicle_steps
        for i in range(b - a):
            keep = res.t <= res.last_time[i] + 0.5 * o["dt"]
            m = _measure(res.t[keep], res.x[i, keep], str(res.status[i]), float(res.event_time[i]),
                         float(t_fault[a + i]), o["after"], start, att[int(rotor[a + i])])
            rows.append({"status": str(res.status[i]), **m})
    return rows, steps


def _fly_failures_loop(P, s, has_wind, spec, rotor, t_fault, o):
    """One :func:`tiltquad.simulate` per sample, in this process or in ``o["workers"]`` local
    processes (spawned, each designing its own controllers; the rows come back in sample order)."""
    att = _hover_attitudes(P, rotor, o["hover_kind"])
    items = [(s.params[i], spec.x0 + s.dx0[i], tuple(s.wind[i]) if has_wind else None, int(rotor[i]),
              float(t_fault[i]), att[int(rotor[i])]) for i in range(len(rotor))]
    if o["workers"] <= 1 or len(items) < 2:
        out = [_fly_failure(P, o, it) for it in items]
    else:
        out = _in_processes(P, o, items)
    return [r for r, _ in out], sum(k for _, k in out)


def _in_processes(P, o, items):
    """``_fly_failure`` of every item in ``o["workers"]`` spawned processes, one flight a task (so
    Ctrl-C or an error stops within a flight: :func:`~tiltquad.montecarlo.executors.spawn_pool`
    cancels the pending ones and terminates the workers)."""
    import concurrent.futures as cf

    from ..errors import MonteCarloError
    from .executors import spawn_pool

    with spawn_pool(o["workers"]) as ex:
        futures = [ex.submit(_fly_failure, P, o, it) for it in items]
        try:
            return [f.result() for f in futures]
        except cf.process.BrokenProcessPool:
            raise MonteCarloError("a worker process died (killed, out of memory, or a script that starts workers "
                                  "without an `if __name__ == \"__main__\":` guard)") from None


@functools.lru_cache(maxsize=4)
def _nominal(P: VehicleParams, controller: str, controller_dt: float):
    """The nominal controller, designed once per process (it keeps its state in ``z``)."""
    from ..sim.scenarios import make_controller

    return make_controller(controller, P, dt=controller_dt)


def _fly_failure(P, o, item):
    """``(row, steps)`` of one loop-engine failure flight; ``item`` = (vehicle, x0, wind, rotor,
    fault time, post-failure roll and pitch)."""
    from ..sim.faults import RotorFailure, failure_scenario, recovery_controller
    from ..sim.simulate import simulate

    vehicle, x0, wind, k, t_f, att = item
    spec, _ = failure_scenario("rotor-failure", P)
    level, start = spec.reference(0.0), np.asarray(spec.x0[POSITION], dtype=np.float64)
    nominal = _nominal(P, o["controller"], o["controller_dt"])
    fault = RotorFailure(k, t_f)
    ctrl, ref, _ = recovery_controller(P, nominal, [fault], position=start, detection_delay=o["delay"],
                                       dt=o["controller_dt"], level=level, hover_kind=o["hover_kind"])
    traj = simulate(vehicle, ctrl, x0=x0, t_final=o["t_final"], dt=o["dt"], controller_dt=o["controller_dt"],
                    reference=ref, actuators="realistic", ground=True, faults=[fault], wind=wind,
                    record_every=round(RECORD_DT / o["dt"]))
    ends = [e.time for e in traj.events if e.kind.value == traj.status.value]
    event = ends[-1] if ends else float("nan")
    m = _measure(traj.t, traj.x, traj.status.value, event, t_f, o["after"], start, att)
    return {"status": traj.status.value, **m}, int(round(traj.t[-1] / o["dt"]))


def pose_rms_floor(offset, params, wind, *, duration: float, max_reference_speed: float,
                   max_reference_acceleration: float) -> np.ndarray:
    """The lowest RMS position error any controller can reach from a start offset, m.

    A vehicle that starts ``e0 = |offset|`` away from its trajectory (at the trajectory's
    velocity) must accelerate relative to it to close the gap. Its rotors give at most
    ``F_max = Σ_i kp Ω_max²`` in any direction (the tilts and the attitude taken as free and
    instantaneous, the actuators as ideal), the drag at most ``kd_max |v - w|`` with
    ``|v - w| <= max_reference_speed + |w| + v_c``, and ``m δa = F + D + m (g - a_ref)`` bounds
    the relative acceleration by ``A = (F_max + kd_max (v_ref + |w| + v_c)) / m + g + a_ref,max``.
    ``v_c = sqrt(2 A e0)`` is the fastest relative speed of a correction under ``A`` that still
    stops (a fixed point, iterated from ``v_c = 0`` upwards). The best any controller can do is
    then Fuller's problem along the offset: ``∫ |e|² dt >= C e0^{5/2} / sqrt(A)``
    (:data:`FULLER_COST` ``C``; the optimal correction takes ~2.2 ``sqrt(e0/A)``, far less than a
    flight), so ``RMS >= sqrt(C e0^{5/2} / (sqrt(A) duration))``. Every assumption favours the
    vehicle: the flown RMS is larger (``tests/test_pose_floor.py`` checks it flight by flight).

    Parameters
    ----------
    offset : (n, 3) array, m
        Initial position offsets (the velocity offsets must be zero).
    params : sequence of n VehicleParams
    wind : (n, 3) array, m/s
    duration : float, s
        The time the RMS is taken over.
    max_reference_speed, max_reference_acceleration : float, m/s and m/s²
        Largest ``|ṗ_ref|`` and ``|p̈_ref|`` along the trajectory.

    Returns
    -------
    (n,) array, m
    """
    e0 = np.linalg.norm(np.asarray(offset, dtype=np.float64).reshape(-1, 3), axis=1)
    w = np.linalg.norm(np.asarray(wind, dtype=np.float64).reshape(-1, 3), axis=1)
    m = np.array([p.m for p in params])
    fmax = np.array([4.0 * p.kp * p.omega_max ** 2 for p in params])
    kd = np.array([max(p.kdx, p.kdy, p.kdz) for p in params])
    g = np.array([p.g for p in params])
    base = g + max_reference_acceleration
    A = (fmax + kd * (max_reference_speed + w)) / m + base
    for _ in range(50):  # monotone from below: converges to the smallest fixed point
        A = (fmax + kd * (max_reference_speed + w + np.sqrt(2.0 * A * e0))) / m + base
    return np.sqrt(FULLER_COST * e0 ** 2.5 / (np.sqrt(A) * duration))


def _reference_extremes(trajectory, t_final: float, dt: float) -> tuple[float, float]:
    ts = np.arange(0.0, t_final + 0.5 * dt, dt)
    smp = [trajectory.sample(float(t)) for t in ts]
    return (max(float(np.linalg.norm(p.velocity)) for p in smp),
            max(float(np.linalg.norm(p.acceleration)) for p in smp))


def pose_campaign(n: int, *, name: str = "pose-circle", params: VehicleParams | None = None,
                  uncertainty: Uncertainty | None = None, seed: int = 0, fidelity: str = "full",
                  integral=("xE", "yE", "zE"), tol: float = POSE_SUCCESS_TOL, chunk_size: int = 8192,
                  n_threads: int | None = None, join: float = POSE_JOIN_S) -> SpecialCampaign:
    """Monte Carlo of a pose flight with the scheduled gains (module docstring).

    Parameters
    ----------
    n : int
    name : "pose-circle" or "pose-inspect"
    params : VehicleParams, optional
        The nominal vehicle (feedforward and gain schedule); default preset.
    uncertainty : Uncertainty, optional
        Default ``uncertainty-default``; its initial offsets are added to the trajectory's start.
    seed : int
    fidelity : "quasi-static" or "full"
    integral : () or ("xE", "yE", "zE")
        The schedule's LQI integrators (default: LQI).
    tol : float, m
        Success: RMS position error at most this.
    chunk_size : int
        Vehicles per :func:`tiltquad.simulate_batch` call.
    n_threads : int, optional
    join : float, s
        Each flight flies its trajectory joined from its start over this long
        (:class:`~tiltquad.reference.JoinedReference`, what a planner commands to a vehicle that
        starts off the trajectory), and its error is taken against that joined reference; 0: the
        trajectory from t = 0, so a start offset counts as tracking error (and the summary's
        ``success_ceiling`` gives the share that :func:`pose_rms_floor` allows at all).

    Returns
    -------
    SpecialCampaign
        Columns: the samples, ``status``, ``rms_position_error_m``, ``final_position_error_m``,
        ``success``. Summary: ``rate`` and ``wilson_95``, ``rms_position_error_m`` percentiles
        (p50, p95, p99, max), ``timing``: ``setup_s`` (design, the nominal flight that tabulates
        the reference and the gains), ``batch_s`` (the campaign's simulate_batch calls) and
        ``vehicle_steps_per_s`` (integrated steps over ``batch_s``).
    """
    from ..reference.join import JoinedReference
    from ..sim.batch.pose import pose_batch

    join = nonnegative(join, "join")
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and tol > 0):
        raise InputError(f"tol = {tol!r:.40}: must be a positive number of metres")
    P = _params(params)
    t0 = time.perf_counter()
    pb = pose_batch(name, P, fidelity=fidelity, integral=tuple(integral))
    n, seed, unc, s = _setup(n, P, uncertainty, seed, pb.x0)
    chunk = integer(chunk_size, "chunk_size", minimum=1)
    kw = {} if n_threads is None else {"n_threads": n_threads}
    pb.run(P, **kw)  # the nominal flight: tabulates the reference and the gains (memoised), loads the kernel
    setup = time.perf_counter() - t0
    status, rms, final = [], [], []
    steps, busy = 0, 0.0
    for a in range(0, n, chunk):
        b = min(a + chunk, n)
        ref = JoinedReference(pb.reference, s.dx0[a:b, POSITION], join) if join else pb.reference
        res = pb.run(list(s.params[a:b]), x0=pb.x0[None, :] + s.dx0[a:b], wind=s.wind[a:b] if unc.has_wind else None,
                     reference=ref, **kw)
        steps, busy = steps + res.vehicle_steps, busy + res.wall_seconds
        status += [str(v) for v in res.status]
        rms.append(np.asarray(res.rms_position_error, dtype=np.float64))
        final.append(np.asarray(res.final_position_error, dtype=np.float64))
    wall = time.perf_counter() - t0
    cols: dict[str, np.ndarray] = {**s.inputs, "status": np.array(status), "rms_position_error_m": np.concatenate(rms),
                                   "final_position_error_m": np.concatenate(final)}
    cols["success"] = (cols["status"] == "completed") & (cols["rms_position_error_m"] <= tol)
    r = cols["rms_position_error_m"]
    ceiling = None
    if not join and not np.any(s.dx0[:, VELOCITY]):  # the floor: no join, no velocity offsets
        vmax, amax = _reference_extremes(pb.trajectory, pb.t_final, pb.controller_dt)
        cols["rms_floor_m"] = pose_rms_floor(s.dx0[:, POSITION], s.params, s.wind, duration=pb.t_final,
                                             max_reference_speed=vmax, max_reference_acceleration=amax)
        ceiling = _rate(cols["rms_floor_m"] <= tol)
    summary = {"n": n, "success_label": "success", **_rate(cols["success"]), "tol_m": float(tol), "fidelity": fidelity,
               "integral": list(integral), "scenario": name, "success_ceiling": ceiling, "join_s": join,
               "rms_position_error_m": {q: float(np.nanpercentile(r, p)) for q, p in
                                        (("p50", 50), ("p95", 95), ("p99", 99), ("max", 100))},
               "timing": {"wall_s": wall, "setup_s": setup, "batch_s": busy, "vehicle_steps": steps,
                          "vehicle_steps_per_s": steps / busy if busy > 0 else None}}
    return SpecialCampaign(name=name, columns=cols, summary=summary)
