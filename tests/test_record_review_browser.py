"""`gcs review` in the real browser (headless Debian chromium): the recorded state at the playhead,
the timeline, a person search, re-run fusion; a screenshot is kept."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.lab.benchmarks.recording import record_crowd

REPO = Path(__file__).resolve().parent.parent
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# counts the JPEG frames the page receives (viser hands each image to URL.createObjectURL)
COUNT_IMAGES = """
window.__aerotagImages = 0;
const orig = URL.createObjectURL;
URL.createObjectURL = function (b) { window.__aerotagImages += 1; return orig.call(URL, b); };
// the frames the page's video worker painted (ui/video.js): they make no blob URL on the page
window.addEventListener("aerotag-video-frame", () => { window.__aerotagImages += 1; });
"""


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    root = tmp_path_factory.mktemp("review")
    _, rec, *_ = record_crowd(root, duration_s=8.0, people=6, watches=4, width_px=640, height_px=360)
    return rec.path


@pytest.fixture
def review(mission):
    if not Path(CHROMIUM).exists():
        pytest.skip("no chromium (make test installs Debian's chromium as root)")
    proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", "review", str(mission), "--port", "0",
                             "--duration", "600"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            cwd=REPO)
    url = None
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end:
        line = proc.stdout.readline()
        m = re.search(r"review of .* on (http://127\.0\.0\.1:\d+/)", line)
        if m:
            url = m.group(1)
            break
        if proc.poll() is not None:
            break
    if url is None:
        proc.kill()
        pytest.fail("gcs review did not start")
    yield url
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def _clock(page) -> str:
    return page.locator("[data-aerotag=review-clock]").inner_text()


def _seconds(clock: str) -> float:
    m = re.match(r"(\d+):(\d+\.\d)", clock.strip())
    return int(m.group(1)) * 60 + float(m.group(2))


def _wait_for(page, what, predicate, timeout_s: float = 45.0):
    """Poll the page until `predicate(value)` holds (the machine may be slow; no fixed sleeps)."""
    t_end = time.monotonic() + timeout_s
    while True:
        value = what()
        if predicate(value) or time.monotonic() > t_end:
            return value
        page.wait_for_timeout(100)


def test_review_in_the_browser(review, mission, tmp_path):
    from playwright.sync_api import sync_playwright

    from gcs.recording.replay import Mission

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM,
                                     args=["--no-sandbox", "--enable-unsafe-swiftshader", "--use-gl=swiftshader"])
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.set_default_timeout(90_000)  # software WebGL on a shared, loaded machine is slow to start
            page.add_init_script(COUNT_IMAGES)
            page.goto(review)
            page.locator("[data-aerotag=review-clock]").wait_for(timeout=120_000)
            page.get_by_text("UNKNOWN").first.wait_for(timeout=90_000)  # the people table, before any tag
            assert "supervisor" in page.locator("[data-aerotag=role]").inner_text()
            assert page.get_by_role("button", name="Arm").count() == 0  # review is read-only
            start = _seconds(_clock(page))

            # play: the playhead moves and frames keep coming
            page.get_by_role("button", name="Play").click()
            n0 = page.evaluate("window.__aerotagImages")
            _wait_for(page, lambda: _seconds(_clock(page)), lambda t: t > start + 0.5)
            page.get_by_role("button", name="Pause").click()
            assert "paused" in _wait_for(page, lambda: _clock(page), lambda c: "paused" in c)
            assert _seconds(_clock(page)) > start + 0.5
            assert _wait_for(page, lambda: page.evaluate("window.__aerotagImages"), lambda n: n > n0) > n0

            # jump to the next alert: the fall, half way through
            with Mission.open(mission) as m:
                fall_t = next(e.t_s for e in m.events() if e.kind == "alert") - m.t0_s
                first_w03 = m.intervals("w03")[0].t0_s - m.t0_s
            page.get_by_role("button", name="|<").click()
            assert _wait_for(page, lambda: _seconds(_clock(page)), lambda t: t < 0.05) < 0.05
            page.get_by_role("button", name="alert >").click()
            near = lambda t: abs(t - fall_t) < 0.15  # noqa: E731
            assert near(_wait_for(page, lambda: _seconds(_clock(page)), near))

            # where was Person 3, and when: jumps to the start of their first interval
            box = page.locator("xpath=//*[text()='Watch id or name']/following::input[1]")
            box.fill("person 3")
            box.press("Enter")
            page.get_by_role("button", name="Where and when?").click()
            found = page.locator("[data-aerotag=review-found]")
            found.wait_for(timeout=60_000)
            assert "Person 3 (w03): 1 interval(s)" in found.inner_text()
            near = lambda t: abs(t - first_w03) < 0.15  # noqa: E731
            assert near(_wait_for(page, lambda: _seconds(_clock(page)), near))
            page.wait_for_timeout(1000)  # let the frame at the new playhead arrive before the screenshot
            shot = tmp_path / "review.png"
            page.screenshot(path=str(shot))

            # re-run fusion with another method: the tags selector switches to it
            page.get_by_role("button", name="Re-run fusion").click()
            page.locator("[data-aerotag=review-rerun]").wait_for(timeout=120_000)
            assert "steps re-computed" in page.locator("[data-aerotag=review-rerun]").inner_text()
        finally:
            browser.close()
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and img.shape[0] >= 800
    video = img[60:420, 10:640]  # the video panel: a real frame with overlays, not the NO VIDEO card
    assert float(np.std(video)) > 20
    out = REPO / "tests" / "artifacts"
    out.mkdir(exist_ok=True)
    shutil.copy(shot, out / "review.png")
    with Mission.open(mission) as m:
        assert "aerotag" in m.methods()
