"""The flight report's size and its time to interactive in headless Chromium.

Builds the demo report (the flights of ``tiltquad demo``: translate-level and hover-recovery, LQR,
realistic actuators) under out/bench/report/, or takes ``--report PATH`` (an existing page), and
opens it from disk ``--repeat`` times in Debian's Chromium (``/usr/bin/chromium`` through
Playwright; never a downloaded browser; every non-local request aborted and counted).

Time to interactive: from ``page.goto`` to ``body[data-interactive=true]``, which report.js sets
once plotly.js is loaded and the figures in view are drawn (a page without that mark, such as an
older report, counts when every figure is drawn). Also printed: the time until
``body[data-ready=true]`` (every figure of the page, the 3D viewers included, drawn in the
background one at a time), and the page's bytes by part (plotly.js, figure data, the rest). Prints a table and writes out/bench/report.json.

    python bench/bench_report.py [--report out/report.html] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import sys
import time
from pathlib import Path
from tiltquad._io import atomic_write_text  # temporary file + rename

from _timing import positive_int

OUT = Path("out/bench")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--disable-default-apps", "--disable-extensions", "--no-pings", "--mute-audio",
        "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
LOCAL = ("file:", "data:", "blob:", "about:")


def _chromium() -> str:
    for path in (os.environ.get("TILTQUAD_CHROMIUM"), "/usr/lib/chromium/chromium", shutil.which("chromium")):
        if path and os.path.isfile(path) and os.access(path, os.X_OK):
            return path
    sys.exit("no Chromium found (apt-get install chromium, or set TILTQUAD_CHROMIUM)")


def build_demo_report(folder: Path) -> Path:
    """The demo's two flights and their report, written under ``folder``."""
    from tiltquad.params import VehicleParams
    from tiltquad.report import build_report, write_run
    from tiltquad.sim.scenarios import run_scenario

    P = VehicleParams.default()
    dirs = [write_run(run_scenario(name, P, controller="lqr"), P, folder / name, force=True)
            for name in ("translate-level", "hover-recovery")]
    return build_report(dirs, params=P, out=folder)


def parts(html: str) -> dict[str, int]:
    """Bytes of the page by part: the plotly.js bundle, the figure data, everything else."""
    sizes = {"plotly_js": 0, "figures": 0}
    for m in re.finditer(r"<script([^>]*)>(.*?)</script>", html, re.S):
        n = len(m.group(2).encode("utf-8"))
        attrs = m.group(1)
        if "tq-plotly-js" in attrs or (not attrs.strip() and n > 1_000_000):
            sizes["plotly_js"] += n
        elif "application/" in attrs:
            sizes["figures"] += n
    sizes["total"] = len(html.encode("utf-8"))
    sizes["rest"] = sizes["total"] - sizes["plotly_js"] - sizes["figures"]
    return sizes


def open_once(browser, path: Path) -> dict:
    context = browser.new_context(viewport={"width": 1280, "height": 900}, service_workers="block")
    outside: list[str] = []
    errors: list[str] = []

    def route(r):
        if r.request.url.startswith(LOCAL):
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    context.route("**/*", route)
    page = context.new_page()
    page.on("pageerror", lambda e: errors.append(str(e)))
    t0 = time.monotonic()
    page.goto(path.as_uri())
    page.wait_for_selector("body[data-interactive=true], body[data-ready=true]", state="attached", timeout=120_000)
    first = time.monotonic() - t0
    page.wait_for_selector("body[data-ready=true]", state="attached", timeout=120_000)
    ready = time.monotonic() - t0
    dom = page.evaluate("performance.getEntriesByType('navigation')[0].domContentLoadedEventEnd / 1000")
    # The page's own clock (ms since navigation start) where it records them: no polling delay.
    marks = page.evaluate("[document.body.dataset.interactiveMs, document.body.dataset.readyMs]")
    first = float(marks[0]) / 1000 if marks[0] else first
    ready = float(marks[1]) / 1000 if marks[1] else ready
    n_fig = page.locator("[data-drawn=true]").count()
    context.close()
    return {"dom_content_loaded_s": dom, "interactive_s": first, "all_figures_drawn_s": ready, "figures": n_fig,
            "outside_requests": len(outside), "errors": errors}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", type=Path, default=None, help="an existing report.html (default: build the demo's)")
    ap.add_argument("--repeat", type=positive_int, default=3)
    a = ap.parse_args()
    from playwright.sync_api import sync_playwright

    path = a.report.resolve() if a.report else build_demo_report(OUT / "report").resolve()
    html = path.read_text("utf-8")
    size = parts(html)
    runs = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=_chromium(), args=ARGS, headless=True)
        for _ in range(a.repeat):
            runs.append(open_once(browser, path))
        browser.close()
    med = {k: statistics.median(r[k] for r in runs)
           for k in ("dom_content_loaded_s", "interactive_s", "all_figures_drawn_s")}
    print(f"report {path}")
    print(f"{'part':<28} {'MB':>8}")
    for k in ("plotly_js", "figures", "rest", "total"):
        print(f"{k:<28} {size[k] / 1e6:>8.3f}")
    print(f"\n{'headless Chromium (median of ' + str(len(runs)) + ')':<40} {'s':>7}")
    for k, v in med.items():
        print(f"{k:<40} {v:>7.2f}")
    print(f"figures drawn: {runs[-1]['figures']}, requests outside the file: {sum(r['outside_requests'] for r in runs)}, "
          f"page errors: {sum(len(r['errors']) for r in runs)}")
    result = {"report": str(path), "bytes": size, "median": med, "runs": runs,
              "targets": {"total_bytes_max": 3_000_000, "interactive_s_max": 3.0}}
    atomic_write_text(OUT / "report.json", json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
