"""Batched closed-loop simulation of N vehicles: :func:`simulate_batch` -> :class:`BatchResult`.

``simulate.py`` (the entry point), ``problem.py`` (argument checks and packing, the gain matrix),
``result.py`` (:class:`BatchResult`), ``c_backend.py`` (the compiled closed loop through ctypes),
``c_loop.py`` (its C source), ``numpy_backend.py`` (the same loop on numpy arrays).
"""

from .c_backend import BATCH_BLOCK, BatchKernel, load_batch_kernel
from .problem import full_gain_matrix
from .result import BatchResult, BatchStatus
from .simulate import DEFAULT_MAX_MEMORY, simulate_batch

__all__ = ["simulate_batch", "BatchResult", "BatchStatus", "full_gain_matrix", "load_batch_kernel",
           "BatchKernel", "BATCH_BLOCK", "DEFAULT_MAX_MEMORY"]
