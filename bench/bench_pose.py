"""Benchmark: full-pose flight (issue 15) — pose-circle and pose-inspect, tilt-rotor vs locked tilts.

Flies each scenario with realistic actuators (RK4 at 1 kHz, controller at 500 Hz): the tilt-rotor
vehicle with the exact feedforward and the scheduled LQR (tiltquad.control.schedule) or the
time-varying LQR along the trajectory, and the same
position and heading as a standard quadcopter (tilts locked at 0, same design method, attitude from
differential flatness). Errors are measured against the *pose* (position and attitude). Each is
flown with the quasi-static model and with ``fidelity="full"`` (reaction torques, J(alpha),
second-order tilt servos; the feedforward is corrected for it). Prints a table, checks the targets (RMS position <= 1 cm, RMS attitude <=
0.5 deg, no bound violated, saturated <= 5 % of the time) and writes JSON (default
out/bench/pose.json). Not part of `make test`.

``--campaign N`` (default 1000, 0 skips) then runs the Monte Carlo of ``pose-circle``
(``montecarlo.special.pose_campaign``: scheduled LQI, ``"full"``, ``uncertainty-default``)
twice on the same samples: joined from each start over 2 s (the default) and commanded from
t = 0 (``join=0``), with the target ≥ 99 % success (RMS ≤ 3 cm) at ≥ 5M vehicle-steps/s.
"""

from __future__ import annotations

import argparse
import inspect
import itertools
import json
import platform
import sys
import time
from pathlib import Path

import tiltquad as tq
from tiltquad._io import atomic_write_text
from tiltquad.reference.scenarios import POSE_SCENARIOS, run_pose

TARGETS = {"rms_position_error_m": 0.01, "rms_attitude_error_deg": 0.5, "saturated_fraction": 0.05}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/bench/pose.json")
    ap.add_argument("--campaign", type=int, default=1000, help="flights of the pose-circle Monte Carlo (0: none)")
    ap.add_argument("--skip-flights", action="store_true", help="only the Monte Carlo")
    args = ap.parse_args(argv)
    P = tq.VehicleParams.default()
    fidelities = ["quasi-static"]
    if "fidelity" in inspect.signature(tq.simulate).parameters:
        fidelities.append("full")
    rows, ok = [], True
    flights = (("scheduled", False), ("tvlqr", False), ("scheduled", True))
    for fidelity, name, (controller, locked) in itertools.product(fidelities, POSE_SCENARIOS,
                                                                  () if args.skip_flights else flights):
        t0 = time.perf_counter()
        _, m = run_pose(name, P, locked_tilts=locked, fidelity=fidelity, controller=controller)
        m.update(scenario=name, vehicle="locked tilts" if locked else f"tilt {controller}", fidelity=fidelity,
                 wall_s=round(time.perf_counter() - t0, 2))
        if not locked:
            m["targets_met"] = (m["status"] == "completed" and not m["bounds_violated"]
                                and all(m[k] <= v for k, v in TARGETS.items()))
            ok &= m["targets_met"]
        rows.append(m)
    print(f"{'fidelity':<13} {'scenario':<13} {'vehicle':<16} {'RMS pos [cm]':>12} {'max pos [cm]':>12} {'RMS att [deg]':>13} "
          f"{'max att [deg]':>13} {'sat %':>6} {'peak tilt':>9}  targets")
    for m in rows:
        print(f"{m['fidelity']:<13} {m['scenario']:<13} {m['vehicle']:<16} {100 * m['rms_position_error_m']:12.4f} "
              f"{100 * m['max_position_error_m']:12.4f} {m['rms_attitude_error_deg']:13.4f} "
              f"{m['max_attitude_error_deg']:13.4f} {100 * m['saturated_fraction']:6.2f} {m['peak_tilt_deg']:9.2f}  "
              f"{'' if 'targets_met' not in m else ('met' if m['targets_met'] else 'MISSED')}")
    campaigns = []
    if args.campaign > 0:
        from tiltquad.montecarlo.special import POSE_JOIN_S, pose_campaign

        print(f"\n{'pose-circle Monte Carlo':<26} {'n':>6} {'success %':>10} {'Wilson 95 %':>15} {'RMS p50 [cm]':>12} "
              f"{'max [cm]':>9} {'steps/s':>9} {'setup [s]':>9} {'batch [s]':>9}  target")
        for join in (POSE_JOIN_S, 0.0):
            c = pose_campaign(args.campaign, join=join)
            sm, tm = c.summary, c.summary["timing"]
            met = sm["rate"] >= 0.99 and tm["vehicle_steps_per_s"] >= 5e6
            ok &= met or not join
            lo, hi = sm["wilson_95"]
            label = f"joined over {join:g} s" if join else "from t = 0 (no join)"
            print(f"{label:<26} {sm['n']:>6} {100 * sm['rate']:10.2f} {f'[{100 * lo:.1f}, {100 * hi:.1f}]':>15} "
                  f"{100 * sm['rms_position_error_m']['p50']:12.3f} {100 * sm['rms_position_error_m']['max']:9.3f} "
                  f"{tm['vehicle_steps_per_s']:9.3g} {tm['setup_s']:9.1f} {tm['batch_s']:9.2f}  {'met' if met else 'MISSED'}")
            if sm.get("success_ceiling"):
                print(f"{'':<26} at most {100 * sm['success_ceiling']['rate']:.2f} % can succeed from these starts "
                      "(pose_rms_floor)")
            campaigns.append({k: sm[k] for k in ("n", "k", "rate", "wilson_95", "rms_position_error_m", "join_s",
                                                 "success_ceiling", "timing")} | {"targets_met": met})
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps({"fidelities": fidelities, "targets": TARGETS, "rows": rows, "campaigns": campaigns,
                                       "python": platform.python_version(), "machine": platform.machine()}, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
