"""Interactive plotly figures of recorded results (time plots, gains, poles). Data in, figure out."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import plotly.graph_objects as go
from markupsafe import escape
from plotly.subplots import make_subplots

from ..params import VehicleParams
from ..state import INPUT_NAMES
from . import labels
from .labels import LIMIT_SHOWN
from ._load import Run, Table

__all__ = ["decimate", "tracking_errors", "tracking_figure", "states_figure", "inputs_figure", "linear_vs_nonlinear_figure", "gains_figure",
           "poles_figure", "eigenvalues_figure", "mc_error_histogram", "mc_error_scatter", "MAX_POINTS",
           "MAX_SCATTER"]

#: Largest number of samples drawn per trace in the interactive time plots (the files keep all).
MAX_POINTS = 1500
#: Largest number of samples drawn in the tracking-error plot (it is one small figure per pose flight).
MAX_TRACKING_POINTS = 600
#: Largest number of samples drawn in a Monte Carlo scatter plot (evenly strided by sample).
MAX_SCATTER = 5000
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")
FONT = dict(family="system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif", size=12)


def decimate(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices of at most ``max_points`` evenly strided samples of ``n``, the last one included."""
    if n <= max_points:
        return np.arange(n)
    step = math.ceil(n / max_points)
    idx = np.arange(0, n, step)
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


_ANGLES = frozenset({"phi", "theta", "psi", "alpha1", "alpha2", "alpha3", "alpha4"})


def _scale(name: str, units=None) -> tuple[float, str]:
    """(factor, unit) for display: angles recorded in rad are drawn in degrees (the files keep rad)."""
    unit = labels.unit(name, units) or labels.unit(name)
    base = name.split("_")[0]
    if base in _ANGLES and unit == "rad":
        return 180.0 / math.pi, "deg"
    return 1.0, unit


def _title(name: str, units=None) -> str:
    """A subplot title ``label [unit]``; the unit comes from a CSV header, so it is escaped (plotly
    reads a few HTML tags in its text)."""
    return f"{labels.html(name)} [{escape(_scale(name, units)[1])}]" if name else ""


def _y(table, key: str, idx, name: str | None = None) -> np.ndarray:
    """Column ``key`` at the samples ``idx``, in display units (see :func:`_scale`)."""
    k, _ = _scale(name or key, table.units)
    return _f32(np.asarray(table[key][idx], dtype=np.float64) * k)


def _f32(a) -> np.ndarray:
    # Display precision is plenty at float32 and halves the embedded data.
    return np.asarray(a, dtype=np.float32)


def _layout(fig: go.Figure, *, height: int, title: str | None = None) -> go.Figure:
    # The legend sits in its own band above the subplot titles (they are ~20 px above each plot).
    top = 96 if title else 72
    band = 30 / max(height - top - 40, 1)
    fig.update_layout(height=height, margin=dict(l=60, r=20, t=top, b=40), font=FONT,
                      title=dict(text=title, y=0.995, yanchor="top") if title else None, hovermode="x unified",
                      legend=dict(orientation="h", yanchor="bottom", y=1.0 + band, xanchor="left", x=0))
    return fig


def tracking_errors(run: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(t (N,), position error (N,) m, attitude error (N,) rad)`` of a flight against its pose
    reference (``pose_reference.csv``), or ``None`` without one or without the states.

    The position error is ``|p - p_ref|``; the attitude error the angle of the rotation between the
    flown and the reference attitude, ``2 asin(‖R - R_ref‖_F / √8)`` (the measure of
    :func:`tiltquad.reference.scenarios.pose_metrics`), independent of the Euler angles."""
    from ..model import rotation_matrix

    X = run.states()
    ref = run.pose_at(run.t) if X is not None else None
    if ref is None:
        return None
    ok = np.all(np.isfinite(X), axis=1)
    t, X, ref = run.t[ok], X[ok], ref[ok]
    ep = np.linalg.norm(X[:, 9:12] - ref[:, :3], axis=1)
    dR = np.linalg.norm(rotation_matrix(X[:, 3:6]) - rotation_matrix(ref[:, 3:6]), axis=(1, 2))
    return t, ep, 2.0 * np.arcsin(np.clip(dR / math.sqrt(8.0), 0.0, 1.0))


def tracking_figure(run: Run) -> go.Figure | None:
    """Position error norm (mm) and attitude error (deg) against time, for a flight with a pose
    reference (:func:`tracking_errors`); ``None`` otherwise."""
    err = tracking_errors(run)
    if err is None or len(err[0]) == 0:
        return None
    t, ep, ea = err
    idx = decimate(len(t), MAX_TRACKING_POINTS)
    fig = make_subplots(rows=1, cols=2, horizontal_spacing=0.1,
                        subplot_titles=["position error |p − p<sub>ref</sub>| [mm]", "attitude error [deg]"])
    for col, (y, name) in enumerate(((1e3 * ep, "position error"), (np.degrees(ea), "attitude error")), start=1):
        fig.add_trace(go.Scatter(x=_f32(t[idx]), y=_f32(y[idx]), mode="lines", name=name, showlegend=False,
                                 line=dict(color=COLORS[col - 1], width=1.6),
                                 hovertemplate=f"{name} = %{{y:.4g}}<extra></extra>"), row=1, col=col)
        fig.update_xaxes(title_text="t [s]", row=1, col=col)
    return _layout(fig, height=300)


def states_figure(run: Run) -> go.Figure | None:
    """The 12 states against time, each with its reference (dashed) where recorded."""
    tr = run.trajectory
    present = [(g, [n for n in names if n in tr]) for g, names in labels.STATE_GROUPS]
    present = [(g, ns) for g, ns in present if ns]
    if not present:
        return None
    idx = decimate(tr.n_rows)
    t = _f32(tr["t"][idx])
    fig = make_subplots(rows=len(present), cols=3, shared_xaxes=True, vertical_spacing=0.06,
                        horizontal_spacing=0.07,
                        subplot_titles=[_title(n, tr.units) for _, ns in present for n in (list(ns) + ["", "", ""])[:3]])
    shown = set()
    for row, (_, names) in enumerate(present, start=1):
        for col, n in enumerate(names, start=1):
            fig.add_trace(go.Scatter(x=t, y=_y(tr, n, idx), mode="lines", name="actual", legendgroup="actual",
                                     showlegend="actual" not in shown, line=dict(color=COLORS[0], width=1.6),
                                     hovertemplate=f"{labels.html(n)} = %{{y:.4g}}<extra></extra>"),
                          row=row, col=col)
            shown.add("actual")
            if f"{n}_ref" in tr:
                fig.add_trace(go.Scatter(x=t, y=_y(tr, f"{n}_ref", idx, n), mode="lines", name="reference",
                                         legendgroup="reference", showlegend="reference" not in shown,
                                         line=dict(color="#555", width=1.2, dash="dash"),
                                         hovertemplate=f"{labels.html(n)} ref = %{{y:.4g}}<extra></extra>"),
                              row=row, col=col)
                shown.add("reference")
    for col in (1, 2, 3):
        fig.update_xaxes(title_text="t [s]", row=len(present), col=col)
    return _layout(fig, height=190 * len(present) + 80)


def inputs_figure(run: Run, params: VehicleParams | None = None) -> go.Figure | None:
    """Commanded (dashed) and actual (solid) rotor speeds and tilts, with the limits (dotted)."""
    tr = run.trajectory
    groups = [(g, [n for n in names if n in tr or f"{n}_cmd" in tr]) for g, names in labels.INPUT_GROUPS]
    groups = [(g, ns) for g, ns in groups if ns]
    if not groups:
        return None
    idx = decimate(tr.n_rows)
    t = _f32(tr["t"][idx])
    fig = make_subplots(rows=len(groups), cols=4, shared_xaxes=True, vertical_spacing=0.12, horizontal_spacing=0.06,
                        subplot_titles=[_title(n, tr.units) for _, ns in groups for n in (list(ns) + [""] * 4)[:4]])
    shown = set()
    for row, (g, names) in enumerate(groups, start=1):
        for col, n in enumerate(names, start=1):
            for key, kind, dash, color in ((f"{n}_cmd", "commanded", "dash", "#ff7f0e"), (n, "actual", None, COLORS[0])):
                if key in tr:
                    fig.add_trace(go.Scatter(x=t, y=_y(tr, key, idx, n), mode="lines", name=kind, legendgroup=kind,
                                             showlegend=kind not in shown, line=dict(color=color, width=1.5, dash=dash),
                                             hovertemplate=f"{labels.html(n)} {kind} = %{{y:.4g}}<extra></extra>"),
                                  row=row, col=col)
                    shown.add(kind)
            if params is not None:
                # The limit is drawn only when the input comes near it: otherwise it would
                # squash the curve into a flat line.
                lim = params.omega_max if n.startswith("Omega") else params.alpha_max
                peak = max(float(np.nanmax(np.abs(tr[key]))) for key in (n, f"{n}_cmd") if key in tr)
                if peak >= LIMIT_SHOWN * lim:
                    lim *= _scale(n, tr.units)[0]
                    sign = (1, -1, 1, -1)[INPUT_NAMES.index(n) % 4] if n.startswith("Omega") else None
                    for y in ((sign * lim,) if sign is not None else (-lim, lim)):
                        fig.add_hline(y=y, line=dict(color="#c00", width=1, dash="dot"), row=row, col=col)
    for col in range(1, 5):
        fig.update_xaxes(title_text="t [s]", row=len(groups), col=col)
    return _layout(fig, height=230 * len(groups) + 80)


def linear_vs_nonlinear_figure(table: Table) -> go.Figure | None:
    """Each state that has ``<state>_linear`` and ``<state>_nonlinear`` columns, both against time."""
    names = [n[: -len("_linear")] for n in table.names if n.endswith("_linear") and n[: -len("_linear")] + "_nonlinear" in table]
    if not names:
        return None
    idx = decimate(table.n_rows)
    t = _f32(table["t"][idx])
    ncol = 3
    nrow = math.ceil(len(names) / ncol)
    fig = make_subplots(rows=nrow, cols=ncol, shared_xaxes=True, vertical_spacing=0.08 if nrow > 1 else 0.1,
                        horizontal_spacing=0.07,
                        subplot_titles=[_title(n, table.units) for n in names])
    for k, n in enumerate(names):
        row, col = divmod(k, ncol)
        for key, kind, dash, color in ((f"{n}_nonlinear", "nonlinear", None, COLORS[0]), (f"{n}_linear", "linear", "dash", "#ff7f0e")):
            fig.add_trace(go.Scatter(x=t, y=_y(table, key, idx, n), mode="lines", name=kind, legendgroup=kind,
                                     showlegend=k == 0, line=dict(color=color, width=1.5, dash=dash),
                                     hovertemplate=f"{labels.html(n)} {kind} = %{{y:.4g}}<extra></extra>"),
                          row=row + 1, col=col + 1)
    for col in range(1, ncol + 1):
        fig.update_xaxes(title_text="t [s]", row=nrow, col=col)
    return _layout(fig, height=190 * nrow + 80)


def gains_figure(K, state_names: Sequence[str], input_names: Sequence[str]) -> go.Figure:
    """The gain matrix K (inputs × states) as a heat map, diverging about zero, values written in
    (entries below 1e-9 of the largest are round-off and shown as 0)."""
    K = np.array(K, dtype=np.float64)
    K[np.abs(K) < 1e-9 * (np.max(np.abs(K)) if K.size else 0.0)] = 0.0
    zmax = float(np.max(np.abs(K))) or 1.0
    x = [labels.html(n) for n in state_names]
    y = [labels.html(n) for n in input_names]
    text = [[("0" if v == 0 else f"{v:.3g}") for v in row] for row in K]
    fig = go.Figure(go.Heatmap(z=K, x=x, y=y, text=text, texttemplate="%{text}", textfont=dict(size=10),
                               colorscale="RdBu_r", zmid=0.0, zmin=-zmax, zmax=zmax,
                               colorbar=dict(title=dict(text="gain (SI)")),
                               hovertemplate="d %{y} / d %{x} = %{z:.5g}<extra></extra>"))
    fig.update_yaxes(autorange="reversed", title_text="input")
    fig.update_xaxes(title_text="state deviation", side="top")
    fig.update_layout(height=80 + 42 * len(input_names), margin=dict(l=70, r=20, t=70, b=20), font=FONT)
    return fig


def _complex_list(values) -> np.ndarray:
    out = []
    for v in values:
        if isinstance(v, (list, tuple)):
            out.append(complex(float(v[0]), float(v[1]) if len(v) > 1 else 0.0))
        else:
            out.append(complex(float(v)))
    return np.array(out, dtype=np.complex128)


def poles_figure(series: Sequence[tuple[str, Sequence]], *, discrete: bool = False) -> go.Figure:
    """Poles in the complex plane: ``series`` of (name, values as re or [re, im]); the unit circle
    for a discrete-time design."""
    fig = go.Figure()
    symbols = ("x", "circle-open", "diamond", "square-open")
    for k, (name, values) in enumerate(series):
        z = _complex_list(values)
        fig.add_trace(go.Scatter(x=z.real, y=z.imag, mode="markers", name=name,
                                 marker=dict(symbol=symbols[k % 4], size=10, color=COLORS[k % 4], line=dict(width=2)),
                                 hovertemplate="%{x:.4g} %{y:+.4g} j<extra>" + name + "</extra>"))
    if discrete:
        a = np.linspace(0, 2 * np.pi, 200)
        fig.add_trace(go.Scatter(x=np.cos(a), y=np.sin(a), mode="lines", name="unit circle",
                                 line=dict(color="#999", dash="dot"), hoverinfo="skip"))
    fig.add_vline(x=0.0, line=dict(color="#bbb", width=1))
    fig.add_hline(y=0.0, line=dict(color="#bbb", width=1))
    fig.update_xaxes(title_text="real part" + (" (z-plane)" if discrete else " [1/s]"))
    fig.update_yaxes(title_text="imaginary part" + ("" if discrete else " [rad/s]"))
    fig.update_layout(height=380, margin=dict(l=60, r=20, t=30, b=40), font=FONT)
    return fig


def eigenvalues_figure(eig) -> go.Figure:
    """Open-loop eigenvalues of A in the complex plane."""
    return poles_figure([("eigenvalues of A", eig)])


# ------------------------------------------------------------------------------ Monte Carlo
_OK, _BAD, _TOL = "#1f77b4", "#d62728", "#d62728"


def mc_error_histogram(err, *, tol: float | None = None, bins: int = 40) -> go.Figure | None:
    """Histogram of the final position error of every flight (finite values; the counts are
    binned here so the page does not embed every sample) with the success tolerance dashed."""
    e = np.asarray(err, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return None
    lo, hi = float(e.min()), float(e.max())
    if tol is not None and math.isfinite(tol):
        lo, hi = min(lo, 0.0), max(hi, tol)
    if hi <= lo:
        hi = lo + 1.0
    counts, edges = np.histogram(e, bins=bins, range=(lo, hi))
    fig = go.Figure(go.Bar(x=_f32((edges[:-1] + edges[1:]) / 2), y=counts, width=_f32(np.diff(edges)),
                           marker_color=_OK, name="flights",
                           hovertemplate="%{x:.4g} m: %{y} flights<extra></extra>"))
    if tol is not None and math.isfinite(tol):
        fig.add_vline(x=tol, line=dict(color=_TOL, dash="dash"), annotation_text=f"success < {tol:g} m",
                      annotation_position="top right")
    _layout(fig, height=340, title=f"final position error, {e.size} flights")
    fig.update_layout(hovermode="closest", bargap=0, showlegend=False)
    fig.update_xaxes(title_text="final position error [m]")
    fig.update_yaxes(title_text="flights")
    return fig


def mc_error_scatter(x, err, ok=None, *, xlabel: str, tol: float | None = None, sample=None,
                     max_points: int = MAX_SCATTER) -> go.Figure | None:
    """Final position error against an input, successes blue and failures red (at most
    ``max_points`` samples, evenly strided), the tolerance dashed."""
    x = np.asarray(x, dtype=np.float64)
    e = np.asarray(err, dtype=np.float64)
    if x.size == 0 or x.shape != e.shape:
        return None
    ok = np.ones(e.size, bool) if ok is None else np.asarray(ok, dtype=bool)
    sample = np.arange(e.size) if sample is None else np.asarray(sample)
    idx = decimate(e.size, max_points)
    x, e, ok, sample = x[idx], e[idx], ok[idx], sample[idx]
    fig = go.Figure()
    for mask, name, color in ((ok, "success", _OK), (~ok, "failure", _BAD)):
        if mask.any():
            fig.add_trace(go.Scatter(x=_f32(x[mask]), y=_f32(e[mask]), mode="markers", name=name,
                                       marker=dict(size=5, color=color), customdata=sample[mask],
                                       hovertemplate="sample %{customdata}: %{x:.4g}, %{y:.4g} m<extra></extra>"))
    if tol is not None and math.isfinite(tol):
        fig.add_hline(y=tol, line=dict(color=_TOL, dash="dash", width=1))
    n_all = idx.size if idx.size == 0 else int(np.asarray(err).size)
    title = f"final position error vs {xlabel}" + (f" ({idx.size} of {n_all} samples)" if idx.size < n_all else "")
    _layout(fig, height=340, title=title)
    fig.update_layout(hovermode="closest")
    fig.update_xaxes(title_text=xlabel)
    fig.update_yaxes(title_text="final position error [m]")
    return fig
