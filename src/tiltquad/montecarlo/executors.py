"""Where the chunks of a campaign fly: local worker processes or a Dask cluster.

Scale-out
    ``workers=W`` runs chunks in ``W`` local processes (``spawn`` context: the compiled kernel's
    OpenMP runtime is not fork-safe), each batch call using ``cpu_count // W`` threads;
    ``scheduler=ADDRESS`` (or a ``distributed.Client``) submits them to a Dask cluster. Workers
    return each chunk as Parquet bytes and the parent writes it, so workers need no shared
    filesystem; the parent holds the per-sample table only (O(n) small rows), each chunk's
    flights only O(chunk) memory. Chunks are handed out lazily, at most two per worker (per Dask
    thread, at least 8) in flight. A local worker exits as soon as its parent is gone (a thread
    watches it), so a run killed with SIGKILL leaves no process behind. A scheduler address
    (``tcp://HOST:PORT``, ``tls://...``, ``inproc://...``) must answer as a Dask scheduler within
    :data:`CONNECT_TIMEOUT_S` (5 s): a refused port, silence or another service is a one-line
    :class:`MonteCarloError`.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import itertools
import logging
import multiprocessing
import os
import signal
import socket
import struct
import threading
import time
from typing import Any

from ..errors import InputError, MonteCarloError, shown
from .campaign import Task, run_chunk

__all__ = ["spawn_pool", "run_processes", "run_dask", "scheduler_address", "connect", "CONNECT_TIMEOUT_S"]

#: Seconds to reach a Dask scheduler (TCP connect, its greeting, then the client's handshake).
CONNECT_TIMEOUT_S = 5.0


def _worker_init(parent: int) -> None:
    """Initializer of every local worker process.

    The parent handles Ctrl-C and stops the workers, so they ignore SIGINT (no tracebacks of their
    own). A thread watches the parent: once it has gone (killed with SIGKILL, say, so that it
    could not stop them) the worker is re-parented and exits at once, so a killed run leaves no
    worker running; the resource tracker exits when the last of them has closed its pipe."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(1)

    threading.Thread(target=watch, name="tiltquad-parent-watch", daemon=True).start()


@contextlib.contextmanager
def spawn_pool(workers: int):
    """A ``ProcessPoolExecutor`` of ``workers`` spawned local processes (:func:`_worker_init`);
    on any exception, Ctrl-C included, the pending tasks are cancelled and the workers terminated
    before it propagates (a running task would otherwise finish before the interpreter exits)."""
    ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                initializer=_worker_init, initargs=(os.getpid(),))
    try:
        yield ex
    except BaseException:
        procs = list((getattr(ex, "_processes", None) or {}).values())  # shutdown forgets them
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()
        raise
    ex.shutdown(wait=True)


def run_processes(tasks, workers: int, accept) -> None:
    """Run the ``Task`` iterable on ``workers`` local processes, at most two chunks per worker
    in flight; ``accept(chunk, bytes)`` each result as it comes."""
    tasks = iter(tasks)
    pending: set[cf.Future] = set()
    with spawn_pool(workers) as ex:
        def fill() -> None:
            for t in itertools.islice(tasks, max(0, 2 * workers - len(pending))):
                pending.add(ex.submit(run_chunk, t))

        fill()
        while pending:
            finished, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for f in finished:
                try:
                    c, data, _ = f.result()
                except cf.process.BrokenProcessPool:
                    raise MonteCarloError("a worker process died (killed, out of memory, or a script that starts "
                                          "workers without an `if __name__ == \"__main__\":` guard); the chunks "
                                          "written so far are kept: resume to continue") from None
                accept(c, data)
            fill()


def scheduler_address(scheduler: Any) -> str | None:
    """Check a scheduler argument without any network traffic: a ``distributed.Client`` (returns
    ``None``) or an address ``tcp://HOST:PORT``, ``tls://HOST:PORT``, ``HOST:PORT`` or
    ``inproc://...`` (returned)."""
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - depends on the installation
        raise InputError("scheduler needs Dask distributed (pip install 'dask[distributed]')") from None
    if isinstance(scheduler, Client):
        return None
    if not isinstance(scheduler, str):
        raise InputError(f"scheduler = {shown(scheduler)}: must be an address like 'tcp://HOST:8786' or a "
                         "distributed.Client")
    from distributed.comm.addressing import parse_address, parse_host_port

    why = ""
    if not scheduler.strip():
        why = "empty"
    elif len(scheduler) > 300 or not scheduler.isprintable():
        why = "not an address"
    else:
        try:
            scheme, loc = parse_address(scheduler)
            if scheme not in ("tcp", "tls", "inproc"):
                why = f"scheme {shown(scheme)} is not a Dask scheme"
            elif scheme != "inproc":  # inproc: a cluster in this process (no network)
                host, port = parse_host_port(loc)
                if not host or not isinstance(port, int) or not 0 < port < 65536:
                    why = "no host or a port outside 1..65535"
        except (ValueError, TypeError) as exc:
            why = str(exc).splitlines()[0][:80] if str(exc) else "not an address"
    if why:
        raise InputError(f"scheduler = {shown(scheduler)}: {why}; give an address like tcp://HOST:8786")
    return scheduler


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        part = sock.recv(min(n - len(buf), 1 << 16))
        if not part:
            raise ConnectionError("closed the connection")
        buf += part
    return bytes(buf)


def _probe(address: str) -> None:
    """Reach the scheduler at ``address`` within :data:`CONNECT_TIMEOUT_S` and, for ``tcp``, read
    its greeting: a Dask server speaks first, with a small framed handshake message (a byte count,
    a frame count and the frame lengths, all uint64). Anything else is not a Dask scheduler, and is
    refused here, before Dask would trust a length it reads (a garbage length is an allocation of
    up to 16 EiB)."""
    from distributed.comm.addressing import parse_address, parse_host_port

    scheme, loc = parse_address(address)
    if scheme == "inproc":
        return
    host, port = parse_host_port(loc)
    try:
        sock = socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S)
    except OSError as exc:
        raise MonteCarloError(f"scheduler {shown(address)}: cannot connect ({exc.strerror or type(exc).__name__})") from None
    with sock:
        if scheme != "tcp":
            return
        try:
            (nbytes,) = struct.unpack("Q", _recv_exact(sock, 8))
            ok = 16 <= nbytes <= 1 << 20
            if ok:
                body = _recv_exact(sock, nbytes)
                (n_frames,) = struct.unpack_from("Q", body)
                ok = 1 <= n_frames <= 64 and 8 * (1 + n_frames) <= nbytes
                ok = ok and sum(struct.unpack_from(f"{n_frames}Q", body, 8)) <= 1 << 20
        except socket.timeout:
            raise MonteCarloError(f"scheduler {shown(address)}: no greeting within {CONNECT_TIMEOUT_S:g} s; "
                                  "not a Dask scheduler") from None
        except OSError as exc:
            raise MonteCarloError(f"scheduler {shown(address)}: {exc.strerror or exc} before its greeting; "
                                  "not a Dask scheduler") from None
        if not ok:
            raise MonteCarloError(f"scheduler {shown(address)}: answers, but not as a Dask scheduler does")


@contextlib.contextmanager
def connect(scheduler: Any, address: str | None):
    """The client of ``scheduler`` (a client given is used as is; an address is probed, then
    connected with :data:`CONNECT_TIMEOUT_S` and closed at the end)."""
    if address is None:
        yield scheduler
        return
    from distributed import Client

    _probe(address)
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL + 1)  # a garbled reply is logged with a traceback: the error below says it
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except Exception as exc:  # the network: OSError, TimeoutError, CommClosedError, a garbled reply...
        text = str(exc).splitlines()[0][:80] if str(exc) else ""
        raise MonteCarloError(f"scheduler {shown(address)}: cannot connect ({type(exc).__name__}"
                              + (f": {text}" if text else "") + ")") from None
    finally:
        log.setLevel(level)
    try:
        yield client
    finally:
        client.close()


def run_dask(tasks, client, accept) -> None:
    """Run the ``Task`` iterable on a Dask cluster, at most two chunks per worker thread (at least
    8) in flight; ``accept(chunk, bytes)`` each result as it comes."""
    from distributed import as_completed

    tasks = iter(tasks)
    try:
        window = max(8, 2 * sum(client.nthreads().values()))
    except Exception:  # an old or unusual scheduler: a fixed window
        window = 8
    live: set = set()

    def submit(t: Task) -> None:
        f = client.submit(run_chunk, t, pure=False)
        live.add(f)
        queue.add(f)

    queue = as_completed(with_results=True)
    try:
        for t in itertools.islice(tasks, window):
            submit(t)
        for f, (c, data, _) in queue:
            live.discard(f)
            accept(c, data)
            f.release()
            t = next(tasks, None)
            if t is not None:
                submit(t)
    except BaseException:
        client.cancel(list(live))
        raise
