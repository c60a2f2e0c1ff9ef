"""Controller design: the LQR family, exact allocation, and the controller contract."""

from .base import Controller, Reference, Setpoint, angle_error, constant_reference
from .lqr import LQRController, LQRDesign, design_default, lqr, yaw_direction

__all__ = ["Controller", "Reference", "Setpoint", "angle_error", "constant_reference",
           "LQRController", "LQRDesign", "design_default", "lqr", "yaw_direction"]
