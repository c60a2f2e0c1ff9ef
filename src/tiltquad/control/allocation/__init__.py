"""Control allocation (exact, and incremental within the actuators' limits) and the allocation
controller.

* :mod:`.exact` — :func:`allocate`, :class:`Allocation`: exact allocation through the virtual
  inputs, and the dispatch to the incremental methods of :mod:`tiltquad.control.allocators`.
* :mod:`.strict` — the lexicographic (strict priority) mode of ``wls``.
* :mod:`.controller` — :class:`AllocationController`, :class:`AllocationGains`.
"""

from ..allocators import Method, Priority
from .controller import AllocationController, AllocationGains
from .exact import Allocation, AllocationStatus, Limit, allocate

__all__ = ["Limit", "AllocationStatus", "Method", "Priority", "Allocation", "allocate", "AllocationGains",
           "AllocationController"]


from ..._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)
