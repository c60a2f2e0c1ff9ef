"""Statistics of a Monte Carlo result table: success (with Wilson's score interval), percentiles,
the worst samples, and the text summary for people.

Success (:data:`SUCCESS_TOL`)
    A flight succeeds when its status is ``completed`` and its ``final_position_error_m`` is
    below the scenario's tolerance: 5 cm for every scenario except ``square``, 25 cm (its reference
    reaches the last corner at 8 s of 10, and the nominal LQR flight still lags by ~12 cm at the
    end). ``success_tol`` overrides it. The rate is given with Wilson's 95 % score interval.

What drives the error (:func:`drivers`)
    For each sampled input column, and ``wind_speed`` (the norm of the sampled wind, whose
    components are signed), Spearman's rank correlation (``scipy.stats.spearmanr``) of the final
    position error with the value (``rho``: monotonic effects) and with its distance from the
    median (``rho_abs``: effects that grow either way, as a mass error of either sign does), and
    the success rates of the lower and upper halves (split at the median). A flight that did not
    complete counts as the largest error. Ranked by ``max(|rho|, |rho_abs|)``. A screening of
    single variables (no interactions), not a proof of cause.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["SUCCESS_TOL", "METRIC_NAMES", "wilson_interval", "success_mask", "summarize", "render_summary",
           "table_columns", "drivers", "INPUT_PREFIXES"]

#: Prefixes of the sampled input columns of a result table.
INPUT_PREFIXES = ("param_", "dx0_", "wind_")


def input_unit(name: str) -> str:
    """The SI unit of a sampled-input column (``param_m`` kg, ``dx0_phi`` rad, ``wind_x`` m/s), or ''."""
    from ..params import PARAM_UNITS
    from ..state import STATE_NAMES, STATE_UNITS

    if name.startswith("param_"):
        return PARAM_UNITS.get(name[6:], "")
    if name.startswith("dx0_"):
        return dict(zip(STATE_NAMES, STATE_UNITS)).get(name[4:], "")
    return "m/s" if name.startswith("wind_") else ""


def _with_unit(name: str) -> str:
    u = input_unit(name)
    return f"{name} [{u}]" if u else name

#: Per-scenario success tolerance on ``final_position_error_m``, m (see the module docstring).
SUCCESS_TOL: Mapping[str, float] = {
    "hover-recovery": 0.05, "translate-level": 0.05, "translate-level-x": 0.05,
    "tilted-hover": 0.05, "square": 0.25, "gust": 0.05,
}
#: The numeric metric columns, in table order (the keys of scenarios.metrics without "status").
METRIC_NAMES: tuple[str, ...] = (
    "final_position_error_m", "settling_time_s", "overshoot_m", "max_abs_phi_deg", "max_abs_theta_deg",
    "max_abs_alpha_deg", "hold_position_error_m", "hold_attitude_error_deg", "peak_position_error_m",
    "control_effort_Ns", "saturated_fraction",
)


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` at ``confidence`` (two-sided).

    ``scipy.stats.binomtest(k, n).proportion_ci(confidence, method="wilson")``; ``(0, 1)`` for
    n = 0. The interval of k = 0 starts at 0 and that of k = n ends at 1 exactly.
    """
    if n == 0:
        return 0.0, 1.0
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (0.0 if k == 0 else max(0.0, float(ci.low))), (1.0 if k == n else min(1.0, float(ci.high)))


def table_columns(table) -> dict[str, np.ndarray]:
    """The columns of a result table (a ``pyarrow.Table`` or a mapping) as numpy arrays."""
    if isinstance(table, Mapping):
        return {k: np.asarray(v) for k, v in table.items()}
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}


def success_mask(table, success_tol: float) -> np.ndarray:
    """``status == "completed"`` and ``final_position_error_m < success_tol`` per row."""
    cols = table_columns(table)
    err = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return (np.asarray(cols["status"]).astype(str) == "completed") & (err < success_tol)


def _nan_none(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def drivers(table, success_tol: float) -> dict[str, Any]:
    """What drives the final position error of a result table (see the module docstring).

    Parameters
    ----------
    table : pyarrow.Table or mapping of columns
    success_tol : float, m

    Returns
    -------
    dict
        ``method`` (text), ``target`` (``"final_position_error_m"``) and ``ranking``: one entry
        per varying input, strongest first, ``{"variable", "rho", "rho_abs", "score",
        "success_rate_low", "success_rate_high", "n_low", "n_high"}`` (``None`` where undefined).
        Empty when fewer than 3 flights or all errors are equal.
    """
    from scipy.stats import rankdata, spearmanr

    cols = table_columns(table)
    ok = success_mask(cols, success_tol)
    err = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    done = np.asarray(cols["status"]).astype(str) == "completed"
    e = rankdata(np.where(done & np.isfinite(err), err, np.inf))  # a flight that stopped: the largest error
    xs = {c: np.asarray(a, dtype=np.float64) for c, a in cols.items() if c.startswith(INPUT_PREFIXES)}
    if all(f"wind_{k}" in xs for k in "xyz"):
        xs["wind_speed"] = np.sqrt(xs["wind_x"] ** 2 + xs["wind_y"] ** 2 + xs["wind_z"] ** 2)
    ranking = []
    if err.size >= 3 and np.ptp(e) > 0:
        for name, x in xs.items():
            if not (np.all(np.isfinite(x)) and np.ptp(x) > 0):
                continue
            med = np.median(x)
            dist = np.abs(x - med)
            rho = float(spearmanr(x, e).statistic)
            rho_abs = float(spearmanr(dist, e).statistic) if np.ptp(dist) > 0 else math.nan
            low = x <= med
            finite = [abs(v) for v in (rho, rho_abs) if math.isfinite(v)]
            score = max(finite) if finite else math.nan
            ranking.append({"variable": name, "rho": _nan_none(rho), "rho_abs": _nan_none(rho_abs),
                            "score": _nan_none(score),
                            "success_rate_low": float(ok[low].mean()) if low.any() else None,
                            "success_rate_high": float(ok[~low].mean()) if (~low).any() else None,
                            "n_low": int(low.sum()), "n_high": int((~low).sum())})
        ranking.sort(key=lambda r: (-(r["score"] if r["score"] is not None else -1.0), r["variable"]))
    return {"method": "Spearman rank correlation of final_position_error_m with each sampled input (rho) and with "
                      "its distance from the median (rho_abs); success rates of the halves below/above the median",
            "target": "final_position_error_m", "ranking": ranking}


def summarize(table, *, scenario: str, success_tol: float | None = None, n_worst: int = 10) -> dict[str, Any]:
    """Statistics of a result table (a ``pyarrow.Table`` or a mapping of columns).

    Returns a JSON-compatible dict: ``n``; ``status`` (count per status); ``success``
    (``criterion`` text, ``tol_m``, ``k``, ``rate``, ``ci95`` = Wilson interval);
    ``percentiles`` (per metric: ``p5``, ``p50``, ``p95``, ``mean``, ``min``, ``max`` over the
    finite values, and ``n_finite``); ``inputs`` (the same for every sampled input column);
    ``worst`` (the ``n_worst`` samples with the largest final position error, flights that did
    not complete first: every column of their rows); ``redraws`` (total); ``drivers``
    (:func:`drivers`: the inputs ranked by their effect on the final position error).
    """
    cols = table_columns(table)
    tol = SUCCESS_TOL[scenario] if success_tol is None else float(success_tol)
    status = np.asarray(cols["status"]).astype(str)
    n = int(status.size)
    ok = success_mask(cols, tol)
    k = int(ok.sum())
    lo, hi = wilson_interval(k, n)
    uniq, counts = np.unique(status, return_counts=True)

    def stats(a: np.ndarray) -> dict[str, Any]:
        a = np.asarray(a, dtype=np.float64)
        f = a[np.isfinite(a)]
        if f.size == 0:
            return {"p5": None, "p50": None, "p95": None, "mean": None, "min": None, "max": None, "n_finite": 0}
        p5, p50, p95 = np.percentile(f, [5, 50, 95])
        return {"p5": float(p5), "p50": float(p50), "p95": float(p95), "mean": float(f.mean()),
                "min": float(f.min()), "max": float(f.max()), "n_finite": int(f.size)}

    inputs = [c for c in cols if c.startswith(INPUT_PREFIXES)]
    err = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    bad = np.where(np.isnan(err), np.inf, err)
    order = np.lexsort((-bad, status == "completed"))[:n_worst]  # not completed first, then largest error
    worst = []
    for i in order:
        row = {}
        for c, a in cols.items():
            v = a[i]
            if isinstance(v, (np.floating, float)):
                row[c] = _nan_none(float(v))
            elif isinstance(v, (np.integer,)):
                row[c] = int(v)
            elif isinstance(v, (np.bool_, bool)):
                row[c] = bool(v)
            else:
                row[c] = str(v)
        worst.append(row)
    return {
        "scenario": scenario,
        "n": n,
        "status": {str(s): int(c) for s, c in zip(uniq, counts)},
        "success": {"criterion": f"status completed and final_position_error_m < {tol:g} m",
                    "tol_m": tol, "k": k, "rate": k / n if n else None, "ci95": [lo, hi], "ci_method": "Wilson score"},
        "percentiles": {m: stats(cols[m]) for m in METRIC_NAMES if m in cols},
        "inputs": {c: stats(cols[c]) for c in inputs},
        "redraws": int(np.sum(cols["redraws"])) if "redraws" in cols else 0,
        "worst": worst,
        "drivers": drivers(cols, tol),
    }


def render_summary(s: Mapping[str, Any]) -> str:
    """The summary for people: success with its interval, statuses, percentiles, worst samples."""
    from .._format import table as text_table

    run, sc, tm = s.get("run", {}), s["success"], s.get("timing", {})
    lines = [f"montecarlo {s['scenario']} with {run.get('controller', '?')} (designed for the nominal vehicle): "
             f"{s['n']} flights, seed {run.get('seed', '?')}, engine {run.get('engine', '?')}"]
    if tm.get("flights_flown"):
        rate = tm.get("flights_per_s")
        lines.append(f"flew {tm['flights_flown']} flights in {tm['elapsed_s']:.1f} s"
                     + (f" ({rate:.3g} flights/s)" if rate else "")
                     + (f"; reused {tm['chunks_reused']} chunks" if tm.get("chunks_reused") else ""))
    lo, hi = sc["ci95"]
    lines.append(f"success: {sc['k']}/{s['n']} = {100 * sc['rate']:.2f} % (95 % CI {100 * lo:.2f}-{100 * hi:.2f} %, "
                 f"Wilson); criterion: {sc['criterion']}")
    lines.append("status: " + ", ".join(f"{k} {v}" for k, v in s["status"].items()))
    lines += [f"warning: {w}" for w in s.get("warnings", ())]
    rows = [(m, "-" if p["p5"] is None else p["p5"], "-" if p["p50"] is None else p["p50"],
             "-" if p["p95"] is None else p["p95"], f"{p.get('n_finite', '?')}/{s['n']}")
            for m, p in s["percentiles"].items()]
    lines += ["", text_table(rows, header=("metric", "p5", "p50", "p95", "finite"))]
    top = (s.get("drivers") or {}).get("ranking", [])[:5]
    if top:
        def dash(v, fmt, scale=1.0):
            return "-" if v is None else format(scale * v, fmt)

        rows = [(_with_unit(r["variable"]), dash(r["rho"], "+.2f"), dash(r["rho_abs"], "+.2f"),
                 dash(r["success_rate_low"], ".1f", 100.0), dash(r["success_rate_high"], ".1f", 100.0)) for r in top]
        lines += ["", "what drives final_position_error_m (Spearman rank correlation; success % in the lower/upper "
                      "half of each input):",
                  text_table(rows, header=("input", "rho", "rho |x - median|", "success low %", "success high %"))]
    if s["worst"]:
        keys = ["sample", "status", "final_position_error_m"] + [k for k in s["worst"][0] if k.startswith(INPUT_PREFIXES)]
        rows = [tuple("-" if w.get(k) is None else w.get(k) for k in keys) for w in s["worst"]]
        lines += ["", "worst samples:", text_table(rows, header=[_with_unit(k) for k in keys])]
    return "\n".join(lines)
