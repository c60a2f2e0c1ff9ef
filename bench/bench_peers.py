"""Benchmark: the peers, measured in one run on this machine — python-control, crazyflow and a
plain numpy RK4 of our own model — so that tiltquad's numbers (bench/run.py) can be set beside
them.

Prints a table and writes JSON (default out/bench/peers.json). Not part of `make test`.
``run(quick)`` returns the same dictionary for bench/run.py.

What is measured
----------------
* **python-control** (``control.input_output_response``), one LQR closed loop of tiltquad's model:
  10 s at a 1 kHz output grid (``T = np.arange(0, 10, 1e-3)``, 10,000 points), from a 0.5 m /
  0.1 rad offset of the level hover; *steps/s = output time points / wall time* (median of a few
  runs after one warm-up run). The gain is ``tq.design_default(P, tq.hover(P), states="full")``
  (``u = u0 - K (x - x0)``, continuous, no zero-order hold: python-control cannot interconnect a
  discrete controller with a continuous plant). Two forms:

  - ``nlsys`` with the feedback inside the update function, ``f(x) = tq.dynamics(x, u0 - K (x - x0))``:
    the least overhead python-control allows (one Python call per right-hand side), so the
    fairest figure *for* python-control;
  - ``interconnect([plant, lqr])``, the plant ``nlsys`` (12 states, 8 inputs) and the LQR as a
    static ``nlsys``, connected by signal name: python-control's idiomatic way, which pays its
    interconnection machinery on every evaluation.

  Both integrate with solve_ivp's default adaptive RK45 (rtol 1e-3, atol 1e-6), which takes far
  fewer than 10,000 steps on this smooth flight: the right-hand-side count is reported, and most
  of the wall time goes to python-control's per-output-point work. In the full run a third row
  forces ``max_step = 1 ms`` (what a fixed 1 kHz RK4 does), on a 2 s flight.
  Also python-control's finite-difference ``linearize`` and ``find_operating_point`` (8 free inputs,
  10° pitched hover), timed as in bench_linear.py.
* **crazyflow** (JAX, CPU), in a subprocess (crazyflow must be imported before SciPy, which tiltquad
  imports): ``Sim(n_worlds=N, n_drones=1, dynamics="first_principles", control="state",
  integrator="rk4", freq=1000, state_freq=1000, attitude_freq=1000, force_torque_freq=1000,
  device="cpu")`` — the first-principles model, the Mellinger state -> attitude -> force/torque
  -> rotor-speed cascade, RK4 at dt = 1 ms, every controller stage updated every step (like our
  LQR; crazyflow evaluates the stages every step and masks the update, so the cost does not
  depend on these rates). The vehicles are independent worlds (``n_worlds``; ``n_drones`` > 1
  would put them in one MuJoCo scene). Each starts in hover at 1 m (position and hover rotor speed
  written into ``sim.data.states``) and regulates to a set-point 0.5 m / -0.3 m / +0.2 m away,
  by ``sim.step(chunk)`` repeatedly; vehicle-steps/s after the JIT warm-up (the first call), whose
  compile time is reported separately, as is the ``Sim`` construction (MuJoCo/MJX model) time.
  float32 (JAX's default) at N = 1, 1e3, 1e4, 1e5; in the full run also float64
  (``JAX_ENABLE_X64=1``) at 1e4 and 1e5, and float32 sharded over two XLA host devices
  (``--xla_force_host_platform_device_count=2``, crazyflow's ``world_mesh``) at 1e5.
  The command must be a committed device array (``jax.device_put``): a plain numpy command
  makes the second ``step`` call compile the whole pipeline again.
* **numpy RK4** of ``tq.dynamics``, vectorised over N vehicles, with LQR state feedback held over
  each step (zero-order hold) and the inputs clipped to their limits, dt = 1 ms, at
  N = 1, 1e3, 1e4, 1e5.

Rates are wall clock; the CPU time of the process (all threads) is reported beside them, since a
shared machine's other load lowers the first.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

# No third-party import at module level: the crazyflow worker (a subprocess running this file)
# must import crazyflow before SciPy.

HERE = Path(__file__).resolve().parent
DT = 1e-3


# --------------------------------------------------------------------------- helpers

def _timed(fn):
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def _version(dist: str) -> str | None:
    from importlib import metadata
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


# --------------------------------------------------------------------------- python-control

def bench_python_control(quick: bool) -> dict:
    import control
    import numpy as np

    import tiltquad as tq
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    from bench_linear import median_time

    P = tq.VehicleParams.default()
    op = tq.hover(P)
    design = tq.design_default(P, op, states="full")
    K, x0, u0 = np.array(design.K), np.array(design.x0), np.array(design.u0)
    x_init = x0.copy()
    x_init[3:6] += (0.05, -0.05, 0.1)     # phi, theta, psi, rad
    x_init[9:12] += (0.5, -0.3, 0.2)      # xE, yE, zE, m
    T = np.arange(0.0, 10.0, DT)

    calls = [0]

    def closed(t, x, u, params):
        calls[0] += 1
        return tq.dynamics(x, u0 - K @ (x - x0), P)

    def open_rhs(t, x, u, params):
        calls[0] += 1
        return tq.dynamics(x, u, P)

    single = control.nlsys(closed, None, states=12, inputs=0, outputs=12, name="tiltquad_lqr")
    plant = control.nlsys(open_rhs, None, states=12, inputs=8, outputs=12, name="plant",
                          input_prefix="u", output_prefix="x")
    lqr = control.nlsys(None, lambda t, x, u, params: u0 - K @ (u - x0), inputs=12, outputs=8,
                        name="lqr", input_prefix="x", output_prefix="u")
    inter = control.interconnect([plant, lqr], inputs=[], outputs=plant.output_labels, name="closed")

    repeat = 3 if quick else 5
    rows = []
    cases = [("nlsys, LQR inside the update function", single, T, None),
             ("interconnect(plant nlsys, LQR nlsys)", inter, T, None)]
    if not quick:
        cases.append(("nlsys, LQR inside, max_step = 1 ms (2 s flight)", single, T[:2000], {"max_step": DT}))
    for name, sys_, tpts, ivp in cases:
        calls[0] = 0
        first, _, res = _timed(lambda: control.input_output_response(sys_, tpts, 0.0, x_init, solve_ivp_kwargs=ivp))
        nfev = calls[0]
        walls, cpus = [], []
        for _ in range(1 if ivp else repeat):
            w, c, res = _timed(lambda: control.input_output_response(sys_, tpts, 0.0, x_init, solve_ivp_kwargs=ivp))
            walls.append(w)
            cpus.append(c)
        wall = statistics.median(walls)
        xf = np.asarray(res.states)[:12, -1]
        rows.append({
            "name": f"python-control input_output_response: {name}",
            "n": 1, "flight_s": float(tpts[-1] + DT), "output_points": len(tpts),
            "first_call_s": first, "wall_s": wall, "cpu_s": statistics.median(cpus),
            "steps_per_s": len(tpts) / wall, "rhs_evaluations": nfev,
            "solve_ivp": {"method": "RK45", "rtol": 1e-3, "atol": 1e-6, **(ivp or {})},
            "final_position_error_m": float(np.abs(xf[9:12] - x0[9:12]).max()),
        })

    # finite-difference linearize and find_operating_point, as in bench_linear.py
    pitch = (0.0, math.radians(10.0), 0.0)
    op_pitch = tq.trim(P, attitude=pitch)
    open_loop = control.nlsys(lambda t, x, u, params: tq.dynamics(x, u, P), None, states=12, inputs=8,
                              outputs=12, name="tiltquad")

    def pc_trim():
        return control.find_operating_point(open_loop, op_pitch.x, op.u, ix=list(range(12)), root_method="lm")

    lin_repeat = 5 if quick else 21
    t_lin = median_time(lambda: open_loop.linearize(op_pitch.x, op_pitch.u), repeat=lin_repeat, inner=200)
    with warnings.catch_warnings():
        # "number of constraints (24) does not match number of degrees of freedom (8)": expected,
        # the 12 state equalities are the fixed state, the 12 derivative ones the trim conditions
        warnings.simplefilter("ignore", UserWarning)
        t_fop = median_time(pc_trim, repeat=lin_repeat, inner=5)
        xeq, ueq = pc_trim()
    x_single = np.asarray(x_init)
    t_dyn = median_time(lambda: tq.dynamics(x_single, u0, P), repeat=lin_repeat, inner=500)
    return {
        "version": control.__version__,
        "input_output_response": rows,
        "linearize_s": t_lin,
        "find_operating_point_s": t_fop,
        "tq_dynamics_single_call_s": t_dyn,
        "find_operating_point_residual": float(np.abs(tq.dynamics(xeq, ueq, P)).max()),
        "operating_points": {"linearize": "10 deg pitched hover", "find_operating_point":
                             "state fixed at the 10 deg pitched hover, 8 inputs free, root_method='lm'"},
    }


# --------------------------------------------------------------------------- numpy RK4 baseline

def numpy_rk4_lqr(P, K, x0, u0, lo, hi, X, steps: int, dt: float = DT):
    """``steps`` RK4 steps of ``tq.dynamics`` for the (N, 12) states ``X`` under
    ``u = clip(u0 - K (x - x0))``, held over each step. Returns the final states."""
    import numpy as np

    from tiltquad import model

    f = model.dynamics
    KT = np.ascontiguousarray(K.T)   # (X - x0) @ K.T with the transposed *view* is ~10x slower
    h2, h6 = 0.5 * dt, dt / 6.0
    for _ in range(steps):
        u = u0 - (X - x0) @ KT
        np.clip(u, lo, hi, out=u)
        k1 = f(X, u, P)
        k2 = f(X + h2 * k1, u, P)
        k3 = f(X + h2 * k2, u, P)
        k4 = f(X + dt * k3, u, P)
        X = X + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return X


def bench_numpy(quick: bool) -> list[dict]:
    import numpy as np

    import tiltquad as tq

    P = tq.VehicleParams.default()
    design = tq.design_default(P, tq.hover(P), states="full")
    K, x0, u0 = np.array(design.K), np.array(design.x0), np.array(design.u0)
    lo = np.r_[np.full(4, -P.omega_max), np.full(4, -P.alpha_max)]
    hi = -lo
    rng = np.random.default_rng(0)
    target = 0.4 if quick else 1.5
    rows = []
    for n in (1, 1_000, 10_000, 100_000):
        X = np.tile(x0, (n, 1))
        X[:, 0:3] += rng.uniform(-0.1, 0.1, (n, 3))
        X[:, 3:6] += rng.uniform(-0.05, 0.05, (n, 3))
        X[:, 6:9] += rng.uniform(-0.2, 0.2, (n, 3))
        X[:, 9:12] += rng.uniform(-0.5, 0.5, (n, 3))
        numpy_rk4_lqr(P, K, x0, u0, lo, hi, X, 1)
        steps = 1
        while True:
            wall, cpu, _ = _timed(lambda: numpy_rk4_lqr(P, K, x0, u0, lo, hi, X, steps))
            if wall >= target / 4 or steps >= 10_000:
                break
            steps *= 4
        steps = max(3, int(steps * target / wall))
        wall, cpu, Xf = _timed(lambda: numpy_rk4_lqr(P, K, x0, u0, lo, hi, X, steps))
        rows.append({"name": "numpy RK4 of tq.dynamics + LQR (float64)", "n": n, "steps": steps,
                     "wall_s": wall, "cpu_s": cpu, "vehicle_steps_per_s": n * steps / wall,
                     "vehicle_steps_per_cpu_s": n * steps / cpu, "finite": bool(np.isfinite(Xf).all())})
        print(f"  numpy RK4 N={n:>7}: {rows[-1]['vehicle_steps_per_s'] / 1e6:7.3f} M vehicle-steps/s",
              file=sys.stderr)
    return rows


# --------------------------------------------------------------------------- crazyflow

def _crazyflow_worker(spec: dict) -> None:
    """Runs in a fresh process: crazyflow (hence JAX and SciPy's array API mode) first."""
    import crazyflow  # noqa: F401  (sets SCIPY_ARRAY_API before SciPy is imported)
    import jax
    import jax.numpy as jnp
    import numpy as np
    from crazyflow import Sim
    from crazyflow.control import Control
    from crazyflow.dynamics import Dynamics
    from crazyflow.sim.integration import Integrator

    mesh = None
    cmd_sharding = None
    if spec["shard"] > 1:
        from jax.sharding import NamedSharding, PartitionSpec

        from crazyflow.sim.sharding import WORLD_AXIS, world_mesh
        mesh = world_mesh(jax.devices()[: spec["shard"]])
        cmd_sharding = NamedSharding(mesh, PartitionSpec(WORLD_AXIS))
    from crazyflow.control.transform import motor_force2rotor_vel
    from crazyflow.drones import Drone
    from crazyflow.dynamics import load_params

    prm = load_params(Dynamics.first_principles, Drone.cf21B_500)   # Sim's default drone
    hover_rpm = float(motor_force2rotor_vel(np.full(4, float(prm["mass"]) * 9.81 / 4), prm["rpm2thrust"])[0])
    rows = []
    for n in spec["sizes"]:
        t0 = time.perf_counter()
        sim = Sim(n_worlds=n, n_drones=1, dynamics=Dynamics.first_principles, control=Control.state,
                  integrator=Integrator.rk4, freq=round(1 / DT), state_freq=1000, attitude_freq=1000,
                  force_torque_freq=1000, device="cpu", mesh=mesh)
        build = time.perf_counter() - t0
        dtype = sim.data.states.pos.dtype
        # start in hover at z = 1 m (hover rotor speed, so no spin-up transient), then regulate to
        # a set-point 0.5 m / -0.3 m / +0.2 m away (the offset of the python-control flight)
        st = sim.data.states
        pos = jax.device_put(jnp.asarray(np.broadcast_to([0.0, 0.0, 1.0], st.pos.shape), dtype=dtype),
                             st.pos.sharding)
        rotor = jax.device_put(jnp.full(st.rotor_vel.shape, hover_rpm, dtype=dtype), st.rotor_vel.sharding)
        sim.data = sim.data.replace(states=st.replace(pos=pos, rotor_vel=rotor))
        cmd = np.zeros((n, 1, 16))
        cmd[..., 0:3] = (0.5, -0.3, 1.2)
        cmd[..., 12] = 1.0   # qw: zero yaw
        cmd = jnp.asarray(cmd, dtype=dtype)
        # a committed array: an uncommitted one (plain numpy) makes the second step() recompile
        sim.state_control(jax.device_put(cmd, cmd_sharding or sim.device))
        chunk = int(min(1000, max(10, 2e5 // n)))

        def step():
            sim.step(chunk)
            jax.block_until_ready(sim.data)

        first, _, _ = _timed(step)
        steps, wall, cpu = 0, 0.0, 0.0
        while wall < spec["seconds"] or steps < 2 * chunk:
            w, c, _ = _timed(step)
            steps, wall, cpu = steps + chunk, wall + w, cpu + c
        rate = n * steps / wall
        pos = np.asarray(sim.data.states.pos[:, 0, :])
        rows.append({"n": n, "dtype": str(dtype), "devices": spec["shard"], "chunk_steps": chunk,
                     "steps": steps, "wall_s": wall, "cpu_s": cpu, "build_s": build,
                     "first_call_s": first, "compile_s": max(0.0, first - n * chunk / rate),
                     "vehicle_steps_per_s": rate, "vehicle_steps_per_cpu_s": n * steps / cpu,
                     "sim_time_s": float(sim.time.ravel()[0]), "hover_rpm": hover_rpm,
                     "mean_position_m": pos.mean(axis=0).tolist(), "finite": bool(np.isfinite(pos).all())})
        print(f"  crazyflow {dtype} x{spec['shard']} N={n:>7}: {rate / 1e6:7.3f} M vehicle-steps/s "
              f"(compile {rows[-1]['compile_s']:.1f} s)", file=sys.stderr, flush=True)
        del sim
    out = {"rows": rows, "jax": jax.__version__, "jax_devices": [str(d) for d in jax.devices()],
           "x64": bool(jax.config.jax_enable_x64)}
    Path(spec["out"]).write_text(json.dumps(out), encoding="utf-8")


def _run_crazyflow_worker(sizes, *, x64: bool, shard: int, seconds: float, timeout: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="tq-bench-cf-") as tmp:
        out = Path(tmp) / "out.json"
        spec = {"sizes": list(sizes), "x64": x64, "shard": shard, "seconds": seconds, "out": str(out)}
        env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_ENABLE_X64="1" if x64 else "0",
                   PYTHONWARNINGS="ignore")
        if shard > 1:
            env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={shard}").strip()
        t0 = time.perf_counter()
        try:
            res = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--crazyflow-worker",
                                  json.dumps(spec)], capture_output=True, text=True, env=env, timeout=timeout)
        except subprocess.TimeoutExpired:
            return {"ok": False, "reason": f"timed out after {timeout:.0f} s", "process_s": timeout}
        process = time.perf_counter() - t0
        for line in res.stderr.splitlines():
            if line.startswith("  crazyflow"):
                print(line, file=sys.stderr)
        if res.returncode != 0 or not out.exists():
            tail = [ln for ln in res.stderr.strip().splitlines() if ln.strip()][-3:]
            return {"ok": False, "reason": f"worker exited {res.returncode}: " + " | ".join(tail),
                    "process_s": process}
        d = json.loads(out.read_text(encoding="utf-8"))
        d.update(ok=True, process_s=process)
        return d


def bench_crazyflow(quick: bool) -> dict:
    info = {"version": _version("crazyflow"), "jaxlib": _version("jaxlib"), "mujoco": _version("mujoco"),
            "config": ('Sim(n_worlds=N, n_drones=1, dynamics="first_principles", control="state", '
                       'integrator="rk4", freq=1000, state_freq=1000, attitude_freq=1000, '
                       'force_torque_freq=1000, device="cpu"); states set to hover at z = 1 m (pos, rotor_vel); '
                       'sim.state_control(jax.device_put(<(N,1,16) set-point (0.5, -0.3, 1.2) m>)); '
                       'sim.step(chunk) repeated, jax.block_until_ready(sim.data)')}
    if importlib.util.find_spec("crazyflow") is None:
        info.update(available=False, skipped="crazyflow is not installed (pip install -e '.[bench]')")
        return info
    seconds = 0.5 if quick else 2.0
    runs = {"float32": _run_crazyflow_worker([1, 1_000, 10_000] if quick else [1, 1_000, 10_000, 100_000],
                                             x64=False, shard=1, seconds=seconds, timeout=120 if quick else 240)}
    info["available"] = runs["float32"]["ok"]
    if not info["available"]:
        info["skipped"] = f"crazyflow could not run here: {runs['float32']['reason']}"
        return info
    if not quick:
        runs["float64"] = _run_crazyflow_worker([10_000, 100_000], x64=True, shard=1, seconds=seconds, timeout=180)
        runs["float32, 2 host devices"] = _run_crazyflow_worker([100_000], x64=False, shard=2, seconds=seconds,
                                                               timeout=120)
    info["runs"] = runs
    return info


# --------------------------------------------------------------------------- the run

def summary_rows(result: dict) -> list[dict]:
    """One flat row per measured rate: name, n, rate (vehicle-steps/s or steps/s)."""
    rows = []
    for r in result["python_control"]["input_output_response"]:
        rows.append({"peer": "python-control", "name": r["name"], "n": 1, "rate": r["steps_per_s"],
                     "note": f"{r['output_points']} output pts, {r['rhs_evaluations']} RHS evals, "
                             f"first call {r['first_call_s']:.2f} s"})
    cf = result["crazyflow"]
    for label, run in (cf.get("runs", {}) if cf.get("available") else {}).items():
        if not run["ok"]:
            rows.append({"peer": "crazyflow", "name": f"crazyflow {label}", "n": None, "rate": None,
                         "note": "skipped: " + run["reason"]})
            continue
        for r in run["rows"]:
            rows.append({"peer": "crazyflow", "name": f"crazyflow first_principles, state, RK4, {label}",
                         "n": r["n"], "rate": r["vehicle_steps_per_s"],
                         "note": f"compile {r['compile_s']:.1f} s, build {r['build_s']:.1f} s, "
                                 f"{_fmt_rate(r['vehicle_steps_per_cpu_s'])}/CPU-s"})
    if not cf.get("available", False):
        rows.append({"peer": "crazyflow", "name": "crazyflow", "n": None, "rate": None,
                     "note": "skipped: " + cf["skipped"]})
    for r in result["numpy_rk4"]:
        rows.append({"peer": "numpy", "name": r["name"], "n": r["n"], "rate": r["vehicle_steps_per_s"],
                     "note": f"{r['steps']} steps, {_fmt_rate(r['vehicle_steps_per_cpu_s'])}/CPU-s"})
    return rows


def run(quick: bool = False) -> dict:
    """Measure every peer; returns the JSON-ready dictionary (see the module docstring)."""
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    # crazyflow first: its workers are separate processes, and running them before this process
    # builds up numpy / SymPy state keeps the machine's state comparable between runs
    cf = bench_crazyflow(quick)
    pc = bench_python_control(quick)
    npy = bench_numpy(quick)
    import numpy

    result = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpus": os.cpu_count(), "python": sys.version.split()[0], "numpy": numpy.__version__,
                    "loadavg_before": load_before, "loadavg_after": os.getloadavg()},
        "quick": quick,
        "dt_s": DT,
        "python_control": pc,
        "crazyflow": cf,
        "numpy_rk4": npy,
        "total_s": time.perf_counter() - t0,
    }
    result["summary"] = summary_rows(result)
    return result


def _fmt_rate(r):
    if r is None:
        return "-"
    return f"{r / 1e6:.3f} M" if r >= 1e5 else f"{r / 1e3:.1f} k"


def print_report(result: dict) -> None:
    rows = result["summary"]
    w = max(len(r["name"]) for r in rows)
    hdr = f"{'peer':<{w}} {'N':>7} {'steps/s':>10}  notes"
    print(hdr)
    print("-" * (len(hdr) + 40))
    for r in rows:
        n = "-" if r["n"] is None else str(r["n"])
        print(f"{r['name']:<{w}} {n:>7} {_fmt_rate(r['rate']):>10}  {r['note']}")
    pc = result["python_control"]
    print(f"\npython-control {pc['version']}: linearize (finite differences) {pc['linearize_s'] * 1e3:.3f} ms, "
          f"find_operating_point (8 free inputs) {pc['find_operating_point_s'] * 1e3:.2f} ms "
          f"(residual {pc['find_operating_point_residual']:.1e}); one tq.dynamics call (N = 1) "
          f"{pc['tq_dynamics_single_call_s'] * 1e6:.0f} us")
    cf = result["crazyflow"]
    if not cf.get("available"):
        print(f"crazyflow SKIPPED: {cf['skipped']}")
    else:
        print(f"crazyflow {cf['version']} (jaxlib {cf['jaxlib']}, mujoco {cf['mujoco']}): {cf['config']}")
    m = result["machine"]
    print(f"load average {m['loadavg_before'][0]:.2f} -> {m['loadavg_after'][0]:.2f} on {m['cpus']} CPUs; "
          f"total {result['total_s']:.0f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", default="out/bench/peers.json")
    ap.add_argument("--quick", action="store_true", help="short run (< 1 min): fewer sizes and repeats")
    ap.add_argument("--crazyflow-worker", metavar="SPEC", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.crazyflow_worker:
        _crazyflow_worker(json.loads(args.crazyflow_worker))
        return 0
    result = run(args.quick)
    sys.stderr.flush()
    print_report(result)
    from tiltquad._io import atomic_write_text  # here: the crazyflow worker runs without tiltquad

    path = Path(args.output)
    atomic_write_text(path, json.dumps(result, indent=1))  # temporary file + rename
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
