"""The flight report: one self-contained HTML page built from result folders.

:func:`build_report` only *reads* what the library wrote (``trajectory.csv``, ``summary.json`` and
the optional ``linear.json``, ``analysis.json``, ``lqr.json``, ``linear_vs_nonlinear.csv``; for a
Monte Carlo folder ``manifest.json``, ``summary.json`` and ``results.parquet``); it never flies
anything and computes no statistics (a Monte Carlo section shows ``summary.json``'s). Every script and style is embedded (plotly's bundle in one ``<script>``),
so the page opens offline and makes no network request. Equations are MathML.

Result folders are untrusted: every string read from them is HTML-escaped (names get markup only
when tiltquad generates them, see :mod:`.labels`), JSON embedded in ``<script>`` has every ``<``,
``>`` and ``&`` written as a ``\\u`` escape, and the page carries a Content-Security-Policy
(:func:`content_security_policy`) under which only the page's own two scripts run (by their
SHA-256), inline event handlers and ``javascript:`` URLs do not, and nothing is fetched from
anywhere. plotly.js and the figures are embedded deflated (:mod:`._pack`): 9 MB became about 3.
"""

from __future__ import annotations

import datetime as _dt
import functools
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jinja2
import plotly.io as pio
from plotly.io.json import to_json_plotly
from markupsafe import Markup

from .._format import complex_str
from .._io import atomic_write_text
from ..errors import InputError
from ..params import VehicleParams
from . import labels
from ._errata import errata_rows
from ._load import MonteCarloRun, Run, load_folder
from ._pack import pack_figures, plotly_js_packed, sha256_source
from .allocation_section import AllocationRun, allocation_section
from .documents import document_loader
from .envelope_section import EnvelopeRun, envelope_section, recovery_rows
from .mathml import inline_markdown, to_mathml
from .fidelity_section import fidelity_sections
from .robustness_section import RobustnessRun, robustness_section
from .sections import (Context, analyze_dict, as_complex, controller_section, flight_section, linear_section,
                       montecarlo_section, num, params_from_summary, slugify)
from .vehicle import derived_quantities, parameter_rows
from .viewer import MAX_FRAMES

__all__ = ["build_report", "render_report", "content_security_policy", "REPORT_NAME"]

REPORT_NAME = "report.html"


# ------------------------------------------------------------------------------ public API
def build_report(dirs: Sequence[str | os.PathLike], *, params: VehicleParams | str | os.PathLike | None = None,
                 out: str | os.PathLike, title: str | None = None, max_frames: int = MAX_FRAMES,
                 force: bool = False) -> Path:
    """Write the flight report of the simulation folders ``dirs`` to ``out/report.html``.

    Parameters
    ----------
    dirs : sequence of paths
        Output folders of ``tiltquad simulate`` (each with ``trajectory.csv``; ``summary.json``,
        ``linear.json``, ``analysis.json``, ``lqr.json``, ``linear_vs_nonlinear.csv`` optional)
        and/or of ``tiltquad montecarlo`` (recognised by their ``manifest.json``; each gets a
        "Monte Carlo" section). May be empty: the page then shows the vehicle, the model and the
        level-hover linear model.
    params : VehicleParams or path to a vehicle TOML file, optional
        The vehicle shown. Default: the ``params`` of the first ``summary.json`` that has them,
        else the default preset. A TOML file's comments are shown as the values' sources.
    out : path
        Folder to write ``report.html`` into (created); a path ending in ``.html`` is the file itself.
    title : str, optional
    max_frames : int
        Largest number of animation frames per 3D viewer.
    force : bool
        Replace the file even where it is not a tiltquad report (its ``<meta name="generator">``):
        without it, someone else's file of that name is refused (:func:`check_report_target`).

    Returns
    -------
    Path
        The report file.

    Raises
    ------
    InputError
        A folder is missing or a result file is malformed (the message names it); the report
        file exists and is not a tiltquad report (and ``force`` is false).
    ParamsError
        ``params`` is not a valid vehicle.
    """
    path = check_report_target(out, force=force)
    runs = [(document_loader(d) or load_folder)(d) for d in dirs]
    text = render_report(runs, params=params, title=title, max_frames=max_frames)
    return atomic_write_text(path, text)


def check_report_target(out: str | os.PathLike, *, force: bool = False) -> Path:
    """The report file of ``out`` (:func:`build_report`), refused in one line (:class:`InputError`)
    where it is a symbolic link, not a regular file, or (unless ``force``) a file that is not a
    tiltquad report: only a page whose first 4 kB hold ``<meta name="generator" content="tiltquad``
    is replaced."""
    out = Path(out)
    path = out if out.suffix.lower() in (".html", ".htm") else out / REPORT_NAME
    if path.is_symlink() or (path.exists() and not path.is_file()):
        raise InputError(f"{str(path)!r}: is a symbolic link or not a regular file; give another output folder")
    if path.exists() and not force:
        with open(path, "rb") as f:
            head = f.read(4096)
        if b'<meta name="generator" content="tiltquad' not in head:
            raise InputError(f"{str(path)!r}: exists and is not a tiltquad report; choose another folder or pass "
                             "--force to replace it")
    return path


def render_report(runs: Sequence[Run | MonteCarloRun], *, params: VehicleParams | str | os.PathLike | None = None,
                  title: str | None = None, max_frames: int = MAX_FRAMES) -> str:
    """The report page for loaded runs (flights and Monte Carlo campaigns), as HTML text (see
    :func:`build_report`)."""
    envs = [r for r in runs if isinstance(r, EnvelopeRun)]
    allocs = [r for r in runs if isinstance(r, AllocationRun)]
    runs = [r for r in runs if not isinstance(r, (EnvelopeRun, AllocationRun))]
    robs = [r for r in runs if isinstance(r, RobustnessRun)]
    mcs = [r for r in runs if isinstance(r, MonteCarloRun)]
    runs = [r for r in runs if not isinstance(r, (MonteCarloRun, RobustnessRun))]
    P, toml_text, origin = _resolve_params(params, runs)
    ctx = Context()
    page: dict[str, Any] = {
        "title": title or "tiltquad flight report",
        "generated": _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        "version": _version(),
        "params_origin": origin,
    }
    page["vehicle"] = _vehicle_section(P, toml_text, runs)
    page["model"] = _model_section()
    design_lin, design_an, lin_origin = _design_linear(runs, P)
    page["linear"] = linear_section(design_lin, design_an, lin_origin, ctx)
    design_lqr = next(((r.lqr, r) for r in runs if r.lqr is not None), None)
    page["controller"] = (controller_section(design_lqr[0], design_lin, ctx, origin=str(design_lqr[1].path))
                          if design_lqr else None)
    page["flights"] = [flight_section(k, r, P, design_lin, design_lqr[0] if design_lqr else None, ctx, max_frames)
                       for k, r in enumerate(runs)]
    page["montecarlo"] = [montecarlo_section(k, m, ctx) for k, m in enumerate(mcs)]
    page["robustness"] = [robustness_section(k, r, ctx.add) for k, r in enumerate(robs)]
    page["envelope"] = [envelope_section(k, e, ctx.add) for k, e in enumerate(envs)]
    page["recoveries"] = recovery_rows(runs, page["flights"])
    page["fidelity"] = fidelity_sections(runs, ctx.add)
    page["allocation"] = [allocation_section(k, a, ctx.add) for k, a in enumerate(allocs)]
    page["figures_packed"] = pack_figures(ctx.figures)
    page["n_figures"] = len(ctx.figures)
    page["plotly_template"] = _json_script(pio.templates["plotly_white"].to_plotly_json())
    page["plotly_packed"], plotly_hash = plotly_js_packed()
    page["css"] = Markup(_asset("report.css"))
    page["report_js"] = Markup(_asset("report.js"))
    page["csp"] = content_security_policy([page["report_js"]], hashes=[plotly_hash])
    return _environment().get_template("report.html.j2").render(**page)


def content_security_policy(scripts: Sequence[str], *, hashes: Sequence[str] = ()) -> str:
    """The page's Content-Security-Policy: nothing but the given inline ``scripts`` (allowed by
    their SHA-256) and the scripts of the given CSP ``hashes`` (``'sha256-…'``: plotly.js, which
    the page's script inflates and inserts, see :mod:`._pack`) runs, and nothing is loaded from
    anywhere.

    ``default-src 'none'`` (so ``connect-src``, ``frame-src``, ``font-src``, ``object-src`` ... are
    ``'none'`` too, spelled out for the ones that matter), no ``'unsafe-inline'`` or
    ``'unsafe-eval'`` for scripts, hence no inline event handler (``onerror=...``) and no
    ``javascript:`` URL runs. Styles are ``'unsafe-inline'``: plotly.js sets ``style`` attributes,
    and a style can load nothing here (images only from ``data:`` and ``blob:``, which plotly's
    "download plot" button uses). ``base-uri`` and ``form-action`` are not covered by
    ``default-src`` and are ``'none'``."""
    sources = " ".join([sha256_source(s) for s in scripts] + list(hashes))
    return ("default-src 'none'; "
            f"script-src {sources}; "
            "style-src 'unsafe-inline'; img-src data: blob:; "
            "connect-src 'none'; font-src 'none'; object-src 'none'; frame-src 'none'; worker-src 'none'; "
            "base-uri 'none'; form-action 'none'")


# ------------------------------------------------------------------------------ helpers
def _json_script(obj: Any) -> Markup:
    """JSON safe inside ``<script type="application/json">``: ``<``, ``>`` and ``&`` (which occur
    only inside JSON strings) are written ``\\u003c``, ``\\u003e``, ``\\u0026``, so no ``</script>``
    or ``<!--`` can occur, whatever the strings hold; ``JSON.parse`` reads the same strings."""
    text = to_json_plotly(obj) if not isinstance(obj, str) else obj
    return Markup(text.replace("&", "\\u0026").replace("<", "\\u003c").replace(">", "\\u003e"))


def _html_newlines(text: str) -> str:
    """Line ends as an HTML parser hands them to the script (CR LF and CR become LF), so the
    script's CSP hash matches what the browser hashes."""
    if "\0" in text:
        raise RuntimeError("an embedded script must not contain NUL characters")
    return text.replace("\r\n", "\n").replace("\r", "\n")


@functools.lru_cache(maxsize=None)
def _asset(name: str) -> str:
    from importlib import resources

    text = _html_newlines(resources.files("tiltquad.report").joinpath("templates", name).read_text("utf-8"))
    if re.search(r"</(script|style)", text, re.IGNORECASE):
        raise RuntimeError(f"report asset {name} must not contain a closing script or style tag")
    return text


@functools.lru_cache(maxsize=1)
def _environment() -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.PackageLoader("tiltquad.report", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"], default_for_string=True,
                                                                 default=True),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["num"] = num
    env.filters["label"] = lambda n: Markup(labels.html(str(n)))  # escaped there unless a tiltquad name
    env.filters["slug"] = slugify
    env.filters["cplx"] = lambda z: complex_str(as_complex(z))
    return env


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("tiltquad")
    except Exception:  # noqa: BLE001 - metadata is cosmetic here
        from .. import __version__

        return __version__


def _resolve_params(params, runs: Sequence[Run]) -> tuple[VehicleParams, str | None, str]:
    if isinstance(params, VehicleParams):
        return params, None, "the VehicleParams given to build_report"
    if params is not None:
        from .vehicle import read_params_file

        P, text = read_params_file(params)
        return P, text, f"file {params}"
    why = ""
    for r in runs:
        d = r.summary.get("params")
        if isinstance(d, Mapping):
            problems: list[str] = []
            P = params_from_summary(d, problems)
            if P is not None:
                return P, None, f"{r.path / 'summary.json'}"
            why = why or f" (not the flight's: {r.path / 'summary.json'}: {problems[0]})"
    return VehicleParams.default(), None, "default preset hummingbird-tilt" + why


# ------------------------------------------------------------------------------ sections
#: Actuator-model parameters recorded in summary.json's settings (unit, meaning).
_ACTUATOR = {"kind": ("", "actuator model (ideal: the command is the input; realistic: the lags below)"),
             "tau_up": ("s", "rotor time constant while speeding up"),
             "tau_down": ("s", "rotor time constant while slowing down"),
             "tau_servo": ("s", "tilt servo time constant"),
             "tilt_rate_max": ("rad/s", "largest tilt rate of a servo"),
             "saturate": ("", "commands clipped to ±omega_max and ±alpha_max")}


def _actuator_rows(runs: Sequence[Run]) -> list[dict]:
    """The actuator model of the first flight that records one (``settings.actuators``)."""
    for r in runs:
        act = (r.summary.get("settings") or {}).get("actuators") if isinstance(r.summary.get("settings"), Mapping) else None
        if isinstance(act, Mapping):
            return [{"name": k, "value": act[k], "unit": u, "description": d,
                     "source": f"actuator model of {r.path / 'summary.json'} (settings.actuators)"}
                    for k, (u, d) in _ACTUATOR.items() if k in act and isinstance(act[k], (str, int, float, bool))]
    return []


def _vehicle_section(P: VehicleParams, toml_text: str | None, runs: Sequence[Run] = ()) -> dict:
    rows, notes = parameter_rows(P, toml_text=toml_text)
    rows = list(rows) + _actuator_rows(runs)
    deg = {"alpha_max": math.degrees(P.alpha_max)}
    return {"rows": rows, "notes": " ".join(notes), "derived": derived_quantities(P), "deg": deg}


@functools.lru_cache(maxsize=1)
def _equations_mathml() -> tuple[tuple[str, str, Markup], ...]:
    from .. import symbolic

    out = []
    for number, eq_title, latex in symbolic.equations("latex"):
        # equations printed side by side (",\qquad") get a line each, so wide ones (the 3x3
        # products of eq. 18) are not cut at the page width
        parts = latex.split(r",\qquad ")
        lines = [to_mathml(part + ("," if k < len(parts) - 1 else ""), display=True) for k, part in enumerate(parts)]
        out.append((number, eq_title, Markup("".join(lines))))
    return tuple(out)


def _model_section() -> dict:
    errata = [{"eq": e.eq, "used": e.used, "finding": Markup(inline_markdown(e.finding)),
               "tests": Markup(inline_markdown(e.tests)), "ok": e.used.startswith("yes")} for e in errata_rows()]
    return {"equations": _equations_mathml(), "errata": errata}


def _design_linear(runs: Sequence[Run], P: VehicleParams):
    """The linear model shown in the design sections: the first run's ``linear.json``, else the
    level-hover model of ``P`` (linearization is not a flight; this keeps a report of no runs whole)."""
    for r in runs:
        if r.linear is not None:
            an = r.analysis
            origin = str(r.path / "linear.json")
            if an is None:
                an = analyze_dict(r.linear)
                origin += " (analysis computed from it)"
            return r.linear, an, origin
    from ..analysis import analyze
    from ..linearize import linearize
    from ..trim import hover
    from ..errors import TiltquadError

    try:
        lin = linearize(P, hover(P), states="reduced")
    except TiltquadError as exc:
        return None, None, f"no linear model: {exc}"
    return (lin.to_dict(), analyze(lin).to_dict(),
            "computed for this report: level hover of the vehicle above, reduced states of eq. 19 (no run folder held linear.json)")
