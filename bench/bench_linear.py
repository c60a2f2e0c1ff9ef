"""Benchmark: exact `linearize` and `trim` against python-control's finite-difference
`linearize` and `find_operating_point` on the same model (`tq.dynamics`), in one run.

Prints a table and writes JSON (default out/bench/linear.json). Not part of `make test`.
Each figure is the median over many calls after a warm-up (the SymPy derivation of the exact
Jacobians is paid once per process and reported separately).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import control
import numpy as np

import tiltquad as tq
from tiltquad import symbolic
from _timing import median_time, positive_int
from tiltquad._io import atomic_write_text  # temporary file + rename


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-o", "--output", default="out/bench/linear.json")
    ap.add_argument("--repeat", type=positive_int, default=21)
    args = ap.parse_args(argv)

    P = tq.VehicleParams.default()
    pitch = (0.0, math.radians(10.0), 0.0)

    t0 = time.perf_counter()
    symbolic.jacobian_function()
    first_derivation = time.perf_counter() - t0

    op_hover = tq.hover(P)
    op_pitch = tq.trim(P, attitude=pitch)

    # python-control: the same model as a NonlinearIOSystem (params passed through the closure)
    sys_ = control.nlsys(lambda t, x, u, params: tq.dynamics(x, u, P), None, states=12, inputs=8,
                         outputs=12, name="tiltquad")
    # find_operating_point with the 8 inputs free, the state fixed at the pitched attitude and all
    # derivatives required to vanish; initial guess: the level-hover input.
    def pc_trim():
        return control.find_operating_point(sys_, op_pitch.x, op_hover.u, ix=list(range(12)),
                                            root_method="lm")

    xeq, ueq = pc_trim()
    pc_trim_residual = float(np.abs(tq.dynamics(xeq, ueq, P)).max())

    rows = [
        ("tiltquad linearize (exact, full, level hover)", lambda: tq.linearize(P, op_hover, states="full"), 2000),
        ("tiltquad linearize (exact, reduced, level hover)", lambda: tq.linearize(P, op_hover, states="reduced"), 2000),
        ("tiltquad linearize (exact, full, 10 deg pitch)", lambda: tq.linearize(P, op_pitch, states="full"), 2000),
        ("symbolic.jacobian_function alone", lambda: symbolic.jacobian_function()(op_pitch.x, op_pitch.u, P), 2000),
        ("python-control linearize (finite differences)", lambda: sys_.linearize(op_pitch.x, op_pitch.u), 200),
        ("tiltquad trim (level hover, closed form)", lambda: tq.trim(P), 1000),
        ("tiltquad trim (10 deg pitched hover)", lambda: tq.trim(P, attitude=pitch), 1000),
        ("tiltquad trim (3 m/s forward)", lambda: tq.trim(P, velocity=(3.0, 0.0, 0.0)), 1000),
        ("python-control find_operating_point (8 free inputs, 10 deg pitch)", pc_trim, 5),
    ]
    results = {}
    for name, fn, inner in rows:
        results[name] = median_time(fn, repeat=args.repeat, inner=inner)

    lin_pc = sys_.linearize(op_pitch.x, op_pitch.u)
    lin_tq = tq.linearize(P, op_pitch, states="full")
    fd_error = float(np.abs(lin_pc.B - lin_tq.B).max() / np.abs(lin_tq.B).max())

    width = max(len(n) for n in results)
    print(f"{'operation':<{width}}  {'median':>12}")
    print("-" * (width + 14))
    for name, t in results.items():
        print(f"{name:<{width}}  {t * 1e6:>9.1f} us")
    ratio_lin = results["python-control linearize (finite differences)"] / results["tiltquad linearize (exact, full, 10 deg pitch)"]
    ratio_trim = results["python-control find_operating_point (8 free inputs, 10 deg pitch)"] / results["tiltquad trim (10 deg pitched hover)"]
    print(f"\nfirst Jacobian derivation + compilation (once per process): {first_derivation:.2f} s")
    print(f"exact linearize is {ratio_lin:.0f}x faster than python-control's finite differences "
          f"(whose B differs from the exact B by {fd_error:.1e} relative)")
    print(f"trim is {ratio_trim:.0f}x faster than find_operating_point "
          f"(whose residual is {pc_trim_residual:.1e}; tiltquad's {op_pitch.residual:.1e})")

    out = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                    "numpy": np.__version__, "control": control.__version__},
        "seconds_median": results,
        "first_derivation_s": first_derivation,
        "ratio_linearize_pc_over_tq": ratio_lin,
        "ratio_trim_pc_over_tq": ratio_trim,
        "pc_linearize_B_relative_error": fd_error,
        "pc_trim_residual": pc_trim_residual,
        "tq_trim_residual": op_pitch.residual,
    }
    path = Path(args.output)
    atomic_write_text(path, json.dumps(out, indent=2))
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
