"""The report's "Envelope and failures" section, read from a ``tiltquad envelope -o DIR`` folder.

It also lists the flights that went through actuator faults (``tiltquad simulate rotor-failure
--rotor K``, ``servo-stuck --servo K``: ``summary.json`` ``faults`` and ``recovery``), each with a
link to its 3D viewer in the Flights section, where the failed rotor is drawn stopped.

The folder is untrusted like every result folder: ``envelope.json`` must be a regular file of at
most :data:`~tiltquad.report._load.MAX_JSON_BYTES`; numbers go through
:func:`~tiltquad.report._load.finite_or_none` (anything else shows as "—"), strings are escaped
by the template and cut to 300 characters, arrays are used only when their shapes match.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from markupsafe import escape

from ._load import DocumentRun, finite_or_none, has_result_file, read_json_document

__all__ = ["ENVELOPE_FILE", "EnvelopeRun", "is_envelope_dir", "load_envelope", "envelope_section", "recovery_rows"]

ENVELOPE_FILE = "envelope.json"
_MAX_GRID = 1000
_MAX_POINTS = 20_000
_MAX_CASES = 200


class EnvelopeRun(DocumentRun):
    """A loaded envelope folder (``path``, ``doc``: its ``envelope.json``)."""


def is_envelope_dir(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a folder with an ``envelope.json`` (a link counts: loading refuses it)."""
    return has_result_file(path, ENVELOPE_FILE)


def load_envelope(path: str | os.PathLike) -> EnvelopeRun:
    """Read ``envelope.json``; InputError (one line naming the file) if malformed."""
    doc = read_json_document(Path(path) / ENVELOPE_FILE, lambda d: d.get("kind") == "tiltquad envelope",
                             "an object with kind 'tiltquad envelope' (a tiltquad envelope folder)")
    return EnvelopeRun(path=Path(path), doc=doc)


def _vector(v: Any, n_max: int) -> list[float | None] | None:
    if not isinstance(v, list) or not 0 < len(v) <= n_max:
        return None
    return [finite_or_none(x) for x in v]


def _map_figure(mp: Mapping):
    import plotly.graph_objects as go

    phi, theta = _vector(mp.get("phi_deg"), _MAX_GRID), _vector(mp.get("theta_deg"), _MAX_GRID)
    z = mp.get("margin")
    if phi is None or theta is None or not isinstance(z, list) or len(z) != len(phi):
        return None
    rows = [_vector(r, _MAX_GRID) for r in z]
    if any(r is None or len(r) != len(theta) for r in rows):
        return None
    fig = go.Figure(go.Heatmap(x=theta, y=phi, z=rows, colorscale="Viridis", colorbar={"title": "margin"}))
    fig.update_layout(title=f"Strict-hover margin: {escape(str(mp.get('label', ''))[:120])}", height=420,
                      xaxis={"title": "pitch θ [deg]"}, yaxis={"title": "roll φ [deg]"})
    return fig


def _body_figure(points: Any):
    import plotly.graph_objects as go

    if not isinstance(points, list) or not 4 <= len(points) <= _MAX_POINTS:
        return None
    pts = [_vector(p, 3) for p in points]
    if any(p is None or len(p) != 3 or None in p for p in pts):
        return None
    x, y, z = zip(*pts)
    fig = go.Figure(go.Mesh3d(x=x, y=y, z=z, alphahull=0, opacity=0.55, color="#1f77b4",
                              hovertemplate="Fx %{x:.3g} N<br>Fy %{y:.3g} N<br>Fz %{z:.3g} N<extra></extra>"))
    fig.update_layout(title="Forces reachable at zero moment (convex body)", height=480,
                      scene={"xaxis_title": "Fx [N]", "yaxis_title": "Fy [N]", "zaxis_title": "Fz [N]",
                             "aspectmode": "data"})
    return fig


def _case_row(c: Mapping) -> dict:
    strict = c.get("strict") if isinstance(c.get("strict"), Mapping) else {}
    relaxed = c.get("relaxed") if isinstance(c.get("relaxed"), Mapping) else {}
    att = strict.get("attitude")  # {"phi", "theta", "psi"} rad (OperatingPoint.to_dict); a list also read
    if isinstance(att, Mapping):
        att = [att.get("phi"), att.get("theta")]
    att = [finite_or_none(a) for a in att[:2]] if isinstance(att, list) and len(att) >= 2 else [None, None]
    return {"message": str(c.get("message", ""))[:300], "kind": str(c.get("kind", ""))[:40],
            "strict_margin": finite_or_none(c.get("strict_margin")),
            "relaxed_margin": finite_or_none(c.get("relaxed_margin")),
            "phi_deg": None if att[0] is None else att[0] * 57.29577951308232,
            "theta_deg": None if att[1] is None else att[1] * 57.29577951308232,
            "spin": finite_or_none(relaxed.get("spin_rate")), "symmetry": str(c.get("symmetry", ""))[:120]}


def envelope_section(k: int, run: EnvelopeRun, add: Callable[[Any], str | None]) -> dict:
    """Template data of one envelope folder; ``add`` registers a plotly figure, returns its id."""
    d = run.doc
    maps = d.get("maps") if isinstance(d.get("maps"), Mapping) else {}
    figs = [add(_map_figure(mp)) for mp in list(maps.values())[:4] if isinstance(mp, Mapping)]
    figs.append(add(_body_figure(d.get("force_body"))))
    cases = d.get("cases") if isinstance(d.get("cases"), list) else []
    rows = [_case_row(c) for c in cases[:_MAX_CASES] if isinstance(c, Mapping)]
    return {"index": k, "name": run.name, "slug": f"envelope-{k + 1}", "path": str(run.path),
            "step_deg": finite_or_none(d.get("step_deg")), "cases": rows, "figures": [f for f in figs if f]}


_RECOVERY_NUMBERS = ("altitude_loss_m", "position_error_m", "attitude_error_deg", "evaluated_at_s",
                     "post_failure_margin")


def recovery_rows(runs, flights) -> list[dict]:
    """One row per flight with faults: ``runs`` the loaded flights, ``flights`` their section data
    (same order; the slug links to the viewer). Numbers through :func:`finite_or_none`, strings cut."""
    rows = []
    for run, f in zip(runs, flights):
        faults = run.faults()
        if not faults:
            continue
        rec = run.summary.get("recovery") if isinstance(run.summary.get("recovery"), Mapping) else {}
        what = ", ".join(f"{'rotor' if x['kind'] == 'rotor-failure' else 'servo'} {x['rotor']} "
                         f"{'stops' if x['kind'] == 'rotor-failure' else 'freezes'} at {x['time']:g} s" for x in faults)
        row = {k: finite_or_none(rec.get(k)) for k in _RECOVERY_NUMBERS}
        contact, met = rec.get("ground_contact"), rec.get("targets_met")
        row.update(name=str(f["name"])[:120], slug=f["slug"], viewer=f["viewer"] is not None, faults=what,
                   status=str(f.get("status") or "")[:40], hover_kind=str(rec.get("hover_kind") or "")[:20],
                   ground_contact=contact if isinstance(contact, bool) else None,
                   targets_met=met if isinstance(met, bool) else None)
        rows.append(row)
    return rows
