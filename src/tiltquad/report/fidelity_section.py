"""The report's "Fidelity" section: the same flight under the quasi-static and the full model.

Issue 13 asks when the rotor and tilt reaction torques (``fidelity="full"``, :mod:`tiltquad.fidelity`)
can be neglected. This section answers it for one flight flown twice, once per fidelity: the peak
and RMS of the position and attitude differences between the two trajectories, each axis too, with
an overlay of the two flights and the differences against time.

* :func:`fly_both` flies a scenario under both fidelities with the **same** realistic actuators
  (second-order tilt servos in both flights, as :func:`tiltquad.fidelity.compare_scenario`), so
  the difference is the moment balance alone, and writes the two run folders the report reads.
* :func:`fidelity_pairs` finds, among loaded flight folders (:class:`~tiltquad.report._load.Run`),
  the pairs of one scenario and controller flown under the two fidelities
  (``summary.json`` → ``settings.fidelity``).
* :func:`compare_flights` measures a pair; :func:`fidelity_section` gives the template data of
  ``templates/fidelity.html.j2`` (the pattern of :mod:`.robustness_section`: plain values,
  figures registered through ``add``); :func:`fidelity_sections` does both for a list of runs.

Definitions (SI, angles in degrees): on the times of the quasi-static flight within the overlap of
the two (the full flight's columns linearly interpolated there; equal grids are used as they are),
``Δp(t) = |p_full(t) - p_qs(t)|`` (m) and ``Δη(t) = max_k |wrap(η_full,k - η_qs,k)|`` over the
Z-Y-X Euler angles (deg, wrapped to ±180°, the measure of :func:`tiltquad.fidelity.compare_scenario`);
peak ``max_t``, RMS ``sqrt(mean_t(·²))`` over the samples; per axis the same with ``|Δ xE|`` etc.

Folders are untrusted like every result folder: the fidelity is accepted only as one of the two
names, strings reach the page through the template's escaping (cut to 300 characters), metrics
through :func:`~tiltquad.report._load.finite_or_none`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..fidelity import Fidelity
from ..params import VehicleParams
from ..state import EULER, POSITION, STATE_NAMES
from ._load import Run, finite_or_none

__all__ = ["POSITION_AXES", "ATTITUDE_AXES", "run_fidelity", "fidelity_pairs", "compare_flights", "fidelity_figure",
           "fidelity_section", "fidelity_sections", "fly_both"]

POSITION_AXES = STATE_NAMES[POSITION]  # ("xE", "yE", "zE")
ATTITUDE_AXES = STATE_NAMES[EULER]     # ("phi", "theta", "psi")
_METRICS = ("final_position_error_m", "peak_position_error_m", "max_abs_phi_deg", "max_abs_theta_deg",
            "max_abs_alpha_deg", "saturated_fraction")
_TEXT = 300


def run_fidelity(run: Run) -> str | None:
    """The fidelity a flight folder was flown with (``summary.json`` → ``settings.fidelity``):
    ``"quasi-static"`` or ``"full"``; a folder without the key is quasi-static (flown before the
    choice existed); anything else is ``None``."""
    settings = run.summary.get("settings")
    value = settings.get("fidelity", Fidelity.QUASI_STATIC.value) if isinstance(settings, Mapping) else None
    return value if value in (Fidelity.QUASI_STATIC.value, Fidelity.FULL.value) else None


def _key(run: Run) -> tuple[str, str]:
    return run.name, str(run.summary.get("controller", ""))


def fidelity_pairs(runs: Sequence[Run]) -> list[tuple[Run, Run]]:
    """``(quasi-static, full)`` pairs of flight folders of one scenario and controller.

    Parameters
    ----------
    runs : sequence of Run
        Loaded flight folders (other kinds are skipped).

    Returns
    -------
    list of (Run, Run)
        In the order of the first folder of each pair; each folder in at most one pair (the first
        unpaired folder of the other fidelity is taken).
    """
    open_: dict[tuple[tuple[str, str], str], list[Run]] = {}
    pairs: list[tuple[int, Run, Run]] = []
    for k, r in enumerate(runs):
        fid = run_fidelity(r) if isinstance(r, Run) else None
        if fid is None:
            continue
        other = Fidelity.FULL.value if fid == Fidelity.QUASI_STATIC.value else Fidelity.QUASI_STATIC.value
        waiting = open_.get((_key(r), other))
        if waiting:
            first = waiting.pop(0)
            qs, full = (first, r) if fid == Fidelity.FULL.value else (r, first)
            pairs.append((runs.index(first), qs, full))
        else:
            open_.setdefault((_key(r), fid), []).append(r)
    return [(qs, full) for _, qs, full in sorted(pairs, key=lambda p: p[0])]


def _aligned(qs: Run, full: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(t, x_qs, x_full)``: (n,), (n, 12), (n, 12) on the quasi-static times within the overlap."""
    xq, xf = qs.states(), full.states()
    tq_, tf = np.asarray(qs.t, dtype=np.float64), np.asarray(full.t, dtype=np.float64)
    if xq is None or xf is None or len(tq_) < 2 or len(tf) < 2:
        return None
    if len(tq_) == len(tf) and np.array_equal(tq_, tf):
        return tq_, xq, xf
    if np.any(np.diff(tf) <= 0):
        return None
    keep = (tq_ >= tf[0]) & (tq_ <= tf[-1])
    if keep.sum() < 2:
        return None
    t = tq_[keep]
    return t, xq[keep], np.stack([np.interp(t, tf, xf[:, j]) for j in range(12)], axis=1)


def _row(name: str, unit: str, d: np.ndarray, t: np.ndarray) -> dict[str, Any]:
    k = int(np.argmax(d))
    return {"name": name, "unit": unit, "peak": float(d[k]), "rms": float(math.sqrt(np.mean(d * d))),
            "t_peak": float(t[k])}


def compare_flights(qs: Run, full: Run) -> dict[str, Any] | None:
    """The differences between a quasi-static and a full flight (module docstring).

    Returns
    -------
    dict or None
        ``t`` (n,) s; ``dp`` (n,) m; ``deta`` (n,) deg; ``rows``: list of dicts ``name``, ``unit``,
        ``peak``, ``rms``, ``t_peak`` (s) for ``position`` (|Δp|, m), ``xE yE zE`` (m),
        ``attitude`` (max |Δη|, deg), ``phi theta psi`` (deg); ``peak_position_m``,
        ``rms_position_m``, ``peak_attitude_deg``, ``rms_attitude_deg``. ``None`` when a
        trajectory lacks a state column or the two share fewer than 2 samples.
    """
    al = _aligned(qs, full)
    if al is None:
        return None
    t, xq, xf = al
    dpos = xf[:, POSITION] - xq[:, POSITION]
    de = xf[:, EULER] - xq[:, EULER]
    de = np.degrees(np.abs(de - 2.0 * np.pi * np.round(de / (2.0 * np.pi))))
    dp, deta = np.sqrt(np.sum(dpos * dpos, axis=1)), de.max(axis=1)
    rows = [_row("position", "m", dp, t)] + [_row(n, "m", np.abs(dpos[:, j]), t) for j, n in enumerate(POSITION_AXES)]
    rows += [_row("attitude", "deg", deta, t)] + [_row(n, "deg", de[:, j], t) for j, n in enumerate(ATTITUDE_AXES)]
    return {"t": t, "x_qs": xq, "x_full": xf, "dp": dp, "deta": deta, "rows": rows,
            "peak_position_m": rows[0]["peak"], "rms_position_m": rows[0]["rms"],
            "peak_attitude_deg": rows[4]["peak"], "rms_attitude_deg": rows[4]["rms"]}


def fidelity_figure(cmp: Mapping[str, Any]):
    """Overlay of the two flights (position and attitude, quasi-static solid, full dashed) and the
    differences ``Δp`` (mm) and ``Δη`` (deg) against time, in the style of the report's time plots."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    from . import labels
    from .figures import COLORS, FONT, decimate

    idx = decimate(len(cmp["t"]))
    t = np.asarray(cmp["t"][idx], dtype=np.float32)
    names = list(POSITION_AXES) + list(ATTITUDE_AXES)
    titles = [f"{labels.html(n)} [{'m' if n in POSITION_AXES else 'deg'}]" for n in names]
    fig = make_subplots(rows=3, cols=3, shared_xaxes=True, vertical_spacing=0.08, horizontal_spacing=0.07,
                        subplot_titles=titles + ["|Δp| [mm]", "max |Δη| [deg]", ""])
    cols = list(range(9, 12)) + list(range(3, 6))
    for k, (n, j) in enumerate(zip(names, cols)):
        scale = 1.0 if n in POSITION_AXES else 180.0 / math.pi
        for key, label, color, dash in (("x_qs", "quasi-static", COLORS[0], None), ("x_full", "full", COLORS[1], "dash")):
            fig.add_trace(go.Scatter(x=t, y=np.asarray(cmp[key][idx, j] * scale, dtype=np.float32), mode="lines",
                                     name=label, legendgroup=label, showlegend=k == 0,
                                     line=dict(color=color, width=1.6, dash=dash),
                                     hovertemplate=f"{labels.html(n)} {label} = %{{y:.4g}}<extra></extra>"),
                          row=k // 3 + 1, col=k % 3 + 1)
    for col, (key, scale, label) in enumerate((("dp", 1e3, "|Δp|"), ("deta", 1.0, "max |Δη|")), start=1):
        fig.add_trace(go.Scatter(x=t, y=np.asarray(cmp[key][idx] * scale, dtype=np.float32), mode="lines",
                                 name="difference", legendgroup="difference", showlegend=col == 1,
                                 line=dict(color=COLORS[2], width=1.6),
                                 hovertemplate=f"{label} = %{{y:.4g}}<extra></extra>"), row=3, col=col)
    for col in (1, 2, 3):
        fig.update_xaxes(title_text="t [s]", row=3, col=col)
    fig.update_layout(height=3 * 190 + 80, margin=dict(l=60, r=20, t=72, b=40), font=FONT, hovermode="x unified",
                      legend=dict(orientation="h", yanchor="bottom", y=1.06, xanchor="left", x=0))
    return fig


def _text(v: Any) -> str:
    return str(v)[:_TEXT]


def fidelity_section(k: int, qs: Run, full: Run, add: Callable[[Any], str | None]) -> dict[str, Any] | None:
    """Template data of one pair for ``templates/fidelity.html.j2``.

    Parameters
    ----------
    k : int
        The pair's index on the page (its anchor is ``fidelity-{k+1}``).
    qs, full : Run
        The quasi-static and the full flight (:func:`fidelity_pairs`).
    add : callable
        Registers a plotly figure, returns its id (``Context.add`` of :mod:`.sections`).

    Returns
    -------
    dict or None
        ``index``, ``slug``, ``name`` (scenario), ``controller``, ``path_qs``, ``path_full`` (str,
        escaped by the template), ``rows`` (:func:`compare_flights`' rows: numbers in SI / deg),
        ``peak_position_m``, ``rms_position_m``, ``peak_attitude_deg``, ``rms_attitude_deg``,
        ``metrics``: rows ``name``, ``qs``, ``full`` (each flight's own ``summary.json`` metric or
        None), ``figures``: ids. ``None`` when the two flights cannot be compared.
    """
    cmp = compare_flights(qs, full)
    if cmp is None:
        return None

    def metric(run: Run, name: str):
        m = run.summary.get("metrics")
        return finite_or_none(m.get(name)) if isinstance(m, Mapping) else None

    fig = add(fidelity_figure(cmp))
    return {"index": k, "slug": f"fidelity-{k + 1}", "name": _text(qs.name), "controller": _text(_key(qs)[1]),
            "path_qs": _text(qs.path), "path_full": _text(full.path), "rows": cmp["rows"],
            **{key: cmp[key] for key in ("peak_position_m", "rms_position_m", "peak_attitude_deg", "rms_attitude_deg")},
            "metrics": [{"name": n, "qs": metric(qs, n), "full": metric(full, n)} for n in _METRICS],
            "figures": [fig] if fig else []}


def fidelity_sections(runs: Sequence[Any], add: Callable[[Any], str | None]) -> list[dict[str, Any]]:
    """:func:`fidelity_section` of every :func:`fidelity_pairs` pair among ``runs`` (the page's
    ``fidelity`` list; empty when no scenario was flown under both fidelities)."""
    out = [fidelity_section(k, qs, full, add) for k, (qs, full) in enumerate(fidelity_pairs(list(runs)))]
    return [s for s in out if s is not None]


def fly_both(name: str, params: VehicleParams, out_dir: str | os.PathLike, *, controller: str = "lqr",
             t_final: float | None = None, dt: float = 1e-3, controller_dt: float = 2e-3, tilt_deg: float = 10.0,
             plots: bool = False, force: bool = False) -> tuple[Path, Path]:
    """Fly scenario ``name`` under both fidelities and write the two run folders.

    Both flights use the same controller (designed once for ``params``) and the same realistic
    actuators with the second-order tilt servo, so they differ only by the moment balance.

    Parameters
    ----------
    name : str
        A :class:`~tiltquad.sim.scenarios.Scenario` name.
    params : VehicleParams
    out_dir : path
        The folders ``out_dir/<name>-quasi-static`` and ``out_dir/<name>-full`` are written
        (:func:`~tiltquad.report.run_folder.write_run`; an existing non-run folder refused unless
        ``force``).
    controller : str
        A :class:`~tiltquad.sim.scenarios.ControllerKind` value.
    t_final : float, s, optional
        Shorter or longer than the scenario's own duration (a multiple of ``dt``).
    dt, controller_dt : float, s
    tilt_deg : float
        Attitude of ``tilted-hover``, deg.
    plots : bool
        Also write each folder's PNG plots.

    Returns
    -------
    (Path, Path)
        The quasi-static and the full folder.
    """
    from ..actuators import Actuators, ServoModel
    from ..sim.scenarios import ControllerKind, Scenario, ScenarioResult, make_controller, metrics, scenario
    from ..sim.simulate import simulate
    from .run_folder import write_run

    name = Scenario(name).value
    kind = ControllerKind(controller).value
    spec = scenario(name, params, tilt_deg=tilt_deg)
    act = Actuators.realistic(params, servo=ServoModel.SECOND_ORDER)
    paths = []
    for fid in (Fidelity.QUASI_STATIC.value, Fidelity.FULL.value):
        ctrl = make_controller(kind, params, dt=controller_dt)  # the same design, a fresh object per flight
        traj = simulate(params, ctrl, x0=spec.x0, t_final=spec.t_final if t_final is None else t_final, dt=dt,
                        reference=spec.reference, wind=spec.wind, actuators=act, controller_dt=controller_dt,
                        fidelity=fid)
        result = ScenarioResult(spec=spec, controller=kind, trajectory=traj, metrics=metrics(traj, spec, params),
                                controller_object=ctrl)
        paths.append(write_run(result, params, Path(out_dir) / f"{name}-{fid}", plots=plots, force=force))
    return paths[0], paths[1]
