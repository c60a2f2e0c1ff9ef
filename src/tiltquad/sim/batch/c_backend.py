"""The compiled backend of :func:`tiltquad.simulate_batch`: load the closed loop, run it through ctypes.

The library is the model kernel of :mod:`tiltquad.compiled` with the C of
:mod:`tiltquad.compiled.c_alloc_ctrl` (the allocation controller's step and its ``wls``) and of
:mod:`tiltquad.sim.batch.c_loop` appended, built for blocks of :data:`BATCH_BLOCK` vehicles and
loaded by :func:`tiltquad.compiled.loader.load_compiled` (same cache, digests and fallback).
:func:`run_c` passes a :class:`~tiltquad.sim.batch.problem.Problem` as one ``tqb_args`` struct and
returns the vehicle-major outputs ``(N, k)``.
"""

from __future__ import annotations

import ctypes
import dataclasses
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...compiled import c_alloc_ctrl
from ...compiled.cache import cache_dir
from ...compiled.kernel import Backend, Kernel
from ...compiled.loader import load_compiled, resolve_backend
from ...compiled.toolchain import variants as build_variants
from ..scenarios import SETTLE_BAND
from . import c_loop
from .problem import Problem

__all__ = ["BATCH_BLOCK", "BatchKernel", "load_batch_kernel", "run_c", "loads"]

#: Vehicles per SIMD block of the compiled closed loop (one AVX-512 vector of float64).
BATCH_BLOCK = 8


class _Args(ctypes.Structure):
    """Mirror of ``tqb_args`` in :mod:`tiltquad.sim.batch.c_loop`."""

    _L, _D, _I, _P = ctypes.c_long, ctypes.c_double, ctypes.c_int, ctypes.c_void_p
    _fields_ = [
        ("n", _L), ("n_steps", _L), ("m", _L), ("rec_every", _L), ("n_rec", _L),
        ("dt", _D), ("cdt", _D), ("band", _D),
        ("realistic", _I), ("ground", _I), ("nz", _I), ("n_holds", _I), ("os_mode", _I), ("nthreads", _I),
        ("int_idx", _P),
        ("x0", _P), ("x0k", _L), ("x0i", _L),
        ("prm", _P), ("pk", _L), ("pi", _L),
        ("act", _P), ("ak", _L), ("ai", _L),
        ("gain", _P), ("gk", _L), ("gi", _L),
        ("wc", _P), ("wck", _L), ("wci", _L),
        ("ref", _P), ("rs", _L), ("rk", _L), ("ri", _L),
        ("wt", _P), ("wts", _L),
        ("hold_k0", _P), ("hold_k1", _P), ("hold_sp", _P), ("os", _P),
        ("y_out", _P), ("z_out", _P), ("u_out", _P), ("met", _P),
        ("rec_x", _P), ("rec_uc", _P), ("rec_u", _P), ("rec_z", _P),
        ("nlaw", _I), ("gt", _P), ("gt_n", _L), ("gain2", _P), ("g2k", _L), ("g2i", _L), ("ksw", _P), ("kswi", _L),
        ("fs", _P), ("fsk", _L), ("fsi", _L), ("reft", _P), ("rt_n", _L), ("rsel", _P), ("rsk", _L), ("rsi", _L),
        ("snap", _P), ("snapi", _L), ("alloc", _I), ("jt", _P), ("jd", _P), ("jdk", _L), ("jdi", _L),
    ]


@dataclass(frozen=True)
class BatchKernel:
    """What :func:`load_batch_kernel` loaded.

    Attributes
    ----------
    backend : Backend
        ``c`` or ``numpy`` (the fallback).
    kernel : Kernel or None
        The compiled library (the model kernel plus the closed loop), its cache folder, source and
        ``meta.json`` (with gcc's vectorisation report); None for numpy.
    reason : str or None
        Why the fallback is used.
    compiled : bool
        True if this process ran the compiler for it.
    compile_seconds, load_seconds : float
        Generation + compilation (0 from the cache) and the whole load, s.
    """

    backend: Backend
    kernel: Kernel | None
    reason: str | None
    compiled: bool
    compile_seconds: float
    load_seconds: float


_loaded: dict = {}
_lock = threading.RLock()


def _variants() -> list:
    extra = c_alloc_ctrl.source() + c_loop.source()  # the allocation controller's step, then the loop
    return [dataclasses.replace(v, block=BATCH_BLOCK, extra=extra) for v in build_variants(None, None)]


def load_batch_kernel(*, backend: str | None = None, reload: bool = False,
                      on_compile: Callable[[str], None] | None = None) -> BatchKernel:
    """The compiled closed loop (the model kernel plus :mod:`tiltquad.sim.batch.c_loop`), from the
    cache, compiled now, or the numpy fallback; memoised per process.

    Parameters
    ----------
    backend : {"c", "numpy"}, optional
        As :func:`tiltquad.compiled.loader.load_kernel`: default ``$TILTQUAD_BACKEND`` or ``"c"``
        with the numpy fallback (and a :class:`RuntimeWarning`) where no compiler works; ``"c"``
        given explicitly raises instead.
    reload : bool
        Look at the cache again.
    on_compile : callable, optional
        Called with the kernel's name just before it has to be compiled (first use, ~8 s).
    """
    kind, explicit = resolve_backend(backend)
    root = cache_dir()
    memo = ("batch", kind, explicit, str(root), os.environ.get("CC"))
    with _lock:
        if memo in _loaded and not reload:
            return _loaded[memo]
        k = load_compiled(memo, _variants, backend=kind, explicit=explicit, root=root, bind=_bind, reload=True,
                          what="the batched C kernel", origin="tiltquad.sim.batch", stacklevel=3,
                          on_compile=on_compile)
        res = BatchKernel(k.backend, k if k.backend is Backend.C else None, k.reason, k.compiled,
                          k.compile_seconds, k.load_seconds)
        _loaded[memo] = res
        return res


def _bind(lib) -> None:
    lib.tqb_run.argtypes = [ctypes.POINTER(_Args)]
    lib.tqb_run.restype = None
    for name in ("tqb_max_z", "tqb_max_holds", "tqb_n_met"):
        getattr(lib, name).argtypes = []
        getattr(lib, name).restype = ctypes.c_int
    c_alloc_ctrl.bind(lib)
    lib.tqb_args_size.argtypes = []
    lib.tqb_args_size.restype = ctypes.c_long
    if lib.tqb_args_size() != ctypes.sizeof(_Args) or lib.tqb_n_met() != c_loop.NMET:
        raise OSError("batched kernel ABI mismatch (tqb_args or metrics layout)")


def _rows(a: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(C-contiguous array, component stride, vehicle stride) of ``(N|1, rows)`` data."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a, 1, (0 if a.shape[0] == 1 else a.shape[1])


def run_c(kern: Kernel, P: Problem):
    """Run the compiled closed loop on ``P``: ``(y (N, 20), z (N, n_z), u_cmd (N, 8), metrics, recorded)``."""
    n, nz = P.n, P.nz
    keep = []

    def ptr(a):
        keep.append(a)
        return a.ctypes.data

    args = _Args()
    args.n, args.n_steps, args.m = n, P.n_steps, P.m
    args.dt, args.cdt, args.band = P.dt, P.cdt, SETTLE_BAND
    args.realistic, args.ground, args.nz = (2 if P.full else int(P.realistic)), int(P.ground), nz
    args.n_holds, args.os_mode = P.hold_k.shape[0], P.os_mode
    args.nthreads = P.nthreads
    args.int_idx = ptr(np.ascontiguousarray(P.int_idx, dtype=np.int64)) if nz else None
    for name, a in (("x0", P.y0), ("prm", P.prm), ("act", P.act), ("gain", P.gain), ("wc", P.wc)):
        arr, ks, vs = _rows(a)
        short = {"x0": "x0", "prm": "p", "act": "a", "gain": "g", "wc": "wc"}[name]
        setattr(args, name, ptr(arr))
        setattr(args, short + "k", ks)
        setattr(args, short + "i", vs)
    args.nlaw = P.nlaw
    args.alloc = int(P.alloc)
    if P.gt is not None:
        args.gt, args.gt_n = ptr(np.ascontiguousarray(P.gt, dtype=np.float64)), P.gt.shape[0]
    if P.gain2 is not None:
        arr, args.g2k, args.g2i = _rows(P.gain2)
        args.gain2 = ptr(arr)
        arr, _, args.kswi = _rows(P.ksw)
        args.ksw = ptr(arr)
    if P.fs is not None:
        arr, args.fsk, args.fsi = _rows(P.fs)
        args.fs = ptr(arr)
    if P.reft is not None:
        args.reft, args.rt_n = ptr(np.ascontiguousarray(P.reft, dtype=np.float64)), P.reft.shape[1]
        arr, args.rsk, args.rsi = _rows(P.rsel)
        args.rsel = ptr(arr)
    if P.jt is not None:
        args.jt = ptr(P.jt)
        arr, args.jdk, args.jdi = _rows(P.jd)
        args.jd = ptr(arr)
    if P.snap is not None:
        arr, _, args.snapi = _rows(P.snap)
        args.snap = ptr(arr)
    ref = np.ascontiguousarray(P.ref, dtype=np.float64)
    args.ref = ptr(ref)
    args.rs = 0 if ref.shape[0] == 1 else ref.shape[1] * 20
    args.rk, args.ri = 1, (0 if ref.shape[1] == 1 else 20)
    if P.wt is not None:
        args.wt, args.wts = ptr(np.ascontiguousarray(P.wt, dtype=np.float64)), 9
    hk = np.ascontiguousarray(P.hold_k, dtype=np.int64).reshape(-1, 2)
    k0, k1 = np.ascontiguousarray(hk[:, 0]), np.ascontiguousarray(hk[:, 1])
    args.hold_k0, args.hold_k1 = ptr(k0), ptr(k1)
    args.hold_sp = ptr(np.ascontiguousarray(P.hold_sp, dtype=np.float64).reshape(-1, 6))
    args.os = ptr(np.ascontiguousarray(P.os, dtype=np.float64))
    y_out = np.empty((n, c_loop.NY_FULL if P.full else c_loop.NY))   # every output vehicle-major, (N, columns)
    z_out = np.empty((n, max(nz, 1)))
    u_out = np.empty((n, 8))
    met = np.empty((n, c_loop.NMET + 2 * P.hold_k.shape[0]))
    args.y_out, args.z_out, args.u_out, args.met = ptr(y_out), ptr(z_out), ptr(u_out), ptr(met)
    rec = None
    if P.rec_every:
        rec = tuple(np.full((n, P.n_rec, c), np.nan) for c in (12, 8, 8, max(nz, 1)))
        args.rec_every, args.n_rec = P.rec_every, P.n_rec
        args.rec_x, args.rec_uc, args.rec_u, args.rec_z = (ptr(a) for a in rec)
    kern.lib.tqb_run(ctypes.byref(args))
    return y_out, z_out[:, :nz], u_out, met, rec


def loads() -> int:
    """How many kernels this process has loaded (a call that raises it loaded, maybe compiled, one)."""
    return len(_loaded)
