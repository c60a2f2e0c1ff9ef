"""Batched closed-loop simulation of N vehicles at once: :func:`simulate_batch` -> :class:`BatchResult`.

The same closed loop as :func:`tiltquad.simulate` (whose module docstring specifies the step
logic exactly) — RK4 at ``dt``, the LQR/LQI controller every ``controller_dt`` with zero-order hold,
saturation with the spin sign kept, realistic actuators (first-order rotors with ``tau_up`` /
``tau_down``, rate-limited tilt servos) as 8 extra states, wind evaluated at each RK4 stage time,
divergence / singularity / ground events — for N vehicles, each with its own parameters, initial
state, steady wind and controller gains (shared values broadcast), in float64.

Equality
    For the same inputs every vehicle agrees with ``tq.simulate`` to rounding (``tests/test_batch.py``:
    final states and recorded trajectories within 1e-12, typically 1e-14): the compiled right-hand
    side is :mod:`tiltquad.codegen`'s, printed from the SymPy twin (one source of physics), with its
    own sin/cos (within 1 ulp) and FMA contraction; the controller is the one matrix of
    :func:`full_gain_matrix`. N = 1 is no special case: a vehicle runs in a padded SIMD block, so
    its result is bitwise the same whatever the other vehicles of the batch and the thread count.

Design, with the numbers that chose it (2-core AVX-512 Xeon at 2.6 GHz, gcc 12; rates in
vehicle-steps per second, realistic actuators, seed LQR at 1 kHz, dt = 1 ms; ``bench/bench_batch.py``)
    The closed loop is C appended to codegen's kernel (:mod:`tiltquad.sim._batch_c`), compiled on
    first use and cached like it. Each OpenMP thread takes blocks of 8 vehicles (one AVX-512
    vector of float64) and runs *all* steps of a block while its state sits in L1; each phase of a
    step is its own loop over the 8 lanes that gcc vectorises (``-fopt-info-vec``, kept in the
    cache's ``meta.json`` and checked by the tests): the controller update, the per-sample metrics,
    each active hold window, and each of the 4 RK4 stages with the model inlined. Realistic
    actuators change the inputs at every stage, so the input-dependent part of the model (4 tilt
    sin/cos pairs, thrusts) is evaluated 4 times per step (~2,570 flops per closed-loop step);
    with ideal actuators once per controller update. What the measurements decided:

    * the actuator rates multiply by reciprocal time constants (``tq.simulate`` divides; 1 ulp)
      instead of 32 divisions per step: +15 %; one loop per RK4 stage instead of the whole step in
      one loop: the same speed, smaller loops;
    * invariant flags as 64-bit integers, invariants read into locals, selects instead of ORed
      masks: without them gcc 12 left the metrics loops scalar ("no vectype", "control flow");
    * blocks of 8 vehicles rather than codegen's 16: alike at large N (14.8 vs 14.0 M/s per core),
      half the cost of a single vehicle (a padded block);
    * outputs vehicle-major ``(N, k)``: structure-of-arrays outputs cost a cache-line miss per row
      and block (~6 µs per block), 15 % at N = 1e6.

    Measured, 2 threads: **27 M/s at N = 1e5** (29 M/s at 1e3-1e4; 22 M/s at 1e6, where the
    allocation and the result arrays weigh; 29 M/s with the controller at 500 Hz; 43 M/s with
    ideal actuators), about 14.5 M/s per core, ~42 % of the FP64 peak by the bench's flop count.
    One vehicle, 10 s at 1 kHz: **5.6 ms** (``tq.simulate``: 0.7 s).

Start-up
    First call in an empty cache (cold): SymPy generation of the model plus one gcc run, **~8 s**
    (7.4-8.5 s measured; codegen's own kernel is a separate cache entry); later processes load the
    cached library in **~10 ms** (about 0.5 s for the whole process with the imports). Where no
    compiler works the numpy fallback runs the same loop (``backend == "numpy"``, same numbers to
    ~1e-12, ~500x slower). ``TILTQUAD_BACKEND=numpy`` forces it, ``TILTQUAD_CACHE`` moves the
    cache (see :mod:`tiltquad.codegen`).

Memory
    O(N) by default: per-vehicle final state, status, event time and metrics reduced on the fly
    (those of :func:`tiltquad.sim.scenarios.metrics`). Trajectories only with ``record_every``,
    decimated; their size, ``N * T * (12 + 8 + 8 + n_z) * 8`` bytes, is checked against
    ``max_memory`` before anything runs.

Inputs
    ``params`` a :class:`VehicleParams` or a sequence of N; ``controller`` an
    :class:`~tiltquad.control.lqr.LQRController` or a sequence of N (all with the same integrated
    states); ``x0`` (12,) or (N, 12); ``wind`` None, (3,) or (N, 3) steady inertial wind, a callable
    ``t -> (3,)`` shared by all vehicles (sampled in Python at the RK4 stage times into a table,
    e.g. :class:`~tiltquad.sim.wind.Gust1Cosine`), or a pair ``(steady, callable)`` (their sum);
    ``reference`` None (each vehicle's level hover at the origin, as ``tq.simulate``), a
    :class:`Setpoint`, or a callable ``t -> Setpoint`` shared by all vehicles (sampled at every
    sample time into a table); ``actuators`` "ideal" / "realistic" (built from each vehicle's
    parameters) or one :class:`Actuators` for all.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import subprocess
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..compiled.arrays import param_values, thread_count, vehicle_rows
from ..compiled.fallback import numpy_rhs
from ..compiled.kernel import Backend, Kernel
from ..compiled.loader import load_compiled, resolve_backend
from ..compiled.cache import cache_dir
from ..compiled.toolchain import variants as build_variants
from .._choice import Choice
from ..control.base import Setpoint
from ..control.lqr import LQRController
from ..errors import InputError
from ..params import VehicleParams
from ..state import SPIN_SIGNS, STATE_NAMES
from . import _batch_c
from .actuators import DEFAULT_TAU_SERVO, ActuatorModel, Actuators
from .events import COS_THETA_MIN, DIVERGENCE_BOUND, Event, EventKind, SimStatus
from ..trim import hover
from .result import Trajectory
from .scenarios import SETTLE_BAND, ScenarioSpec
from .simulate import _time_grid
from .wind import ConstantWind

__all__ = ["simulate_batch", "BatchResult", "BatchStatus", "full_gain_matrix", "load_batch_kernel",
           "BatchKernel", "BATCH_BLOCK", "DEFAULT_MAX_MEMORY"]

#: Vehicles per SIMD block of the compiled closed loop (one AVX-512 vector of float64).
BATCH_BLOCK = 8

#: Default limit of the recorded trajectories' memory, bytes (2 GiB).
DEFAULT_MAX_MEMORY = 2 * 1024**3


class BatchStatus(Choice):
    """How each vehicle's run ended (the values of :class:`~tiltquad.sim.events.SimStatus`)."""

    __label__ = "batch status"

    COMPLETED = SimStatus.COMPLETED.value
    DIVERGED = SimStatus.DIVERGED.value
    SINGULAR = SimStatus.SINGULAR.value
    GROUND = SimStatus.GROUND.value


# status codes of the kernels, in this order
_STATUS = (BatchStatus.COMPLETED, BatchStatus.DIVERGED, BatchStatus.SINGULAR, BatchStatus.GROUND)
_IR, _IPSI = STATE_NAMES.index("r"), STATE_NAMES.index("psi")


# ---------------------------------------------------------------------------------- the controller
def full_gain_matrix(controller: LQRController) -> tuple[np.ndarray, np.ndarray]:
    """The LQR/LQI law of ``controller`` as one matrix on the full 12-state error.

    :class:`~tiltquad.control.lqr.LQRController` commands ``u = ref.u - K [e_layout; z]`` plus, for
    seed designs, the yaw loop ``v d`` with ``v = -(k_r e_r + k_ψ e_ψ)``; all of it is linear in the
    full error ``e = x - ref.x`` (Euler angles wrapped to (-π, π]) and the integrators ``z``::

        u = ref.u - K_full [e; z]          z_next = z + dt_c e[int_index]

    with ``K_full[:, layout] = K_x``, ``K_full[:, 12:] = K_z`` and, for seed designs,
    ``K_full[:, r] = k_r d`` and ``K_full[:, ψ] = k_ψ d`` (``d`` the yaw direction).

    Parameters
    ----------
    controller : LQRController

    Returns
    -------
    K_full : ndarray (8, 12 + n_int)
        Rad/s or rad of input per unit of state (SI), columns :data:`tiltquad.STATE_NAMES` then the
        controller's ``state_names``.
    int_index : ndarray (n_int,) of int
        The full-state index integrated by each integrator.
    """
    if not isinstance(controller, LQRController):
        raise InputError(f"simulate_batch needs LQRController controllers (an affine law), got "
                         f"{type(controller).__name__}")
    d = controller.design
    layout = [STATE_NAMES.index(s) for s in d.linear_model.state_names]
    n = len(layout)
    K = np.zeros((8, 12 + len(d.integral)))
    K[:, layout] = d.K[:, :n]
    K[:, 12:] = d.K[:, n:]
    if controller.yaw_direction is not None:
        K[:, _IR] += controller.yaw_gains[0] * controller.yaw_direction
        K[:, _IPSI] += controller.yaw_gains[1] * controller.yaw_direction
    return K, np.array([STATE_NAMES.index(s) for s in d.integral], dtype=np.int64)


# ---------------------------------------------------------------------------------- the result
def _readonly(a, dtype=np.float64):
    if a is None:
        return None
    a = np.asarray(a, dtype=dtype)
    if a.flags.writeable:
        a.setflags(write=False)
    return a


@dataclass(frozen=True, kw_only=True, eq=False)
class BatchResult:
    """N closed-loop flights (read-only arrays, SI units; vehicle axis first).

    Attributes
    ----------
    n : int
        Number of vehicles N.
    t_final, dt, controller_dt : float
        s.
    actuators : str
        ``"ideal"`` or ``"realistic"``.
    status : ndarray (N,) of str
        :class:`BatchStatus` values: ``completed``, ``diverged``, ``singular``, ``ground``.
    event_time : ndarray (N,)
        Time of the terminal event, s (as the event of ``tq.simulate``: for a state divergence the
        step's end ``t_{k+1}``, for a non-finite command its update time); NaN when completed.
    last_time : ndarray (N,)
        Time of each vehicle's last sample (``t_final`` when completed), s.
    final_state : ndarray (N, 12)
        Full state at the last sample (the last good state of a diverged vehicle).
    final_actuators : ndarray (N, 8)
        Actual ``Ω1..Ω4, α1..α4`` at the last sample (the held saturated command for ideal
        actuators).
    final_command : ndarray (N, 8)
        The last raw (unsaturated) command.
    final_z : ndarray (N, n_z)
        Controller integrators after the last update.
    saturation_time : ndarray (N, 8)
        Time each actuator's command was clipped, s (kept steps only, as ``tq.simulate``).
    final_position_error, max_position_error : ndarray (N,)
        ``|p - p_ref|`` at the last sample and its maximum over the samples, m.
    last_outside_time : ndarray (N,)
        Last sample time with a position error ``>= SETTLE_BAND`` (2 cm), s; NaN if none.
    max_abs_phi, max_abs_theta : ndarray (N,)
        rad.
    max_abs_alpha : ndarray (N, 4)
        Largest ``|α_i|`` of the actual tilts, rad.
    thrust_impulse : ndarray (N,)
        Trapezoid of ``Σ kp Ω_i²`` over the samples (actual speeds), N s.
    overshoot, hold_position_error, hold_attitude_error : ndarray (N,) or None
        m, m, rad: the scenario metrics of :func:`tiltquad.sim.scenarios.metrics` when
        ``scenario`` was given (else None).
    t : ndarray (T,) or None
        Recorded sample times (``record_every``), s.
    x, u_cmd, u, z : ndarray (N, T, 12 / 8 / 8 / n_z) or None
        Recorded state, raw command, actual input and integrators (as :class:`Trajectory`);
        NaN after a vehicle's last sample.
    reference : ndarray (T, 12) or None
        ``reference(t).x`` at the recorded times (vehicle 0's).
    z_names : tuple of str
    backend : str
        ``"c"`` or ``"numpy"``.
    compile_seconds, load_seconds, wall_seconds : float
        Compilation and kernel load in this call (0 when the process had loaded the kernel
        already; compilation also 0 from the disk cache), and the whole call, s.
    settings : dict
        The options of the run (JSON-compatible).
    """

    n: int
    t_final: float
    dt: float
    controller_dt: float
    actuators: str
    status: np.ndarray
    event_time: np.ndarray
    last_time: np.ndarray
    final_state: np.ndarray
    final_actuators: np.ndarray
    final_command: np.ndarray
    final_z: np.ndarray
    saturation_time: np.ndarray
    final_position_error: np.ndarray
    max_position_error: np.ndarray
    last_outside_time: np.ndarray
    max_abs_phi: np.ndarray
    max_abs_theta: np.ndarray
    max_abs_alpha: np.ndarray
    thrust_impulse: np.ndarray
    overshoot: np.ndarray | None = None
    hold_position_error: np.ndarray | None = None
    hold_attitude_error: np.ndarray | None = None
    t: np.ndarray | None = None
    x: np.ndarray | None = None
    u_cmd: np.ndarray | None = None
    u: np.ndarray | None = None
    z: np.ndarray | None = None
    reference: np.ndarray | None = None
    z_names: tuple[str, ...] = ()
    backend: str = "c"
    compile_seconds: float = 0.0
    load_seconds: float = 0.0
    wall_seconds: float = 0.0
    settings: dict = field(default_factory=dict)
    _scenario: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                object.__setattr__(self, f.name, _readonly(v, v.dtype))

    def __repr__(self) -> str:
        counts = ", ".join(f"{s.value} {c}" for s, c in self.counts().items() if c)
        return (f"BatchResult(n={self.n}, t_final={self.t_final:g} s, dt={self.dt:g} s, {self.actuators}, "
                f"{counts}, backend={self.backend!r}, {self.wall_seconds:.3g} s)")

    def counts(self) -> dict[BatchStatus, int]:
        """Number of vehicles per status."""
        return {s: int(np.count_nonzero(self.status == s.value)) for s in BatchStatus}

    @property
    def completed(self) -> np.ndarray:
        """(N,) bool: the vehicles that reached ``t_final``."""
        return self.status == BatchStatus.COMPLETED.value

    @property
    def vehicle_steps(self) -> int:
        """Steps integrated, summed over the vehicles (up to each one's last sample)."""
        return int(np.sum(np.rint(self.last_time / self.dt)))

    def trajectory(self, i: int) -> Trajectory:
        """Vehicle ``i``'s recorded flight as a :class:`~tiltquad.sim.result.Trajectory` (its
        samples up to its last one; the terminal event only, no saturation events).

        Raises
        ------
        InputError
            Without recorded trajectories (``record_every``) or for an index out of range.
        """
        if self.x is None:
            raise InputError("BatchResult.trajectory: nothing recorded (run simulate_batch with record_every)")
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not -self.n <= i < self.n:
            raise InputError(f"vehicle index {i!r} out of range for {self.n} vehicles")
        i = int(i) % self.n
        keep = self.t <= self.last_time[i] + 0.5 * self.dt
        status = SimStatus(str(self.status[i]))
        events = ()
        if status is not SimStatus.COMPLETED:
            events = (Event(time=float(self.event_time[i]), kind=EventKind(status.value),
                            message=f"{status.value} at t = {self.event_time[i]:.6g} s (simulate_batch)"),)
        message = (f"{status.value}: vehicle {i} of {self.n} (simulate_batch), last sample at "
                   f"t = {self.last_time[i]:.6g} s")
        return Trajectory(t=self.t[keep], x=self.x[i, keep], u_cmd=self.u_cmd[i, keep], u=self.u[i, keep],
                          reference=self.reference[keep], z=self.z[i, keep], events=events, status=status,
                          message=message, saturation_time=self.saturation_time[i], z_names=self.z_names,
                          settings={**self.settings, "vehicle": i, "n": self.n})

    def metrics(self, spec: ScenarioSpec | None = None) -> dict[str, np.ndarray]:
        """The measures of :func:`tiltquad.sim.scenarios.metrics`, one entry per vehicle.

        Parameters
        ----------
        spec : ScenarioSpec, optional
            The scenario whose hold windows and overshoot direction were reduced on the fly: the
            one passed to :func:`simulate_batch` as ``scenario`` (checked), or None for it.

        Returns
        -------
        dict
            The same keys as :func:`tiltquad.sim.scenarios.metrics`, each an array (N,):
            floats (``settling_time_s`` NaN where that function returns None) and ``status`` as
            str. Equal to ``metrics(tq.simulate(...), spec, params_i)`` for each vehicle to
            rounding.

        Raises
        ------
        InputError
            If the run reduced no scenario windows (``scenario`` not given) or another one.
        """
        used = self._scenario
        if spec is not None:
            if used is None:
                raise InputError("BatchResult.metrics(spec): the run reduced no scenario windows; "
                                 "pass scenario=spec to simulate_batch")
            if not _same_windows(spec, used):
                raise InputError(f"BatchResult.metrics(spec): spec {spec.name!s} differs from the scenario "
                                 f"{used.name!s} the run reduced")
        elif used is None:
            raise InputError("BatchResult.metrics(): pass scenario=spec to simulate_batch to reduce the "
                             "scenario's hold windows and overshoot")
        completed = self.completed
        none_outside = np.isnan(self.last_outside_time)
        settled = completed & (none_outside | (self.last_outside_time < self.last_time))
        # sim.scenarios.metrics: t[outside[-1] + 1], the product (k + 1) * dt
        k_out = np.rint(np.where(none_outside, -1.0, self.last_outside_time) / self.dt)
        settling = np.where(settled, np.where(none_outside, 0.0, (k_out + 1.0) * self.dt), np.nan)
        duration = self.last_time
        sat = np.max(self.saturation_time, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            fraction = np.where(duration > 0, sat / np.where(duration > 0, duration, 1.0), 0.0)
        return {
            "final_position_error_m": self.final_position_error.copy(),
            "settling_time_s": settling,
            "overshoot_m": self.overshoot.copy(),
            "max_abs_phi_deg": np.degrees(self.max_abs_phi),
            "max_abs_theta_deg": np.degrees(self.max_abs_theta),
            "max_abs_alpha_deg": np.degrees(np.max(self.max_abs_alpha, axis=1)),
            "hold_position_error_m": self.hold_position_error.copy(),
            "hold_attitude_error_deg": np.degrees(self.hold_attitude_error),
            "peak_position_error_m": self.max_position_error.copy(),
            "control_effort_Ns": self.thrust_impulse.copy(),
            "saturated_fraction": fraction,
            "status": self.status.copy(),
        }


def _same_windows(a: ScenarioSpec, b: ScenarioSpec) -> bool:
    if a is b:
        return True
    if a.name != b.name or len(a.holds) != len(b.holds):
        return False
    if (a.move is None) != (b.move is None) or (a.move is not None and not np.array_equal(a.move, b.move)):
        return False
    if not np.array_equal(a.x0[9:12], b.x0[9:12]):
        return False
    return all(h0 == g0 and h1 == g1 and np.array_equal(hs.x, gs.x) for (h0, h1, hs), (g0, g1, gs) in zip(a.holds, b.holds))


# ---------------------------------------------------------------------------------- the kernel
class _Args(ctypes.Structure):
    """Mirror of ``tqb_args`` in :mod:`tiltquad.sim._batch_c`."""

    _L, _D, _I, _P = ctypes.c_long, ctypes.c_double, ctypes.c_int, ctypes.c_void_p
    _fields_ = [
        ("n", _L), ("n_steps", _L), ("m", _L), ("rec_every", _L), ("n_rec", _L),
        ("dt", _D), ("cdt", _D), ("band", _D),
        ("realistic", _I), ("ground", _I), ("nz", _I), ("n_holds", _I), ("os_mode", _I), ("nthreads", _I),
        ("int_idx", _P),
        ("x0", _P), ("x0k", _L), ("x0i", _L),
        ("prm", _P), ("pk", _L), ("pi", _L),
        ("act", _P), ("ak", _L), ("ai", _L),
        ("gain", _P), ("gk", _L), ("gi", _L),
        ("wc", _P), ("wck", _L), ("wci", _L),
        ("ref", _P), ("rs", _L), ("rk", _L), ("ri", _L),
        ("wt", _P), ("wts", _L),
        ("hold_k0", _P), ("hold_k1", _P), ("hold_sp", _P), ("os", _P),
        ("y_out", _P), ("z_out", _P), ("u_out", _P), ("met", _P),
        ("rec_x", _P), ("rec_uc", _P), ("rec_u", _P), ("rec_z", _P),
    ]


@dataclass(frozen=True)
class BatchKernel:
    """What :func:`load_batch_kernel` loaded.

    Attributes
    ----------
    backend : Backend
        ``c`` or ``numpy`` (the fallback).
    kernel : Kernel or None
        The compiled library (codegen's kernel plus the closed loop), its cache folder, source and
        ``meta.json`` (with gcc's vectorisation report); None for numpy.
    reason : str or None
        Why the fallback is used.
    compiled : bool
        True if this process ran the compiler for it.
    compile_seconds, load_seconds : float
        Generation + compilation (0 from the cache) and the whole load, s.
    """

    backend: Backend
    kernel: Kernel | None
    reason: str | None
    compiled: bool
    compile_seconds: float
    load_seconds: float


_loaded: dict = {}
_lock = threading.RLock()


def _variants() -> list:
    extra = _batch_c.source()
    return [dataclasses.replace(v, block=BATCH_BLOCK, extra=extra) for v in build_variants(None, None)]


def load_batch_kernel(*, backend: str | None = None, reload: bool = False) -> BatchKernel:
    """The compiled closed loop (the model kernel plus :mod:`tiltquad.sim._batch_c`), from the
    cache, compiled now, or the numpy fallback; memoised per process.

    Parameters
    ----------
    backend : {"c", "numpy"}, optional
        As :func:`tiltquad.compiled.loader.load_kernel`: default ``$TILTQUAD_BACKEND`` or ``"c"``
        with the numpy fallback (and a :class:`RuntimeWarning`) where no compiler works; ``"c"``
        given explicitly raises instead.
    reload : bool
        Look at the cache again.
    """
    kind, explicit = resolve_backend(backend)
    root = cache_dir()
    memo = ("batch", kind, explicit, str(root), os.environ.get("CC"))
    with _lock:
        if memo in _loaded and not reload:
            return _loaded[memo]
        k = load_compiled(memo, _variants, backend=kind, explicit=explicit, root=root, bind=_bind, reload=True,
                          what="the batched C kernel", origin="tiltquad.sim.batch", stacklevel=3)
        res = BatchKernel(k.backend, k if k.backend is Backend.C else None, k.reason, k.compiled,
                          k.compile_seconds, k.load_seconds)
        _loaded[memo] = res
        return res


def _bind(lib) -> None:
    lib.tqb_run.argtypes = [ctypes.POINTER(_Args)]
    lib.tqb_run.restype = None
    for name in ("tqb_max_z", "tqb_max_holds", "tqb_n_met"):
        getattr(lib, name).argtypes = []
        getattr(lib, name).restype = ctypes.c_int
    lib.tqb_args_size.argtypes = []
    lib.tqb_args_size.restype = ctypes.c_long
    if lib.tqb_args_size() != ctypes.sizeof(_Args) or lib.tqb_n_met() != _batch_c.NMET:
        raise OSError("batched kernel ABI mismatch (tqb_args or metrics layout)")


# ---------------------------------------------------------------------------------- the problem
@dataclass
class _Problem:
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
    x0: np.ndarray               # (N|1, 12)
    prm: np.ndarray              # (N|1, 12)  codegen.MODEL_PARAM_NAMES
    act: np.ndarray              # (N|1, 7)   _batch_c.ACT
    gain: np.ndarray             # (N|1, 8 * (12 + nz))  K_full row-major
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

    @property
    def nz(self) -> int:
        return int(self.int_idx.size)


def _rows(a: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(C-contiguous array, component stride, vehicle stride) of ``(N|1, rows)`` data."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a, 1, (0 if a.shape[0] == 1 else a.shape[1])


def _run_c(kern, P: _Problem):
    n, nz = P.n, P.nz
    keep = []

    def ptr(a):
        keep.append(a)
        return a.ctypes.data

    args = _Args()
    args.n, args.n_steps, args.m = n, P.n_steps, P.m
    args.dt, args.cdt, args.band = P.dt, P.cdt, SETTLE_BAND
    args.realistic, args.ground, args.nz = int(P.realistic), int(P.ground), nz
    args.n_holds, args.os_mode = P.hold_k.shape[0], P.os_mode
    args.nthreads = P.nthreads
    args.int_idx = ptr(np.ascontiguousarray(P.int_idx, dtype=np.int64)) if nz else None
    for name, a in (("x0", P.x0), ("prm", P.prm), ("act", P.act), ("gain", P.gain), ("wc", P.wc)):
        arr, ks, vs = _rows(a)
        short = {"x0": "x0", "prm": "p", "act": "a", "gain": "g", "wc": "wc"}[name]
        setattr(args, name, ptr(arr))
        setattr(args, short + "k", ks)
        setattr(args, short + "i", vs)
    ref = np.ascontiguousarray(P.ref, dtype=np.float64)
    args.ref = ptr(ref)
    args.rs = 0 if ref.shape[0] == 1 else ref.shape[1] * 20
    args.rk, args.ri = 1, (0 if ref.shape[1] == 1 else 20)
    if P.wt is not None:
        args.wt, args.wts = ptr(np.ascontiguousarray(P.wt, dtype=np.float64)), 9
    hk = np.ascontiguousarray(P.hold_k, dtype=np.int64).reshape(-1, 2)
    k0, k1 = np.ascontiguousarray(hk[:, 0]), np.ascontiguousarray(hk[:, 1])
    args.hold_k0, args.hold_k1 = ptr(k0), ptr(k1)
    args.hold_sp = ptr(np.ascontiguousarray(P.hold_sp, dtype=np.float64).reshape(-1, 6))
    args.os = ptr(np.ascontiguousarray(P.os, dtype=np.float64))
    y_out = np.empty((n, _batch_c.NY))   # every output vehicle-major, (N, columns)
    z_out = np.empty((n, max(nz, 1)))
    u_out = np.empty((n, 8))
    met = np.empty((n, _batch_c.NMET + 2 * P.hold_k.shape[0]))
    args.y_out, args.z_out, args.u_out, args.met = ptr(y_out), ptr(z_out), ptr(u_out), ptr(met)
    rec = None
    if P.rec_every:
        rec = tuple(np.full((n, P.n_rec, c), np.nan) for c in (12, 8, 8, max(nz, 1)))
        args.rec_every, args.n_rec = P.rec_every, P.n_rec
        args.rec_x, args.rec_uc, args.rec_u, args.rec_z = (ptr(a) for a in rec)
    kern.lib.tqb_run(ctypes.byref(args))
    return y_out, z_out[:, :nz], u_out, met, rec


# ---------------------------------------------------------------------------------- numpy twin
def _run_numpy(P: _Problem):
    """The loop of the C kernel on arrays over the N vehicles (same order of operations, except
    FMA contraction and sin/cos, so equal to rounding)."""
    rhs = numpy_rhs()
    n, nz = P.n, P.nz
    bc = lambda a: np.broadcast_to(a, (n, a.shape[-1])).T.copy()  # noqa: E731  (rows, N)
    Y = np.zeros((_batch_c.NY, n))
    Y[:12] = bc(P.x0)
    prm, act, gain, wc = bc(P.prm), bc(P.act), bc(P.gain), bc(P.wc)
    gain = gain.reshape(8, 12 + nz, n)
    wmax, amax, tup, tdown, tserv, rmax = act[:6]  # tup, tdown, tserv: reciprocals
    sat_on = act[6] != 0.0
    spin = np.array(SPIN_SIGNS)[:, None]
    C, UC, CL = np.zeros((8, n)), np.zeros((8, n)), np.zeros((8, n), dtype=bool)
    Z, ZH = np.zeros((nz, n)), np.zeros((nz, n))
    RUN, FIN = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
    ST, EV, KL = np.zeros(n), np.full(n, -1.0), np.zeros(n)
    MPE, LOUT, MPHI, MTH = np.zeros(n), np.full(n, -1.0), np.zeros(n), np.zeros(n)
    MAL, TPREV, SAT = np.zeros((4, n)), np.zeros((4, n)), np.zeros((8, n))
    EFF, EFFC, OS = np.zeros(n), np.zeros(n), np.full(n, -np.inf)
    H = P.hold_k.shape[0]
    HP, HA = np.full((H, n), -np.inf), np.full((H, n), -np.inf)
    rec = None
    if P.rec_every:
        rec = tuple(np.full((n, P.n_rec, c), np.nan) for c in (12, 8, 8, max(nz, 1)))
    dt, h6, hh = P.dt, P.dt / 6.0, 0.5 * P.dt
    two_pi = 2.0 * np.pi

    def nmax(m, v):
        t = np.where(m >= v, m, v)
        return np.where(m != m, m, t)

    def body(y, u, w):
        return rhs(y[:12], u, prm, w)

    def f_real(y, w):
        out = np.empty_like(y)
        out[:12] = body(y, y[12:20], w)
        a, c = y[12:20], C
        out[12:16] = (c[:4] - a[:4]) * np.where(np.abs(c[:4]) > np.abs(a[:4]), tup, tdown)
        d = (c[4:] - a[4:]) * tserv
        out[16:20] = np.where(d < -rmax, -rmax, np.where(d > rmax, rmax, d))
        return out

    with np.errstate(all="ignore"):
        for k in range(P.n_steps + 1):
            last = k == P.n_steps
            REF = np.broadcast_to(P.ref[k if P.ref.shape[0] > 1 else 0], (n, 20)).T
            commit = np.zeros(n, dtype=bool)
            if not last and k % P.m == 0:
                E = Y[:12] - REF[:12]
                d = E[3:6]
                E[3:6] = d - two_pi * np.rint(d / two_pi)
                acc = np.zeros((8, n))
                for c in range(12):
                    acc = acc + gain[:, c] * E[c]
                UN = REF[12:20] - acc
                if nz:
                    acc = np.zeros((8, n))
                    for mm in range(nz):
                        acc = acc + gain[:, 12 + mm] * Z[mm]
                    UN = UN - acc
                ZN = Z + P.cdt * E[P.int_idx] if nz else Z
                sw = spin * UN[:4]
                cw = np.where(sw < 0.0, 0.0, np.where(sw > wmax, spin * wmax, UN[:4]))
                ca = np.where(UN[4:] < -amax, -amax, np.where(UN[4:] > amax, amax, UN[4:]))
                cnew = np.where(sat_on, np.concatenate([cw, ca]), UN)
                bad = ~(np.all(np.abs(UN) <= np.finfo(float).max, axis=0)
                        & np.all(np.abs(ZN) <= np.finfo(float).max, axis=0))
                run = RUN.copy()
                UC[:, run], C[:, run], CL[:, run] = UN[:, run], cnew[:, run], (cnew != UN)[:, run]
                if k == 0 and P.realistic:
                    Y[12:20, run] = cnew[:, run]
                commit = run & ~bad
                div = run & bad
                ST[div], EV[div], FIN[div], RUN[div] = 1.0, float(k), True, False
                if nz:
                    ZH[:, commit], Z[:, commit] = Z[:, commit], ZN[:, commit]
            # sample k
            on = RUN | FIN
            dp = Y[9:12] - REF[9:12]
            pe = np.sqrt(dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2])
            MPE = np.where(on, nmax(MPE, pe), MPE)
            LOUT = np.where(on & (pe >= SETTLE_BAND), float(k), LOUT)
            MPHI = np.where(on, nmax(MPHI, np.abs(Y[3])), MPHI)
            MTH = np.where(on, nmax(MTH, np.abs(Y[4])), MTH)
            ua = Y[12:20] if P.realistic else C
            MAL = np.where(on, nmax(MAL, np.abs(ua[4:])), MAL)
            T = prm[3] * (ua[:4] * ua[:4])
            s = (((T[0] + TPREV[0]) + (T[1] + TPREV[1])) + (T[2] + TPREV[2])) + (T[3] + TPREV[3])
            dtk = float(k) * dt - float(k - 1) * dt
            term = 0.5 * s * dtk
            e1 = EFF + term
            err = np.where(np.abs(EFF) >= np.abs(term), (EFF - e1) + term, (term - e1) + EFF)
            add = on & (k > 0)
            EFF, EFFC = np.where(add, e1, EFF), np.where(add, EFFC + err, EFFC)
            TPREV = np.where(on, T, TPREV)
            if P.os_mode:
                o = REF[9:12] if P.os_mode == 2 else P.os[:3, None]
                sg = -1.0 if P.os_mode == 2 else 1.0
                ov = sg * (((Y[9] - o[0]) * P.os[3] + (Y[10] - o[1]) * P.os[4]) + (Y[11] - o[2]) * P.os[5])
                OS = np.where(on, nmax(OS, ov), OS)
            KL = np.where(on, float(k), KL)
            for hd in range(H):
                if P.hold_k[hd, 0] <= k <= P.hold_k[hd, 1]:
                    sp = P.hold_sp[hd]
                    dp = Y[9:12] - sp[:3, None]
                    hpe = np.sqrt(dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2])
                    att = np.abs((Y[3:6] - sp[3:6, None] + np.pi) % two_pi - np.pi)
                    am = nmax(nmax(att[0], att[1]), att[2])
                    HP[hd] = np.where(on, nmax(HP[hd], hpe), HP[hd])
                    HA[hd] = np.where(on, nmax(HA[hd], am), HA[hd])
            if rec is not None and (k % P.rec_every == 0 or last):
                row = P.n_rec - 1 if last else k // P.rec_every
                rec[0][on, row] = Y[:12, on].T
                rec[1][on, row] = UC[:, on].T
                rec[2][on, row] = ua[:, on].T
                if nz:
                    zk = np.where((~commit & (k % P.m == 0))[None, :], Z, ZH)
                    rec[3][on, row] = zk[:, on].T
            FIN[:] = False
            if last:
                break
            # one RK4 step
            wt = P.wt[k].reshape(3, 3) if P.wt is not None else np.zeros((3, 3))
            w = [wc + wt[s_][:, None] for s_ in range(3)]
            y = Y if P.realistic else Y[:12]
            if P.realistic:
                f = f_real
            else:
                f = lambda yy, ww: body(yy, C, ww)  # noqa: E731
            k1 = f(y, w[0])
            k2 = f(y + hh * k1, w[1])
            k3 = f(y + hh * k2, w[1])
            k4 = f(y + dt * k3, w[2])
            yn = y + h6 * (((k1 + 2.0 * k2) + 2.0 * k3) + k4)
            ok = np.all(np.abs(yn) <= DIVERGENCE_BOUND, axis=0)
            run = RUN.copy()
            keep = run & ok
            y[:, keep] = yn[:, keep]
            SAT = SAT + np.where(keep, CL, False)
            div = run & ~ok
            sing = keep & (np.abs(np.cos(yn[4])) < COS_THETA_MIN)
            gnd = keep & ~sing & P.ground & (yn[11] < 0.0)
            stop = div | sing | gnd
            ST = np.where(div, 1.0, np.where(sing, 2.0, np.where(gnd, 3.0, ST)))
            EV = np.where(stop, float(k + 1), EV)
            RUN = RUN & ~stop
            FIN = FIN | sing | gnd
            if not (RUN | FIN).any():
                break
    met = np.empty((n, _batch_c.NMET + 2 * H))
    M = _batch_c.MET
    for name, val in (("status", ST), ("event_step", EV), ("last_step", KL), ("max_pos_err", MPE),
                      ("last_outside", LOUT), ("max_abs_phi", MPHI), ("max_abs_theta", MTH),
                      ("effort", EFF), ("effort_c", EFFC), ("overshoot", OS)):
        met[:, M[name]] = val
    met[:, M["max_abs_alpha"]:M["max_abs_alpha"] + 4] = MAL.T
    met[:, M["sat_steps"]:M["sat_steps"] + 8] = SAT.T
    met[:, M["hold"]:M["hold"] + H] = HP.T
    met[:, M["hold"] + H:M["hold"] + 2 * H] = HA.T
    if not P.realistic:
        Y[12:20] = C
    return Y.T, Z.T, UC.T, met, rec


# ---------------------------------------------------------------------------------- input handling
def _params(params) -> list[VehicleParams]:
    if isinstance(params, VehicleParams):
        return [params]
    if isinstance(params, (list, tuple)) and params and all(isinstance(p, VehicleParams) for p in params):
        return list(params)
    raise InputError(f"params must be a VehicleParams or a sequence of them, got {type(params).__name__}")


def _controllers(controller) -> list[LQRController]:
    items = list(controller) if isinstance(controller, (list, tuple)) else [controller]
    for c in items:
        if not isinstance(c, LQRController):
            raise InputError(f"simulate_batch needs LQRController controllers (an affine law), got "
                             f"{type(c).__name__}")
    return items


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


def _matrix(value, rows: int, name: str, n: int | None) -> np.ndarray:
    """(1, rows) or (N, rows) finite float64 from (rows,) or (N, rows)."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array of shape ({rows},) or (N, {rows}), got {type(value).__name__}") from None
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != rows or a.shape[0] < 1:
        raise InputError(f"{name} must have shape ({rows},) or (N, {rows}), got {np.shape(value)}")
    if n is not None and a.shape[0] not in (1, n):
        raise InputError(f"{name} has {a.shape[0]} rows, expected 1 or N = {n}")
    if not np.all(np.isfinite(a)):
        i = int(np.argwhere(~np.isfinite(a))[0, 0])
        raise InputError(f"{name} must be finite (vehicle {i}: {a[i].tolist()})")
    return a


def _actuator_rows(actuators, plist: list[VehicleParams]) -> tuple[np.ndarray, bool]:
    """Rows in :data:`_batch_c.ACT` order (one shared, or one per distinct vehicle of ``plist``)
    and whether the actuators are realistic."""
    if isinstance(actuators, Actuators):
        a = actuators
        rows = np.array([[a.omega_max, a.alpha_max, a.tau_up, a.tau_down, a.tau_servo, a.tilt_rate_max,
                          float(a.saturate)]])
        realistic = a.kind is ActuatorModel.REALISTIC
    elif isinstance(actuators, str):
        realistic = ActuatorModel(actuators) is ActuatorModel.REALISTIC
        rows = np.array([[p.omega_max, p.alpha_max, p.tau_up, p.tau_down, DEFAULT_TAU_SERVO, p.tilt_rate_max, 1.0]
                         for p in plist])
    else:
        raise InputError(f"actuators must be an Actuators or one of 'ideal', 'realistic', got {actuators!r}")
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
        return _matrix(wind[0], 3, "wind (steady part)", n), wind[1]
    return _matrix(wind, 3, "wind", n), None


def _scenario_windows(spec: ScenarioSpec | None, t: np.ndarray, ref0: np.ndarray):
    """Hold windows as sample ranges, and the overshoot's (mode, origin + direction), exactly as
    :func:`tiltquad.sim.scenarios.metrics` selects them."""
    if spec is None:
        return np.zeros((0, 2), dtype=np.int64), np.zeros((0, 6)), 0, np.zeros(6)
    if not isinstance(spec, ScenarioSpec):
        raise InputError(f"scenario must be a ScenarioSpec (tiltquad.sim.scenarios.scenario), got {type(spec).__name__}")
    if len(spec.holds) > _batch_c.MAXH:
        raise InputError(f"scenario {spec.name!s} has {len(spec.holds)} hold windows; at most {_batch_c.MAXH}")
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


# ---------------------------------------------------------------------------------- the entry point
def simulate_batch(
    params: VehicleParams | Sequence[VehicleParams],
    controller: LQRController | Sequence[LQRController],
    *,
    x0,
    t_final: float,
    dt: float,
    controller_dt: float | None = None,
    reference: Setpoint | Callable[[float], Setpoint] | None = None,
    wind=None,
    actuators: Actuators | ActuatorModel | str = ActuatorModel.REALISTIC,
    ground: bool = False,
    scenario: ScenarioSpec | None = None,
    record_every: int | None = None,
    max_memory: int = DEFAULT_MAX_MEMORY,
    n_threads: int | None = None,
    backend: str | None = None,
) -> BatchResult:
    """Fly N vehicles in closed loop at once, as :func:`tiltquad.simulate` flies one.

    Parameters
    ----------
    params : VehicleParams or sequence of N
    controller : LQRController or sequence of N
        Gains per vehicle (all with the same integrated states); see :func:`full_gain_matrix`.
    x0 : array (12,) or (N, 12)
        Initial full states (SI); ``|cos θ| >= COS_THETA_MIN``, ``zE >= 0`` if ``ground``.
    t_final : float, s (a multiple of ``dt``)
    dt : float, s
        RK4 step and sample period.
    controller_dt : float, s, optional
        Controller period, a multiple of ``dt`` (default ``dt``); a discrete design must be run at
        its own ``dt``.
    reference : Setpoint or callable t -> Setpoint, optional
        Shared by all vehicles; default: each vehicle's level hover at the origin.
    wind : None, array (3,) or (N, 3), callable t -> (3,), or (steady, callable)
        Inertial air velocity, m/s (see the module docstring).
    actuators : "ideal", "realistic" or Actuators
        A name builds each vehicle's actuators from its parameters (``Actuators.ideal`` /
        ``Actuators.realistic``); an :class:`Actuators` is shared.
    ground : bool
        Stop a vehicle with status ``ground`` when ``zE < 0``.
    scenario : ScenarioSpec, optional
        Reduce this scenario's overshoot and hold-window metrics on the fly (for
        :meth:`BatchResult.metrics`); it sets nothing else of the run.
    record_every : int, optional
        Keep the trajectories at every n-th sample (and the last); default: none (O(N) memory).
    max_memory : int, bytes
        Largest memory the recorded trajectories may take (checked before running).
    n_threads : int, optional
        OpenMP threads (default: all cores).
    backend : {"c", "numpy"}, optional
        See :func:`load_batch_kernel`.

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
    Of ``tq.simulate``'s options, the adaptive integrators, ``u0``, ``progress`` and controllers
    other than :class:`~tiltquad.control.lqr.LQRController` are not available here; the events of
    a run are its terminal status and time (no per-actuator saturation events, the saturation
    times are kept). Callable winds and references are sampled in Python (~3 and ~1 calls per
    step), so they are shared by all vehicles.
    """
    t_start = time.perf_counter()
    plist = _params(params)
    clist = _controllers(controller)
    sizes = {"params": len(plist), "controller": len(clist)}
    x0m = _matrix(x0, 12, "x0", None)
    sizes["x0"] = x0m.shape[0]
    steady, wind_fn = _split_wind(wind, None)
    sizes["wind"] = steady.shape[0]
    ns = {v for v in sizes.values() if v > 1}  # one row / one object is shared by all vehicles
    if len(ns) > 1:
        raise InputError("inconsistent numbers of vehicles: " + ", ".join(f"{k} {v}" for k, v in sizes.items() if v > 1))
    n = ns.pop() if ns else 1

    t_final, dt, n_steps, cdt, M = _time_grid(t_final, dt, controller_dt)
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
    act_rows, realistic = _actuator_rows(actuators, puniq)
    act = _per_vehicle_rows(act_rows, pidx, n)
    bad = np.nonzero(np.abs(np.cos(x0m[:, 4])) < COS_THETA_MIN)[0]
    if bad.size:
        raise InputError(f"x0 theta = {x0m[bad[0], 4]!r} rad (vehicle {bad[0]}): |cos theta| < {COS_THETA_MIN} "
                         "(Euler-angle singularity)")
    if ground and np.any(x0m[:, 11] < 0.0):
        i = int(np.nonzero(x0m[:, 11] < 0.0)[0][0])
        raise InputError(f"x0 zE = {x0m[i, 11]!r} m (vehicle {i}) is below the ground (ground=True)")

    # controllers
    cuniq, cidx = _unique(clist)
    gains, ints = [], None
    for c in cuniq:
        dtd = c.design.dt
        if dtd is not None and not math.isclose(cdt, dtd, rel_tol=1e-9, abs_tol=0.0):
            raise InputError(f"controller period dt={cdt!r} differs from the discrete design's dt={dtd!r}")
        K, idx = full_gain_matrix(c)
        if ints is None:
            ints, z_names = idx, c.state_names
        elif not np.array_equal(idx, ints):
            raise InputError("all controllers of a batch must integrate the same states "
                             f"({', '.join(z_names) or 'none'} vs {', '.join(c.state_names) or 'none'})")
        gains.append(K.ravel())
    if ints.size > _batch_c.MAXZ:
        raise InputError(f"at most {_batch_c.MAXZ} integrators, got {ints.size}")
    gain = _per_vehicle_rows(np.array(gains), cidx, n)

    # shared tables
    t_grid = np.arange(n_steps + 1, dtype=np.float64) * dt
    if reference is None:
        hovers = np.array([np.concatenate([op.x, op.u]) for op in map(hover, puniq)])  # raises TrimError
        ref = _per_vehicle_rows(hovers, pidx, n)[None]
    elif isinstance(reference, Setpoint):
        ref = np.concatenate([reference.x, reference.u])[None, None, :]
    elif callable(reference):
        ref = _sample_reference(reference, t_grid)[:, None, :]
    else:
        raise InputError(f"reference must be a Setpoint or a callable t -> Setpoint, got {type(reference).__name__}")
    wt = _wind_table(wind_fn, n_steps, dt) if wind_fn is not None else None
    hold_k, hold_sp, os_mode, os_vec = _scenario_windows(scenario, t_grid, ref[0, 0])

    # recording
    rec_every, n_rec, t_rec = 0, 0, None
    nz = int(ints.size)
    if record_every is not None:
        rec_every = int(record_every)
        ks = np.arange(0, n_steps + 1, rec_every)
        if ks[-1] != n_steps:
            ks = np.append(ks, n_steps)
        n_rec = ks.size
        need = n * n_rec * (12 + 8 + 8 + max(nz, 1)) * 8
        if need > max_memory:
            raise InputError(f"record_every={rec_every} keeps {n_rec} samples of {n} vehicles: {need} bytes "
                             f"({need / 2**30:.3g} GiB) > max_memory = {max_memory} bytes")
        t_rec = ks * dt

    P = _Problem(n=n, n_steps=n_steps, m=M, dt=dt, cdt=cdt, realistic=realistic, ground=ground, int_idx=ints,
                 x0=x0m, prm=prm, act=act, gain=gain, wc=steady, ref=ref, wt=wt, hold_k=hold_k, hold_sp=hold_sp,
                 os_mode=os_mode, os=os_vec, rec_every=rec_every, n_rec=n_rec, nthreads=nthreads)
    n_loaded = len(_loaded)
    loaded = load_batch_kernel(backend=backend)
    fresh = len(_loaded) > n_loaded  # this call loaded (and maybe compiled) the kernel
    if loaded.backend is Backend.C:
        y, z, uc, met, rec = _run_c(loaded.kernel, P)
    else:
        y, z, uc, met, rec = _run_numpy(P)
    return _result(P, y, z, uc, met, rec, t_rec, ref, scenario, tuple(z_names), loaded, fresh, t_start,
                   actuators="realistic" if realistic else "ideal", t_final=t_final)


def _result(P: _Problem, y, z, uc, met, rec, t_rec, ref, scenario, z_names, loaded, fresh, t_start, *, actuators,
            t_final) -> BatchResult:
    Mr = _batch_c.MET
    n, dt, H = P.n, P.dt, P.hold_k.shape[0]
    col = lambda name, width=None: met[:, Mr[name]] if width is None else met[:, Mr[name]:Mr[name] + width]  # noqa: E731
    status = np.array([s.value for s in _STATUS])[col("status").astype(np.int64)]
    ev = col("event_step")
    event_time = np.where(ev >= 0, ev * dt, np.nan)
    kl = col("last_step").astype(np.int64)
    last_time = kl * dt
    final_state, final_act = y[:, :12], y[:, 12:20]  # views: no copies of (N, k) arrays
    # the reference position at each vehicle's last sample (ref: (1 | n_steps + 1, 1 | N, 20))
    r_idx = kl if ref.shape[0] > 1 else np.zeros(n, dtype=np.int64)
    v_idx = np.arange(n) if ref.shape[1] > 1 else np.zeros(n, dtype=np.int64)
    final_err = np.linalg.norm(final_state[:, 9:12] - ref[r_idx, v_idx, 9:12], axis=1)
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
        traj = dict(t=t_rec, x=rec[0], u_cmd=rec[1], u=rec[2], z=rec[3][:, :, :P.nz],
                    reference=ref[np.rint(t_rec / dt).astype(np.int64) if ref.shape[0] > 1 else np.zeros(t_rec.size, dtype=np.int64), 0, :12])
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
        overshoot=overshoot, hold_position_error=hold_pos, hold_attitude_error=hold_att,
        z_names=z_names, backend=loaded.backend.value, compile_seconds=loaded.compile_seconds if fresh else 0.0,
        load_seconds=loaded.load_seconds if fresh else 0.0, wall_seconds=time.perf_counter() - t_start, settings=settings,
        _scenario=scenario, **traj,
    )
