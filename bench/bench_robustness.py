"""Benchmark and table: disk margins of the default designs and the certified region of attraction.

For the default vehicle at level hover, the eight default designs (reduced / full layout,
continuous / dt = 2 ms, LQR / LQI on xE, yE, zE): the simultaneous and worst loop-at-a-time input
disk margins (realistic actuators, skew 0), the output margin, the same with ideal actuators and
with the slower rotor time constant (tau_down), the time each call takes, and the agreement with
python-control's ``disk_margins`` on the same grid; then :func:`tiltquad.robustness.certified_region`
of the reduced LQI. Prints a table and writes JSON (default out/bench/robustness.json). Not part of
`make test`.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

import tiltquad as tq
from tiltquad import robustness as rb
from tiltquad._io import atomic_write_text  # temporary file + rename


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _second_wave(args, P, op, R) -> dict:
    """Sampled region (and its ratio to the certified one), worst cases, gain flights, tuned weights."""
    from tiltquad.sim.scenarios import make_controller

    out: dict = {}
    c = make_controller("lqi", P)
    if args.sampled:
        S, t = _timed(lambda: rb.sampled_region(c, P, n=args.sampled, dt=args.sampled_dt))
        ratio = {s: R.axis_offsets[s] / min(-lo, hi) if min(-lo, hi) > 0 else math.inf
                 for s, (lo, hi) in S.axis_reach.items()}
        print(f"\nsampled region, LQI continuous, ideal actuators, dt {args.sampled_dt:g} s: {S.n_flights} flights of 3 s "
              f"in {S.seconds:.1f} s "
              f"(total {t:.1f} s); recovered fraction of the box {S.fraction:.4f}")
        for s, (lo, hi) in S.axis_reach.items():
            print(f"  {s:<6} sampled reach [{lo:+.4g}, {hi:+.4g}]  certified +-{R.axis_offsets[s]:.4g}  "
                  f"ratio {ratio[s]:.3g}")
        out["sampled"] = {**S.to_dict(), "total_seconds": t, "ratio_certified_to_sampled": ratio}
    for dt in (None, 0.002):
        name = "cont" if dt is None else "2ms"
        ctrl = make_controller("lqi", P, dt=dt)
        w, t = _timed(lambda: rb.worst_case(ctrl, P, n_samples=args.worst_samples, maxiter=20))
        print(f"\nworst disk margin, LQI {name}: alpha {w.value:.4f} (worst of {args.worst_samples} samples "
              f"{w.start_value:.4f}; nominal {rb.margins(ctrl, P).alpha:.4f}); gain {w.margins.gain}; {t:.1f} s\n"
              f"  vertex {w.vertex}\n  {w.method}")
        wf, tf = _timed(lambda: rb.worst_case(ctrl, P, metric="final_error", n_samples=args.worst_samples, maxiter=30))
        print(f"worst final error, hover-recovery, LQI {name}: {wf.value:.4g} m (worst sample {wf.start_value:.4g} m); "
              f"{tf:.1f} s\n  vertex {wf.vertex}")
        G, tg = _timed(lambda: rb.gain_flights(ctrl, P, n=args.gain_flights))
        print(f"gain flights, LQI {name}: {G.n_converged}/{G.n_flights} converged over k in "
              f"[{G.certified[0]:.4f}, {G.certified[1]:.4f}]; linear equal-gain interval "
              f"[{G.linear[0]:.4g}, {G.linear[1]:.4g}] (1 % outside: {G.linear_outside}); {tg:.1f} s")
        out[f"worst_{name}"] = {"disk_margin": w.to_dict(), "final_error": wf.to_dict(), "seconds": [t, tf]}
        out[f"gain_flights_{name}"] = {"certified": G.certified, "linear": G.linear, "converged": G.n_converged,
                                       "n": G.n_flights, "outside": G.linear_outside}
    D = math.pi / 180
    tuned = {"phi": 2 * D, "theta": 2 * D}
    out["tuned_weights"] = {"max_deviation": tuned}
    for dt in (None, 0.002):
        d = tq.design_default(P, op, integral=("xE", "yE", "zE"), dt=dt, max_deviation=tuned)
        m = rb.margins(d, P)
        print(f"tuned (phi, theta max deviation 2 deg) LQI {'cont' if dt is None else '2 ms'}: {m!r}")
        out["tuned_weights"]["cont" if dt is None else "2ms"] = {"alpha": m.alpha, "gain": list(m.gain),
                                                                 "phase_deg": m.phase_deg}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-o", "--output", default="out/bench/robustness.json")
    ap.add_argument("--region-samples", type=int, default=2**14)
    ap.add_argument("--no-python-control", action="store_true", help="skip the python-control comparison")
    ap.add_argument("--sampled", type=int, default=10**6, help="flights of the sampled region (0: skip)")
    ap.add_argument("--sampled-dt", type=float, default=4e-3,
                    help="RK4 step of the sampled flights, s (4 ms: 99.85 %% of 60,000 recovered flags as at 2 ms)")
    ap.add_argument("--worst-samples", type=int, default=256, help="Monte Carlo samples seeding the worst case")
    ap.add_argument("--gain-flights", type=int, default=1000)
    args = ap.parse_args(argv)

    P = tq.VehicleParams.default()
    op = tq.hover(P)
    slow = tq.Actuators.realistic(P).replace(tau_up=P.tau_down)
    rows = []
    print(f"{'design':<22} {'alpha':>7} {'gain interval':>17} {'PM deg':>7} {'at rad/s':>8} "
          f"{'worst loop':>16} {'out alpha':>9} {'ideal':>7} {'tau_down':>8} {'s':>6}")
    for states in ("reduced", "full"):
        for dt in (None, 0.002):
            for integral in (None, ("xE", "yE", "zE")):
                d = tq.design_default(P, op, states=states, dt=dt, integral=integral)
                name = f"{states} {'LQI' if integral else 'LQR'} {'cont' if dt is None else '2 ms'}"
                m, t_in = _timed(lambda: rb.margins(d, P))
                mo = rb.margins(d, P, at="output")
                mi = rb.margins(d, P, actuators="ideal")
                ms = rb.margins(d, P, actuators=slow)
                k = int(np.argmin(m.loop_alpha))
                row = {
                    "design": name, "alpha": m.alpha, "alpha_upper": m.alpha_upper, "gain": list(m.gain),
                    "phase_deg": m.phase_deg, "omega": m.omega,
                    "worst_loop": m.channel_names[k], "worst_loop_alpha": float(m.loop_alpha[k]),
                    "worst_loop_gain": m.loop_gain[k].tolist(), "worst_loop_omega": float(m.loop_omega[k]),
                    "output_alpha": mo.alpha, "output_gain": list(mo.gain), "output_worst": mo.omega,
                    "ideal_alpha": mi.alpha, "ideal_gain": list(mi.gain), "tau_down_alpha": ms.alpha,
                    "tau_down_gain": list(ms.gain), "seconds_input": t_in,
                    "covers_half_to_double": bool(m.gain[0] <= 0.5 and m.gain[1] >= 2.0),
                }
                if not args.no_python_control:
                    import control

                    w = np.logspace(-1, math.log10(1e3 if dt is None else math.pi / dt), 200)
                    mw = rb.margins(d, P, omega=w)
                    (DM, _, _), t_pc = _timed(lambda: control.disk_margins(rb.loop_model(d, P).to_statespace(), w))
                    row.update(pc_alpha=float(DM), pc_abs_diff=abs(float(DM) - mw.alpha), seconds_pc_200=t_pc)
                rows.append(row)
                print(f"{name:<22} {m.alpha:>7.4f} [{m.gain[0]:.4f}, {m.gain[1]:.4f}] {m.phase_deg:>7.2f} "
                      f"{m.omega:>8.2f} {m.channel_names[k] + f' {m.loop_alpha[k]:.3f}':>16} {mo.alpha:>9.4f} "
                      f"{mi.alpha:>7.4f} {ms.alpha:>8.4f} {t_in:>6.2f}")
    if not args.no_python_control:
        print(f"\nlargest |alpha - python-control disk_margins| on a 200-point grid: "
              f"{max(r['pc_abs_diff'] for r in rows):.2e}")

    d = tq.design_default(P, op, states="reduced", integral=("xE", "yE", "zE"))
    R, t_r = _timed(lambda: rb.certified_region(d, P, n_samples=args.region_samples))
    print(f"\ncertified region, reduced LQI: {R!r} in {t_r:.1f} s ({R.n_evaluations} closed-loop evaluations)")
    print("  largest offset of each state alone inside: " + ", ".join(
        f"{s} {v * (180 / math.pi if s in ('phi', 'theta', 'psi') else 1):.3g}{' deg' if s in ('phi', 'theta', 'psi') else ''}"
        for s, v in R.axis_offsets.items()))
    extra = _second_wave(args, P, op, R)
    out = {
        **extra,
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "numpy": np.__version__},
        "margins": rows,
        "region": {"c": R.c, "c_sampled": R.c_sampled, "n_samples": R.n_samples, "n_evaluations": R.n_evaluations,
                   "worst_rate": R.worst_rate, "decay_rate": R.decay_rate, "remainder_max": R.remainder_max,
                   "lipschitz": R.lipschitz, "gap": R.gap, "safety": R.safety, "axis_offsets": R.axis_offsets,
                   "extents": R.extents, "seconds": t_r},
    }
    path = Path(args.output)
    atomic_write_text(path, json.dumps(out, indent=2, default=str))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
