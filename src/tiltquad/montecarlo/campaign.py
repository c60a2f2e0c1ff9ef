"""A Monte Carlo campaign's specification (:class:`Run`) and the flying of one chunk of it.

The robustness question
    The controller is designed **once, for the nominal vehicle** (the ``params`` argument) and
    flown unchanged on every uncertain plant: does the nominal design survive the real vehicle?
    The scenario (initial state, reference with its trim feedforward, wind) is likewise the
    nominal one; sampled offsets are added to its initial state and a sampled constant wind to
    its wind. Metrics are judged against the nominal scenario (its reference and targets).

Reproducibility
    Sample ``i`` depends only on the seed, the uncertainty file and ``i``, never on ``n``, the
    chunk size, the number of workers or the scheduler (:func:`~tiltquad.montecarlo.sampling.draw_samples`:
    one ``SeedSequence`` child per fixed block of 1024 samples, not per chunk). Each flight's
    arithmetic does not depend on its neighbours (the batch kernel pads its SIMD blocks and is
    bitwise independent of N and of the thread count; the loop engine flies one at a time), so
    one chunk or many, one worker or two, local processes or Dask give bitwise the same table.

Engines
    ``"batch"`` (default when :mod:`tiltquad.sim.batch` is importable and the controller is of
    the LQR family) flies a chunk with :func:`tiltquad.sim.batch.simulate_batch`;
    ``"loop"`` flies one :func:`tiltquad.simulate` per sample and measures it with
    :func:`~tiltquad.sim.scenarios.metrics` (slow, the reference for cross-checks; the only
    engine for the ``allocation`` controller). The two agree to rounding (~1e-12), not bitwise,
    so the engine is part of the run: resuming with another engine is an error.

Controllers without integral action
    ``lqr`` and ``allocation`` have no integral action: a steady disturbance, i.e. a sampled
    constant wind or an error of the hover thrust balance (``params.m``, ``params.g``,
    ``params.kp``), leaves every flight a steady position error of decimetres, and nearly every
    flight fails the 5 cm criterion (``uncertainty-default`` with ``lqr``, 500 flights: 0.4 %
    success on every scenario but ``square``, 7.6 %). :func:`steady_error_warning` gives the one-line reason, which
    :func:`~tiltquad.montecarlo.montecarlo` warns (:class:`NoIntegralActionWarning`) and records
    in the summary's ``warnings``. The default controller, ``lqi``, integrates the position error
    and succeeds on every flight of that uncertainty.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._choice import Choice
from .._version import __version__

#: Revision of what one flight's row means (metric definitions, the solvers that fly it): part of
#: the run key, so that ``--resume`` never mixes chunks of two revisions in one table.
#: 2 (2026-12-25): hold errors None for a flight that ended early (they read 0.0); the wls stops.
RESULTS_REVISION = 2
from ..params import VehicleParams
from .sampling import Samples, draw_samples
from .stats import METRIC_NAMES
from .store import FORMAT, MonteCarloWarning, chunk_bytes
from .uncertainty import Uncertainty

__all__ = ["Engine", "Run", "Task", "run_chunk", "setup", "batch_available", "steady_error_warning",
           "NoIntegralActionWarning", "DEFAULT_CONTROLLER", "STEADY_PARAMS"]

#: The controller of a campaign unless the caller picks one: LQR with integral action on the
#: position, designed for the steady wind and the vehicle errors of an uncertainty.
DEFAULT_CONTROLLER = "lqi"
#: Vehicle parameters whose error shifts the hover thrust balance (weight against thrust).
STEADY_PARAMS = ("m", "g", "kp")
_NO_INTEGRAL = ("lqr", "allocation")


class NoIntegralActionWarning(MonteCarloWarning):
    """The campaign's controller has no integral action and its uncertainty a steady disturbance."""


def steady_error_warning(controller: str, uncertainty: Uncertainty) -> str | None:
    """Why a campaign of ``controller`` will fail on ``uncertainty``, in one line, or ``None``.

    Parameters
    ----------
    controller : str
        A :class:`~tiltquad.sim.scenarios.ControllerKind` value.
    uncertainty : Uncertainty

    Returns
    -------
    str or None
        Set when the controller has no integral action (``lqr``, ``allocation``) and the
        uncertainty samples a constant wind or one of :data:`STEADY_PARAMS`.
    """
    if controller not in _NO_INTEGRAL:
        return None
    causes = []
    if uncertainty.has_wind:
        keys = (["wind.disc"] if uncertainty.wind_disc is not None else []) + [f"wind.{k}" for k, _ in uncertainty.wind]
        causes.append(f"a steady wind ({', '.join(keys)})")
    keys = [f"params.{k}" for k, _ in uncertainty.params if k in STEADY_PARAMS]
    if keys:
        causes.append(f"a thrust/weight error ({', '.join(keys)})")
    if not causes:
        return None
    return (f"controller {controller!r} has no integral action, but the uncertainty has {' and '.join(causes)}: "
            "every flight keeps a steady position error, which may fail the success criterion; "
            f"controller {DEFAULT_CONTROLLER!r} (the default) is designed for it")


class Engine(Choice):
    __label__ = "engine"

    AUTO = "auto"    #: "batch" when available and the controller is LQR/LQI, else "loop"
    BATCH = "batch"  #: tiltquad.sim.batch.simulate_batch over a chunk
    LOOP = "loop"    #: one tiltquad.simulate per sample (reference implementation)


def batch_available() -> bool:
    """True if the compiled batch simulator can be imported."""
    try:
        from ..sim.batch import simulate_batch  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True, kw_only=True)
class Run:
    """Everything that determines the table (the manifest's "run" section)."""

    scenario: str
    controller: str
    n: int
    seed: int
    chunk_size: int
    t_final: float
    dt: float
    controller_dt: float
    actuators: str
    tilt_deg: float
    engine: str
    params: tuple[tuple[str, float], ...]
    uncertainty: Uncertainty
    #: The model's fidelity (:class:`~tiltquad.fidelity.Fidelity` value): ``"full"`` flies the
    #: rotor and tilt reaction torques with second-order tilt servos. Part of the run (resume checks it).
    fidelity: str = "quasi-static"

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT, "scenario": self.scenario, "controller": self.controller, "n": self.n,
            "seed": self.seed, "chunk_size": self.chunk_size, "t_final": self.t_final, "dt": self.dt,
            "controller_dt": self.controller_dt, "actuators": self.actuators, "tilt_deg": self.tilt_deg,
            "engine": self.engine, "fidelity": self.fidelity, "params": dict(self.params), "uncertainty_sha256": self.uncertainty.sha256(),
            "uncertainty": self.uncertainty.to_dict(), "tiltquad_version": __version__, "columns": list(self.columns()),
            "results_revision": RESULTS_REVISION,
        }

    def key(self) -> str:
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def columns(self) -> tuple[str, ...]:
        return ("sample",) + self.uncertainty.columns() + ("redraws", "status", "event_time_s") + METRIC_NAMES

    @property
    def n_chunks(self) -> int:
        return -(-self.n // self.chunk_size)

    def chunk_range(self, c: int) -> tuple[int, int]:
        return c * self.chunk_size, min((c + 1) * self.chunk_size, self.n)

    @property
    def nominal(self) -> VehicleParams:
        return VehicleParams(**dict(self.params))


@dataclass(frozen=True)
class Task:
    """One chunk of a run for a worker (``n_threads`` for the batch simulator, ``None``: its default)."""

    run: Run
    chunk: int
    run_key: str
    n_threads: int | None


# per-process cache of the nominal scenario and controller (designing needs SymPy: ~1 s once)
_SETUP: dict[tuple, tuple[Any, Any]] = {}
_REFERENCE: dict[tuple, Any] = {}


class _Tabulated:
    """``reference(t)`` memoised on the run's grid ``t_k = k * dt``: the batch simulator samples
    the shared reference at every sample time of every chunk (10,001 Python calls for 10 s at
    1 kHz, a quarter of a chunk's time at ~1e4 vehicles); the same calls, once per process. Other
    times fall through to the scenario's function, so the values are the same either way."""

    def __init__(self, fn, dt: float, n_steps: int) -> None:
        self.fn, self.dt = fn, dt
        self.table = [fn(k * dt) for k in range(n_steps + 1)]

    def __call__(self, t: float):
        k = round(t / self.dt)
        if 0 <= k < len(self.table) and k * self.dt == t:
            return self.table[k]
        return self.fn(t)


def _reference(run: Run, spec):
    key = (run.scenario, run.params, run.tilt_deg, run.dt, run.t_final)
    if key not in _REFERENCE:
        _REFERENCE.clear()  # one run at a time
        _REFERENCE[key] = _Tabulated(spec.reference, run.dt, round(run.t_final / run.dt))
    return _REFERENCE[key]


def setup(run: Run):
    """The nominal scenario and the controller designed for it, cached per process."""
    key = (run.scenario, run.controller, run.params, run.tilt_deg, run.controller_dt)
    if key not in _SETUP:
        from ..sim.scenarios import make_controller, scenario

        P = run.nominal
        _SETUP[key] = (scenario(run.scenario, P, tilt_deg=run.tilt_deg), make_controller(run.controller, P, dt=run.controller_dt))
    return _SETUP[key]


def run_chunk(task: Task) -> tuple[int, bytes, float]:
    """Fly one chunk; return (chunk index, its Parquet bytes, seconds). Runs in any worker."""
    t0 = time.perf_counter()
    run = task.run
    spec, ctrl = setup(run)
    start, stop = run.chunk_range(task.chunk)
    s = draw_samples(run.uncertainty, run.nominal, spec.x0, seed=run.seed, start=start, stop=stop)
    if run.engine == Engine.BATCH:
        status, event_time, metric_cols, backend = _fly_batch(run, spec, ctrl, s, task.n_threads)
    else:
        status, event_time, metric_cols = _fly_loop(run, spec, ctrl, s)
        backend = "python"
    cols: dict[str, np.ndarray] = {"sample": np.arange(start, stop, dtype=np.int64)}
    cols.update(s.inputs)
    cols["redraws"] = s.redraws
    cols["status"] = status
    cols["event_time_s"] = event_time
    cols.update(metric_cols)
    meta = {"run_key": task.run_key, "chunk": task.chunk, "start": start, "stop": stop, "backend": backend}
    data = chunk_bytes(cols, run.columns(), meta)
    return task.chunk, data, time.perf_counter() - t0


def _wind_for(spec_wind, w: np.ndarray | None):
    from ..sim.wind import ConstantWind

    if w is None:
        return spec_wind
    cw = ConstantWind(tuple(float(v) for v in w))
    return cw if spec_wind is None else cw + spec_wind


def _fly_loop(run: Run, spec, ctrl, s: Samples):
    from ..sim.scenarios import metrics
    from ..sim.simulate import simulate

    n = s.stop - s.start
    out = {k: np.full(n, np.nan) for k in METRIC_NAMES}
    status = np.empty(n, dtype=object)
    event_time = np.full(n, np.nan)
    for i in range(n):
        traj = simulate(s.params[i], ctrl, x0=spec.x0 + s.dx0[i], t_final=run.t_final, dt=run.dt,
                        controller_dt=run.controller_dt, reference=spec.reference,
                        wind=_wind_for(spec.wind, s.wind[i] if run.uncertainty.has_wind else None),
                        actuators=run.actuators, fidelity=run.fidelity)
        m = metrics(traj, spec, s.params[i])
        if set(m) != set(METRIC_NAMES) | {"status"}:  # pragma: no cover - guards a metrics change
            raise RuntimeError(f"scenarios.metrics keys changed: {sorted(m)}")
        for k in METRIC_NAMES:
            out[k][i] = np.nan if m[k] is None else m[k]
        status[i] = m["status"]
        ends = [e.time for e in traj.events if e.kind.value == m["status"]]
        if ends:
            event_time[i] = ends[-1]
    return status.astype(str), event_time, out


def _fly_batch(run: Run, spec, ctrl, s: Samples, n_threads: int | None):
    from ..sim.batch import simulate_batch

    kw: dict[str, Any] = {}
    if n_threads is not None:
        kw["n_threads"] = n_threads
    wind: Any = spec.wind
    if run.uncertainty.has_wind:
        wind = s.wind if spec.wind is None else (s.wind, spec.wind)
    res = simulate_batch(list(s.params), ctrl, x0=spec.x0[None, :] + s.dx0, t_final=run.t_final, dt=run.dt,
                         controller_dt=run.controller_dt, reference=_reference(run, spec), wind=wind,
                         actuators=run.actuators, scenario=spec, fidelity=run.fidelity, **kw)
    m = res.metrics(spec)
    out = {k: np.asarray([np.nan if v is None else v for v in np.asarray(m[k], dtype=object)], dtype=np.float64)
           for k in METRIC_NAMES}
    status = np.array([str(getattr(v, "value", v)) for v in np.asarray(res.status, dtype=object)], dtype=str)
    event_time = np.asarray(res.event_time, dtype=np.float64).copy()
    event_time[status == "completed"] = np.nan
    return status, event_time, out, str(res.backend)
