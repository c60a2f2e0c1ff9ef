"""The report's per-run sections: linear model, controller, flights and Monte Carlo campaigns.

Each builder turns what a result folder holds (:mod:`._load`) into the plain dict its template
part reads, adding its plotly figures to a :class:`Context`; nothing here flies or computes
statistics. Strings read from folders are left as they are (the templates escape them).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import plotly.graph_objects as go
from markupsafe import Markup

from .._format import complex_str
from ..errors import InputError
from ..params import PARAM_UNITS, VehicleParams
from ..state import INPUT_UNITS, REDUCED_STATE_NAMES, STATE_NAMES, STATE_UNITS
from . import figures, labels
from .labels import slugify
from ._load import MonteCarloRun, Run, finite_or_none, params_from_summary
from ._tables import MAX_TABLE_ROWS, MAX_TEXT, capped, rows as _rows
from .criteria import check
from .viewer import viewer_figure

__all__ = ["Context", "num", "as_complex", "slugify", "params_from_summary", "analyze_dict", "sorted_complex",
           "mode_rows", "linear_section", "controller_section", "flight_section", "montecarlo_section"]

_UNITS = dict(zip(STATE_NAMES, STATE_UNITS)) | dict(zip(("Omega1", "Omega2", "Omega3", "Omega4",
                                                         "alpha1", "alpha2", "alpha3", "alpha4"), INPUT_UNITS))


class Context:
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


def num(v: Any, digits: int = 6) -> str:
    """A value as table text: ``digits`` significant digits, ``yes``/``no``, ``NaN``, ``∞``, ``—`` for None."""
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


def as_complex(v) -> complex:
    """A complex number from ``[re, im]``, ``{"re": .., "im": ..}`` or a number."""
    if isinstance(v, (list, tuple)):
        return complex(float(v[0]), float(v[1]) if len(v) > 1 else 0.0)
    if isinstance(v, Mapping):
        return complex(float(v.get("re", v.get("real", 0.0))), float(v.get("im", v.get("imag", 0.0))))
    return complex(v)


def analyze_dict(lin: Mapping) -> dict | None:
    """The analysis (:func:`tiltquad.analysis.analyze`) of a ``linear.json`` object, or None if unreadable."""
    from ..analysis import analyze
    from ..linearize import LinearModel

    try:
        return analyze(LinearModel.from_json(json.dumps(dict(lin)))).to_dict()
    except (KeyError, ValueError, TypeError, InputError):
        return None


def _matrix(M, rows: Sequence[str], cols: Sequence[str]) -> dict:
    M = np.asarray(M, dtype=np.float64)
    vmax = float(np.max(np.abs(M))) if M.size else 0.0
    cells = [[{"text": num(float(v), 4), "zero": v == 0.0,
               "w": 0.0 if vmax == 0 else round(math.log10(1 + abs(v) / vmax * 9), 3), "neg": v < 0}
              for v in row] for row in M]
    return {"rows": list(rows), "cols": list(cols), "cells": cells}


def linear_section(lin: Mapping | None, an: Mapping | None, origin: str, ctx: Context) -> dict | None:
    """The "Linear model" section of ``linear.json`` ``lin`` and its analysis ``an`` (``missing`` if unreadable)."""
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
    eig = [[z.real, z.imag] for z in sorted_complex(eig)]
    ctrb = []
    for g, c in ((an or {}).get("controllability") or {}).items():
        ctrb.append({"group": g, "inputs": c.get("inputs") or [], "rank": c.get("rank"), "n": c.get("n"),
                     "controllable": c.get("controllable"), "cond": c.get("condition_number"),
                     "modes": [complex_str(as_complex(z)) for z in c.get("uncontrollable_modes") or []],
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
        "eigenvalues": [complex_str(as_complex(z)) for z in eig],
        "eig_fig": ctx.add(figures.eigenvalues_figure(eig)),
        "ctrb": ctrb, "obs": obs,
    }


def sorted_complex(values) -> list[complex]:
    """Slowest first: by real part, largest first, then by imaginary part (conjugates together,
    the positive one first)."""
    return sorted((as_complex(v) for v in values), key=lambda z: (-round(z.real, 9), -abs(z.imag), -z.imag))


def mode_rows(poles: Sequence[complex]) -> list[dict]:
    """Closed-loop modes of continuous-time poles ``s``: one row per real pole or conjugate pair,
    with damping ratio ζ = −Re s / |s|, natural frequency ω_n = |s| (rad/s) and time constant
    τ = −1 / Re s (s; ``None`` when Re s ≥ 0)."""
    rows = []
    for z in sorted_complex(poles):
        if not (math.isfinite(z.real) and math.isfinite(z.imag)) or z.imag < 0:
            continue  # the negative member of a conjugate pair is the same mode
        wn = abs(z)
        rows.append({"pole": complex_str(z) + (" (pair)" if z.imag > 0 else ""), "zeta": -z.real / wn if wn else None,
                     "wn": wn, "hz": wn / (2 * math.pi), "tau": -1.0 / z.real if z.real < 0 else None})
    return rows


def controller_section(lqr: Mapping, lin: Mapping | None, ctx: Context, *, origin: str) -> dict:
    """The "Controller" section of ``lqr.json`` ``lqr``: gains, closed-loop poles and modes, diagonal weights."""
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
        z = np.array([as_complex(p) for p in poles])
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.log(z.astype(complex)) / float(dt)
        cont = [complex_str(v) for v in sorted_complex(s)]
        series = [("closed-loop poles, s = ln(z)/dt", [[v.real, v.imag] for v in s if np.isfinite(v)])]
        modes = mode_rows(s)
    else:
        series = [("closed-loop poles", poles)]
        modes = mode_rows(poles)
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
        "poles": [complex_str(z) for z in sorted_complex(poles)], "continuous_poles": cont, "modes": modes,
        "discrete": discrete, "dt": dt, "convention": lqr.get("convention"), "integral": lqr.get("integral") or [],
        "weights": extras,
    }


_KNOWN_SUMMARY = {"scenario", "description", "controller", "status", "message", "metrics", "events", "params",
                  "linear_vs_nonlinear_max_error", "faults"}   # faults: told under the 3D viewer
_SETTING_UNITS = {"t_final": "s", "dt": "s", "controller_dt": "s", "omega_max": "rad/s", "alpha_max": "rad",
                  "tilt_rate_max": "rad/s", "tau_up": "s", "tau_down": "s", "tau_servo": "s"}


def _settings_rows(s: Mapping, *, max_rows: int = MAX_TABLE_ROWS) -> list[dict]:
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
            text = ", ".join(num(w) if not isinstance(w, str) else w for w in v[:24]) + (" …" if len(v) > 24 else "")
        else:
            text = num(v) if not isinstance(v, str) else v
        if unit == "rad" and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            text += f" ({math.degrees(v):.4g}°)"
        rows.append({"key": key, "value": text, "unit": unit})

    for key, v in s.items():
        if key not in _KNOWN_SUMMARY:
            add(str(key), v)
    return rows


def flight_section(k: int, run: Run, P: VehicleParams, design_lin, design_lqr, ctx: Context, max_frames: int) -> dict:
    """The section of flight ``k``: 3D viewer, plots, metrics, criteria, and its own linear model and
    controller when they differ from the design ones (``design_lin``, ``design_lqr``)."""
    s = run.summary
    runP = P
    note = None
    if isinstance(s.get("params"), Mapping):
        problems: list[str] = []
        rp = params_from_summary(s["params"], problems)
        if problems:
            note = f"this flight's recorded vehicle is not valid ({problems[0]}); shown with the vehicle above"
        if rp is not None and rp != P:
            runP = rp
            diff = [f"{n} = {num(v)} {PARAM_UNITS[n]}" for n, v in rp.to_dict().items() if v != P.to_dict()[n]]
            note = "this flight's vehicle differs from the one above: " + ", ".join(diff)
    viewer = viewer_figure(run, runP, max_frames=max_frames)
    viewer_id = None
    if viewer is not None:
        viewer_id = ctx.add(viewer.figure, kind="viewer",
                            extra={"frames": viewer.frames, "times": [round(float(t), 6) for t in viewer.times],
                                   "info": viewer.info})
    metrics = _rows(run.metrics(), lambda kv: {"name": str(kv[0])[:MAX_TEXT], "value": kv[1],
                                                "unit": _metric_unit(kv[0])}, "metrics", name="", value=None, unit="")
    events = _rows(run.events(), lambda e: {**e, "kind": e["kind"][:60], "message": e["message"][:MAX_TEXT]},
                   "events", message="", time=None, kind="")
    extra = _settings_rows(s)
    lvn_err = finite_or_none(s.get("linear_vs_nonlinear_max_error"))
    criteria = check(str(s.get("scenario", run.name)), run.metrics(), s.get("status") if isinstance(s.get("status"), str)
                     else None, controller=s.get("controller") if isinstance(s.get("controller"), str) else None)
    own_lin = run.linear if (run.linear is not None and design_lin is not None and dict(run.linear) != dict(design_lin)) else None
    own_lqr = run.lqr if (run.lqr is not None and design_lqr is not None and dict(run.lqr) != dict(design_lqr)) else None
    t = run.t
    return {
        "index": k, "name": run.name, "slug": f"flight-{k + 1}-{slugify(run.name)}", "path": str(run.path),
        "controller": s.get("controller"), "status": s.get("status"), "message": s.get("message"),
        "description": s.get("description") if isinstance(s.get("description"), str) else None,
        "ok": str(s.get("status", "")).lower() in ("completed", "ok", "success", "converged"),
        "duration": float(t[-1] - t[0]), "samples": len(t), "note": note,
        "metrics": metrics, "events": events, "extra": extra, "criteria": criteria,
        "passed": None if not criteria or not all(c["judged"] for c in criteria) else all(c["ok"] for c in criteria),
        "lvn_max_error": lvn_err, "lvn_perturbation": _perturbation_text(),
        "viewer": viewer_id, "viewer_frames": 0 if viewer is None else len(viewer.times),
        "viewer_scale": None if viewer is None else viewer.scale,
        "thrust_scale": None if viewer is None else viewer.thrust_scale,
        "tracking_fig": ctx.add(figures.tracking_figure(run)), "tracking": _tracking_summary(run),
        "faults": run.faults(),
        "states_fig": ctx.add(figures.states_figure(run)),
        "inputs_fig": ctx.add(figures.inputs_figure(run, runP)),
        "lvn_fig": ctx.add(figures.linear_vs_nonlinear_figure(run.linear_vs_nonlinear)) if run.linear_vs_nonlinear else None,
        "own_linear": linear_section(own_lin, run.analysis or analyze_dict(own_lin), str(run.path / "linear.json"), ctx)
        if own_lin is not None else None,
        "own_controller": controller_section(own_lqr, run.linear, ctx, origin=str(run.path / "lqr.json"))
        if own_lqr is not None else None,
        "missing": [name for name, present in (("linear.json", run.linear is not None),
                                               ("analysis.json", run.analysis is not None),
                                               ("lqr.json", run.lqr is not None),
                                               ("linear_vs_nonlinear.csv", run.linear_vs_nonlinear is not None),
                                               ("summary.json", bool(run.summary))) if not present],
    }


def _tracking_summary(run: Run) -> dict | None:
    """RMS and largest position (m) and attitude (deg) errors against the pose reference, or None."""
    err = figures.tracking_errors(run)
    if err is None or len(err[0]) == 0:
        return None
    _, ep, ea = err
    return {"rms_position_m": float(np.sqrt(np.mean(ep**2))), "max_position_m": float(ep.max()),
            "rms_attitude_deg": math.degrees(float(np.sqrt(np.mean(ea**2)))),
            "max_attitude_deg": math.degrees(float(ea.max()))}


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
    from ..montecarlo.stats import INPUT_PREFIXES, input_unit

    return input_unit(c) if c.startswith(INPUT_PREFIXES) else _metric_unit(c)


#: Columns of the worst-samples table shown (the first ones: outcome, then the sampled inputs).
_MC_WORST_COLUMNS = 40


def _mc_stats_rows(stats: Any) -> list[dict]:
    if not isinstance(stats, Mapping):
        return []
    return _rows(stats, lambda kv: {"name": str(kv[0])[:MAX_TEXT], "unit": _mc_input_unit(str(kv[0])),
                                    "cells": [kv[1].get(key) for key in _MC_PCT]} if isinstance(kv[1], Mapping)
                 else None, "rows", name="", unit="", cells=[None] * len(_MC_PCT))


def montecarlo_section(k: int, mc: MonteCarloRun, ctx: Context) -> dict:
    """The section of Monte Carlo campaign ``k``, from its ``summary.json`` statistics and results plots."""
    s, run = mc.summary, mc.run
    succ = s.get("success") if isinstance(s.get("success"), Mapping) else {}
    tol = finite_or_none(succ.get("tol_m"))
    ci = succ.get("ci95") if isinstance(succ.get("ci95"), (list, tuple)) and len(succ.get("ci95")) == 2 else None
    status = s.get("status") if isinstance(s.get("status"), Mapping) else {}
    n = s.get("n")
    worst_all = [w for w in s.get("worst") if isinstance(w, Mapping)] if isinstance(s.get("worst"), list) else []
    worst, more = capped(worst_all, "worst samples", note="")
    wcols: list[str] = []
    for w in worst:
        for c in w:
            if c not in wcols:
                wcols.append(c)
    wcols = ([c for c in _MC_WORST_FIRST if c in wcols]
             + [c for c in wcols if c.startswith(_MC_INPUT_PREFIX) and c not in _MC_WORST_FIRST])
    worst_note = " ".join(([more["note"]] if more else [])
                          + ([f"(the first {_MC_WORST_COLUMNS} of {len(wcols)} columns shown)"]
                             if len(wcols) > _MC_WORST_COLUMNS else []))
    wcols = wcols[:_MC_WORST_COLUMNS]
    unc = run.get("uncertainty") if isinstance(run.get("uncertainty"), Mapping) else None
    run_rows = [{"key": key, "value": num(run[key]) if not isinstance(run[key], str) else run[key]}
                for key in ("scenario", "controller", "n", "seed", "engine", "fidelity", "t_final", "dt",
                            "controller_dt", "actuators", "tilt_deg", "chunk_size", "tiltquad_version",
                            "uncertainty_sha256")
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
    warnings = [str(w)[:600] for w in (s.get("warnings") or [])[:10] if isinstance(w, str)] \
        if isinstance(s.get("warnings"), list) else []
    drv = s.get("drivers") if isinstance(s.get("drivers"), Mapping) else {}
    drivers = [{"variable": str(r.get("variable", ""))[:60], "unit": _mc_input_unit(str(r.get("variable", ""))),
                **{key: finite_or_none(r.get(key)) for key in ("rho", "rho_abs", "success_rate_low",
                                                               "success_rate_high")}}
               for r in (drv.get("ranking") or [])[:8] if isinstance(r, Mapping)] \
        if isinstance(drv.get("ranking"), list) else []
    return {
        "warnings": warnings, "drivers": drivers,
        "drivers_method": str(drv.get("method", ""))[:400] if drivers else None,
        "index": k, "name": mc.name, "slug": f"montecarlo-{k + 1}-{slugify(mc.name)}", "path": str(mc.path),
        "format": mc.format, "n": n, "k": succ.get("k"), "rate": finite_or_none(succ.get("rate")),
        "ci": [finite_or_none(ci[0]), finite_or_none(ci[1])] if ci else None,
        "ci_method": succ.get("ci_method"), "criterion": succ.get("criterion"), "tol": tol,
        "status": _rows(status, lambda kv: {"status": str(kv[0])[:MAX_TEXT], "count": kv[1],
                                            "share": (kv[1] / n) if isinstance(kv[1], int) and isinstance(n, int)
                                            and n > 0 else None, "ok": str(kv[0]) == "completed"},
                        "statuses", status="", count=None, share=None, ok=None),
        "metrics": _mc_stats_rows(s.get("percentiles")), "inputs": _mc_stats_rows(s.get("inputs")),
        "pct_cols": _MC_PCT, "redraws": s.get("redraws"),
        "worst_cols": [{"name": c, "unit": _mc_input_unit(c) if c not in ("sample", "status") else ""} for c in wcols],
        "worst": [[w.get(c) for c in wcols] for w in worst], "worst_note": worst_note,
        "description": unc.get("description") if unc and isinstance(unc.get("description"), str) else None,
        "uncertainty_json": json.dumps(unc, indent=1, default=str)[:6000] if unc else None,
        "run": run_rows, "elapsed": finite_or_none(timing.get("elapsed_s")),
        "figures": figs, "note": note, "plots": [p.name for p in mc.plots],
    }
