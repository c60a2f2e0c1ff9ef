"""Display names of states and inputs (HTML for the page and plotly, mathtext for matplotlib)."""

from __future__ import annotations

from ..state import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

__all__ = ["html", "tex", "unit", "STATE_GROUPS", "INPUT_GROUPS"]

_GREEK = {"phi": "φ", "theta": "θ", "psi": "ψ", "Omega": "Ω", "alpha": "α", "omega": "ω", "gamma": "γ"}
_UNITS = dict(zip(STATE_NAMES, STATE_UNITS)) | dict(zip(INPUT_NAMES, INPUT_UNITS)) | {"t": "s"}

#: State groups of the time plots: (title, names).
STATE_GROUPS = (
    ("body rates", ("p", "q", "r")),
    ("Euler angles", ("phi", "theta", "psi")),
    ("body velocity", ("u", "v", "w")),
    ("inertial position", ("xE", "yE", "zE")),
)
INPUT_GROUPS = (("rotor speeds", INPUT_NAMES[:4]), ("tilts", INPUT_NAMES[4:]))


def _split(name: str) -> tuple[str, str, str]:
    """``"Omega1_cmd"`` -> (``"Omega"``, ``"1"``, ``"_cmd"``); ``"xE"`` -> (``"x"``, ``"E"``, ``""``)."""
    base, _, suffix = name.partition("_")
    suffix = "_" + suffix if suffix else ""
    for g in _GREEK:
        if base.startswith(g) and base[len(g):].isdigit():
            return g, base[len(g):], suffix
    if base in ("xE", "yE", "zE"):
        return base[0], "E", suffix
    return base, "", suffix


def html(name: str) -> str:
    """HTML label: ``phi`` -> ``φ``, ``Omega1`` -> ``Ω<sub>1</sub>``, ``xE`` -> ``x<sub>E</sub>``;
    other names (e.g. controller states ``int_xE``) pass through with their subscripts."""
    base, sub, suffix = _split(name)
    s = _GREEK.get(base, base) + (f"<sub>{sub}</sub>" if sub else "")
    if suffix:
        s += {"_cmd": " (cmd)", "_ref": " (ref)"}.get(suffix, suffix.replace("_", " "))
    return s


def tex(name: str) -> str:
    """matplotlib mathtext label, e.g. ``$\\Omega_{1}$``."""
    base, sub, suffix = _split(name)
    if not sub and base not in _GREEK and base not in _UNITS:
        return name
    b = ("\\" + base) if base in _GREEK else base
    s = f"${b}_{{{sub}}}$" if sub else f"${b}$"
    return s + ({"_cmd": " (cmd)", "_ref": " (ref)"}.get(suffix, suffix.replace("_", " ")) if suffix else "")


def unit(name: str, units: dict[str, str] | None = None) -> str:
    """Unit of a state or input name (or of ``units[name]`` when given there)."""
    if units and units.get(name):
        return units[name]
    base = name.split("_")[0]
    return _UNITS.get(name, _UNITS.get(base, ""))
