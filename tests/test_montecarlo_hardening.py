"""Monte Carlo under bad input (issue 9): bounded work, output folders that are never taken over,
nothing created before the run can start, one line for every bad scheduler or manifest, no worker
left behind by a killed run, and an exit status for a campaign below a required success rate."""

from __future__ import annotations

import importlib
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

import tiltquad as tq
from tiltquad import _rundir
from tiltquad.cli import montecarlo_command
from helpers import run_cli
from tiltquad.montecarlo import MonteCarloError, UncertaintyError, campaign, executors, store

mc = importlib.import_module("tiltquad.montecarlo")
# these campaigns fly lqr on purpose (their tables are lqr's): its documented warning about the
# steady wind of uncertainty-default is tested in test_montecarlo_defaults.py
pytestmark = pytest.mark.filterwarnings("ignore::tiltquad.montecarlo.campaign.NoIntegralActionWarning")

FAST = dict(uncertainty=None, seed=7, t_final=0.2, plots=False, engine="loop", controller="lqr")
# the same campaign as a command line
CLI = ["montecarlo", "hover-recovery", "--n", "4", "--seed", "7", "--t-final", "0.2", "--engine", "loop", "--no-plots",
       "--controller", "lqr"]




def one_line(err: str) -> bool:
    return err.count("\n") == 1 and "Traceback" not in err


def tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


# ============================================================================ 3: bounded work
@pytest.mark.parametrize("kw, fragment", [
    (dict(n=10**20), "n = 100000000000000000000: must be an integer >= 1 and <= 1000000000"),
    (dict(n=4, chunk_size=10**7), "chunk_size = 10000000: must be an integer >= 1 and <= 1000000"),
    (dict(n=4, workers=10**6), "workers = 1000000: must be an integer >= 1 and <= 256"),
    (dict(n=10**6, chunk_size=1), "n = 1000000 in chunks of chunk_size = 1 is 1000000 chunks, more than 20000: "
                                  "give chunk_size >= 50"),
])
def test_bounds_on_n_chunks_and_workers(kw, fragment):
    with pytest.raises(tq.InputError) as info:
        mc.montecarlo("hover-recovery", **{**FAST, **kw})
    assert str(info.value) == fragment


def test_the_largest_n_passes_the_bounds_with_the_default_chunk_size():
    """n = N_MAX is accepted (the default chunk size grows to stay within CHUNKS_MAX chunks) and
    costs nothing before the first real check: here a bad dt, the next one in line."""
    tracemalloc.start()
    try:
        with pytest.raises(tq.InputError, match="dt = nan: must be a finite number"):
            mc.montecarlo("hover-recovery", n=mc.N_MAX, uncertainty=None, dt=float("nan"))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20


def test_cli_huge_n_is_one_line(capsys, tmp_path):
    code, out, err = run_cli(capsys, "montecarlo", "gust", "--n", "99999999999999999999", "-o", str(tmp_path / "x"))
    assert code == 2 and one_line(err), err
    assert "Invalid value for '--n': 99999999999999999999 is not in the range 1<=x<=1000000000" in err
    assert not (tmp_path / "x").exists()


def _run(n: int, chunk_size: int) -> campaign.Run:
    P = tq.VehicleParams.default()
    return campaign.Run(scenario="hover-recovery", controller="lqr", n=n, seed=1, chunk_size=chunk_size, t_final=0.05,
                        dt=1e-3, controller_dt=2e-3, actuators="realistic", tilt_deg=10.0, engine="loop",
                        params=tuple(P.to_dict().items()), uncertainty=mc.Uncertainty.preset())


class Counted:
    """An iterator of the tasks of ``run`` that counts how many were taken."""

    def __init__(self, run: campaign.Run) -> None:
        self.taken = 0
        self._it = (campaign.Task(run, c, run.key(), 1) for c in range(run.n_chunks))

    def __iter__(self):
        return self

    def __next__(self):
        t = next(self._it)
        self.taken += 1
        return t


def stop_after(k: int, got: list):
    def accept(c: int, data: bytes) -> None:
        got.append(c)
        if len(got) >= k:
            raise KeyboardInterrupt

    return accept


def test_worker_pool_takes_chunks_lazily():
    """1,000 chunks for 2 workers: at most two per worker are in flight, so after 2 results at most
    4 + 2 tasks were ever made (the task list is never built)."""
    run = _run(1000, 1)
    tasks, got = Counted(run), []
    with pytest.raises(KeyboardInterrupt):
        executors.run_processes(tasks, 2, stop_after(2, got))
    assert len(got) == 2 and tasks.taken <= 6


def test_dask_takes_chunks_lazily():
    distributed = pytest.importorskip("distributed")
    run = _run(1000, 1)
    tasks, got = Counted(run), []
    with distributed.LocalCluster(n_workers=1, processes=False, threads_per_worker=2, dashboard_address="127.0.0.1:0") as cl, \
            distributed.Client(cl) as client:
        with pytest.raises(KeyboardInterrupt):
            executors.run_dask(tasks, client, stop_after(2, got))
    assert len(got) == 2 and tasks.taken <= 8 + 2  # the window: max(8, 2 x 2 threads), then one per result


# ============================================================================ 5: output folders
def test_a_users_folder_is_refused_untouched(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "summary.json").write_text('{"mine": true}\n')
    (out / "results.parquet").write_bytes(b"my own bytes")
    before = tree(out)
    with pytest.raises(tq.InputError, match=r"'.*mine': is not empty and is not a tiltquad montecarlo run; "
                                            r".*pass --force"):
        mc.montecarlo("hover-recovery", n=4, out_dir=out, **FAST)
    assert tree(out) == before  # not even a lock or a marker


def test_a_simulate_folder_is_refused_untouched(tmp_path):
    out = tmp_path / "flight"
    out.mkdir()
    (out / "summary.json").write_text('{"scenario": "hover-recovery"}\n')
    (out / "trajectory.csv").write_text("t\n0\n")
    _rundir.write_marker(out, "simulate")
    before = tree(out)
    with pytest.raises(tq.InputError, match="holds a tiltquad simulate run, not a montecarlo run"):
        mc.montecarlo("hover-recovery", n=4, out_dir=out, **FAST)
    with pytest.raises(tq.InputError, match="holds a tiltquad simulate run"):
        mc.montecarlo("hover-recovery", n=4, out_dir=out, resume=True, **FAST)
    assert tree(out) == before


def test_force_replaces_the_folder(tmp_path, capsys):
    out = tmp_path / "flight"
    (out / "plots").mkdir(parents=True)
    (out / "plots" / "old.png").write_bytes(b"png")
    (out / "trajectory.csv").write_text("t\n0\n")
    _rundir.write_marker(out, "simulate")
    code, _, err = run_cli(capsys, *CLI, "-o", str(out))
    assert code == 2 and one_line(err) and "--force" in err, err
    code, _, err = run_cli(capsys, *CLI, "-o", str(out), "--force")
    assert code == 0, err
    assert _rundir.run_kind(out) == "montecarlo"
    names = set(tree(out))
    assert "trajectory.csv" not in names and "plots/old.png" not in names  # nothing stale survives
    assert {"manifest.json", "results.parquet", "summary.json", "tiltquad-run.json"} <= names
    assert json.loads((out / "summary.json").read_text())["n"] == 4
    with pytest.raises(tq.InputError, match="either resume .* or force"):
        mc.montecarlo("hover-recovery", n=4, out_dir=out, resume=True, force=True, **FAST)


def test_the_marker_is_written_when_the_run_starts(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        mc.montecarlo("hover-recovery", n=6, chunk_size=2, out_dir=out, stop_after=1, **FAST)
    assert _rundir.run_kind(out) == "montecarlo"
    res = mc.montecarlo("hover-recovery", n=6, chunk_size=2, out_dir=out, resume=True, **FAST)
    assert res.chunks_reused == 1 and res.chunks_computed == 2


@pytest.mark.parametrize("name", ["summary.json", "results.parquet"])
def test_summary_and_results_are_replaced_atomically(tmp_path, monkeypatch, name):
    """A write that fails at its last step (the rename) leaves the previous file whole: the bytes
    go to a temporary file first."""
    import tiltquad._io as io_

    out = tmp_path / "run"
    mc.montecarlo("hover-recovery", n=4, chunk_size=2, out_dir=out, **FAST)
    before = (out / name).read_bytes()
    real = os.replace

    def replace(src, dst):
        if Path(dst).name == name:
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(io_.os, "replace", replace)
    with pytest.raises(OSError, match="No space left"):
        mc.montecarlo("hover-recovery", n=4, chunk_size=2, out_dir=out, resume=True, **{**FAST, "success_tol": 1.0})
    assert (out / name).read_bytes() == before
    assert not list(out.rglob("*.tmp"))


# ============================================================================ 6: nothing before the start
def test_an_impossible_uncertainty_creates_nothing(tmp_path):
    out = tmp_path / "run"
    bad = {"params": {"m": {"dist": "uniform", "low": -2.0, "high": -1.0}}}  # valid file, no valid vehicle
    with pytest.raises(UncertaintyError, match="sample 0: 100 draws in a row give no valid vehicle"):
        mc.montecarlo("hover-recovery", n=4, out_dir=out, **{**FAST, "uncertainty": bad})
    assert not out.exists()
    # the corrected run starts in the same folder, without --resume
    res = mc.montecarlo("hover-recovery", n=4, out_dir=out, **FAST)
    assert res.n == 4


def test_a_bad_uncertainty_file_creates_nothing(capsys, tmp_path):
    path = tmp_path / "u.toml"
    path.write_text("[params]\nm = {dist = 'normal', std = -1.0}\n")
    code, _, err = run_cli(capsys, *CLI, "--uncertainty", str(path), "-o", str(tmp_path / "run"))
    assert code == 2 and one_line(err) and "params.m.std" in err, err
    assert not (tmp_path / "run").exists()


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_an_unreachable_scheduler_creates_nothing(tmp_path):
    out = tmp_path / "run"
    port = free_port()
    with pytest.raises(MonteCarloError, match=rf"scheduler 'tcp://127.0.0.1:{port}': cannot connect"):
        mc.montecarlo("hover-recovery", n=4, out_dir=out, scheduler=f"tcp://127.0.0.1:{port}", **FAST)
    assert not out.exists()
    mc.montecarlo("hover-recovery", n=4, out_dir=out, **FAST)  # and the folder is free afterwards


# ============================================================================ 7: one line, scheduler
@pytest.mark.parametrize("address, fragment", [
    ("notanaddress", "scheduler = 'notanaddress': missing port number"),
    ("", "scheduler = '': empty"),
    ("http://127.0.0.1:1", "scheduler = 'http://127.0.0.1:1': scheme 'http' is not a Dask scheme"),
    ("tcp://127.0.0.1:99999", "port outside 1..65535"),
    ("tcp://127.0.0.1:1" + "0" * 500, "scheduler = 'tcp://127.0.0.1:1000"),
])
def test_cli_bad_scheduler_address_is_one_line(capsys, tmp_path, address, fragment):
    code, _, err = run_cli(capsys, *CLI, "--scheduler", address, "-o", str(tmp_path / "run"))
    assert code == 2 and one_line(err) and fragment in err and len(err) < 300, err
    assert not (tmp_path / "run").exists()


def call_bounded(fn, limit_s: float = 20.0):
    """``fn()`` in a thread; its exception (or None); fails if it is still running after
    ``limit_s`` (a hang guard far below Dask's own 30 s retry loop, not a timing measurement)."""
    box: list = []

    def target():
        try:
            fn()
            box.append(None)
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box.append(exc)

    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(limit_s)
    assert not th.is_alive(), f"still running after {limit_s} s"
    return box[0]


class FakeServer:
    """A TCP server on 127.0.0.1 (random port) that is not a Dask scheduler: on each connection
    it sends ``payload`` (or nothing for ``None``, holding the connection open) and closes."""

    def __init__(self, payload: bytes | None) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.port = self.sock.getsockname()[1]
        self.payload, self.conns = payload, []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(conn)
            if self.payload is not None:
                try:
                    conn.sendall(self.payload)
                finally:
                    conn.close()

    def close(self) -> None:
        self.sock.close()
        for c in self.conns:
            c.close()


@pytest.fixture(scope="module", autouse=True)
def _designed():
    """Design the nominal controller once (SymPy), outside the bounded and traced calls."""
    mc.montecarlo("hover-recovery", n=1, **FAST)


@pytest.mark.parametrize("payload, fragment", [
    (b"\xff" * 64, "answers, but not as a Dask scheduler does"),  # a length of 2^64 - 1 bytes
    (struct.pack("Q", 2**61) + b"\0" * 8, "answers, but not as a Dask scheduler does"),  # 2 EiB
    (b"HTTP/1.1 400 Bad Request\r\n\r\n", "answers, but not as a Dask scheduler does"),
    (b"", "closed the connection before its greeting"),
    (None, "no greeting within 0.5 s"),
    # a well-framed greeting whose message is garbage: Dask itself refuses it
    (struct.pack("Q", 24) + struct.pack("QQ", 1, 8) + b"\x93garbage", "cannot connect (ExtraData"),
])
def test_a_server_that_is_not_a_scheduler(tmp_path, monkeypatch, payload, fragment):
    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 0.5)
    server = FakeServer(payload)
    out = tmp_path / "run"
    address = f"tcp://127.0.0.1:{server.port}"
    tracemalloc.start()
    try:
        exc = call_bounded(lambda: mc.montecarlo("hover-recovery", n=2, out_dir=out, scheduler=address, **FAST))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
        server.close()
    assert isinstance(exc, MonteCarloError), repr(exc)
    assert str(exc).startswith(f"scheduler '{address}': ") and fragment in str(exc) and "\n" not in str(exc)
    assert peak < 32 << 20  # the length it announces is never allocated
    assert not out.exists()


def test_cli_garbled_scheduler_is_one_line_on_stderr(tmp_path):
    """The whole stderr of the command (Dask's own logging included) is one line."""
    server = FakeServer(struct.pack("Q", 24) + struct.pack("QQ", 1, 8) + b"\x93garbage")
    try:
        proc = subprocess.run([sys.executable, "-m", "tiltquad.cli", *CLI, "--scheduler",
                               f"tcp://127.0.0.1:{server.port}", "-o", str(tmp_path / "run")],
                              capture_output=True, text=True, timeout=120)
    finally:
        server.close()
    assert proc.returncode == 2 and one_line(proc.stderr), proc.stderr
    assert "cannot connect (ExtraData" in proc.stderr


def test_a_real_tcp_scheduler_passes_the_probe():
    distributed = pytest.importorskip("distributed")
    ref = mc.montecarlo("hover-recovery", n=6, chunk_size=6, **FAST)
    with distributed.LocalCluster(n_workers=1, processes=False, threads_per_worker=1, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        res = mc.montecarlo("hover-recovery", n=6, chunk_size=2, scheduler=cluster.scheduler_address, **FAST)
    assert res.table.column_names == ref.table.column_names
    for c in ref.table.column_names:  # bitwise, NaN included
        a, b = (t.column(c).to_numpy(zero_copy_only=False) for t in (res.table, ref.table))
        assert np.array_equal(a.view(np.int64), b.view(np.int64)) if a.dtype.kind == "f" else np.array_equal(a, b), c


# ============================================================================ 7: one line, manifest
@pytest.fixture
def run_folder(tmp_path):
    out = tmp_path / "run"
    mc.montecarlo("hover-recovery", n=6, chunk_size=2, out_dir=out, **FAST)
    return out


def _edit(path: Path, fn) -> None:
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def _rekey(doc):
    doc["chunks"]["abc"] = doc["chunks"].pop("1")


def _stringify(doc):
    doc["chunks"]["1"] = "chunk-000001.parquet"


def _big_key(doc):
    doc["chunks"]["9" * 500] = doc["chunks"].pop("1")


def _start_as_string(doc):
    doc["chunks"]["1"]["start"] = "2"


def _chunks_list(doc):
    doc["chunks"] = [1, 2]


@pytest.mark.parametrize("edit, fragment", [
    (_rekey, "key 'chunks' has a key 'abc': not a chunk number 0 .. 2 of this run"),
    (_big_key, "key 'chunks' has a key '99999"),
    (_stringify, "key 'chunks.1' = 'chunk-000001.parquet': must be an object"),
    (_start_as_string, "key 'chunks.1' = {"),
    (_chunks_list, "key 'chunks' = [1, 2]: must be a JSON object"),
])
def test_malformed_manifest_entries(run_folder, edit, fragment):
    path = run_folder / "manifest.json"
    _edit(path, edit)
    with pytest.raises(MonteCarloError) as info:
        mc.montecarlo("hover-recovery", n=6, chunk_size=2, out_dir=run_folder, resume=True, **FAST)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and fragment in msg and "\n" not in msg and len(msg) < 400, msg


@pytest.mark.parametrize("content, fragment", [
    (b"[1, 2, 3]", "unreadable manifest (a JSON list, not an object)"),
    (b'{"run": \xff\xfe}', "unreadable manifest (not UTF-8 at byte 8)"),
    (b"[" * 100_000 + b"]" * 100_000, "unreadable manifest (JSON nested too deeply)"),
    (b"{" + b" " * 2000 + b"}", "unreadable manifest (2002 bytes, more than 1000)"),
])
def test_unreadable_manifests(run_folder, monkeypatch, content, fragment):
    if "more than" in fragment:  # the real cap is 64 MiB
        monkeypatch.setattr(store, "_MANIFEST_MAX_BYTES", 1000)
    path = run_folder / "manifest.json"
    path.write_bytes(content)
    with pytest.raises(MonteCarloError) as info:
        mc.montecarlo("hover-recovery", n=6, chunk_size=2, out_dir=run_folder, resume=True, **FAST)
    assert str(info.value) == f"{path}: {fragment}; choose another folder"


def test_manifest_that_is_not_a_regular_file(run_folder, tmp_path):
    path = run_folder / "manifest.json"
    path.unlink()
    os.mkfifo(path)  # reading it would wait for a writer forever
    exc = call_bounded(lambda: mc.montecarlo("hover-recovery", n=6, chunk_size=2, out_dir=run_folder, resume=True,
                                             **FAST))
    assert isinstance(exc, MonteCarloError) and str(exc) == f"{path}: unreadable manifest (not a regular file); " \
                                                            "choose another folder"
    path.unlink()
    (tmp_path / "elsewhere.json").write_text("{}")
    path.symlink_to(tmp_path / "elsewhere.json")
    with pytest.raises(MonteCarloError, match="not a regular file"):
        mc.montecarlo("hover-recovery", n=6, chunk_size=2, out_dir=run_folder, resume=True, **FAST)


def test_cli_malformed_manifest_is_one_line(capsys, run_folder):
    _edit(run_folder / "manifest.json", _rekey)
    code, _, err = run_cli(capsys, *CLI[:3], "6", *CLI[4:], "--chunk-size", "2", "-o", str(run_folder), "--resume")
    assert code == 2 and one_line(err) and "key 'chunks' has a key 'abc'" in err, err


# ============================================================================ 8: no orphaned workers
def _children(pgid: int) -> list[int]:
    """Processes of process group ``pgid`` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":  # pgrp, not a zombie
            out.append(int(d.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_killed_run_leaves_no_worker(tmp_path):
    """SIGKILL the parent of a `--workers 2` run once its workers have written chunks: the workers
    and the resource tracker all exit."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "tiltquad.cli", "montecarlo", "hover-recovery", "--n", "400",
                             "--chunk-size", "4", "--t-final", "0.5", "--engine", "loop", "--no-plots",
                             "--workers", "2", "-o", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    pgid = proc.pid
    try:
        deadline = time.monotonic() + 120
        listed = 0
        while time.monotonic() < deadline and proc.poll() is None and listed < 2:
            try:
                listed = len(json.loads((out / "manifest.json").read_text())["chunks"])
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.05)
        assert proc.poll() is None and listed >= 2, "the run ended before it could be killed"
        assert len([p for p in _children(pgid) if p != proc.pid]) >= 2  # the two workers (and the tracker)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 20
        while _children(pgid) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = _children(pgid)
    finally:
        for p in _children(pgid):  # never leave them running, whatever happened
            os.kill(p, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert left == [], f"still running: {left}"


# ============================================================================ 9: exit status
@pytest.mark.parametrize("tol, require, code", [("10", "1", 0), ("1e-9", "0", 0), ("1e-9", "0.5", 1)])
def test_cli_require(capsys, tmp_path, tol, require, code):
    got, out, err = run_cli(capsys, *CLI, "--success-tol", tol, "--require", require, "-o", str(tmp_path / "run"))
    assert got == code, err
    assert (tmp_path / "run" / "summary.json").is_file()  # the results are written either way
    rate = json.loads((tmp_path / "run" / "summary.json").read_text())["success"]["rate"]
    assert rate == (1.0 if tol == "10" else 0.0)
    below = "tiltquad: success rate 0.0000 is below the required 0.5\n"
    assert (below in err) == (code == 1)


@pytest.mark.parametrize("require", ["1.5", "-0.1", "nan"])
def test_cli_require_out_of_range(capsys, tmp_path, require):
    code, _, err = run_cli(capsys, *CLI, "--require", require, "-o", str(tmp_path / "run"))
    assert code == 2 and one_line(err) and f"--require {float(require)!r}: must be a success rate in [0, 1]" in err
    assert not (tmp_path / "run").exists()


def test_exit_codes_are_documented():
    from click.testing import CliRunner

    text = " ".join(CliRunner().invoke(montecarlo_command, ["--help"]).output.split())
    assert "Exit status: 0 the campaign finished (and met --require); 1 it finished, but its success rate is " \
           "below --require" in text
    assert "2 bad input" in text and "--require RATE" in text


def _lying_parquet(path, groups=3, rows=1000, stated=10):
    """A parquet file whose footer states ``stated`` rows while its ``groups`` row groups hold
    ``rows`` each (the thrift field num_rows of FileMetaData patched: a hostile review's bomb)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pa.schema([("final_position_error_m", pa.float64())])
    with pq.ParquetWriter(path, schema) as w:
        for _ in range(groups):
            w.write_table(pa.table({"final_position_error_m": np.zeros(rows)}), row_group_size=rows)
    b = path.read_bytes()
    flen = int.from_bytes(b[-8:-4], "little")
    footer = b[-8 - flen:-8]

    def varint(n):
        n = (n << 1) ^ (n >> 63)
        out = bytearray()
        while True:
            x, n = n & 0x7F, n >> 7
            out.append(x | 0x80 if n else x)
            if not n:
                return bytes(out)

    old = b"\x16" + varint(groups * rows)
    assert footer.count(old) == 1
    new = footer.replace(old, b"\x16" + varint(stated))
    path.write_bytes(b[:-8 - flen] + new + len(new).to_bytes(4, "little") + b"PAR1")
    assert pq.ParquetFile(path).metadata.num_rows == stated


def test_a_parquet_footer_that_understates_its_rows_is_refused_before_decoding(tmp_path):
    """The report and a resumed campaign decoded what the row groups hold whatever the footer
    said: a 1.2 MB results.parquet stating 1,000 rows of 300 million took 7.7 GB past the 50M
    cell bound. The footer must agree with its row groups (tiltquad._io.parquet_problem)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tiltquad._io import parquet_problem
    from tiltquad.montecarlo.store import _read_checked
    from tiltquad.report._load import _read_results

    p = tmp_path / "results.parquet"
    _lying_parquet(p)
    assert parquet_problem(pq.ParquetFile(p).metadata, 10**6) == "its row groups hold 3000 rows, its footer says 10"
    with pytest.raises(tq.InputError, match="its row groups hold 3000 rows, its footer says 10"):
        _read_results(p, pa, pq)
    ok = tmp_path / "ok.parquet"
    pq.write_table(pa.table({"final_position_error_m": np.zeros(3000)}), ok)
    assert parquet_problem(pq.ParquetFile(ok).metadata, 10**6) == ""
    assert parquet_problem(pq.ParquetFile(ok).metadata, 2999) == "3000 rows x 1 columns, more than 2999 cells"
    assert _read_checked(p, 10**6, ("final_position_error_m",))[2] == "no tiltquad metadata"  # the footer alone says whose it is


def test_links_inside_a_campaign_folder_are_never_followed(tmp_path):
    """A .lock or chunks/ that is a symbolic link made a resumed campaign create a file, or write
    its chunks, outside its folder; a chunk that is a link was read as the chunk. Now refused in
    one line (.lock, chunks/) or recomputed in place of the link (a chunk)."""
    import os

    out = tmp_path / "mc"
    tq.montecarlo("hover-recovery", n=6, chunk_size=3, seed=1, out_dir=out, t_final=0.2, plots=False)
    outside = tmp_path / "outside"
    (out / ".lock").unlink()
    os.symlink(outside, out / ".lock")
    with pytest.raises(MonteCarloError, match=r"\.lock: cannot be opened as the folder's own lock file"):
        tq.montecarlo("hover-recovery", n=6, chunk_size=3, seed=1, out_dir=out, t_final=0.2, plots=False, resume=True)
    assert not outside.exists()
    (out / ".lock").unlink()
    elsewhere = tmp_path / "elsewhere"
    os.rename(out / "chunks", elsewhere)
    os.symlink(elsewhere, out / "chunks")
    with pytest.raises(MonteCarloError, match="chunks: is a symbolic link"):
        tq.montecarlo("hover-recovery", n=6, chunk_size=3, seed=1, out_dir=out, t_final=0.2, plots=False, resume=True)
    (out / "chunks").unlink()
    os.rename(elsewhere, out / "chunks")
    chunk = sorted((out / "chunks").glob("chunk-*.parquet"))[0]
    kept = tmp_path / "kept.parquet"
    os.rename(chunk, kept)
    os.symlink(kept, chunk)
    with pytest.warns(store.MonteCarloWarning, match="not a regular file"):
        tq.montecarlo("hover-recovery", n=6, chunk_size=3, seed=1, out_dir=out, t_final=0.2, plots=False, resume=True)
    assert not chunk.is_symlink() and chunk.is_file()
