"""The report's "Allocation" section: the four allocators side by side (issue 14).

Read from a folder holding ``allocation_comparison.json`` (:func:`tiltquad.sim.allocation_compare.
compare_allocators`, written by ``bench/bench_allocation.py`` into ``out/bench``) and, when the
same folder has it, the benchmark's ``allocation.json`` (its ``excess`` part: each method's excess
of the weighted wrench error over the offline optimum; its ``timing`` and ``c`` parts: Python and
C time per allocation).

The folder is untrusted like every result folder: both files must be regular files of at most
:data:`~tiltquad.report._load.MAX_JSON_BYTES`; numbers are taken with
:func:`~tiltquad.report._load.finite_or_none` (anything else shows as "—"), names only from the
known sets (anything else is dropped), other strings cut to 80 characters and escaped by the
template; at most :data:`MAX_ROWS` rows are read.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..errors import InputError
from ._load import DocumentRun, finite_or_none, has_result_file, read_json_document

__all__ = ["COMPARISON_FILE", "BENCH_FILE", "MAX_ROWS", "AllocationRun", "is_allocation_dir", "load_allocation",
           "allocation_section"]

COMPARISON_FILE = "allocation_comparison.json"
BENCH_FILE = "allocation.json"
MAX_ROWS = 200
_FORMAT = "tiltquad.AllocationComparison/"
_ALLOCATORS = ("exact", "wls", "pinv-clip", "sequential-desaturation")
_FIDELITIES = ("quasi-static", "full")
_SCENARIOS = ("dash", "pitch-step")
_ACTUATORS = ("realistic", "ideal")
_VERDICTS = ("met", "missed", "tie", "impossible")
_NUMBERS = ("peak_pos_m", "rms_pos_m", "peak_att_deg", "rms_att_deg", "clipped_frac", "rate_limited_frac",
            "tilt_overshoot_mrad")


@dataclass(frozen=True)
class AllocationRun(DocumentRun):
    """A loaded allocation folder (``path``; ``doc``: its comparison; ``bench``: the benchmark
    document or None)."""

    bench: dict | None = None


def is_allocation_dir(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a folder with an ``allocation_comparison.json`` (a link counts: loading refuses it)."""
    return has_result_file(path, COMPARISON_FILE)


def load_allocation(path: str | os.PathLike) -> AllocationRun:
    """Read the comparison (and the benchmark document when present) of a folder; InputError (one
    line naming the file) if malformed."""
    p = Path(path)
    doc = read_json_document(p / COMPARISON_FILE,
                             lambda d: str(d.get("format", "")).startswith(_FORMAT) and isinstance(d.get("rows"), list),
                             f"an object with format {_FORMAT}1 and a 'rows' list (tiltquad allocation comparison)")
    if len(doc["rows"]) > MAX_ROWS:
        raise InputError(f"{p / COMPARISON_FILE}: more than {MAX_ROWS} rows")
    bench = None
    if has_result_file(p, BENCH_FILE):
        bench = read_json_document(p / BENCH_FILE, lambda d: True, "an object (bench_allocation.py's output)")
    return AllocationRun(path=p, doc=doc, bench=bench)


def _choice(v: Any, allowed: tuple[str, ...]) -> str | None:
    return v if isinstance(v, str) and v in allowed else None


def _flag(v: Any) -> bool | None:
    return v if isinstance(v, bool) else None


_REACTION = {True: "rate", False: "none"}


def _row(r: Mapping) -> dict | None:
    s, f, a = _choice(r.get("scenario"), _SCENARIOS), _choice(r.get("fidelity"), _FIDELITIES), _choice(r.get("allocator"), _ALLOCATORS)
    if s is None or f is None or a is None:
        return None
    out = {"scenario": s, "fidelity": f, "allocator": a, "actuators": _choice(r.get("actuators"), _ACTUATORS) or "—",
           "status": str(r.get("status", ""))[:80], "within_limits": _flag(r.get("within_limits")),
           "commands_within_limits": _flag(r.get("commands_within_limits")),
           "priority": _choice(r.get("priority"), ("weighted", "strict")) or "weighted",
           # True: the current rate added to the moment; "planned": wls plans its tilt step's reaction
           "reaction": _REACTION.get(_flag(r.get("reaction_compensation")),
                                     _choice(r.get("reaction_compensation"), ("planned",)) or "—")}
    out.update({k: finite_or_none(r.get(k)) for k in _NUMBERS})
    return out


def _target(t: Mapping) -> dict | None:
    s, f = _choice(t.get("scenario"), _SCENARIOS), _choice(t.get("fidelity"), _FIDELITIES)
    if s is None or f is None:
        return None
    out = {"scenario": s, "fidelity": f, "wls": finite_or_none(t.get("wls_peak_att_deg")),
           "floor": finite_or_none(t.get("floor_peak_att_deg"))}
    for key, other in (("exact", "exact"), ("desat", "sequential-desaturation")):
        out[f"reduction_{key}"] = finite_or_none(t.get(f"reduction_vs_{other}"))
        out[f"possible_{key}"] = finite_or_none(t.get(f"possible_vs_{other}"))
        out[f"verdict_{key}"] = _choice(t.get(f"verdict_vs_{other}"), _VERDICTS) or "—"
    return out


def _peak_figure(rows: list[dict]):
    import plotly.graph_objects as go

    groups = [f"{s} · {f}" for s in _SCENARIOS for f in _FIDELITIES
              if any(r["scenario"] == s and r["fidelity"] == f for r in rows)]
    if not groups:
        return None
    fig = go.Figure()
    for a in _ALLOCATORS:
        vals = {f"{r['scenario']} · {r['fidelity']}": r["peak_att_deg"] for r in rows
                if r["allocator"] == a and r["actuators"] == "realistic"}
        if vals:
            fig.add_trace(go.Bar(name=a, x=groups, y=[vals.get(g) for g in groups]))
    fig.update_layout(title="Peak attitude error per allocator (realistic actuators)", barmode="group", height=360,
                      yaxis={"title": "peak attitude error [deg]"})
    return fig


def _bench(b: Mapping | None) -> dict:
    """Speed and optimality numbers of the benchmark document (empty where absent)."""
    if not isinstance(b, Mapping):
        return {}
    t = b.get("timing") if isinstance(b.get("timing"), Mapping) else {}
    tc = b.get("timing_c_backend") if isinstance(b.get("timing_c_backend"), Mapping) else {}
    c = b.get("c") if isinstance(b.get("c"), Mapping) else {}
    e = b.get("excess") if isinstance(b.get("excess"), Mapping) else {}
    excess = []
    for a in _ALLOCATORS[1:]:
        m = e.get(a) if isinstance(e.get(a), Mapping) else None
        if m is not None:
            excess.append({"method": a, **{k: finite_or_none(m.get(k)) for k in (
                "within_1pct_frac", "excess_p50", "excess_p90", "excess_p99", "excess_max")}})
    viol = e.get("bound_violations") if isinstance(e.get("bound_violations"), Mapping) else {}
    return {"py_p50": finite_or_none(t.get("cpu_p50_us")), "py_p99": finite_or_none(t.get("cpu_p99_us")),
            "pyc_p50": finite_or_none(tc.get("cpu_p50_us")), "pyc_p99": finite_or_none(tc.get("cpu_p99_us")),
            "c_p50": finite_or_none(c.get("ns_p50")), "c_p99": finite_or_none(c.get("ns_p99")),
            "c_twin": finite_or_none(c.get("y_within_1e-12_frac")), "n": finite_or_none(e.get("n")),
            "n_best": finite_or_none(e.get("n_best")), "excess": excess,
            "violations": {a: finite_or_none(viol.get(a)) for a in _ALLOCATORS[1:] if a in viol}}


def allocation_section(k: int, run: AllocationRun, add: Callable[[Any], str | None]) -> dict:
    """Template data of one allocation folder (``allocation.html.j2``); ``add`` registers a plotly
    figure and returns its id.

    Keys: ``index``, ``name``, ``slug``, ``path``, ``rows`` (per flight: scenario, fidelity,
    allocator, actuators, status, the numbers of :func:`~tiltquad.sim.allocation_compare.
    fly_allocation`), ``targets`` (per scenario and fidelity: wls's peak attitude error, the
    floor, reduction / possible reduction / verdict against exact and sequential-desaturation),
    ``target_reduction``, ``bench`` (:func:`_bench`) and ``figures`` (ids).
    """
    rows = [r for r in (_row(x) for x in run.doc["rows"][:MAX_ROWS] if isinstance(x, Mapping)) if r]
    targets = run.doc.get("targets") if isinstance(run.doc.get("targets"), list) else []
    targets = [t for t in (_target(x) for x in targets[:MAX_ROWS] if isinstance(x, Mapping)) if t]
    figs = [add(_peak_figure(rows))]
    return {"index": k, "name": run.name, "slug": f"allocation-{k + 1}", "path": str(run.path), "rows": rows,
            "targets": targets, "target_reduction": finite_or_none(run.doc.get("target_reduction")),
            "bench": _bench(run.bench), "figures": [f for f in figs if f]}
