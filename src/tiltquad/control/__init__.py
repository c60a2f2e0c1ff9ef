"""Controller design: the LQR family, exact allocation, and the controller contract."""

from .base import Controller, Reference, Setpoint, angle_error, constant_reference
from .allocation import Allocation, AllocationController, AllocationGains, Limit, allocate
from .lqr import LQRController, LQRDesign, design_default, lqr, yaw_direction

__all__ = ["Controller", "Reference", "Setpoint", "angle_error", "constant_reference",
           "Allocation", "AllocationController", "AllocationGains", "Limit", "allocate",
           "LQRController", "LQRDesign", "design_default", "lqr", "yaw_direction"]


from .._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)
