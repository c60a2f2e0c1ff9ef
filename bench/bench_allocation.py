"""Allocation within the actuators' limits (issue 14): speed, optimality, closed loop.

1. ``timing``: one ``wls`` allocation (``tq.allocate`` with ``u_now`` and ``dt``), p50 and p99, µs;
   also with ``backend="c"``.
2. ``excess``: random demands at random current inputs (half outside what the actuators reach in
   one ``dt``): every method's excess of the priority-weighted wrench error over the best, where
   the best is the offline multi-start ``scipy.optimize.least_squares`` optimum (on a subsample:
   ``--n-best``; the bounds and the wls-vs-baseline comparisons run on all ``--n`` demands).
3. ``c``: the C twin (:mod:`tiltquad.compiled.c_alloc`) on the same ``--n`` demands: the time of
   each allocation measured in C (p50, p99, ns), and its agreement with Python on a subsample.
4. ``scenarios``: ``dash`` and ``pitch-step`` flown with each allocator under both fidelities
   (:func:`tiltquad.sim.allocation_compare.compare_allocators`: RK4 at 1 kHz, controller at
   500 Hz; under "full" every allocator adds the current tilt reaction, and ``wls`` is flown once more
   planning the reaction of its own tilt step, ``planned``; peak and RMS errors, time clipped and at the rate limit, verdicts against the 30 %
   target); also written as ``out/bench/allocation_comparison.json`` (the report section reads it).

Usage: ``python bench/bench_allocation.py [--n 100000] [--n-best 2000] [--part timing,excess,c,scenarios]``;
all parts write ``out/bench/allocation.json``, fewer ``out/bench/allocation-<parts>.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import time

import numpy as np

from tiltquad.control import allocators as A
from tiltquad.control.allocation import allocate
from tiltquad.params import VehicleParams
from tiltquad.actuators import Actuators
from tiltquad.sim.allocation_compare import compare_allocators, fly_allocation, write_comparison
from tiltquad._io import atomic_write_text  # temporary file + rename

from _timing import choice_list, kv_table, positive_int

P = VehicleParams.default()
TS = 0.02
ACT = Actuators.realistic(P, tau_servo=TS)
METHODS = ("wls", "pinv-clip", "sequential-desaturation")
DT = 0.002
PARTS = ("timing", "excess", "c", "scenarios")


def cases(n: int, seed: int = 14):
    """``(u_now, w_des, box)`` per demand: reachable in DT for even k, anywhere for odd k."""
    rng = np.random.default_rng(seed)
    V, Tm = A.wrench_matrix(P), P.kp * P.omega_max ** 2
    lo, hi = A.reach_box(np.zeros(8), P, None, ACT)
    for k in range(n):
        u_now = A.inputs_of(rng.uniform(lo, hi), P)
        box = A.reach_box(u_now, P, DT, ACT)
        target = rng.uniform(*box) if k % 2 == 0 else rng.uniform(lo, hi)
        yield u_now, A.wrench_map(target, V, Tm, jacobian=False)[0], box


def timing(n: int, backend: str = "python") -> dict:
    """Wall and CPU (this thread) time of one call; the CPU time is the one that does not count
    the other processes sharing the machine. ``backend="c"``: ``allocate(..., backend="c")``
    (the solver in C, the checks and the :class:`Allocation` in Python)."""
    wall, cpu, its = [], [], []
    allocate([0.0, 0.0, P.m * P.g], [0.0, 0.0, 0.0], P, u_now=np.zeros(8), dt=DT, backend=backend)  # load
    for u_now, w, _ in cases(n, seed=1):
        t0, c0 = time.perf_counter(), time.thread_time()
        a = allocate(w[:3], w[3:], P, u_now=u_now, dt=DT, backend=backend)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
        its.append(a.iterations)
    wall, cpu = np.array(wall) * 1e6, np.array(cpu) * 1e6
    return {"n": n, "wall_p50_us": float(np.percentile(wall, 50)), "wall_p99_us": float(np.percentile(wall, 99)),
            "cpu_p50_us": float(np.percentile(cpu, 50)), "cpu_p99_us": float(np.percentile(cpu, 99)),
            "linearisations": np.bincount(its).tolist()}


def excess(n: int, n_best: int) -> dict:
    errs = {m: [] for m in METHODS}
    violations = {m: 0 for m in METHODS}
    best = []
    for k, (u_now, w, box) in enumerate(cases(n)):
        for m in METHODS:
            a = allocate(w[:3], w[3:], P, u_now=u_now, dt=DT, method=m)
            y = A.y_of(a.u, P)
            violations[m] += bool(np.any(y < box[0] - 1e-15) or np.any(y > box[1] + 1e-15))
            errs[m].append(A.weighted_error(a.u, w, P))
        if k < n_best:
            b, _ = A.best_achievable(w, u_now, P, DT, act=ACT, n_random=4, seed=k)
            best.append(min(b, *(errs[m][-1] for m in METHODS)))
    e = {m: np.array(v) for m, v in errs.items()}
    best = np.array(best)
    out = {"n": n, "n_best": n_best, "bound_violations": violations,
           "wls_worse_than_pinv_clip": int(np.sum(e["wls"] > e["pinv-clip"] + 1e-9)),
           "wls_worse_than_sequential_desaturation": int(np.sum(e["wls"] > e["sequential-desaturation"] + 1e-9))}
    for m in METHODS:
        x = e[m][:n_best] - best  # absolute excess over the best (weighted units)
        rel = x / np.maximum(best, 1e-12)
        out[m] = {"within_1pct_frac": float(np.mean(e[m][:n_best] <= 1.01 * best + 1e-9)),
                  "excess_p50": float(np.percentile(x, 50)), "excess_p90": float(np.percentile(x, 90)),
                  "excess_p99": float(np.percentile(x, 99)), "excess_max": float(x.max()),
                  "rel_excess_p99_saturated": float(np.percentile(rel[best > 1e-6], 99)) if np.any(best > 1e-6) else 0.0}
    return out


def c_twin(n: int, n_check: int = 2000) -> dict:
    """The C allocator: per-allocation time in C over ``n`` demands, and Python == C on ``n_check``."""
    from tiltquad.compiled import c_alloc

    cs = list(cases(n, seed=2))
    U, W = np.array([c[0] for c in cs]), np.array([c[1] for c in cs])
    prm = c_alloc.pack_params(P, ACT)
    c_alloc.wls_batch(W[:100], U[:100], prm, DT)  # load (and compile on first use) before timing
    u, w, its, conv, ns = c_alloc.wls_batch(W, U, prm, DT, timed=True)
    t0 = time.perf_counter()
    c_alloc.wls_batch(W, U, prm, DT)
    per_s = n / (time.perf_counter() - t0)
    dy, de = [], []
    for i in range(min(n_check, n)):
        lo, hi = A.reach_box(U[i], P, DT, ACT)
        y, *_ = A.solve(A.Method.WLS, W[i], A.y_of(U[i], P), lo, hi, P, A.Priority.WEIGHTED, 8)
        dy.append(float(np.max(np.abs(A.y_of(u[i], P) - y))))
        e = A.weighted_error(A.inputs_of(y, P), W[i], P)
        de.append((abs(A.weighted_error(u[i], W[i], P) - e), e))
    dy = np.array(dy)
    return {"n": n, "ns_p50": float(np.percentile(ns, 50)), "ns_p99": float(np.percentile(ns, 99)),
            "ns_max": float(ns.max()), "allocations_per_s_one_thread": per_s,
            "n_check": len(dy), "y_within_1e-12_frac": float(np.mean(dy <= 1e-12)), "y_diff_max": float(dy.max()),
            "weighted_error_diff_max_met": max([d for d, e in de if e < 1e-9], default=0.0),
            "weighted_error_rel_diff_max_saturated": max([d / e for d, e in de if e >= 1e-9], default=0.0), "linearisations": np.bincount(its).tolist()}


def scenarios() -> dict:
    """:func:`tiltquad.sim.allocation_compare.compare_allocators`: both scenarios, both fidelities,
    every allocator adding the current tilt reaction on the full model (``reaction_compensation=True``)."""
    return compare_allocators(P, reaction_compensation=True)


def planned() -> list[dict]:
    """The full-model flights of ``wls`` planning its own tilt reaction (``"planned"``), to set
    beside the ``wls`` rows of :func:`scenarios` (``True``: the current reaction added)."""
    return [fly_allocation(s, "wls", P, fidelity="full", reaction_compensation="planned")
            for s in ("dash", "pitch-step")]


def table(doc: dict) -> str:
    head = ("| scenario | fidelity | allocator | actuators | peak pos (m) | RMS pos (m) | peak att (deg) | RMS att (deg) "
            "| clipped | rate-limited | commands in limits | actual in limits | reaction | status |")
    lines = [head, "|" + " --- |" * 14]
    for r in doc["rows"]:
        lines.append(f"| {r['scenario']} | {r['fidelity']} | {r['allocator']} | {r['actuators']} | {r['peak_pos_m']:.3f} | "
                     f"{r['rms_pos_m']:.3f} | {r['peak_att_deg']:.2f} | {r['rms_att_deg']:.2f} | {r['clipped_frac']:.3f} | "
                     f"{r['rate_limited_frac']:.3f} | {r['commands_within_limits']} | {r['within_limits']} "
                     f"({r['tilt_overshoot_mrad']:.1f} mrad over) | {r.get('reaction_compensation')} | {r['status']} |")
    if not doc["targets"]:
        return "\n".join(lines)
    lines += ["", "| scenario | fidelity | wls peak att | floor | vs exact | verdict | vs seq-desat | verdict |", "|" + " --- |" * 8]
    pct = lambda v: "—" if v is None else f"{100 * v:.0f} %"
    for t in doc["targets"]:
        lines.append(f"| {t['scenario']} | {t['fidelity']} | {t['wls_peak_att_deg']:.2f} | {t['floor_peak_att_deg']:.2f} | "
                     f"{pct(t['reduction_vs_exact'])} | {t['verdict_vs_exact']} | "
                     f"{pct(t['reduction_vs_sequential-desaturation'])} | {t['verdict_vs_sequential-desaturation']} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=positive_int, default=100_000)
    ap.add_argument("--n-best", type=positive_int, default=2000)
    ap.add_argument("--part", type=choice_list(*PARTS), default=",".join(PARTS))
    args = ap.parse_args()
    parts = args.part
    result: dict = {"n": args.n, "n_best": args.n_best}
    if "timing" in parts:
        result["timing"] = timing(min(args.n, 20000))
        result["timing_c_backend"] = timing(min(args.n, 20000), backend="c")
        print(kv_table("one wls allocation (tq.allocate), µs", {"python": result["timing"],
                                                                "backend c": result["timing_c_backend"]}))
    if "excess" in parts:
        result["excess"] = excess(args.n, args.n_best)
        print(kv_table("excess of the priority-weighted wrench error over the best", result["excess"]))
    if "c" in parts:
        result["c"] = c_twin(args.n)
        print(kv_table("the C twin", result["c"]))
    if "scenarios" in parts:
        result["scenarios"] = scenarios()
        print(table(result["scenarios"]))
        write_comparison(result["scenarios"], Path("out/bench"))
        result["planned"] = planned()
        print(table({"rows": result["planned"], "targets": []}))
    # a partial run has its own file: the full run's results are never replaced by fewer, or mixed
    name = "allocation.json" if set(parts) == set(PARTS) else f"allocation-{'-'.join(sorted(set(parts)))}.json"
    out = Path("out/bench")
    atomic_write_text(out / name, json.dumps(result, indent=1, default=str))
    print(f"wrote {out / name}")


if __name__ == "__main__":
    main()
