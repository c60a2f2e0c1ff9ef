"""Static figures for papers (matplotlib, Agg backend): PNG and SVG of each recorded flight.

Compute and display are separate: every ``*_plot`` function takes recorded data and an ``ax`` (or
axes) and draws; :func:`build_static` reads the folders and writes the files.

The figures have fixed margins (:data:`_MARGINS`) instead of matplotlib's constrained layout, which
lays every text out once more before drawing (a third of the time of ``tiltquad simulate``'s
plots). They are plain ``Figure`` objects drawn with matplotlib's defaults plus :data:`_STYLE`
(:mod:`tiltquad._figures`): a notebook's backend, settings and figures are left alone.
"""

from __future__ import annotations

import glob
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..params import VehicleParams
from ..state import INPUT_NAMES
from . import labels
from .labels import LIMIT_SHOWN, slugify
from .. import _figures as _fig
from ._load import (TRAJECTORY, Run, Table, is_montecarlo_dir, load_run, params_from_summary, table_digest,
                    table_from_npz)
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
    """Write ``fig`` as ``base.<fmt>`` for each format, each through a temporary file and a rename
    (a reader, or a figure of another process, never meets half a file)."""
    out = []
    for fmt in formats:
        # No timestamps in the files, so they are reproducible.
        meta = {"svg": {"Date": None}, "png": {"Software": None}, "pdf": {"CreationDate": None}}.get(fmt, {})
        kw = {"pil_kwargs": {"compress_level": 1}} if fmt == "png" else {}
        out.append(_fig.save(fig, base.with_suffix("." + fmt), format=fmt, dpi=dpi, metadata=meta, **kw))
    return out


#: The rcParams every figure is drawn with.
_STYLE = {"font.size": 9, "axes.titlesize": 9, "svg.hashsalt": "tiltquad", "svg.fonttype": "none"}


class _Job:
    """One figure: ``draw(fig)`` on a new figure made by ``make()``, saved as ``base`` in ``formats``."""

    def __init__(self, make, draw, base: Path, formats: Sequence[str], dpi: float) -> None:
        self.make, self.draw, self.base, self.formats, self.dpi = make, draw, base, formats, dpi
        self.paths = [base.with_suffix("." + fmt) for fmt in formats]

    def __call__(self) -> list[Path]:
        with _fig.style(_STYLE):  # matplotlib is imported by the first job a process runs (~0.5 s), not before
            fig = self.make()
            self.draw(fig)
            return _save(fig, self.base, self.formats, self.dpi)


def _run_jobs(jobs: list[_Job]) -> list[Path]:
    """Run the figure jobs in order; the files written, in job order.

    (No fork here: forking inside a library call is unsafe in a process with other threads — a
    notebook, a Dask worker, the OpenMP pool of the compiled batch. A caller that owns its process,
    the command line, may lend a :class:`PlotWorker` instead.)
    """
    return [p for job in jobs for p in job()]


#: How a :class:`PlotWorker` splits the figures of one flight: each share is drawn by its own forked
#: child, at once, from the moment the files it reads are written: the flight's (trajectory,
#: parameters, pose reference) for the first, the design's (``linear_vs_nonlinear.csv``,
#: ``lqr.json``, ~0.3 s later in ``tiltquad simulate``) for the second. Measured to end together.
WORKER_SHARES = (("states", "inputs", "path3d"), ("linear_vs_nonlinear", "gains"))
_WORKER_TIMEOUT_S = 120.0
# The running package's folder goes before site-packages (so that it, not another installed copy, is
# imported) but after the standard library (nothing there may shadow a module of it).
_WORKER_CODE = ("import sys; sys.path.insert(next((k for k, p in enumerate(sys.path) if p.endswith("
                "('site-packages', 'dist-packages'))), len(sys.path)), sys.argv[1]); "
                "from tiltquad.report.static import _serve_worker; _serve_worker()")
#: The process runs single-threaded (no BLAS or OpenMP pool), so that it may fork.
_WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
_MAX_LINE = 1 << 20


class PlotWorker:
    """A Python process that draws figures for :func:`build_static`, so that the caller's process
    never imports matplotlib and both cores draw at once (``tiltquad simulate``).

    Started early (``PlotWorker()``: the process imports matplotlib while the caller still
    simulates). Each request (:meth:`submit`, one share of one folder's figures) is drawn by a
    child it forks for it, so two requests are drawn at once, each with matplotlib loaded already.
    Used for one folder, then closed (a context manager), which ends it and its children.

    The process is a fresh interpreter (``subprocess``; the caller never forks), run isolated
    (``python -I``: no ``PYTHONPATH``, no current folder, no user site on its path; started in
    ``/``) with the folder of the very ``tiltquad`` package that is running put before
    site-packages, so it loads no code the caller would not; single-threaded
    (:data:`_WORKER_ENV`), so its forks are safe. It reads one JSON request a line on stdin and
    answers each with one line on stdout (the names of the files written); when stdin closes with
    children still drawing (the caller is gone), it ends them, and a child dies with it. Whatever
    goes wrong (it cannot start, it or a child dies, times out, answers garbage), the caller draws
    those figures itself, so the files are the same.
    """

    def __init__(self) -> None:
        import subprocess

        root = str(Path(__file__).resolve().parents[2])
        try:
            self._proc = subprocess.Popen([sys.executable, "-I", "-c", _WORKER_CODE, root], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, bufsize=0, cwd="/",
                                          env={**os.environ, **_WORKER_ENV}, start_new_session=True)
        except (OSError, ValueError):  # no interpreter to start, no fork: every answer fails
            self._proc = None
        self.requests: dict[int, dict] = {}  # by id, as sent
        self._answers: dict[int, object] = {}
        self._buf = b""  # answer bytes read, not yet a whole line
        self.ok: bool | None = None  # did every answer so far bring its files (None: none yet)

    @property
    def used(self) -> bool:
        return bool(self.requests)

    def submit(self, request: dict) -> int:
        """Send ``request`` (see :func:`_serve_worker`; its ``id`` is set here) and return its id at
        once; a child draws it."""
        import json

        rid = len(self.requests)
        self.requests[rid] = request = {**request, "id": rid}
        try:
            if self._proc is not None:
                self._proc.stdin.write((json.dumps(request) + "\n").encode())
        except (OSError, ValueError):  # the process is gone (or closed): result() says so
            pass
        return rid

    def lent(self, request: dict) -> int | None:
        """The id of the request sent that equals ``request`` (its id aside), or None."""
        return next((k for k, r in self.requests.items() if {**r, "id": None} == {**request, "id": None}), None)

    def _read_answers(self, until: int, deadline: float) -> None:
        """Read whole answer lines (unbuffered: ``select`` sees every byte not yet read) until the
        answer to ``until`` is in, the process ends or ``deadline`` (``time.monotonic``) passes."""
        import json
        import selectors
        import time

        fd = self._proc.stdout.fileno()
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            while until not in self._answers:
                while b"\n" in self._buf:
                    line, self._buf = self._buf.split(b"\n", 1)
                    answer = json.loads(line)
                    self._answers[int(answer["id"])] = answer["names"]
                if until in self._answers or not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                    return
                data = os.read(fd, 65536)
                if not data or len(self._buf) > _MAX_LINE:
                    return
                self._buf += data

    def result(self, rid: int, expected: Sequence[Path]) -> bool:
        """Wait for the answer to request ``rid`` (at most :data:`_WORKER_TIMEOUT_S`); True if it
        wrote exactly the files ``expected``, which are in the request's ``out`` folder."""
        import time

        try:
            if self._proc is not None and not self._proc.stdout.closed:
                self._read_answers(rid, time.monotonic() + _WORKER_TIMEOUT_S)
        except Exception:  # noqa: BLE001 - any failure of the process: the caller draws instead
            pass
        names = self._answers.get(rid)
        if rid not in self._answers:
            self.close()
        ok = (isinstance(names, list) and sorted(map(str, names)) == sorted(p.name for p in expected)
              and all(p.is_file() for p in expected))
        self.ok = ok and self.ok is not False
        return ok

    def close(self) -> None:
        """End the process: at once, with its children, unless every request has been answered;
        then it is let end by itself (its children are gone, it reaps them: their CPU time is
        counted), for at most 2 s. Returns once no child is left (at most 5 s more)."""
        import signal
        import subprocess
        import time

        if self._proc is None:
            return
        if self._proc.poll() is None and self.requests and set(self.requests) <= set(self._answers):
            try:
                self._proc.stdin.close()
                self._proc.wait(timeout=2.0)
            except (OSError, subprocess.TimeoutExpired):
                pass
        group = self._proc.pid  # a group id is not reused while a process of the group lives
        if self._proc.poll() is None:
            try:
                os.killpg(group, signal.SIGKILL)  # the process and the children it forked
            except OSError:
                self._proc.kill()
            self._proc.wait()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # a child killed (or dying with the worker) may still run
            try:  # reap those handed to this process (a subreaper, e.g. PID 1 of a container)
                while os.waitpid(-group, os.WNOHANG)[0]:
                    pass
            except ChildProcessError:
                pass
            try:
                os.killpg(group, 0)
            except OSError:
                break
            time.sleep(0.005)
        for f in (self._proc.stdin, self._proc.stdout):
            if f is not None and not f.closed:
                try:
                    f.close()
                except OSError:  # a request still buffered for a process that is gone
                    pass

    def __enter__(self) -> "PlotWorker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _write_all(data: bytes) -> None:
    """Write ``data`` to stdout whole (an answer line, ~100 bytes: below ``PIPE_BUF``, one write)."""
    while data:
        data = data[os.write(1, data):]


def _serve_worker() -> None:
    """The process of :class:`PlotWorker`: import matplotlib, then, for
    each request line ``{"id", "dir", "out", "stems", "formats", "dpi", "npz"}`` on stdin, fork a
    child that draws the figures ``stems`` of the folder ``dir`` into ``out`` and answers
    ``{"id", "names": [...]}`` on stdout (the file names written; ``null`` where it failed; this
    process answers so for a child that died). ``npz``: ``null``, or ``{"names", "units",
    "digest"}`` of the trajectory table the caller has in hand, which the child reads from the
    folder's ``trajectory.npz`` (:func:`~tiltquad.report._load.table_from_npz`: that table or a
    failure) instead of parsing ``trajectory.csv``. Ends when stdin closes, ending the children
    still drawing then (the caller closes it only once every answer is in: otherwise it is gone)."""
    import ctypes  # noqa: F401 - for the children (_die_with)
    import selectors
    import signal

    import mpl_toolkits.mplot3d  # noqa: F401 - the 3D path's, before the forks as the others

    signal.signal(signal.SIGCHLD, signal.SIG_DFL)  # an ignored SIGCHLD (inherited) would reap them unseen
    import matplotlib.backends.backend_agg  # noqa: F401 - what savefig renders PNG with
    import matplotlib.figure  # noqa: F401

    me = os.getpid()
    children: dict[int, object] = {}
    buf = b""
    with selectors.DefaultSelector() as sel:
        sel.register(0, selectors.EVENT_READ)
        while True:
            if sel.select(timeout=0.02):
                data = os.read(0, 65536)
                if not data or len(buf) > _MAX_LINE:
                    break
                buf += data
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    req = _parse(line)
                    rid = req.get("id") if isinstance(req, dict) else None
                    pid = os.fork()
                    if pid == 0:
                        _die_with(me)
                        _draw_request(req, rid)
                    children[pid] = rid
            _reap(children, os.WNOHANG)
    for pid in children:
        os.kill(pid, signal.SIGKILL)
    _reap(children, 0)
    os._exit(0)  # nothing left to flush or close; the interpreter's teardown of matplotlib takes ~0.25 s


def _reap(children: dict, flags: int) -> None:
    """Reap the ended children (``flags`` 0: wait for all); answer ``null`` for one that did not."""
    import json

    for pid in list(children):
        try:
            done, status = os.waitpid(pid, flags)
        except ChildProcessError:  # reaped already (cannot happen with SIGCHLD at its default)
            done, status = pid, -1
        if done:
            rid = children.pop(pid)
            if status != 0:
                _write_all((json.dumps({"id": rid, "names": None}) + "\n").encode())


def _die_with(parent: int) -> None:
    """In a forked child: be killed when ``parent`` (the worker) dies, never outlive it drawing
    (Linux ``PR_SET_PDEATHSIG``; elsewhere the worker's ``close`` ends its process group)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, 9)  # PR_SET_PDEATHSIG, SIGKILL
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # it died before that
        os._exit(1)


def _parse(line: bytes):
    """A request line as JSON, or None (the child answers null for a request it cannot read)."""
    import json

    try:
        return json.loads(line)
    except ValueError:
        return None


def _draw_request(req, rid) -> None:
    """A forked child of :func:`_serve_worker`: draw one request (parsed), answer it, exit."""
    import json

    try:
        folder = Path(req["dir"])
        # The output folder's parent is the caller's (staged) run folder: if the caller has given
        # up and removed it, stop here rather than create it again.
        Path(req["out"]).mkdir(exist_ok=True)
        spec = req["npz"]
        table = None if spec is None else table_from_npz(folder / "trajectory.npz", spec["names"], spec["units"],
                                                         spec["digest"], folder / TRAJECTORY)
        paths = build_static([folder], req["out"], formats=tuple(req["formats"]), dpi=float(req["dpi"]),
                             subfolders=False, only=tuple(req["stems"]), trajectory=table)
        answer = [p.name for p in paths]
    except BaseException:  # noqa: BLE001 - any failure: the caller draws these figures itself
        answer = None
    try:
        _write_all((json.dumps({"id": rid, "names": answer}) + "\n").encode())
    except BaseException:  # noqa: BLE001 - unanswered: the worker answers for this child
        os._exit(1)
    os._exit(0)


def _npz(trajectory: Table | None) -> dict | None:
    """A request's ``npz``: the names, units and digest of the table in hand, or None."""
    return None if trajectory is None else {"names": list(trajectory.names),
                                            "units": [trajectory.units[n] for n in trajectory.names],
                                            "digest": table_digest(trajectory)}


def _request(folder, out_dir, stems: Sequence[str], formats: Sequence[str], dpi: float, npz: dict | None) -> dict:
    """A :class:`PlotWorker` request for the figures ``stems`` of ``folder`` (``npz``: :func:`_npz`
    of the table in hand, which the child reads from the ``.npz`` beside the CSV, or None)."""
    return {"dir": str(Path(folder).resolve()), "out": str(Path(out_dir).resolve()), "formats": list(formats),
            "dpi": dpi, "stems": list(stems), "npz": npz}


def lend_worker(worker: PlotWorker, folder: str | os.PathLike, out_dir: str | os.PathLike, *,
                stems: Sequence[str] = WORKER_SHARES[0], formats: Sequence[str] = FORMATS, dpi: float = 150,
                trajectory: Table | None = None) -> None:
    """Have ``worker`` start on the figures ``stems`` (one of :data:`WORKER_SHARES`) of ``folder``
    now, once the files those read are written (for the first share: ``summary.json``'s
    parameters, the pose reference, and ``trajectory.csv`` or, with ``trajectory`` (the table in
    hand), ``trajectory.npz``); the :func:`build_static` call with the same folder, ``out_dir``,
    ``formats``, ``dpi``, ``trajectory`` and worker has it draw the other shares and collects them
    all (the files are the same; a call with other arguments ends the worker and draws all)."""
    request = _request(folder, out_dir, stems, formats, dpi, _npz(trajectory))
    if worker.lent(request) is None:
        worker.submit(request)


def build_static(dirs: Sequence[str | os.PathLike], out_dir: str | os.PathLike, *,
                 params: VehicleParams | None = None, formats: Sequence[str] = FORMATS,
                 dpi: float = 150, subfolders: bool = True, only: Sequence[str] | None = None,
                 worker: PlotWorker | None = None, trajectory: Table | None = None) -> list[Path]:
    """Write static figures of each simulation folder to ``out_dir/<scenario>/``.

    With ``subfolders=False`` the files go into ``out_dir`` itself: named ``states.png`` etc. for
    a single folder, ``<scenario>-states.png`` etc. for several.

    Per folder: ``states``, ``inputs`` (commanded vs actual) and ``path3d``, plus
    ``linear_vs_nonlinear`` and ``gains`` when those files are present (only those named in
    ``only``, if given); each as every format in ``formats`` (default PNG and SVG; PDF too), PNG at
    ``dpi``. With a :class:`PlotWorker` (one folder, ``subfolders=False``, parameters read from
    the folder), its children draw the :data:`WORKER_SHARES` at once (each from now, or since
    :func:`lend_worker` gave it), this process waits (and draws any figure one of them failed);
    a worker lent anything else is ended first and this process draws all. The files are the
    same. ``trajectory`` (one folder): the table of its ``trajectory.csv`` in hand
    (:func:`~tiltquad.report._load.trajectory_table`, or the Trajectory), not read again.

    Returns
    -------
    list of Path
        The files written.
    """
    for fmt in formats:
        if fmt not in ("png", "svg", "pdf"):
            raise ValueError(f"unknown figure format {fmt!r}; expected png, svg or pdf")
    if trajectory is not None and len(dirs) != 1:
        raise ValueError(f"trajectory= is the table of one folder's trajectory.csv; {len(dirs)} folders given")
    out_dir = Path(out_dir)
    jobs: list[_Job] = []
    used: set[str] = set()
    for d in dirs:
        if is_montecarlo_dir(d) or document_loader(d) is not None:
            continue  # a Monte Carlo folder has its own plots/*.png; the others have no flight
        run = load_run(d, trajectory=trajectory)
        trajectory = trajectory if trajectory is None else run.trajectory  # a Trajectory given: its table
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
        jobs += [_Job(make, draw, folder / f"{prefix}{stem}", formats, dpi)
                 for stem, make, draw in _figures(run, P) if only is None or stem in only]
    lent: list[tuple[int, list[_Job]]] = []
    if worker is not None:
        wanted = []
        if len(dirs) == 1 and not subfolders and params is None and only is None:
            npz = _npz(trajectory)  # once: the digest reads every value
            for stems in WORKER_SHARES:
                share = [j for j in jobs if j.base.name in stems]
                if share:
                    wanted.append((_request(dirs[0], out_dir, stems, formats, dpi, npz), share))
        if any(all(worker.lent(q) != k for q, _ in wanted) for k in worker.requests):
            worker.close()  # lent something this call does not collect: its child may write our files
            worker.ok = False
            _remove_partial([p for j in jobs for p in j.paths])
        else:
            for q, share in wanted:
                rid = worker.lent(q)
                lent.append((worker.submit(q) if rid is None else rid, share))
    mine = [j for j in jobs if not any(j in js for _, js in lent)]
    _run_jobs(mine)
    for rid, share in lent:
        if not worker.result(rid, [p for j in share for p in j.paths]):
            _remove_partial([p for j in share for p in j.paths])
            _run_jobs(share)
    return [p for j in jobs for p in j.paths]


def _remove_partial(paths: Sequence[Path]) -> None:
    """Remove the temporary files (:func:`~tiltquad._io.atomic_write_bytes`: ``.<name>.*.tmp``)
    a child killed while it wrote ``paths`` left."""
    for p in paths:
        for tmp in p.parent.glob(f".{glob.escape(p.name)}.*.tmp"):
            tmp.unlink(missing_ok=True)


def _figures(run: Run, P: VehicleParams) -> list[tuple[str, Callable, Callable]]:
    """(file stem, ``make()`` a figure, draw on it) for each figure of ``run``."""
    title = labels.tex_text(run.name)

    def grid(rows, cols, size, margins):
        def make():
            fig = _fig.figure(figsize=size)
            fig.subplots(rows, cols, sharex=True, gridspec_kw=_MARGINS[margins])
            return fig

        return make

    def states(fig):
        states_plot(run, np.reshape(fig.axes, (4, 3)))
        fig.suptitle(f"{title}: states")

    def inputs(fig):
        inputs_plot(run, np.reshape(fig.axes, (2, 4)), P)
        fig.suptitle(f"{title}: inputs, commanded (dashed) vs actual")

    def path3d_figure():
        fig = _fig.figure(figsize=(7, 6.5))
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
            fig = _fig.figure(figsize=(w, h))
            fig.subplots(len(blocks), 1, squeeze=False, gridspec_kw=dict(
                left=0.55 / w, right=1.0 - 0.1 / w, bottom=0.4 / h, top=1.0 - 0.4 / h, hspace=0.9 / h * len(blocks)))
            return fig

        def gains(fig):
            for ax, rows in zip(list(fig.axes), blocks):
                gains_plot(K[rows], sn, [inn[r] for r in rows], ax)
            fig.suptitle(f"{title}: gains K (each block on its own colour scale)")

        out.append(("gains", gains_figure, gains))
    return out
