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

import dataclasses
import datetime as _dt
import functools
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
import plotly.graph_objects as go
import plotly.io as pio
from plotly.io.json import to_json_plotly
from markupsafe import Markup

from .._format import complex_str
from .._io import atomic_write_text
from ..errors import InputError, TiltquadError
from ..params import PARAM_UNITS, VehicleParams
from ..state import INPUT_UNITS, REDUCED_STATE_NAMES, STATE_NAMES, STATE_UNITS
from . import figures, labels
from ._errata import errata_rows
from ._load import MonteCarloRun, Run, finite_or_none, load_folder
from ._pack import pack_figures, plotly_js_packed, sha256_source
from .criteria import check
from .envelope_section import EnvelopeRun, envelope_section, is_envelope_dir, load_envelope
from .mathml import inline_markdown, to_mathml
from .robustness_section import RobustnessRun, is_robustness_dir, load_robustness, robustness_section
from .vehicle import derived_quantities, parameter_rows
from .viewer import MAX_FRAMES, viewer_figure

__all__ = ["build_report", "render_report", "content_security_policy", "REPORT_NAME"]

REPORT_NAME = "report.html"
_UNITS = dict(zip(STATE_NAMES, STATE_UNITS)) | dict(zip(("Omega1", "Omega2", "Omega3", "Omega4",
                                                         "alpha1", "alpha2", "alpha3", "alpha4"), INPUT_UNITS))


# ------------------------------------------------------------------------------ public API
def build_report(dirs: Sequence[str | os.PathLike], *, params: VehicleParams | str | os.PathLike | None = None,
                 out: str | os.PathLike, title: str | None = None, max_frames: int = MAX_FRAMES) -> Path:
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

    Returns
    -------
    Path
        The report file.

    Raises
    ------
    InputError
        A folder is missing or a result file is malformed (the message names it).
    ParamsError
        ``params`` is not a valid vehicle.
    """
    runs = [load_envelope(d) if is_envelope_dir(d) else load_robustness(d) if is_robustness_dir(d) else load_folder(d)
            for d in dirs]
    text = render_report(runs, params=params, title=title, max_frames=max_frames)
    out = Path(out)
    path = out if out.suffix.lower() in (".html", ".htm") else out / REPORT_NAME
    return atomic_write_text(path, text)


def render_report(runs: Sequence[Run | MonteCarloRun], *, params: VehicleParams | str | os.PathLike | None = None,
                  title: str | None = None, max_frames: int = MAX_FRAMES) -> str:
    """The report page for loaded runs (flights and Monte Carlo campaigns), as HTML text (see
    :func:`build_report`)."""
    envs = [r for r in runs if isinstance(r, EnvelopeRun)]
    runs = [r for r in runs if not isinstance(r, EnvelopeRun)]
    robs = [r for r in runs if isinstance(r, RobustnessRun)]
    mcs = [r for r in runs if isinstance(r, MonteCarloRun)]
    runs = [r for r in runs if not isinstance(r, (MonteCarloRun, RobustnessRun))]
    P, toml_text, origin = _resolve_params(params, runs)
    ctx = _Context()
    page: dict[str, Any] = {
        "title": title or "tiltquad flight report",
        "generated": _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        "version": _version(),
        "params_origin": origin,
    }
    page["vehicle"] = _vehicle_section(P, toml_text, runs)
    page["model"] = _model_section()
    design_lin, design_an, lin_origin = _design_linear(runs, P)
    page["linear"] = _linear_section(design_lin, design_an, lin_origin, ctx)
    design_lqr = next(((r.lqr, r) for r in runs if r.lqr is not None), None)
    page["controller"] = (_controller_section(design_lqr[0], design_lin, ctx, origin=str(design_lqr[1].path))
                          if design_lqr else None)
    page["flights"] = [_flight_section(k, r, P, design_lin, design_lqr[0] if design_lqr else None, ctx, max_frames)
                       for k, r in enumerate(runs)]
    page["montecarlo"] = [_montecarlo_section(k, m, ctx) for k, m in enumerate(mcs)]
    page["robustness"] = [robustness_section(k, r, ctx.add) for k, r in enumerate(robs)]
    page["envelope"] = [envelope_section(k, e, ctx.add) for k, e in enumerate(envs)]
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
class _Context:
    """Collects the page's plotly figures: each gets an id (``fig<k>``, its index in the page's
    compressed payload, see :mod:`._pack`)."""

    def __init__(self):
        self.figures: list[dict[str, Any]] = []

    def add(self, fig: go.Figure | None, *, kind: str = "plot", extra: Mapping[str, Any] | None = None) -> str | None:
        if fig is None:
            return None
        fid = f"fig{len(self.figures)}"
        d = fig.to_plotly_json()
        d["layout"].pop("template", None)
        if extra:
            d.update(extra)
        self.figures.append(d)
        return fid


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
    env.filters["num"] = _num
    env.filters["label"] = lambda n: Markup(labels.html(str(n)))  # escaped there unless a tiltquad name
    env.filters["slug"] = slugify
    env.filters["cplx"] = lambda z: complex_str(_as_complex(z))
    return env


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("tiltquad")
    except Exception:  # noqa: BLE001 - metadata is cosmetic here
        from .. import __version__

        return __version__


def slugify(s: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", str(s).lower()).strip("-") or "run"


def _num(v: Any, digits: int = 6) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "NaN"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v == 0:
            return "0"
        return f"{v:.{digits}g}"
    if v is None:
        return "—"
    return str(v)


def _as_complex(v) -> complex:
    if isinstance(v, (list, tuple)):
        return complex(float(v[0]), float(v[1]) if len(v) > 1 else 0.0)
    if isinstance(v, Mapping):
        return complex(float(v.get("re", v.get("real", 0.0))), float(v.get("im", v.get("imag", 0.0))))
    return complex(v)


def _resolve_params(params, runs: Sequence[Run]) -> tuple[VehicleParams, str | None, str]:
    if isinstance(params, VehicleParams):
        return params, None, "given to the report"
    if params is not None:
        from .vehicle import read_params_file

        P, text = read_params_file(params)
        return P, text, f"file {params}"
    for r in runs:
        d = r.summary.get("params")
        if isinstance(d, Mapping):
            P = params_from_summary(d)
            if P is not None:
                return P, None, f"{r.path / 'summary.json'}"
    return VehicleParams.default(), None, "default preset hummingbird-tilt"


def params_from_summary(d: Mapping) -> VehicleParams | None:
    names = [f.name for f in dataclasses.fields(VehicleParams)]
    try:
        return VehicleParams.from_dict({k: d[k] for k in names if k in d}, source="summary.json params")
    except (TiltquadError, TypeError, ValueError, OverflowError):
        return None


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
        out.append((number, eq_title, Markup(to_mathml(latex, display=True))))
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
                an = _analyze_dict(r.linear)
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


def _analyze_dict(lin: Mapping) -> dict | None:
    from ..analysis import analyze
    from ..linearize import LinearModel

    try:
        return analyze(LinearModel.from_json(json.dumps(dict(lin)))).to_dict()
    except (KeyError, ValueError, TypeError, InputError):
        return None


def _matrix(M, rows: Sequence[str], cols: Sequence[str]) -> dict:
    M = np.asarray(M, dtype=np.float64)
    vmax = float(np.max(np.abs(M))) if M.size else 0.0
    cells = [[{"text": _num(float(v), 4), "zero": v == 0.0,
               "w": 0.0 if vmax == 0 else round(math.log10(1 + abs(v) / vmax * 9), 3), "neg": v < 0}
              for v in row] for row in M]
    return {"rows": list(rows), "cols": list(cols), "cells": cells}


def _linear_section(lin: Mapping | None, an: Mapping | None, origin: str, ctx: _Context) -> dict | None:
    if lin is None:
        return {"origin": origin, "missing": True}
    try:
        sn, inn = list(lin["state_names"]), list(lin["input_names"])
        A, B = np.asarray(lin["A"], float), np.asarray(lin["B"], float)
    except (KeyError, TypeError, ValueError):
        return {"origin": origin + " (unreadable: expected state_names, input_names, A, B)", "missing": True}
    x0 = list(lin.get("x0") or [])
    u0 = list(lin.get("u0") or [])
    order_note = ""
    if sorted(sn) == sorted(STATE_NAMES) and A.shape == (12, 12):
        # Shown in the reduced order of eq. 19 with the two extra states last.
        perm = [sn.index(n) for n in REDUCED_STATE_NAMES + ("r", "psi")]
        A, B = A[np.ix_(perm, perm)], B[perm]
        x0 = [x0[k] for k in perm] if len(x0) == 12 else x0
        sn = [sn[k] for k in perm]
        order_note = "full 12-state model, rows and columns in the reduced order of eq. 19 with r and ψ last"
    def op_rows(names, values):
        return [{"name": n, "value": float(v), "unit": _UNITS.get(n, ""),
                 "deg": math.degrees(v) if _UNITS.get(n) == "rad" else None} for n, v in zip(names, values)]
    eig = (an or {}).get("eigenvalues")
    if eig is None:
        eig = [[z.real, z.imag] for z in np.linalg.eigvals(A)]
    eig = [[z.real, z.imag] for z in _sorted_complex(eig)]
    ctrb = []
    for g, c in ((an or {}).get("controllability") or {}).items():
        ctrb.append({"group": g, "inputs": c.get("inputs") or [], "rank": c.get("rank"), "n": c.get("n"),
                     "controllable": c.get("controllable"), "cond": c.get("condition_number"),
                     "modes": [complex_str(_as_complex(z)) for z in c.get("uncontrollable_modes") or []],
                     "states": c.get("uncontrollable_states") or {}})
    obs = (an or {}).get("observability")
    if obs:
        obs = {"outputs": obs.get("outputs") or [], "rank": obs.get("rank"), "n": obs.get("n"),
               "observable": obs.get("observable")}
    meta = lin.get("metadata") or {}
    return {
        "origin": origin, "missing": False, "layout": lin.get("states", ""), "order_note": order_note,
        "op_states": op_rows(sn, x0), "op_inputs": op_rows(inn, u0), "meta": meta,
        "A": _matrix(A, sn, sn), "B": _matrix(B, sn, inn),
        "eigenvalues": [complex_str(_as_complex(z)) for z in eig],
        "eig_fig": ctx.add(figures.eigenvalues_figure(eig)),
        "ctrb": ctrb, "obs": obs,
    }


def _sorted_complex(values) -> list[complex]:
    """Slowest first: by real part, largest first, then by imaginary part (conjugates together,
    the positive one first)."""
    return sorted((_as_complex(v) for v in values), key=lambda z: (-round(z.real, 9), -abs(z.imag), -z.imag))


def _modes(poles: Sequence[complex]) -> list[dict]:
    """Closed-loop modes of continuous-time poles ``s``: one row per real pole or conjugate pair,
    with damping ratio ζ = −Re s / |s|, natural frequency ω_n = |s| (rad/s) and time constant
    τ = −1 / Re s (s; ``None`` when Re s ≥ 0)."""
    rows = []
    for z in _sorted_complex(poles):
        if not (math.isfinite(z.real) and math.isfinite(z.imag)) or z.imag < 0:
            continue  # the negative member of a conjugate pair is the same mode
        wn = abs(z)
        rows.append({"pole": complex_str(z) + (" (pair)" if z.imag > 0 else ""), "zeta": -z.real / wn if wn else None,
                     "wn": wn, "hz": wn / (2 * math.pi), "tau": -1.0 / z.real if z.real < 0 else None})
    return rows


def _controller_section(lqr: Mapping, lin: Mapping | None, ctx: _Context, *, origin: str) -> dict:
    try:
        K = np.asarray(lqr["K"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        return {"origin": origin, "missing": True}
    sn = list(lqr.get("state_names") or [f"x{k + 1}" for k in range(K.shape[1])])
    inn = list(lqr.get("input_names") or [f"u{k + 1}" for k in range(K.shape[0])])
    poles = list(lqr.get("poles") or [])
    dt = lqr.get("dt")
    discrete = isinstance(dt, (int, float)) and not isinstance(dt, bool) and dt > 0
    cont = []
    if discrete:
        # A z-plane plot would crowd every pole next to 1; plot s = ln(z) / dt instead.
        z = np.array([_as_complex(p) for p in poles])
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.log(z.astype(complex)) / float(dt)
        cont = [complex_str(v) for v in _sorted_complex(s)]
        series = [("closed-loop poles, s = ln(z)/dt", [[v.real, v.imag] for v in s if np.isfinite(v)])]
        modes = _modes(s)
    else:
        series = [("closed-loop poles", poles)]
        modes = _modes(poles)
    if lin is not None and lin.get("A") is not None and list(lin.get("state_names", [])) == sn:
        series.append(("open-loop eigenvalues", [[z.real, z.imag] for z in np.linalg.eigvals(np.asarray(lin["A"], float))]))
    extras = []
    for key in ("Q", "R"):
        M = lqr.get(key)
        try:
            M = np.asarray(M, dtype=np.float64)
        except (TypeError, ValueError):
            continue
        if M.ndim == 2 and M.shape[0] == M.shape[1] and np.allclose(M, np.diag(np.diag(M))):
            extras.append({"name": key, "names": sn if key == "Q" else inn, "diag": np.diag(M).tolist()})
    return {
        "origin": origin, "missing": False, "shape": K.shape, "states": sn, "inputs": inn,
        "gains_fig": ctx.add(figures.gains_figure(K, sn, inn)),
        "poles_fig": ctx.add(figures.poles_figure(series)),
        "poles": [complex_str(z) for z in _sorted_complex(poles)], "continuous_poles": cont, "modes": modes,
        "discrete": discrete, "dt": dt, "convention": lqr.get("convention"), "integral": lqr.get("integral") or [],
        "weights": extras,
    }


_KNOWN_SUMMARY = {"scenario", "description", "controller", "status", "message", "metrics", "events", "params",
                  "linear_vs_nonlinear_max_error"}
_SETTING_UNITS = {"t_final": "s", "dt": "s", "controller_dt": "s", "omega_max": "rad/s", "alpha_max": "rad",
                  "tilt_rate_max": "rad/s", "tau_up": "s", "tau_down": "s", "tau_servo": "s"}


def _settings_rows(s: Mapping, *, max_rows: int = 200) -> list[dict]:
    """The summary's other entries as (key, value, unit) rows: nested objects flattened to dotted
    keys (``settings.actuators.tau_up``), lists of numbers joined, angles also in degrees."""
    rows: list[dict] = []

    def add(key: str, v: Any) -> None:
        if len(rows) >= max_rows:
            return
        if isinstance(v, Mapping):
            if not v:
                rows.append({"key": key, "value": "—", "unit": ""})
            for k, w in v.items():
                add(f"{key}.{k}", w)
            return
        leaf = key.rsplit(".", 1)[-1]
        unit = _SETTING_UNITS.get(leaf) or (_metric_unit(key.split(".")[0]) if "." in key else _metric_unit(leaf))
        if isinstance(v, (list, tuple)):
            text = ", ".join(_num(w) if not isinstance(w, str) else w for w in v[:24]) + (" …" if len(v) > 24 else "")
        else:
            text = _num(v) if not isinstance(v, str) else v
        if unit == "rad" and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            text += f" ({math.degrees(v):.4g}°)"
        rows.append({"key": key, "value": text, "unit": unit})

    for key, v in s.items():
        if key not in _KNOWN_SUMMARY:
            add(str(key), v)
    return rows


def _flight_section(k: int, run: Run, P: VehicleParams, design_lin, design_lqr, ctx: _Context, max_frames: int) -> dict:
    s = run.summary
    runP = P
    note = None
    if isinstance(s.get("params"), Mapping):
        rp = params_from_summary(s["params"])
        if rp is not None and rp != P:
            runP = rp
            diff = [f"{n} = {_num(v)} {PARAM_UNITS[n]}" for n, v in rp.to_dict().items() if v != P.to_dict()[n]]
            note = "this flight's vehicle differs from the one above: " + ", ".join(diff)
    viewer = viewer_figure(run, runP, max_frames=max_frames)
    viewer_id = None
    if viewer is not None:
        viewer_id = ctx.add(viewer.figure, kind="viewer",
                            extra={"frames": viewer.frames, "times": [round(float(t), 6) for t in viewer.times],
                                   "info": viewer.info})
    metrics = [{"name": n, "value": v, "unit": _metric_unit(n)} for n, v in run.metrics().items()]
    extra = _settings_rows(s)
    lvn_err = finite_or_none(s.get("linear_vs_nonlinear_max_error"))
    criteria = check(str(s.get("scenario", run.name)), run.metrics(), s.get("status") if isinstance(s.get("status"), str)
                     else None)
    own_lin = run.linear if (run.linear is not None and design_lin is not None and dict(run.linear) != dict(design_lin)) else None
    own_lqr = run.lqr if (run.lqr is not None and design_lqr is not None and dict(run.lqr) != dict(design_lqr)) else None
    t = run.t
    return {
        "index": k, "name": run.name, "slug": f"flight-{k + 1}-{slugify(run.name)}", "path": str(run.path),
        "controller": s.get("controller"), "status": s.get("status"), "message": s.get("message"),
        "description": s.get("description") if isinstance(s.get("description"), str) else None,
        "ok": str(s.get("status", "")).lower() in ("completed", "ok", "success", "converged"),
        "duration": float(t[-1] - t[0]), "samples": len(t), "note": note,
        "metrics": metrics, "events": run.events(), "extra": extra, "criteria": criteria,
        "passed": None if not criteria else all(c["ok"] for c in criteria),
        "lvn_max_error": lvn_err, "lvn_perturbation": _perturbation_text(),
        "viewer": viewer_id, "viewer_frames": 0 if viewer is None else len(viewer.times),
        "viewer_scale": None if viewer is None else viewer.scale,
        "thrust_scale": None if viewer is None else viewer.thrust_scale,
        "states_fig": ctx.add(figures.states_figure(run)),
        "inputs_fig": ctx.add(figures.inputs_figure(run, runP)),
        "lvn_fig": ctx.add(figures.linear_vs_nonlinear_figure(run.linear_vs_nonlinear)) if run.linear_vs_nonlinear else None,
        "own_linear": _linear_section(own_lin, run.analysis or _analyze_dict(own_lin), str(run.path / "linear.json"), ctx)
        if own_lin is not None else None,
        "own_controller": _controller_section(own_lqr, run.linear, ctx, origin=str(run.path / "lqr.json"))
        if own_lqr is not None else None,
        "missing": [name for name, present in (("linear.json", run.linear is not None),
                                               ("analysis.json", run.analysis is not None),
                                               ("lqr.json", run.lqr is not None),
                                               ("linear_vs_nonlinear.csv", run.linear_vs_nonlinear is not None),
                                               ("summary.json", bool(run.summary))) if not present],
    }


def _perturbation_text() -> str:
    from .run_folder import PERTURBATION

    return Markup(", ").join(Markup(f"{labels.html(n)} = ") + (f"{math.degrees(v):g}°" if n in ("phi", "theta", "psi") else f"{v:g} m")
                             for n, v in PERTURBATION.items())


_UNIT_SUFFIX = (("_deg", "deg"), ("_rad", "rad"), ("_mps", "m/s"), ("_m", "m"), ("_s", "s"), ("_Ns", "N s"),
                ("_N", "N"), ("_fraction", "-"))


def _metric_unit(name: str) -> str:
    for suf, u in _UNIT_SUFFIX:
        if name.endswith(suf):
            return u
    return ""


# ------------------------------------------------------------------------------ Monte Carlo
_MC_PCT = ("p5", "p50", "p95", "mean", "min", "max", "n_finite")
_MC_WORST_FIRST = ("sample", "status", "final_position_error_m", "peak_position_error_m", "event_time_s")
_MC_INPUT_PREFIX = ("param_", "dx0_", "wind_")


def _mc_input_unit(c: str) -> str:
    if c.startswith("param_"):
        return PARAM_UNITS.get(c[6:], "")
    if c.startswith("dx0_"):
        return _UNITS.get(c[4:], "")
    if c.startswith("wind_"):
        return "m/s"
    return _metric_unit(c)


def _mc_stats_rows(stats: Any) -> list[dict]:
    if not isinstance(stats, Mapping):
        return []
    rows = []
    for name, st in stats.items():
        if isinstance(st, Mapping):
            rows.append({"name": str(name), "unit": _mc_input_unit(str(name)),
                         "cells": [st.get(key) for key in _MC_PCT]})
    return rows


def _montecarlo_section(k: int, mc: MonteCarloRun, ctx: _Context) -> dict:
    s, run = mc.summary, mc.run
    succ = s.get("success") if isinstance(s.get("success"), Mapping) else {}
    tol = finite_or_none(succ.get("tol_m"))
    ci = succ.get("ci95") if isinstance(succ.get("ci95"), (list, tuple)) and len(succ.get("ci95")) == 2 else None
    status = s.get("status") if isinstance(s.get("status"), Mapping) else {}
    n = s.get("n")
    worst = [w for w in (s.get("worst") or []) if isinstance(w, Mapping)]
    wcols: list[str] = []
    for w in worst:
        for c in w:
            if c not in wcols:
                wcols.append(c)
    wcols = ([c for c in _MC_WORST_FIRST if c in wcols]
             + [c for c in wcols if c.startswith(_MC_INPUT_PREFIX) and c not in _MC_WORST_FIRST])
    unc = run.get("uncertainty") if isinstance(run.get("uncertainty"), Mapping) else None
    run_rows = [{"key": key, "value": _num(run[key]) if not isinstance(run[key], str) else run[key]}
                for key in ("scenario", "controller", "n", "seed", "engine", "t_final", "dt", "controller_dt",
                            "actuators", "tilt_deg", "chunk_size", "tiltquad_version", "uncertainty_sha256")
                if key in run and not isinstance(run[key], (Mapping, list))]
    uf = mc.manifest.get("uncertainty_file")
    if isinstance(uf, str) and uf:
        run_rows.append({"key": "uncertainty_file", "value": uf})
    figs, note = [], mc.results_note
    R = mc.results
    if R is not None and "final_position_error_m" in R:
        err = np.asarray(R["final_position_error_m"], dtype=np.float64)
        ok = np.asarray(R["success"], dtype=bool) if "success" in R else None
        sample = np.asarray(R["sample"]) if "sample" in R else None
        figs.append(ctx.add(figures.mc_error_histogram(err, tol=tol)))
        if "param_m" in R:
            figs.append(ctx.add(figures.mc_error_scatter(R["param_m"], err, ok, xlabel="m [kg]", tol=tol,
                                                         sample=sample)))
        if "wind_x" in R and "wind_y" in R:
            speed = np.hypot(np.asarray(R["wind_x"], float), np.asarray(R["wind_y"], float))
            figs.append(ctx.add(figures.mc_error_scatter(speed, err, ok, xlabel="horizontal wind speed [m/s]",
                                                         tol=tol, sample=sample)))
        figs = [f for f in figs if f]
    elif R is not None:
        note = "results.parquet has no final_position_error_m column"
    timing = s.get("timing") if isinstance(s.get("timing"), Mapping) else {}
    return {
        "index": k, "name": mc.name, "slug": f"montecarlo-{k + 1}-{slugify(mc.name)}", "path": str(mc.path),
        "format": mc.format, "n": n, "k": succ.get("k"), "rate": finite_or_none(succ.get("rate")),
        "ci": [finite_or_none(ci[0]), finite_or_none(ci[1])] if ci else None,
        "ci_method": succ.get("ci_method"), "criterion": succ.get("criterion"), "tol": tol,
        "status": [{"status": str(st), "count": c,
                    "share": (c / n) if isinstance(c, int) and isinstance(n, int) and n > 0 else None,
                    "ok": str(st) == "completed"} for st, c in status.items()],
        "metrics": _mc_stats_rows(s.get("percentiles")), "inputs": _mc_stats_rows(s.get("inputs")),
        "pct_cols": _MC_PCT, "redraws": s.get("redraws"),
        "worst_cols": [{"name": c, "unit": _mc_input_unit(c) if c not in ("sample", "status") else ""} for c in wcols],
        "worst": [[w.get(c) for c in wcols] for w in worst],
        "description": unc.get("description") if unc and isinstance(unc.get("description"), str) else None,
        "uncertainty_json": json.dumps(unc, indent=1, default=str)[:6000] if unc else None,
        "run": run_rows, "elapsed": finite_or_none(timing.get("elapsed_s")),
        "figures": figs, "note": note, "plots": [p.name for p in mc.plots],
    }
