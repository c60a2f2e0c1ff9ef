"""Single calls: ``tq.dynamics`` on one point, and the wall time of ``tiltquad simulate SCENARIO``.

``tq.dynamics(x, u, params)`` for one point (float64 arrays (12,), (8,), optionally wind (3,)) goes
to the scalar twin (``tiltquad._scalar``); the same point as a (1, 12) batch goes through the
numpy path. Both are timed with :mod:`timeit` (median of ``--repeat`` runs of ``--number`` calls),
and a batch of 1000 points per point for comparison.

``tiltquad simulate SCENARIO`` is run ``--cli-repeat`` times in a fresh interpreter (``python -m
tiltquad.cli``, into a temporary folder), with its PNG plots and with ``--no-plots``; reported are
the median wall time, the CPU time (user + sys) of the command with the process that draws the
figures (:class:`tiltquad.report.static.PlotWorker`, whose forked children draw two shares at
once), and that of the command's own process alone (it flies, writes the files and waits; it
never imports matplotlib). With plots the total CPU over the two cores is the floor of the wall
time: the figures cost matplotlib 2.0-2.4 CPU-s. On a loaded machine the CPU times are the better
figures (the load average is printed next to them). Prints a table and writes
out/bench/single.json.

    python bench/bench_single.py [--scenario hover-recovery] [--number 2000] [--repeat 15] [--cli-repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np
from tiltquad._io import atomic_write_text  # temporary file + rename

from _timing import positive_int

OUT = Path("out/bench")


def dynamics_times(number: int, repeat: int) -> dict[str, float]:
    """Median seconds per call of ``tq.dynamics`` on one point, by path."""
    import tiltquad as tq

    P = tq.VehicleParams.default()
    op = tq.hover(P)
    rng = np.random.default_rng(0)
    x = op.x + rng.normal(0.0, 0.05, 12)
    u = op.u + rng.normal(0.0, 5.0, 8) * np.r_[[1.0] * 4, [0.01] * 4]
    w = np.array([1.0, -2.0, 0.5])
    X, U = np.tile(x, (1000, 1)), np.tile(u, (1000, 1))
    assert np.array_equal(tq.dynamics(x, u, P), tq.dynamics(x[None], u[None], P)[0])  # bitwise, as tested

    def per_call(f, n=number) -> float:
        return statistics.median(timeit.repeat(f, number=n, repeat=repeat)) / n

    return {
        "single point (scalar twin)": per_call(lambda: tq.dynamics(x, u, P)),
        "single point, wind (scalar twin)": per_call(lambda: tq.dynamics(x, u, P, wind=w)),
        "single point as a (1, 12) batch (numpy path)": per_call(lambda: tq.dynamics(x[None], u[None], P),
                                                                 max(number // 20, 10)),
        "batch of 1000, per point (numpy path)": per_call(lambda: tq.dynamics(X, U, P), max(number // 200, 5)) / 1000,
    }


# `python -m tiltquad.cli ARGS` that prints its own process's CPU seconds (not its children's) last on stderr
_CLI = ("import resource, runpy, sys\n"
        "sys.argv = ['tiltquad'] + sys.argv[1:]\n"
        "try:\n    runpy.run_module('tiltquad.cli', run_name='__main__')\n"
        "finally:\n    r = resource.getrusage(resource.RUSAGE_SELF)\n"
        "    sys.stderr.write(f'\\nTQ_SELF_CPU {r.ru_utime + r.ru_stime!r}\\n')\n")


def cli_times(scenario: str, repeat: int) -> dict[str, dict[str, float]]:
    """Median wall, total CPU and own-process CPU seconds of ``tiltquad simulate SCENARIO`` with
    and without plots."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="tq-bench-single-") as tmp:
        for label, extra in (("with plots", []), ("--no-plots", ["--no-plots"])):
            walls, cpus, own = [], [], []
            for k in range(repeat):
                cmd = [sys.executable, "-c", _CLI, "simulate", scenario, "-o", str(Path(tmp) / f"run{k}"), "--force",
                       *extra]
                r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                t0 = time.perf_counter()
                p = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                walls.append(time.perf_counter() - t0)
                r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                if p.returncode != 0:
                    sys.exit(f"{' '.join(cmd[3:])} failed ({p.returncode}):\n{p.stderr[-2000:]}")
                cpus.append((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
                own.append(float(p.stderr.rsplit("TQ_SELF_CPU", 1)[1]))
            out[label] = {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus),
                          "own_cpu_s": statistics.median(own), "wall_all_s": walls, "cpu_all_s": cpus,
                          "own_cpu_all_s": own}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="hover-recovery")
    ap.add_argument("--number", type=positive_int, default=2000, help="calls per timeit run of the single point")
    ap.add_argument("--repeat", type=positive_int, default=15, help="timeit runs (the median is reported)")
    ap.add_argument("--cli-repeat", type=positive_int, default=3, help="runs of the CLI per variant (the median is reported)")
    a = ap.parse_args()

    dyn = dynamics_times(a.number, a.repeat)
    cli = cli_times(a.scenario, a.cli_repeat)
    load = os.getloadavg()
    print(f"\n{'tq.dynamics, one point':<48} {'us/call':>10}")
    for name, s in dyn.items():
        print(f"{name:<48} {s * 1e6:>10.2f}")
    print(f"\n{'tiltquad simulate ' + a.scenario:<36} {'wall [s]':>10} {'cpu [s]':>10} {'own process cpu [s]':>20}")
    for name, r in cli.items():
        print(f"{name:<36} {r['wall_s']:>10.2f} {r['cpu_s']:>10.2f} {r['own_cpu_s']:>20.2f}")
    print(f"(load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs; cpu = user + sys of "
          "the command and its figure processes; own process = the command's, which flies and writes the files)")

    result = {"dynamics_us": {k: v * 1e6 for k, v in dyn.items()}, "simulate_cli": cli, "scenario": a.scenario,
              "number": a.number, "repeat": a.repeat, "cli_repeat": a.cli_repeat, "load_average": load,
              "cpus": os.cpu_count()}
    atomic_write_text(OUT / "single.json", json.dumps(result, indent=2))
    print(f"wrote {OUT / 'single.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
