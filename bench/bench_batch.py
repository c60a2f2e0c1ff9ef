"""Benchmark: the batched closed-loop simulator (tiltquad.sim.batch.simulate_batch).

Prints a table and writes JSON (default out/bench/batch.json). Not part of `make test`.

Measured, in one run:
* closed-loop vehicle-steps/s of ``simulate_batch`` at N = 1, 1e3, 1e4, 1e5, 1e6: dt = 1 ms, RK4,
  realistic actuators (rotor lag, servo rate limit, saturation), the default reduced-layout LQR designed for
  and run at **1 kHz** (a controller update every step: the harder case; the scenarios' 500 Hz is
  also given at N = 1e5), random initial states around hover, still air; per-vehicle metrics
  reduced on the fly, no trajectories. Each size runs a flight long enough for ~1e7-1e8
  vehicle-steps (N = 1e6: 0.2 s) and the best of a few repeats is kept. Wall-clock rates and
  rates per CPU-second (``time.process_time``, all threads): on a shared machine another process's
  load lowers the first but not the second;
* the compile time separately: cold (SymPy generation + gcc into an empty cache, in a fresh
  process) and cached (a fresh process importing tiltquad and loading the library);
* the full-pose closed loop (issue 15) at N = 1e5: ``pose-circle`` with the scheduled LQI
  (``TrackingController``, gains and yaw rotation tabulated per controller update, 500 Hz) on
  vehicles started around the trajectory (+-5 cm), beside the hover LQR at 500 Hz of the same run
  (target >= 5M vehicle-steps/s on 2 cores); the reference sampling and the gain table are
  memoised by a first short call and not timed;
* fidelity "full" (24 states, second-order servos, reaction torques) at N = 1e5 beside the
  quasi-static figure of the same run (target >= 15M vehicle-steps/s);
* the allocation controller (``AllocationController(allocator="wls")``, issue 14) at 500 Hz,
  N = 1e4 and 1e5, beside the hover LQR at 500 Hz on the same initial states, the random ones
  above and near hover (ratio; target >= 5M vehicle-steps/s where the LQR makes ~28M);
* one vehicle, 10 s at 1 kHz: ``simulate_batch(N=1)`` (after compilation, the whole call) and
  ``tq.simulate`` (the pure-Python reference simulator);
* the fraction of the FP64 peak (166 GFLOP/s: 2 cores x 8 lanes x 2 FMA units x 2 flops x
  2.6 GHz), with flops per closed-loop step counted in the generated code: ``sympy.count_ops`` of
  codegen's common-subexpression output (additions, subtractions, multiplications, divisions,
  negations; each sin+cos pair counted as the 41 flops of the inline implementation), times 4
  right-hand-side evaluations of the 20-state system (the input part recomputed at every stage,
  the actuator rates 2 flops each), plus the RK4 combinations of 20 states, the controller update
  per step and the per-sample metrics (counted by hand from sim/_batch_c.py).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import tiltquad as tq
from tiltquad._io import atomic_write_text
from tiltquad.compiled import c_model
from tiltquad.compiled.kernel import Backend
from tiltquad.sim import batch
from tiltquad.sim.scenarios import make_controller

PEAK_FLOPS = 166e9
TRIG_PAIR_FLOPS = 41
SIZES = (1, 1_000, 10_000, 100_000, 1_000_000)
# flight duration per size (s at dt = 1 ms) and repeats: ~1e7..1e8 vehicle-steps each
PLAN = {1: (10.0, 20), 1_000: (10.0, 3), 10_000: (2.0, 3), 100_000: (1.0, 3), 1_000_000: (0.2, 2)}


def flops_per_step(m: int, n_int: int = 0) -> dict:
    """Flops of one closed-loop step (realistic actuators, controller every ``m`` steps)."""
    fr = c_model.c_fragments()

    def arith(ops):
        return sum(ops.get(k, 0) for k in ("ADD", "SUB", "MUL", "DIV", "NEG", "ABS", "POW"))

    core = arith(fr.ops_core) + TRIG_PAIR_FLOPS * fr.ops_core.get("SIN", 0)
    pre = arith(fr.ops_pre) + TRIG_PAIR_FLOPS * fr.ops_pre.get("SIN", 0)
    rates = 8 * 2                              # (c - a) * (1/tau), clipped / selected
    rhs = core + pre + rates
    combine = 20 * (3 * 2 + 7)                 # three y + h k, one y + h6 (((k1 + 2k2) + 2k3) + k4)
    ncol = 12 + n_int
    control = 12 + 3 * 4 + 8 * ncol * 2 + 8 + n_int * 2 + 8 * 3   # error, wrap, K [e; z], ref.u -, z, saturation
    sample = 3 * 3 + 1 + 4 * 2 + 4 * 3 + 4 + 10 + 8               # |p - p_ref|, maxima, thrust trapezoid, sums
    per_step = 4 * rhs + combine + control / m + sample
    return {"core": core, "pre": pre, "rates": rates, "rk4_combine": combine, "control_update": control,
            "sample": sample, "per_step": per_step, "core_ops": fr.ops_core, "pre_ops": fr.ops_pre}


def problem(n: int, rng):
    x = np.zeros((n, 12))
    x[:, 0:3] = rng.uniform(-0.3, 0.3, (n, 3))
    x[:, 3:6] = rng.uniform(-0.2, 0.2, (n, 3))
    x[:, 6:9] = rng.uniform(-0.5, 0.5, (n, 3))
    x[:, 9:12] = rng.uniform(-1.0, 1.0, (n, 3))
    return x


def timed(fn):
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def rate(P, ctrl, n: int, t_final: float, repeat: int, rng, cdt: float, fidelity: str = "quasi-static",
         x0=None) -> dict:
    x0 = problem(n, rng) if x0 is None else x0
    best = None
    for _ in range(repeat):
        wall, cpu, res = timed(lambda: batch.simulate_batch(P, ctrl, x0=x0, t_final=t_final, dt=1e-3,
                                                            controller_dt=cdt, actuators="realistic",
                                                            fidelity=fidelity))
        steps = res.vehicle_steps
        r = {"n": n, "t_final_s": t_final, "vehicle_steps": steps, "wall_s": wall, "cpu_s": cpu,
             "kernel_wall_s": res.wall_seconds, "vehicle_steps_per_s": steps / wall,
             "vehicle_steps_per_cpu_s": steps / cpu, "completed": int(res.completed.sum()),
             "controller_hz": 1.0 / cdt, "fidelity": fidelity}
        if best is None or r["vehicle_steps_per_s"] > best["vehicle_steps_per_s"]:
            best = r
    return best


def pose_rate(P, n: int, t_final: float, repeat: int, rng) -> dict:
    """pose-circle, scheduled LQI at 500 Hz, N vehicles around the trajectory's start (best of ``repeat``)."""
    pb = batch.pose_batch("pose-circle", P, integral=("xE", "yE", "zE"))
    pb.run(P, t_final=t_final)  # samples the reference and tabulates the gains (memoised), untimed
    x0 = np.tile(pb.x0, (n, 1))
    x0[:, 9:12] += rng.uniform(-0.05, 0.05, (n, 3))
    best = None
    for _ in range(repeat):
        wall, cpu, res = timed(lambda: pb.run(P, x0=x0, t_final=t_final))
        steps = res.vehicle_steps
        r = {"n": n, "t_final_s": t_final, "vehicle_steps": steps, "wall_s": wall, "cpu_s": cpu,
             "vehicle_steps_per_s": steps / wall, "vehicle_steps_per_cpu_s": steps / cpu,
             "completed": int(res.completed.sum()), "controller_hz": 1.0 / pb.controller_dt,
             "median_rms_position_error_m": float(np.median(res.rms_position_error))}
        if best is None or r["vehicle_steps_per_s"] > best["vehicle_steps_per_s"]:
            best = r
    return best


def alloc_rates(P, rng, sizes=(10_000, 100_000), quick: bool = False) -> list[dict]:
    """The allocation controller (``wls``, issue 14) at 500 Hz beside the hover LQR at 500 Hz, per
    size and initial-state set, in the same run and on the same initial states: vehicle-steps/s of
    each and their ratio (the issue's target: >= 5M/s where the LQR makes ~28M/s, a ratio >= 0.18).
    States: ``random`` (:func:`problem`, the LQR rows' states: +-1 m, +-0.2 rad, +-0.5 m/s, about a
    third of the allocations saturated) and ``near-hover`` (+-5 cm in position only). Flights of
    0.2 s (N = 1e4) and 0.05 s (N = 1e5): the allocation step is scalar C (~2-9 us an update)."""
    ca = tq.AllocationController(P, allocator="wls")
    cl = make_controller("lqr", P, dt=2e-3)
    hx = tq.hover(P).x
    out = []
    for n in sizes:
        t_final = 0.2 if n <= 10_000 else 0.05
        for states in ("random", "near-hover"):
            if states == "random":
                x0 = problem(n, rng)
            else:
                x0 = np.tile(hx, (n, 1))
                x0[:, 9:12] += rng.uniform(-0.05, 0.05, (n, 3))
            ra = rate(P, ca, n, t_final, 1 if quick else 2, rng, 2e-3, x0=x0)
            rl = rate(P, cl, n, t_final, 1 if quick else 2, rng, 2e-3, x0=x0)
            out.append({"n": n, "states": states, "t_final_s": t_final, "allocation": ra, "lqr": rl,
                        "ratio": ra["vehicle_steps_per_s"] / rl["vehicle_steps_per_s"],
                        "ratio_per_cpu_s": ra["vehicle_steps_per_cpu_s"] / rl["vehicle_steps_per_cpu_s"]})
    return out


def startup() -> dict:
    code = ("import json, time; t = time.perf_counter(); from tiltquad.sim import batch; "
            "k = batch.load_batch_kernel(); "
            "print(json.dumps({'backend': k.backend.value, 'compiled': k.compiled, "
            "'compile_seconds': k.compile_seconds, 'load_seconds': k.load_seconds, "
            "'import_and_load_seconds': time.perf_counter() - t}))")
    out = {}
    with tempfile.TemporaryDirectory(prefix="tq-bench-cache-") as cache:
        env = dict(os.environ, TILTQUAD_CACHE=cache)
        env.pop("TILTQUAD_BACKEND", None)
        for label in ("cold", "cached"):
            t0 = time.perf_counter()
            res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
            d = json.loads(res.stdout)
            d["process_seconds"] = time.perf_counter() - t0
            out[label] = d
    return out


def single_vehicle(P, ctrl) -> dict:
    x0 = problem(1, np.random.default_rng(1))[0]
    kw = dict(x0=x0, t_final=10.0, dt=1e-3, controller_dt=1e-3, actuators="realistic")
    batch.simulate_batch(P, ctrl, **kw)  # warm
    walls = [timed(lambda: batch.simulate_batch(P, ctrl, **kw))[0] for _ in range(20)]
    t0 = time.perf_counter()
    tr = tq.simulate(P, ctrl, **kw)
    sim = time.perf_counter() - t0
    return {"simulate_batch_N1_s": min(walls), "simulate_batch_N1_median_s": float(np.median(walls)),
            "tq_simulate_s": sim, "speedup": sim / min(walls), "status": tr.status.value}


def full_model_rate(n: int = 100_000, repeat: int = 5) -> dict:
    """The "full" fidelity's model alone at N vehicles (issue 13): ``tq_dynamics_full_soa`` (C printed
    from symbolic.rhs_full) against the quasi-static ``tq_dynamics_soa`` of the same build, random
    points, best of ``repeat``. Four evaluations are one RK4 step's model cost, so
    ``evaluations_per_s / 4`` bounds a "full" closed loop's vehicle-steps/s from above (the
    closed loop itself is the "full" row of main)."""
    import ctypes
    import dataclasses as dc

    from tiltquad.compiled import loader, toolchain
    from tiltquad.compiled.c_source import full_dynamics_source
    from tiltquad.state import MODEL_PARAM_NAMES

    extra, lib = full_dynamics_source(), None
    for v in toolchain.variants(None, None):
        try:
            lib = loader.load_variant(dc.replace(v, extra=extra)).lib
            break
        except (RuntimeError, OSError):
            continue
    if lib is None:
        return {"n": n, "error": "the full-fidelity kernel did not build"}
    dp = ctypes.c_void_p
    lib.tq_dynamics_full_soa.argtypes = [ctypes.c_long] + [dp] * 7 + [ctypes.c_int]
    rng = np.random.default_rng(1)
    P = tq.VehicleParams.default()
    x = np.ascontiguousarray(rng.normal(size=(12, n)) * 0.3)
    u = np.ascontiguousarray(np.r_[np.outer([1, -1, 1, -1], 440 + 50 * rng.random(n)), 0.3 * rng.normal(size=(4, n))])
    ur = np.ascontiguousarray(rng.normal(size=(8, n)) * 100.0)
    aa = np.ascontiguousarray(rng.normal(size=(4, n)) * 100.0)
    prm = np.ascontiguousarray(np.tile([getattr(P, k) for k in MODEL_PARAM_NAMES] + [P.JM_t], (n, 1)).T)
    out = np.empty((12, n))
    best_full = best_qs = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        lib.tq_dynamics_full_soa(n, x.ctypes.data, u.ctypes.data, ur.ctypes.data, aa.ctypes.data,
                                 prm.ctypes.data, None, out.ctypes.data, 0)
        best_full = min(best_full, time.perf_counter() - t0)
        t0 = time.perf_counter()
        lib.tq_dynamics_soa(n, x.ctypes.data, u.ctypes.data, prm.ctypes.data, None, out.ctypes.data, 0)
        best_qs = min(best_qs, time.perf_counter() - t0)
    return {"n": n, "full_evaluations_per_s": n / best_full, "quasi_static_evaluations_per_s": n / best_qs,
            "full_rk4_step_bound_per_s": n / best_full / 4}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="out/bench/batch.json")
    ap.add_argument("--quick", action="store_true", help="sizes up to 1e5, fewer repeats (a smoke run)")
    args = ap.parse_args()
    t_start = time.perf_counter()
    start = startup()
    loaded = batch.load_batch_kernel()
    if loaded.backend is not Backend.C:
        sys.exit(f"the batched C kernel is not available here: {loaded.reason}")
    P = tq.VehicleParams.default()
    ctrl = make_controller("lqr", P, dt=1e-3)
    ctrl500 = make_controller("lqr", P, dt=2e-3)
    rng = np.random.default_rng(0)
    sizes = SIZES[:-1] if args.quick else SIZES
    rows = []
    for n in sizes:
        t_final, repeat = PLAN[n]
        rows.append(rate(P, ctrl, n, t_final, 1 if args.quick else repeat, rng, 1e-3))
    r500 = rate(P, ctrl500, 100_000, 1.0, 1 if args.quick else 3, rng, 2e-3)
    r_pose = pose_rate(P, 100_000, 0.5 if args.quick else 1.0, 1 if args.quick else 3, rng)
    one = single_vehicle(P, ctrl)
    full = full_model_rate(100_000, 2 if args.quick else 5)
    r_full = rate(P, ctrl, 100_000, 0.2, 1 if args.quick else 3, rng, 1e-3, fidelity="full")
    r_qs = rate(P, ctrl, 100_000, 0.2, 1 if args.quick else 3, rng, 1e-3)  # beside "full", same flight
    r_alloc = alloc_rates(P, rng, quick=args.quick)
    fl = flops_per_step(1)
    fl500 = flops_per_step(2)
    for r in rows + [r500]:
        f = fl if r["controller_hz"] > 600 else fl500
        r["gflops"] = r["vehicle_steps_per_s"] * f["per_step"] / 1e9
        r["fraction_of_peak"] = r["gflops"] * 1e9 / PEAK_FLOPS
        r["gflops_per_cpu_s"] = r["vehicle_steps_per_cpu_s"] * f["per_step"] / 1e9

    print(f"simulate_batch, closed loop (RK4, dt = 1 ms, realistic actuators, reduced-layout LQR at 1 kHz), "
          f"{loaded.kernel.max_threads} threads, {platform.processor() or platform.machine()}")
    print(f"{'N':>9} {'flight':>7} {'vehicle-steps/s':>16} {'per CPU-s':>12} {'GFLOP/s':>8} {'of peak':>8}")
    for r in rows + [r500]:
        tag = "" if r["controller_hz"] > 600 else "  (LQR at 500 Hz)"
        print(f"{r['n']:>9,} {r['t_final_s']:>6g}s {r['vehicle_steps_per_s'] / 1e6:>14.1f} M "
              f"{r['vehicle_steps_per_cpu_s'] / 1e6:>10.1f} M {r['gflops']:>8.1f} {100 * r['fraction_of_peak']:>7.1f}%{tag}")
    print(f"flops per closed-loop step: {fl['per_step']:.0f} (1 kHz), {fl500['per_step']:.0f} (500 Hz); "
          f"FP64 peak {PEAK_FLOPS / 1e9:.0f} GFLOP/s")
    print(f"one vehicle, 10 s at 1 kHz: simulate_batch(N=1) {1e3 * one['simulate_batch_N1_s']:.2f} ms, "
          f"tq.simulate {one['tq_simulate_s']:.2f} s ({one['speedup']:.0f}x)")
    if "error" not in full:
        print(f"fidelity 'full', model only at N = 1e5: {full['full_evaluations_per_s'] / 1e6:.1f} M evaluations/s "
              f"(quasi-static {full['quasi_static_evaluations_per_s'] / 1e6:.1f} M/s); /4 = "
              f"{full['full_rk4_step_bound_per_s'] / 1e6:.1f} M RK4 vehicle-steps/s for the model alone")
    print(f"fidelity 'full', closed loop at N = 1e5 (second-order servos, LQR at 1 kHz): "
          f"{r_full['vehicle_steps_per_s'] / 1e6:.1f} M vehicle-steps/s ({r_full['vehicle_steps_per_cpu_s'] / 1e6:.1f} M per CPU-s); "
          f"quasi-static, same flight: {r_qs['vehicle_steps_per_s'] / 1e6:.1f} M/s "
          f"({r_qs['vehicle_steps_per_cpu_s'] / 1e6:.1f} M per CPU-s); target >= 15 M/s")
    print(f"pose-circle at N = 1e5, scheduled LQI at 500 Hz: {r_pose['vehicle_steps_per_s'] / 1e6:.1f} M vehicle-steps/s "
          f"({r_pose['vehicle_steps_per_cpu_s'] / 1e6:.1f} M per CPU-s; {r_pose['completed']:,} completed, median RMS "
          f"position error {100 * r_pose['median_rms_position_error_m']:.2f} cm); hover LQR at 500 Hz, same run: "
          f"{r500['vehicle_steps_per_s'] / 1e6:.1f} M/s ({r500['vehicle_steps_per_cpu_s'] / 1e6:.1f} M per CPU-s); "
          f"target >= 5 M/s")
    for r in r_alloc:
        a, q = r["allocation"], r["lqr"]
        print(f"AllocationController(wls) at 500 Hz, N = {r['n']:,}, {r['states']} states: "
              f"{a['vehicle_steps_per_s'] / 1e6:.2f} M vehicle-steps/s "
              f"({a['vehicle_steps_per_cpu_s'] / 1e6:.2f} M per CPU-s, {a['completed']:,} completed); hover LQR at 500 Hz, "
              f"same states: {q['vehicle_steps_per_s'] / 1e6:.2f} M/s; ratio {r['ratio']:.3f} "
              f"({r['ratio_per_cpu_s']:.3f} per CPU-s); target >= 0.18 (5 M/s beside 28 M/s)")
    c, w = start["cold"], start["cached"]
    print(f"start-up: cold {c['compile_seconds']:.1f} s compile ({c['process_seconds']:.1f} s process), "
          f"cached {1e3 * w['load_seconds']:.1f} ms load ({w['process_seconds']:.2f} s process incl. Python)")

    out = {
        "machine": {"processor": platform.processor(), "machine": platform.machine(), "cpus": os.cpu_count(),
                    "threads": loaded.kernel.max_threads, "peak_flops": PEAK_FLOPS},
        "settings": {"dt": 1e-3, "actuators": "realistic", "controller": "reduced-layout LQR (design_default, discrete)",
                     "integrator": "rk4", "block": batch.BATCH_BLOCK},
        "closed_loop": rows, "closed_loop_500hz_1e5": r500, "single_vehicle_10s": one, "startup": start,
        "full_fidelity_model_1e5": full, "full_fidelity_closed_loop_1e5": r_full,
        "quasi_static_closed_loop_1e5_beside_full": r_qs, "pose_circle_scheduled_lqi_1e5": r_pose,
        "allocation_controller_wls_500hz": r_alloc,
        "flops": {k: v for k, v in fl.items()}, "flops_500hz": fl500["per_step"],
        "bench_seconds": time.perf_counter() - t_start,
    }
    path = Path(args.output)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(out, indent=1, default=str))
    print(f"wrote {path} ({out['bench_seconds']:.0f} s)")


if __name__ == "__main__":
    main()
