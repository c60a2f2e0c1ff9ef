"""The flight report: one self-contained HTML page (plotly, MathML, a 3D viewer) and static
figures for papers (matplotlib), built from the files ``tiltquad simulate`` writes (and the
Monte Carlo folders of ``tiltquad montecarlo``, shown in their own section).

Generation only reads results; it never flies anything::

    from tiltquad.report import build_report, build_static
    build_report(["out/hover", "out/sideways"], out="out")     # -> out/report.html
    build_static(["out/sideways"], "out/figures")              # -> PNG + SVG per flight

Needs plotly, jinja2 and latex2mathml (the page) and matplotlib (static figures); the page itself
needs only a browser (MathML and WebGL), no network.
"""

from __future__ import annotations

from ._load import MonteCarloRun, Run, Table, is_montecarlo_dir, load_folder, load_montecarlo, load_run, read_csv
from .html import REPORT_NAME, build_report, render_report
from .static import build_static

__all__ = ["build_report", "render_report", "build_static", "load_run", "load_montecarlo", "load_folder",
           "is_montecarlo_dir", "read_csv", "Run", "MonteCarloRun", "Table", "REPORT_NAME"]
