"""The report in a real browser: headless Chromium (Debian's ``chromium``, driven by Playwright;
never a downloaded browser) opens ``report.html`` from disk and checks that it draws, plays and
stays offline, that its Content-Security-Policy reports no violation, that names carrying markup
in a result folder show as text and run nothing, and that the policy blocks a script or an inline
event handler that reached the page anyway. Skipped, with the reason, where Chromium or
Playwright is missing.

The screenshot of the 3D viewer is saved as ``out/report_screenshot.png`` for a person to look at.
"""

from __future__ import annotations

import io
import math
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCREENSHOT = ROOT / "out" / "report_screenshot.png"

sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed (pip install playwright)")
pytest.importorskip("PIL", reason="Pillow is needed to inspect screenshots")
from PIL import Image  # noqa: E402

from test_report import make_flight  # noqa: E402
from test_report_security import IMG, SCRIPT, make_evil_flight, make_montecarlo  # noqa: E402
from tiltquad.report import build_report  # noqa: E402


def _chromium() -> str | None:
    """The system Chromium binary (Debian ships a wrapper script at /usr/bin/chromium)."""
    env = os.environ.get("TILTQUAD_CHROMIUM")
    candidates = [env] if env else ["/usr/lib/chromium/chromium", shutil.which("chromium"), shutil.which("chromium-browser")]
    for path in candidates:
        if path and os.path.isfile(path) and os.access(path, os.X_OK):
            return path
    return None


CHROMIUM = _chromium()
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no Chromium found: install Debian's package (apt-get install chromium) "
                             "or set TILTQUAD_CHROMIUM; Playwright's own browser download is never used")

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--disable-default-apps", "--disable-extensions", "--no-pings", "--mute-audio",
        # WebGL without a GPU: SwiftShader, Chromium's CPU renderer (plotly's 3D scene needs WebGL).
        "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
LOCAL = ("file:", "data:", "blob:", "about:")


@pytest.fixture(scope="module")
def page_report(tmp_path_factory):
    base = tmp_path_factory.mktemp("browser")
    dirs = [make_flight(base / "sideways"), make_flight(base / "short", name="short hop", files="summary",
                                                        t_final=2.0, y1=0.5)]
    return build_report(dirs, out=base / "out")


#: Records the page's Content-Security-Policy violations (run before any of the page's scripts).
CSP_PROBE = """window.__tqCsp = [];
document.addEventListener('securitypolicyviolation',
    e => window.__tqCsp.push(e.effectiveDirective + ' ' + (e.blockedURI || '') + ' ' + (e.sample || '')));"""


@pytest.fixture(scope="module")
def chromium():
    pw = sync_api.sync_playwright().start()
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
    yield browser
    browser.close()
    pw.stop()


class Opened:
    """A page opened from disk, with what it logged, tried to fetch and the dialogs it raised."""

    def __init__(self, browser, path: Path, *, wait_ready: bool = True):
        self.context = browser.new_context(viewport={"width": 1280, "height": 900}, service_workers="block")
        self.page = page = self.context.new_page()
        self.errors: list[str] = []
        self.outside: list[str] = []
        self.dialogs: list[str] = []
        page.on("console", lambda m: self.errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))
        page.on("dialog", lambda d: (self.dialogs.append(d.message), d.dismiss()))
        page.add_init_script(CSP_PROBE)

        def route(r):
            if r.request.url.startswith(LOCAL):
                r.continue_()
            else:
                self.outside.append(r.request.url)
                r.abort()

        self.context.route("**/*", route)
        page.on("request", lambda req: None if req.url.startswith(LOCAL) else self.outside.append(req.url))
        t0 = time.monotonic()
        page.goto(path.as_uri())
        if wait_ready:
            page.wait_for_selector("body[data-ready=true]", timeout=90_000)
        self.load_s = time.monotonic() - t0

    def csp_violations(self) -> list[str]:
        return self.page.evaluate("window.__tqCsp")

    def close(self):
        self.context.close()


@pytest.fixture(scope="module")
def opened(chromium, page_report):
    o = Opened(chromium, page_report)
    yield o
    o.close()


@pytest.fixture(scope="module")
def browser_page(opened):
    """A loaded page plus what it logged and what it tried to fetch."""
    return opened.page, opened.errors, opened.outside, opened.load_s


def _png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=np.float64)


def _near(img: np.ndarray, rgb, tol: float = 40.0) -> int:
    """Number of pixels within ``tol`` (sum of channel differences) of a colour."""
    return int((np.abs(img - np.asarray(rgb, dtype=float)).sum(axis=2) < tol).sum())


def _time_shown(viewer) -> float:
    text = viewer.locator(".tq-time").inner_text()
    m = re.fullmatch(r"t = (-?[0-9.]+) s", text.strip())
    assert m, text
    return float(m.group(1))


def _wait_drawn(page, viewer_id: str, frame: int, timeout_s: float = 20.0) -> None:
    page.wait_for_function("([id, f]) => document.getElementById(id).dataset.drawnFrame === String(f)",
                           arg=[viewer_id, frame], timeout=timeout_s * 1000)


def _body_centre(page, viewer_id: str) -> np.ndarray:
    """Mean of the body box's vertices as plotly currently holds them (inertial, m)."""
    xyz = page.evaluate("""(id) => {
        const gd = document.querySelector('#' + id + ' .tq-viewer-plot');
        const tr = gd._fullData.find(t => t.name === 'body');
        const mean = a => Array.from(a).reduce((s, v) => s + v, 0) / a.length;
        return [mean(tr.x), mean(tr.y), mean(tr.z)];
    }""", viewer_id)
    return np.array(xyz)


def test_page_loads_without_errors_and_stays_offline(browser_page, opened):
    page, errors, outside, load_s = browser_page
    assert errors == []
    assert opened.csp_violations() == [] and opened.dialogs == []
    assert outside == [], f"the page tried to reach the network: {outside[:5]}"
    assert page.locator(".tq-plot[data-drawn=true]").count() == page.locator(".tq-plot").count() > 5
    assert page.locator(".tq-viewer[data-drawn=true]").count() == 2
    assert page.locator("math").count() > 30
    assert load_s < 90  # a sanity bound, not a benchmark (about 10 s here)


def test_3d_scene_draws_plays_and_follows_the_slider(browser_page):
    page, errors, _, _ = browser_page
    viewer = page.locator("#viewer-0")
    plot = viewer.locator(".tq-viewer-plot")
    viewer.scroll_into_view_if_needed()
    last = int(viewer.locator(".tq-slider").get_attribute("max"))
    assert 100 <= last < 200

    # Non-blank WebGL: hide the (SVG) legend so only the 3D scene is left, and look at its pixels.
    page.evaluate("() => Plotly.relayout(document.querySelector('#viewer-0 .tq-viewer-plot'), {showlegend: false})")
    page.wait_for_timeout(300)
    start = _png(plot.screenshot())
    assert start.std() > 5, "the 3D scene looks blank"
    assert (np.abs(start - start[2, 2]).sum(axis=2) > 60).mean() > 0.01  # plenty differs from the background
    # ...and among it the vehicle's own colours, which only WebGL draws with the legend hidden.
    assert _near(start, (255, 127, 14)) > 30, "no thrust vectors (orange) in the 3D scene"
    assert _near(start, (214, 39, 40)) > 10, "no arm 1 (red) in the 3D scene"

    # The slider moves the vehicle: about 2 m along y_E at the end of the sideways flight.
    c0 = _body_centre(page, "viewer-0")
    viewer.locator(".tq-slider").fill(str(last))
    _wait_drawn(page, "viewer-0", last)
    c1 = _body_centre(page, "viewer-0")
    assert c1[1] - c0[1] == pytest.approx(2.0, abs=0.15) and abs(c1[0] - c0[0]) < 0.1
    assert _time_shown(viewer) == pytest.approx(5.0, abs=0.01)
    end = _png(plot.screenshot())
    assert np.abs(end - start).sum(axis=2).__gt__(60).mean() > 0.002, "the picture did not change"

    # Mid-flight, with the rotors tilted: the screenshot a person looks at (legend back on).
    page.evaluate("() => Plotly.relayout(document.querySelector('#viewer-0 .tq-viewer-plot'), {showlegend: true})")
    mid = last * 7 // 20
    viewer.locator(".tq-slider").fill(str(mid))
    _wait_drawn(page, "viewer-0", mid)
    page.wait_for_timeout(200)
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    viewer.screenshot(path=str(SCREENSHOT))

    # Play advances the time shown; pause stops it. (Rates depend on the machine's load, so only
    # the advance and the 2x/0.5x ratio are checked, with a wide margin; the slow speeds keep the
    # 2 s flight from ending by itself between a check and the next click on a loaded machine.)
    viewer.locator(".tq-speed").select_option("0.5")
    viewer.locator(".tq-slider").fill("0")
    _wait_drawn(page, "viewer-0", 0)
    assert _time_shown(viewer) == 0.0
    viewer.locator(".tq-play").click()
    page.wait_for_timeout(1500)
    t_play = _time_shown(viewer)
    assert 0.0 < t_play < 1.5 and viewer.get_attribute("data-playing") == "true"
    viewer.locator(".tq-play").click()
    assert viewer.get_attribute("data-playing") == "false"
    t_paused = _time_shown(viewer)
    page.wait_for_timeout(500)
    assert _time_shown(viewer) == t_paused

    # The speed control: at 2x the flight time advances about four times as fast as at 0.5x.
    viewer.locator(".tq-speed").select_option("2")
    viewer.locator(".tq-slider").fill("0")
    viewer.locator(".tq-play").click()
    page.wait_for_timeout(700)
    t_fast = _time_shown(viewer)
    viewer.locator(".tq-play").click()
    assert t_fast / 0.7 > 2.0 * (t_play / 1.5), (t_fast, t_play)
    assert errors == []


def test_markup_in_result_files_shows_as_text_and_runs_nothing(chromium, tmp_path):
    # State and input names, summary texts and Monte Carlo names carrying </script><script>,
    # <img onerror> and javascript: links (see test_report_security.make_evil_flight).
    dirs = [make_evil_flight(make_flight(tmp_path / "src", files="all", t_final=1.0), tmp_path / "evil"),
            make_montecarlo(tmp_path / "mc", text=IMG)]
    path = build_report(dirs, out=tmp_path / "out")
    o = Opened(chromium, path)
    try:
        page = o.page
        page.evaluate("() => window.tiltquadReport.renderAll()")
        page.wait_for_timeout(300)
        assert o.dialogs == [] and o.errors == [] and o.outside == []
        assert o.csp_violations() == []  # escaping stopped it before the policy had to
        assert page.evaluate("document.querySelectorAll('img, a[href^=javascript], [onerror]').length") == 0
        assert page.evaluate("document.scripts.length") == path.read_text().count("<script")
        body = page.evaluate("document.body.innerText")
        assert IMG in body and SCRIPT in body  # shown as the text it is
        # plotly shows the names as text too (the gain matrix's axis labels are SVG text).
        svg_text = page.evaluate("Array.from(document.querySelectorAll('.xtick text, .ytick text'))"
                                 ".map(t => t.textContent)")
        assert IMG in svg_text and SCRIPT in svg_text
        assert page.locator(".tq-viewer[data-drawn=true]").count() == 1
    finally:
        o.close()


def test_the_policy_blocks_a_script_or_handler_that_slipped_through(chromium, page_report, tmp_path):
    # As if an escaping slip let markup through: the policy must still stop it.
    text = page_report.read_text("utf-8")
    slip = ('<img src="data:," onerror="alert(1)"><script>alert(2)</script>'
            '<a id="js" href="javascript:alert(3)">x</a><div onclick="alert(4)" id="clk">y</div>')
    bad = tmp_path / "slipped.html"
    bad.write_text(text.replace("<main>", "<main>" + slip, 1), "utf-8")
    o = Opened(chromium, bad)
    try:
        o.page.click("#js")
        o.page.click("#clk")
        o.page.wait_for_timeout(300)
        assert o.dialogs == []
        blocked = o.csp_violations()
        # onerror and onclick (script-src-attr), the <script> and the javascript: URL (script-src-elem)
        assert sorted(v.split()[0] for v in blocked) == ["script-src-attr"] * 2 + ["script-src-elem"] * 2, blocked
        assert o.outside == []
        # ...while the page's own scripts, allowed by their hashes, still drew everything.
        assert o.page.locator(".tq-plot[data-drawn=true]").count() == o.page.locator(".tq-plot").count() > 5
    finally:
        o.close()


def test_no_equation_is_cut_at_the_page_width(browser_page):
    """Every equation fits its box (eq. 18's 3x3 products go on two lines instead of overflowing)."""
    page, _, _, _ = browser_page
    wide = page.evaluate("""() => [...document.querySelectorAll('.eq')]
        .filter(e => e.scrollWidth > e.clientWidth + 1).map(e => e.id)""")
    assert wide == []
    assert page.locator("#eq-18 math").count() == 2


def test_stopped_rotor_and_ghost_vehicle_in_the_browser(chromium, tmp_path):
    """A flight whose rotor 3 stops at 2 s and that carries a pose reference: plotly.js itself, after
    the slider moves past the failure, holds rotor 3's disc grey and no thrust for it (and before,
    its own colour and a thrust), and draws the ghost body at the reference position."""
    import json

    from test_report_faults_pose import D_POS
    from tiltquad.report import load_run
    from tiltquad.report.run_folder import POSE_COLUMNS, POSE_FILE

    d = make_flight(tmp_path / "rotor-failure", name="rotor-failure", files="summary")
    s = json.loads((d / "summary.json").read_text())
    s["faults"] = [{"kind": "rotor-failure", "rotor": 3, "time": 2.0}]
    (d / "summary.json").write_text(json.dumps(s))
    run = load_run(d)
    X = run.states()
    rows = np.column_stack([run.t, X[:, 9:12] + D_POS, X[:, 3:6]])
    (d / POSE_FILE).write_text(",".join(POSE_COLUMNS) + "\n" + "\n".join(",".join(f"{v:.17g}" for v in r) for r in rows))
    o = Opened(chromium, build_report([d], out=tmp_path / "out"))
    try:
        page = o.page
        viewer = page.locator("#viewer-0")
        viewer.scroll_into_view_if_needed()
        page.wait_for_selector("#viewer-0[data-drawn=true]", timeout=60_000)
        state = """(id) => {
            const gd = document.querySelector('#' + id + ' .tq-viewer-plot');
            const disc = gd._fullData.find(t => t.name && t.name.startsWith('rotors'));
            const thrust = gd._fullData.find(t => t.name && t.name.startsWith('thrust k'));
            const ghost = gd._fullData.find(t => t.name === 'reference pose (ghost)');
            const body = gd._fullData.find(t => t.name === 'body');
            const mean = a => Array.from(a).reduce((s, v) => s + v, 0) / a.length;
            return {color: disc.facecolor[32], other: disc.facecolor[0], tip: Number(thrust.x[7]),
                    ghost: [mean(ghost.x) - mean(body.x), mean(ghost.y) - mean(body.y), mean(ghost.z) - mean(body.z)]};
        }"""
        last = int(viewer.locator(".tq-slider").get_attribute("max"))
        for frame in (10, last):
            viewer.locator(".tq-slider").fill(str(frame))
            _wait_drawn(page, "viewer-0", frame)
            st = page.evaluate(state, "viewer-0")
            t = float(viewer.get_attribute("data-time"))
            if t >= 2.0:
                assert st["color"] == "rgba(127,127,127,0.85)" and math.isnan(st["tip"])
                assert "rotor 3 stopped at 2.00 s" in viewer.locator(".tq-readout").inner_text()
            else:
                assert st["color"] == "rgba(214,39,40,0.45)" and math.isfinite(st["tip"])
            assert st["other"] == "rgba(214,39,40,0.45)"
            assert np.allclose(st["ghost"], D_POS, atol=1e-5)
        assert o.errors == [] and o.csp_violations() == [] and o.outside == []
    finally:
        o.close()
