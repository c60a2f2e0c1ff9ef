"""The batched model evaluation object: :class:`Kernel` (compiled C through ctypes, or numpy).

``x`` is ``(N, 12)`` (:data:`tiltquad.state.STATE_NAMES`), ``u`` ``(N, 8)``, parameters
``(N, 12)`` (:data:`tiltquad.state.MODEL_PARAM_NAMES`), wind ``(N, 3)`` inertial air velocity
(m/s), float64; one row broadcasts to all vehicles. The ``*_soa`` methods take structure-of-arrays
``(rows, N)`` ndarrays without copies. Obtain a kernel with :func:`tiltquad.compiled.loader.load_kernel`.
"""

from __future__ import annotations

import ctypes
import enum
import json

import numpy as np

from ..errors import InputError
from .arrays import param_vehicles, soa_rows, strides, thread_count, vehicle_rows, writable_target
from .c_model import NP, NU, NW, NX
from .fallback import numpy_rhs, numpy_rk4
from .toolchain import Variant

__all__ = ["Backend", "Kernel", "LIB", "SRC", "META"]

#: The files of a compiled entry: the library, its generated source and the build record.
LIB, SRC, META = "tiltquad_kernel.so", "tiltquad_kernel.c", "meta.json"


class Backend(str, enum.Enum):
    """Where a :class:`Kernel` runs: ``"c"`` (compiled, OpenMP + SIMD) or ``"numpy"`` (fallback)."""

    C = "c"
    NUMPY = "numpy"


class Kernel:
    """Batched model evaluation for N vehicles, compiled C (``backend == "c"``) or numpy.

    Obtain one with :func:`~tiltquad.compiled.loader.load_kernel`. ``x`` is ``(N, 12)``
    (:data:`tiltquad.state.STATE_NAMES`), ``u`` ``(N, 8)`` or ``(8,)``, ``params`` a :class:`~tiltquad.params.VehicleParams`, a
    sequence of N of them, or an array ``(12,)``/``(N, 12)`` in
    :data:`tiltquad.state.MODEL_PARAM_NAMES` order, ``wind`` ``(N, 3)``/``(3,)`` inertial air
    velocity (m/s) or None. float64 throughout.

    Attributes
    ----------
    backend : Backend
    reason : str or None
        Why the numpy fallback is used (None for the C backend).
    path : Path or None
        The cache folder of the compiled library (source, library, ``meta.json``).
    compiled : bool
        True if this load ran the compiler; False if it loaded the library from the cache.
    compile_seconds, load_seconds : float
        Generation + compilation time of this load (0 when cached) and the whole load time.
    block : int
        Vehicles per SIMD block.
    """

    def __init__(self, *, backend: Backend, lib=None, path=None, compiled=False, compile_seconds=0.0,
                 load_seconds=0.0, reason=None, variant: Variant | None = None):
        self.backend = Backend(backend)
        self._lib = lib
        self.path = path
        self.compiled = compiled
        self.compile_seconds = compile_seconds
        self.load_seconds = load_seconds
        self.reason = reason
        self.variant = variant
        self.block = lib.tq_block_size() if lib is not None else 1

    def __repr__(self) -> str:
        where = f" at {self.path}" if self.path else f" ({self.reason})" if self.reason else ""
        return f"Kernel(backend={self.backend.value!r}{where})"

    @property
    def lib(self) -> ctypes.CDLL | None:
        """The loaded shared library (None for numpy), for functions added with ``extra`` C."""
        return self._lib

    @property
    def meta(self) -> dict:
        """``meta.json`` of the compiled library (command, compiler, vectorisation report)."""
        if self.path is None:
            return {}
        return json.loads((self.path / META).read_text(encoding="utf-8"))

    @property
    def source(self) -> str | None:
        """The generated C source of the loaded library."""
        return None if self.path is None else (self.path / SRC).read_text(encoding="utf-8")

    # -------------------------------------------------------------- the calls, on (N, rows) views
    def _dynamics(self, x, u, p, w, out, n_threads) -> np.ndarray:
        nt = thread_count(n_threads)
        writable_target(out, "out", (x, u, p, w))
        n = x.shape[0]
        if n == 0:
            return out
        if self._lib is None:
            wr = np.zeros((NW, n)) if w is None else w.T
            out.T[...] = numpy_rhs()(x.T, u.T, p.T, wr)
            return out
        wd = (None, 0, 0) if w is None else strides(w)
        self._lib.tq_dynamics(n, *strides(x), *strides(u), *strides(p), *wd, *strides(out), nt)
        return out

    def _rk4(self, x, u, p, w, dt, steps, n_threads) -> np.ndarray:
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise InputError(f"steps must be an int >= 0, got {steps!r}")
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise InputError(f"dt must be a real number, got {dt!r}") from None
        if not np.isfinite(dt):
            raise InputError(f"dt must be finite, got {dt!r}")
        nt = thread_count(n_threads)
        writable_target(x, "x", (u, p, w))
        n = x.shape[0]
        if n == 0 or steps == 0:
            return x
        if self._lib is None:
            wr = np.zeros((NW, n)) if w is None else w.T
            x.T[...] = numpy_rk4(np.array(x.T), u.T, p.T, wr, dt, int(steps))
            return x
        wd = (None, 0, 0) if w is None else strides(w)
        self._lib.tq_rk4(n, int(steps), dt, *strides(x), *strides(u), *strides(p), *wd, nt)
        return x

    # -------------------------------------------------------------- (N, k) entry points
    def dynamics(self, x, u, params, wind=None, *, n_threads=None) -> np.ndarray:
        """``xdot = f(x, u)`` for N vehicles, (N, 12); equal to :func:`tiltquad.model.dynamics`
        row by row to rounding (``docs/performance.md``). Reads the arrays in place (any strides;
        one row or ``(k,)`` broadcasts to all vehicles)."""
        xv = vehicle_rows(x, NX, "x", None)
        n = xv.shape[0]
        uv, pv = vehicle_rows(u, NU, "u", n), param_vehicles(params, n)
        wv = None if wind is None else vehicle_rows(wind, NW, "wind", n)
        return self._dynamics(xv, uv, pv, wv, np.empty((n, NX)), n_threads)

    def rk4(self, x0, u, params, *, dt: float, steps: int, wind=None, n_threads=None) -> np.ndarray:
        """The state (N, 12) after ``steps`` classical RK4 steps of size ``dt`` (s) from ``x0``,
        with the inputs, parameters and wind of each vehicle held constant (``x0`` is copied,
        never modified)."""
        xv = np.array(vehicle_rows(x0, NX, "x0", None), order="C", copy=True)
        n = xv.shape[0]
        uv, pv = vehicle_rows(u, NU, "u", n), param_vehicles(params, n)
        wv = None if wind is None else vehicle_rows(wind, NW, "wind", n)
        return self._rk4(xv, uv, pv, wv, dt, steps, n_threads)

    # -------------------------------------------------------------- structure-of-arrays entry points
    def dynamics_soa(self, x, u, prm, wind=None, *, out=None, n_threads=None) -> np.ndarray:
        """``xdot`` (12, N) from structure-of-arrays ndarrays ``x`` (12, N), ``u`` (8, N),
        ``prm`` (12, N), ``wind`` (3, N) or None (float64, any strides: a zero vehicle stride
        broadcasts), into ``out`` (12, N) if given. No copies."""
        xv = soa_rows(x, NX, "x", None)
        n = xv.shape[0]
        uv, pv = soa_rows(u, NU, "u", n), soa_rows(prm, NP, "prm", n)
        wv = None if wind is None else soa_rows(wind, NW, "wind", n)
        if out is None:
            out = np.empty((NX, n))
        ov = soa_rows(out, NX, "out", n, in_place=True)
        self._dynamics(xv, uv, pv, wv, ov, n_threads)
        return out

    def rk4_soa(self, x, u, prm, wind=None, *, dt: float, steps: int, n_threads=None) -> np.ndarray:
        """``steps`` RK4 steps of size ``dt`` **in place** on the structure-of-arrays state ``x``
        (12, N), with ``u`` (8, N), ``prm`` (12, N) and ``wind`` (3, N) or None held (float64, any
        strides). Returns ``x``."""
        xv = soa_rows(x, NX, "x", None, in_place=True)
        n = xv.shape[0]
        uv, pv = soa_rows(u, NU, "u", n), soa_rows(prm, NP, "prm", n)
        wv = None if wind is None else soa_rows(wind, NW, "wind", n)
        self._rk4(xv, uv, pv, wv, dt, steps, n_threads)
        return x

    def sincos(self, a) -> tuple[np.ndarray, np.ndarray]:
        """``(sin a, cos a)`` through the kernel's own ``tq_sin``/``tq_cos`` (numpy for the
        fallback): the trigonometry the compiled model uses, exposed for tests."""
        a = np.array(a, dtype=np.float64, order="C", copy=True).ravel()
        if self._lib is None:
            return np.sin(a), np.cos(a)
        s, c = np.empty_like(a), np.empty_like(a)
        self._lib.tq_sincos_array(a.size, a.ctypes.data, s.ctypes.data, c.ctypes.data)
        return s, c

    @property
    def max_threads(self) -> int:
        """Threads a call with ``n_threads=None`` uses (OpenMP default; 1 for numpy)."""
        return self._lib.tq_max_threads() if self._lib is not None else 1
