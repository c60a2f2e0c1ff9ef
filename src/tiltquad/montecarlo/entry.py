"""``montecarlo()``: check every input, then fly the chunks of a campaign and write its results.

Limits
    ``n`` <= :data:`N_MAX` (10^9), ``chunk_size`` <= :data:`CHUNK_SIZE_MAX` (10^6), at most
    :data:`CHUNKS_MAX` (20,000) chunks (the default chunk size grows with ``n`` to stay within
    it), ``workers`` <= :data:`WORKERS_MAX` (256); beyond them, a one-line :class:`InputError`.

Exit status of ``tiltquad montecarlo``
    0 finished; 1 finished with a success rate below ``--require RATE`` (results written);
    2 bad input or an unusable folder or scheduler (one line, nothing written); 130 interrupted.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._check import flag, instance, integer
from .._display import num, summary_html, summary_repr
from .._io import atomic_write_text
from ..errors import InputError, shown
from ..params import VehicleParams
from ..sim.progress import Progress
from .campaign import (DEFAULT_CONTROLLER, Engine, NoIntegralActionWarning, Run, Task, batch_available, run_chunk,
                       setup, steady_error_warning)
from .executors import connect, run_dask, run_processes, scheduler_address
from .sampling import draw_samples
from .stats import SUCCESS_TOL, summarize
from .store import Folder, assemble, check_out, write_csv, write_parquet
from .uncertainty import Uncertainty, load_uncertainty

__all__ = ["montecarlo", "MonteCarloResult", "N_MAX", "CHUNK_SIZE_MAX", "CHUNKS_MAX", "WORKERS_MAX"]

#: Upper bounds of a campaign (an error names the value beyond them): flights, flights per chunk,
#: chunks (the manifest lists every chunk and is rewritten after each one), local worker processes.
N_MAX = 10**9
CHUNK_SIZE_MAX = 10**6
CHUNKS_MAX = 20_000
WORKERS_MAX = 256


@dataclass(frozen=True, kw_only=True, eq=False)
class MonteCarloResult:
    """A finished campaign.

    Attributes
    ----------
    table : pyarrow.Table
        One row per sample, sorted by ``sample``: the sampled inputs (``param_*``, ``dx0_*``,
        ``wind_*``, SI), ``redraws``, ``status``, ``event_time_s`` (end of a stopped flight,
        NaN if completed), the metrics of :func:`tiltquad.sim.scenarios.metrics` (NaN for
        ``None``) and ``success``.
    summary : dict
        :func:`summarize` of the table (with ``drivers``, the inputs ranked by their effect on the
        final position error) plus ``run``, ``timing`` and ``warnings`` (JSON-compatible; written
        as ``summary.json``).
    run : dict
        The manifest's "run" section.
    out_dir : Path or None
    files : dict of str -> Path
        What was written (``results``, ``csv``, ``summary``, ``manifest``, plots).
    chunks_computed, chunks_reused : int
    elapsed_s : float
        Wall time of this call.
    """

    table: Any
    summary: Mapping[str, Any]
    run: Mapping[str, Any]
    out_dir: Path | None
    files: Mapping[str, Path]
    chunks_computed: int
    chunks_reused: int
    elapsed_s: float

    def _summary(self) -> list[tuple[str, str]]:
        run = self.run
        out = [("scenario", str(run.get("scenario", "?"))), ("controller", str(run.get("controller", "?"))),
               ("fidelity", str(run.get("fidelity", "?"))), ("n", str(self.n)), ("seed", str(run.get("seed", "?"))),
               ("success", f"{100 * self.success_rate:.1f} %")]
        warnings_ = self.summary.get("warnings") or []
        if warnings_:
            out.append(("warnings", str(len(warnings_))))
        out += [("out_dir", str(self.out_dir) if self.out_dir is not None else "none"),
                ("elapsed", f"{num(self.elapsed_s, 3)} s")]
        return out

    __repr__ = summary_repr
    _repr_html_ = summary_html

    def column(self, name: str) -> np.ndarray:
        """One column as a numpy array."""
        if name not in self.table.column_names:
            raise InputError(f"no column {name!r}; columns: {', '.join(self.table.column_names)}")
        return self.table.column(name).to_numpy(zero_copy_only=False)

    @property
    def n(self) -> int:
        return self.table.num_rows

    @property
    def success_rate(self) -> float:
        return float(self.summary["success"]["rate"])


@dataclass(frozen=True, kw_only=True)
class _Plan:
    """A campaign whose every input was checked: the run and how to fly and keep it."""

    run: Run
    out: Path | None
    uncertainty_file: str | None
    tol: float
    workers: int
    scheduler: Any
    address: str | None
    resume: bool
    force: bool
    n_worst: int
    warnings: tuple[str, ...]


def _resolve_uncertainty(uncertainty) -> tuple[Uncertainty, str | None]:
    if isinstance(uncertainty, Uncertainty):
        return uncertainty, None
    if uncertainty is None:
        return Uncertainty.preset("default"), "preset uncertainty-default"
    if isinstance(uncertainty, Mapping):
        return Uncertainty.from_dict(uncertainty), None
    if isinstance(uncertainty, (str, os.PathLike)):
        return load_uncertainty(uncertainty), str(uncertainty)
    raise InputError(f"uncertainty must be a file path, a mapping or an Uncertainty, got {type(uncertainty).__name__}")


def montecarlo(
    scenario: str,
    *,
    n: int,
    uncertainty: Uncertainty | str | os.PathLike | Mapping[str, Any] | None = None,
    seed: int = 0,
    controller: str = DEFAULT_CONTROLLER,
    params: VehicleParams | None = None,
    out_dir: str | os.PathLike | None = None,
    chunk_size: int | None = None,
    workers: int = 1,
    scheduler: Any = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = False,
    engine: Engine | str = Engine.AUTO,
    t_final: float | None = None,
    dt: float = 1e-3,
    controller_dt: float = 2e-3,
    actuators: str = "realistic",
    tilt_deg: float = 10.0,
    success_tol: float | None = None,
    csv: bool = False,
    plots: bool = True,
    n_worst: int = 10,
    stop_after: int | None = None,
    fidelity: str = "quasi-static",
) -> MonteCarloResult:
    """Fly ``n`` flights of ``scenario`` on uncertain vehicles and measure them.

    Parameters
    ----------
    scenario : str
        A :class:`~tiltquad.sim.scenarios.Scenario` name.
    n : int
        Number of flights (samples ``0 .. n-1``), at most :data:`N_MAX` (10^9; the parent
        holds the per-sample table, ~300 bytes a flight).
    uncertainty : path, mapping, Uncertainty or None
        The uncertainty file (:mod:`tiltquad.montecarlo.uncertainty`); ``None`` (the default, as
        ``tiltquad montecarlo`` without ``--uncertainty``): the shipped ``uncertainty-default``.
    seed : int >= 0
        With the uncertainty, fixes every sample (independently of chunking and workers).
    controller : "lqi", "lqr" or "allocation"
        Designed once for the nominal vehicle (digital at ``controller_dt``). The default,
        ``"lqi"`` (as the command line), has integral action on the position: it holds the
        reference in a steady wind and on a vehicle heavier or weaker than the nominal one.
        ``"lqr"`` and ``"allocation"`` do not: with an uncertainty that samples a wind or the
        thrust balance (``m``, ``g``, ``kp``) the campaign warns
        (:class:`~tiltquad.montecarlo.campaign.NoIntegralActionWarning`, one line, also in the
        summary's ``warnings``) that its flights keep a steady error.
    params : VehicleParams, optional
        The nominal vehicle (default preset).
    out_dir : path, optional
        Output folder (manifest, chunks, results, summary, plots); ``None`` keeps everything in
        memory (no resume). A folder that is not empty and not a Monte Carlo run is refused
        (:func:`tiltquad._rundir.check_target`) unless ``force``.
    chunk_size : int, optional
        Samples per chunk, at most :data:`CHUNK_SIZE_MAX`, and at most :data:`CHUNKS_MAX`
        chunks (default 8192 for the batch engine, 16 for the loop engine, or ``n / CHUNKS_MAX``
        if that is more). Part of the run: resume with the same value.
    workers : int
        Local worker processes (``spawn``), at most :data:`WORKERS_MAX`; 1 flies in this process.
    scheduler : str or distributed.Client, optional
        A Dask scheduler address ``tcp://HOST:PORT`` (or a client): chunks run on that cluster
        instead. An address must answer as a Dask scheduler within :data:`CONNECT_TIMEOUT_S`.
    resume : bool
        Continue the run in ``out_dir`` (:mod:`tiltquad.montecarlo.store`).
    force : bool
        Replace whatever ``out_dir`` holds (its files are removed when the run starts, after every
        check passed); not with ``resume``.
    progress : bool
        A progress line (rate, ETA) on stderr if it is a terminal.
    engine : "auto", "batch" or "loop"
    t_final : float, s, optional
        Override the scenario's duration (a multiple of ``dt``); metrics of hold windows it does
        not reach are NaN (not counted as finite in the percentiles).
    dt, controller_dt : float, s
        RK4 step and controller period (defaults: 1 kHz and 500 Hz, as ``run_scenario``).
    actuators : "realistic" or "ideal"
    tilt_deg : float
        Attitude of ``tilted-hover``, deg.
    success_tol : float, m, optional
        Final position error below which a completed flight succeeds (default
        :data:`SUCCESS_TOL` of the scenario).
    csv : bool
        Also write ``results.csv``.
    plots : bool
        Write the PNG plots (needs ``out_dir``).
    n_worst : int
        Worst samples listed in the summary.
    stop_after : int, optional
        Testing aid: raise ``KeyboardInterrupt`` after this many chunks were written, as a
        Ctrl-C would (the folder is then resumable).
    fidelity : "quasi-static" or "full"
        The model every flight flies (:mod:`tiltquad.fidelity`; ``"full"`` needs ``actuators=
        "realistic"``, flown with the second-order tilt servo). Recorded in the manifest: a resume
        with the other fidelity is refused.

    Returns
    -------
    MonteCarloResult
        Its ``summary`` holds, besides :func:`~tiltquad.montecarlo.stats.summarize`'s keys
        (``drivers`` among them), ``run``, ``timing`` and ``warnings`` (list of str: the one-line
        warnings of this campaign, e.g. no integral action under a steady wind; ``[]`` if none).

    Raises
    ------
    UncertaintyError, InputError, MonteCarloError
        One-line messages (bad file, bad option, unusable output folder, unreachable scheduler),
        all raised before anything is written when they concern the inputs.
    """
    plan = _plan(scenario, n=n, uncertainty=uncertainty, seed=seed, controller=controller, params=params,
                 out_dir=out_dir, chunk_size=chunk_size, workers=workers, scheduler=scheduler, resume=resume,
                 force=force, engine=engine, t_final=t_final, dt=dt, controller_dt=controller_dt, actuators=actuators,
                 tilt_deg=tilt_deg, success_tol=success_tol, n_worst=n_worst, fidelity=fidelity)
    _prepare(plan.run, show=progress and sys.stderr.isatty())
    t_start = time.perf_counter()  # flights/s count flying, not compiling
    return _execute(plan, t_start, progress=progress, csv=csv, plots=plots, stop_after=stop_after)


def _prepare(r: Run, *, show: bool) -> None:
    """The header (on a terminal only, like the bar: a log keeps its one error line), and the
    batch kernel compiled now on first use, before the clock starts."""
    if show:
        print(f"montecarlo {r.scenario}: {r.n} flights with {r.controller}, engine {r.engine}, "
              f"{r.n_chunks} chunks", file=sys.stderr, flush=True)
    if r.engine == Engine.BATCH.value:
        from ..sim.batch.c_backend import load_batch_kernel

        load_batch_kernel(on_compile=_compile_notice if show else None)


def _compile_notice(what: str) -> None:
    print(f"compiling {what} (first use, ~8 s; cached afterwards)", file=sys.stderr, flush=True)


def _plan(scenario, *, n, uncertainty, seed, controller, params, out_dir, chunk_size, workers, scheduler, resume,
          force, engine, t_final, dt, controller_dt, actuators, tilt_deg, success_tol, n_worst, fidelity) -> _Plan:
    """Every check, in this order, before anything is created (see :func:`montecarlo`)."""
    from ..actuators import ActuatorModel
    from ..fidelity import Fidelity
    from ..sim.scenarios import ControllerKind, Scenario, scenario as make_spec

    name = Scenario(scenario).value
    kind = ControllerKind(controller).value
    n = integer(n, "n", minimum=1, maximum=N_MAX)
    seed = integer(seed, "seed", minimum=0)
    workers = integer(workers, "workers", minimum=1, maximum=WORKERS_MAX)
    n_worst = integer(n_worst, "n_worst", minimum=0)
    flag(resume, "resume")
    flag(force, "force")
    if scheduler is not None and workers != 1:
        raise InputError("give either workers (local processes) or scheduler (a Dask cluster), not both")
    if resume and out_dir is None:
        raise InputError("resume needs out_dir (the folder of the run to continue)")
    if resume and force:
        raise InputError("give either resume (continue the run in out_dir) or force (replace what is in it), not both")
    address = scheduler_address(scheduler) if scheduler is not None else None
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        check_out(out, force)
    unc, unc_file = _resolve_uncertainty(uncertainty)
    P = VehicleParams.default() if params is None else instance(params, VehicleParams, "params")
    unc.resolve(P)  # relative forms: checked against the nominal vehicle now, with the key named
    eng = _engine(engine, kind)
    if chunk_size is None:  # the default grows with n so that a campaign stays within CHUNKS_MAX chunks
        chunk_size = max(8192 if eng is Engine.BATCH else 16, -(-n // CHUNKS_MAX))
    chunk_size = integer(chunk_size, "chunk_size", minimum=1, maximum=CHUNK_SIZE_MAX)
    if -(-n // chunk_size) > CHUNKS_MAX:
        raise InputError(f"n = {n} in chunks of chunk_size = {chunk_size} is {-(-n // chunk_size)} chunks, more than "
                         f"{CHUNKS_MAX}: give chunk_size >= {-(-n // CHUNKS_MAX)}")
    for v, label in ((dt, "dt"), (controller_dt, "controller_dt"), (tilt_deg, "tilt_deg")):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{label} = {shown(v)}: must be a finite number")
    actuators = ActuatorModel(actuators).value
    fidelity = Fidelity(fidelity).value
    if fidelity == Fidelity.FULL.value and actuators != ActuatorModel.REALISTIC.value:
        raise InputError(f"fidelity 'full' needs actuators 'realistic' (its second-order tilt servos give the tilt "
                         f"accelerations), got actuators {actuators!r}")
    if t_final is None:
        t_final = make_spec(name, P, tilt_deg=tilt_deg).t_final
    elif isinstance(t_final, bool) or not isinstance(t_final, (int, float)) or not (math.isfinite(t_final) and t_final > 0):
        raise InputError(f"t_final = {shown(t_final)}: must be a positive number of seconds")
    tol = SUCCESS_TOL[name] if success_tol is None else success_tol
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and tol > 0):
        raise InputError(f"success_tol = {shown(tol)}: must be a positive number of metres")
    run = Run(scenario=name, controller=kind, n=n, seed=seed, chunk_size=chunk_size, t_final=float(t_final),
              dt=float(dt), controller_dt=float(controller_dt), actuators=actuators, tilt_deg=float(tilt_deg),
              engine=eng.value, params=tuple(P.to_dict().items()), uncertainty=unc, fidelity=fidelity)
    # the step sizes with simulate's own messages, the scenario and the controller design (cached
    # for this process) and the first samples (an impossible distribution): here, not in a worker
    # after the manifest exists
    _check_grid(run)
    spec, _ = setup(run)
    draw_samples(unc, P, spec.x0, seed=seed, start=0, stop=min(n, 64))
    why = steady_error_warning(kind, unc)
    return _Plan(run=run, out=out, uncertainty_file=unc_file, tol=float(tol), workers=workers, scheduler=scheduler,
                 address=address, resume=resume, force=force, n_worst=n_worst, warnings=() if why is None else (why,))


def _engine(engine, kind: str) -> Engine:
    """The engine to fly with: ``auto`` resolved, ``batch`` checked against the controller."""
    from ..sim.scenarios import ControllerKind

    eng = Engine(engine)
    lqr_family = kind in (ControllerKind.LQR.value, ControllerKind.LQI.value)
    if eng is Engine.AUTO:
        return Engine.BATCH if lqr_family and batch_available() else Engine.LOOP
    if eng is Engine.BATCH:
        if not lqr_family:
            raise InputError(f"engine 'batch' flies the LQR family only; use engine 'loop' for controller {kind!r}")
        if not batch_available():
            raise InputError("engine 'batch' needs tiltquad.sim.batch, which is not available; use engine 'loop'")
    return eng


def _check_grid(run: Run) -> None:
    """The time grid with simulate's own checks and messages."""
    from ..sim.simulate import time_grid

    time_grid(run.t_final, run.dt, run.controller_dt)


def _execute(plan: _Plan, t_start: float, *, progress: bool, csv: bool, plots: bool,
             stop_after: int | None) -> MonteCarloResult:
    """Open the folder (under its lock), fly the missing chunks, then write the table, the summary
    and the plots."""
    run, out = plan.run, plan.out
    with contextlib.ExitStack() as stack:
        client = stack.enter_context(connect(plan.scheduler, plan.address)) if plan.scheduler is not None else None
        folder = Folder(out, run, plan.uncertainty_file) if out is not None else None
        if folder is not None:
            stack.callback(folder.close)
            folder.open(plan.resume, plan.force)  # takes the folder's lock first
        for why in plan.warnings:  # the campaign starts now (an error above is the only line): why it will fail
            warnings.warn(why, NoIntegralActionWarning, stacklevel=3)
        done = set(folder.chunks if folder else ())
        n_todo = run.n_chunks - len(done)
        flown_before = sum(run.chunk_range(c)[1] - run.chunk_range(c)[0] for c in done)
        memory: dict[int, bytes] = {}
        with Progress(run.n, initial=flown_before, unit="flights", enabled=progress, delay=0.0, interval=0.0) as bar:
            _fly(plan, client, done, bar, folder, memory, stop_after)
        table, backends = assemble(run, folder, memory, plan.tol)
        summary = summarize(table, scenario=run.scenario, success_tol=plan.tol, n_worst=plan.n_worst)
        elapsed = time.perf_counter() - t_start
        flights_now = run.n - flown_before
        summary["run"] = {k: v for k, v in run.to_dict().items() if k not in ("columns",)}
        summary["warnings"] = list(plan.warnings)
        summary["timing"] = {"elapsed_s": elapsed, "flights_flown": flights_now,
                             "flights_per_s": flights_now / elapsed if elapsed > 0 and flights_now else None,
                             "chunks_computed": n_todo, "chunks_reused": len(done), "backends": backends,
                             "chunks_recomputed": sorted(folder.recomputed) if folder else []}
        files = _write(table, summary, folder, plan.tol, csv=csv, plots=plots) if folder is not None else {}
        return MonteCarloResult(table=table, summary=summary, run=run.to_dict(), out_dir=out, files=files,
                                chunks_computed=n_todo, chunks_reused=len(done), elapsed_s=elapsed)


def _fly(plan: _Plan, client, done: set[int], bar: Progress, folder: Folder | None, memory: dict[int, bytes],
         stop_after: int | None) -> None:
    """Fly every chunk not in ``done`` where the plan says; keep each in ``folder`` or ``memory``."""
    run = plan.run
    n_todo = run.n_chunks - len(done)
    written = 0

    def accept(c: int, data: bytes) -> None:
        nonlocal written
        if folder is not None:
            folder.add(c, data)
        else:
            memory[c] = data
        lo, hi = run.chunk_range(c)
        bar.advance(hi - lo)
        written += 1
        if stop_after is not None and written >= stop_after and n_todo > written:
            raise KeyboardInterrupt(f"stop_after = {stop_after} chunks")

    n_threads = max(1, (os.cpu_count() or 1) // plan.workers) if plan.workers > 1 else None
    key = run.key()
    # generated one at a time: the work in flight is bounded, whatever n
    tasks = (Task(run, c, key, n_threads) for c in range(run.n_chunks) if c not in done)
    if client is not None:
        run_dask(tasks, client, accept)
    elif plan.workers > 1 and n_todo > 1:
        run_processes(tasks, min(plan.workers, n_todo), accept)
    else:
        for t in tasks:
            c, data, _ = run_chunk(t)
            accept(c, data)


def _write(table, summary: dict[str, Any], folder: Folder, tol: float, *, csv: bool, plots: bool) -> dict[str, Path]:
    """The final files in the run folder: results.parquet, results.csv, plots, summary.json (last)."""
    from .._format import to_json

    out = folder.out
    files: dict[str, Path] = {"manifest": folder.path, "results": write_parquet(table, out / "results.parquet")}
    if csv:
        files["csv"] = write_csv(table, out / "results.csv")
    if plots:
        from ..report.montecarlo_figures import write_plots

        files.update(write_plots(table, out / "plots", success_tol=tol))
    files["summary"] = atomic_write_text(out / "summary.json", to_json(summary) + "\n")
    return files
