"""A robustness run folder (``tiltquad robustness -o DIR``): margins, the worst case, the region maps.

Files
    ``robustness.json``: the input margins (:meth:`Margins.to_dict`), the worst vehicle of
    the uncertainty box for the disk margin (:meth:`WorstCase.to_dict`), the sampled region's
    summary (:meth:`SampledRegion.to_dict`), the certified region's level and axis offsets, and
    their ratio per state; ``margins.txt``: the per-channel table; ``disk_margin.png``: disk margin
    against frequency (simultaneous and loop-at-a-time); ``region_maps.png``: the recovered pair maps.

The whole folder is written into a temporary sibling and renamed into place at the end
(:func:`tiltquad._rundir.staged_folder`, marker kind ``"robustness"``); the folder must be absent,
empty or an earlier robustness run, or ``force`` given (:func:`tiltquad._rundir.check_target`,
checked before anything is computed).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .. import _figures
from .._io import atomic_write_text
from .._rundir import check_target, staged_folder
from ..params import VehicleParams
from .margins import Margins, margins
from .region import certified_region
from .sampled import SampledRegion, sampled_region
from .worst_case import worst_case

__all__ = ["robustness_run", "plot_disk_margin", "plot_region_maps"]


@_figures.style()
def plot_disk_margin(m: Margins, path: Path) -> None:
    """Disk margin vs frequency (simultaneous, each channel loop-at-a-time) as a PNG."""
    fig = _figures.figure(figsize=(7, 4))
    ax = fig.add_subplot()
    for j, name in enumerate(m.channel_names):
        ax.semilogx(m.frequencies, m.loop_alpha_curve[:, j], lw=0.8, alpha=0.6, label=f"{name} alone")
    ax.semilogx(m.frequencies, m.alpha_curve, "k", lw=2, label="all channels")
    ax.axhline(2.0 / 3.0, color="r", ls="--", lw=1, label="gain [0.5, 2]")
    ax.set_ylim(0, 3)
    ax.set_xlabel("frequency, rad/s")
    ax.set_ylabel("disk margin alpha")
    ax.set_title(f"{m.at.value} disk margin: alpha = {m.alpha:.3f} at {m.omega:.3g} rad/s")
    ax.legend(fontsize=6, ncol=3)
    fig.tight_layout()
    _figures.save(fig, path, dpi=110)


@_figures.style()
def plot_region_maps(S: SampledRegion, path: Path) -> None:
    """The recovered pair maps (white: recovered) as a PNG, SI units with angles in degrees."""
    angles = {"phi", "theta", "psi"}
    fig = _figures.figure(figsize=(4 * len(S.maps), 3.6))
    axes = fig.subplots(1, len(S.maps))
    for ax, (key, mp) in zip(np.atleast_1d(axes), S.maps.items()):
        a, b = key.split("-")
        va = np.degrees(mp[a]) if a in angles else mp[a]
        vb = np.degrees(mp[b]) if b in angles else mp[b]
        ax.pcolormesh(vb, va, mp["recovered"].astype(float), cmap="gray", vmin=0, vmax=1, shading="nearest")
        ax.set_xlabel(b + (" deg" if b in angles else ""))
        ax.set_ylabel(a + (" deg" if a in angles else ""))
        ax.set_title(f"{key}: recovered {mp['recovered'].mean():.0%}")
    fig.tight_layout()
    _figures.save(fig, path, dpi=110)


def robustness_run(controller, params: VehicleParams, out_dir, *, uncertainty=None, flights: int = 65_536,
                   worst_samples: int = 128, worst_generations: int = 20, certified_samples: int = 2**12,
                   force: bool = False) -> dict:
    """Compute the margins, the worst case, the certified and sampled regions; write ``out_dir``.

    Parameters
    ----------
    controller : LQRController or LQRDesign
    params : VehicleParams
    out_dir : path
        Absent, empty, an earlier robustness run, or any folder with ``force``.
    uncertainty : Uncertainty, optional
        Default: the ``uncertainty-default`` preset.
    flights : int
        Flights of the sampled region.
    worst_samples, worst_generations : int
        Monte Carlo samples seeding the worst case; differential-evolution generations.
    certified_samples : int
        Samples of the certified region's check.
    force : bool

    Returns
    -------
    dict
        What ``robustness.json`` holds.
    """
    out = check_target(out_dir, "robustness", force=force)  # the run-folder rule, before computing
    m_in = margins(controller, params)
    w = worst_case(controller, params, uncertainty, n_samples=worst_samples, n_seeds=min(16, worst_samples),
                   maxiter=worst_generations)
    R = certified_region(controller, params, n_samples=certified_samples)
    S = sampled_region(controller, params, n=flights, n_axis=min(200, flights // 200), map_size=min(101, int(math.sqrt(flights / 8))))
    ratio = {s: (R.axis_offsets[s] / min(-lo, hi) if min(-lo, hi) > 0 else None) for s, (lo, hi) in S.axis_reach.items()}
    doc = {"margins_input": m_in.to_dict(), "worst_case": w.to_dict(),
           "certified_region": {"c": R.c, "axis_offsets": R.axis_offsets, "extents": R.extents, "repr": repr(R)},
           "sampled_region": S.to_dict(), "ratio_certified_to_sampled": ratio}
    with staged_folder(out, "robustness") as tmp:
        atomic_write_text(tmp / "robustness.json", json.dumps(doc, indent=1, default=str) + "\n")
        atomic_write_text(tmp / "margins.txt", m_in.table() + "\n")
        plot_disk_margin(m_in, tmp / "disk_margin.png")
        plot_region_maps(S, tmp / "region_maps.png")
    return doc
