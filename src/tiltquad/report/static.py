"""Static figures for papers (matplotlib, Agg backend): PNG and SVG of each recorded flight.

Compute and display are separate: every ``*_plot`` function takes recorded data and an ``ax`` (or
axes) and draws; :func:`build_static` reads the folders and writes the files.

The figures have fixed margins (:data:`_MARGINS`) instead of matplotlib's constrained layout, which
lays every text out once more before drawing (a third of the time of ``tiltquad simulate``'s
plots); the Agg backend is selected without probing for an interactive one.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..params import VehicleParams
from ..state import INPUT_NAMES
from . import labels
from .labels import LIMIT_SHOWN, slugify
from ._load import Run, Table, is_montecarlo_dir, load_run, params_from_summary
from .documents import document_loader
from .geometry import ROTOR_RADIUS, vehicle_pose

__all__ = ["build_static", "states_plot", "inputs_plot", "path3d_plot", "linear_vs_nonlinear_plot", "gains_plot",
           "FORMATS"]

FORMATS = ("png", "svg")
_C = ("#1f77b4", "#ff7f0e", "#555555")


#: subplots_adjust margins per figure (fractions of the figure), wide enough for the tick labels,
#: the axis labels and the suptitle at the figure sizes below.
_MARGINS = {
    "grid43": dict(left=0.085, right=0.985, bottom=0.06, top=0.935, wspace=0.42, hspace=0.36),
    "grid24": dict(left=0.06, right=0.99, bottom=0.11, top=0.89, wspace=0.38, hspace=0.34),
    "path3d": dict(left=0.0, right=0.98, bottom=0.0, top=0.94),
}


def _plt():
    import matplotlib

    # rcParams["backend"] reads (and get_backend() resolves, probing for GUI toolkits) the
    # configured backend; set Agg unless pyplot is already running on it.
    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg", force=True)
    elif matplotlib.get_backend().lower() != "agg":
        matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def states_plot(run: Run, axes) -> None:
    """Draw the 12 states (solid) and references (dashed) on a 4×3 array of axes."""
    tr = run.trajectory
    t = tr["t"]
    for row, (group, names) in enumerate(labels.STATE_GROUPS):
        for col, n in enumerate(names):
            ax = axes[row][col]
            if n in tr:
                ax.plot(t, tr[n], color=_C[0], lw=1.2, label="actual")
            if f"{n}_ref" in tr:
                ax.plot(t, tr[f"{n}_ref"], color=_C[2], lw=1.0, ls="--", label="reference")
            ax.set_ylabel(f"{labels.tex(n)} [{labels.tex_text(labels.unit(n, tr.units))}]")
            ax.grid(True, alpha=0.3)
    _time_axes([ax for row in axes for ax in row])
    axes[0][0].legend(loc="best", fontsize=8)


def _time_axes(axes) -> None:
    """``t [s]`` and tick labels on every time axis (shared axes hide them above the last row);
    at most 5 ticks per axis (each tick is a costly object to lay out and draw)."""
    from matplotlib.ticker import MaxNLocator

    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.tick_params(labelbottom=True)
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.yaxis.set_major_locator(MaxNLocator(4))


def inputs_plot(run: Run, axes, params: VehicleParams | None = None) -> None:
    """Draw commanded (dashed) and actual (solid) inputs on a 2×4 array of axes, limits dotted."""
    tr = run.trajectory
    t = tr["t"]
    for k, n in enumerate(INPUT_NAMES):
        ax = axes[k // 4][k % 4]
        # Actual: wide, light, underneath; commanded: thin, dashed, on top (both stay visible
        # where they coincide).
        if n in tr:
            ax.plot(t, tr[n], color=_C[0], lw=2.4, alpha=0.55, label="actual", zorder=2)
        if f"{n}_cmd" in tr:
            ax.plot(t, tr[f"{n}_cmd"], color=_C[1], lw=1.0, ls=(0, (4, 2)), label="commanded", zorder=3)
        if params is not None:
            lim = params.omega_max if k < 4 else params.alpha_max
            peak = max((float(np.nanmax(np.abs(tr[c]))) for c in (n, f"{n}_cmd") if c in tr), default=0.0)
            if peak >= LIMIT_SHOWN * lim:  # as in the page: a far limit would flatten the curve
                for y in ((lim * (1, -1, 1, -1)[k],) if k < 4 else (-lim, lim)):
                    ax.axhline(y, color="#c00", lw=0.8, ls=":")
        ax.set_ylabel(f"{labels.tex(n)} [{labels.tex_text(labels.unit(n, tr.units))}]")
        ax.grid(True, alpha=0.3)
    _time_axes([ax for row in axes for ax in row])
    axes[0][0].legend(loc="best", fontsize=8)


def path3d_plot(run: Run, ax, params: VehicleParams, *, snapshots: int = 6) -> None:
    """Draw the 3D path (and reference) with the vehicle, rotors tilted at their actual α_i and
    thrust vectors, at ``snapshots`` instants, on a 3D ``ax``."""
    X, U = run.states(), run.inputs()
    ref = run.reference()
    if ref is not None:
        ax.plot(ref[:, 9], ref[:, 10], ref[:, 11], color=_C[2], ls="--", lw=1.0, label="reference")
    ax.plot(X[:, 9], X[:, 10], X[:, 11], color=_C[0], lw=1.5, label="path")
    idx = _snapshot_indices(X[:, 9:12], snapshots)
    extent = float(np.max(np.ptp(X[:, 9:12], axis=0))) if len(X) > 1 else 0.0
    scale = max(1.0, extent / (5.0 * 2 * (1 + ROTOR_RADIUS) * params.l))
    pose = vehicle_pose(X[idx], U[idx], params, scale=scale)
    for f in range(len(idx)):
        for r in range(4):
            hub, cg = pose.hubs[f, r], pose.cg[f]
            ax.plot(*np.stack([cg, hub]).T, color="#d62728" if r == 0 else "#333", lw=1.6)
            ax.plot(*pose.discs[f, r].T, color="#d62728" if r % 2 == 0 else "#1f77b4", lw=0.9)
            ax.plot(*np.stack([hub, pose.tips[f, r]]).T, color="#ff7f0e", lw=1.3)
    ax.set_xlabel("$x_E$ [m]")
    ax.set_ylabel("$y_E$ [m]")
    ax.set_zlabel("$z_E$ [m] (up)", labelpad=6)
    pts = X[:, 9:12] if ref is None else np.vstack([X[:, 9:12], ref[:, 9:12]])
    pts = np.vstack([pts, pose.tips.reshape(-1, 3), pose.discs.reshape(-1, 3)])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    half = np.maximum(0.5 * (hi - lo) + 0.05, 2 * params.l * scale)
    c = 0.5 * (lo + hi)
    ax.set_xlim(c[0] - half[0], c[0] + half[0])
    ax.set_ylim(c[1] - half[1], c[1] + half[1])
    ax.set_zlim(c[2] - half[2], c[2] + half[2])
    # Equal scales; zoomed out a little so the z label is not cut off.
    ax.set_box_aspect(tuple(half / half.max()), zoom=0.86)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{labels.tex_text(run.name)}: 3D path" + (f" (vehicle magnified ×{scale:.3g})" if scale > 1 else ""),
                 fontsize=9)


def _snapshot_indices(pos: np.ndarray, n: int) -> np.ndarray:
    """``n`` sample indices evenly spaced along the path (by arc length), first and last included;
    by sample when the vehicle barely moves."""
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    if len(pos) <= n or d[-1] <= 1e-9:
        return np.unique(np.linspace(0, len(pos) - 1, min(n, len(pos))).round().astype(int))
    return np.unique(np.searchsorted(d, np.linspace(0.0, d[-1], n)).clip(0, len(pos) - 1))


def linear_vs_nonlinear_plot(table: Table, axes_flat) -> list[str]:
    """Draw each ``<state>_linear`` / ``<state>_nonlinear`` pair on its own axes; returns the names."""
    names = [n[: -len("_linear")] for n in table.names
             if n.endswith("_linear") and n[: -len("_linear")] + "_nonlinear" in table]
    t = table["t"]
    for ax, n in zip(axes_flat, names):
        ax.plot(t, table[f"{n}_nonlinear"], color=_C[0], lw=1.2, label="nonlinear")
        ax.plot(t, table[f"{n}_linear"], color=_C[1], lw=1.0, ls="--", label="linear")
        ax.set_ylabel(f"{labels.tex(n)} [{labels.tex_text(labels.unit(n, table.units) or labels.unit(n))}]")
        ax.grid(True, alpha=0.3)
    _time_axes(list(axes_flat)[:len(names)])
    if names:
        axes_flat[0].legend(loc="best", fontsize=8)
    return names


def clean_gains(K) -> np.ndarray:
    """K with entries below 1e-9 of its largest set to 0 (round-off of the Riccati solution, e.g.
    1e-13 where the structure gives an exact 0)."""
    K = np.array(K, dtype=np.float64)
    K[np.abs(K) < 1e-9 * (np.max(np.abs(K)) if K.size else 0.0)] = 0.0
    return K


def gain_blocks(input_names: Sequence[str]) -> list[list[int]]:
    """Row indices of K per input kind (rotor speeds, tilts, other), each drawn on its own scale."""
    kinds: dict[str, list[int]] = {}
    for k, n in enumerate(input_names):
        kinds.setdefault("Omega" if str(n).startswith("Omega") else "alpha" if str(n).startswith("alpha") else "",
                         []).append(k)
    return list(kinds.values())


def gains_plot(K, state_names: Sequence[str], input_names: Sequence[str], ax) -> None:
    """Draw (a block of) the gain matrix as a heat map, diverging about zero on its own scale,
    with names and values (round-off zeroed, see :func:`clean_gains`)."""
    K = clean_gains(K)
    vmax = float(np.max(np.abs(K))) or 1.0
    im = ax.imshow(K, cmap="RdBu_r", vmin=-vmax, vmax=vmax, aspect="auto")
    ax.set_xticks(range(len(state_names)), [labels.tex(n) for n in state_names])
    ax.set_yticks(range(len(input_names)), [labels.tex(n) for n in input_names])
    for i in range(K.shape[0]):
        for j in range(K.shape[1]):
            if K.shape[0] * K.shape[1] <= 200:
                ax.text(j, i, "0" if K[i, j] == 0 else f"{K[i, j]:.2g}", ha="center", va="center", fontsize=6.5)
    ax.figure.colorbar(im, ax=ax, label="gain (SI)")


def _save(fig, base: Path, formats: Sequence[str], dpi: float) -> list[Path]:
    out = []
    for fmt in formats:
        p = base.with_suffix("." + fmt)
        # No timestamps in the files, so they are reproducible.
        meta = {"Date": None} if fmt == "svg" else ({"Software": None} if fmt == "png" else {})
        kw = {"pil_kwargs": {"compress_level": 1}} if fmt == "png" else {}
        fig.savefig(p, format=fmt, dpi=dpi, metadata=meta, **kw)
        out.append(p)
    return out


class _Job:
    """One figure: ``draw(fig)`` on a new figure made by ``make()``, saved as ``base`` in ``formats``."""

    def __init__(self, plt, make, draw, base: Path, formats: Sequence[str], dpi: float) -> None:
        self.plt, self.make, self.draw, self.base, self.formats, self.dpi = plt, make, draw, base, formats, dpi
        self.paths = [base.with_suffix("." + fmt) for fmt in formats]

    def __call__(self) -> list[Path]:
        fig = self.make()
        try:
            self.draw(fig)
            return _save(fig, self.base, self.formats, self.dpi)
        finally:
            self.plt.close(fig)


def _run_jobs(jobs: list[_Job]) -> list[Path]:
    """Run the figure jobs in order; the files written, in job order.

    (No fork here: forking inside a library call is unsafe in a process with other threads — a
    notebook, a Dask worker, the OpenMP pool of the compiled batch. A caller that owns its process,
    the command line, may lend a :class:`PlotWorker` instead.)
    """
    return [p for job in jobs for p in job()]


#: Figures a :class:`PlotWorker` draws while the calling process draws the others (the worker has
#: matplotlib imported when the request comes; the caller imports it then, ~0.5 s).
WORKER_STEMS = ("states", "inputs", "path3d")
_WORKER_TIMEOUT_S = 120.0
_WORKER_CODE = ("import sys; sys.path.insert(0, sys.argv[1]); "
                "from tiltquad.report.static import _serve_worker; _serve_worker()")


class PlotWorker:
    """A second Python process that draws some figures of one :func:`build_static` call, so that
    two cores draw at once (``tiltquad simulate``: it takes :data:`WORKER_STEMS`, measured to finish
    with the caller, which imports matplotlib first: ~4.0 -> 3.7 s with path3d moved to it; moving
    linear_vs_nonlinear instead made the worker the slower by 1.4 s).

    Started early (``PlotWorker()``: the child imports matplotlib while the caller still
    simulates), used by at most one :func:`build_static` call, then closed (a context manager).
    The child is a fresh interpreter (``subprocess``, never a fork), run isolated (``python -I``:
    no ``PYTHONPATH``, no current folder, no user site on its path) with the folder of the very
    ``tiltquad`` package that is running put first, so it loads no code the caller would not.
    It gets one JSON line on stdin and answers one on stdout; whatever goes wrong in it (it dies,
    times out, answers garbage), the caller draws those figures itself, so the files are the same.
    """

    def __init__(self) -> None:
        import subprocess

        root = str(Path(__file__).resolve().parents[2])
        self._proc = subprocess.Popen([sys.executable, "-I", "-c", _WORKER_CODE, root], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.used = False
        self.request: dict | None = None  # the one request sent
        self.ok: bool | None = None  # did the child draw its share (None: not asked yet)

    def submit(self, request: dict) -> None:
        """Send ``request`` (see :func:`_serve_worker`) and return at once; the child draws."""
        import json

        self.used = True
        self.request = request
        try:
            self._proc.stdin.write(json.dumps(request) + "\n")
            self._proc.stdin.flush()
        except OSError:  # the child is gone: result() says so
            pass

    def result(self, expected: Sequence[Path]) -> bool:
        """Wait for the child's answer (not for its exit: :meth:`close` ends it); True if it wrote
        exactly the files ``expected``."""
        import json
        import selectors

        try:
            with selectors.DefaultSelector() as sel:
                sel.register(self._proc.stdout, selectors.EVENT_READ)
                ready = sel.select(timeout=_WORKER_TIMEOUT_S)
            line = self._proc.stdout.readline(1 << 20) if ready else ""
            paths = json.loads(line)["paths"]
        except Exception:  # noqa: BLE001 - any failure of the child: the caller draws instead
            paths = None
        if not isinstance(paths, list):
            self.close()
        self.ok = (isinstance(paths, list) and sorted(map(str, paths)) == sorted(str(p.resolve()) for p in expected)
                   and all(Path(p).is_file() for p in expected))
        return self.ok

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        for f in (self._proc.stdin, self._proc.stdout):
            if f is not None and not f.closed:
                try:
                    f.close()
                except OSError:  # a request still buffered for a child that is gone
                    pass

    def __enter__(self) -> "PlotWorker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _serve_worker() -> None:
    """The child of :class:`PlotWorker`: import matplotlib, then draw the figures ``stems`` of the
    one folder of the request ``{"dir", "out", "stems", "formats", "dpi"}`` (one JSON line on
    stdin) and answer ``{"paths": [...]}`` on stdout."""
    import json

    _plt()
    req = json.loads(sys.stdin.readline())
    # The output folder's parent is the caller's (staged) run folder: if the caller has given up
    # and removed it, stop here rather than create it again.
    Path(req["out"]).mkdir(exist_ok=True)
    paths = build_static([req["dir"]], req["out"], formats=tuple(req["formats"]), dpi=float(req["dpi"]),
                         subfolders=False, only=tuple(req["stems"]))
    sys.stdout.write(json.dumps({"paths": [str(p) for p in paths]}) + "\n")
    sys.stdout.flush()  # the caller reads this line and then ends the process (no need to wait for its exit)


def _request(folder, out_dir, formats: Sequence[str], dpi: float) -> dict:
    """The request of a :class:`PlotWorker` for its share of ``folder``'s figures."""
    return {"dir": str(Path(folder).resolve()), "out": str(Path(out_dir).resolve()), "formats": list(formats),
            "dpi": dpi, "stems": list(WORKER_STEMS)}


def lend_worker(worker: PlotWorker, folder: str | os.PathLike, out_dir: str | os.PathLike, *,
                formats: Sequence[str] = FORMATS, dpi: float = 150) -> None:
    """Have ``worker`` start on its share (:data:`WORKER_STEMS`) of ``folder``'s figures now, once
    the files those read are written (``trajectory.csv``, ``summary.json``'s parameters, the pose
    reference); the :func:`build_static` call with the same folder, ``out_dir``, ``formats`` and
    ``dpi`` draws the others and collects them (the files are the same)."""
    if not worker.used:
        worker.submit(_request(folder, out_dir, formats, dpi))


def build_static(dirs: Sequence[str | os.PathLike], out_dir: str | os.PathLike, *,
                 params: VehicleParams | None = None, formats: Sequence[str] = FORMATS,
                 dpi: float = 150, subfolders: bool = True, only: Sequence[str] | None = None,
                 worker: PlotWorker | None = None) -> list[Path]:
    """Write static figures of each simulation folder to ``out_dir/<scenario>/``.

    With ``subfolders=False`` the files go into ``out_dir`` itself: named ``states.png`` etc. for
    a single folder, ``<scenario>-states.png`` etc. for several.

    Per folder: ``states``, ``inputs`` (commanded vs actual) and ``path3d``, plus
    ``linear_vs_nonlinear`` and ``gains`` when those files are present (only those named in
    ``only``, if given); each as every format in ``formats`` (default PNG and SVG; PDF too), PNG at
    ``dpi``. With a :class:`PlotWorker` (one folder, ``subfolders=False``, parameters read from
    the folder), the worker draws :data:`WORKER_STEMS` meanwhile (from now, or since
    :func:`lend_worker` gave it this folder); the files are the same.

    Returns
    -------
    list of Path
        The files written.
    """
    for fmt in formats:
        if fmt not in ("png", "svg", "pdf"):
            raise ValueError(f"unknown figure format {fmt!r}; expected png, svg or pdf")
    out_dir = Path(out_dir)
    lend = worker is not None and len(dirs) == 1 and not subfolders and params is None and only is None \
        and not is_montecarlo_dir(dirs[0])
    if lend:
        request = _request(dirs[0], out_dir, formats, dpi)
        lend = not worker.used or worker.request == request  # lent already by lend_worker
        if not worker.used:  # first, so that the worker draws while this process imports matplotlib
            worker.submit(request)
    plt = _plt()
    jobs: list[_Job] = []
    used: set[str] = set()
    style = {"font.size": 9, "axes.titlesize": 9, "svg.hashsalt": "tiltquad", "svg.fonttype": "none"}
    with plt.rc_context(style):
        for d in dirs:
            if is_montecarlo_dir(d) or document_loader(d) is not None:
                continue  # a Monte Carlo folder has its own plots/*.png; the others have no flight
            run = load_run(d)
            P = params or (params_from_summary(run.summary["params"]) if isinstance(run.summary.get("params"), dict)
                           else None) or VehicleParams.default()
            name = slugify(run.name)
            while name in used:
                name += "-2"
            used.add(name)
            if subfolders:
                folder, prefix = out_dir / name, ""
            else:
                folder, prefix = out_dir, ("" if len(dirs) == 1 else f"{name}-")
            folder.mkdir(parents=True, exist_ok=True)
            jobs += [_Job(plt, make, draw, folder / f"{prefix}{stem}", formats, dpi)
                     for stem, make, draw in _figures(plt, run, P) if only is None or stem in only]
        if not lend:
            return _run_jobs(jobs)
        lent = [j for j in jobs if j.base.name in WORKER_STEMS]
        _run_jobs([j for j in jobs if j not in lent])
        if not worker.result([p for j in lent for p in j.paths]):
            _run_jobs(lent)
        return [p for j in jobs for p in j.paths]


def _figures(plt, run: Run, P: VehicleParams) -> list[tuple[str, Callable, Callable]]:
    """(file stem, make a figure, draw on it) for each figure of ``run``."""
    title = labels.tex_text(run.name)

    def grid(rows, cols, size, margins):
        return lambda: plt.subplots(rows, cols, figsize=size, sharex=True, gridspec_kw=_MARGINS[margins])[0]

    def states(fig):
        states_plot(run, np.reshape(fig.axes, (4, 3)))
        fig.suptitle(f"{title}: states")

    def inputs(fig):
        inputs_plot(run, np.reshape(fig.axes, (2, 4)), P)
        fig.suptitle(f"{title}: inputs, commanded (dashed) vs actual")

    def path3d_figure():
        fig = plt.figure(figsize=(7, 6.5))
        fig.subplots_adjust(**_MARGINS["path3d"])
        fig.add_subplot(projection="3d")
        return fig

    def linear(fig):
        axes = fig.axes
        names = linear_vs_nonlinear_plot(run.linear_vs_nonlinear, axes)
        for ax in axes[len(names):]:
            ax.set_visible(False)
        fig.suptitle(f"{title}: linear vs nonlinear")

    out = [("states", grid(4, 3, (10, 9), "grid43"), states), ("inputs", grid(2, 4, (12, 5), "grid24"), inputs)]
    if run.states() is not None and run.inputs() is not None:
        out.append(("path3d", path3d_figure, lambda fig: path3d_plot(run, fig.axes[0], P, snapshots=5)))
    if run.linear_vs_nonlinear is not None:
        out.append(("linear_vs_nonlinear", grid(4, 3, (10, 9), "grid43"), linear))
    if run.lqr is not None and "K" in run.lqr:
        K = clean_gains(np.asarray(run.lqr["K"], dtype=np.float64))
        sn = list(run.lqr.get("state_names") or [f"x{k + 1}" for k in range(K.shape[1])])
        inn = list(run.lqr.get("input_names") or [f"u{k + 1}" for k in range(K.shape[0])])
        blocks = gain_blocks(inn)
        w, h = 1.0 + 0.62 * K.shape[1], 1.0 + 0.45 * K.shape[0] + 0.5 * len(blocks)

        def gains_figure():
            # margins in inches: tick labels left and below, the suptitle above
            return plt.subplots(len(blocks), 1, squeeze=False, figsize=(w, h), gridspec_kw=dict(
                left=0.55 / w, right=1.0 - 0.1 / w, bottom=0.4 / h, top=1.0 - 0.4 / h,
                hspace=0.9 / h * len(blocks)))[0]

        def gains(fig):
            for ax, rows in zip(list(fig.axes), blocks):
                gains_plot(K[rows], sn, [inn[r] for r in rows], ax)
            fig.suptitle(f"{title}: gains K (each block on its own colour scale)")

        out.append(("gains", gains_figure, gains))
    return out
