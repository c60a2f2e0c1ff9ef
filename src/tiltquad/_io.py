"""Small file helpers shared by every writer: nothing is ever left half-written."""

from __future__ import annotations

import json
import os
import stat
import tempfile
import tomllib
from pathlib import Path

from .errors import InputError


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename, so a
    reader never sees a half-written file and an existing file survives a failed write."""
    if not isinstance(path, (str, os.PathLike)) or not str(path):
        raise InputError(f"path = {path!r:.80}: must be a file name (str or path)")
    path = Path(path)
    if path.is_dir():  # the rename would fail with EISDIR after the data is written
        raise InputError(f"{path}: is a folder; give a file name to write")
    path.parent.mkdir(parents=True, exist_ok=True)  # its error names the folder at fault
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:  # name the file asked for, not the temporary one
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    try:
        os.fchmod(fd, 0o666 & ~umask())  # mkstemp makes 0600; give the file the usual mode
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    return path


def umask() -> int:
    """The process's current umask, read without changing it (``/proc/self/status``: setting it
    to 0 and back would let a file another thread creates meanwhile be world-writable); where
    that file has no ``Umask:`` line (not Linux), set and restored."""
    try:
        with open("/proc/self/status", "rb") as fh:
            for line in fh:
                if line.startswith(b"Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write_bytes` for UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


#: Largest TOML file :func:`read_toml` reads, bytes (1 MiB; a vehicle file is about 1 KB).
TOML_MAX_BYTES = 1 << 20


def parse_toml(text: str, source: str, error: type[Exception]) -> dict:
    """Parse TOML text; a syntax error raises ``error`` with one line naming ``source``."""
    try:
        return tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise error(f"{source}: not valid TOML ({(str(exc).splitlines() or ['?'])[0][:200]})") from None
    except RecursionError:
        raise error(f"{source}: not valid TOML (arrays or tables nested too deeply)") from None


def read_toml(path: str | os.PathLike, what: str, error: type[Exception]) -> dict:
    """Read and parse a TOML file; an unreadable or invalid file raises ``error`` in one line that
    names the file (``what`` says which kind of file, e.g. "parameter file").

    The file must be a regular file (not a folder, FIFO, socket or device) of at most
    :data:`TOML_MAX_BYTES` bytes, encoded in UTF-8.
    """
    path = Path(path)
    return parse_toml(read_text(path, what, error), str(path), error)


def read_text(path: str | os.PathLike, what: str, error: type[Exception], *, limit: int = TOML_MAX_BYTES,
              follow_symlinks: bool = True) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes; anything else (missing,
    unreadable, a folder, FIFO or device, too large, not UTF-8, a symbolic link when
    ``follow_symlinks`` is false) raises ``error`` in one line naming the file. Use this, not
    ``Path.read_text``, for any file a user hands over."""
    path = Path(path)
    data = read_bytes(path, what, error, limit=limit, follow_symlinks=follow_symlinks)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: cannot read {what} (not UTF-8 text: byte 0x{data[exc.start]:02x} "
                    f"at offset {exc.start})") from None


def read_bytes(path: str | os.PathLike, what: str, error: type[Exception], *, limit: int,
               follow_symlinks: bool = True) -> bytes:
    """The bytes of the regular file ``path`` (at most ``limit``), else ``error`` in one line
    ``"<path>: cannot read <what> (<why>)"``.

    The path is checked before opening (so a FIFO or a device is never opened) and the opened
    file again (so a file swapped in between is caught); O_NONBLOCK keeps even that from
    blocking, and at most ``limit + 1`` bytes are read, so a file growing meanwhile cannot
    exhaust memory. With ``follow_symlinks=False`` a symbolic link is refused, also one swapped
    in after the check (O_NOFOLLOW).
    """
    path = Path(path)

    def refuse(why: str) -> Exception:
        return error(f"{path}: cannot read {what} ({why})")

    def check(st: os.stat_result) -> None:
        if stat.S_ISLNK(st.st_mode):
            raise refuse("a symbolic link; only regular files are read")
        if not stat.S_ISREG(st.st_mode):
            raise refuse(f"not a regular file: {_kind(st.st_mode)}")
        if st.st_size > limit:
            raise refuse(f"{st.st_size} bytes; the limit is {limit}")

    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    if not follow_symlinks:
        flags |= getattr(os, "O_NOFOLLOW", 0)
    try:
        check(os.stat(path, follow_symlinks=follow_symlinks))
        fd = os.open(path, flags)
    except OSError as exc:
        raise refuse(exc.strerror or str(exc)) from None
    try:
        check(os.fstat(fd))
        chunks, n = [], 0
        while n <= limit:
            chunk = os.read(fd, limit + 1 - n)
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
    except OSError as exc:
        raise refuse(exc.strerror or str(exc)) from None
    finally:
        os.close(fd)
    if n > limit:
        raise refuse(f"more than {limit} bytes")
    return b"".join(chunks)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "a special file"


def _json_int(text: str) -> int:
    value = int(text)  # more than 4300 digits: ValueError
    try:
        float(value)
    except OverflowError:
        raise ValueError(f"integer of {len(text.lstrip('-'))} digits is beyond the float range") from None
    return value


def loads_json(text: str | bytes):
    """``json.loads`` for untrusted text: an integer beyond the float range (10**400) is a
    ``ValueError`` here, as a malformed number is, instead of an OverflowError wherever it is used."""
    return json.loads(text, parse_int=_json_int)


def parquet_problem(meta, max_cells: int, text_bytes_per_row: int = 64, read=None) -> str:
    """``""`` if a parquet file's metadata (``pyarrow.parquet.FileMetaData``) is consistent and
    within bounds, else the problem in a few words: its row groups must add up to the rows its
    footer states, no column chunk may state more values than its group's rows, the cells
    (rows x columns, as the groups hold them) at most ``max_cells``, and the columns to be decoded
    (``read``: their names; None: all) at most 8 bytes a cell plus ``text_bytes_per_row`` a row
    once decompressed. A reader decodes what the row groups hold, whatever the footer says: a
    1.2 MB file whose footer stated 1,000 rows of 300 million took 7.7 GB."""
    groups = [meta.row_group(i) for i in range(meta.num_row_groups)]
    rows = sum(g.num_rows for g in groups)
    if rows != meta.num_rows:
        return f"its row groups hold {rows} rows, its footer says {meta.num_rows}"
    cells = rows * meta.num_columns
    if cells > max_cells:
        return f"{rows} rows x {meta.num_columns} columns, more than {max_cells} cells"
    size, decoded = 0, 0
    for i, g in enumerate(groups):
        for j in range(g.num_columns):
            col = g.column(j)
            if col.num_values > g.num_rows:
                return f"row group {i} column {j} states {col.num_values} values in {g.num_rows} rows"
            if read is None or col.path_in_schema in read:
                size += col.total_uncompressed_size
                decoded += g.num_rows
    if size > (8 + text_bytes_per_row) * decoded + (1 << 20):
        return f"{size} bytes once decompressed, more than its {decoded} cells to read hold"
    return ""
