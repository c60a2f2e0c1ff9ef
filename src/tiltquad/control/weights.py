"""Weights of the LQR family: Bryson's rule and the checks of explicit ``Q`` and ``R``.

The default maximum deviations and why they are what they are: :mod:`tiltquad.control.lqr`
(module docstring, "Weights (Bryson's rule)").
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType

import numpy as np

from .._check import positive, real_array
from ..errors import InputError, shown
from ..linearize import LinearModel
from ..params import VehicleParams
from ..state import ALPHA, INPUT_NAMES, OMEGA

__all__ = [
    "DEFAULT_MAX_DEVIATION", "DEFAULT_INTEGRAL_TIME", "DEFAULT_TILT_DEVIATION", "SPEED_HEADROOM_FRACTION",
    "default_input_deviation", "deviation_table", "bryson", "check_weight",
]

_DEG = math.pi / 180.0

#: Bryson maximum deviations of the full state, SI units (rad/s, rad, m/s, m); see the module doc.
DEFAULT_MAX_DEVIATION: Mapping[str, float] = MappingProxyType({
    "p": 0.5, "q": 0.5, "r": 0.5,
    "phi": 2.0 * _DEG, "theta": 2.0 * _DEG, "psi": 10.0 * _DEG,
    "u": 1.0, "v": 1.0, "w": 1.0,
    "xE": 0.75, "yE": 0.75, "zE": 0.75,
})
#: Integrator time T_I, s: the default maximum deviation of ``int_<name>`` is ``x_max · T_I``.
DEFAULT_INTEGRAL_TIME: float = 1.0
#: Fraction of the rotor-speed headroom ``min(omega_max - |Ω0|, |Ω0|)`` used as ``Ω`` deviation.
SPEED_HEADROOM_FRACTION: float = 0.125
#: Largest default tilt deviation, rad (20°), further capped by ``alpha_max - |α0|``.
DEFAULT_TILT_DEVIATION: float = 20.0 * _DEG

_SYM_RTOL = 1e-10   # |M - Mᵀ| / max|M| accepted as symmetric
_PSD_RTOL = 1e-10   # smallest eigenvalue >= -tol·max|M| accepted as semidefinite
#: Range of a Bryson maximum deviation, SI (its weight 1/x² stays a normal float, 1e-18 to 1e18).
DEVIATION_RANGE = (1e-9, 1e9)


def default_input_deviation(u0, *, omega_max: float, alpha_max: float, given: tuple[str, ...] = ()) -> np.ndarray:
    """Bryson maximum input deviations at an operating input.

    Parameters
    ----------
    u0 : (8,) array
        Operating input ``Ω1..Ω4`` (signed, rad/s), ``α1..α4`` (rad).
    omega_max, alpha_max : float
        Actuator limits, rad/s and rad.

    Returns
    -------
    (8,) array
        ``SPEED_HEADROOM_FRACTION · min(omega_max - |Ω0_i|, |Ω0_i|)`` rad/s for the speeds and
        ``min(DEFAULT_TILT_DEVIATION, alpha_max - |α0_i|)`` rad for the tilts.

    Raises
    ------
    InputError
        If a rotor is stopped or at its speed limit, or a tilt at its limit, at ``u0`` (no
        headroom to base a default on: give ``R`` or ``max_deviation`` explicitly), unless the
        input is named in ``given`` (its deviation is the caller's).
    """
    u0 = real_array(u0, "u0", 8)
    speed = np.abs(u0[OMEGA])
    head = np.minimum(omega_max - speed, speed)
    tilt = np.minimum(DEFAULT_TILT_DEVIATION, alpha_max - np.abs(u0[ALPHA]))
    dev = np.concatenate([SPEED_HEADROOM_FRACTION * head, tilt])
    bad = [i for i in range(8) if not dev[i] > 0.0 and INPUT_NAMES[i] not in given]
    if bad:
        i = bad[0]
        why = ("the rotor is stopped there (at hover: g = 0 or no weight to carry)" if i < 4 and speed[i] == 0.0
               else "it is at its limit there")
        raise InputError(f"no actuator headroom for a default weight on {INPUT_NAMES[i]} = {float(u0[i])!r}: {why} "
                         f"(omega_max = {float(omega_max)!r}, alpha_max = {float(alpha_max)!r}); give R or "
                         f"max_deviation (--max-deviation {INPUT_NAMES[i]}=...)")
    return dev


def deviation_table(lin: LinearModel, integral: tuple[str, ...], params: VehicleParams | None,
                     overrides: Mapping[str, float] | None, *, Q_given: bool,
                     R: np.ndarray | None) -> dict[str, float]:
    """Bryson maximum deviations by name: full states, the model's states, integrators, inputs.

    With ``R`` given the input entries are ``1/sqrt(diag R)`` (what the yaw loop then uses).
    Names without a default (a hand-made model's) are simply absent.
    """
    overrides = {} if overrides is None else overrides
    if not isinstance(overrides, Mapping):
        raise InputError(f"max_deviation={shown(overrides)}: expected a mapping of name -> maximum deviation")
    int_names = ["int_" + n for n in integral]
    known = list(dict.fromkeys([*DEFAULT_MAX_DEVIATION, *lin.state_names, *int_names, *lin.input_names]))
    for name, value in overrides.items():
        if name not in known:
            raise InputError(f"max_deviation: unknown name {shown(name)}; known: {', '.join(known)}")
        try:
            ok = DEVIATION_RANGE[0] <= positive(value, "max_deviation") <= DEVIATION_RANGE[1]
        except InputError:
            ok = False
        if not ok:
            raise InputError(f"max_deviation[{name!r}] = {shown(value)}: must be a number from "
                             f"{DEVIATION_RANGE[0]:g} to {DEVIATION_RANGE[1]:g} (SI)")
        if Q_given and (name in lin.state_names or name in int_names):
            raise InputError(f"max_deviation[{name!r}] has no effect: Q is given explicitly")
        if R is not None and name in lin.input_names:
            raise InputError(f"max_deviation[{name!r}] has no effect: R is given explicitly")
    table: dict[str, float] = dict(DEFAULT_MAX_DEVIATION)
    table.update({k: float(v) for k, v in overrides.items() if k not in lin.input_names and k not in int_names})
    for name, key in zip(integral, int_names):
        if key in overrides:
            table[key] = float(overrides[key])
        elif name in table:  # follows the state's (possibly overridden) deviation
            table[key] = table[name] * DEFAULT_INTEGRAL_TIME
    if R is not None:
        table.update(zip(lin.input_names, (1.0 / np.sqrt(np.diag(R))).tolist()))
        return table
    if tuple(lin.input_names) == INPUT_NAMES and not all(n in overrides for n in INPUT_NAMES):
        limits = params if params is not None else VehicleParams.default()
        table.update(zip(INPUT_NAMES, default_input_deviation(
            lin.u0, omega_max=limits.omega_max, alpha_max=limits.alpha_max,
            given=tuple(n for n in INPUT_NAMES if n in overrides)).tolist()))
    table.update({k: float(v) for k, v in overrides.items() if k in lin.input_names})
    return table


def bryson(table: Mapping[str, float], names: Sequence[str], weight: str) -> np.ndarray:
    missing = [s for s in names if s not in table]
    if missing:
        raise InputError(f"no default maximum deviation for {missing[0]!r}; give {weight} or max_deviation")
    return np.diag([1.0 / table[s] ** 2 for s in names])


def check_weight(M, n: int, name: str, *, definite: bool) -> np.ndarray:
    try:
        M = np.array(real_array(M, name, finite=False))  # a private copy; complex is refused
    except InputError:
        raise InputError(f"{name} must be a real ({n}, {n}) matrix, got {shown(M)}") from None
    if M.shape != (n, n):
        raise InputError(f"{name} has shape {M.shape}, expected ({n}, {n})")
    if not np.all(np.isfinite(M)):
        raise InputError(f"{name} has non-finite entries")
    scale = float(np.abs(M).max()) if M.size else 0.0
    asym = float(np.abs(M - M.T).max()) if M.size else 0.0
    if asym > _SYM_RTOL * scale:
        raise InputError(f"{name} is not symmetric (max |{name} - {name}ᵀ| = {asym:.3g})")
    M = 0.5 * (M + M.T)
    eig = np.linalg.eigvalsh(M)
    lam = float(eig.min()) if eig.size else 0.0
    if definite:
        if not lam > 0.0:
            raise InputError(f"{name} is not positive definite (smallest eigenvalue {lam:.3g})")
    elif lam < -_PSD_RTOL * scale:
        raise InputError(f"{name} is not positive semidefinite (smallest eigenvalue {lam:.3g})")
    return M
