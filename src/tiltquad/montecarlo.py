"""Monte Carlo robustness campaigns: many closed-loop flights of a scenario on uncertain vehicles.

``montecarlo(scenario, n=..., uncertainty=..., seed=...) -> MonteCarloResult`` flies ``n``
closed-loop flights of a named :class:`~tiltquad.sim.scenarios.Scenario`, each on a vehicle, an
initial state and a constant wind drawn from an uncertainty file, and measures every flight with
:func:`tiltquad.sim.scenarios.metrics`. The command line is ``tiltquad montecarlo``
(:data:`montecarlo_command`).

The robustness question
    The controller is designed **once, for the nominal vehicle** (the ``params`` argument) and
    flown unchanged on every uncertain plant: does the nominal design survive the real vehicle?
    The scenario (initial state, reference with its trim feedforward, wind) is likewise the
    nominal one; sampled offsets are added to its initial state and a sampled constant wind to
    its wind. Metrics are judged against the nominal scenario (its reference and targets).

Uncertainty
    The file format, the distributions, truncation and redraws are described in
    :mod:`tiltquad.uncertainty`; ``uncertainty-default`` (``presets/uncertainty-default.toml``) is
    the shipped example.

Reproducibility
    Sample ``i`` depends only on the seed, the uncertainty file and ``i``, never on ``n``, the
    chunk size, the number of workers or the scheduler (:func:`tiltquad.uncertainty.draw_samples`:
    one ``SeedSequence`` child per fixed block of 1024 samples, not per chunk). Each flight's
    arithmetic does not depend on its neighbours (the batch kernel pads its SIMD blocks and is
    bitwise independent of N and of the thread count; the loop engine flies one at a time), so
    one chunk or many, one worker or two, local processes or Dask give bitwise the same table.

Output folder (``out_dir``)
    Checked before anything is created (:func:`tiltquad._rundir.check_target`): a folder that
    is not empty and not a Monte Carlo run (a user's own files, a ``simulate`` folder) is refused
    unless ``force=True`` (``--force``), which removes its contents when the run starts. Every
    input (options, uncertainty and its first samples, scenario, controller design, scheduler
    connection) is checked before the folder is touched, so a run that cannot start leaves
    nothing behind. The folder is updated in place, chunk by chunk, under an exclusive lock:
    the marker ``tiltquad-run.json`` (kind ``montecarlo``), ``manifest.json`` (atomic; the run: scenario, controller, n, seed, chunk size, step sizes,
    nominal vehicle, normalised uncertainty and its SHA-256, engine, tiltquad version, columns;
    and per chunk: file, first and last sample, row count, SHA-256), ``chunks/chunk-NNNNNN.parquet``
    (each written atomically by the parent, with the run key and its sample range in the Parquet
    metadata), then ``results.parquet`` (every sample, sorted by ``sample``), ``results.csv``
    (on request), ``summary.json`` and ``plots/*.png``.

    ``resume=True`` reuses every complete, valid chunk and flies the missing ones; the final
    table is exactly that of an uninterrupted run. A chunk written but not yet listed (the run was
    killed between the two renames) is adopted after the same checks. A listed chunk whose bytes
    no longer match its checksum, or that cannot be read, is **recomputed with a warning**
    (:class:`MonteCarloWarning`; the flights are deterministic). A *foreign* chunk (another run's
    key, wrong sample indices or columns) or a manifest of another run is a
    :class:`MonteCarloError`: never merged, never overwritten. Without ``resume``, a folder that
    already holds a run is an error. A manifest is untrusted input: a regular file of at most
    64 MiB, UTF-8 JSON, every chunk key a chunk number of this run and every entry typed, or a
    one-line :class:`MonteCarloError` naming the file and the key.

Engines
    ``"batch"`` (default when :mod:`tiltquad.sim.batch` is importable and the controller is of
    the LQR family) flies a chunk with :func:`tiltquad.sim.batch.simulate_batch`;
    ``"loop"`` flies one :func:`tiltquad.simulate` per sample and measures it with
    :func:`~tiltquad.sim.scenarios.metrics` (slow, the reference for cross-checks; the only
    engine for the ``allocation`` controller). The two agree to rounding (~1e-12), not bitwise,
    so the engine is part of the run: resuming with another engine is an error.

Scale-out
    ``workers=W`` runs chunks in ``W`` local processes (``spawn`` context: the compiled kernel's
    OpenMP runtime is not fork-safe), each batch call using ``cpu_count // W`` threads;
    ``scheduler=ADDRESS`` (or a ``distributed.Client``) submits them to a Dask cluster. Workers
    return each chunk as Parquet bytes and the parent writes it, so workers need no shared
    filesystem; the parent holds the per-sample table only (O(n) small rows), each chunk's
    flights only O(chunk) memory. Chunks are handed out lazily, at most two per worker (per Dask
    thread, at least 8) in flight. A local worker exits as soon as its parent is gone (a thread
    watches it), so a run killed with SIGKILL leaves no process behind. A scheduler address
    (``tcp://HOST:PORT``, ``tls://...``, ``inproc://...``) must answer as a Dask scheduler within
    :data:`CONNECT_TIMEOUT_S` (5 s): a refused port, silence or another service is a one-line
    :class:`MonteCarloError`.

Limits
    ``n`` <= :data:`N_MAX` (10^9), ``chunk_size`` <= :data:`CHUNK_SIZE_MAX` (10^6), at most
    :data:`CHUNKS_MAX` (20,000) chunks (the default chunk size grows with ``n`` to stay within
    it), ``workers`` <= :data:`WORKERS_MAX` (256); beyond them, a one-line :class:`InputError`.

Exit status of ``tiltquad montecarlo``
    0 finished; 1 finished with a success rate below ``--require RATE`` (results written);
    2 bad input or an unusable folder or scheduler (one line, nothing written); 130 interrupted.

Success (:data:`SUCCESS_TOL`)
    A flight succeeds when its status is ``completed`` and its ``final_position_error_m`` is
    below the scenario's tolerance: 5 cm for every scenario except ``square``, 25 cm (its reference
    reaches the last corner at 8 s of 10, and the nominal LQR flight still lags by ~12 cm at the
    end). ``success_tol`` overrides it. The rate is given with Wilson's 95 % score interval.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import functools
import hashlib
import io
import itertools
import json
import logging
import math
import multiprocessing
import os
import signal
import socket
import stat
import struct
import sys
import threading
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from . import _rundir
from ._choice import Choice
from ._io import atomic_write_bytes, atomic_write_text
from .errors import InputError, MonteCarloError, shown
from .params import VehicleParams
from .state import STATE_NAMES, STATE_UNITS
from .uncertainty import (BLOCK, DistKind, Distribution, Samples, Uncertainty, UncertaintyError, draw_samples,
                          load_uncertainty)

__all__ = [
    "montecarlo", "MonteCarloResult", "Uncertainty", "Distribution", "DistKind", "load_uncertainty",
    "draw_samples", "Samples", "Engine", "summarize", "success_mask", "wilson_interval", "write_plots",
    "plot_error_histogram", "plot_error_scatter", "UncertaintyError", "MonteCarloError", "MonteCarloWarning",
    "SUCCESS_TOL", "BLOCK", "METRIC_NAMES", "N_MAX", "CHUNK_SIZE_MAX", "CHUNKS_MAX", "WORKERS_MAX",
    "CONNECT_TIMEOUT_S",
]


class MonteCarloWarning(UserWarning):
    """A damaged chunk of this run is being recomputed, or the chunks were flown by different backends."""


#: Per-scenario success tolerance on ``final_position_error_m``, m (see the module docstring).
SUCCESS_TOL: Mapping[str, float] = {
    "hover-recovery": 0.05, "translate-level": 0.05, "translate-level-x": 0.05,
    "tilted-hover": 0.05, "square": 0.25, "gust": 0.05,
}
#: The numeric metric columns, in table order (the keys of scenarios.metrics without "status").
METRIC_NAMES: tuple[str, ...] = (
    "final_position_error_m", "settling_time_s", "overshoot_m", "max_abs_phi_deg", "max_abs_theta_deg",
    "max_abs_alpha_deg", "hold_position_error_m", "hold_attitude_error_deg", "peak_position_error_m",
    "control_effort_Ns", "saturated_fraction",
)
#: Upper bounds of a campaign (an error names the value beyond them): flights, flights per chunk,
#: chunks (the manifest lists every chunk and is rewritten after each one), local worker processes.
N_MAX = 10**9
CHUNK_SIZE_MAX = 10**6
CHUNKS_MAX = 20_000
WORKERS_MAX = 256
#: Seconds to reach a Dask scheduler (TCP connect, its greeting, then the client's handshake).
CONNECT_TIMEOUT_S = 5.0
_MANIFEST_MAX_BYTES = 64 << 20  # 20,000 chunk entries take ~4 MB
_FORMAT = "tiltquad.MonteCarlo/1"
_META_KEY = b"tiltquad.montecarlo"
_Z95 = 1.959963984540054  # Phi^-1(0.975)
_STATE_UNIT = dict(zip(STATE_NAMES, STATE_UNITS))


# ====================================================================== engines and chunks
class Engine(Choice):
    __label__ = "engine"

    AUTO = "auto"    #: "batch" when available and the controller is LQR/LQI, else "loop"
    BATCH = "batch"  #: tiltquad.sim.batch.simulate_batch over a chunk
    LOOP = "loop"    #: one tiltquad.simulate per sample (reference implementation)


def _batch_available() -> bool:
    try:
        from .sim.batch import simulate_batch  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True, kw_only=True)
class _Run:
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

    def to_dict(self) -> dict[str, Any]:
        from . import __version__

        return {
            "format": _FORMAT, "scenario": self.scenario, "controller": self.controller, "n": self.n,
            "seed": self.seed, "chunk_size": self.chunk_size, "t_final": self.t_final, "dt": self.dt,
            "controller_dt": self.controller_dt, "actuators": self.actuators, "tilt_deg": self.tilt_deg,
            "engine": self.engine, "params": dict(self.params), "uncertainty_sha256": self.uncertainty.sha256(),
            "uncertainty": self.uncertainty.to_dict(), "tiltquad_version": __version__, "columns": list(self.columns()),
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
class _Task:
    run: _Run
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


def _reference(run: _Run, spec):
    key = (run.scenario, run.params, run.tilt_deg, run.dt, run.t_final)
    if key not in _REFERENCE:
        _REFERENCE.clear()  # one run at a time
        _REFERENCE[key] = _Tabulated(spec.reference, run.dt, round(run.t_final / run.dt))
    return _REFERENCE[key]


def _setup(run: _Run):
    key = (run.scenario, run.controller, run.params, run.tilt_deg, run.controller_dt)
    if key not in _SETUP:
        from .sim.scenarios import make_controller, scenario

        P = run.nominal
        _SETUP[key] = (scenario(run.scenario, P, tilt_deg=run.tilt_deg), make_controller(run.controller, P, dt=run.controller_dt))
    return _SETUP[key]


def _run_chunk(task: _Task) -> tuple[int, bytes, float]:
    """Fly one chunk; return (chunk index, its Parquet bytes, seconds). Runs in any worker."""
    t0 = time.perf_counter()
    run = task.run
    spec, ctrl = _setup(run)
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
    data = _parquet_bytes(cols, run.columns(), meta)
    return task.chunk, data, time.perf_counter() - t0


def _wind_for(spec_wind, w: np.ndarray | None):
    from .sim.wind import ConstantWind

    if w is None:
        return spec_wind
    cw = ConstantWind(tuple(float(v) for v in w))
    return cw if spec_wind is None else cw + spec_wind


def _fly_loop(run: _Run, spec, ctrl, s: Samples):
    from .sim.scenarios import metrics
    from .sim.simulate import simulate

    n = s.stop - s.start
    out = {k: np.full(n, np.nan) for k in METRIC_NAMES}
    status = np.empty(n, dtype=object)
    event_time = np.full(n, np.nan)
    for i in range(n):
        traj = simulate(s.params[i], ctrl, x0=spec.x0 + s.dx0[i], t_final=run.t_final, dt=run.dt,
                        controller_dt=run.controller_dt, reference=spec.reference,
                        wind=_wind_for(spec.wind, s.wind[i] if run.uncertainty.has_wind else None),
                        actuators=run.actuators)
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


def _fly_batch(run: _Run, spec, ctrl, s: Samples, n_threads: int | None):
    from .sim.batch import simulate_batch

    kw: dict[str, Any] = {}
    if n_threads is not None:
        kw["n_threads"] = n_threads
    wind: Any = spec.wind
    if run.uncertainty.has_wind:
        wind = s.wind if spec.wind is None else (s.wind, spec.wind)
    res = simulate_batch(list(s.params), ctrl, x0=spec.x0[None, :] + s.dx0, t_final=run.t_final, dt=run.dt,
                         controller_dt=run.controller_dt, reference=_reference(run, spec), wind=wind,
                         actuators=run.actuators, scenario=spec, **kw)
    m = res.metrics(spec)
    out = {k: np.asarray([np.nan if v is None else v for v in np.asarray(m[k], dtype=object)], dtype=np.float64)
           for k in METRIC_NAMES}
    status = np.array([str(getattr(v, "value", v)) for v in np.asarray(res.status, dtype=object)], dtype=str)
    event_time = np.asarray(res.event_time, dtype=np.float64).copy()
    event_time[status == "completed"] = np.nan
    return status, event_time, out, str(res.backend)


def _schema(columns: Sequence[str]):
    import pyarrow as pa

    types = {"sample": pa.int64(), "redraws": pa.int64(), "status": pa.string()}
    return pa.schema([(c, types.get(c, pa.float64())) for c in columns])


def _parquet_bytes(cols: Mapping[str, np.ndarray], columns: Sequence[str], meta: Mapping[str, Any]) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = _schema(columns).with_metadata({_META_KEY: json.dumps(meta, sort_keys=True).encode()})
    table = pa.Table.from_arrays([pa.array(np.asarray(cols[c]).tolist() if c == "status" else cols[c],
                                           type=schema.field(c).type) for c in columns], schema=schema)
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


# ====================================================================== the output folder
def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _chunk_name(c: int) -> str:
    return f"chunks/chunk-{c:06d}.parquet"


class _Folder:
    """The manifest and chunks of one run in ``out``; all writes atomic."""

    def __init__(self, out: Path, run: _Run, uncertainty_file: str | None) -> None:
        self.out, self.run, self.key = out, run, run.key()
        self.path = out / "manifest.json"
        self.chunks: dict[int, dict[str, Any]] = {}
        self.uncertainty_file = uncertainty_file
        self.recomputed: list[int] = []
        self._lock_fd: int | None = None

    def _lock(self) -> None:
        """An exclusive lock on ``OUT/.lock`` for the whole run: a second process resuming the same
        folder at the same time gets a clear error instead of racing (the lock dies with its
        process, so a killed run leaves nothing to clean up)."""
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock_fd = os.open(self.out / ".lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock
            return
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self._lock_fd)
            self._lock_fd = None
            raise MonteCarloError(f"{self.out}: another process is running this Monte Carlo folder now; "
                                  "wait for it or choose another folder") from None

    def close(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the lock
            self._lock_fd = None

    def write_manifest(self) -> None:
        doc = {"format": _FORMAT, "run": self.run.to_dict(), "run_key": self.key,
               "uncertainty_file": self.uncertainty_file, "n_chunks": self.run.n_chunks,
               "chunks": {str(c): self.chunks[c] for c in sorted(self.chunks)}}
        atomic_write_text(self.path, json.dumps(doc, indent=1, allow_nan=False) + "\n")

    def add(self, c: int, data: bytes) -> None:
        name = _chunk_name(c)
        atomic_write_bytes(self.out / name, data)
        start, stop = self.run.chunk_range(c)
        self.chunks[c] = {"file": name, "start": start, "stop": stop, "rows": stop - start,
                          "sha256": hashlib.sha256(data).hexdigest()}
        self.write_manifest()

    def read_chunk(self, c: int):
        import pyarrow.parquet as pq

        return pq.read_table(self.out / _chunk_name(c))

    # ------------------------------------------------------------------ opening
    def open(self, resume: bool, force: bool = False) -> None:
        """Lock the folder, check what it holds (``force``: remove it all first), write the marker
        and the manifest. The caller has checked the folder with :func:`_check_out`."""
        self._lock()
        if force:
            _clear(self.out, keep=".lock")
        chunk_dir = self.out / "chunks"
        on_disk = sorted(chunk_dir.glob("chunk-*.parquet")) if chunk_dir.is_dir() else []
        if os.path.lexists(self.path) and not resume:
            raise MonteCarloError(f"{self.out}: already holds a Monte Carlo run (manifest.json); "
                                  "resume it with resume=True (--resume), replace it with force=True (--force) "
                                  "or choose another folder")
        if on_disk and not self.path.exists() and not resume:
            raise MonteCarloError(f"{on_disk[0]}: a chunk file without a manifest in the output folder; "
                                  "remove it or choose another folder")
        if os.path.lexists(self.path):
            self._load_manifest()
        listed = {self.out / e["file"] for e in self.chunks.values()}
        listed |= {self.out / _chunk_name(c) for c in self.recomputed}  # damaged: overwritten when recomputed
        for f in on_disk:
            if f not in listed:
                self._adopt(f)
        for f in (chunk_dir.glob(".chunk-*.tmp") if chunk_dir.is_dir() else []):
            f.unlink(missing_ok=True)  # our own interrupted atomic writes
        _rundir.write_marker(self.out, "montecarlo")
        self.write_manifest()

    def _load_manifest(self) -> None:
        doc = _read_manifest(self.path)
        run, chunks = doc.get("run"), doc.get("chunks")
        for key, value in (("run", run), ("chunks", chunks)):
            if not isinstance(value, dict):
                raise MonteCarloError(f"{self.path}: key {key!r} = {shown(value)}: must be a JSON object; "
                                      "not resuming into it")
        mine = self.run.to_dict()
        diff = [k for k in sorted(set(mine) | set(run)) if mine.get(k) != run.get(k)]
        if diff:
            text = "; ".join(f"{shown(k) if k not in mine else k}: manifest {_short(run.get(k))}, "
                             f"this run {_short(mine.get(k))}" for k in diff[:3])
            raise MonteCarloError(f"{self.path}: belongs to another run ({text}); not resuming into it")
        for cs, entry in chunks.items():
            c = self._entry(cs, entry)
            problem = self._check(c, entry)
            if problem == "":
                self.chunks[c] = entry
            elif problem.startswith("foreign"):
                raise MonteCarloError(f"{self.out / _chunk_name(c)}: {problem}; not merged (remove it or choose another folder)")
            else:
                warnings.warn(f"{self.out / _chunk_name(c)}: {problem}; recomputing chunk {c}", MonteCarloWarning, stacklevel=4)
                self.recomputed.append(c)

    def _entry(self, cs: str, entry: Any) -> int:
        """The chunk number of manifest key ``cs`` after checking the key and the entry's types."""
        n = self.run.n_chunks
        if not (cs.isascii() and cs.isdigit() and len(cs) <= 9 and str(int(cs)) == cs and int(cs) < n):
            raise MonteCarloError(f"{self.path}: key 'chunks' has a key {shown(cs)}: not a chunk number "
                                  f"0 .. {n - 1} of this run; not resuming into it")
        ok = isinstance(entry, dict) and isinstance(entry.get("file"), str) and isinstance(entry.get("sha256"), str) \
            and all(type(entry.get(k)) is int for k in ("start", "stop", "rows"))
        if not ok:
            raise MonteCarloError(f"{self.path}: key 'chunks.{cs}' = {shown(entry)}: must be an object with a string "
                                  "file and sha256 and integer start, stop and rows; not resuming into it")
        return int(cs)

    def _check(self, c: int, entry: Mapping[str, Any]) -> str:
        """'' if chunk c is ours and intact; 'foreign: ...' or another reason otherwise."""
        start, stop = self.run.chunk_range(c) if 0 <= c < self.run.n_chunks else (None, None)
        if start is None or entry.get("file") != _chunk_name(c) or (entry.get("start"), entry.get("stop")) != (start, stop):
            return f"foreign: manifest entry {c} does not match this run's chunking"
        path = self.out / entry["file"]
        if not path.is_file():
            return "missing"
        meta, table, why = _read_checked(path)
        if meta is not None and meta.get("run_key") != self.key:
            return "foreign: written by another run (run key differs)"
        if _sha256_file(path) != entry.get("sha256"):
            return "checksum mismatch (corrupt)"
        if why:
            return why
        return self._check_table(c, meta, table)

    def _check_table(self, c: int, meta: Mapping[str, Any], table) -> str:
        start, stop = self.run.chunk_range(c)
        if (meta.get("chunk"), meta.get("start"), meta.get("stop")) != (c, start, stop):
            return f"foreign: holds samples {meta.get('start')}..{meta.get('stop')} as chunk {meta.get('chunk')}"
        if tuple(table.column_names) != self.run.columns():
            return "foreign: its columns differ from this run's"
        if table.num_rows != stop - start or table.column("sample").to_pylist() != list(range(start, stop)):
            return f"foreign: its sample indices are not {start}..{stop - 1}"
        return ""

    def _adopt(self, path: Path) -> None:
        """A chunk on disk that the manifest does not list: ours (killed before the manifest
        update) or foreign."""
        meta, table, why = _read_checked(path)
        if meta is None or why:
            raise MonteCarloError(f"{path}: unlisted and unreadable chunk in the output folder ({why or 'no tiltquad metadata'}); "
                                  "not merged (remove it or choose another folder)")
        c = meta.get("chunk")
        if meta.get("run_key") != self.key or not isinstance(c, int) or not 0 <= c < self.run.n_chunks \
                or path.name != Path(_chunk_name(c)).name:
            raise MonteCarloError(f"{path}: a foreign chunk (another run's, or misnamed) in the output folder; "
                                  "not merged (remove it or choose another folder)")
        problem = self._check_table(c, meta, table)
        if problem:
            raise MonteCarloError(f"{path}: {problem}; not merged (remove it or choose another folder)")
        start, stop = self.run.chunk_range(c)
        self.chunks[c] = {"file": _chunk_name(c), "start": start, "stop": stop, "rows": stop - start,
                          "sha256": _sha256_file(path)}


def _read_manifest(path: Path) -> dict[str, Any]:
    """The manifest's JSON object: a regular file (not a link, FIFO or device) of at most
    ``_MANIFEST_MAX_BYTES``, UTF-8, JSON; anything else is a one-line :class:`MonteCarloError`."""
    def fail(why: str) -> MonteCarloError:
        return MonteCarloError(f"{path}: unreadable manifest ({why}); choose another folder")

    try:
        st = path.lstat()
        if not stat.S_ISREG(st.st_mode):
            raise fail("not a regular file")
        if st.st_size > _MANIFEST_MAX_BYTES:
            raise fail(f"{st.st_size} bytes, more than {_MANIFEST_MAX_BYTES}")
        with open(path, "rb") as fh:
            data = fh.read(_MANIFEST_MAX_BYTES + 1)
    except OSError as exc:
        raise fail(exc.strerror or type(exc).__name__) from None
    if len(data) > _MANIFEST_MAX_BYTES:
        raise fail(f"more than {_MANIFEST_MAX_BYTES} bytes")
    try:
        doc = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 at byte {exc.start}") from None
    except ValueError as exc:
        raise fail(f"not valid JSON: {str(exc)[:80]}") from None
    except RecursionError:
        raise fail("JSON nested too deeply") from None
    if not isinstance(doc, dict):
        raise fail(f"a JSON {type(doc).__name__}, not an object")
    return doc


def _clear(folder: Path, *, keep: str) -> None:
    """Remove everything in ``folder`` but the entry named ``keep`` (``force``: replace a folder)."""
    import shutil

    for p in folder.iterdir():
        if p.name == keep:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def _check_out(out: Path, force: bool) -> None:
    """Refuse an output folder that is not ours (:func:`tiltquad._rundir.check_target`), before
    anything is created. A folder that already holds Monte Carlo files (a ``manifest.json`` or
    chunk files) but no marker, from before markers or damaged, is left to the stricter checks of
    :meth:`_Folder.open`: they refuse anything but this very run (and resuming it)."""
    if not force and _rundir.run_kind(out) is None and out.is_dir() and not out.is_symlink() \
            and (os.path.lexists(out / "manifest.json") or any((out / "chunks").glob("chunk-*.parquet"))):
        return
    _rundir.check_target(out, "montecarlo", force=force)


def _read_checked(path: Path):
    """(metadata dict or None, table or None, problem '' if readable)."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for damaged files
        return None, None, f"unreadable ({type(exc).__name__})"
    raw = (table.schema.metadata or {}).get(_META_KEY)
    try:
        meta = json.loads(raw) if raw is not None else None
    except ValueError:
        meta = None
    if not isinstance(meta, dict):
        return None, table, "no tiltquad metadata"
    return meta, table, ""


def _short(v: Any) -> str:
    s = json.dumps(v, sort_keys=True) if not isinstance(v, str) else v
    return s if len(s) <= 60 else s[:57] + "..."


# ====================================================================== progress
class _Progress:
    """``[#####.....]  52%  5200/10000 flights  830 flights/s  ETA 6 s`` on stderr (terminals only)."""

    def __init__(self, total: int, done: int, *, enabled: bool, stream: TextIO | None = None, width: int = 30) -> None:
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(enabled) and bool(isatty and isatty())
        self.total, self.done0, self.width = total, done, width
        self.start = time.monotonic()
        self.shown = False
        self.update(done)

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        el = time.monotonic() - self.start
        new = done - self.done0
        rate = new / el if el > 0 and new > 0 else 0.0
        eta = f"ETA {(self.total - done) / rate:.0f} s" if rate > 0 and done < self.total else ""
        frac = done / self.total if self.total else 1.0
        k = int(round(frac * self.width))
        self.stream.write(f"\r[{'#' * k}{'.' * (self.width - k)}] {100 * frac:3.0f}%  {done}/{self.total} flights"
                          f"  {rate:.0f} flights/s  {eta}  ")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\r" + " " * (self.width + 70) + "\r")
            self.stream.flush()
            self.shown = False


# ====================================================================== the result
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
        :func:`summarize` of the table plus the run (JSON-compatible).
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


# ====================================================================== montecarlo()
def _int(value: Any, name: str, *, minimum: int, maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum \
            or (maximum is not None and value > maximum):
        bound = f"an integer >= {minimum}" + ("" if maximum is None else f" and <= {maximum}")
        raise InputError(f"{name} = {shown(value)}: must be {bound}")
    return int(value)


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
    uncertainty: Uncertainty | str | os.PathLike | Mapping[str, Any] | None,
    seed: int = 0,
    controller: str = "lqr",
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
        The uncertainty file (module docstring); ``None``: the shipped ``uncertainty-default``.
    seed : int >= 0
        With the uncertainty, fixes every sample (independently of chunking and workers).
    controller : "lqr", "lqi" or "allocation"
        Designed once for the nominal vehicle (digital at ``controller_dt``).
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
        Continue the run in ``out_dir`` (module docstring).
    force : bool
        Replace whatever ``out_dir`` holds (its files are removed when the run starts, after every
        check passed); not with ``resume``.
    progress : bool
        A progress line (rate, ETA) on stderr if it is a terminal.
    engine : "auto", "batch" or "loop"
    t_final : float, s, optional
        Override the scenario's duration (a multiple of ``dt``); metrics of hold windows past it
        are 0.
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

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    UncertaintyError, InputError, MonteCarloError
        One-line messages (bad file, bad option, unusable output folder, unreachable scheduler),
        all raised before anything is written when they concern the inputs.
    """
    t_start = time.perf_counter()
    from .sim.scenarios import ControllerKind, Scenario, scenario as make_spec

    # ---- every check first: nothing is created before the run is known to be able to start
    name = Scenario(scenario).value
    kind = ControllerKind(controller).value
    n = _int(n, "n", minimum=1, maximum=N_MAX)
    seed = _int(seed, "seed", minimum=0)
    workers = _int(workers, "workers", minimum=1, maximum=WORKERS_MAX)
    n_worst = _int(n_worst, "n_worst", minimum=0)
    for flag, label in ((resume, "resume"), (force, "force")):
        if not isinstance(flag, bool):
            raise InputError(f"{label} = {shown(flag)}: must be True or False")
    if scheduler is not None and workers != 1:
        raise InputError("give either workers (local processes) or scheduler (a Dask cluster), not both")
    if resume and out_dir is None:
        raise InputError("resume needs out_dir (the folder of the run to continue)")
    if resume and force:
        raise InputError("give either resume (continue the run in out_dir) or force (replace what is in it), not both")
    address = _scheduler_address(scheduler) if scheduler is not None else None
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        _check_out(out, force)
    unc, unc_file = _resolve_uncertainty(uncertainty)
    P = VehicleParams.default() if params is None else params
    if not isinstance(P, VehicleParams):
        raise InputError(f"params must be a VehicleParams, got {type(P).__name__}")
    unc.resolve(P)  # relative forms: checked against the nominal vehicle now, with the key named
    eng = Engine(engine)
    lqr_family = kind in (ControllerKind.LQR.value, ControllerKind.LQI.value)
    if eng is Engine.AUTO:
        eng = Engine.BATCH if lqr_family and _batch_available() else Engine.LOOP
    elif eng is Engine.BATCH:
        if not lqr_family:
            raise InputError(f"engine 'batch' flies the LQR family only; use engine 'loop' for controller {kind!r}")
        if not _batch_available():
            raise InputError("engine 'batch' needs tiltquad.sim.batch, which is not available; use engine 'loop'")
    if chunk_size is None:  # the default grows with n so that a campaign stays within CHUNKS_MAX chunks
        chunk_size = max(8192 if eng is Engine.BATCH else 16, -(-n // CHUNKS_MAX))
    chunk_size = _int(chunk_size, "chunk_size", minimum=1, maximum=CHUNK_SIZE_MAX)
    if -(-n // chunk_size) > CHUNKS_MAX:
        raise InputError(f"n = {n} in chunks of chunk_size = {chunk_size} is {-(-n // chunk_size)} chunks, more than "
                         f"{CHUNKS_MAX}: give chunk_size >= {-(-n // CHUNKS_MAX)}")
    for v, label in ((dt, "dt"), (controller_dt, "controller_dt"), (tilt_deg, "tilt_deg")):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{label} = {shown(v)}: must be a finite number")
    if actuators not in ("realistic", "ideal"):
        raise InputError(f"actuators = {shown(actuators)}: must be 'realistic' or 'ideal'")
    if t_final is None:
        t_final = make_spec(name, P, tilt_deg=tilt_deg).t_final
    elif isinstance(t_final, bool) or not isinstance(t_final, (int, float)) or not (math.isfinite(t_final) and t_final > 0):
        raise InputError(f"t_final = {shown(t_final)}: must be a positive number of seconds")
    tol = SUCCESS_TOL[name] if success_tol is None else success_tol
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and tol > 0):
        raise InputError(f"success_tol = {shown(tol)}: must be a positive number of metres")
    run = _Run(scenario=name, controller=kind, n=n, seed=seed, chunk_size=chunk_size, t_final=float(t_final),
               dt=float(dt), controller_dt=float(controller_dt), actuators=actuators, tilt_deg=float(tilt_deg),
               engine=eng.value, params=tuple(P.to_dict().items()), uncertainty=unc)
    # the step sizes with simulate's own messages, the scenario and the controller design (cached
    # for this process) and the first samples (an impossible distribution): here, not in a worker
    # after the manifest exists
    _check_grid(run)
    spec, _ = _setup(run)
    draw_samples(unc, P, spec.x0, seed=seed, start=0, stop=min(n, 64))

    with contextlib.ExitStack() as stack:
        client = None
        if scheduler is not None:
            client = stack.enter_context(_connect(scheduler, address))
        folder = _Folder(out, run, unc_file) if out is not None else None
        if folder is not None:
            stack.callback(folder.close)
            folder.open(resume, force)  # takes the folder's lock first
        key = run.key()
        done = set(folder.chunks if folder else ())
        n_todo = run.n_chunks - len(done)
        memory: dict[int, bytes] = {}
        bar = _Progress(n, sum(run.chunk_range(c)[1] - run.chunk_range(c)[0] for c in done), enabled=progress)
        flown = [bar.done0]
        written = [0]

        def accept(c: int, data: bytes) -> None:
            if folder is not None:
                folder.add(c, data)
            else:
                memory[c] = data
            lo, hi = run.chunk_range(c)
            flown[0] += hi - lo
            bar.update(flown[0])
            written[0] += 1
            if stop_after is not None and written[0] >= stop_after and n_todo > written[0]:
                raise KeyboardInterrupt(f"stop_after = {stop_after} chunks")

        n_threads = None
        if workers > 1:
            n_threads = max(1, (os.cpu_count() or 1) // workers)
        # generated one at a time: the work in flight is bounded, whatever n
        tasks = (_Task(run, c, key, n_threads) for c in range(run.n_chunks) if c not in done)
        try:
            if client is not None:
                _run_dask(tasks, client, accept)
            elif workers > 1 and n_todo > 1:
                _run_processes(tasks, min(workers, n_todo), accept)
            else:
                for t in tasks:
                    c, data, _ = _run_chunk(t)
                    accept(c, data)
        finally:
            bar.close()

        table, backends = _assemble(run, folder, memory, tol)
        summary = summarize(table, scenario=name, success_tol=tol, n_worst=n_worst)
        elapsed = time.perf_counter() - t_start
        flights_now = n - bar.done0
        summary["run"] = {k: v for k, v in run.to_dict().items() if k not in ("columns",)}
        summary["timing"] = {"elapsed_s": elapsed, "flights_flown": flights_now,
                             "flights_per_s": flights_now / elapsed if elapsed > 0 and flights_now else None,
                             "chunks_computed": n_todo, "chunks_reused": len(done), "backends": backends,
                             "chunks_recomputed": sorted(folder.recomputed) if folder else []}
        files: dict[str, Path] = {}
        if folder is not None:
            files["manifest"] = folder.path
            files["results"] = _write_parquet(table, out / "results.parquet")
            if csv:
                files["csv"] = _write_csv(table, out / "results.csv")
            if plots:
                files.update(write_plots(table, out / "plots", success_tol=tol))
            files["summary"] = atomic_write_text(out / "summary.json", _json(summary) + "\n")
        return MonteCarloResult(table=table, summary=summary, run=run.to_dict(), out_dir=out, files=files,
                                chunks_computed=n_todo, chunks_reused=len(done), elapsed_s=elapsed)


def _check_grid(run: _Run) -> None:
    from .sim.simulate import _MULTIPLE_RTOL, _multiple, _positive

    dt = _positive(run.dt, "dt")
    if dt > run.t_final * (1.0 + _MULTIPLE_RTOL):
        raise InputError(f"dt = {dt!r} s is longer than t_final = {run.t_final!r} s")
    _multiple(run.t_final, dt, "t_final")
    _multiple(_positive(run.controller_dt, "controller_dt"), dt, "controller_dt")


# ====================================================================== local worker processes
def _worker_init(parent: int) -> None:
    """Initializer of every local worker process.

    The parent handles Ctrl-C and stops the workers, so they ignore SIGINT (no tracebacks of their
    own). A thread watches the parent: once it has gone (killed with SIGKILL, say, so that it
    could not stop them) the worker is re-parented and exits at once, so a killed run leaves no
    worker running; the resource tracker exits when the last of them has closed its pipe."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(1)

    threading.Thread(target=watch, name="tiltquad-parent-watch", daemon=True).start()


def _run_processes(tasks, workers: int, accept) -> None:
    """Run the ``_Task`` iterable on ``workers`` local processes, at most two chunks per worker
    in flight; ``accept(chunk, bytes)`` each result as it comes."""
    ctx = multiprocessing.get_context("spawn")
    ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                initargs=(os.getpid(),))
    tasks = iter(tasks)
    pending: set[cf.Future] = set()

    def fill() -> None:
        for t in itertools.islice(tasks, max(0, 2 * workers - len(pending))):
            pending.add(ex.submit(_run_chunk, t))

    try:
        fill()
        while pending:
            finished, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for f in finished:
                try:
                    c, data, _ = f.result()
                except cf.process.BrokenProcessPool:
                    raise MonteCarloError("a worker process died (killed, out of memory, or a script that starts "
                                          "workers without an `if __name__ == \"__main__\":` guard); the chunks "
                                          "written so far are kept: resume to continue") from None
                accept(c, data)
            fill()
    except BaseException:
        procs = list((getattr(ex, "_processes", None) or {}).values())  # shutdown forgets them
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()  # a running chunk would otherwise finish before the interpreter exits
        raise
    ex.shutdown(wait=True)


# ====================================================================== Dask
def _scheduler_address(scheduler: Any) -> str | None:
    """Check a scheduler argument without any network traffic: a ``distributed.Client`` (returns
    ``None``) or an address ``tcp://HOST:PORT``, ``tls://HOST:PORT``, ``HOST:PORT`` or
    ``inproc://...`` (returned)."""
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - depends on the installation
        raise InputError("scheduler needs Dask distributed (pip install 'dask[distributed]')") from None
    if isinstance(scheduler, Client):
        return None
    if not isinstance(scheduler, str):
        raise InputError(f"scheduler = {shown(scheduler)}: must be an address like 'tcp://HOST:8786' or a "
                         "distributed.Client")
    from distributed.comm.addressing import parse_address, parse_host_port

    why = ""
    if not scheduler.strip():
        why = "empty"
    elif len(scheduler) > 300 or not scheduler.isprintable():
        why = "not an address"
    else:
        try:
            scheme, loc = parse_address(scheduler)
            if scheme not in ("tcp", "tls", "inproc"):
                why = f"scheme {shown(scheme)} is not a Dask scheme"
            elif scheme != "inproc":  # inproc: a cluster in this process (no network)
                host, port = parse_host_port(loc)
                if not host or not isinstance(port, int) or not 0 < port < 65536:
                    why = "no host or a port outside 1..65535"
        except (ValueError, TypeError) as exc:
            why = str(exc).splitlines()[0][:80] if str(exc) else "not an address"
    if why:
        raise InputError(f"scheduler = {shown(scheduler)}: {why}; give an address like tcp://HOST:8786")
    return scheduler


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        part = sock.recv(min(n - len(buf), 1 << 16))
        if not part:
            raise ConnectionError("closed the connection")
        buf += part
    return bytes(buf)


def _probe(address: str) -> None:
    """Reach the scheduler at ``address`` within :data:`CONNECT_TIMEOUT_S` and, for ``tcp``, read
    its greeting: a Dask server speaks first, with a small framed handshake message (a byte count,
    a frame count and the frame lengths, all uint64). Anything else is not a Dask scheduler, and is
    refused here, before Dask would trust a length it reads (a garbage length is an allocation of
    up to 16 EiB)."""
    from distributed.comm.addressing import parse_address, parse_host_port

    scheme, loc = parse_address(address)
    if scheme == "inproc":
        return
    host, port = parse_host_port(loc)
    try:
        sock = socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S)
    except OSError as exc:
        raise MonteCarloError(f"scheduler {shown(address)}: cannot connect ({exc.strerror or type(exc).__name__})") from None
    with sock:
        if scheme != "tcp":
            return
        try:
            (nbytes,) = struct.unpack("Q", _recv_exact(sock, 8))
            ok = 16 <= nbytes <= 1 << 20
            if ok:
                body = _recv_exact(sock, nbytes)
                (n_frames,) = struct.unpack_from("Q", body)
                ok = 1 <= n_frames <= 64 and 8 * (1 + n_frames) <= nbytes
                ok = ok and sum(struct.unpack_from(f"{n_frames}Q", body, 8)) <= 1 << 20
        except socket.timeout:
            raise MonteCarloError(f"scheduler {shown(address)}: no greeting within {CONNECT_TIMEOUT_S:g} s; "
                                  "not a Dask scheduler") from None
        except OSError as exc:
            raise MonteCarloError(f"scheduler {shown(address)}: {exc.strerror or exc} before its greeting; "
                                  "not a Dask scheduler") from None
        if not ok:
            raise MonteCarloError(f"scheduler {shown(address)}: answers, but not as a Dask scheduler does")


@contextlib.contextmanager
def _connect(scheduler: Any, address: str | None):
    """The client of ``scheduler`` (a client given is used as is; an address is probed, then
    connected with :data:`CONNECT_TIMEOUT_S` and closed at the end)."""
    if address is None:
        yield scheduler
        return
    from distributed import Client

    _probe(address)
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL + 1)  # a garbled reply is logged with a traceback: the error below says it
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except Exception as exc:  # the network: OSError, TimeoutError, CommClosedError, a garbled reply...
        text = str(exc).splitlines()[0][:80] if str(exc) else ""
        raise MonteCarloError(f"scheduler {shown(address)}: cannot connect ({type(exc).__name__}"
                              + (f": {text}" if text else "") + ")") from None
    finally:
        log.setLevel(level)
    try:
        yield client
    finally:
        client.close()


def _run_dask(tasks, client, accept) -> None:
    """Run the ``_Task`` iterable on a Dask cluster, at most two chunks per worker thread (at least
    8) in flight; ``accept(chunk, bytes)`` each result as it comes."""
    from distributed import as_completed

    tasks = iter(tasks)
    try:
        window = max(8, 2 * sum(client.nthreads().values()))
    except Exception:  # an old or unusual scheduler: a fixed window
        window = 8
    live: set = set()

    def submit(t: _Task) -> None:
        f = client.submit(_run_chunk, t, pure=False)
        live.add(f)
        queue.add(f)

    queue = as_completed(with_results=True)
    try:
        for t in itertools.islice(tasks, window):
            submit(t)
        for f, (c, data, _) in queue:
            live.discard(f)
            accept(c, data)
            f.release()
            t = next(tasks, None)
            if t is not None:
                submit(t)
    except BaseException:
        client.cancel(list(live))
        raise


def _assemble(run: _Run, folder: _Folder | None, memory: Mapping[int, bytes], tol: float):
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts, backends = [], set()
    for c in range(run.n_chunks):
        if folder is not None:
            entry = folder.chunks[c]
            path = folder.out / entry["file"]
            if _sha256_file(path) != entry["sha256"]:
                raise MonteCarloError(f"{path}: changed while the run was going (checksum mismatch); resume to recompute it")
            t = pq.read_table(path)
        else:
            t = pq.read_table(io.BytesIO(memory[c]))
        meta = json.loads((t.schema.metadata or {}).get(_META_KEY, b"{}"))
        backends.add(str(meta.get("backend", "?")))
        parts.append(t.replace_schema_metadata(None))
    if len(backends) > 1:
        warnings.warn(f"the chunks were flown by different simulator backends ({', '.join(sorted(backends))}): "
                      "they agree to rounding (~1e-12), so this table is not bitwise that of a single-backend run",
                      MonteCarloWarning, stacklevel=3)
    table = pa.concat_tables(parts)
    ok = success_mask(table, tol)
    return table.append_column("success", pa.array(ok, type=pa.bool_())), sorted(backends)


def _write_parquet(table, path: Path) -> Path:
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return atomic_write_bytes(path, buf.getvalue())


def _write_csv(table, path: Path) -> Path:
    """CSV with floats in their shortest exact form (round trip), strings as they are."""
    cols = table.column_names
    data = [table.column(c).to_pylist() for c in cols]
    lines = [",".join(cols)]
    for row in zip(*data):
        lines.append(",".join(_csv_cell(v) for v in row))
    return atomic_write_text(path, "\n".join(lines) + "\n")


def _csv_cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # shortest string that reads back to the same double ('nan', 'inf' included)
    return str(v)


# ====================================================================== statistics
def wilson_interval(k: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` (95 % for the default ``z``).

    ``(c - h, c + h)`` with ``c = (p + z²/2n) / (1 + z²/n)`` and
    ``h = z / (1 + z²/n) * sqrt(p (1 - p) / n + z² / 4n²)``, ``p = k / n``; ``(0, 1)`` for n = 0.
    """
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z / d * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # the interval of k = 0 starts at 0 and that of k = n ends at 1 exactly (not after rounding)
    return (0.0 if k == 0 else max(0.0, c - h)), (1.0 if k == n else min(1.0, c + h))


def _columns(table) -> dict[str, np.ndarray]:
    if isinstance(table, Mapping):
        return {k: np.asarray(v) for k, v in table.items()}
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}


def success_mask(table, success_tol: float) -> np.ndarray:
    """``status == "completed"`` and ``final_position_error_m < success_tol`` per row."""
    cols = _columns(table)
    err = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return (np.asarray(cols["status"]).astype(str) == "completed") & (err < success_tol)


def _nan_none(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def summarize(table, *, scenario: str, success_tol: float | None = None, n_worst: int = 10) -> dict[str, Any]:
    """Statistics of a result table (a ``pyarrow.Table`` or a mapping of columns).

    Returns a JSON-compatible dict: ``n``; ``status`` (count per status); ``success``
    (``criterion`` text, ``tol_m``, ``k``, ``rate``, ``ci95`` = Wilson interval);
    ``percentiles`` (per metric: ``p5``, ``p50``, ``p95``, ``mean``, ``min``, ``max`` over the
    finite values, and ``n_finite``); ``inputs`` (the same for every sampled input column);
    ``worst`` (the ``n_worst`` samples with the largest final position error, flights that did
    not complete first: every column of their rows); ``redraws`` (total).
    """
    cols = _columns(table)
    tol = SUCCESS_TOL[scenario] if success_tol is None else float(success_tol)
    status = np.asarray(cols["status"]).astype(str)
    n = int(status.size)
    ok = success_mask(cols, tol)
    k = int(ok.sum())
    lo, hi = wilson_interval(k, n)
    uniq, counts = np.unique(status, return_counts=True)

    def stats(a: np.ndarray) -> dict[str, Any]:
        a = np.asarray(a, dtype=np.float64)
        f = a[np.isfinite(a)]
        if f.size == 0:
            return {"p5": None, "p50": None, "p95": None, "mean": None, "min": None, "max": None, "n_finite": 0}
        p5, p50, p95 = np.percentile(f, [5, 50, 95])
        return {"p5": float(p5), "p50": float(p50), "p95": float(p95), "mean": float(f.mean()),
                "min": float(f.min()), "max": float(f.max()), "n_finite": int(f.size)}

    inputs = [c for c in cols if c.startswith(("param_", "dx0_", "wind_"))]
    err = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    bad = np.where(np.isnan(err), np.inf, err)
    order = np.lexsort((-bad, status == "completed"))[:n_worst]  # not completed first, then largest error
    worst = []
    for i in order:
        row = {}
        for c, a in cols.items():
            v = a[i]
            if isinstance(v, (np.floating, float)):
                row[c] = _nan_none(float(v))
            elif isinstance(v, (np.integer,)):
                row[c] = int(v)
            elif isinstance(v, (np.bool_, bool)):
                row[c] = bool(v)
            else:
                row[c] = str(v)
        worst.append(row)
    return {
        "scenario": scenario,
        "n": n,
        "status": {str(s): int(c) for s, c in zip(uniq, counts)},
        "success": {"criterion": f"status completed and final_position_error_m < {tol:g} m",
                    "tol_m": tol, "k": k, "rate": k / n if n else None, "ci95": [lo, hi], "ci_method": "Wilson score"},
        "percentiles": {m: stats(cols[m]) for m in METRIC_NAMES if m in cols},
        "inputs": {c: stats(cols[c]) for c in inputs},
        "redraws": int(np.sum(cols["redraws"])) if "redraws" in cols else 0,
        "worst": worst,
    }


def _json(data: Any) -> str:
    from ._format import to_json

    return to_json(data)


# ====================================================================== plots
def plot_error_histogram(table, *, ax, success_tol: float | None = None):
    """Histogram of ``final_position_error_m`` (log bins when it spans decades) on ``ax``."""
    cols = _columns(table)
    e = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size and e.min() > 0 and e.max() / e.min() > 100:
        bins = np.geomspace(e.min(), e.max(), 40)
        ax.set_xscale("log")
    else:
        bins = 40
    ax.hist(e, bins=bins, color="#4472c4")
    if success_tol is not None:
        ax.axvline(success_tol, color="#c00000", ls="--", label=f"success < {success_tol:g} m")
        ax.legend()
    ax.set_xlabel("final position error [m]")
    ax.set_ylabel("flights")
    ax.set_title(f"final position error, {e.size} flights")
    return ax


def plot_error_scatter(table, x: str, *, ax, success_tol: float | None = None):
    """``final_position_error_m`` against column ``x`` (or ``"wind_speed"``, horizontal) on ``ax``;
    failures in red."""
    cols = _columns(table)
    e = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    if x == "wind_speed":
        v = np.hypot(cols["wind_x"], cols["wind_y"])
        label = "horizontal wind speed [m/s]"
    else:
        v = np.asarray(cols[x], dtype=np.float64)
        label = _input_label(x)
    ok = np.asarray(cols["success"], dtype=bool) if "success" in cols else np.ones(e.size, bool)
    ax.scatter(v[ok], e[ok], s=6, color="#4472c4", label="success")
    if (~ok).any():
        ax.scatter(v[~ok], e[~ok], s=6, color="#c00000", label="failure")
    if success_tol is not None:
        ax.axhline(success_tol, color="#c00000", ls="--", lw=0.8)
    if e[np.isfinite(e)].size and np.nanmin(e) > 0:
        ax.set_yscale("log")
    ax.set_xlabel(label)
    ax.set_ylabel("final position error [m]")
    ax.legend(loc="best")
    return ax


def _input_label(c: str) -> str:
    from .params import PARAM_UNITS

    if c.startswith("param_"):
        return f"{c[6:]} [{PARAM_UNITS[c[6:]]}]"
    if c.startswith("dx0_"):
        return f"initial offset {c[4:]} [{_STATE_UNIT[c[4:]]}]"
    return f"{c} [m/s]"


def write_plots(table, folder: str | os.PathLike, *, success_tol: float | None = None) -> dict[str, Path]:
    """PNG plots into ``folder``: the error histogram, and the error against mass (if sampled),
    wind speed (if sampled) and the input most correlated with the error."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    folder = Path(folder)
    cols = _columns(table)
    out: dict[str, Path] = {}

    def save(fig, name: str) -> None:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        out[f"plot_{name}"] = atomic_write_bytes(folder / f"{name}.png", buf.getvalue())

    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    plot_error_histogram(cols, ax=ax, success_tol=success_tol)
    save(fig, "final_error_hist")
    xs = []
    if "param_m" in cols:
        xs.append("param_m")
    if "wind_x" in cols:
        xs.append("wind_speed")
    e = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    best, best_r = None, 0.0
    for c in cols:
        if c.startswith(("param_", "dx0_")) and c not in xs:
            a = np.asarray(cols[c], dtype=np.float64)
            f = np.isfinite(e)
            if f.sum() > 2 and np.std(a[f]) > 0 and np.std(e[f]) > 0:
                r = abs(float(np.corrcoef(a[f], e[f])[0, 1]))
                if r > best_r:
                    best, best_r = c, r
    if best is not None:
        xs.append(best)
    for x in xs:
        fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
        plot_error_scatter(cols, x, ax=ax, success_tol=success_tol)
        save(fig, f"error_vs_{x.removeprefix('param_')}")
    return out


# ====================================================================== command line
def _make_command():
    import click

    from ._format import table as text_table

    @click.command("montecarlo")
    @click.argument("scenario")
    @click.option("--n", "n", type=int, required=True, help=f"Number of flights (at most {N_MAX:.0e}).")
    @click.option("--uncertainty", "uncertainty_file", type=click.Path(dir_okay=False), default=None,
                  help="Uncertainty TOML file (default: the shipped uncertainty-default preset).")
    @click.option("--seed", type=int, default=0, show_default=True)
    @click.option("--controller", type=click.Choice(["lqr", "lqi", "allocation"]), default="lqr", show_default=True,
                  help="Designed once for the nominal vehicle.")
    @click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
                  help="Nominal vehicle TOML file (default: the hummingbird-tilt preset).")
    @click.option("--workers", type=int, default=1, show_default=True,
                  help=f"Local worker processes (at most {WORKERS_MAX}).")
    @click.option("--scheduler", default=None, metavar="ADDRESS",
                  help="Run the chunks on this Dask scheduler (tcp://HOST:PORT).")
    @click.option("--chunk-size", type=int, default=None,
                  help=f"Flights per chunk (default 8192; 16 with --engine loop; at most {CHUNK_SIZE_MAX:.0e} "
                       f"and {CHUNKS_MAX} chunks).")
    @click.option("--resume", is_flag=True, help="Continue the run in -o DIR, reusing its complete chunks.")
    @click.option("--force", is_flag=True, help="Replace the output folder even if it is not a Monte Carlo run.")
    @click.option("--require", "require", type=float, default=None, metavar="RATE",
                  help="Exit with status 1 if the success rate is below RATE (in [0, 1]).")
    @click.option("--csv", "csv_", is_flag=True, help="Also write results.csv.")
    @click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None,
                  help="Output folder (default out/montecarlo-SCENARIO).")
    @click.option("--engine", type=click.Choice([e.value for e in Engine]), default="auto", show_default=True)
    @click.option("--t-final", type=float, default=None, help="Override the scenario's duration, s.")
    @click.option("--dt", type=float, default=1e-3, show_default=True, help="RK4 step, s.")
    @click.option("--controller-dt", type=float, default=2e-3, show_default=True, help="Controller period, s.")
    @click.option("--actuators", type=click.Choice(["realistic", "ideal"]), default="realistic", show_default=True)
    @click.option("--tilt-deg", type=float, default=10.0, show_default=True, help="Attitude of tilted-hover, deg.")
    @click.option("--success-tol", type=float, default=None, help="Success: final position error below this, m.")
    @click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
    @click.option("--format", "fmt", type=click.Choice(["table", "json"]), default="table", show_default=True)
    def montecarlo_cmd(scenario, n, uncertainty_file, seed, controller, params_file, workers, scheduler, chunk_size,
                       resume, force, require, csv_, out_dir, engine, t_final, dt, controller_dt, actuators, tilt_deg,
                       success_tol, no_plots, fmt) -> None:
        """Fly N closed-loop flights of SCENARIO on uncertain vehicles (nominal-vehicle controller);
        write the per-sample table, summary.json and plots.

        Exit status: 0 the campaign finished (and met --require); 1 it finished, but its success
        rate is below --require (the results are written); 2 bad input, an unusable output folder
        or an unreachable scheduler (one line on stderr, nothing written); 130 interrupted (the
        chunks so far are kept: continue with --resume).
        """
        from .params import load_params
        from .sim.scenarios import Scenario

        name = Scenario(scenario).value
        if require is not None and not 0.0 <= require <= 1.0:  # also refuses NaN
            raise InputError(f"--require {shown(require)}: must be a success rate in [0, 1]")
        P = load_params(params_file) if params_file else VehicleParams.default()
        out = Path(out_dir or f"out/montecarlo-{name}")
        try:
            res = montecarlo(name, n=n, uncertainty=uncertainty_file, seed=seed, controller=controller, params=P,
                             out_dir=out, chunk_size=chunk_size, workers=workers, scheduler=scheduler, resume=resume,
                             force=force, progress=True, engine=engine, t_final=t_final, dt=dt, controller_dt=controller_dt,
                             actuators=actuators, tilt_deg=tilt_deg, success_tol=success_tol, csv=csv_,
                             plots=not no_plots)
        except KeyboardInterrupt:
            saved = _saved_chunks(out)
            click.echo(f"interrupted: {saved} saved in {out}; continue with --resume", err=True)
            raise
        if fmt == "json":
            click.echo(_json({"summary": res.summary, "files": {k: str(v) for k, v in res.files.items()}}))
        else:
            click.echo(render_summary(res.summary, text_table))
        click.echo(f"wrote {out}/ ({', '.join(sorted(p.name for p in res.files.values()))})", err=True)
        if require is not None and res.success_rate < require:
            click.echo(f"tiltquad: success rate {res.success_rate:.4f} is below the required {require:g}", err=True)
            raise click.exceptions.Exit(1)

    return montecarlo_cmd


def _saved_chunks(out: Path) -> str:
    try:
        doc = _read_manifest(out / "manifest.json")
        return f"{len(doc['chunks'])} of {int(doc['n_chunks'])} chunks"
    except (MonteCarloError, KeyError, TypeError, ValueError):
        return "no chunks"


def render_summary(s: Mapping[str, Any], text_table=None) -> str:
    """The summary for people: success with its interval, statuses, percentiles, worst samples."""
    if text_table is None:
        from ._format import table as text_table
    run, sc, tm = s.get("run", {}), s["success"], s.get("timing", {})
    lines = [f"montecarlo {s['scenario']} with {run.get('controller', '?')} (designed for the nominal vehicle): "
             f"{s['n']} flights, seed {run.get('seed', '?')}, engine {run.get('engine', '?')}"]
    if tm.get("flights_flown"):
        rate = tm.get("flights_per_s")
        lines.append(f"flew {tm['flights_flown']} flights in {tm['elapsed_s']:.1f} s"
                     + (f" ({rate:.0f} flights/s)" if rate else "")
                     + (f"; reused {tm['chunks_reused']} chunks" if tm.get("chunks_reused") else ""))
    lo, hi = sc["ci95"]
    lines.append(f"success: {sc['k']}/{s['n']} = {100 * sc['rate']:.2f} % (95 % CI {100 * lo:.2f}-{100 * hi:.2f} %, "
                 f"Wilson); criterion: {sc['criterion']}")
    lines.append("status: " + ", ".join(f"{k} {v}" for k, v in s["status"].items()))
    rows = [(m, "-" if p["p5"] is None else p["p5"], "-" if p["p50"] is None else p["p50"],
             "-" if p["p95"] is None else p["p95"]) for m, p in s["percentiles"].items()]
    lines += ["", text_table(rows, header=("metric", "p5", "p50", "p95"))]
    if s["worst"]:
        keys = ["sample", "status", "final_position_error_m"] + [k for k in s["worst"][0]
                                                                  if k.startswith(("param_", "dx0_", "wind_"))]
        rows = [tuple("-" if w.get(k) is None else w.get(k) for k in keys) for w in s["worst"]]
        lines += ["", "worst samples:", text_table(rows, header=keys)]
    return "\n".join(lines)


@functools.cache
def _command():
    return _make_command()


def __getattr__(name: str):
    # ``montecarlo_command`` (the click command for cli.py), built on first use
    if name == "montecarlo_command":
        return _command()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
