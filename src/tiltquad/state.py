"""State and input layouts (DESIGN.md §1): names, units, index slices, reduced <-> full maps.

Full state (12): ``p q r φ θ ψ u v w xE yE zE`` — body rates (rad/s), Z-Y-X Euler angles (rad),
body-frame velocity (m/s), inertial position (m, z up).

Reduced state (10, eq. 19 of the source document): ``p q φ θ u v w xE yE zE`` — the full state
without ``r`` and ``ψ``, the layout the source document linearizes for control design.

The source document is a Portuguese text deriving the nonlinear model (eqs. 1–18) and its
linearization for control design (eqs. 19–20); equation numbers in tiltquad cite it.

Input (8, eq. 20): ``Ω1 Ω2 Ω3 Ω4 α1 α2 α3 α4`` — signed rotor speeds (rad/s) and tilts (rad).
"""

from __future__ import annotations

import enum
import os
import sys
import warnings

import numpy as np

__all__ = [
    "STATE_NAMES", "REDUCED_STATE_NAMES", "INPUT_NAMES", "STATE_UNITS", "INPUT_UNITS",
    "REDUCED_INDEX", "SPIN_SIGNS", "MODEL_PARAM_NAMES", "reduced_to_full", "full_to_reduced",
    "RATES", "EULER", "VELOCITY", "POSITION", "YAW_RATE", "PHI", "THETA", "PSI", "ZE", "OMEGA", "ALPHA",
    "N_STATES", "N_REDUCED_STATES", "N_INPUTS", "BODY", "ACTUAL",
]

#: Full 12-state names, in order (ASCII, for files and programs).
STATE_NAMES: tuple[str, ...] = ("p", "q", "r", "phi", "theta", "psi", "u", "v", "w", "xE", "yE", "zE")
#: Reduced 10-state names of eq. 19 (no ``r``, ``psi``), in order.
REDUCED_STATE_NAMES: tuple[str, ...] = ("p", "q", "phi", "theta", "u", "v", "w", "xE", "yE", "zE")
#: Input names of eq. 20, in order.
INPUT_NAMES: tuple[str, ...] = ("Omega1", "Omega2", "Omega3", "Omega4", "alpha1", "alpha2", "alpha3", "alpha4")

STATE_UNITS: tuple[str, ...] = ("rad/s",) * 3 + ("rad",) * 3 + ("m/s",) * 3 + ("m",) * 3
INPUT_UNITS: tuple[str, ...] = ("rad/s",) * 4 + ("rad",) * 4

#: Indices of the reduced states inside the full state vector.
REDUCED_INDEX: tuple[int, ...] = tuple(STATE_NAMES.index(n) for n in REDUCED_STATE_NAMES)

#: The :class:`~tiltquad.params.VehicleParams` fields that enter the model equations, in the order
#: the symbolic twin and the generated code take them.
MODEL_PARAM_NAMES: tuple[str, ...] = ("m", "g", "l", "kp", "b", "Jxx", "Jyy", "Jzz", "JM", "kdx", "kdy", "kdz")

#: Spin direction of each rotor: +1 counter-clockwise about its axis (rotors 1, 3), -1 clockwise.
SPIN_SIGNS: tuple[float, ...] = (1.0, -1.0, 1.0, -1.0)

# Named slices and indices: no magic index elsewhere (``x[..., POSITION]``, not ``x[..., 9:12]``).
#: Body rates ``p q r`` (rad/s) in the full state.
RATES = slice(0, 3)
#: Z-Y-X Euler angles ``φ θ ψ`` (rad) in the full state.
EULER = slice(3, 6)
#: Body-frame velocity ``u v w`` (m/s) in the full state.
VELOCITY = slice(6, 9)
#: Inertial position ``xE yE zE`` (m, z up) in the full state.
POSITION = slice(9, 12)
#: Indices of single full-state entries: yaw rate ``r``, ``φ``, ``θ``, ``ψ`` and height ``zE``.
YAW_RATE, PHI, THETA, PSI, ZE = 2, 3, 4, 5, 11
#: Signed rotor speeds ``Ω1..Ω4`` (rad/s) in the input.
OMEGA = slice(0, 4)
#: Tilts ``α1..α4`` (rad) in the input.
ALPHA = slice(4, 8)
#: Sizes of the full state, the reduced state and the input.
N_STATES, N_REDUCED_STATES, N_INPUTS = 12, 10, 8
#: The simulator's augmented state ``y = [x, a]``: the body state, then (realistic actuators)
#: the actual actuator values ``a = [Ω, α]``.
BODY = slice(0, 12)
ACTUAL = slice(12, 20)

def full_to_reduced(x: np.ndarray) -> np.ndarray:
    """Reduced state (..., 10) from a full state (..., 12)."""
    x = np.asarray(x, dtype=np.float64)
    return x[..., list(REDUCED_INDEX)]


def reduced_to_full(x_reduced: np.ndarray, r: float | np.ndarray = 0.0, psi: float | np.ndarray = 0.0) -> np.ndarray:
    """Full state (..., 12) from a reduced state (..., 10), with the given yaw rate and yaw."""
    x_reduced = np.asarray(x_reduced, dtype=np.float64)
    out = np.empty(x_reduced.shape[:-1] + (N_STATES,))
    out[..., list(REDUCED_INDEX)] = x_reduced
    out[..., YAW_RATE] = r
    out[..., PSI] = psi
    return out


# Frames skipped when attributing a deprecation: tiltquad's own, and the enum machinery's
# (``Layout("seed")`` reaches ``Layout._missing_`` through it).
_INTERNAL = (os.path.dirname(os.path.abspath(__file__)) + os.sep, os.path.abspath(enum.__file__))


def warn_deprecated(message: str) -> None:
    """A :class:`DeprecationWarning` attributed to the first caller outside tiltquad."""
    level, frame = 2, sys._getframe(1)
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(_INTERNAL):
        level, frame = level + 1, frame.f_back
    warnings.warn(message, DeprecationWarning, stacklevel=level)


#: Names deprecated by the rename of the "seed" layout to "reduced" (DESIGN §4): old -> new.
_DEPRECATED = {"SEED_STATE_NAMES": "REDUCED_STATE_NAMES", "SEED_INDEX": "REDUCED_INDEX",
               "N_SEED_STATES": "N_REDUCED_STATES", "seed_to_full": "reduced_to_full",
               "full_to_seed": "full_to_reduced"}


def __getattr__(name: str):
    if name in _DEPRECATED:
        new = _DEPRECATED[name]
        warn_deprecated(f"tiltquad.state.{name} is deprecated; use {new}")
        return globals()[new]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
