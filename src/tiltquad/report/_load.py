"""Reading the result files of a simulation folder (never computing a flight).

A folder written by ``tiltquad simulate SCENARIO -o DIR`` holds ``trajectory.csv`` and
``summary.json`` and, optionally, ``linear.json`` (:meth:`tiltquad.LinearModel.to_json`),
``analysis.json`` (:meth:`tiltquad.Analysis.to_dict`), ``lqr.json`` (gains and closed-loop poles)
and ``linear_vs_nonlinear.csv``. CSV columns are found by their header name with the unit in
brackets stripped (``"xE [m]"`` -> ``xE``), never by position.

A Monte Carlo folder (written by :func:`tiltquad.montecarlo.montecarlo`) is recognised by its
``manifest.json`` whose ``"format"`` starts with ``tiltquad.MonteCarlo/``; :func:`load_montecarlo`
reads its ``summary.json`` and, when present and pyarrow is importable, ``results.parquet``
(the per-sample table). :func:`load_folder` reads either kind (by the folder's marker
``tiltquad-run.json`` when it has one; folders of older runs without it are read too).

A result folder is untrusted input (it may come from someone else). The readers therefore:

* read only regular files: a file of the folder that is a symbolic link (``summary.json ->
  ~/secret.json``), a FIFO, a device or a folder is refused with one line, never followed; the
  folder given may itself be a symbolic link (the user named it);
* refuse files larger than :data:`MAX_JSON_BYTES` (JSON) or :data:`MAX_TABLE_BYTES` (CSV and
  Parquet), CSV files of more than :data:`MAX_COLUMNS` columns and Parquet tables of more than
  :data:`MAX_RESULT_CELLS` cells;
* require UTF-8 text and check every JSON file's structure strictly (types, shapes, finite numbers;
  see :mod:`tiltquad.report._schema`).

Every refusal is an :class:`~tiltquad.errors.InputError` whose one line names the file (and the
key or line).
"""

from __future__ import annotations

import array
import csv
import io
import json
import math
import os
import re
import stat
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from .._rundir import MARKER, run_kind
from .._io import loads_json, parquet_problem, read_bytes, read_text
from ..errors import InputError, TiltquadError, shown
from ..params import VehicleParams
from ..state import INPUT_NAMES, STATE_NAMES
from . import _schema

__all__ = ["Table", "Run", "MonteCarloRun", "load_run", "load_montecarlo", "load_folder", "is_montecarlo_dir",
           "read_csv", "split_header", "read_regular_file", "MAX_JSON_BYTES", "MAX_TABLE_BYTES", "MAX_COLUMNS",
           "MAX_RESULT_CELLS", "DocumentRun", "has_result_file", "read_json_document", "trajectory_table",
           "table_digest", "table_from_npz"]

TRAJECTORY = "trajectory.csv"
SUMMARY = "summary.json"
LINEAR = "linear.json"
ANALYSIS = "analysis.json"
LQR = "lqr.json"
LINEAR_VS_NONLINEAR = "linear_vs_nonlinear.csv"
MC_MANIFEST = "manifest.json"
MC_RESULTS = "results.parquet"
MC_FORMAT_PREFIX = "tiltquad.MonteCarlo/"
POSE = "pose_reference.csv"
#: Every file name the readers open in a result folder.
KNOWN_FILES = (TRAJECTORY, SUMMARY, LINEAR, ANALYSIS, LQR, LINEAR_VS_NONLINEAR, POSE, MC_MANIFEST, MC_RESULTS, MARKER)
#: The columns of ``pose_reference.csv`` (:mod:`tiltquad.report.run_folder`).
POSE_NAMES = ("t", "xE", "yE", "zE", "phi", "theta", "psi")

#: Largest JSON file read (16 MiB).
MAX_JSON_BYTES = 16 * 2**20
#: Largest CSV or Parquet file read (256 MiB).
MAX_TABLE_BYTES = 256 * 2**20
#: Most columns in a CSV file.
MAX_COLUMNS = 4096
#: Most cells (rows x columns) in ``results.parquet``.
MAX_RESULT_CELLS = 50_000_000

_HEADER = re.compile(r"^\s*(?P<name>.*?)\s*(?:\[(?P<unit>[^\]]*)\])?\s*$")


def split_header(cell: str) -> tuple[str, str]:
    """``"xE [m]"`` -> ``("xE", "m")``; a cell without brackets has the unit ``""``."""
    m = _HEADER.match(cell.strip().strip('"'))
    return m.group("name"), (m.group("unit") or "").strip()


@dataclass(frozen=True, kw_only=True, eq=False)
class Table:
    """A CSV file's columns by name (float64 arrays of equal length) and their units."""

    columns: Mapping[str, np.ndarray]
    units: Mapping[str, str]
    path: Path | None = None

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            where = f"{self.path}: " if self.path else ""
            raise InputError(f"{where}no column {name!r} (columns: {', '.join(self.columns)})") from None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.columns)

    @property
    def n_rows(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def stack(self, names, *, fallback: Mapping[str, str] | None = None) -> np.ndarray | None:
        """Columns ``names`` as an (N, len(names)) array; a missing name is looked up as
        ``fallback[name]``; ``None`` when one is still missing."""
        cols = []
        for n in names:
            if n not in self.columns and fallback and fallback.get(n) in self.columns:
                n = fallback[n]
            if n not in self.columns:
                return None
            cols.append(self.columns[n])
        return np.column_stack(cols) if cols else None


def read_regular_file(path: str | Path, max_bytes: int) -> bytes:
    """The bytes of ``path``, which must be a regular file (not a symbolic link) of at most
    ``max_bytes`` bytes (:func:`tiltquad._io.read_bytes` without following links).

    Raises
    ------
    InputError
        One line naming the file: a symbolic link, not a regular file, too large, unreadable.
    """
    return read_bytes(path, "result file", InputError, limit=max_bytes, follow_symlinks=False)


def _read_text(path: Path, max_bytes: int) -> str:
    return read_text(path, "result file", InputError, limit=max_bytes, follow_symlinks=False)


def _check_entries(folder: Path) -> None:
    """Refuse a result folder whose known files (:data:`KNOWN_FILES`) include a symbolic link or
    something that is not a regular file (checked before anything is read or detected)."""
    for name in KNOWN_FILES:
        p = folder / name
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise InputError(f"{p}: cannot read ({exc.strerror or exc})") from None
        if stat.S_ISLNK(st.st_mode):
            raise InputError(f"{p}: is a symbolic link; only regular files of a result folder are read")
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{p}: not a regular file; only regular files of a result folder are read")


def _present(p: Path) -> bool:
    """Whether ``p`` exists (a link or any other kind of file counts: reading it then refuses it)."""
    return os.path.lexists(p)


def read_csv(path: str | Path) -> Table:
    """Read a numeric CSV with a header row, columns keyed by name (units stripped).

    Raises
    ------
    InputError
        If the file is not a regular file of at most :data:`MAX_TABLE_BYTES`, is not UTF-8, has
        no header or more than :data:`MAX_COLUMNS` columns, repeats a column name, or a cell is
        not a number; the message names the file (and the line).
    """
    path = Path(path)
    rows = csv.reader(io.StringIO(_read_text(path, MAX_TABLE_BYTES)))
    try:
        try:
            header = next(rows)
        except StopIteration:
            raise InputError(f"{path}: empty file, expected a header row") from None
        if len(header) > MAX_COLUMNS:
            raise InputError(f"{path}: {len(header)} columns, more than {MAX_COLUMNS}")
        names, units = _names_units(header, path)
        data = array.array("d")
        n_rows = 0
        for row in rows:
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(names):
                raise InputError(f"{path}, line {rows.line_num}: {len(row)} cells, header has {len(names)}")
            try:
                data.extend([float(c) for c in row])
            except ValueError:
                raise InputError(f"{path}, line {rows.line_num}: a cell is not a number") from None
            n_rows += 1
    except csv.Error as exc:
        raise InputError(f"{path}, line {rows.line_num}: not a valid CSV row ({exc})") from None
    return _table(names, units, np.frombuffer(data, dtype=np.float64).reshape(n_rows, len(names)), path)


def _names_units(header, path) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The names and units of header cells ``name [unit]``; a name given twice is refused."""
    names, units = zip(*(split_header(c) for c in header)) if header else ((), ())
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise InputError(f"{path}: column {shown(n)} appears twice")
        seen.add(n)
    return names, units


def _table(names, units, arr: np.ndarray, path) -> Table:
    """A :class:`Table` of the columns of ``arr`` (rows, len(names)), read-only copies."""
    cols = {n: arr[:, k].copy() for k, n in enumerate(names)}
    for a in cols.values():
        a.setflags(write=False)
    return Table(columns=MappingProxyType(cols), units=MappingProxyType(dict(zip(names, units))), path=path)


#: The arrays of ``Trajectory.save``'s ``.npz`` whose columns, side by side, are ``trajectory.csv``'s.
_NPZ_TABLE = ("t", "x", "u_cmd", "u", "reference")


def table_digest(table: Table) -> str:
    """SHA-256 (hex) of a table's names, units and values (float64 bytes, column by column)."""
    import hashlib

    h = hashlib.sha256(json.dumps([list(table.names), [table.units[n] for n in table.names]]).encode())
    for n in table.names:
        h.update(np.ascontiguousarray(table[n], dtype=np.float64).tobytes())
    return h.hexdigest()


def table_from_npz(path: str | Path, names, units, digest: str, csv_path: Path | None = None) -> Table:
    """The table of ``trajectory.csv`` from the ``trajectory.npz`` written beside it
    (``Trajectory.save``: the columns of :data:`_NPZ_TABLE` side by side), with the CSV's column
    ``names`` and ``units`` as given; read as a regular file of at most :data:`MAX_TABLE_BYTES`
    (no pickles), and only if its :func:`table_digest` is ``digest`` (the table the writer has in
    hand), so that it is that table or nothing.

    Raises
    ------
    InputError
        The file is not such a regular file, lacks an array, or is not the table of ``digest``.
    """
    path = Path(path)
    data = read_regular_file(path, MAX_TABLE_BYTES)
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            # members stored, not deflated (as np.savez writes them): no more bytes than the file
            if any(i.compress_type != zipfile.ZIP_STORED for i in z.zip.infolist()):
                raise ValueError("compressed members")
            parts = [np.asarray(z[k], dtype=np.float64) for k in _NPZ_TABLE]
        arr = np.column_stack(parts)
    except (OSError, ValueError, KeyError, MemoryError, zipfile.BadZipFile) as exc:  # MemoryError: a header's shape
        raise InputError(f"{path}: not a saved tiltquad trajectory ({type(exc).__name__})") from None
    names, units = tuple(names), tuple(units)
    if arr.ndim != 2 or arr.shape[1] != len(names) or len(units) != len(names):
        raise InputError(f"{path}: {arr.shape[1] if arr.ndim == 2 else 0} columns, expected {len(names)}")
    table = _table(names, units, arr, csv_path)
    if table_digest(table) != digest:
        raise InputError(f"{path}: not the trajectory in hand (its digest differs)")
    return table


def trajectory_table(trajectory, path: str | Path | None = None) -> Table:
    """The :class:`Table` that :func:`read_csv` reads from ``trajectory.to_csv(path)``: the same
    names, units and values (the CSV's ``%.17g`` round-trips every float), without the file.
    ``trajectory``: a :class:`~tiltquad.sim.result.Trajectory`."""
    names, units = _names_units(trajectory.columns(), path)
    return _table(names, units, np.asarray(trajectory.table(), dtype=np.float64), None if path is None else Path(path))


def _read_json(path: Path, check=None) -> dict:
    """A JSON object from ``path`` (regular file, at most :data:`MAX_JSON_BYTES`, UTF-8), checked
    by ``check(path, data)`` (one of the :mod:`._schema` functions) when given."""
    text = _read_text(path, MAX_JSON_BYTES)
    try:
        data = loads_json(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
    except (ValueError, RecursionError) as exc:  # e.g. an integer of 5000 digits, [[[[...]]]]
        raise InputError(f"{path}: not valid JSON ({type(exc).__name__}: {shown(str(exc))})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(data).__name__}")
    _schema.check_depth(path, data)
    return check(path, data) if check is not None else data


@dataclass(frozen=True)
class DocumentRun:
    """A result folder the report reads as one JSON document (``envelope.json``, ``robustness.json``)."""

    path: Path
    doc: dict

    @property
    def name(self) -> str:
        return self.path.name


def has_result_file(path: str | os.PathLike, name: str) -> bool:
    """Whether ``path`` is a folder with a file ``name`` (a link counts: reading it refuses it)."""
    p = Path(path)
    return p.is_dir() and os.path.lexists(p / name)


def read_json_document(path: str | Path, accept, expected: str) -> dict:
    """The JSON object of ``path`` (regular file, at most :data:`MAX_JSON_BYTES`, UTF-8) for which
    ``accept(doc)`` is true.

    Raises
    ------
    InputError
        One line naming the file: not a readable regular file, not UTF-8 JSON, not an object, or
        not accepted (the message then says "expected " + ``expected``).
    """
    f = Path(path)
    try:
        doc = loads_json(read_regular_file(f, MAX_JSON_BYTES).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise InputError(f"{f}: not valid UTF-8 JSON ({str(exc)[:80]})") from None
    if not isinstance(doc, dict) or not accept(doc):
        raise InputError(f"{f}: expected {expected}")
    return doc


def read_design(path: str | Path) -> dict:
    """A saved design file (``lqr.json`` of a run folder), read and checked like the report reads it."""
    return _read_json(Path(path), _schema.check_lqr)


@dataclass(frozen=True, kw_only=True, eq=False)
class Run:
    """Everything one simulation folder holds; optional parts are ``None`` when absent.

    Attributes
    ----------
    path : Path
    trajectory : Table
        ``t``, the 12 states, the commanded inputs ``<input>_cmd``, the actual inputs and the
        reference states ``<state>_ref`` (whichever of these the file has).
    summary : dict
        ``summary.json`` as read (``{}`` when absent); unknown keys are kept.
    linear, analysis, lqr : dict or None
    linear_vs_nonlinear : Table or None
    pose : Table or None
        ``pose_reference.csv``: the pose a pose flight is judged against (``t``, ``xE yE zE``,
        ``phi theta psi``; finite, times non-decreasing).
    """

    path: Path
    trajectory: Table
    summary: Mapping[str, Any] = field(default_factory=dict)
    linear: Mapping[str, Any] | None = None
    analysis: Mapping[str, Any] | None = None
    lqr: Mapping[str, Any] | None = None
    linear_vs_nonlinear: Table | None = None
    pose: Table | None = None

    @property
    def name(self) -> str:
        """The scenario's name (``summary["scenario"]``, else the folder's name)."""
        s = self.summary.get("scenario")
        return str(s) if isinstance(s, str) and s else self.path.name

    @property
    def t(self) -> np.ndarray:
        return self.trajectory["t"]

    def states(self) -> np.ndarray | None:
        """(N, 12) full states, or ``None`` if a state column is missing."""
        return self.trajectory.stack(STATE_NAMES)

    def reference(self) -> np.ndarray | None:
        """(N, 12) reference states, or ``None``."""
        return self.trajectory.stack([f"{s}_ref" for s in STATE_NAMES])

    def commands(self) -> np.ndarray | None:
        """(N, 8) commanded inputs, or ``None``."""
        return self.trajectory.stack([f"{s}_cmd" for s in INPUT_NAMES])

    def inputs(self) -> np.ndarray | None:
        """(N, 8) actual inputs (the commanded ones where the file has no actual inputs), or ``None``."""
        return self.trajectory.stack(INPUT_NAMES, fallback={s: f"{s}_cmd" for s in INPUT_NAMES})

    def metrics(self) -> dict[str, Any]:
        m = self.summary.get("metrics")
        return dict(m) if isinstance(m, Mapping) else {}

    def events(self) -> list[dict[str, Any]]:
        """``summary["events"]`` as ``{"time": float or None, "kind": str, "message": str}`` (entries
        that are not objects are skipped; missing fields are empty)."""
        ev = self.summary.get("events")
        if not isinstance(ev, list):
            return []
        return [{"time": finite_or_none(e.get("time")), "kind": str(e.get("kind") or ""),
                 "message": str(e.get("message") or "")} for e in ev if isinstance(e, Mapping)]

    def faults(self) -> list[dict[str, Any]]:
        """``summary["faults"]`` (checked by :func:`._schema.check_summary`): ``{"kind":
        "rotor-failure" | "servo-stuck", "rotor": 1..4, "time": s, "reconfigured_s": s or None}``."""
        fs = self.summary.get("faults")
        return [{"kind": f["kind"], "rotor": f["rotor"], "time": float(f["time"]),
                 "reconfigured_s": finite_or_none(f.get("reconfigured_s"))} for f in fs] if isinstance(fs, list) else []

    def pose_at(self, t: np.ndarray) -> np.ndarray | None:
        """The pose reference ``[xE, yE, zE, phi, theta, psi]`` at times ``t`` (N, 6), linearly
        interpolated in ``pose_reference.csv`` (held outside it), or ``None`` without one."""
        if self.pose is None:
            return None
        tp = self.pose["t"]
        return np.column_stack([np.interp(t, tp, self.pose[n]) for n in POSE_NAMES[1:]])


def load_run(path: str | Path, *, trajectory: Table | None = None) -> Run:
    """Read a simulation folder (see the module docstring).

    ``trajectory``: the table of the folder's ``trajectory.csv`` in hand (a :class:`Table`, or the
    :class:`~tiltquad.sim.result.Trajectory` that writes it, through :func:`trajectory_table`), used
    instead of reading the file (which need not be written yet).

    Raises
    ------
    InputError
        If the folder or its ``trajectory.csv`` is missing, the trajectory has no ``t`` column,
        or a file present is malformed.
    """
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{path}: not a folder (expected the output folder of `tiltquad simulate`)")
    _check_entries(path)
    if trajectory is not None and not isinstance(trajectory, Table):
        if not (callable(getattr(trajectory, "columns", None)) and callable(getattr(trajectory, "table", None))):
            raise InputError(f"trajectory = {shown(trajectory)}: expected a Table or a Trajectory")
        trajectory = trajectory_table(trajectory, path / TRAJECTORY)
    if trajectory is None and not _present(path / TRAJECTORY):
        raise InputError(f"{path}: no {TRAJECTORY} (expected the output folder of `tiltquad simulate`)")
    traj = read_csv(path / TRAJECTORY) if trajectory is None else trajectory
    if "t" not in traj:
        raise InputError(f"{path / TRAJECTORY}: no time column 't [s]'")
    if traj.n_rows == 0:
        raise InputError(f"{path / TRAJECTORY}: no samples")
    t = traj["t"]
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0)):
        raise InputError(f"{path / TRAJECTORY}: time column is not finite and non-decreasing")

    def opt_json(name, check):
        p = path / name
        return MappingProxyType(_read_json(p, check)) if _present(p) else None

    summary = opt_json(SUMMARY, _schema.check_summary) or MappingProxyType({})
    lvn = read_csv(path / LINEAR_VS_NONLINEAR) if _present(path / LINEAR_VS_NONLINEAR) else None
    if lvn is not None and "t" not in lvn:
        raise InputError(f"{path / LINEAR_VS_NONLINEAR}: no time column 't [s]'")
    return Run(path=path, trajectory=traj, summary=summary, linear=opt_json(LINEAR, _schema.check_linear),
               analysis=opt_json(ANALYSIS, _schema.check_analysis), lqr=opt_json(LQR, _schema.check_lqr),
               linear_vs_nonlinear=lvn, pose=_read_pose(path / POSE) if _present(path / POSE) else None)


def _read_pose(p: Path) -> Table:
    """``pose_reference.csv``: the columns of :data:`POSE_NAMES`, finite, at least one row, times
    non-decreasing."""
    pose = read_csv(p)
    missing = [n for n in POSE_NAMES if n not in pose]
    if missing:
        raise InputError(f"{p}: no column {missing[0]!r} (expected {', '.join(POSE_NAMES)})")
    if pose.n_rows == 0 or not all(np.all(np.isfinite(pose[n])) for n in POSE_NAMES) \
            or not np.all(np.diff(pose["t"]) >= 0):
        raise InputError(f"{p}: expected finite rows with non-decreasing times")
    return pose


def finite_or_none(v) -> float | None:
    """A JSON number as float, ``None`` for null/non-numbers/non-finite."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    v = float(v)
    return v if math.isfinite(v) else None


# ------------------------------------------------------------------------------ Monte Carlo folders
def is_montecarlo_dir(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding a Monte Carlo ``manifest.json`` (its ``"format"`` is
    ``tiltquad.MonteCarlo/...``). Never raises: an unreadable manifest (a symbolic link among
    them) is ``False``."""
    p = Path(path) / MC_MANIFEST
    try:
        fmt = _read_json(p).get("format")
    except InputError:
        return False
    return isinstance(fmt, str) and fmt.startswith(MC_FORMAT_PREFIX)


@dataclass(frozen=True, kw_only=True, eq=False)
class MonteCarloRun:
    """What a Monte Carlo folder holds.

    Attributes
    ----------
    path : Path
    manifest, summary : dict
        ``manifest.json`` and ``summary.json`` as read.
    results : dict of numpy arrays or None
        ``results.parquet``'s numeric and boolean columns and its per-sample ``status`` by name
        (other text columns are not read); ``None`` when the file is absent or pyarrow is not
        installed (``results_note`` says which).
    plots : tuple of Path
        ``plots/*.png``, sorted.
    """

    path: Path
    manifest: Mapping[str, Any]
    summary: Mapping[str, Any]
    results: Mapping[str, np.ndarray] | None = None
    results_note: str | None = None
    plots: tuple[Path, ...] = ()

    @property
    def run(self) -> Mapping[str, Any]:
        """The run description (``summary["run"]``, else ``manifest["run"]``)."""
        r = self.summary.get("run")
        if not isinstance(r, Mapping):
            r = self.manifest.get("run")
        return r if isinstance(r, Mapping) else {}

    @property
    def name(self) -> str:
        s = self.summary.get("scenario") or self.run.get("scenario")
        return str(s) if isinstance(s, str) and s else self.path.name

    @property
    def format(self) -> str:
        return str(self.manifest.get("format", ""))


def load_montecarlo(path: str | Path) -> MonteCarloRun:
    """Read a Monte Carlo output folder (see the module docstring).

    Raises
    ------
    InputError
        If the folder has no Monte Carlo ``manifest.json``, no ``summary.json`` (the run did not
        finish), or a file present is malformed.
    """
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{path}: not a folder (expected the output folder of `tiltquad montecarlo`)")
    _check_entries(path)
    if not _present(path / MC_MANIFEST):
        raise InputError(f"{path}: no Monte Carlo {MC_MANIFEST} (format {MC_FORMAT_PREFIX}...)")
    manifest = _read_json(path / MC_MANIFEST, _schema.check_mc_manifest)
    if not manifest["format"].startswith(MC_FORMAT_PREFIX):
        raise InputError(f"{path / MC_MANIFEST}: format: expected {MC_FORMAT_PREFIX}..., "
                         f"got {shown(manifest['format'])}")
    if not _present(path / SUMMARY):
        raise InputError(f"{path}: no {SUMMARY}; the Monte Carlo run has not finished (resume it)")
    summary = _read_json(path / SUMMARY, _schema.check_mc_summary)
    results, note = None, None
    rp = path / MC_RESULTS
    if not _present(rp):
        note = f"no {MC_RESULTS}"
    else:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            note = f"{MC_RESULTS} not read: pyarrow is not installed"
        else:
            results = _read_results(rp, pa, pq)
    plots = (tuple(sorted(p for p in (path / "plots").glob("*.png") if p.is_file() and not p.is_symlink()))
             if (path / "plots").is_dir() and not (path / "plots").is_symlink() else ())
    return MonteCarloRun(path=path, manifest=MappingProxyType(manifest), summary=MappingProxyType(summary),
                         results=None if results is None else MappingProxyType(results), results_note=note,
                         plots=plots)


#: Columns of results.parquet the report computes with; each must be numeric (or boolean).
_RESULT_NUMERIC = ("sample", "final_position_error_m", "success", "param_m", "wind_x", "wind_y")
#: Text columns of results.parquet that are read (the per-sample outcome), and their size bound.
_RESULT_TEXT, _TEXT_BYTES_PER_ROW = ("status",), 64


def _read_results(rp: Path, pa, pq) -> dict[str, np.ndarray]:
    """``results.parquet``'s numeric and boolean columns and its ``status`` (regular file, bounded
    size, cell count and text size; a column of :data:`_RESULT_NUMERIC` of another type is refused)."""
    data = read_regular_file(rp, MAX_TABLE_BYTES)
    try:
        meta = pq.ParquetFile(pa.BufferReader(data)).metadata
        # numbers, and the short text of _RESULT_TEXT: other text is never read, its cells decompress
        # to any size (a 21 kB file of repeated text took 1.5 GB); fixed-width cells are bounded by
        # the count, the text columns by their size as the file's metadata states it
        schema = meta.schema.to_arrow_schema()
        numeric = [f.name for f in schema if pa.types.is_integer(f.type) or pa.types.is_floating(f.type)
                   or pa.types.is_boolean(f.type)]
        text = [f.name for f in schema if f.name in _RESULT_TEXT and pa.types.is_string(f.type)]
        for name in text:
            j = schema.get_field_index(name)
            size = sum(meta.row_group(i).column(j).total_uncompressed_size for i in range(meta.num_row_groups))
            if size > _TEXT_BYTES_PER_ROW * meta.num_rows + (1 << 16):
                raise InputError(f"{rp}: column {name!r} holds {size} bytes of text, more than "
                                 f"{_TEXT_BYTES_PER_ROW} per row")
        # the footer against its row groups, the cells, the bytes of the columns read (nothing is
        # decoded before: the metadata only)
        problem = parquet_problem(meta, MAX_RESULT_CELLS, _TEXT_BYTES_PER_ROW, read=set(numeric + text))
        if problem:
            raise InputError(f"{rp}: {problem}")
        table = pq.read_table(pa.BufferReader(data), columns=numeric + text)
        results = {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - any reader failure is a malformed file
        raise InputError(f"{rp}: cannot read ({type(exc).__name__}: {shown(str(exc))})") from None
    for c in _RESULT_NUMERIC:
        if c in schema.names and c not in numeric:  # the columns read are 1-D numbers by their type
            raise InputError(f"{rp}: column {c!r}: expected numbers, got {schema.field(c).type}")
    return results


def load_folder(path: str | Path) -> Run | MonteCarloRun:
    """:func:`load_montecarlo` for a Monte Carlo folder, else :func:`load_run`.

    The kind is the one the folder's marker ``tiltquad-run.json`` names; a folder without a marker
    (an older run) is a Monte Carlo folder when it has a Monte Carlo ``manifest.json``.
    """
    path = Path(path)
    if path.is_dir():
        _check_entries(path)
    kind = run_kind(path)
    if kind is None:
        kind = "montecarlo" if is_montecarlo_dir(path) else "simulate"
    return load_montecarlo(path) if kind == "montecarlo" else load_run(path)


def params_from_summary(d: Mapping, problems: list[str] | None = None) -> VehicleParams | None:
    """The vehicle recorded in a ``summary.json`` ``params`` object, or None if it is not a valid
    one; then the reason (one line, naming the key) is appended to ``problems`` if given."""
    names = [f.name for f in fields(VehicleParams)]
    try:
        return VehicleParams.from_dict({k: d[k] for k in names if k in d}, source="summary.json params")
    except (TiltquadError, TypeError, ValueError, OverflowError) as exc:
        if problems is not None:
            problems.append(" ".join(str(exc).split()))
        return None
