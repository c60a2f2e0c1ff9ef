"""The report in a real browser: headless Chromium (Debian's ``chromium``, driven by Playwright;
never a downloaded browser) opens ``report.html`` from disk and checks that it draws, plays and
stays offline. Skipped, with the reason, where Chromium or Playwright is missing.

The screenshot of the 3D viewer is saved as ``out/report_screenshot.png`` for a person to look at.
"""

from __future__ import annotations

import io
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


@pytest.fixture(scope="module")
def browser_page(page_report):
    """A loaded page plus what it logged and what it tried to fetch."""
    pw = sync_api.sync_playwright().start()
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
    context = browser.new_context(viewport={"width": 1280, "height": 900}, service_workers="block")
    page = context.new_page()
    errors: list[str] = []
    outside: list[str] = []
    page.on("console", lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"uncaught: {e}"))

    def route(r):
        if r.request.url.startswith(LOCAL):
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    context.route("**/*", route)
    page.on("request", lambda req: None if req.url.startswith(LOCAL) else outside.append(req.url))
    t0 = time.monotonic()
    page.goto(page_report.as_uri())
    page.wait_for_selector("body[data-ready=true]", timeout=90_000)
    load_s = time.monotonic() - t0
    yield page, errors, outside, load_s
    context.close()
    browser.close()
    pw.stop()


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


def test_page_loads_without_errors_and_stays_offline(browser_page):
    page, errors, outside, load_s = browser_page
    assert errors == []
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
    # the advance and the 4x/1x ratio are checked, with a wide margin.)
    viewer.locator(".tq-slider").fill("0")
    _wait_drawn(page, "viewer-0", 0)
    assert _time_shown(viewer) == 0.0
    viewer.locator(".tq-play").click()
    page.wait_for_timeout(1500)
    t_play = _time_shown(viewer)
    assert 0.0 < t_play < 3.0 and viewer.get_attribute("data-playing") == "true"
    viewer.locator(".tq-play").click()
    assert viewer.get_attribute("data-playing") == "false"
    t_paused = _time_shown(viewer)
    page.wait_for_timeout(500)
    assert _time_shown(viewer) == t_paused

    # The speed control: at 4x the flight time advances about four times as fast as at 1x.
    viewer.locator(".tq-speed").select_option("4")
    viewer.locator(".tq-slider").fill("0")
    viewer.locator(".tq-play").click()
    page.wait_for_timeout(700)
    t_fast = _time_shown(viewer)
    viewer.locator(".tq-play").click()
    assert t_fast / 0.7 > 2.0 * (t_play / 1.5), (t_fast, t_play)
    assert errors == []
