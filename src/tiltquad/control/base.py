"""The controller contract shared by the LQR family, the allocation controller and the simulators.

A controller is called once per controller period ``dt`` (zero-order hold in between) with the
time, the measured full state, its own internal state ``z`` (e.g. LQI integrators; empty when it
has none) and the current :class:`Setpoint`, and returns the commanded input and its next internal
state. Keeping ``z`` outside the object keeps controllers pure (no hidden mutation), so one object
serves many simulations and the batched simulator can hold ``z`` for N vehicles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .._check import real_array

__all__ = ["Setpoint", "Reference", "Controller", "constant_reference", "angle_error"]


def _frozen(a, size: int, name: str) -> np.ndarray:
    a = np.array(real_array(a, f"Setpoint.{name}", size))  # a private copy
    a.setflags(write=False)
    return a


@dataclass(frozen=True, kw_only=True)
class Setpoint:
    """A desired full state ``x`` (12,) and the input ``u`` (8,) that holds it (feedforward).

    Usually a trim point (:func:`tiltquad.trim`) with the position moved to the target.
    Both are copied and frozen; anything but real finite numbers of the right shape raises
    :class:`~tiltquad.errors.InputError` naming the field.
    """

    x: np.ndarray
    u: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", _frozen(self.x, 12, "x"))
        object.__setattr__(self, "u", _frozen(self.u, 8, "u"))


#: A reference trajectory: time (s) -> Setpoint.
Reference = Callable[[float], Setpoint]


def constant_reference(setpoint: Setpoint) -> Reference:
    """The reference that is ``setpoint`` at all times."""
    return lambda t: setpoint


@runtime_checkable
class Controller(Protocol):
    """What :func:`tiltquad.simulate` drives.

    Attributes
    ----------
    state_names : tuple of str
        Names of the internal states ``z`` (``()`` for a static controller).
    """

    state_names: tuple[str, ...]

    def initial_state(self) -> np.ndarray:
        """Internal state at t = 0, shape (len(state_names),)."""
        ...

    def __call__(self, t: float, x: np.ndarray, z: np.ndarray, ref: Setpoint, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Command for the next period.

        Parameters
        ----------
        t : float, s
        x : (12,) measured full state
        z : (n_z,) internal state
        ref : Setpoint
        dt : float, s — the controller period (for integrators / discrete designs)

        Returns
        -------
        u_cmd : (8,) commanded ``Ω1..Ω4`` (rad/s, signed), ``α1..α4`` (rad), not yet saturated
        z_next : (n_z,)
        """
        ...


def angle_error(a, b):
    """``a - b`` wrapped to (-π, π], elementwise (for Euler-angle errors)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return d - 2.0 * np.pi * np.round(d / (2.0 * np.pi))
