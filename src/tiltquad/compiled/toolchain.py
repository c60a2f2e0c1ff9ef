"""The C toolchain: which compiler, which flags, which CPU, and one compiler run.

:func:`find_compiler` finds ``$CC`` (else ``cc``, ``gcc``, ``clang``) with its ``--version``
text; :func:`variants` lists the builds to try, best first (:class:`Variant`: sin/cos choice,
flags, block size); :func:`compile_library` runs the compiler once and returns gcc's
vectorisation report; :func:`cpu_id` names the CPU a ``-march=native`` build is for. The flags'
measured reasons: ``docs/performance.md``.
"""

from __future__ import annotations

import functools
import platform
import re
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from .c_model import Trig
from .c_source import BLOCK

__all__ = ["COMPILE_FLAGS", "Compiler", "Variant", "variants", "find_compiler", "is_gcc", "link_flags",
           "cpu_id", "compile_library", "compile_count"]

#: Flags for gcc/clang on x86-64. ``-mprefer-vector-width=512``: gcc 12 defaults to 256-bit
#: vectors on this class of CPU (30 % slower here). No ``-ffast-math`` (``docs/performance.md``).
COMPILE_FLAGS: tuple[str, ...] = (
    "-O3", "-march=native", "-mprefer-vector-width=512", "-fopenmp", "-fno-math-errno",
    "-fno-trapping-math", "-fPIC", "-shared", "-std=gnu11",
)

#: ``(command, version text)`` of a C compiler.
Compiler = tuple[tuple[str, ...], str]

_compile_count = 0
_lock = threading.Lock()


def compile_count() -> int:
    """How many times this process has run the C compiler for a kernel (for tests)."""
    return _compile_count


@functools.lru_cache(maxsize=None)
def find_compiler(cc: str | None) -> Compiler | None:
    """``(command, version text)`` of the C compiler, or None where none runs."""
    import shlex

    candidates = [shlex.split(cc)] if cc else [["cc"], ["gcc"], ["clang"]]
    for cmd in candidates:
        if not cmd or shutil.which(cmd[0]) is None:
            continue
        try:
            res = subprocess.run([*cmd, "--version"], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            continue
        if res.returncode == 0:
            return tuple(cmd), res.stdout.strip()
    return None


def is_gcc(version: str) -> bool:
    return "clang" not in version.lower() and ("gcc" in version.lower() or "Free Software Foundation" in version)


@dataclass(frozen=True)
class Variant:
    """One way of building the library: generator options and compiler flags."""

    trig: Trig
    flags: tuple[str, ...]
    block: int = BLOCK
    pre_per_step: bool = False
    extra: str = ""


def variants(flags: tuple[str, ...] | None, trig: Trig | None) -> list[Variant]:
    """The builds to try, best first; the first that compiles and loads is used."""
    native_x86 = COMPILE_FLAGS
    native = tuple(f for f in COMPILE_FLAGS if not f.startswith("-mprefer"))
    portable = ("-O3", "-fPIC", "-shared", "-std=gnu11", "-fno-math-errno")
    if flags is not None:
        chain = [(t, tuple(flags)) for t in (Trig.INLINE, Trig.LIBM)]
    else:
        chain = [
            (Trig.INLINE, native_x86),              # x86-64 with FMA (AVX2 or AVX-512)
            (Trig.INLINE, native),                  # other CPUs with FMA (aarch64, ...)
            (Trig.LIBM, portable + ("-fopenmp",)),  # no FMA: libm sin/cos, scalar
            (Trig.LIBM, portable),                  # no OpenMP either
        ]
    if trig is not None:
        chain = [(trig, f) for f in dict.fromkeys(f for _, f in chain)]
    return [Variant(t, f) for t, f in chain]


def link_flags() -> list[str]:
    # -z defs: an unresolved symbol (no libmvec, no libgomp) fails the build, not the load.
    return ["-Wl,-z,defs", "-lm"] if sys.platform.startswith("linux") else ["-lm"]


@functools.lru_cache(maxsize=None)
def cpu_id() -> str:
    """The CPU's model and feature flags: ``-march=native`` code must not be reused on another
    CPU sharing the cache folder (a network home, a container image)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            text = fh.read(1 << 16)
    except OSError:
        return platform.processor()
    keep = []
    for key in ("model name", "flags", "Features", "CPU implementer", "CPU part"):
        m = re.search(rf"^{key}\s*:\s*(.*)$", text, re.MULTILINE)
        if m:
            keep.append(m.group(1).strip())
    return "|".join(keep) or platform.processor()


def compile_library(compiler: Compiler, flags: tuple[str, ...], src: Path, lib: Path) -> tuple[float, list[str], str]:
    """Compile the C file ``src`` into the shared library ``lib``.

    Returns ``(seconds, command, report)``: the compiler's wall time, the command run and, for
    gcc, the lines of ``-fopt-info-vec-optimized`` (the loops it vectorised; clang has no such
    report) with ``src`` shown by its file name. Raises RuntimeError with the compiler's output
    where it fails.
    """
    global _compile_count
    report_flag = ["-fopt-info-vec-optimized"] if is_gcc(compiler[1]) else []
    cmd = [*compiler[0], *flags, *report_flag, "-o", str(lib), str(src), *link_flags()]
    with _lock:
        _compile_count += 1
    t1 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    seconds = time.perf_counter() - t1
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stderr.strip()[-3000:]}")
    report = "\n".join(ln.replace(str(src), src.name) for ln in res.stderr.splitlines() if "vectorized" in ln)
    return seconds, cmd, report
