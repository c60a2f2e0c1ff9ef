"""Benchmark: the generated C kernel (tiltquad.compiled) — open-loop batched RK4 throughput.

Prints a table and writes JSON (default out/bench/kernel.json). Not part of `make test`.

Measured, in one run:
* vehicle-steps/s of ``batch_rk4`` (inputs held, dt = 1 ms) at N = 1e3, 1e4, 1e5 on 1 and 2
  threads, each run sized to last about ``--seconds``; wall-clock rates and rates per CPU-second
  (``time.process_time``, all threads), since a shared machine's other load lowers the first
  but not the second;
* the same at N = 1e5 for other builds: libmvec sin/cos, scalar libm sin/cos, and the inline
  build with the input-dependent part recomputed every step (what a closed loop whose inputs
  change every step pays);
* the cold start (SymPy generation + compilation into an empty cache, in a fresh process) and
  the cached start (a fresh process loading the library), and the numpy baselines: RK4 of
  ``tiltquad.model.dynamics`` and the codegen numpy fallback, at N = 1e5.

Flops per RK4 step are counted in the generated code (``sympy.count_ops`` of the common-
subexpression output: additions, subtractions, multiplications, divisions, negations), 4 right-
hand-side evaluations plus the RK4 combinations, each sin+cos pair counted as the 41 flops of the
inline implementation (reduction 10, sine kernel 13, cosine kernel 18; an FMA is 2). The FP64
peak is the issue's ~166 GFLOP/s for this 2-core AVX-512 machine (2 cores x 8 lanes x 2 FMA
units x 2 flops x 2.6 GHz).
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
from tiltquad import model
from tiltquad.compiled import c_model, loader
from tiltquad.compiled.c_model import Trig
from tiltquad.compiled.toolchain import Variant
from tiltquad._io import atomic_write_text  # temporary file + rename

from _timing import int_list, positive_int

PEAK_FLOPS = 166e9
TRIG_PAIR_FLOPS = 41
RK4_COMBINE_FLOPS = 12 * (3 * 2 + 7)  # three x + h k, one x + h6 (k1 + 2 k2 + 2 k3 + k4)


def flops_per_step(pre_per_step: bool) -> dict:
    fr = c_model.c_fragments()

    def arith(ops):
        return sum(ops.get(k, 0) for k in ("ADD", "SUB", "MUL", "DIV", "NEG", "ABS", "POW"))

    core = arith(fr.ops_core) + TRIG_PAIR_FLOPS * fr.ops_core.get("SIN", 0)
    pre = arith(fr.ops_pre) + TRIG_PAIR_FLOPS * fr.ops_pre.get("SIN", 0)
    per_step = 4 * core + RK4_COMBINE_FLOPS + (pre if pre_per_step else 0)
    return {"core": core, "pre": pre, "rk4_combine": RK4_COMBINE_FLOPS, "per_step": per_step,
            "core_ops": fr.ops_core, "pre_ops": fr.ops_pre}


def naive_flops_per_step() -> int:
    """count_ops of the plain cse of the full right-hand side x 4 (trig at 41 per pair)."""
    import sympy as sp

    from tiltquad import symbolic

    rep, red = sp.cse(list(symbolic.rhs()))
    ops = sp.count_ops([e for _, e in rep] + list(red), visual=True)
    d = {str(t.as_coeff_Mul()[1]): int(t.as_coeff_Mul()[0]) for t in sp.Add.make_args(ops)}
    arith = sum(d.get(k, 0) for k in ("ADD", "SUB", "MUL", "DIV", "NEG", "ABS", "POW"))
    trig = d.get("SIN", 0) + d.get("COS", 0) + d.get("TAN", 0)
    return 4 * (arith + TRIG_PAIR_FLOPS // 2 * trig) + RK4_COMBINE_FLOPS


def problem(n: int, rng):
    P = tq.VehicleParams.default()
    x = np.zeros((n, 12))
    x[:, 0:3] = rng.uniform(-0.5, 0.5, (n, 3))
    x[:, 3:6] = rng.uniform(-0.2, 0.2, (n, 3))
    x[:, 6:9] = rng.uniform(-1, 1, (n, 3))
    w = P.hover_speed
    u = np.empty((n, 8))
    u[:, :4] = np.array([w, -w, w, -w]) * rng.uniform(0.95, 1.05, (n, 4))
    u[:, 4:] = rng.uniform(-0.05, 0.05, (n, 4))
    wind = rng.uniform(-2, 2, (n, 3))
    return x, u, P, wind


def timed(fn):
    c0, t0 = time.process_time(), time.perf_counter()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def rate(kernel, n: int, threads: int, seconds: float, rng, repeat: int) -> dict:
    x, u, P, wind = problem(n, rng)
    # the per-call cost of the (N, k) <-> structure-of-arrays copies, then steps for `seconds`
    overhead = min(timed(lambda: kernel.rk4(x, u, P, dt=1e-3, steps=0, wind=wind))[0] for _ in range(3))
    steps = max(1, int(2e5 / n))
    while True:
        wall, _ = timed(lambda: kernel.rk4(x, u, P, dt=1e-3, steps=steps, wind=wind, n_threads=threads))
        if wall > 0.25:
            break
        steps *= 2
    steps = max(1, int(steps * seconds / wall))
    best = None
    for _ in range(repeat):
        wall, cpu = timed(lambda: kernel.rk4(x, u, P, dt=1e-3, steps=steps, wind=wind, n_threads=threads))
        r = {"n": n, "threads": threads, "steps": steps, "wall_s": wall, "cpu_s": cpu, "copy_overhead_s": overhead,
             "vehicle_steps_per_s": n * steps / wall, "vehicle_steps_per_cpu_s": n * steps / cpu}
        if best is None or r["vehicle_steps_per_s"] > best["vehicle_steps_per_s"]:
            best = r
    return best


def numpy_rk4_rate(n: int, rng, steps: int = 3) -> float:
    x, u, P, wind = problem(n, rng)
    f = lambda y: model.dynamics(y, u, P, wind=wind)  # noqa: E731

    def run():
        y = x
        for _ in range(steps):
            k1 = f(y)
            k2 = f(y + 0.5e-3 * k1)
            k3 = f(y + 0.5e-3 * k2)
            k4 = f(y + 1e-3 * k3)
            y = y + 1e-3 / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return y

    run()
    wall, _ = timed(run)
    return n * steps / wall


def startup(cache: Path) -> dict:
    code = ("import json, time; t = time.perf_counter(); from tiltquad.compiled import loader; "
            "k = loader.load_kernel(); "
            "print(json.dumps({'backend': k.backend.value, 'compiled': k.compiled, "
            "'compile_seconds': k.compile_seconds, 'load_seconds': k.load_seconds, "
            "'import_and_load_seconds': time.perf_counter() - t, 'meta': k.meta}))")
    env = dict(os.environ, TILTQUAD_CACHE=str(cache))
    env.pop("TILTQUAD_BACKEND", None)
    out = {}
    for label in ("cold", "cached"):
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
        d = json.loads(res.stdout)
        d["process_seconds"] = time.perf_counter() - t0
        out[label] = d
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", default="out/bench/kernel.json")
    ap.add_argument("--seconds", type=float, default=1.0, help="length of each timed run")
    ap.add_argument("--repeat", type=positive_int, default=3, help="timed runs per case (best is kept)")
    ap.add_argument("--sizes", type=int_list, default="1000,10000,100000")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    load_before = os.getloadavg()

    with tempfile.TemporaryDirectory(prefix="tq-bench-cache-") as tmp:
        start = startup(Path(tmp))
        cold = start["cold"]
        kernel = loader.load_kernel(cache=tmp)
        variants = {
            "inline (default)": kernel,
            "inline, pre every step": loader.load_variant(
                Variant(kernel.variant.trig, kernel.variant.flags, pre_per_step=True), cache=tmp),
        }
        for trig in (Trig.LIBMVEC, Trig.LIBM):
            try:
                variants[f"{trig.value} sin/cos"] = loader.load_variant(
                    Variant(trig, kernel.variant.flags), cache=tmp)
            except RuntimeError as exc:
                print(f"({trig.value} build unavailable: {str(exc).splitlines()[-1]})", file=sys.stderr)

        sizes = args.sizes
        rows = []
        for n in sizes:
            for threads in (1, 2):
                rows.append({"build": "inline (default)",
                             **rate(kernel, n, threads, args.seconds, rng, args.repeat)})
                print(f"  N={n:>7} threads={threads}: {rows[-1]['vehicle_steps_per_s'] / 1e6:6.1f} M/s",
                      file=sys.stderr)
        nbig = max(sizes)
        for name, k in variants.items():
            if name == "inline (default)":
                continue
            for threads in (1, 2):
                rows.append({"build": name, **rate(k, nbig, threads, args.seconds, rng, args.repeat)})

    fl = flops_per_step(False)
    fl_pre = flops_per_step(True)
    for r in rows:
        f = fl_pre["per_step"] if "pre every step" in r["build"] else fl["per_step"]
        r["gflops"] = r["vehicle_steps_per_s"] * f / 1e9
        r["fraction_of_peak"] = r["gflops"] * 1e9 / PEAK_FLOPS
        r["fraction_of_peak_per_cpu_s"] = r["vehicle_steps_per_cpu_s"] * f * r["threads"] / PEAK_FLOPS
    numpy_model = numpy_rk4_rate(100_000, rng)
    fallback = loader.load_kernel(backend="numpy")
    x, u, P, wind = problem(100_000, rng)
    wall, _ = timed(lambda: fallback.rk4(x, u, P, dt=1e-3, steps=3, wind=wind))
    numpy_fallback = 100_000 * 3 / wall

    result = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpus": os.cpu_count(), "python": sys.version.split()[0],
                    "loadavg_before": load_before, "loadavg_after": os.getloadavg()},
        "kernel": {"trig": kernel.variant.trig.value, "flags": list(kernel.variant.flags),
                   "block": kernel.block, "compiler": cold["meta"].get("compiler"),
                   "vectorization": cold["meta"].get("vectorization", "").splitlines()},
        "startup": {
            "cold_generate_s": cold["meta"].get("generate_seconds"),
            "cold_compile_s": cold["meta"].get("compile_seconds"),
            "cold_load_s": cold["load_seconds"], "cold_process_s": cold["process_seconds"],
            "cached_load_s": start["cached"]["load_seconds"],
            "cached_import_and_load_s": start["cached"]["import_and_load_seconds"],
            "cached_process_s": start["cached"]["process_seconds"],
            "cached_compiled": start["cached"]["compiled"],
        },
        "flops_per_rk4_step": {"held_inputs": fl, "pre_every_step": fl_pre,
                               "naive_cse_x4": naive_flops_per_step(),
                               "trig_pair_flops": TRIG_PAIR_FLOPS, "peak_flops": PEAK_FLOPS},
        "rk4": rows,
        "numpy_baselines_n1e5": {"model_dynamics_rk4": numpy_model, "codegen_numpy_fallback": numpy_fallback},
    }
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(result, indent=1))

    s = result["startup"]
    print(f"tiltquad codegen kernel: {result['kernel']['compiler']}, trig={result['kernel']['trig']}, "
          f"block={kernel.block}, load average {load_before[0]:.2f} -> {result['machine']['loadavg_after'][0]:.2f}")
    print(f"cold start: generate {s['cold_generate_s']:.2f} s + compile {s['cold_compile_s']:.2f} s "
          f"(process {s['cold_process_s']:.2f} s); cached: load {s['cached_load_s'] * 1e3:.1f} ms, "
          f"import + load {s['cached_import_and_load_s'] * 1e3:.0f} ms (process {s['cached_process_s']:.2f} s)")
    print(f"flops per RK4 step: {fl['per_step']} (held inputs), {fl_pre['per_step']} (pre every step), "
          f"{result['flops_per_rk4_step']['naive_cse_x4']} (plain cse x 4); peak {PEAK_FLOPS / 1e9:.0f} GFLOP/s")
    hdr = (f"{'build':<24} {'N':>7} {'thr':>3} {'steps':>6} {'M veh-steps/s':>14} {'per CPU-s':>10} "
           f"{'GFLOP/s':>8} {'of peak':>8}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r['build']:<24} {r['n']:>7} {r['threads']:>3} {r['steps']:>6} {r['vehicle_steps_per_s'] / 1e6:>14.1f} "
              f"{r['vehicle_steps_per_cpu_s'] / 1e6:>10.1f} {r['gflops']:>8.1f} {r['fraction_of_peak']:>8.1%}")
    print(f"numpy RK4 of model.dynamics, N=1e5: {numpy_model / 1e6:.2f} M vehicle-steps/s; "
          f"codegen numpy fallback: {numpy_fallback / 1e6:.2f} M/s")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
