"""The command line's second drawing process (report.static.PlotWorker): same files, no code
from untrusted places, and a failed child changes nothing but the time."""

from __future__ import annotations

import filecmp

from test_report import make_flight

from tiltquad.report.static import WORKER_STEMS, PlotWorker, build_static


def _same(a, b) -> bool:
    return [p.name for p in a] == [p.name for p in b] and all(filecmp.cmp(x, y, shallow=False) for x, y in zip(a, b))


def test_a_worker_writes_the_very_files_of_one_process(tmp_path):
    run = make_flight(tmp_path / "flight")
    alone = build_static([run], tmp_path / "alone", formats=("png",), subfolders=False)
    with PlotWorker() as w:
        shared = build_static([run], tmp_path / "shared", formats=("png",), subfolders=False, worker=w)
        assert w.used and w.ok
    assert {p.stem for p in alone} >= set(WORKER_STEMS) and len(alone) >= 4
    assert _same(alone, shared)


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
    assert ok and {p.stem for p in files} >= set(WORKER_STEMS)


def test_a_worker_never_recreates_a_run_folder_the_caller_removed(tmp_path):
    """The worker draws into ``<run folder>/plots``; if the (staged) run folder is gone, it stops
    instead of creating it again, and the caller hears a failure."""
    run = make_flight(tmp_path / "flight")
    gone = tmp_path / "staged-and-removed"
    with PlotWorker() as w:
        w.submit({"dir": str(run), "out": str(gone / "plots"), "formats": ["png"], "dpi": 60,
                  "stems": list(WORKER_STEMS)})
        assert w.result([gone / "plots" / f"{s}.png" for s in WORKER_STEMS]) is False
    assert not gone.exists()
