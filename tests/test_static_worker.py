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
from tiltquad.report._load import TRAJECTORY, read_csv, trajectory_table
from tiltquad.report.static import WORKER_SHARES, PlotWorker, build_static, lend_worker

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
                        "dpi": 150, "stems": list(ALL_STEMS), "npz": False})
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
                        "stems": list(WORKER_SHARES[0]), "npz": False})
        assert w.result(rid, [gone / "plots" / f"{s}.png" for s in WORKER_SHARES[0]]) is False
        assert w._proc.poll() is None  # answered (not dead, not timed out)
    assert not gone.exists()


def test_close_ends_the_worker_and_its_children(tmp_path):
    run = make_flight(tmp_path / "flight")
    w = PlotWorker()
    w.submit({"dir": str(run.resolve()), "out": str((tmp_path / "out").resolve()), "formats": ["png"], "dpi": 150,
              "stems": list(ALL_STEMS), "npz": False})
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
    P = tq.VehicleParams.default()
    res = tq.sim.scenarios.run_scenario("hover-recovery", P, dt=0.002, controller_dt=0.004)
    tr = res.trajectory
    path = tr.to_csv(tmp_path / TRAJECTORY)
    a, b = read_csv(path), trajectory_table(tr, path)
    assert a.names == b.names and dict(a.units) == dict(b.units) and a.path == b.path
    assert all(np.array_equal(a[n].view(np.int64), b[n].view(np.int64)) for n in a.names)
    assert all(not b[n].flags.writeable for n in b.names)
