"""Uncertainty files of Monte Carlo campaigns (:mod:`tiltquad.montecarlo`): the strict TOML reader.

Uncertainty file (TOML, strict like the vehicle file; every error is one
:class:`UncertaintyError` line naming the file, the key and the value)::

    description = "optional text"
    [params]                          # any VehicleParams field
    m   = {dist = "normal", rel_std = 0.05}            # mean = nominal, std = 5 % of it
    Jxx = {dist = "uniform", rel = 0.10}               # nominal * (1 +- 0.10)
    kp  = {dist = "uniform", low = 7.7e-6, high = 9.4e-6}
    b   = {dist = "lognormal", sigma = 0.1}            # median = nominal
    kdx = {dist = "normal", std = 0.05, bounds = [0.1, 0.4]}
    [initial]                         # offsets added to the scenario's x0 (state names, SI;
    phi_deg = {dist = "uniform", half_width = 5}       #  a _deg suffix for angles and rates)
    xE = {dist = "normal", std = 0.1}
    [wind]                            # constant wind per flight, inertial frame, m/s
    disc = {radius = 2.0}             # uniform over the horizontal disc |(wx, wy)| <= radius
    z = {dist = "uniform", half_width = 0.5}           # or x, y, z, each a distribution

Distributions: ``normal`` (``mean``, default the nominal value; ``std`` or ``rel_std``),
``uniform`` (``low`` and ``high``, or ``half_width`` around the nominal value, or ``rel``, a
fraction of it), ``lognormal`` (``median``, default nominal; ``sigma`` of the logarithm;
parameters only). Offsets have nominal 0, so relative forms are for parameters only.
``bounds = [lo, hi]`` (absolute) or ``rel_bounds = [lo, hi]`` (fractions: ``nominal * (1 + lo)``
to ``nominal * (1 + hi)``) **truncate** the distribution: a sample is drawn from the
distribution conditioned on the bounds (exactly what resampling until inside gives, but
computed by the inverse CDF, so every sample uses one uniform number per dimension and the
draws stay aligned; clipping would put point masses on the bounds). Bounds that hold no
probability are an error. A draw that is not a physical vehicle (say a sampled ``Jzz`` that
breaks the inertia triangle inequality) or an initial pitch at the Euler singularity is redrawn
whole from its sample's own stream (column ``redraws`` counts them; 100 in a row is an error):
the samples follow the distributions conditioned on a valid vehicle.

How the samples are drawn: :mod:`tiltquad.montecarlo.sampling`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from .._io import parse_toml, read_toml
from ..errors import SHOWN_MAX, UncertaintyError, shown
from ..params import VehicleParams
from ..state import STATE_NAMES
from .sampling import DistKind, Resolved

__all__ = ["Uncertainty", "Distribution", "DistKind", "load_uncertainty", "UncertaintyError"]

_DEG = math.pi / 180.0
_PARAM_NAMES = tuple(f.name for f in dataclasses.fields(VehicleParams))
_ANGLE_STATES = ("p", "q", "r", "phi", "theta", "psi")


# keys allowed per kind; "rel" forms need a nominal value (parameters only)
_KEYS = {
    DistKind.NORMAL: ("mean", "std", "rel_std"),
    DistKind.UNIFORM: ("low", "high", "half_width", "rel"),
    DistKind.LOGNORMAL: ("median", "sigma"),
}
_RELATIVE = ("rel_std", "rel", "rel_bounds")

@dataclass(frozen=True, kw_only=True)
class Distribution:
    """One scalar distribution as written in the file (SI), possibly relative to a nominal value.

    ``values`` holds the given keys (``mean``, ``std``, ``rel_std``, ``low``, ``high``,
    ``half_width``, ``rel``, ``median``, ``sigma``) as ``(key, float)`` pairs in that order;
    ``bounds`` / ``rel_bounds`` the truncation. :meth:`resolve` turns it into absolute numbers
    for a nominal value; :meth:`ppf` maps uniforms in (0, 1) to samples.
    """

    kind: DistKind
    values: tuple[tuple[str, float], ...]
    bounds: tuple[float, float] | None = None
    rel_bounds: tuple[float, float] | None = None

    def get(self, key: str) -> float | None:
        return dict(self.values).get(key)

    @property
    def depends_on_nominal(self) -> bool:
        """True if :meth:`resolve` uses the nominal value (relative forms, default location)."""
        keys = dict(self.values)
        return (self.rel_bounds is not None or any(k in keys for k in ("rel_std", "rel", "half_width"))
                or (self.kind is DistKind.NORMAL and "mean" not in keys)
                or (self.kind is DistKind.LOGNORMAL and "median" not in keys))

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"dist": self.kind.value, **dict(self.values)}
        if self.bounds is not None:
            d["bounds"] = list(self.bounds)
        if self.rel_bounds is not None:
            d["rel_bounds"] = list(self.rel_bounds)
        return d

    def resolve(self, nominal: float) -> "Resolved":
        """Absolute form around ``nominal`` (the vehicle's value; 0 for offsets)."""
        v = dict(self.values)
        if self.kind is DistKind.NORMAL:
            mean = v.get("mean", nominal)
            std = v["std"] if "std" in v else v["rel_std"] * abs(mean)
            a, b = mean, std
        elif self.kind is DistKind.UNIFORM:
            if "low" in v:
                a, b = v["low"], v["high"]
            elif "half_width" in v:
                a, b = nominal - v["half_width"], nominal + v["half_width"]
            else:
                a, b = nominal - v["rel"] * abs(nominal), nominal + v["rel"] * abs(nominal)
        else:
            a, b = v.get("median", nominal), v["sigma"]
        lo, hi = -math.inf, math.inf
        if self.bounds is not None:
            lo, hi = self.bounds
        if self.rel_bounds is not None:
            lo, hi = nominal + self.rel_bounds[0] * abs(nominal), nominal + self.rel_bounds[1] * abs(nominal)
        return Resolved(self.kind, float(a), float(b), float(lo), float(hi))

@dataclass(frozen=True, kw_only=True)
class Uncertainty:
    """A validated uncertainty specification (see the module docstring for the file format).

    Attributes
    ----------
    params : tuple of (name, Distribution)
        In :class:`VehicleParams` field order.
    initial : tuple of (state name, Distribution)
        Offsets added to the scenario's initial state, in state order, SI (``_deg`` keys are
        converted on reading).
    wind : tuple of (axis, Distribution)
        Per-axis constant wind components ``x``, ``y``, ``z`` (m/s, inertial frame).
    wind_disc : float or None
        Radius (m/s) of a horizontal wind uniform over the disc (replaces ``x`` and ``y``).
    description : str
    source : str
        Where it was read from (for messages).
    """

    params: tuple[tuple[str, Distribution], ...] = ()
    initial: tuple[tuple[str, Distribution], ...] = ()
    wind: tuple[tuple[str, Distribution], ...] = ()
    wind_disc: float | None = None
    description: str = ""
    source: str = field(default="dict", compare=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str = "dict") -> "Uncertainty":
        """Validate a mapping with the file's structure (strict, like :func:`load_uncertainty`)."""
        return _parse(data, source)

    @classmethod
    def preset(cls, name: str = "default") -> "Uncertainty":
        """A shipped uncertainty file, ``presets/uncertainty-NAME.toml`` (``"default"``)."""
        if name != "default":
            raise UncertaintyError(f"unknown uncertainty preset {shown(name)}; known: default")
        text = resources.files("tiltquad").joinpath("presets/uncertainty-default.toml").read_text("utf-8")
        return _parse(parse_toml(text, "preset uncertainty-default", UncertaintyError), "preset uncertainty-default")

    def to_dict(self) -> dict[str, Any]:
        """The normalised specification (SI, canonical keys); :meth:`from_dict` reads it back equal."""
        d: dict[str, Any] = {}
        if self.description:
            d["description"] = self.description
        if self.params:
            d["params"] = {k: v.to_dict() for k, v in self.params}
        if self.initial:
            d["initial"] = {k: v.to_dict() for k, v in self.initial}
        wind = {k: v.to_dict() for k, v in self.wind}
        if self.wind_disc is not None:
            wind["disc"] = {"radius": self.wind_disc}
        if wind:
            d["wind"] = wind
        return d

    def sha256(self) -> str:
        """SHA-256 of the canonical JSON of :meth:`to_dict` (comments and key order do not count)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    # ------------------------------------------------------------------ layout
    @property
    def has_wind(self) -> bool:
        return bool(self.wind) or self.wind_disc is not None

    def columns(self) -> tuple[str, ...]:
        """Names of the sampled input columns: ``param_<name>``, ``dx0_<state>``, ``wind_x/y/z``."""
        cols = [f"param_{k}" for k, _ in self.params] + [f"dx0_{k}" for k, _ in self.initial]
        if self.has_wind:
            cols += ["wind_x", "wind_y", "wind_z"]
        return tuple(cols)

    @property
    def n_uniforms(self) -> int:
        """Uniform numbers per sample (a disc needs two)."""
        return len(self.params) + len(self.initial) + len(self.wind) + (2 if self.wind_disc is not None else 0)

    def resolve(self, nominal: VehicleParams) -> list[Resolved]:
        """Absolute distributions of the parameter and offset dimensions, checked."""
        out = []
        for section, entries, nom in (("params", self.params, nominal.to_dict()), ("initial", self.initial, None),
                                      ("wind", self.wind, None)):
            for k, dist in entries:
                r = dist.resolve(0.0 if nom is None else nom[k])
                why = r.problem()
                if why:
                    raise UncertaintyError(f"{self.source}: key '{section}.{k}' = {_show(dist.to_dict())}: {why}")
                out.append(r)
        return out


def load_uncertainty(path: str | os.PathLike) -> Uncertainty:
    """Read an uncertainty TOML file strictly (see the module docstring).

    Raises
    ------
    UncertaintyError
        If the file cannot be read or parsed, or a key is unknown, missing, mistyped, non-finite
        or out of range; the one-line message names the file, the key and the value.
    """
    return _parse(read_toml(path, "uncertainty file", UncertaintyError), str(Path(path)))


def _show(v: Any) -> str:
    """A value for a one-line message (TOML-ish, no newlines, cut like :func:`errors.shown`)."""
    try:
        text = _toml_ish(v)
    except RecursionError:  # tables nested thousands deep
        text = "{…}"
    return text if len(text) <= SHOWN_MAX else text[:SHOWN_MAX] + "…"


def _toml_ish(v: Any) -> str:
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{k} = {_toml_ish(x)}" for k, x in v.items()) + "}"
    return shown(v, limit=SHOWN_MAX + 1)


def _name(key: Any) -> str:
    """A key for a message: newlines escaped, cut to 60 characters (a file can hold any key)."""
    text = str(key).replace("\n", "\\n").replace("\r", "\\r")
    return text if len(text) <= 60 else text[:60] + "…"


class _Fail:
    """Builds the one-line errors of one source: ``fail(key, value, why)``, ``fail.missing(text)``."""

    def __init__(self, source: str) -> None:
        self.source = source

    def __call__(self, key: str, value: Any, why: str) -> UncertaintyError:
        return UncertaintyError(f"{self.source}: key '{_name(key)}' = {_show(value)}: {why}")

    def missing(self, text: str) -> UncertaintyError:
        return UncertaintyError(f"{self.source}: missing key {text}")


def _parse(data: Mapping[str, Any], source: str) -> Uncertainty:
    fail = _Fail(source)

    if not isinstance(data, Mapping):
        raise UncertaintyError(f"{source}: must be a table, got {type(data).__name__}")
    allowed = ("description", "params", "initial", "wind")
    for k, v in data.items():
        if k not in allowed:
            raise UncertaintyError(f"{source}: unknown key '{_name(k)}' = {_show(v)} (allowed: {', '.join(allowed)})")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise fail("description", description, "must be a string")
    for k in ("params", "initial", "wind"):
        if k in data and not isinstance(data[k], Mapping):
            raise fail(k, data[k], "must be a table")

    params = []
    sec = data.get("params", {})
    for k, v in sec.items():
        if k not in _PARAM_NAMES:
            raise UncertaintyError(f"{source}: unknown key 'params.{_name(k)}' = {_show(v)} "
                                   f"(vehicle parameters: {', '.join(_PARAM_NAMES)})")
    for k in _PARAM_NAMES:
        if k in sec:
            params.append((k, _distribution(sec[k], f"params.{k}", fail, relative=True)))

    initial = {}
    sec = data.get("initial", {})
    for k, v in sec.items():
        base, deg = (k[:-4], True) if k.endswith("_deg") else (k, False)
        if base not in STATE_NAMES or (deg and base not in _ANGLE_STATES):
            raise UncertaintyError(f"{source}: unknown key 'initial.{_name(k)}' = {_show(v)} (states: {', '.join(STATE_NAMES)}; "
                                   f"angles and rates also as {', '.join(s + '_deg' for s in _ANGLE_STATES)})")
        if base in initial:
            raise fail(f"initial.{k}", v, f"state '{base}' is given twice (as '{base}' and '{base}_deg')")
        d = _distribution(v, f"initial.{k}", fail, relative=False)
        initial[base] = _scaled(d, _DEG) if deg else d
    initial_t = tuple((s, initial[s]) for s in STATE_NAMES if s in initial)

    wind, disc = [], None
    sec = data.get("wind", {})
    for k, v in sec.items():
        if k not in ("x", "y", "z", "disc"):
            raise UncertaintyError(f"{source}: unknown key 'wind.{_name(k)}' = {_show(v)} (allowed: x, y, z, disc)")
    if "disc" in sec:
        v = sec["disc"]
        if not isinstance(v, Mapping):
            raise fail("wind.disc", v, "must be a table like {radius = 2.0}")
        for kk, vv in v.items():
            if kk != "radius":
                raise UncertaintyError(f"{source}: unknown key 'wind.disc.{_name(kk)}' = {_show(vv)} (allowed: radius)")
        if "radius" not in v:
            raise fail.missing("'wind.disc.radius' (m/s)")
        disc = _number(v["radius"], "wind.disc.radius", fail)
        if not disc > 0.0:
            raise fail("wind.disc.radius", disc, "must be > 0")
        for axis in ("x", "y"):
            if axis in sec:
                raise fail(f"wind.{axis}", sec[axis], "give either 'wind.disc' or per-axis 'wind.x' / 'wind.y', not both")
    for axis in ("x", "y", "z"):
        if axis in sec:
            wind.append((axis, _distribution(sec[axis], f"wind.{axis}", fail, relative=False)))
    u = Uncertainty(params=tuple(params), initial=initial_t, wind=tuple(wind), wind_disc=disc,
                    description=description, source=source)
    # absolute distributions can be checked now; relative ones when the nominal vehicle is known
    for section, entries in (("params", u.params), ("initial", u.initial), ("wind", u.wind)):
        for k, dist in entries:
            if section == "params" and dist.depends_on_nominal:
                continue
            why = dist.resolve(0.0).problem()
            if why:
                raise fail(f"{section}.{k}", dist.to_dict(), why)
    return u


def _number(v: Any, key: str, fail: _Fail) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise fail(key, v, "must be a real number")
    try:
        v = float(v)
    except OverflowError:  # an integer beyond the float range
        raise fail(key, v, "must be finite") from None
    if not math.isfinite(v):
        raise fail(key, v, "must be finite")
    return v


def _pair(v: Any, key: str, fail: _Fail) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise fail(key, v, "must be [low, high]")
    lo, hi = (_number(x, key, fail) for x in v)
    if not lo < hi:
        raise fail(key, list(v), "must be [low, high] with low < high (bounds inverted)")
    return lo, hi


def _distribution(v: Any, key: str, fail: _Fail, *, relative: bool) -> Distribution:
    if not isinstance(v, Mapping):
        raise fail(key, v, 'must be a table like {dist = "uniform", rel = 0.1}' if relative
                   else 'must be a table like {dist = "uniform", half_width = 0.2}')
    if "dist" not in v:
        raise fail.missing(f"'{key}.dist' in {_show(v)} (one of {', '.join(k.value for k in DistKind)})")
    kind_s = v["dist"]
    if not isinstance(kind_s, str) or kind_s not in tuple(k.value for k in DistKind):
        raise fail(f"{key}.dist", kind_s, f"unknown distribution; choices: {', '.join(k.value for k in DistKind)}")
    kind = DistKind(kind_s)
    if kind is DistKind.LOGNORMAL and not relative:
        raise fail(f"{key}.dist", kind_s, "a log-normal distribution is for vehicle parameters only, not for offsets")
    own = tuple(k for k in _KEYS[kind] if relative or k not in _RELATIVE)
    allowed = own + (("bounds", "rel_bounds") if relative else ("bounds",))
    for k, x in v.items():
        if k != "dist" and k not in allowed:
            raise fail(f"{key}.{k}", x, f"unknown key for dist = '{kind.value}' (allowed: {', '.join(allowed)})")
    values = {k: _number(v[k], f"{key}.{k}", fail) for k in own if k in v}

    def need(*alternatives: str) -> None:
        given = [a for a in alternatives if a in values]
        if len(given) > 1:
            raise fail(f"{key}.{given[1]}", values[given[1]], f"give only one of {', '.join(repr(a) for a in alternatives)}")
        if not given:
            raise fail.missing(f"'{key}.{alternatives[0]}'"
                               + (f" (or {', '.join(repr(a) for a in alternatives[1:])})" if len(alternatives) > 1 else ""))

    def positive(k: str) -> None:
        if k in values and not values[k] > 0.0:
            raise fail(f"{key}.{k}", values[k], "must be > 0")

    if kind is DistKind.NORMAL:
        if relative:
            need("std", "rel_std")
        else:
            need("std")
        for k in ("std", "rel_std"):
            positive(k)
    elif kind is DistKind.UNIFORM:
        forms = [("low", "high")] + [("half_width",)] + ([("rel",)] if relative else [])
        given = [f for f in forms if any(k in values for k in f)]
        if len(given) > 1:
            raise fail(f"{key}.{given[1][0]}", values[given[1][0]],
                       "give only one of 'low'/'high', 'half_width'" + (", 'rel'" if relative else ""))
        if not given:
            raise fail.missing(f"'{key}.low' and '{key}.high' (or 'half_width'"
                               + (", or 'rel')" if relative else ")"))
        if given[0] == ("low", "high"):
            for k in ("low", "high"):
                if k not in values:
                    raise fail.missing(f"'{key}.{k}'")
            if not values["low"] < values["high"]:
                raise fail(f"{key}.high", values["high"], f"must be > low = {values['low']!r} (bounds inverted)")
        for k in ("half_width", "rel"):
            positive(k)
    else:
        need("sigma")
        for k in ("sigma", "median"):
            positive(k)
    bounds = _pair(v["bounds"], f"{key}.bounds", fail) if "bounds" in v else None
    rel_bounds = _pair(v["rel_bounds"], f"{key}.rel_bounds", fail) if "rel_bounds" in v else None
    if bounds is not None and rel_bounds is not None:
        raise fail(f"{key}.rel_bounds", list(rel_bounds), "give either 'bounds' or 'rel_bounds', not both")
    return Distribution(kind=kind, values=tuple((k, values[k]) for k in own if k in values),
                        bounds=bounds, rel_bounds=rel_bounds)


def _scaled(d: Distribution, s: float) -> Distribution:
    """``d`` in other units (degrees -> radians): every location and spread times ``s``."""
    bounds = None if d.bounds is None else (d.bounds[0] * s, d.bounds[1] * s)
    return Distribution(kind=d.kind, values=tuple((k, x * s) for k, x in d.values), bounds=bounds)
