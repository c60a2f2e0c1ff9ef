"""Reading the result files of a simulation folder (never computing a flight).

A folder written by ``tiltquad simulate SCENARIO -o DIR`` holds ``trajectory.csv`` and
``summary.json`` and, optionally, ``linear.json`` (:meth:`tiltquad.LinearModel.to_json`),
``analysis.json`` (:meth:`tiltquad.Analysis.to_dict`), ``lqr.json`` (gains and closed-loop poles)
and ``linear_vs_nonlinear.csv``. CSV columns are found by their header name with the unit in
brackets stripped (``"xE [m]"`` -> ``xE``), never by position.

A Monte Carlo folder (written by :func:`tiltquad.montecarlo.montecarlo`) is recognised by its
``manifest.json`` whose ``"format"`` starts with ``tiltquad.MonteCarlo/``; :func:`load_montecarlo`
reads its ``summary.json`` and, when present and pyarrow is importable, ``results.parquet``
(the per-sample table). :func:`load_folder` reads either kind.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from ..state import INPUT_NAMES, STATE_NAMES

__all__ = ["Table", "Run", "MonteCarloRun", "load_run", "load_montecarlo", "load_folder", "is_montecarlo_dir",
           "read_csv", "split_header"]

TRAJECTORY = "trajectory.csv"
SUMMARY = "summary.json"
LINEAR = "linear.json"
ANALYSIS = "analysis.json"
LQR = "lqr.json"
LINEAR_VS_NONLINEAR = "linear_vs_nonlinear.csv"
MC_MANIFEST = "manifest.json"
MC_RESULTS = "results.parquet"
MC_FORMAT_PREFIX = "tiltquad.MonteCarlo/"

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


def read_csv(path: str | Path) -> Table:
    """Read a numeric CSV with a header row, columns keyed by name (units stripped).

    Raises
    ------
    InputError
        If the file cannot be read, has no header, repeats a column name, or a cell is not a
        number; the message names the file (and the line).
    """
    path = Path(path)
    try:
        text = path.read_text("utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    rows = csv.reader(io.StringIO(text))
    try:
        header = next(rows)
    except StopIteration:
        raise InputError(f"{path}: empty file, expected a header row") from None
    names, units = zip(*(split_header(c) for c in header)) if header else ((), ())
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputError(f"{path}: column {dup!r} appears twice")
    data = []
    for lineno, row in enumerate(rows, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(names):
            raise InputError(f"{path}, line {lineno}: {len(row)} cells, header has {len(names)}")
        try:
            data.append([float(c) for c in row])
        except ValueError:
            raise InputError(f"{path}, line {lineno}: a cell is not a number") from None
    arr = np.array(data, dtype=np.float64).reshape(len(data), len(names))
    cols = {n: arr[:, k].copy() for k, n in enumerate(names)}
    for a in cols.values():
        a.setflags(write=False)
    return Table(columns=MappingProxyType(cols), units=MappingProxyType(dict(zip(names, units))), path=path)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text("utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None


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
    """

    path: Path
    trajectory: Table
    summary: Mapping[str, Any] = field(default_factory=dict)
    linear: Mapping[str, Any] | None = None
    analysis: Mapping[str, Any] | None = None
    lqr: Mapping[str, Any] | None = None
    linear_vs_nonlinear: Table | None = None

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
        return [{"time": finite_or_none(e.get("time")), "kind": str(e.get("kind", "")),
                 "message": str(e.get("message", ""))} for e in ev if isinstance(e, Mapping)]


def load_run(path: str | Path) -> Run:
    """Read a simulation folder (see the module docstring).

    Raises
    ------
    InputError
        If the folder or its ``trajectory.csv`` is missing, the trajectory has no ``t`` column,
        or a file present is malformed.
    """
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{path}: not a folder (expected the output folder of `tiltquad simulate`)")
    if not (path / TRAJECTORY).is_file():
        raise InputError(f"{path}: no {TRAJECTORY} (expected the output folder of `tiltquad simulate`)")
    traj = read_csv(path / TRAJECTORY)
    if "t" not in traj:
        raise InputError(f"{path / TRAJECTORY}: no time column 't [s]'")
    if traj.n_rows == 0:
        raise InputError(f"{path / TRAJECTORY}: no samples")
    t = traj["t"]
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0)):
        raise InputError(f"{path / TRAJECTORY}: time column is not finite and non-decreasing")

    def opt_json(name):
        p = path / name
        if not p.is_file():
            return None
        d = _read_json(p)
        if not isinstance(d, dict):
            raise InputError(f"{p}: expected a JSON object")
        return MappingProxyType(d)

    summary = opt_json(SUMMARY) or MappingProxyType({})
    lvn = read_csv(path / LINEAR_VS_NONLINEAR) if (path / LINEAR_VS_NONLINEAR).is_file() else None
    if lvn is not None and "t" not in lvn:
        raise InputError(f"{path / LINEAR_VS_NONLINEAR}: no time column 't [s]'")
    return Run(path=path, trajectory=traj, summary=summary, linear=opt_json(LINEAR),
               analysis=opt_json(ANALYSIS), lqr=opt_json(LQR), linear_vs_nonlinear=lvn)


def finite_or_none(v) -> float | None:
    """A JSON number as float, ``None`` for null/non-numbers/non-finite."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    v = float(v)
    return v if math.isfinite(v) else None


# ------------------------------------------------------------------------------ Monte Carlo folders
def is_montecarlo_dir(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding a Monte Carlo ``manifest.json`` (its ``"format"`` is
    ``tiltquad.MonteCarlo/...``). Never raises: an unreadable manifest is ``False``."""
    p = Path(path) / MC_MANIFEST
    if not p.is_file():
        return False
    try:
        fmt = json.loads(p.read_text("utf-8")).get("format")
    except (OSError, ValueError, AttributeError):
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
        ``results.parquet``'s columns by name; ``None`` when the file is absent or pyarrow is not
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
    if not is_montecarlo_dir(path):
        raise InputError(f"{path}: no Monte Carlo {MC_MANIFEST} (format {MC_FORMAT_PREFIX}...)")
    manifest = _read_json(path / MC_MANIFEST)
    if not (path / SUMMARY).is_file():
        raise InputError(f"{path}: no {SUMMARY}; the Monte Carlo run has not finished (resume it)")
    summary = _read_json(path / SUMMARY)
    if not isinstance(summary, dict):
        raise InputError(f"{path / SUMMARY}: expected a JSON object")
    results, note = None, None
    rp = path / MC_RESULTS
    if not rp.is_file():
        note = f"no {MC_RESULTS}"
    else:
        try:
            import pyarrow.parquet as pq
        except ImportError:
            note = f"{MC_RESULTS} not read: pyarrow is not installed"
        else:
            try:
                table = pq.read_table(rp)
            except Exception as exc:  # noqa: BLE001 - any reader failure is a malformed file
                raise InputError(f"{rp}: cannot read ({exc})") from None
            results = {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}
    plots = tuple(sorted((path / "plots").glob("*.png"))) if (path / "plots").is_dir() else ()
    return MonteCarloRun(path=path, manifest=MappingProxyType(manifest), summary=MappingProxyType(summary),
                         results=None if results is None else MappingProxyType(results), results_note=note,
                         plots=plots)


def load_folder(path: str | Path) -> Run | MonteCarloRun:
    """:func:`load_montecarlo` for a Monte Carlo folder, else :func:`load_run`."""
    return load_montecarlo(path) if is_montecarlo_dir(path) else load_run(path)
