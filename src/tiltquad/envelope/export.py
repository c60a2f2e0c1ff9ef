"""The ``tiltquad envelope`` command's work: the failure table and the (φ, θ) margin maps on disk."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np

from .. import _figures
from .._io import atomic_write_bytes
from .._rundir import check_target, staged_folder
from ..errors import InputError
from ..params import VehicleParams
from .failures import FailureCase, case_label, failed_hover, failure_table
from .hover import HoverEnvelope, hover_envelope
from .wrench import wrench_set

__all__ = ["parse_stuck_tilts", "cases_for", "render_cases", "write_maps"]


def parse_stuck_tilts(items) -> dict[int, float]:
    """``["K=DEG", ...]`` -> ``{K: rad}`` (one-line InputError naming the bad item)."""
    out: dict[int, float] = {}
    for item in items or ():
        text = str(item)
        k, sep, deg = text.partition("=")
        try:
            rotor, value = int(k), float(deg)
        except ValueError:
            rotor, value = 0, math.nan
        if not sep or not 1 <= rotor <= 4 or not math.isfinite(value):
            raise InputError(f"--stuck-tilt {text[:80]!r}: must be K=DEG with K in 1..4 and DEG a number")
        if rotor in out:
            raise InputError(f"--stuck-tilt {text[:80]!r}: servo {rotor} is given twice")
        out[rotor] = math.radians(value)
    return out


def check_stuck_tilts(tilts: dict[int, float], params: VehicleParams) -> None:
    """One-line InputError, in degrees as the option is, for a stuck tilt beyond ``alpha_max``."""
    for k, a in tilts.items():
        if abs(a) > params.alpha_max:
            raise InputError(f"--stuck-tilt {k}={math.degrees(a):.12g}: beyond alpha_max = "
                             f"{math.degrees(params.alpha_max):.12g} deg")


def cases_for(params: VehicleParams, failed=(), stuck=None) -> list[FailureCase]:
    """The one case asked for, or the whole failure table (22 cases) when nothing is asked."""
    if failed or stuck:
        return [failed_hover(params, tuple(failed), stuck or None)]
    return failure_table(params)


def _row(c: FailureCase, params: VehicleParams) -> dict:
    label = case_label(wrench_set(params, failed_rotors=c.failed_rotors, stuck_tilts=dict(c.stuck_tilts)))
    row = {"case": label, "kind": c.kind}
    if c.strict is not None:
        row["strict margin"] = f"{c.strict_margin:.4f}"
        row["attitude (deg)"] = "{:.2f}, {:.2f}".format(*np.degrees(c.strict.attitude[:2]))
        row["inputs |Omega| (rad/s), alpha (deg)"] = (" ".join(f"{abs(v):.0f}" for v in c.strict.u[:4]) + " / "
                                                       + " ".join(f"{math.degrees(v):.1f}" for v in c.strict.u[4:]))
    if c.relaxed is not None:
        row["relaxed margin"] = f"{c.relaxed_margin:.4f}"
        row["spin (rad/s)"] = f"{c.relaxed.spin_rate:.2f}"
    return row


def render_cases(cases: list[FailureCase], params: VehicleParams, fmt: str) -> str:
    """The failure table as aligned text or JSON (SI units)."""
    if fmt == "json":
        return json.dumps([c.to_dict() for c in cases], indent=2, default=float)
    rows = [_row(c, params) for c in cases]
    cols = ["case", "kind", "strict margin", "attitude (deg)", "relaxed margin", "spin (rad/s)",
            "inputs |Omega| (rad/s), alpha (deg)"]
    width = {k: max(len(k), *(len(r.get(k, "")) for r in rows)) for k in cols}
    lines = ["  ".join(k.ljust(width[k]) for k in cols), "  ".join("-" * width[k] for k in cols)]
    lines += ["  ".join(r.get(k, "").ljust(width[k]) for k in cols) for r in rows]
    return "\n".join(line.rstrip() for line in lines)


@_figures.style()
def _map_png(env: HoverEnvelope, title: str) -> bytes:
    fig = _figures.figure(figsize=(5.5, 4.5))
    ax = fig.add_subplot()
    d = np.degrees
    im = ax.pcolormesh(d(env.theta), d(env.phi), env.margin, shading="nearest", cmap="viridis")
    fig.colorbar(im, ax=ax, label="margin (scaled)")
    ax.set_xlabel("pitch θ (deg)")
    ax.set_ylabel("roll φ (deg)")
    ax.set_title(title, fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


ENVELOPE_FILE = "envelope.json"


def is_envelope_folder(folder: Path) -> bool:
    """Whether ``folder`` (no run marker) is an envelope run from before markers: only files
    :func:`write_maps` writes, among them an ``envelope.json`` of kind "tiltquad envelope" (read
    if at most 64 MiB; a user's own ``margin_nominal.csv`` alone is not a run)."""
    names = [p.name for p in folder.iterdir()]
    own = all(n == ENVELOPE_FILE or (n.rpartition(".")[0] in ("margin_nominal", "margin_case")
                                      and n.rpartition(".")[2] in ("npz", "csv", "png")) for n in names)
    doc = folder / ENVELOPE_FILE
    if not (own and ENVELOPE_FILE in names) or doc.is_symlink() or not doc.is_file() or doc.stat().st_size > 1 << 26:
        return False
    try:
        return json.loads(doc.read_bytes()).get("kind") == "tiltquad envelope"
    except (ValueError, AttributeError, OSError, RecursionError):
        return False


def write_maps(out_dir, params: VehicleParams, failed=(), stuck=None, *, step_deg: float = 1.0,
               cases: list[FailureCase] | None = None, force: bool = False) -> list[Path]:
    """Write the strict-hover margin map of the nominal vehicle (and of the asked case) to the
    run folder ``out_dir``: ``<name>.npz`` (phi, theta rad; feasible; margin), ``<name>.csv``
    (phi_deg, theta_deg, feasible, margin; NaN where infeasible) and ``<name>.png``; and
    ``envelope.json`` (the report's input: the maps, the failure ``cases`` and the zero-moment
    force body's boundary points, N).

    ``out_dir`` must be absent, empty or an earlier envelope run (``force``: any folder); it is
    checked before anything is computed, written whole into a temporary sibling and swapped in
    (:func:`tiltquad._rundir.staged_folder`), so no file of an earlier run survives and an
    interrupted run leaves the old folder as it was. Returns the files' final paths."""
    out = check_target(out_dir, "envelope", force=force, legacy=is_envelope_folder)
    files: dict[str, bytes] = {}
    doc = {"kind": "tiltquad envelope", "step_deg": float(step_deg), "maps": {},
           "cases": [c.to_dict() for c in (cases or [])],
           "force_body": wrench_set(params, failed_rotors=tuple(failed), stuck_tilts=stuck or None)
           .force_slice(300).tolist()}
    jobs = [("margin_nominal", (), None)]
    if failed or stuck:
        jobs.append(("margin_case", tuple(failed), stuck or None))
    for name, f, s in jobs:
        env = hover_envelope(params, failed_rotors=f, stuck_tilts=s, step_deg=step_deg)
        buf = io.BytesIO()
        np.savez(buf, phi=env.phi, theta=env.theta, feasible=env.feasible, margin=env.margin)
        files[f"{name}.npz"] = buf.getvalue()
        PH, TH = np.meshgrid(np.degrees(env.phi), np.degrees(env.theta), indexing="ij")
        lines = ["phi_deg,theta_deg,feasible,margin"]
        lines += [f"{p:.6g},{t:.6g},{int(ok)},{m:.9g}" for p, t, ok, m in
                  zip(PH.ravel(), TH.ravel(), env.feasible.ravel(), env.margin.ravel())]
        files[f"{name}.csv"] = ("\n".join(lines) + "\n").encode()
        label = case_label(wrench_set(params, failed_rotors=f, stuck_tilts=s))
        files[f"{name}.png"] = _map_png(env, f"strict-hover margin, {label}")
        doc["maps"][name] = {"label": label, "phi_deg": np.degrees(env.phi).tolist(),
                             "theta_deg": np.degrees(env.theta).tolist(),
                             "margin": [[None if not np.isfinite(v) else float(v) for v in row] for row in env.margin]}
    files[ENVELOPE_FILE] = json.dumps(doc, default=float).encode()
    with staged_folder(out, "envelope") as tmp:
        for fname, data in files.items():
            atomic_write_bytes(tmp / fname, data)
    return [out / fname for fname in files]
