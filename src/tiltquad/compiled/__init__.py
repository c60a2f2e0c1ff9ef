"""Compiled artefacts generated from the symbolic twin: C kernels and cached generated Python.

Modules (import them by name; this package imports nothing, so the symbolic twin can use
:mod:`~tiltquad.compiled.pycode` without a cycle):

* :mod:`~tiltquad.compiled.c_model` — SymPy -> C fragments of the right-hand side (cse, inline sin/cos);
* :mod:`~tiltquad.compiled.c_source` — the batched C loops around them (:func:`generate_c_source`);
* :mod:`~tiltquad.compiled.toolchain` — compiler, flags, CPU identity, one compiler run;
* :mod:`~tiltquad.compiled.cache` — the private, verified cache folder (keys, SHA-256, atomic builds);
* :mod:`~tiltquad.compiled.loader` — the one loader of compiled libraries (:func:`load_kernel`);
* :mod:`~tiltquad.compiled.kernel` — the ctypes :class:`Kernel` (``dynamics``, ``rk4`` on (N, k) arrays);
* :mod:`~tiltquad.compiled.arrays` — per-vehicle ``(N, rows)`` coercion and strides;
* :mod:`~tiltquad.compiled.fallback` — the numpy twin of the kernel where no compiler works;
* :mod:`~tiltquad.compiled.pycode` — generated Python source turned into a Jacobian function.

Measured design notes: ``docs/performance.md``.
"""


from .._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)
