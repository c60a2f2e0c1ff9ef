"""Display names of states and inputs (HTML for the page and plotly, mathtext for matplotlib).

Names come from result files, which are untrusted: only names tiltquad itself generates (those of
:mod:`tiltquad.state`, with the suffixes ``_cmd``, ``_ref`` and the prefix ``int_`` of an integral
state) are given markup; every other name is escaped and shown as it is.
"""

from __future__ import annotations

import re

from markupsafe import escape

from ..state import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

__all__ = ["html", "tex", "tex_text", "unit", "STATE_GROUPS", "INPUT_GROUPS"]

_GREEK = {"phi": "φ", "theta": "θ", "psi": "ψ", "Omega": "Ω", "alpha": "α", "omega": "ω", "gamma": "γ"}
_UNITS = dict(zip(STATE_NAMES, STATE_UNITS)) | dict(zip(INPUT_NAMES, INPUT_UNITS)) | {"t": "s"}
_KNOWN = frozenset(STATE_NAMES) | frozenset(INPUT_NAMES)
_SUFFIXES = {"": "", "_cmd": " (cmd)", "_ref": " (ref)"}

#: State groups of the time plots: (title, names).
STATE_GROUPS = (
    ("body rates", ("p", "q", "r")),
    ("Euler angles", ("phi", "theta", "psi")),
    ("body velocity", ("u", "v", "w")),
    ("inertial position", ("xE", "yE", "zE")),
)
INPUT_GROUPS = (("rotor speeds", INPUT_NAMES[:4]), ("tilts", INPUT_NAMES[4:]))


def _known(name: str) -> tuple[str, str, str] | None:
    """(prefix, state or input name, suffix) of a name tiltquad generates, else ``None``:
    ``"Omega1_cmd"`` -> (``""``, ``"Omega1"``, ``"_cmd"``), ``"int_xE"`` -> (``"int_"``, ``"xE"``, ``""``)."""
    if name.startswith("int_") and name[4:] in _KNOWN:
        return "int_", name[4:], ""
    base, sep, suffix = name.partition("_")
    if base in _KNOWN and sep + suffix in _SUFFIXES:
        return "", base, sep + suffix
    return None


def _split(base: str) -> tuple[str, str]:
    """``"Omega1"`` -> (``"Omega"``, ``"1"``); ``"xE"`` -> (``"x"``, ``"E"``); ``"p"`` -> (``"p"``, ``"")``."""
    for g in _GREEK:
        if base.startswith(g) and base[len(g):].isdigit():
            return g, base[len(g):]
    if base in ("xE", "yE", "zE"):
        return base[0], "E"
    return base, ""


def html(name: str) -> str:
    """HTML label (safe to put into a page as markup): ``phi`` -> ``φ``, ``Omega1`` ->
    ``Ω<sub>1</sub>``, ``xE_ref`` -> ``x<sub>E</sub> (ref)``, ``int_xE`` -> ``∫x<sub>E</sub>``; any
    other name is HTML-escaped, character for character."""
    name = str(name)
    parts = _known(name)
    if parts is None:
        return str(escape(name))
    prefix, base, suffix = parts
    g, sub = _split(base)
    return ("∫" if prefix else "") + _GREEK.get(g, g) + (f"<sub>{sub}</sub>" if sub else "") + _SUFFIXES[suffix]


def tex_text(text: str) -> str:
    """Plain text for a matplotlib label: ``$`` escaped, so no mathtext is parsed from it."""
    return str(text).replace("$", r"\$")


def tex(name: str) -> str:
    """matplotlib mathtext label, e.g. ``$\\Omega_{1}$``; any other name as plain text."""
    name = str(name)
    parts = _known(name)
    if parts is None:
        return tex_text(name)
    prefix, base, suffix = parts
    g, sub = _split(base)
    b = ("\\" + g) if g in _GREEK else g
    s = f"${b}_{{{sub}}}$" if sub else f"${b}$"
    return (r"$\int$" if prefix else "") + s + _SUFFIXES[suffix]


def unit(name: str, units: dict[str, str] | None = None) -> str:
    """Unit of a state or input name (or of ``units[name]`` when given there)."""
    if units and units.get(name):
        return units[name]
    base = name.split("_")[0]
    return _UNITS.get(name, _UNITS.get(base, ""))


#: An input's limit is drawn once the input exceeds this fraction of it (the page and the PNGs).
LIMIT_SHOWN = 0.8


def slugify(s: str) -> str:
    """``s`` as an HTML id fragment: lower-case ASCII letters and digits joined by ``-`` (``run`` if none)."""
    return re.sub(r"[^a-z0-9]+", "-", str(s).lower()).strip("-") or "run"
