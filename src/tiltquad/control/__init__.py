"""Controller design: the LQR family, exact allocation, and the controller contract."""

from .base import Controller, Reference, Setpoint, angle_error, constant_reference

__all__ = ["Controller", "Reference", "Setpoint", "angle_error", "constant_reference"]
