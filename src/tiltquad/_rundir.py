"""Run folders: what kind of tiltquad run a folder holds, and replacing one atomically.

Every run folder carries a marker file ``tiltquad-run.json`` (``{"kind": "simulate" |
"montecarlo" | "robustness" | "envelope", "tiltquad": VERSION}``). A writer calls :func:`check_target` before it computes
anything: a folder that exists, is not empty and is not a run of the same kind is refused with one
line unless ``force`` is given, so a user's own files (or another kind of run) are never
overwritten; nor is a run whose folder has gained entries its run did not write (a staged run's
marker lists them: another run or a report put inside it). :func:`staged_folder` writes a whole run
into a temporary sibling and swaps it into place at the end, so a reader sees either the old run or the new one, never a mixture, and no stale
file of an earlier run survives; a run killed mid-write leaves the old folder untouched.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from ._io import atomic_write_text, umask
from ._version import __version__
from .errors import InputError

__all__ = ["MARKER", "KINDS", "run_kind", "check_target", "write_marker", "staged_folder"]

MARKER = "tiltquad-run.json"
KINDS = ("simulate", "montecarlo", "robustness", "envelope")
_MARKER_MAX_BYTES = 4096


def _marker(folder: str | os.PathLike) -> dict | None:
    """The marker's content, or None (not a regular file, too large, not a JSON object of a known kind)."""
    path = Path(folder) / MARKER
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > _MARKER_MAX_BYTES:
            return None
        data = json.loads(path.read_text("utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("kind") in KINDS else None


def run_kind(folder: str | os.PathLike) -> str | None:
    """The kind of tiltquad run in ``folder`` (one of :data:`KINDS`), or ``None``.

    Only the marker counts; a marker that is not a regular file, is too large or does not hold a
    known kind means "not a tiltquad run"."""
    data = _marker(folder)
    return None if data is None else data["kind"]


def _foreign(folder: Path, marker: dict) -> list[str]:
    """Entries of a run folder its run did not write: the names beside the ones its ``marker``
    lists (a staged run lists what it wrote; a marker without the list, e.g. a Monte Carlo run's,
    which grows in place, lists nothing and nothing counts as foreign)."""
    entries = marker.get("entries")
    if not isinstance(entries, list):
        return []
    return sorted(set(os.listdir(folder)) - set(map(str, entries)) - {MARKER})


def check_target(folder: str | os.PathLike, kind: str, *, force: bool = False, option: str = "-o",
                 legacy: Callable[[Path], bool] | None = None) -> Path:
    """Refuse ``folder`` unless it is absent, empty, a run of ``kind``, or ``force`` is true; and
    always the current folder or one above it (replacing it would pull the folder from under the
    process: the rename fails, or relative paths go astray).

    ``legacy(folder)``: whether a folder with no marker is an older run of ``kind``, from before
    markers (e.g. only the files such a run writes, its main file among them and of its kind).

    Raises :class:`~tiltquad.errors.InputError` naming the folder and what is in it."""
    if kind not in KINDS:
        raise InputError(f"run kind {kind!r}: expected one of {', '.join(KINDS)}")
    if not str(folder).strip():
        raise InputError(f"{option} {str(folder)!r}: an empty path; give a folder")
    folder = Path(folder)
    if folder.is_symlink():
        raise InputError(f"{option} {str(folder)!r}: is a symbolic link; give the real folder")
    here = Path.cwd().resolve()
    there = folder.resolve()
    if there == here or there in here.parents:
        raise InputError(f"{option} {str(folder)!r}: is the current folder or holds it; give a folder below it "
                         "(a run replaces its folder whole)")
    if not folder.exists():
        return folder
    if not folder.is_dir():
        raise InputError(f"{option} {str(folder)!r}: exists and is not a folder")
    if force:
        return folder
    marker = _marker(folder)
    found = None if marker is None else marker["kind"]
    if found == kind:
        foreign = _foreign(folder, marker)
        if foreign:  # replacing the run would delete them
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            raise InputError(f"{option} {str(folder)!r}: the {kind} run there also holds {foreign[0]!r}{more}, "
                             "which it did not write; move it out, choose another folder or pass --force")
        return folder
    if found is None and legacy is not None and legacy(folder):
        return folder
    if found is not None:
        raise InputError(f"{option} {str(folder)!r}: holds a tiltquad {found} run, not a {kind} run; "
                         "choose another folder or pass --force to replace it")
    if any(folder.iterdir()):
        raise InputError(f"{option} {str(folder)!r}: is not empty and is not a tiltquad {kind} run; "
                         "choose another folder or pass --force to replace it")
    return folder


def write_marker(folder: str | os.PathLike, kind: str, entries: list[str] | None = None) -> Path:
    """Write the marker of a ``kind`` run into ``folder`` (atomically); ``entries``: the names the
    run wrote there (what :func:`check_target` may replace), left out when they would not fit."""
    data = {"kind": kind, "tiltquad": __version__}
    if entries is not None and len(json.dumps(sorted(entries))) < _MARKER_MAX_BYTES // 2:
        data["entries"] = sorted(entries)
    return atomic_write_text(Path(folder) / MARKER, json.dumps(data) + "\n")


@contextlib.contextmanager
def staged_folder(folder: str | os.PathLike, kind: str) -> Iterator[Path]:
    """Yield a temporary sibling of ``folder`` to write a whole ``kind`` run into; on success the
    marker is written last and the sibling replaces ``folder`` (the old one is removed); on any
    error the sibling is removed and ``folder`` is left as it was.

    The caller checks the target with :func:`check_target` first."""
    folder = Path(folder).absolute()  # renames that do not depend on the current folder
    parent = folder.parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=parent))
    try:
        yield tmp
        write_marker(tmp, kind, os.listdir(tmp))
        os.chmod(tmp, 0o777 & ~umask())  # mkdtemp makes 0700; give the folder the usual mode
        if folder.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".old", dir=parent))
            try:
                os.rename(folder, trash / "old")
            except BaseException:
                os.rmdir(trash)  # nothing went into it (a read-only folder, say)
                raise
            try:
                os.rename(tmp, folder)
            except BaseException:
                os.rename(trash / "old", folder)  # the old run back in its place
                os.rmdir(trash)
                raise
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.rename(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

