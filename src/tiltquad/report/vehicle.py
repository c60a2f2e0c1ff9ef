"""The vehicle section's data: parameter sources (from the TOML comments) and derived quantities."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ..errors import TrimError
from ..params import PARAM_DESCRIPTIONS, PARAM_UNITS, VehicleParams

__all__ = ["ParamRow", "Derived", "param_sources", "parameter_rows", "max_tilted_hover", "derived_quantities"]

_LINE = re.compile(r"^\s*(?P<key>[A-Za-z_][A-Za-z0-9_]*)\s*=\s*(?P<value>[^#]*?)\s*(?:#\s*(?P<comment>.*))?$")


def _preset_text(name: str = "hummingbird-tilt") -> str:
    return resources.files("tiltquad").joinpath(f"presets/{name}.toml").read_text("utf-8")


def param_sources(text: str | None = None) -> tuple[dict[str, str], list[str]]:
    """Sources of a vehicle TOML file's values, read from its comments.

    Each value line is ``key = value  # unit  source``; the unit (the one in
    :data:`tiltquad.params.PARAM_UNITS`) is removed from the comment and the rest is the source.
    Comment lines before the first key are the file's notes (e.g. abbreviations).

    Parameters
    ----------
    text : str, optional
        The TOML text (default: the ``hummingbird-tilt`` preset).

    Returns
    -------
    (sources, notes) : ({key: source}, [note lines])
    """
    text = _preset_text() if text is None else text
    sources: dict[str, str] = {}
    notes: list[str] = []
    for line in text.splitlines():
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            if not sources:
                notes.append(s.lstrip("#").strip())
            continue
        m = _LINE.match(line)
        if not m or not m.group("comment"):
            continue
        key, comment = m.group("key"), m.group("comment").strip()
        unit = PARAM_UNITS.get(key)
        if unit and comment.startswith(unit):
            comment = comment[len(unit):].strip()
        sources[key] = comment
    return sources, notes


@dataclass(frozen=True, kw_only=True)
class ParamRow:
    name: str
    value: float
    unit: str
    description: str
    source: str


def parameter_rows(params: VehicleParams, *, toml_text: str | None = None) -> tuple[list[ParamRow], list[str]]:
    """One row per parameter with unit, meaning and source, plus the source file's notes.

    With ``toml_text`` (the file the parameters came from) the sources are that file's comments;
    otherwise a value equal to the default preset's takes the preset's source, and a differing
    one is marked as such.
    """
    preset_sources, preset_notes = param_sources()
    if toml_text is not None:
        sources, notes = param_sources(toml_text)
    else:
        sources, notes = {}, []
    preset = VehicleParams.default().to_dict()
    rows = []
    for k, v in params.to_dict().items():
        if k in sources:
            src = sources[k]
        elif v == preset[k]:
            src = preset_sources.get(k, "")
            notes = notes or preset_notes
        else:
            src = f"user value (preset hummingbird-tilt: {preset[k]:.6g} {PARAM_UNITS[k]})"
        rows.append(ParamRow(name=k, value=v, unit=PARAM_UNITS[k], description=PARAM_DESCRIPTIONS[k], source=src))
    return rows, notes


def _hover_ok(params: VehicleParams, attitude) -> str | None:
    """``None`` if :func:`tiltquad.trim` holds the attitude at rest, else the TrimError's message."""
    from ..trim import trim

    try:
        trim(params, attitude=attitude)
    except TrimError as exc:
        return str(exc)
    return None


def max_tilted_hover(params: VehicleParams, axis: str = "pitch", *, tol: float = 1e-10) -> tuple[float, str]:
    """Largest pitch (or roll) angle at which the vehicle can hover, rad, by bisection on trim.

    Returns
    -------
    (angle, reason) : (float, str)
        The angle to ``tol`` rad and the :class:`~tiltquad.TrimError` message just beyond it
        (``""`` if every angle below 90° trims).
    """
    if axis not in ("pitch", "roll"):
        raise ValueError(f"axis must be 'pitch' or 'roll', got {axis!r}")

    def att(a):
        return (0.0, a, 0.0) if axis == "pitch" else (a, 0.0, 0.0)

    lo, hi = 0.0, math.pi / 2 * (1 - 1e-12)
    if _hover_ok(params, att(lo)) is not None:
        return math.nan, _hover_ok(params, att(lo)) or ""
    reason = _hover_ok(params, att(hi))
    if reason is None:
        return hi, ""
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        r = _hover_ok(params, att(mid))
        if r is None:
            lo = mid
        else:
            hi, reason = mid, r
    return lo, reason


@dataclass(frozen=True, kw_only=True)
class Derived:
    name: str
    value: float
    unit: str
    formula: str


def derived_quantities(params: VehicleParams) -> list[Derived]:
    """Hover speed, hover thrust per rotor, thrust-to-weight and the largest tilted-hover attitudes."""
    P = params
    pitch, why_p = max_tilted_hover(P, "pitch")
    roll, why_r = max_tilted_hover(P, "roll")
    return [
        Derived(name="hover rotor speed |Ωₕ|", value=P.hover_speed, unit="rad/s",
                formula=f"√(m g / (4 kₚ)); {100 * P.hover_speed / P.omega_max:.1f} % of Ω_max"),
        Derived(name="hover thrust per rotor", value=P.m * P.g / 4, unit="N", formula="m g / 4"),
        Derived(name="thrust-to-weight", value=P.thrust_to_weight, unit="-", formula="4 kₚ Ω_max² / (m g)"),
        Derived(name="maximum tilted-hover pitch", value=math.degrees(pitch), unit="deg",
                formula="bisection on trim(attitude=(0, theta, 0)); beyond it: " + (why_p or "none")),
        Derived(name="maximum tilted-hover roll", value=math.degrees(roll), unit="deg",
                formula="bisection on trim(attitude=(phi, 0, 0)); beyond it: " + (why_r or "none")),
    ]


def read_params_file(path: str | Path) -> tuple[VehicleParams, str]:
    """A vehicle TOML file's parameters and its text (for the sources), from one guarded read."""
    from .._io import parse_toml, read_text
    from ..errors import ParamsError
    from ..params import VehicleParams

    path = Path(path)
    text = read_text(path, "parameter file", ParamsError)
    return VehicleParams.from_dict(parse_toml(text, str(path), ParamsError), source=str(path)), text
