"""Run every benchmark in one go (`make bench`) and print one summary table with the ratios.

Writes each benchmark's JSON under out/bench/ and out/bench/summary.json. Not part of `make test`.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from tiltquad._io import atomic_write_text  # temporary file + rename

HERE = Path(__file__).resolve().parent
OUT = Path("out/bench")


def _run(script: str, *args: str) -> dict:
    code = subprocess.run([sys.executable, str(HERE / script), *args]).returncode
    if code != 0:  # a benchmark that checks its targets exits 1 when one is missed; its JSON says which
        print(f"\n{script} exited {code} (a target missed, see its table)")
    name = {"bench_linear.py": "linear", "bench_kernel.py": "kernel", "bench_batch.py": "batch",
            "bench_peers.py": "peers", "bench_envelope.py": "envelope",
            "bench_report.py": "report", "bench_robustness.py": "robustness",
            "bench_single.py": "single", "bench_pose.py": "pose",
            "bench_allocation.py": "allocation"}[script]
    return json.loads((OUT / f"{name}.json").read_text())


def _ours(batch: dict, n: int) -> float:
    return next(r["vehicle_steps_per_s"] for r in batch["closed_loop"] if r["n"] == n)


def _peer(peers: dict, peer: str, n: int, contains: str = "") -> float | None:
    rates = [r["rate"] for r in peers["summary"] if r["peer"] == peer and r["n"] == n and contains in r["name"]]
    return max(rates) if rates else None


def ratios(res: dict) -> list[dict]:
    """Our figure / the peer's, same machine, same run (closed loop, RK4, dt = 1 ms)."""
    b, p, lin = res["batch"], res["peers"], res["linear"]["seconds_median"]
    rows = []
    for n in (1, 1000, 10000, 100000):
        for peer, tag in (("crazyflow", "float32"), ("numpy", "")):
            theirs = _peer(p, peer, n, tag)
            if theirs:
                rows.append({"what": f"simulate_batch vs {peer} {tag}".strip(), "n": n, "ours": _ours(b, n),
                             "theirs": theirs, "ratio": _ours(b, n) / theirs})
    pc = _peer(p, "python-control", 1, "inside the update")
    if pc:
        rows.append({"what": "one vehicle vs python-control input_output_response", "n": 1, "ours": _ours(b, 1),
                     "theirs": pc, "ratio": _ours(b, 1) / pc})
    rows.append({"what": "linearize: python-control FD time / tiltquad exact time", "n": 1,
                 "ours": lin["tiltquad linearize (exact, full, 10 deg pitch)"],
                 "theirs": lin["python-control linearize (finite differences)"],
                 "ratio": res["linear"]["ratio_linearize_pc_over_tq"]})
    rows.append({"what": "trim: python-control find_operating_point time / tiltquad trim time", "n": 1,
                 "ours": lin["tiltquad trim (10 deg pitched hover)"],
                 "theirs": lin["python-control find_operating_point (8 free inputs, 10 deg pitch)"],
                 "ratio": res["linear"]["ratio_trim_pc_over_tq"]})
    print(f"\n{'comparison':<62} {'N':>7} {'ours':>12} {'peer':>12} {'ratio':>9}")
    for r in rows:
        print(f"{r['what']:<62} {r['n']:>7} {r['ours']:>12.4g} {r['theirs']:>12.4g} {r['ratio']:>8.1f}x")
    big = [r for r in b["closed_loop"] if r["n"] == 100000][0]
    print(f"\nsimulate_batch at N = 1e5: {big['vehicle_steps_per_s'] / 1e6:.1f}M vehicle-steps/s, "
          f"{100 * big['fraction_of_peak']:.0f} % of the FP64 peak (166 GFLOP/s: 2 cores x AVX-512 FMA; "
          f"flops counted from the generated code)")
    return rows


def main() -> int:
    quick = "--quick" in sys.argv
    results = {
        "linear": _run("bench_linear.py"),
        "kernel": _run("bench_kernel.py"),
        "batch": _run("bench_batch.py"),
        "peers": _run("bench_peers.py", *(["--quick"] if quick else [])),
        "envelope": _run("bench_envelope.py"),
        "report": _run("bench_report.py"),
        "robustness": _run("bench_robustness.py"),
        "single": _run("bench_single.py"),
        "pose": _run("bench_pose.py"),
        "allocation": _run("bench_allocation.py", "--n", "20000", "--n-best", "300"),
    }
    results["ratios"] = ratios(results)
    atomic_write_text(OUT / "summary.json", json.dumps(results, indent=2, default=str))
    print(f"\nall results: {OUT / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
