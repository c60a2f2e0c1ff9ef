"""Batched closed-loop simulation of N vehicles: :func:`simulate_batch` -> :class:`BatchResult`.

``simulate.py`` (the entry point), ``problem.py`` (argument checks and packing, the gain matrix),
``result.py`` (:class:`BatchResult`), ``c_backend.py`` (the compiled closed loop through ctypes),
``c_loop.py`` and ``c_bodies.py`` (its C source), ``numpy_backend.py`` (the same loop on numpy
arrays), ``laws.py`` (controllers as law rows: LQR, scheduled tracking, time-varying LQR),
``faults.py`` (faults and reconfiguration), ``pose.py`` (the pose scenarios, :func:`pose_batch`).
"""

from .c_backend import BATCH_BLOCK, BatchKernel, load_batch_kernel
from .faults import Recovery, vehicle_faults
from .pose import PoseBatch, pose_batch
from .problem import full_gain_matrix
from .result import BatchResult, BatchStatus
from .simulate import DEFAULT_MAX_MEMORY, simulate_batch

__all__ = ["simulate_batch", "BatchResult", "BatchStatus", "full_gain_matrix", "load_batch_kernel",
           "BatchKernel", "BATCH_BLOCK", "DEFAULT_MAX_MEMORY", "pose_batch", "PoseBatch", "Recovery", "vehicle_faults"]


from ..._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)
