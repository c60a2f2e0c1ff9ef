"""The report's "Robustness" section, read from a ``tiltquad robustness`` folder (``robustness.json``).

The folder is untrusted like every result folder: ``robustness.json`` must be a regular file of
at most :data:`~tiltquad.report._load.MAX_JSON_BYTES`; numbers are taken with
:func:`~tiltquad.report._load.finite_or_none` (anything else shows as "—"), strings are escaped by
the template, arrays are used only when they are lists of numbers of matching lengths.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from markupsafe import escape

from ._load import DocumentRun, finite_or_none, has_result_file, read_json_document
from ._tables import MAX_TEXT, rows as _rows

__all__ = ["ROBUSTNESS_FILE", "RobustnessRun", "is_robustness_dir", "load_robustness", "robustness_section"]

ROBUSTNESS_FILE = "robustness.json"
_MAX_POINTS = 200_000


class RobustnessRun(DocumentRun):
    """A loaded robustness folder (``path``, ``doc``: its ``robustness.json``)."""


def is_robustness_dir(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a folder with a ``robustness.json`` (a link counts: loading refuses it)."""
    return has_result_file(path, ROBUSTNESS_FILE)


def load_robustness(path: str | os.PathLike) -> RobustnessRun:
    """Read ``robustness.json`` of a folder; InputError (one line naming the file) if malformed."""
    doc = read_json_document(Path(path) / ROBUSTNESS_FILE, lambda d: isinstance(d.get("margins_input"), Mapping),
                             "an object with a 'margins_input' object (a tiltquad robustness run)")
    return RobustnessRun(path=Path(path), doc=doc)


def _numbers(v: Any) -> list[float] | None:
    if not isinstance(v, list) or not 0 < len(v) <= _MAX_POINTS:
        return None
    out = [finite_or_none(x) for x in v]
    return out


def _gain(v: Any) -> list[float | None]:
    """A gain pair; ``"inf"`` stays infinite."""
    if not isinstance(v, list) or len(v) != 2:
        return [None, None]
    return [float("inf") if g == "inf" else finite_or_none(g) for g in v]


def _disk_figure(m: Mapping):
    import plotly.graph_objects as go

    w, a = _numbers(m.get("frequencies")), _numbers(m.get("alpha_curve"))
    if w is None or a is None or len(w) != len(a):
        return None
    fig = go.Figure(go.Scatter(x=w, y=a, mode="lines", name="all channels (simultaneous)"))
    fig.add_hline(y=2.0 / 3.0, line_dash="dash", line_color="red", annotation_text="gain [0.5, 2]")
    fig.update_layout(title="Simultaneous input disk margin vs frequency", height=360,
                      xaxis={"type": "log", "title": "frequency [rad/s]"},
                      yaxis={"title": "disk margin α", "range": [0, 3]})
    return fig


def _map_figure(key: str, mp: Mapping):
    import plotly.graph_objects as go

    names = [n for n in mp if n != "recovered"]
    rec = mp.get("recovered")
    if len(names) != 2 or not isinstance(rec, list):
        return None
    a, b = (_numbers(mp.get(n)) for n in names)
    if a is None or b is None or len(rec) != len(a) or any(not isinstance(r, list) or len(r) != len(b) for r in rec):
        return None
    z = [[1.0 if v is True else 0.0 for v in row] for row in rec]
    names = [escape(str(n)[:60]) for n in names]  # keys of the file: plotly reads tags in its text
    fig = go.Figure(go.Heatmap(x=b, y=a, z=z, zmin=0, zmax=1, colorscale=[[0, "#d62728"], [1, "#2ca02c"]],
                               showscale=False))
    fig.update_layout(title=f"Recovered in 3 s: {names[0]} vs {names[1]} (green)", height=340,
                      xaxis={"title": f"{names[1]} offset [SI]"}, yaxis={"title": f"{names[0]} offset [SI]"})
    return fig


def robustness_section(k: int, run: RobustnessRun, add: Callable[[Any], str | None]) -> dict:
    """Template data of one robustness folder; ``add`` registers a plotly figure, returns its id."""
    d = run.doc
    m = d["margins_input"]
    loops = m.get("loops") if isinstance(m.get("loops"), Mapping) else {}
    rows = _rows(loops, lambda kv: {"name": str(kv[0])[:MAX_TEXT], "alpha": finite_or_none(kv[1].get("alpha")),
                                    "gain": _gain(kv[1].get("gain")), "phase": finite_or_none(kv[1].get("phase_deg")),
                                    "omega": finite_or_none(kv[1].get("omega"))} if isinstance(kv[1], Mapping) else None,
                 "loops", name="", alpha=None, gain=None, phase=None, omega=None)
    mimo = {"alpha": finite_or_none(m.get("alpha")), "alpha_upper": finite_or_none(m.get("alpha_upper")),
            "gain": _gain(m.get("gain")), "phase": finite_or_none(m.get("phase_deg")),
            "omega": finite_or_none(m.get("omega")), "dt": finite_or_none(m.get("dt")),
            "actuators": str(m.get("actuators", ""))[:300]}
    w = d.get("worst_case") if isinstance(d.get("worst_case"), Mapping) else {}
    box = w.get("box") if isinstance(w.get("box"), Mapping) else {}
    vertex = w.get("vertex") if isinstance(w.get("vertex"), Mapping) else {}
    def bound(n, k):
        return finite_or_none(box[n][k]) if isinstance(box.get(n), list) and len(box[n]) == 2 else None

    worst = _rows(vertex, lambda kv: {"name": str(kv[0])[:MAX_TEXT], "value": finite_or_none(kv[1]),
                                      "lo": bound(kv[0], 0), "hi": bound(kv[0], 1)},
                  "parameters", name="", value=None, lo=None, hi=None)
    s = d.get("sampled_region") if isinstance(d.get("sampled_region"), Mapping) else {}
    reach = s.get("axis_reach") if isinstance(s.get("axis_reach"), Mapping) else {}
    cert = d.get("certified_region") if isinstance(d.get("certified_region"), Mapping) else {}
    offs = cert.get("axis_offsets") if isinstance(cert.get("axis_offsets"), Mapping) else {}
    ratio = d.get("ratio_certified_to_sampled") if isinstance(d.get("ratio_certified_to_sampled"), Mapping) else {}
    def pair(v, k):
        return finite_or_none(v[k]) if isinstance(v, list) and len(v) == 2 else None

    region = _rows(reach, lambda kv: {"name": str(kv[0])[:MAX_TEXT], "lo": pair(kv[1], 0), "hi": pair(kv[1], 1),
                                      "certified": finite_or_none(offs.get(kv[0])),
                                      "ratio": finite_or_none(ratio.get(kv[0]))},
                   "parameters", name="", lo=None, hi=None, certified=None, ratio=None)
    figs = [add(_disk_figure(m))]
    maps = s.get("maps") if isinstance(s.get("maps"), Mapping) else {}
    figs += [add(_map_figure(str(key), mp)) for key, mp in list(maps.items())[:8] if isinstance(mp, Mapping)]
    return {"index": k, "name": run.name, "slug": f"robustness-{k + 1}", "path": str(run.path), "loops": rows,
            "mimo": mimo, "worst": worst, "worst_value": finite_or_none(w.get("value")),
            "worst_start": finite_or_none(w.get("start_value")), "worst_method": str(w.get("method", ""))[:500],
            "region": region, "fraction": finite_or_none(s.get("fraction")), "n_flights": s.get("n_flights"),
            "certified_c": finite_or_none(cert.get("c")), "figures": [f for f in figs if f]}
