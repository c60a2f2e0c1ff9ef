"""The flight report: one self-contained HTML page (plotly, MathML, a 3D viewer) and static
figures for papers (matplotlib), built from the files ``tiltquad simulate`` writes (and the
Monte Carlo folders of ``tiltquad montecarlo``, shown in their own section).

Generation only reads results; it never flies anything::

    from tiltquad.report import build_report, build_static
    build_report(["out/hover", "out/sideways"], out="out")     # -> out/report.html
    build_static(["out/sideways"], "out/figures")              # -> PNG + SVG per flight

:func:`write_run` writes the run folder of a flown scenario (what ``tiltquad simulate`` does).

Needs plotly, jinja2 and latex2mathml (the page) and matplotlib (static figures); the page itself
needs only a browser (MathML and WebGL), no network.
"""

from __future__ import annotations

import importlib

# Names are imported on first use (PEP 562): ``tiltquad simulate`` needs only the folder writer
# (numpy), not plotly, jinja2 and matplotlib, which cost about a second to import.
_WHERE = {
    "build_report": ".html", "render_report": ".html", "REPORT_NAME": ".html",
    "build_static": ".static",
    "write_run": ".run_folder",
    "load_run": "._load", "load_montecarlo": "._load", "load_folder": "._load", "is_montecarlo_dir": "._load",
    "read_csv": "._load", "Run": "._load", "MonteCarloRun": "._load", "Table": "._load",
}

__all__ = ["build_report", "render_report", "build_static", "write_run", "load_run", "load_montecarlo",
           "load_folder", "is_montecarlo_dir", "read_csv", "Run", "MonteCarloRun", "Table", "REPORT_NAME"]


def __getattr__(name: str):
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name], __name__), name)
        globals()[name] = value
        return value
    from .._lazy import submodule

    return submodule(__name__, name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
