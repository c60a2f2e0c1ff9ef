"""The command line's drawing process (report.static.PlotWorker): same files, no code from
untrusted places, the caller never imports matplotlib, and a failed process or child changes
nothing but the time."""

from __future__ import annotations

import filecmp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from test_report import make_flight

import tiltquad as tq
from tiltquad.errors import InputError
from tiltquad.report._load import TRAJECTORY, load_run, read_csv, trajectory_table
from tiltquad.report.run_folder import write_run
from tiltquad.report.static import WORKER_SHARES, PlotWorker, build_static, lend_worker

P = tq.VehicleParams.default()


def _flight():
    """A short real flight (hover-recovery at a coarse step, ~0.5 s)."""
    return tq.sim.scenarios.run_scenario("hover-recovery", P, dt=0.002, controller_dt=0.004)

ALL_STEMS = {s for share in WORKER_SHARES for s in share}


def _same(a, b) -> bool:
    return [p.name for p in a] == [p.name for p in b] and all(filecmp.cmp(x, y, shallow=False) for x, y in zip(a, b))


def test_a_worker_writes_the_very_files_of_one_process(tmp_path):
    run = make_flight(tmp_path / "flight")
    alone = build_static([run], tmp_path / "alone", formats=("png",), subfolders=False)
    with PlotWorker() as w:
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, worker=w)
        assert w.used and w.ok
        assert [r["stems"] for r in w.requests.values()] == [list(s) for s in WORKER_SHARES]
    assert {p.stem for p in alone} == ALL_STEMS
    assert _same(alone, shared)


def test_a_share_lent_early_is_drawn_once_and_collected(tmp_path):
    run = make_flight(tmp_path / "flight")
    alone = build_static([run], tmp_path / "alone", formats=("png",), subfolders=False)
    with PlotWorker() as w:
        lend_worker(w, run, tmp_path / "shared", formats=("png",))
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, worker=w)
        assert w.ok and len(w.requests) == len(WORKER_SHARES)  # the first share is not sent twice
    assert _same(alone, shared)


def test_the_caller_never_imports_matplotlib(tmp_path):
    run = make_flight(tmp_path / "flight")
    code = ("import sys; from tiltquad.report.static import PlotWorker, build_static\n"
            "with PlotWorker() as w:\n"
            f"    files = build_static([{str(run)!r}], {str(tmp_path / 'out')!r}, formats=('png',), subfolders=False,"
            " worker=w)\n"
            "    assert w.ok, 'the worker failed'\n"
            "print(len(files), 'matplotlib' in sys.modules)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == [str(len(ALL_STEMS)), "False"]


def test_a_dead_worker_costs_only_time(tmp_path):
    run = make_flight(tmp_path / "flight")
    alone = build_static([run], tmp_path / "alone", formats=("png",), subfolders=False)
    w = PlotWorker()
    w._proc.kill()
    w._proc.wait()
    try:
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, worker=w)
    finally:
        w.close()
    assert w.ok is False
    assert _same(alone, shared)


def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def test_a_child_killed_mid_figure_is_answered_for_at_once(tmp_path):
    """The worker reports a child that died without answering (here: SIGKILL while it draws), so
    the caller draws that share itself at once instead of waiting for the timeout."""
    run = make_flight(tmp_path / "flight")
    alone = build_static([run], tmp_path / "alone", formats=("png",), subfolders=False)
    with PlotWorker() as w:
        rid = w.submit({"dir": str(run.resolve()), "out": str((tmp_path / "out").resolve()), "formats": ["png"],
                        "dpi": 150, "stems": list(ALL_STEMS), "npz": None})
        deadline = time.monotonic() + 60
        while not _children(w._proc.pid) and time.monotonic() < deadline:
            time.sleep(0.005)
        (child,) = _children(w._proc.pid)
        os.kill(child, signal.SIGKILL)
        t0 = time.monotonic()
        assert w.result(rid, [tmp_path / "out" / f"{s}.png" for s in ALL_STEMS]) is False
        assert time.monotonic() - t0 < 10
        assert w._proc.poll() is None  # the worker itself goes on: a later share is still drawn
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, worker=w)
        assert w.ok is False  # one answer failed
    assert _same(alone, shared)


def test_the_worker_loads_no_code_from_pythonpath_or_the_current_folder(tmp_path, monkeypatch):
    planted = tmp_path / "planted"
    marker = tmp_path / "planted-code-ran"
    for mod in ("matplotlib", "numpy", "tiltquad"):
        (planted / mod).mkdir(parents=True)
        (planted / mod / "__init__.py").write_text(f"open({str(marker)!r}, 'a').write({mod!r})\nraise SystemExit(3)\n")
    monkeypatch.setenv("PYTHONPATH", str(planted))
    monkeypatch.chdir(planted)
    run = make_flight(tmp_path / "flight")
    with PlotWorker() as w:
        files = build_static([run], tmp_path / "out", formats=("png",), subfolders=False, worker=w)
        ok = w.ok
    assert not marker.exists()
    assert ok and {p.stem for p in files} == ALL_STEMS


def test_a_worker_never_recreates_a_run_folder_the_caller_removed(tmp_path):
    """The worker draws into ``<run folder>/plots``; if the (staged) run folder is gone, it stops
    instead of creating it again, and the caller hears a failure."""
    run = make_flight(tmp_path / "flight")
    gone = tmp_path / "staged-and-removed"
    with PlotWorker() as w:
        rid = w.submit({"dir": str(run), "out": str(gone / "plots"), "formats": ["png"], "dpi": 60,
                        "stems": list(WORKER_SHARES[0]), "npz": None})
        assert w.result(rid, [gone / "plots" / f"{s}.png" for s in WORKER_SHARES[0]]) is False
        assert w._proc.poll() is None  # answered (not dead, not timed out)
    assert not gone.exists()


def test_close_ends_the_worker_and_its_children(tmp_path):
    run = make_flight(tmp_path / "flight")
    w = PlotWorker()
    w.submit({"dir": str(run.resolve()), "out": str((tmp_path / "out").resolve()), "formats": ["png"], "dpi": 150,
              "stems": list(ALL_STEMS), "npz": None})
    deadline = time.monotonic() + 60
    while not _children(w._proc.pid) and time.monotonic() < deadline:
        time.sleep(0.005)
    kids = _children(w._proc.pid)
    w.close()
    assert kids and w._proc.poll() is not None
    time.sleep(0.2)
    for k in kids:  # gone, or a zombie of a parent that is gone (reaped by init)
        status = Path(f"/proc/{k}/status")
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
    assert _same(sorted((folder / "plots").iterdir()), sorted(alone))


def test_an_npz_that_is_not_the_table_in_hand_is_refused(tmp_path):
    """The worker draws the trajectory the caller has in hand or nothing: another flight's .npz
    beside the CSV is refused (by its digest) and the caller draws that share itself."""
    run = make_flight(tmp_path / "flight")
    _flight().trajectory.save(run / "trajectory.npz")  # not the flight of trajectory.csv
    table = read_csv(run / TRAJECTORY)
    alone = build_static([run], tmp_path / "alone", formats=("png",), subfolders=False, trajectory=table)
    with PlotWorker() as w:
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, worker=w,
                              trajectory=table)
        assert w.ok is False and w._answers[0] is None  # the first share: refused
    assert _same(alone, shared)


def test_a_worker_lent_other_arguments_is_ended_before_anything_is_drawn(tmp_path):
    """A share lent with other arguments (here dpi) would be drawn over this call's files: the
    worker is ended first and this process draws everything."""
    run = make_flight(tmp_path / "flight")
    alone = build_static([run], tmp_path / "alone", formats=("png",), subfolders=False, dpi=60)
    with PlotWorker() as w:
        lend_worker(w, run, tmp_path / "shared", formats=("png",), dpi=300)
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, worker=w, dpi=60)
        assert w.ok is False and w._proc.poll() is not None
    time.sleep(0.5)  # a child that outlived the worker would still be writing
    assert _same(alone, shared)


def test_two_answers_read_at_once_are_both_collected(tmp_path):
    """Both children answer before the caller reads: one read takes both lines, and the second
    answer is found in what was read (not waited for until the timeout)."""
    run = make_flight(tmp_path / "flight")
    with PlotWorker() as w:
        ids = [w.submit({"dir": str(run.resolve()), "out": str((tmp_path / "out").resolve()), "formats": ["png"],
                         "dpi": 60, "stems": list(share), "npz": None}) for share in WORKER_SHARES]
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


def test_a_worker_whose_caller_is_gone_ends_its_children(tmp_path):
    """Stdin closes with a child still drawing (the caller was killed): the worker ends it and
    exits, instead of drawing on into a folder nobody collects."""
    run = make_flight(tmp_path / "flight")
    w = PlotWorker()
    try:
        w.submit({"dir": str(run.resolve()), "out": str((tmp_path / "out").resolve()), "formats": ["png"],
                  "dpi": 150, "stems": list(ALL_STEMS), "npz": None})
        deadline = time.monotonic() + 60
        while not _children(w._proc.pid) and time.monotonic() < deadline:
            time.sleep(0.005)
        (child,) = _children(w._proc.pid)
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
    try:
        load_run(folder, trajectory=[1.0, 2.0])
    except InputError as exc:
        assert "trajectory = [1.0, 2.0]" in str(exc) and "\n" not in str(exc)
    else:
        raise AssertionError("a list passed as the trajectory")


def test_what_the_worker_does_imports_no_scipy(tmp_path):
    """The worker's own work (matplotlib, the warm-up figure, the .npz reader, the figures of a
    flight) needs neither SciPy nor the controllers nor the simulator: ~0.2 s of imports it skips."""
    res = _flight()
    folder = tmp_path / "run"
    write_run(res, P, folder, plots=False)
    code = ("import sys; from pathlib import Path\n"
            "from tiltquad.report import static\n"
            "from tiltquad.report._load import TRAJECTORY, read_csv, table_digest, table_from_npz\n"
            f"folder = Path({str(folder)!r})\n"
            "static._warm_up(static._plt())\n"
            "import tiltquad.report._load as L\n"
            "heavy0 = [m for m in ('scipy', 'tiltquad.control', 'tiltquad.sim') if m in sys.modules]\n"
            "t = read_csv(folder / TRAJECTORY)\n"
            "t2 = table_from_npz(folder / 'trajectory.npz', t.names, [t.units[n] for n in t.names], table_digest(t))\n"
            f"static.build_static([folder], {str(tmp_path / 'out')!r}, formats=('png',), subfolders=False, trajectory=t2)\n"
            "heavy = [m for m in ('scipy', 'sympy', 'plotly', 'tiltquad.control', 'tiltquad.sim') if m in sys.modules]\n"
            "print(heavy0, heavy)\n")
    p = subprocess.run([sys.executable, "-I", "-c", "import sys; sys.path.insert(0, sys.argv[1]); exec(sys.argv[2])",
                        str(Path(tq.__file__).resolve().parents[1]), code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == ["[]", "[]"]
