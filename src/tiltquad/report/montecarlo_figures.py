"""The figures of a Monte Carlo campaign (matplotlib PNGs in its ``plots/`` folder): the final
position error's histogram and its scatter against the sampled inputs."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .. import _figures
from ..state import STATE_NAMES, STATE_UNITS

__all__ = ["write_plots", "plot_error_histogram", "plot_error_scatter"]

_STATE_UNIT = dict(zip(STATE_NAMES, STATE_UNITS))


def _columns(table) -> dict[str, np.ndarray]:
    """A result table (``pyarrow.Table`` or mapping) as numpy columns."""
    if isinstance(table, Mapping):
        return {k: np.asarray(v) for k, v in table.items()}
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}


def plot_error_histogram(table, *, ax, success_tol: float | None = None):
    """Histogram of ``final_position_error_m`` (log bins when it spans decades) on ``ax``."""
    cols = _columns(table)
    e = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size and e.min() > 0 and e.max() / e.min() > 100:
        bins = np.geomspace(e.min(), e.max(), 40)
        ax.set_xscale("log")
    else:
        bins = 40
    ax.hist(e, bins=bins, color="#4472c4")
    if success_tol is not None:
        ax.axvline(success_tol, color="#c00000", ls="--", label=f"success < {success_tol:g} m")
        ax.legend()
    ax.set_xlabel("final position error [m]")
    ax.set_ylabel("flights")
    ax.set_title(f"final position error, {e.size} flights")
    return ax


def plot_error_scatter(table, x: str, *, ax, success_tol: float | None = None):
    """``final_position_error_m`` against column ``x`` (or ``"wind_speed"``, horizontal) on ``ax``;
    failures in red."""
    cols = _columns(table)
    e = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    if x == "wind_speed":
        v = np.hypot(cols["wind_x"], cols["wind_y"])
        label = "horizontal wind speed [m/s]"
    else:
        v = np.asarray(cols[x], dtype=np.float64)
        label = _input_label(x)
    ok = np.asarray(cols["success"], dtype=bool) if "success" in cols else np.ones(e.size, bool)
    ax.scatter(v[ok], e[ok], s=6, color="#4472c4", label="success")
    if (~ok).any():
        ax.scatter(v[~ok], e[~ok], s=6, color="#c00000", label="failure")
    if success_tol is not None:
        ax.axhline(success_tol, color="#c00000", ls="--", lw=0.8)
    if e[np.isfinite(e)].size and np.nanmin(e) > 0:
        ax.set_yscale("log")
    ax.set_xlabel(label)
    ax.set_ylabel("final position error [m]")
    ax.legend(loc="best")
    return ax


def _input_label(c: str) -> str:
    from ..params import PARAM_UNITS

    if c.startswith("param_"):
        return f"{c[6:]} [{PARAM_UNITS[c[6:]]}]"
    if c.startswith("dx0_"):
        return f"initial offset {c[4:]} [{_STATE_UNIT[c[4:]]}]"
    return f"{c} [m/s]"


@_figures.style()
def write_plots(table, folder: str | os.PathLike, *, success_tol: float | None = None) -> dict[str, Path]:
    """PNG plots into ``folder``: the error histogram, and the error against mass (if sampled),
    wind speed (if sampled) and the input most correlated with the error (:mod:`tiltquad._figures`)."""
    folder = Path(folder)
    cols = _columns(table)
    out: dict[str, Path] = {}

    def save(fig, name: str) -> None:
        out[f"plot_{name}"] = _figures.save(fig, folder / f"{name}.png", format="png", dpi=110)

    def axes():
        fig = _figures.figure(figsize=(6, 4), layout="constrained")
        return fig, fig.add_subplot()

    fig, ax = axes()
    plot_error_histogram(cols, ax=ax, success_tol=success_tol)
    save(fig, "final_error_hist")
    xs = []
    if "param_m" in cols:
        xs.append("param_m")
    if "wind_x" in cols:
        xs.append("wind_speed")
    e = np.asarray(cols["final_position_error_m"], dtype=np.float64)
    best, best_r = None, 0.0
    for c in cols:
        if c.startswith(("param_", "dx0_")) and c not in xs:
            a = np.asarray(cols[c], dtype=np.float64)
            f = np.isfinite(e)
            if f.sum() > 2 and np.std(a[f]) > 0 and np.std(e[f]) > 0:
                r = abs(float(np.corrcoef(a[f], e[f])[0, 1]))
                if r > best_r:
                    best, best_r = c, r
    if best is not None:
        xs.append(best)
    for x in xs:
        fig, ax = axes()
        plot_error_scatter(cols, x, ax=ax, success_tol=success_tol)
        save(fig, f"error_vs_{x.removeprefix('param_')}")
    return out
