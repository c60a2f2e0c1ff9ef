"""Benchmark: the envelope module — support evaluations/s, one hover feasibility + margin, the
1-degree (phi, theta) hover map, and the failure table of the default vehicle.

Prints a table and writes JSON (default out/bench/envelope.json). Not part of `make test`.
Targets (issue 12): >= 1e6 support evaluations/s vectorised; one hover feasibility + margin
<= 1 ms; the whole 1-degree map <= 10 s on 2 cores.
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
from tiltquad import envelope
from tiltquad.envelope.failures import case_label
from _timing import median_time, positive_int
from tiltquad._io import atomic_write_text  # temporary file + rename


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-o", "--output", default="out/bench/envelope.json")
    ap.add_argument("--repeat", type=positive_int, default=7)
    args = ap.parse_args(argv)

    P = tq.VehicleParams.default()
    ws = envelope.wrench_set(P)
    D = np.random.default_rng(0).standard_normal((1_000_000, 6))
    t_support = median_time(lambda: ws.support(D), repeat=args.repeat, inner=1)
    w = ws.hover_wrench(0.2, 0.3)
    t_contains = median_time(lambda: ws.contains(w), repeat=args.repeat, inner=200)
    t_margin = median_time(lambda: ws.margin(w), repeat=args.repeat, inner=5)
    t0 = time.perf_counter()
    env = envelope.hover_envelope(P, step_deg=1.0)
    t_map = time.perf_counter() - t0
    W = ws.hover_wrench(*np.meshgrid(np.radians(np.arange(-60, 61)), np.radians(np.arange(-60, 61))))
    W = W.reshape(-1, 6)
    t_batch = median_time(lambda: ws.margin(W), repeat=max(1, args.repeat // 3), inner=1) / len(W)
    t0 = time.perf_counter()
    rows = envelope.failure_table(P)
    t_table = time.perf_counter() - t0

    results = {
        "support evaluations per second (1e6 directions, vectorised)": 1e6 / t_support,
        "one hover feasibility (contains), s": t_contains,
        "one hover margin, s": t_margin,
        "one hover feasibility + margin, s": t_contains + t_margin,
        "hover margin per point, batched (121 x 121), s": t_batch,
        "1 deg (phi, theta) map (181 x 181), s": t_map,
        "failure table (22 cases), s": t_table,
    }
    width = max(len(n) for n in results)
    print(f"{'measure':<{width}}  {'value':>12}")
    print("-" * (width + 14))
    for name, v in results.items():
        print(f"{name:<{width}}  {v:>12.4g}")
    print(f"\nnominal max pitch {math.degrees(env.max_pitch):.6f} deg, closed form "
          f"{math.degrees(math.atan(P.l * P.kp / (2 * P.b))):.6f} deg; best margin {env.best_margin:.4f} "
          f"at (phi, theta) = ({math.degrees(env.best_attitude[0]):.1f}, {math.degrees(env.best_attitude[1]):.1f}) deg")
    print(f"\n{'case':<36} {'kind':<15} {'strict margin':>13} {'attitude (deg)':>18} {'relaxed margin':>14} {'spin (rad/s)':>12}")
    table = []
    for c in rows:
        label = case_label(envelope.wrench_set(P, failed_rotors=c.failed_rotors,
                                                         stuck_tilts=dict(c.stuck_tilts)))
        att = "" if c.strict is None else "{:.2f}, {:.2f}".format(*np.degrees(c.strict.attitude[:2]))
        sm = "" if c.strict is None else f"{c.strict_margin:.4f}"
        rm = "" if c.relaxed is None else f"{c.relaxed_margin:.4f}"
        sp = "" if c.relaxed is None else f"{c.relaxed.spin_rate:.2f}"
        print(f"{label:<36} {c.kind:<15} {sm:>13} {att:>18} {rm:>14} {sp:>12}")
        table.append(c.to_dict())

    from tiltquad.sim.faults import run_failure_scenario

    print(f"\n{'recovery':<18} {'K':>2} {'status':<10} {'alt loss m':>10} {'pos err m':>10} {'att err deg':>11} "
          f"{'at s':>6} {'targets':>7}")
    recovery = []
    for name in ("servo-stuck", "rotor-failure"):
        for k in range(1, 5):
            r = run_failure_scenario(name, P, rotor=k, record_every=10)
            rec = dict(r.metrics["recovery"], scenario=name, rotor=k, status=r.trajectory.status.value)
            recovery.append(rec)
            print(f"{name:<18} {k:>2} {rec['status']:<10} {rec['altitude_loss_m']:>10.4g} {rec['position_error_m']:>10.4g} "
                  f"{rec['attitude_error_deg']:>11.4g} {rec['evaluated_at_s']:>6.3f} {str(rec['targets_met']):>7}")

    out = {
        "recovery": recovery,
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "numpy": np.__version__},
        "results": results,
        "max_pitch_rad": env.max_pitch,
        "failure_table": table,
    }
    path = Path(args.output)
    atomic_write_text(path, json.dumps(out, indent=2, default=str))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
