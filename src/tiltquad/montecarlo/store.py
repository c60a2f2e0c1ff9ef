"""The output folder of a Monte Carlo run: Parquet chunks, the manifest, resume, the lock, the
final table files.

Output folder (``out_dir``)
    Checked before anything is created (:func:`tiltquad._rundir.check_target`): a folder that
    is not empty and not a Monte Carlo run (a user's own files, a ``simulate`` folder) is refused
    unless ``force=True`` (``--force``), which removes its contents when the run starts. Every
    input (options, uncertainty and its first samples, scenario, controller design, scheduler
    connection) is checked before the folder is touched, so a run that cannot start leaves
    nothing behind. The folder is updated in place, chunk by chunk, under an exclusive lock:
    the marker ``tiltquad-run.json`` (kind ``montecarlo``), ``manifest.json`` (atomic; the run:
    scenario, controller, n, seed, chunk size, step sizes, nominal vehicle, normalised uncertainty and its SHA-256, engine, tiltquad version, columns;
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
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import stat
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import _rundir
from .._io import atomic_write_bytes, atomic_write_text, parquet_problem
from ..errors import MonteCarloError, shown
from .stats import success_mask

if TYPE_CHECKING:
    from .campaign import Run

__all__ = ["Folder", "MonteCarloWarning", "FORMAT", "chunk_bytes", "read_manifest", "check_out", "assemble",
           "write_parquet", "write_csv"]


class MonteCarloWarning(UserWarning):
    """A damaged chunk of this run is being recomputed, the chunks were flown by different backends,
    or (:class:`~tiltquad.montecarlo.campaign.NoIntegralActionWarning`) the campaign will fail by design."""


#: The format of the manifest and of its "run" section.
FORMAT = "tiltquad.MonteCarlo/1"
_MANIFEST_MAX_BYTES = 64 << 20  # 20,000 chunk entries take ~4 MB
_META_KEY = b"tiltquad.montecarlo"


def _schema(columns: Sequence[str]):
    import pyarrow as pa

    types = {"sample": pa.int64(), "redraws": pa.int64(), "status": pa.string()}
    return pa.schema([(c, types.get(c, pa.float64())) for c in columns])


def chunk_bytes(cols: Mapping[str, np.ndarray], columns: Sequence[str], meta: Mapping[str, Any]) -> bytes:
    """One chunk as Parquet bytes (zstd): ``columns`` of ``cols`` in that order, ``meta`` (run key,
    chunk, sample range, backend) as JSON in the schema metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = _schema(columns).with_metadata({_META_KEY: json.dumps(meta, sort_keys=True).encode()})
    table = pa.Table.from_arrays([pa.array(np.asarray(cols[c]).tolist() if c == "status" else cols[c],
                                           type=schema.field(c).type) for c in columns], schema=schema)
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _chunk_name(c: int) -> str:
    return f"chunks/chunk-{c:06d}.parquet"


class Folder:
    """The manifest and chunks of one run in ``out``; all writes atomic."""

    def __init__(self, out: Path, run: Run, uncertainty_file: str | None) -> None:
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
        try:  # never through a link: it would create or lock a file outside the folder
            self._lock_fd = os.open(self.out / ".lock", os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666)
        except OSError as exc:
            raise MonteCarloError(f"{self.out / '.lock'}: cannot be opened as the folder's own lock file "
                                  f"({exc.strerror or type(exc).__name__}; a symbolic link?); choose another folder") from None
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
        doc = {"format": FORMAT, "run": self.run.to_dict(), "run_key": self.key,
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
        and the manifest. The caller has checked the folder with :func:`check_out`."""
        self._lock()
        if force:
            _clear(self.out, keep=".lock")
        chunk_dir = self.out / "chunks"
        if chunk_dir.is_symlink():  # the chunks would be read from, and written to, another folder
            raise MonteCarloError(f"{chunk_dir}: is a symbolic link; a Monte Carlo folder's chunks must be its own")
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
        doc = read_manifest(self.path)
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
                warnings.warn(f"{self.out / _chunk_name(c)}: {problem}; recomputing chunk {c}", MonteCarloWarning, stacklevel=5)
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
        if path.is_symlink() or not path.is_file():
            return "missing (or not a regular file)"
        # the footer first (whose run), then the checksum, and only then the data is decoded
        meta = _read_meta(path)
        if meta is not None and meta.get("run_key") != self.key:
            return "foreign: written by another run (run key differs)"
        if _sha256_file(path) != entry.get("sha256"):
            return "checksum mismatch (corrupt)"
        meta, table, why = _read_checked(path, self._max_cells(), self.run.columns())
        if why:
            return why
        return self._check_table(c, meta, table)

    def _max_cells(self) -> int:
        """The most cells a chunk of this run holds (its first chunk is the largest)."""
        start, stop = self.run.chunk_range(0)
        return (stop - start) * len(self.run.columns())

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
        if path.is_symlink() or not path.is_file():
            raise MonteCarloError(f"{path}: not a regular file in the output folder; not merged (remove it or choose "
                                  "another folder)")
        meta, table, why = _read_checked(path, self._max_cells(), self.run.columns())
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


def read_manifest(path: Path) -> dict[str, Any]:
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


def check_out(out: Path, force: bool) -> None:
    """Refuse an output folder that is not ours (:func:`tiltquad._rundir.check_target`), before
    anything is created. A folder that already holds Monte Carlo files (a ``manifest.json`` or
    chunk files) but no marker, from before markers or damaged, is left to the stricter checks of
    :meth:`Folder.open`: they refuse anything but this very run (and resuming it)."""
    if not force and _rundir.run_kind(out) is None and out.is_dir() and not out.is_symlink() \
            and (os.path.lexists(out / "manifest.json") or any((out / "chunks").glob("chunk-*.parquet"))):
        return
    _rundir.check_target(out, "montecarlo", force=force)


def _meta_of(schema) -> dict | None:
    raw = (schema.metadata or {}).get(_META_KEY)
    try:
        meta = json.loads(raw) if raw is not None else None
    except ValueError:
        return None
    return meta if isinstance(meta, dict) else None


def _read_meta(path: Path) -> dict | None:
    """The tiltquad metadata of a chunk file from its footer alone (no data decoded), or None."""
    import pyarrow.parquet as pq

    try:
        return _meta_of(pq.ParquetFile(path).schema_arrow)
    except Exception:  # noqa: BLE001 - pyarrow raises several types for damaged files
        return None


def _read_checked(path: Path, max_cells: int, columns: tuple[str, ...]):
    """(metadata dict or None, table or None, problem '' if readable); the data is decoded only
    once the footer is consistent, holds at most ``max_cells`` cells and has this run's
    ``columns`` (:func:`tiltquad._io.parquet_problem`: a 1.2 MB file had taken 2.7 GB before it
    was found foreign)."""
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(path)
        meta = _meta_of(pf.schema_arrow)
        if meta is None:
            return None, None, "no tiltquad metadata"
        if tuple(pf.schema_arrow.names) != tuple(columns):
            return meta, None, "foreign: its columns differ from this run's"
        problem = parquet_problem(pf.metadata, max_cells)
        if problem:
            return meta, None, f"unreadable ({problem})"
        table = pf.read()
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for damaged files
        return None, None, f"unreadable ({type(exc).__name__})"
    return meta, table, ""


def _short(v: Any) -> str:
    s = json.dumps(v, sort_keys=True) if not isinstance(v, str) else v
    return s if len(s) <= 60 else s[:57] + "..."


def assemble(run: Run, folder: Folder | None, memory: Mapping[int, bytes], tol: float):
    """The whole table (chunks in order, from the folder after checking their checksums, or from
    ``memory``) with its ``success`` column, and the sorted backends that flew it."""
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
                      MonteCarloWarning, stacklevel=4)
    table = pa.concat_tables(parts)
    ok = success_mask(table, tol)
    return table.append_column("success", pa.array(ok, type=pa.bool_())), sorted(backends)


def write_parquet(table, path: Path) -> Path:
    """``table`` as a Parquet file (zstd), written atomically."""
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return atomic_write_bytes(path, buf.getvalue())


def write_csv(table, path: Path) -> Path:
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
