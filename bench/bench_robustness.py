"""Benchmark and table: disk margins of the default designs and the certified region of attraction.

For the default vehicle at level hover, the eight default designs (seed / full layout,
continuous / dt = 2 ms, LQR / LQI on xE, yE, zE): the simultaneous and worst loop-at-a-time input
disk margins (realistic actuators, skew 0), the output margin, the same with ideal actuators and
with the slower rotor time constant (tau_down), the time each call takes, and the agreement with
python-control's ``disk_margins`` on the same grid; then :func:`tiltquad.robustness.certified_region`
of the seed LQI. Prints a table and writes JSON (default out/bench/robustness.json). Not part of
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


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-o", "--output", default="out/bench/robustness.json")
    ap.add_argument("--region-samples", type=int, default=2**14)
    ap.add_argument("--no-python-control", action="store_true", help="skip the python-control comparison")
    args = ap.parse_args(argv)

    P = tq.VehicleParams.default()
    op = tq.hover(P)
    slow = tq.Actuators.realistic(P).replace(tau_up=P.tau_down)
    rows = []
    print(f"{'design':<22} {'alpha':>7} {'gain interval':>17} {'PM deg':>7} {'at rad/s':>8} "
          f"{'worst loop':>16} {'out alpha':>9} {'ideal':>7} {'tau_down':>8} {'s':>6}")
    for states in ("seed", "full"):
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

    d = tq.design_default(P, op, states="seed", integral=("xE", "yE", "zE"))
    R, t_r = _timed(lambda: rb.certified_region(d, P, n_samples=args.region_samples))
    print(f"\ncertified region, seed LQI: {R!r} in {t_r:.1f} s ({R.n_evaluations} closed-loop evaluations)")
    print("  largest offset of each state alone inside: " + ", ".join(
        f"{s} {v * (180 / math.pi if s in ('phi', 'theta', 'psi') else 1):.3g}{' deg' if s in ('phi', 'theta', 'psi') else ''}"
        for s, v in R.axis_offsets.items()))
    out = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "numpy": np.__version__},
        "margins": rows,
        "region": {"c": R.c, "c_sampled": R.c_sampled, "n_samples": R.n_samples, "n_evaluations": R.n_evaluations,
                   "worst_rate": R.worst_rate, "decay_rate": R.decay_rate, "remainder_max": R.remainder_max,
                   "lipschitz": R.lipschitz, "gap": R.gap, "safety": R.safety, "axis_offsets": R.axis_offsets,
                   "extents": R.extents, "seconds": t_r},
    }
    path = Path(args.output)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2, default=str))
    tmp.replace(path)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
