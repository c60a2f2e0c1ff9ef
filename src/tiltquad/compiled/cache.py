"""The private, verified disk cache of compiled artefacts (C libraries, generated Python).

Trusted only as far as it is private (DESIGN.md §7): :func:`private_cache` returns a folder that
is a real directory (not a symbolic link) owned by the user, not writable by group or others,
below folders that only the user or root can change (a world-writable parent must be sticky, as
``/tmp`` is); it creates folders with mode 0700. A refused folder (also one named by
``TILTQUAD_CACHE``) falls back, with a warning, to ``$TMPDIR/tiltquad-cache-<uid>`` if that
passes the same checks, else to a fresh :func:`tempfile.mkdtemp` folder (removed when the process
exits).

Every artefact's SHA-256 is recorded when it is written (:func:`write_digests`); it is used only
from bytes read once and matched against that digest (:func:`read_verified`). An entry is built
in a temporary sibling folder and renamed into place (:func:`build_entry`), so concurrent
processes never see a partial one; a build that fails leaves a ``failed.txt`` that later processes
read instead of building again.

Environment: ``TILTQUAD_CACHE`` (default ``$XDG_CACHE_HOME/tiltquad``, else ``~/.cache/tiltquad``).
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import re
import shutil
import stat
import subprocess
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

from .._io import atomic_write_text

__all__ = [
    "CacheIntegrityError", "cache_dir", "private_cache", "read_regular", "read_verified", "sha256",
    "recorded_digest", "write_digests", "digest_of", "build_entry", "discard", "DIGESTS", "FAILED",
    "MAX_CACHED_BYTES",
]

#: ``{"sha256": {file name: hex digest}}`` of an entry's files, written before it is published.
DIGESTS = "sha256.json"
#: Present in an entry whose build failed: the compiler's message.
FAILED = "failed.txt"


def cache_dir() -> Path:
    """Folder of compiled kernels: ``$TILTQUAD_CACHE``, else ``$XDG_CACHE_HOME/tiltquad``, else
    ``~/.cache/tiltquad``."""
    env = os.environ.get("TILTQUAD_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "tiltquad"


class CacheIntegrityError(OSError):
    """A cached artefact whose bytes do not match their recorded SHA-256 (or have none)."""


def _uid() -> int | None:
    return os.getuid() if hasattr(os, "getuid") else None


def _unsafe_chain(folder: Path) -> str | None:
    """Why ``folder`` or one of its parents lets another user replace what lies below it (None if
    none does): each folder on the way must be owned by root or the user and, if writable by
    group or others, sticky. The path is walked part by part, each part inspected itself (never
    through a link) and every symbolic link on the way followed by hand: a link must be owned by
    root or the user too (another user's link in a sticky folder is theirs to swap after this
    check), and the path it leads to is walked the same way (a link reached through a link too)."""
    uid = _uid()
    if uid is None:  # pragma: no cover  (no POSIX ownership to check)
        return None
    parts = Path(os.path.abspath(folder)).parts
    todo, cur = list(parts[1:]), parts[0]  # the parts still to walk, below the folder cur
    links = 0
    why, _ = _unsafe_part(Path(cur), uid)
    while todo and not why:
        part = todo.pop(0)
        if part in ("", "."):
            continue
        if part == "..":
            cur = os.path.dirname(cur) or cur
            continue
        p = Path(cur) / part
        why, link = _unsafe_part(p, uid)
        if why or not link:
            cur = str(p)
            continue
        links += 1
        if links > 40:
            return f"{p}: too many symbolic links"
        target = Path(os.readlink(p))
        if target.is_absolute():
            cur = target.anchor
            why, _ = _unsafe_part(Path(cur), uid)
        todo = list(target.parts[1:] if target.is_absolute() else target.parts) + todo
    return why


def _unsafe_part(p: Path, uid: int) -> tuple[str | None, bool]:
    """``(why p lets others replace what lies below it, or None; whether p is a symbolic link)``,
    ``p`` inspected itself: owned by root or the user, and a folder (not a link, whose mode means
    nothing) not writable by group or others unless sticky."""
    try:
        st = os.lstat(p)
    except OSError as exc:
        return f"{p} cannot be inspected ({exc.strerror or exc})", False
    link = stat.S_ISLNK(st.st_mode)
    if st.st_uid not in (0, uid):
        return f"{p} is {'a symbolic link ' if link else ''}owned by uid {st.st_uid}", link
    if not link and st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
        return f"{p} is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})", link
    return None, link


def _unsafe_folder(folder: Path) -> str | None:
    """Why ``folder`` is not a private cache folder, or None if it is one."""
    try:
        st = os.lstat(folder)
    except OSError as exc:
        return f"cannot be inspected ({exc.strerror or exc})"
    uid = _uid()
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a directory"
    if uid is not None and st.st_uid != uid:
        return f"is owned by uid {st.st_uid}, not {uid}"
    if uid is not None and st.st_mode & 0o022:
        return f"is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})"
    why = _unsafe_chain(folder.parent)
    if why:
        return f"lies below a folder others can change: {why}"
    if not os.access(folder, os.W_OK | os.X_OK):
        return "is not writable"
    return None


def _claim(folder: Path) -> str | None:
    """Create ``folder`` (mode 0700) if missing; None if it is then a private cache folder, else why not."""
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        try:
            folder.mkdir(mode=0o700)
            os.chmod(folder, 0o700)  # what mkdir made is 0700 minus the umask
        except FileExistsError:
            pass
    except OSError:
        return "is not writable"
    return _unsafe_folder(folder)


_private: dict = {}
_private_lock = threading.Lock()


def private_cache(root: str | os.PathLike | None = None) -> Path:
    """The private cache folder to use for ``root`` (default :func:`cache_dir`).

    ``root`` itself where it is (or can be created as) a private folder (see the module notes),
    else ``$TMPDIR/tiltquad-cache-<uid>`` if that is private, else a new folder from
    :func:`tempfile.mkdtemp`; each fallback warns once per process. Raises OSError where the
    temporary folder itself is not safe (then nothing is cached).
    """
    root = Path(root).expanduser() if root is not None else cache_dir()
    tmpdir = Path(tempfile.gettempdir())
    memo = (str(root), str(tmpdir))
    with _private_lock:
        known = _private.get(memo)
        if known is not None and _unsafe_folder(known) is None:
            return known
        why = _claim(root)
        if why is None:
            _private[memo] = root
            return root
        why = why if why == "is not writable" else f"is refused: it {why}"
        unsafe_tmp = _unsafe_chain(tmpdir)
        if unsafe_tmp:
            raise OSError(f"no private cache folder: {root} {why}, and the temporary folder is not "
                          f"safe ({unsafe_tmp})")
        fixed = tmpdir / f"tiltquad-cache-{_uid() if _uid() is not None else 'user'}"
        fixed_why = _claim(fixed)
        if fixed_why is None:
            folder, note = fixed, ""
        else:
            folder = Path(tempfile.mkdtemp(prefix=f"{fixed.name}-", dir=tmpdir))
            atexit.register(_remove_own, folder, os.getpid())  # this process's own: not left behind
            note = f" ({fixed} is refused: it {fixed_why})"
        warnings.warn(f"tiltquad.compiled: cache folder {root} {why}; using {folder}{note}", RuntimeWarning,
                      stacklevel=4)
        _private[memo] = folder
        return folder


def _remove_own(folder: Path, pid: int) -> None:
    """Remove ``folder`` at exit in the process that made it (a forked child inherits the exit
    hook, and the folder is its parent's, still in use)."""
    if os.getpid() == pid:
        shutil.rmtree(folder, ignore_errors=True)


#: Largest cached file read (the kernel library is ~0.3 MB).
MAX_CACHED_BYTES = 64 << 20


def read_regular(path: Path, limit: int = MAX_CACHED_BYTES) -> bytes:
    """The bytes of ``path`` if it is a regular file (not followed through a symbolic link) of at
    most ``limit`` bytes; OSError otherwise."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    fd = os.open(path, flags)
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise OSError(f"{path} is not a regular file")
        if st.st_size > limit:
            raise OSError(f"{path} is larger than {limit} bytes")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise OSError(f"{path} is larger than {limit} bytes")
    return data


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


_HEX64 = re.compile(r"[0-9a-f]{64}")


def read_verified(path: Path, digest: str | None) -> bytes:
    """The bytes of ``path`` if their SHA-256 is ``digest``; :class:`CacheIntegrityError` if not."""
    if not isinstance(digest, str) or not _HEX64.fullmatch(digest):
        raise CacheIntegrityError(f"{path} has no recorded SHA-256")
    data = read_regular(path)
    if sha256(data) != digest:
        raise CacheIntegrityError(f"{path} does not match its recorded SHA-256")
    return data


def recorded_digest(folder: Path, name: str) -> str | None:
    """The SHA-256 that ``folder``'s ``sha256.json`` records for ``name`` (None if none)."""
    try:
        doc = json.loads(read_regular(folder / DIGESTS, 1 << 16))
    except (OSError, ValueError):
        return None
    table = doc.get("sha256") if isinstance(doc, dict) else None
    return table.get(name) if isinstance(table, dict) else None


def write_digests(folder: Path, names: Iterable[str]) -> None:
    """Record the SHA-256 of ``folder``'s files ``names`` in its ``sha256.json`` (atomically)."""
    digests = {name: sha256(read_regular(folder / name)) for name in names}
    atomic_write_text(folder / DIGESTS, json.dumps({"sha256": digests}, indent=1))


def digest_of(paths: Iterable[Path], *extra: str) -> str:
    """SHA-256 (hex) of the names and bytes of ``paths`` and the strings ``extra``: the identity of
    what a generated artefact is a function of."""
    h = hashlib.sha256()
    for path in paths:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    for part in extra:
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def discard(root: Path, key: str) -> None:
    """Move the entry ``root/key`` aside and delete it (a broken entry: altered, truncated by a
    crash, a foreign file); nothing if that fails."""
    trash = root / f".broken-{key}-{os.getpid()}-{time.monotonic_ns()}"
    try:
        os.rename(root / key, trash)
        shutil.rmtree(trash, ignore_errors=True)
    except OSError:
        pass


def build_entry(root: Path, key: str, build: Callable[[Path], float], *, product: str) -> tuple[Path, float]:
    """Build the entry ``root/key`` atomically; returns ``(folder, seconds)``.

    ``build(tmp)`` writes the entry's files into a fresh private folder beside it and returns the
    seconds it took; the folder is then renamed into place (atomic publish; if another process won
    the race, its entry is kept). A build that raises leaves ``failed.txt`` with its message in
    the entry, so later processes skip it at once, and raises RuntimeError. An entry that already
    failed raises RuntimeError with the recorded message.
    """
    final = root / key
    if (final / FAILED).exists():
        raise RuntimeError((final / FAILED).read_text(encoding="utf-8", errors="replace"))
    tmp = Path(tempfile.mkdtemp(prefix=f".build-{key}-", dir=root))
    try:
        try:
            seconds = build(tmp)
        except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
            # Remember the failure so later processes skip this build at once.
            (tmp / FAILED).write_text(str(exc), encoding="utf-8")
            try:
                os.rename(tmp, final)
            except OSError:
                pass
            raise RuntimeError(str(exc)) from None
        try:
            os.rename(tmp, final)        # atomic publish; fails if another process won
        except OSError:
            if not (final / product).exists():
                raise
        return final, seconds
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
