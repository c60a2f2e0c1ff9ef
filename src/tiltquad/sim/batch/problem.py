"""The packed input of :func:`tiltquad.simulate_batch`: :func:`pack` -> :class:`Problem`.

Checks every argument (one-line :class:`~tiltquad.errors.InputError` naming the value) and packs
it as float64 arrays, per vehicle ``(N, rows)`` or shared ``(1, rows)`` (broadcast), plus the tables
shared by all vehicles (reference, wind at the RK4 stage times, hold windows), in the layout both
backends read (:mod:`tiltquad.sim.batch.c_loop`: ``ACT`` order of the actuator rows, gains
row-major ``(8, 12 + n_z)``).

``params`` a :class:`VehicleParams` or a sequence of N; ``controller`` an
:class:`~tiltquad.control.lqr.LQRController` or a sequence of N (all with the same integrated
states), or one :class:`~tiltquad.control.schedule.TrackingController` /
:class:`~tiltquad.control.schedule.TimeVaryingLQR` for all (law rows: :mod:`~tiltquad.sim.batch.laws`),
or one or N :class:`~tiltquad.control.allocation.AllocationController` (``allocator="wls"``: rows
of :data:`tiltquad.compiled.c_alloc_ctrl.CTRL` in place of the law rows, ``Problem.alloc``);
``faults`` and ``recovery`` are packed by :mod:`tiltquad.sim.batch.faults`, ``snapshot_time``
(s, shared or (N,)) into the sample index of each vehicle's kept state; ``x0`` (12,) or (N, 12);
``wind`` None, (3,) or (N, 3) steady inertial wind (m/s), a callable ``t -> (3,)`` shared by
all vehicles (sampled at the RK4 stage times into a table, e.g.
:class:`~tiltquad.sim.wind.Gust1Cosine`), or a pair ``(steady, callable)`` (their sum);
``reference`` None (each vehicle's level hover at the origin, as ``tq.simulate``), a
:class:`Setpoint`, or a callable ``t -> Setpoint`` shared by all vehicles (sampled at every
sample time into a table); ``actuators`` "ideal" / "realistic" (built from each vehicle's
parameters) or one :class:`Actuators` for all; ``u0`` None (realistic actuators start at the
reference's input at t = 0, saturated, as ``tq.simulate``), (8,) or (N, 8) initial actuator values
(realistic actuators only; saturated).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ...compiled.arrays import param_values, thread_count, vehicle_rows
from ...control.base import Setpoint
from ...control.allocation import AllocationController
from ...control.lqr import LQRController
from ...errors import InputError, shown
from ...params import VehicleParams
from ...reference.join import JoinedReference, join_table
from ...state import SPIN_SIGNS
from ...trim import hover
from ...fidelity import Fidelity
from ...actuators import DEFAULT_TAU_SERVO, ActuatorModel, Actuators, ServoModel
from ..events import COS_THETA_MIN
from ..scenarios import ScenarioSpec
from ..simulate import time_grid
from ..wind import ConstantWind
from . import c_loop
from .laws import TABLE_CONTROLLERS, constant_laws, table_law

__all__ = ["Problem", "pack", "full_gain_matrix"]

def full_gain_matrix(controller: LQRController) -> tuple[np.ndarray, np.ndarray]:
    """``controller.gain_matrix()`` (:meth:`~tiltquad.control.lqr.LQRController.gain_matrix`): the
    law as ``(K_full (8, 12 + n_int), int_index (n_int,))``; InputError for another controller."""
    if not isinstance(controller, LQRController):
        raise InputError(f"simulate_batch needs LQRController controllers (an affine law), got "
                         f"{type(controller).__name__}")
    return controller.gain_matrix()


@dataclass
class Problem:
    """Everything both backends need, as float64 arrays: per-vehicle ``(N, rows)`` or shared
    ``(1, rows)`` (broadcast), tables shared by all vehicles."""

    n: int
    n_steps: int
    m: int
    dt: float
    cdt: float
    realistic: bool
    ground: bool
    int_idx: np.ndarray          # (nz,) int64
    nlaw: int                    # law row length, laws.law_length(nz)
    x0: np.ndarray               # (N|1, 12)
    y0: np.ndarray               # (N|1, 20)  x0 and the initial actuator values (zeros if ideal)
    prm: np.ndarray              # (N|1, 12)  tiltquad.state.MODEL_PARAM_NAMES
    act: np.ndarray              # (N|1, 7)   c_loop.ACT
    gain: np.ndarray             # (N|1, nlaw)  law rows (laws.law_row)
    wc: np.ndarray               # (N|1, 3)
    ref: np.ndarray              # (R, N|1, 20)  R = 1 (constant) or n_steps + 1
    wt: np.ndarray | None        # (n_steps, 9) or None
    hold_k: np.ndarray           # (H, 2) int64, sample index ranges
    hold_sp: np.ndarray          # (H, 6) position (3), Euler angles (3)
    os_mode: int                 # 0 none, 1 fixed target, 2 relative to the reference
    os: np.ndarray               # (6,) origin, direction
    rec_every: int
    n_rec: int
    nthreads: int
    t_final: float = 0.0
    t_rec: np.ndarray | None = None  # (n_rec,) recorded sample times, s
    z_names: tuple[str, ...] = ()
    scenario: ScenarioSpec | None = None
    full: bool = False           # fidelity "full": y (N|1, 24) with the servos' tilt rates
    gt: np.ndarray | None = None      # (S, nlaw) shared law per controller update (S = ceil(n_steps / m))
    gain2: np.ndarray | None = None   # (N|1, nlaw) law from each vehicle's switch step on
    ksw: np.ndarray | None = None     # (N|1, 1) switch step (float; inf: never)
    fs: np.ndarray | None = None      # (N|1, 8) fault step per actuator (float; inf: none)
    reft: np.ndarray | None = None    # (n_tables, n_steps + 1, 20) per-vehicle reference tables
    rsel: np.ndarray | None = None    # (N|1, 2) table index and row offset of each vehicle
    jt: np.ndarray | None = None      # (n_steps + 1, 10) the join's s and ṡ Rᵀ per sample (reference/join.py)
    jd: np.ndarray | None = None      # (N|1, 3) the join's offset per vehicle, m
    snap: np.ndarray | None = None    # (N|1, 1) sample whose state is kept (float; -1: none)
    alloc: bool = False               # gain rows are AllocationController rows (c_alloc_ctrl.CTRL)

    @property
    def nz(self) -> int:
        return int(self.int_idx.size)


def pack(params, controller, *, x0, t_final, dt, controller_dt, reference, wind, actuators, ground, scenario,
         record_every, max_memory, n_threads, u0=None, fidelity="quasi-static", faults=None, recovery=None,
         snapshot_time=None) -> Problem:
    """Check and pack the arguments of :func:`tiltquad.simulate_batch` (see its docstring)."""
    from .faults import fault_lists, recovery_reference

    clist = _controllers(controller)
    alloc = isinstance(clist[0], AllocationController)
    if alloc:
        _check_alloc(recovery)
    reference = recovery_reference(recovery, reference)
    flists = fault_lists(faults) if faults is not None or recovery is not None else None
    plist = _params(params)
    sizes = {"params": len(plist), "controller": len(clist)}
    x0m = vehicle_rows(x0, 12, "x0", None, finite=True, empty=False)
    sizes["x0"] = x0m.shape[0]
    u0m = None if u0 is None else vehicle_rows(u0, 8, "u0", None, finite=True, empty=False)
    if u0m is not None:
        sizes["u0"] = u0m.shape[0]
    steady, wind_fn = _split_wind(wind, None)
    sizes["wind"] = steady.shape[0]
    if flists is not None:
        sizes["faults"] = len(flists)
    snap = None
    if snapshot_time is not None:
        st = np.asarray(snapshot_time, dtype=object)
        if st.ndim > 1:  # a scalar or one time per vehicle, not a table reshaped into a column
            raise InputError(f"snapshot_time has shape {st.shape}: must be a number or an array (N,) of times, s")
        snap = vehicle_rows(np.reshape(snapshot_time, (-1, 1)), 1, "snapshot_time", None, finite=True, empty=False)
        sizes["snapshot_time"] = snap.shape[0]
    ns = {v for v in sizes.values() if v > 1}  # one row / one object is shared by all vehicles
    if len(ns) > 1:
        raise InputError("inconsistent numbers of vehicles: " + ", ".join(f"{k} {v}" for k, v in sizes.items() if v > 1))
    n = ns.pop() if ns else 1

    t_final, dt, n_steps, cdt, M = time_grid(t_final, dt, controller_dt)
    if not isinstance(ground, bool):
        raise InputError(f"ground = {ground!r}: must be True or False")
    nthreads = thread_count(n_threads)
    if record_every is not None and (isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer))
                                     or record_every < 1):
        raise InputError(f"record_every = {record_every!r}: must be None or an integer >= 1")

    # vehicles
    puniq, pidx = _unique(plist)
    prm = np.array([param_values(p) for p in puniq])
    prm = _per_vehicle_rows(prm, pidx, n)
    full = Fidelity(fidelity) is Fidelity.FULL
    act_rows, realistic = _actuator_rows(actuators, puniq, full)
    act = _per_vehicle_rows(act_rows, pidx, n)
    if u0m is not None and not realistic:
        raise InputError("u0 (initial actuator values) applies to realistic actuators only")
    bad = np.nonzero(np.abs(np.cos(x0m[:, 4])) < COS_THETA_MIN)[0]
    if bad.size:
        raise InputError(f"x0 theta = {float(x0m[bad[0], 4])!r} rad (vehicle {bad[0]}): |cos theta| < {COS_THETA_MIN} "
                         "(Euler-angle singularity)")
    if ground and np.any(x0m[:, 11] < 0.0):
        i = int(np.nonzero(x0m[:, 11] < 0.0)[0][0])
        raise InputError(f"x0 zE = {float(x0m[i, 11])!r} m (vehicle {i}) is below the ground (ground=True)")

    # shared tables
    t_grid = np.arange(n_steps + 1, dtype=np.float64) * dt
    joined, jd = _join(reference, n)
    jt = None
    if joined is not None and (flists is not None or scenario is not None):
        raise InputError("a JoinedReference cannot be flown with faults, a recovery or a scenario's metrics (their "
                         "references are their own)")
    if joined is not None:  # the join is added in the loop; the gains follow the base (the join keeps its attitude)
        reference = joined.base
    ref = _reference_table(reference, puniq, pidx, n, t_grid)
    if joined is not None:
        if ref.shape[1] != 1:
            raise InputError("a JoinedReference joins one shared reference (a Setpoint or a callable t -> Setpoint)")
        ref = np.ascontiguousarray(np.broadcast_to(ref, (t_grid.size, 1, 20)))  # read at every step
        jt = join_table(ref[:, 0], t_grid, joined.duration)
    gt = None
    if alloc:
        cuniq, cidx = _unique(clist)
        rows, ints, z_names = _alloc_rows(cuniq)
        gain = _per_vehicle_rows(rows, cidx, n)
    elif isinstance(clist[0], TABLE_CONTROLLERS):
        gt, ints, z_names = table_law(clist, reference, ref, dt=dt, cdt=cdt, M=M, n_steps=n_steps)
        gain = gt[:1]
    else:
        cuniq, cidx = _unique(clist)
        rows, ints, z_names = constant_laws(cuniq, cdt)
        gain = _per_vehicle_rows(rows, cidx, n)
    y0 = _initial_state(x0m, ref[0, :, 12:20] if u0m is None else u0m, act, realistic)
    if full:  # the servos start at rest
        y0 = np.concatenate([y0, np.zeros((y0.shape[0], 4))], axis=1)
    wt = _wind_table(wind_fn, n_steps, dt) if wind_fn is not None else None
    hold_k, hold_sp, os_mode, os_vec = _scenario_windows(scenario, t_grid, ref[0, 0])
    rec_every, n_rec, t_rec = _recording(record_every, n, n_steps, dt, int(ints.size), max_memory)
    P = Problem(n=n, n_steps=n_steps, m=M, dt=dt, cdt=cdt, realistic=realistic, ground=ground, int_idx=ints,
                nlaw=gain.shape[1], x0=x0m, y0=y0, prm=prm, act=act, gain=gain, wc=steady, ref=ref, wt=wt,
                hold_k=hold_k, hold_sp=hold_sp, os_mode=os_mode, os=os_vec, rec_every=rec_every, n_rec=n_rec,
                nthreads=nthreads, t_final=t_final, t_rec=t_rec, z_names=tuple(z_names), scenario=scenario, full=full,
                gt=gt, snap=None if snap is None else _snapshot_steps(snap, dt, n_steps), alloc=alloc, jt=jt, jd=jd)
    if flists is not None:
        from .faults import pack_faults

        P = pack_faults(P, flists, recovery, clist)
    return P


_REF_MEMO: OrderedDict = OrderedDict()


def _join(reference, n: int):
    """``(JoinedReference or None, (N|1, 3) offsets or None)`` of the ``reference`` argument."""
    if not isinstance(reference, JoinedReference):
        return None, None
    d = reference.offset.reshape(-1, 3)
    if d.shape[0] not in (1, n):
        raise InputError(f"reference has {d.shape[0]} join offsets for {n} vehicles: give one or one per vehicle")
    return reference, np.ascontiguousarray(d)


def _reference_table(reference, puniq, pidx, n: int, t_grid: np.ndarray) -> np.ndarray:
    """(1 | n_steps + 1, 1 | N, 20) ``[x, u]`` of the reference at the sample times.

    A :class:`~tiltquad.reference.TrajectoryReference` (pure, and ~5 ms per sample: its
    feedforward solves an allocation) is sampled once per grid and memoised (the last 4), so
    repeated batches along one trajectory (a Monte Carlo in chunks) sample it once."""
    from ...reference.feedforward import TrajectoryReference

    if isinstance(reference, TrajectoryReference):
        key = (id(reference), t_grid.size, float(t_grid[1] - t_grid[0]) if t_grid.size > 1 else 0.0)
        hit = _REF_MEMO.get(key)
        if hit is not None and hit[0] is reference:
            _REF_MEMO.move_to_end(key)
            return hit[1]
        table = _sample_reference(reference, t_grid)[:, None, :]
        table.setflags(write=False)
        _REF_MEMO[key] = (reference, table)
        while len(_REF_MEMO) > 4:
            _REF_MEMO.popitem(last=False)
        return table
    if reference is None:
        hovers = np.array([np.concatenate([op.x, op.u]) for op in map(hover, puniq)])  # raises TrimError
        return _per_vehicle_rows(hovers, pidx, n)[None]
    if isinstance(reference, Setpoint):
        return np.concatenate([reference.x, reference.u])[None, None, :]
    if callable(reference):
        return _sample_reference(reference, t_grid)[:, None, :]
    raise InputError(f"reference must be a Setpoint or a callable t -> Setpoint, got {type(reference).__name__}")


def _snapshot_steps(t: np.ndarray, dt: float, n_steps: int) -> np.ndarray:
    """(N|1, 1) sample index of each snapshot time (N|1, 1) s, nearest sample; a time outside
    [0, t_final] is a one-line InputError (it gave an all-NaN snapshot)."""
    k = np.rint(t / dt)
    out = (k < 0) | (k > n_steps)
    if out.any():
        raise InputError(f"snapshot_time {float(t[out][0])!r} s: must be within the flight, "
                         f"[0, t_final = {n_steps * dt:g}] s")
    return k


def _initial_state(x0: np.ndarray, u: np.ndarray, act: np.ndarray, realistic: bool) -> np.ndarray:
    """(N|1, 20): ``x0`` (N|1, 12) and the initial actuator values, ``u`` (N|1, 8) saturated by the
    ``act`` rows (N|1, c_loop.ACT) as :meth:`Actuators.saturate_command` (zeros if ideal)."""
    if realistic:
        k = max(u.shape[0], act.shape[0])
        u, act = np.broadcast_to(u, (k, 8)), np.broadcast_to(act, (k, act.shape[1]))
        spin = np.array(SPIN_SIGNS)
        w, al = u[:, :4], u[:, 4:]
        wmax, amax = act[:, 0:1], act[:, 1:2]
        sw = spin * w
        cw = np.where(sw < 0.0, 0.0, np.where(sw > wmax, spin * wmax, w))
        ca = np.where(al < -amax, -amax, np.where(al > amax, amax, al))
        a = np.where(act[:, 6:7] != 0.0, np.concatenate([cw, ca], axis=1), u)
    else:
        a = np.zeros((1, 8))
    k = max(x0.shape[0], a.shape[0])
    return np.concatenate([np.broadcast_to(x0, (k, 12)), np.broadcast_to(a, (k, 8))], axis=1)


def _recording(record_every, n: int, n_steps: int, dt: float, nz: int, max_memory: int):
    """(every, samples, times (n_rec,) or None) of the recorded trajectories, their memory checked."""
    if record_every is None:
        return 0, 0, None
    rec_every = int(record_every)
    ks = np.arange(0, n_steps + 1, rec_every)
    if ks[-1] != n_steps:
        ks = np.append(ks, n_steps)
    n_rec = ks.size
    need = n * n_rec * (12 + 8 + 8 + max(nz, 1)) * 8
    if need > max_memory:
        raise InputError(f"record_every={rec_every} keeps {n_rec} samples of {n} vehicles: {need} bytes "
                         f"({need / 2**30:.3g} GiB) > max_memory = {max_memory} bytes")
    return rec_every, n_rec, ks * dt


def _params(params) -> list[VehicleParams]:
    if isinstance(params, VehicleParams):
        return [params]
    if isinstance(params, (list, tuple)) and params and all(isinstance(p, VehicleParams) for p in params):
        return list(params)
    raise InputError(f"params must be a VehicleParams or a sequence of them, got {type(params).__name__}")


def _controllers(controller) -> list:
    items = list(controller) if isinstance(controller, (list, tuple)) else [controller]
    if not items:
        raise InputError("controller: an empty sequence")
    for c in items:
        if not isinstance(c, (LQRController, AllocationController) + TABLE_CONTROLLERS):
            raise InputError(f"simulate_batch flies LQRController, TrackingController, TimeVaryingLQR (affine "
                             f"laws) or AllocationController, got {type(c).__name__}")
    kinds = {"alloc" if isinstance(c, AllocationController) else isinstance(c, TABLE_CONTROLLERS) for c in items}
    if len(kinds) > 1:
        raise InputError("simulate_batch: LQRController, TrackingController / TimeVaryingLQR and "
                         "AllocationController cannot be mixed")
    return items


def _check_alloc(recovery) -> None:
    """What the batch does not fly with an AllocationController: one-line InputError (faults act
    on the held command as for any law and either fidelity flies; a recovery is an affine law
    switched in)."""
    if recovery is not None:
        raise InputError(f"recovery = {shown(recovery)}: the AllocationController has no affine recovery in "
                         "simulate_batch")


def _alloc_rows(cuniq: list) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """(rows (len(cuniq), len(CTRL)), placeholder int_index (nz,), z_names) of AllocationControllers
    (:func:`~tiltquad.compiled.c_alloc_ctrl.controller_row`: ``wls``, weighted, realistic
    planning actuators; all with the same state, with or without integrators)."""
    from ...compiled.c_alloc_ctrl import controller_row

    rows = [controller_row(c) for c in cuniq]
    names = {c.state_names for c in cuniq}
    if len(names) > 1:
        raise InputError("all AllocationControllers of a batch must have the same state (integral_pole all 0 or "
                         "all > 0)")
    z_names = names.pop()
    return np.array(rows), np.zeros(len(z_names), dtype=np.int64), z_names


def _unique(items) -> tuple[list, np.ndarray]:
    """Distinct objects (by identity) and each item's index among them."""
    first: dict[int, int] = {}
    uniq, index = [], np.empty(len(items), dtype=np.int64)
    for i, it in enumerate(items):
        j = first.setdefault(id(it), len(uniq))
        if j == len(uniq):
            uniq.append(it)
        index[i] = j
    return uniq, index


def _per_vehicle_rows(values: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """``(1, k)`` when every vehicle shares one row, else ``(N, k)``."""
    if values.shape[0] == 1:
        return values
    return values[index] if index.shape[0] == n else np.broadcast_to(values, (n, values.shape[1]))


def _actuator_rows(actuators, plist: list[VehicleParams], full: bool = False) -> tuple[np.ndarray, bool]:
    """Rows in :data:`c_loop.ACT` order (one per distinct vehicle of ``plist``; one shared when
    an :class:`Actuators` is given and not ``full``) and whether the actuators are realistic.
    ``full`` (fidelity "full") needs realistic actuators with the second-order servo, which a
    name builds; the quasi-static batch flies the first-order servo only."""
    if isinstance(actuators, str):
        actuators = Actuators.resolve(actuators, plist[0], servo=ServoModel.SECOND_ORDER if full else ServoModel.FIRST_ORDER)
        per_vehicle = True
    elif isinstance(actuators, Actuators):
        per_vehicle = False
    else:
        raise InputError(f"actuators must be an Actuators or one of 'ideal', 'realistic', got {actuators!r}")
    a = actuators
    second = a.kind is ActuatorModel.REALISTIC and a.servo is ServoModel.SECOND_ORDER
    if full and not second:
        raise InputError(f"fidelity 'full' needs the tilt accelerations: realistic actuators with the second-order "
                         f"servo (got {a.kind.value} actuators, {a.servo.value} servo)")
    if second and not full:
        raise InputError("simulate_batch flies the first-order tilt servo only with fidelity 'quasi-static'; the "
                         "second-order servo runs with fidelity='full'")
    realistic = a.kind is ActuatorModel.REALISTIC
    # the servo gains exactly as Actuators.rates computes them
    skp, s2zw = a.servo_omega_n / (2.0 * a.servo_zeta), 2.0 * a.servo_zeta * a.servo_omega_n
    if per_vehicle:
        rows = np.array([[p.omega_max, p.alpha_max, p.tau_up, p.tau_down, DEFAULT_TAU_SERVO, p.tilt_rate_max, 1.0,
                          skp, s2zw, p.JM_t] for p in plist])
    elif full:
        rows = np.array([[a.omega_max, a.alpha_max, a.tau_up, a.tau_down, a.tau_servo, a.tilt_rate_max,
                          float(a.saturate), skp, s2zw, p.JM_t] for p in plist])
    else:
        rows = np.array([[a.omega_max, a.alpha_max, a.tau_up, a.tau_down, a.tau_servo, a.tilt_rate_max,
                          float(a.saturate), skp, s2zw, 0.0]])
    with np.errstate(divide="ignore"):
        rows[:, 2:5] = 1.0 / rows[:, 2:5] if realistic else 0.0  # reciprocal time constants
    return rows, realistic


def _sample_reference(reference, t: np.ndarray) -> np.ndarray:
    """(T, 20) ``[x, u]`` of a callable reference at the times ``t``."""
    out = np.empty((t.size, 20))
    prev = None
    for k, tk in enumerate(t.tolist()):
        sp = reference(tk)
        if sp is not prev:
            if not isinstance(sp, Setpoint):
                raise InputError(f"reference({tk!r}) returned {type(sp).__name__}, expected a Setpoint")
            row = np.concatenate([sp.x, sp.u])
            prev = sp
        out[k] = row
    return out


def _wind_table(fn, n_steps: int, dt: float) -> np.ndarray:
    """(n_steps, 9): ``fn`` at the RK4 stage times ``t_k``, ``t_k + dt/2``, ``t_k + dt``
    (each rounded as :func:`~tiltquad.sim.integrators.rk4_step` rounds them)."""
    w0 = np.asarray(fn(0.0), dtype=np.float64)
    if w0.shape != (3,):
        raise InputError(f"wind(0) must return shape (3,), got {w0.shape}")
    out = np.empty((n_steps, 3, 3))
    hh = 0.5 * dt
    for k in range(n_steps):
        t = k * dt
        for s, ts in enumerate((t, t + hh, t + dt)):
            out[k, s] = np.asarray(fn(ts), dtype=np.float64)
    return out.reshape(n_steps, 9)


def _split_wind(wind, n: int | None):
    """(steady (1|N, 3), callable or None)."""
    if wind is None:
        return np.zeros((1, 3)), None
    if isinstance(wind, ConstantWind):
        return np.array([wind.velocity]), None
    if callable(wind):
        return np.zeros((1, 3)), wind
    if isinstance(wind, tuple) and len(wind) == 2 and callable(wind[1]) and not callable(wind[0]):
        return vehicle_rows(wind[0], 3, "wind (steady part)", n, finite=True, empty=False), wind[1]
    return vehicle_rows(wind, 3, "wind", n, finite=True, empty=False), None


def _scenario_windows(spec: ScenarioSpec | None, t: np.ndarray, ref0: np.ndarray):
    """Hold windows as sample ranges, and the overshoot's (mode, origin + direction), exactly as
    :func:`tiltquad.sim.scenarios.metrics` selects them."""
    if spec is None:
        return np.zeros((0, 2), dtype=np.int64), np.zeros((0, 6)), 0, np.zeros(6)
    if not isinstance(spec, ScenarioSpec):
        raise InputError(f"scenario must be a ScenarioSpec (tiltquad.sim.scenarios.scenario), got {type(spec).__name__}")
    if len(spec.holds) > c_loop.MAXH:
        raise InputError(f"scenario {spec.name!s} has {len(spec.holds)} hold windows; at most {c_loop.MAXH}")
    ks, sps = [], []
    for t0, t1, sp in spec.holds:
        w = np.nonzero((t >= t0 - 1e-12) & (t <= t1 + 1e-12))[0]
        ks.append((w[0], w[-1]) if w.size else (1, 0))
        sps.append(np.concatenate([sp.x[9:12], sp.x[3:6]]))
    hold_k = np.array(ks, dtype=np.int64).reshape(-1, 2)
    hold_sp = np.array(sps, dtype=np.float64).reshape(-1, 6)
    if spec.move is not None:
        d = spec.move / np.linalg.norm(spec.move)
        return hold_k, hold_sp, 1, np.concatenate([spec.x0[9:12] + spec.move, d])
    e0 = spec.x0[9:12] - ref0[9:12]
    n0 = np.linalg.norm(e0)
    if n0 > 0:
        return hold_k, hold_sp, 2, np.concatenate([np.zeros(3), e0 / n0])
    return hold_k, hold_sp, 0, np.zeros(6)
