"""Vehicle parameters: the frozen, validated :class:`VehicleParams`, presets and TOML files.

The field names are the source document's symbols (``m g l kp b Jxx Jyy Jzz JM kdx kdy kdz``) plus
the actuator limits. Every value is SI (kg, m, s, rad). A parameter file is a flat TOML table
with exactly these keys; reading is strict (unknown, missing, mistyped or out-of-range values
raise :class:`~tiltquad.errors.ParamsError` naming the file, the key and the value).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from collections.abc import Mapping
from typing import Any

import tomli_w

from ._io import atomic_write_text, parse_toml, read_toml
from .errors import ParamsError, shown

__all__ = ["VehicleParams", "load_params", "PARAM_UNITS", "PARAM_DESCRIPTIONS", "PARAM_RANGES", "PRESETS"]

#: Unit of every field, SI.
PARAM_UNITS: dict[str, str] = {
    "m": "kg", "g": "m/s^2", "l": "m", "kp": "N/(rad/s)^2", "b": "N m/(rad/s)^2",
    "Jxx": "kg m^2", "Jyy": "kg m^2", "Jzz": "kg m^2", "JM": "kg m^2", "JM_t": "kg m^2",
    "kdx": "kg/s", "kdy": "kg/s", "kdz": "kg/s",
    "omega_max": "rad/s", "alpha_max": "rad", "tilt_rate_max": "rad/s",
    "tau_up": "s", "tau_down": "s",
}

#: One-line meaning of every field.
PARAM_DESCRIPTIONS: dict[str, str] = {
    "m": "mass", "g": "gravitational acceleration", "l": "arm length (CG to rotor hub)",
    "kp": "thrust coefficient, T = kp Omega^2", "b": "rotor drag-torque coefficient, Q = b Omega^2",
    "Jxx": "whole-vehicle inertia about x_B at zero tilt", "Jyy": "whole-vehicle inertia about y_B at zero tilt",
    "Jzz": "whole-vehicle inertia about z_B at zero tilt",
    "JM": "rotor inertia about its spin axis",
    "JM_t": "rotor + tilt link inertia about a diameter through the hub (full fidelity)",
    "kdx": "linear drag coefficient along x_B", "kdy": "linear drag coefficient along y_B",
    "kdz": "linear drag coefficient along z_B",
    "omega_max": "largest rotor speed |Omega|", "alpha_max": "largest tilt |alpha|",
    "tilt_rate_max": "tilt servo rate limit", "tau_up": "motor time constant, speeding up",
    "tau_down": "motor time constant, slowing down",
}

#: Presets shipped inside the package (``presets/NAME.toml``).
PRESETS: tuple[str, ...] = ("hummingbird-tilt",)

_POSITIVE = ("m", "l", "kp", "Jxx", "Jyy", "Jzz", "omega_max", "tilt_rate_max", "tau_up", "tau_down")
_NONNEGATIVE = ("g", "b", "JM", "JM_t", "kdx", "kdy", "kdz")

#: Keys a parameter file may leave out (their defaults are documented on :class:`VehicleParams`).
_OPTIONAL = ("JM_t",)

#: Accepted range ``(low, high)`` of every field, inclusive, SI units: wide enough for any
#: multirotor from a 1 g micro drone to a 10 t cargo vehicle, narrow enough that no derived
#: quantity (hover speed, thrust/weight, the model's products) overflows. A value outside is a
#: typo or a unit slip (grams for kilograms), not a vehicle. Fields that must be > 0 (see the
#: class docstring) are also refused at 0 whatever the low end says.
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "m": (1e-3, 1e4), "g": (0.0, 100.0), "l": (1e-3, 100.0),
    "kp": (1e-12, 1.0), "b": (0.0, 1.0),
    "Jxx": (1e-9, 1e5), "Jyy": (1e-9, 1e5), "Jzz": (1e-9, 1e5), "JM": (0.0, 1e3), "JM_t": (0.0, 1e3),
    "kdx": (0.0, 1e5), "kdy": (0.0, 1e5), "kdz": (0.0, 1e5),
    "omega_max": (1e-3, 1e5), "alpha_max": (0.0, math.pi), "tilt_rate_max": (1e-6, 1e4),
    "tau_up": (1e-6, 100.0), "tau_down": (1e-6, 100.0),
}


@dataclass(frozen=True, kw_only=True)
class VehicleParams:
    """Physical parameters and actuator limits of one tilt-rotor quadcopter (SI units).

    Attributes
    ----------
    m : float
        Mass, kg (> 0).
    g : float
        Gravitational acceleration, m/s² (≥ 0); gravity is ``-g`` along z_I.
    l : float
        Distance from the centre of gravity to each rotor hub, m (> 0).
    kp : float
        Thrust coefficient, N/(rad/s)²: thrust ``kp Ω²`` along the rotor axis (> 0).
    b : float
        Rotor drag-torque coefficient, N m/(rad/s)² (≥ 0).
    Jxx, Jyy, Jzz : float
        Principal moments of inertia of the whole vehicle (body, tilt links and rotors) about
        x_B, y_B, z_B at zero tilt (all ``αi = 0``), kg m² (> 0, triangle inequalities hold).
    JM : float
        Moment of inertia of one rotor about its spin axis, kg m² (≥ 0).
    JM_t : float
        Moment of inertia of one tilting assembly (rotor and tilt link, centre of mass on the
        tilt hinge at the hub) about a diameter through the hub, kg m² (≥ 0); used only by the
        ``"full"`` fidelity (docs/model.md, "Full fidelity"). Optional: default ``JM / 2``, the
        perpendicular-axis theorem for a planar rotor (a thin lamina has ``I_diam = I_spin / 2``;
        for a two-blade propeller this is its average over the blade azimuth) with the link's
        own inertia neglected.
    kdx, kdy, kdz : float
        Linear drag coefficients along the body axes, kg/s (≥ 0), eq. 4.
    omega_max : float
        Largest rotor speed magnitude, rad/s (> 0).
    alpha_max : float
        Largest tilt magnitude, rad, in (0, π].
    tilt_rate_max : float
        Tilt servo rate limit, rad/s (> 0).
    tau_up, tau_down : float
        Motor first-order time constants when speeding up and slowing down, s (> 0).

    Every field must also lie in its :data:`PARAM_RANGES` interval (e.g. m in [1e-3, 1e4] kg),
    so that the derived quantities stay finite.
    """

    m: float
    g: float
    l: float
    kp: float
    b: float
    Jxx: float
    Jyy: float
    Jzz: float
    JM: float
    JM_t: float | None = None
    kdx: float
    kdy: float
    kdz: float
    omega_max: float
    alpha_max: float
    tilt_rate_max: float
    tau_up: float
    tau_down: float

    def __post_init__(self) -> None:
        if self.JM_t is None and isinstance(self.JM, (int, float)) and not isinstance(self.JM, bool):
            object.__setattr__(self, "JM_t", self.JM / 2.0)  # default, see the class docstring
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParamsError(f"key '{f.name}' = {shown(value)}: must be a real number ({PARAM_UNITS[f.name]})")
            try:
                value = float(value)  # an int too large for a float overflows here
            except OverflowError:
                raise ParamsError(f"key '{f.name}' = {shown(value)}: must be finite") from None
            if not math.isfinite(value):
                raise ParamsError(f"key '{f.name}' = {value!r}: must be finite")
            object.__setattr__(self, f.name, value)
        for key in _POSITIVE:
            if not getattr(self, key) > 0.0:
                raise ParamsError(f"key '{key}' = {getattr(self, key)!r}: must be > 0")
        for key in _NONNEGATIVE:
            if not getattr(self, key) >= 0.0:
                raise ParamsError(f"key '{key}' = {getattr(self, key)!r}: must be >= 0")
        if not 0.0 < self.alpha_max <= math.pi:
            raise ParamsError(f"key 'alpha_max' = {self.alpha_max!r}: must be in (0, pi]")
        for key, (lo, hi) in PARAM_RANGES.items():
            value = getattr(self, key)
            if not lo <= value <= hi:
                raise ParamsError(f"key '{key}' = {value!r}: outside the physically sensible range "
                                  f"[{lo:g}, {hi:g}] {PARAM_UNITS[key]}")
        J = {"Jxx": self.Jxx, "Jyy": self.Jyy, "Jzz": self.Jzz}
        for k in J:
            a, c = (o for o in J if o != k)
            if J[a] + J[c] < J[k]:
                raise ParamsError(
                    f"key '{k}' = {J[k]!r}: violates the inertia triangle inequality "
                    f"{a} + {c} >= {k} ({J[a]!r} + {J[c]!r} < {J[k]!r})"
                )
        if not math.isfinite(self.hover_speed) or (self.g > 0.0 and not math.isfinite(self.thrust_to_weight)):
            raise ParamsError(f"key 'g' = {self.g!r}: the hover speed or thrust/weight overflows")

    # ------------------------------------------------------------------ constructors / export
    @classmethod
    def default(cls) -> "VehicleParams":
        """The default vehicle, preset ``hummingbird-tilt`` (DESIGN.md §2)."""
        return cls.preset("hummingbird-tilt")

    @classmethod
    def preset(cls, name: str) -> "VehicleParams":
        """A preset shipped with the package, by name (see :data:`PRESETS`)."""
        if name not in PRESETS:
            raise ParamsError(f"unknown preset {shown(name)}; known: {', '.join(PRESETS)}")
        text = resources.files("tiltquad").joinpath(f"presets/{name}.toml").read_text("utf-8")
        return cls.from_dict(parse_toml(text, f"preset {name}", ParamsError), source=f"preset {name}")

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "dict") -> "VehicleParams":
        """Build from a mapping with exactly the field names as keys; strict like a file."""
        if not isinstance(data, Mapping):
            raise ParamsError(f"{source}: must be a table of parameters, got {type(data).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = [k for k in data if k not in names]
        if unknown:
            raise ParamsError(f"{source}: unknown key {shown(unknown[0])} = {shown(data[unknown[0]])}")
        missing = [k for k in names if k not in data and k not in _OPTIONAL]
        if missing:
            raise ParamsError(f"{source}: missing key '{missing[0]}' ({PARAM_DESCRIPTIONS[missing[0]]}, {PARAM_UNITS[missing[0]]})")
        try:
            return cls(**data)
        except ParamsError as exc:
            raise ParamsError(f"{source}: {exc}") from None

    def to_dict(self) -> dict[str, float]:
        """All fields as ``{name: float}`` in SI units, in declaration order."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def to_toml(self) -> str:
        """TOML text that :func:`load_params` reads back to an equal object (floats round-trip)."""
        return "# tiltquad vehicle parameters, SI units\n" + tomli_w.dumps(self.to_dict())

    def save(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_toml` to ``path`` atomically (temporary file, then rename)."""
        path = Path(path)
        atomic_write_text(path, self.to_toml())
        return path

    def replace(self, **changes: float) -> "VehicleParams":
        """A copy with some fields changed (validated again)."""
        names = {f.name for f in dataclasses.fields(self)}
        for key in changes:
            if key not in names:
                raise ParamsError(f"unknown key {shown(key)}; known: {', '.join(PARAM_UNITS)}")
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ derived quantities
    @property
    def hover_speed(self) -> float:
        """Rotor speed magnitude at level hover, rad/s: ``sqrt(m g / (4 kp))``."""
        return math.sqrt(self.m * self.g / (4.0 * self.kp))

    @property
    def thrust_to_weight(self) -> float:
        """Largest total thrust over weight, ``4 kp omega_max² / (m g)`` (inf when g = 0)."""
        w = self.m * self.g
        return 4.0 * self.kp * self.omega_max**2 / w if w > 0 else math.inf


def load_params(path: str | os.PathLike) -> VehicleParams:
    """Read a vehicle TOML file strictly.

    Raises
    ------
    ParamsError
        If the file cannot be read or parsed, or a key is unknown, missing, mistyped,
        non-finite or out of range; the message names the file, the key and the value.
    """
    return VehicleParams.from_dict(read_toml(path, "parameter file", ParamsError), source=str(Path(path)))
