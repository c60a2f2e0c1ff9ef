"""The command line's drawing process (report.static.PlotWorker): same files, no code from
untrusted places, the caller never imports matplotlib, and a failed process or child changes
nothing but the time."""

from __future__ import annotations

import filecmp
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_report import make_flight

import tiltquad as tq
from tiltquad.errors import InputError
from tiltquad.report import static
from tiltquad.report._load import TRAJECTORY, load_run, read_csv, trajectory_table
from tiltquad.report.run_folder import write_run
from tiltquad.report.static import WORKER_SHARES, PlotWorker, build_static, lend_worker

P = tq.VehicleParams.default()
ALL_STEMS = {s for share in WORKER_SHARES for s in share}
DPI = 60  # the files are compared, not looked at: small ones are quick


def _flight():
    """A short real flight (hover-recovery at a coarse step, ~0.5 s)."""
    return tq.sim.scenarios.run_scenario("hover-recovery", P, dt=0.002, controller_dt=0.004)


@pytest.fixture(scope="module")
def fabricated(tmp_path_factory):
    """(a fabricated flight folder, its figures drawn by this process alone)."""
    tmp = tmp_path_factory.mktemp("fabricated")
    run = make_flight(tmp / "flight")
    return run, build_static([run], tmp / "alone", formats=("png",), subfolders=False, dpi=DPI)


def _same(a, b) -> bool:
    """The same file names (in any order), byte for byte."""
    a, b = sorted(a, key=lambda p: p.name), sorted(b, key=lambda p: p.name)
    return [p.name for p in a] == [p.name for p in b] and all(filecmp.cmp(x, y, shallow=False) for x, y in zip(a, b))


def _request(run, out, stems, dpi=DPI):
    return {"dir": str(Path(run).resolve()), "out": str(Path(out).resolve()), "formats": ["png"], "dpi": dpi,
            "stems": list(stems), "npz": None}


def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def _wait_for_child(w: PlotWorker) -> int:
    deadline = time.monotonic() + 60
    while not _children(w._proc.pid) and time.monotonic() < deadline:
        time.sleep(0.005)
    (child,) = _children(w._proc.pid)
    return child


def test_a_worker_writes_the_very_files_of_one_process(fabricated, tmp_path):
    run, alone = fabricated
    with PlotWorker() as w:
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, dpi=DPI, worker=w)
        assert w.used and w.ok
        assert [r["stems"] for r in w.requests.values()] == [list(s) for s in WORKER_SHARES]
    assert {p.stem for p in alone} == ALL_STEMS
    assert _same(alone, shared)


def test_a_share_lent_early_is_drawn_once_and_collected(fabricated, tmp_path):
    run, alone = fabricated
    with PlotWorker() as w:
        lend_worker(w, run, tmp_path / "shared", formats=("png",), dpi=DPI)
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, dpi=DPI, worker=w)
        assert w.ok and len(w.requests) == len(WORKER_SHARES)  # the first share is not sent twice
    assert _same(alone, shared)


def test_the_caller_never_imports_matplotlib(fabricated, tmp_path):
    run, _ = fabricated
    code = ("import sys; from tiltquad.report.static import PlotWorker, build_static\n"
            "with PlotWorker() as w:\n"
            f"    files = build_static([{str(run)!r}], {str(tmp_path / 'out')!r}, formats=('png',), subfolders=False,"
            f" dpi={DPI}, worker=w)\n"
            "    assert w.ok, 'the worker failed'\n"
            "print(len(files), 'matplotlib' in sys.modules)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == [str(len(ALL_STEMS)), "False"]


def test_a_dead_worker_costs_only_time(fabricated, tmp_path):
    run, alone = fabricated
    w = PlotWorker()
    w._proc.kill()
    w._proc.wait()
    try:
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, dpi=DPI, worker=w)
    finally:
        w.close()
    assert w.ok is False
    assert _same(alone, shared)


def test_a_worker_that_cannot_start_costs_only_time(fabricated, tmp_path, monkeypatch):
    """No interpreter to start (an embedding sets ``sys.executable`` to ""): the flight and its
    figures go on, drawn here."""
    run, alone = fabricated
    monkeypatch.setattr(sys, "executable", "")
    with PlotWorker() as w:
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, dpi=DPI, worker=w)
        assert w.ok is False
    assert _same(alone, shared)


def test_a_child_killed_mid_figure_is_answered_for_at_once(fabricated, tmp_path):
    """The worker reports a child that died without answering (here: SIGKILL while it draws), so
    the caller knows at once instead of waiting for the timeout; the worker goes on."""
    run, alone = fabricated
    with PlotWorker() as w:
        rid = w.submit(_request(run, tmp_path / "out", ALL_STEMS, dpi=150))
        os.kill(_wait_for_child(w), signal.SIGKILL)
        t0 = time.monotonic()
        assert w.result(rid, [tmp_path / "out" / f"{s}.png" for s in ALL_STEMS]) is False
        assert time.monotonic() - t0 < 10
        rid = w.submit(_request(run, tmp_path / "later", ALL_STEMS))
        assert w.result(rid, [tmp_path / "later" / f"{s}.png" for s in ALL_STEMS]) is True
        assert w.ok is False  # one answer failed
    assert _same(alone, (tmp_path / "later").iterdir())


def test_a_failed_share_leaves_no_temporary_file(fabricated, tmp_path, monkeypatch):
    """A child killed while it writes a figure leaves ``.<name>.*.tmp``: the caller removes it
    before it draws the share itself."""
    run, alone = fabricated
    out = tmp_path / "shared"
    out.mkdir()
    real = PlotWorker.result

    def result(self, rid, expected):  # as if the child died in the middle of its first file
        (out / f".{expected[0].name}.k1ll3d.tmp").write_bytes(b"half a PNG")
        self._answers[rid] = None
        return real(self, rid, expected)

    monkeypatch.setattr(PlotWorker, "result", result)
    with PlotWorker() as w:
        shared = build_static([run], out, formats=("png",), subfolders=False, dpi=DPI, worker=w)
    assert _same(alone, shared)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in alone)


def test_the_worker_loads_no_code_from_pythonpath_or_the_current_folder(fabricated, tmp_path, monkeypatch):
    run, alone = fabricated
    planted = tmp_path / "planted"
    marker = tmp_path / "planted-code-ran"
    for mod in ("matplotlib", "numpy", "tiltquad", "selectors", "json"):
        (planted / mod).mkdir(parents=True)
        (planted / mod / "__init__.py").write_text(f"open({str(marker)!r}, 'a').write({mod!r})\nraise SystemExit(3)\n")
    # a matplotlibrc where the command is run changes nothing either (nor runs LaTeX)
    (planted / "matplotlibrc").write_text("figure.facecolor: red\ntext.usetex: True\n")
    monkeypatch.setenv("PYTHONPATH", str(planted))
    monkeypatch.chdir(planted)
    with PlotWorker() as w:
        files = build_static([run], tmp_path / "out", formats=("png",), subfolders=False, dpi=DPI, worker=w)
        ok = w.ok
    assert not marker.exists()
    assert ok and _same(alone, files)


def test_the_figures_ignore_the_users_matplotlibrc(fabricated, tmp_path, monkeypatch):
    """In this process too: the files are matplotlib's defaults plus the module's style."""
    run, alone = fabricated
    import matplotlib

    monkeypatch.setitem(matplotlib.rcParams, "figure.facecolor", "red")
    monkeypatch.setitem(matplotlib.rcParams, "lines.linewidth", 7.0)
    assert _same(alone, build_static([run], tmp_path / "out", formats=("png",), subfolders=False, dpi=DPI))


def test_a_worker_never_recreates_a_run_folder_the_caller_removed(fabricated, tmp_path):
    """The worker draws into ``<run folder>/plots``; if the (staged) run folder is gone, it stops
    instead of creating it again, and the caller hears a failure."""
    run, _ = fabricated
    gone = tmp_path / "staged-and-removed"
    with PlotWorker() as w:
        rid = w.submit(_request(run, gone / "plots", WORKER_SHARES[0]))
        assert w.result(rid, [gone / "plots" / f"{s}.png" for s in WORKER_SHARES[0]]) is False
        assert w._proc.poll() is None  # answered (not dead, not timed out)
    assert not gone.exists()


def test_a_child_dies_with_its_worker(fabricated, tmp_path):
    """The worker killed alone (the OOM killer): its child does not draw on into the folder the
    caller then removes (it would create it again with the figures it writes next)."""
    run, _ = fabricated
    staged = tmp_path / "staged"
    (staged / "plots").mkdir(parents=True)
    with PlotWorker() as w:
        w.submit(_request(run, staged / "plots", ALL_STEMS, dpi=150))  # ~2 s of drawing
        _wait_for_child(w)
        os.kill(w._proc.pid, signal.SIGKILL)
        w._proc.wait()
        time.sleep(0.2)
        shutil.rmtree(staged)
        time.sleep(3.0)  # a child drawing on would have written its figures by now
    assert not staged.exists()


def test_close_ends_the_worker_and_its_children(fabricated, tmp_path):
    run, _ = fabricated
    w = PlotWorker()
    try:
        w.submit(_request(run, tmp_path / "out", ALL_STEMS, dpi=150))
        kid = _wait_for_child(w)
    finally:
        w.close()
    assert w._proc.poll() is not None
    status = Path(f"/proc/{kid}/status")  # gone, or a zombie of a parent that is gone (reaped by init)
    assert not status.exists() or "State:\tZ" in status.read_text()


def test_the_trajectory_in_hand_is_the_table_read_from_its_csv(tmp_path):
    """``trajectory_table`` (what the command line hands the figures instead of parsing the file it
    has just written) equals ``read_csv`` of ``Trajectory.to_csv``: names, units, every bit."""
    tr = _flight().trajectory
    path = tr.to_csv(tmp_path / TRAJECTORY)
    a, b = read_csv(path), trajectory_table(tr, path)
    assert a.names == b.names and dict(a.units) == dict(b.units) and a.path == b.path
    assert all(np.array_equal(a[n].view(np.int64), b[n].view(np.int64)) for n in a.names)
    assert all(not b[n].flags.writeable for n in b.names)


def test_the_command_lines_path_reads_the_npz_and_draws_the_files_of_one_process(tmp_path):
    """``write_run`` with a worker (what ``tiltquad simulate`` does): every share is drawn by the
    worker from ``trajectory.npz`` (none redrawn here), and the plots are those of one process."""
    with PlotWorker() as w:
        folder = write_run(_flight(), P, tmp_path / "run", plot_worker=w)
        assert w.ok is True and len(w.requests) == len(WORKER_SHARES)
        assert all(r["npz"] and len(r["npz"]["digest"]) == 64 for r in w.requests.values())
    alone = build_static([folder], tmp_path / "alone", formats=("png",), subfolders=False)
    assert _same((folder / "plots").iterdir(), alone)


def test_an_npz_that_is_not_the_table_in_hand_is_refused(fabricated, tmp_path):
    """The worker draws the trajectory the caller has in hand or nothing: another flight's .npz
    beside the CSV is refused (by its digest) and the caller draws that share itself."""
    src, alone = fabricated
    run = tmp_path / "flight"
    shutil.copytree(src, run)
    _flight().trajectory.save(run / "trajectory.npz")  # not the flight of trajectory.csv
    table = read_csv(run / TRAJECTORY)
    with PlotWorker() as w:
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, dpi=DPI, worker=w,
                              trajectory=table)
        assert w.ok is False and w._answers[0] is None  # the first share: refused
    assert _same(alone, shared)


def test_a_worker_lent_other_arguments_is_ended_before_anything_is_drawn(fabricated, tmp_path):
    """A share lent with other arguments (here dpi) would be drawn over this call's files: the
    worker is ended first and this process draws everything."""
    run, alone = fabricated
    with PlotWorker() as w:
        lend_worker(w, run, tmp_path / "shared", formats=("png",), dpi=300)
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, dpi=DPI, worker=w)
        assert w.ok is False and w._proc.poll() is not None
    time.sleep(0.5)  # a child that outlived the worker would still be writing
    assert _same(alone, shared)


def test_two_answers_read_at_once_are_both_collected(fabricated, tmp_path):
    """Both children answer before the caller reads: one read takes both lines, and the second
    answer is found in what was read (not waited for until the timeout)."""
    run, _ = fabricated
    with PlotWorker() as w:
        ids = [w.submit(_request(run, tmp_path / "out", share)) for share in WORKER_SHARES]
        deadline = time.monotonic() + 60
        while (not _children(w._proc.pid)) and time.monotonic() < deadline:
            time.sleep(0.005)
        while _children(w._proc.pid) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)  # both lines are in the pipe
        t0 = time.monotonic()
        assert all(w.result(k, [tmp_path / "out" / f"{s}.png" for s in share])
                   for k, share in zip(ids, WORKER_SHARES))
        assert time.monotonic() - t0 < 5


def test_a_worker_whose_caller_is_gone_ends_its_children(fabricated, tmp_path):
    """Stdin closes with a child still drawing (the caller was killed): the worker ends it and
    exits, instead of drawing on into a folder nobody collects."""
    run, _ = fabricated
    w = PlotWorker()
    try:
        w.submit(_request(run, tmp_path / "out", ALL_STEMS, dpi=150))
        child = _wait_for_child(w)
        w._proc.stdin.close()
        assert w._proc.wait(timeout=5) == 0
        assert not Path(f"/proc/{child}").exists()
        assert not (tmp_path / "out" / "gains.png").exists()
    finally:
        w.close()


def test_load_run_takes_the_trajectory_or_its_table_and_refuses_anything_else(tmp_path):
    res = _flight()
    folder = tmp_path / "run"
    folder.mkdir()
    res.trajectory.to_csv(folder / TRAJECTORY)
    a, b = load_run(folder), load_run(folder, trajectory=res.trajectory)
    assert a.trajectory.names == b.trajectory.names
    assert all(np.array_equal(a.trajectory[n], b.trajectory[n]) for n in a.trajectory.names)
    with pytest.raises(InputError, match=r"^trajectory = \[1.0, 2.0\]: expected a Table or a Trajectory$"):
        load_run(folder, trajectory=[1.0, 2.0])


def test_what_the_worker_does_imports_no_scipy(fabricated, tmp_path):
    """The worker's process (matplotlib, the module's imports) and what its children do (the .npz
    reader, the figures of a flight, run here in one process the same way) need neither SciPy
    nor the controllers nor the simulator: ~0.2 s of imports they skip."""
    run, _ = fabricated
    with PlotWorker() as w:  # the worker itself: what it has mapped once it has drawn
        rid = w.submit(_request(run, tmp_path / "w", WORKER_SHARES[0]))
        assert w.result(rid, [tmp_path / "w" / f"{s}.png" for s in WORKER_SHARES[0]])
        maps = Path(f"/proc/{w._proc.pid}/maps").read_text()
        assert "scipy/" not in maps and "matplotlib/" in maps
    folder = tmp_path / "run"
    write_run(_flight(), P, folder, plots=False)
    code = ("import sys; from pathlib import Path\n"
            "from tiltquad.report import static\n"
            "from tiltquad.report._load import TRAJECTORY, read_csv, table_digest, table_from_npz\n"
            f"folder = Path({str(folder)!r})\n"
            "import matplotlib.backends.backend_agg, matplotlib.figure, mpl_toolkits.mplot3d\n"
            "heavy0 = [m for m in ('scipy', 'tiltquad.control', 'tiltquad.sim') if m in sys.modules]\n"
            "t = read_csv(folder / TRAJECTORY)\n"
            "t2 = table_from_npz(folder / 'trajectory.npz', t.names, [t.units[n] for n in t.names], table_digest(t))\n"
            f"static.build_static([folder], {str(tmp_path / 'out')!r}, formats=('png',), subfolders=False, dpi={DPI},"
            " trajectory=t2)\n"
            "heavy = [m for m in ('scipy', 'sympy', 'plotly', 'tiltquad.control', 'tiltquad.sim') if m in sys.modules]\n"
            "print(heavy0, heavy)\n")
    p = subprocess.run([sys.executable, "-I", "-c", "import sys; sys.path.insert(0, sys.argv[1]); exec(sys.argv[2])",
                        str(Path(tq.__file__).resolve().parents[1]), code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == ["[]", "[]"]


def test_the_umask_is_read_without_being_changed():
    """``_io.umask`` (the mode of every file written) reads it: setting it to 0 and back let a file
    another thread created meanwhile be world-writable."""
    from tiltquad._io import umask

    calls = []
    real = os.umask
    old = real(0o027)
    try:
        os.umask = lambda m: calls.append(m) or real(m)
        assert umask() == 0o027 and calls == []
    finally:
        os.umask = real
        real(old)


def test_the_npz_reader_bounds_what_it_reads(tmp_path):
    """A member that claims 8e13 bytes, or a deflated one (a zip bomb): one-line refusals."""
    import io
    import zipfile

    from tiltquad.report._load import table_from_npz

    hdr = "{'descr': '<f8', 'fortran_order': False, 'shape': (10000000000000,), }"
    hdr += " " * (118 - len(hdr)) + "\n"
    npy = b"\x93NUMPY\x01\x00" + len(hdr).to_bytes(2, "little") + hdr.encode() + b"\0" * 64
    for name, kind, data in (("huge", zipfile.ZIP_STORED, npy), ("deflated", zipfile.ZIP_DEFLATED, b"\0" * 1_000_000)):
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", kind) as z:
            for k in ("t", "x", "u_cmd", "u", "reference"):
                z.writestr(k + ".npy", data)
        (tmp_path / f"{name}.npz").write_bytes(buf.getvalue())
        with pytest.raises(InputError, match=r"not a saved tiltquad trajectory \((MemoryError|ValueError)\)$"):
            table_from_npz(tmp_path / f"{name}.npz", ["t"], ["s"], "0" * 64)


def test_the_umask_fallback_sets_it_back(monkeypatch):
    """Where ``/proc/self/status`` has no ``Umask:`` line (not Linux, an old kernel): set and
    restored, the same value."""
    import builtins

    from tiltquad._io import umask

    real_open = builtins.open
    monkeypatch.setattr(builtins, "open", lambda f, *a, **k: (_ for _ in ()).throw(OSError("no /proc"))
                        if f == "/proc/self/status" else real_open(f, *a, **k))
    old = os.umask(0o037)
    try:
        assert umask() == 0o037 and umask() == 0o037
    finally:
        os.umask(old)


def test_drawing_touches_no_figure_or_backend_of_the_user(fabricated, tmp_path):
    """In a notebook (pyplot interactive, its own backend and figures): build_static redraws none
    of the user's figures and leaves pyplot's backend and its settings as they were."""
    code = ("import matplotlib; matplotlib.use('svg'); import matplotlib.pyplot as plt\n"
            "from tiltquad.report.static import build_static\n"
            "plt.ion(); plt.rcParams['lines.linewidth'] = 3.0\n"
            "fig = plt.figure(); fig.add_subplot().plot([0, 1])\n"
            "draws = []; fig.canvas.mpl_connect('draw_event', lambda e: draws.append(1))\n"
            f"build_static([{str(fabricated[0])!r}], {str(tmp_path / 'out')!r}, formats=('png',), subfolders=False,"
            f" dpi={DPI})\n"
            "print(len(draws), matplotlib.get_backend(), plt.rcParams['lines.linewidth'], plt.get_fignums())\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == ["0", "svg", "3.0", "[1]"]


def test_a_worker_started_with_sigchld_ignored_still_answers(fabricated, tmp_path):
    """An ignored SIGCHLD is inherited through exec: the worker sets it back, or the kernel
    reaps its children unseen and it dies at the first ``waitpid``."""
    run, _ = fabricated
    old = signal.signal(signal.SIGCHLD, signal.SIG_IGN)
    try:
        w = PlotWorker()
    finally:
        signal.signal(signal.SIGCHLD, old)
    with w:
        ids = [w.submit(_request(run, tmp_path / "out", share)) for share in WORKER_SHARES]
        assert all(w.result(k, [tmp_path / "out" / f"{s}.png" for s in share]) for k, share in zip(ids, WORKER_SHARES))


def test_close_reaps_the_children_it_is_handed(fabricated, tmp_path):
    """A caller that is a subreaper (PID 1 of a container) is handed the killed worker's children:
    close() reaps them instead of waiting 5 s on zombies."""
    run, _ = fabricated
    code = ("import ctypes, time\n"
            "ctypes.CDLL(None).prctl(36, 1)  # PR_SET_CHILD_SUBREAPER\n"
            "from tiltquad.report.static import PlotWorker\n"
            "w = PlotWorker()\n"
            f"w.submit({_request(run, tmp_path / 'out', ALL_STEMS, dpi=150)!r})\n"
            "kids = lambda: open(f'/proc/{w._proc.pid}/task/{w._proc.pid}/children').read().split()\n"
            "t = time.monotonic()\n"
            "while not kids() and time.monotonic() < t + 60: time.sleep(0.005)\n"
            "t = time.monotonic(); w.close(); print(round(time.monotonic() - t, 2) < 2.0)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == ["True"]


def test_every_format_is_reproducible(fabricated, tmp_path):
    """The same figures drawn twice are the same bytes as PNG, SVG and PDF (no timestamp: the
    PDF's CreationDate was one)."""
    run, _ = fabricated
    a, b = (build_static([run], tmp_path / k, formats=("png", "svg", "pdf"), subfolders=False, dpi=DPI,
                         only=("gains",)) for k in "ab")
    assert sorted(p.suffix for p in a) == [".pdf", ".png", ".svg"]
    for p, q in zip(a, b):
        assert p.read_bytes() == q.read_bytes(), p.name
    assert b"CreationDate" not in next(p for p in a if p.suffix == ".pdf").read_bytes()
