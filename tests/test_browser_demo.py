"""`gcs demo` for real, in headless chromium: the page connects and renders WebGL, the video keeps
reaching the page with a tagged name (its rate is `gcs bench demo`'s figure), clicking Land lands
the simulated vehicle (checked on the vehicle's own state, not the station's), and the
supervisor's page has no controls. Screenshots in artifacts/.

The demo runs through its own command (`gcs.cli.main(["demo", ...])`) in a thread; the one seam
patched is `gcs.bootstrap.bootstrap`, wrapped to hand the test the station it built. It runs with
`--perception sim` (the simulated detections from the world's truth; posture models and fusion are
the real ones): the web view is under test here, and on two shared cores the CNN stack alone would
hold the first tag back by minutes (its speed is perception's benchmark, `gcs bench tracking`).
"""
import asyncio
import threading
import time
from pathlib import Path

import pytest

from gcs.lab.benchmarks import _browser as B

pytestmark = [pytest.mark.browser, pytest.mark.slow,
              pytest.mark.skipif(not B.chromium_available(), reason="needs Debian chromium (make sysdeps)")]

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"


class Demo:
    def __init__(self) -> None:
        self.station = None
        self.loop = None
        self.rc = None
        self.frames_seen = 0
        self.thread = None

    def start(self, monkeypatch, timeout_s: float = 90.0) -> "Demo":
        import gcs.bootstrap
        from gcs import cli

        real = gcs.bootstrap.bootstrap

        async def count_frames(station):  # what the station's video path delivered, frame by frame
            async for _ in station.bus.subscribe("frame", policy="latest"):
                self.frames_seen += 1

        def capture(*a, **k):
            k["extra_stages"] = [*k.get("extra_stages", ()), ("test_frame_counter", count_frames)]
            st = real(*a, **k)
            self.station, self.loop = st, asyncio.get_running_loop()
            return st

        monkeypatch.setattr(gcs.bootstrap, "bootstrap", capture)
        self.thread = threading.Thread(
            target=lambda: setattr(self, "rc", cli.main(["--set", "web.supervisor_port=0", "demo", "--port", "0", "--perception", "sim"])),
            name="gcs-demo", daemon=True)
        self.thread.start()
        deadline = time.monotonic() + timeout_s
        while self.station is None or self.station.ctx.web is None:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError(f"gcs demo did not serve its web view (rc={self.rc})")
            time.sleep(0.1)
        return self

    def wait(self, pred, what: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not pred():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            time.sleep(0.2)

    def stop(self) -> None:
        if self.loop is not None and self.thread.is_alive():
            self.loop.call_soon_threadsafe(self.station.stop)
            self.thread.join(timeout=60)

    @property
    def sim(self):
        return self.station.ctx.sim_vehicle

    def url(self, role: str) -> str:
        return self.station.ctx.web[role].url


@pytest.fixture(scope="module")
def demo():
    mp = pytest.MonkeyPatch()
    d = Demo()
    try:
        yield d.start(mp)
    finally:
        d.stop()
        mp.undo()
    assert d.rc == 0, f"gcs demo exited with {d.rc}"


@pytest.fixture(scope="module")
def ctx():
    ARTIFACTS.mkdir(exist_ok=True)
    with B.browser(viewport=(1280, 800)) as c:
        yield c


def test_demo_page_connects_and_renders_webgl(demo, ctx):
    page = B.open_page(ctx, demo.url("pilot"))
    assert page.evaluate(B.WEBGL_CHECK_JS), "no WebGL context on the viser canvas"
    page.locator("[data-aerotag=telemetry]").get_by_text("connected", exact=True).wait_for(timeout=60_000)
    page.close()


def test_demo_video_streams_to_the_page_with_a_tagged_name(demo, ctx):
    st = demo.station
    # the demo always has a video (its simulated camera): none within a minute is a regression
    demo.wait(lambda: st.state.frame is not None, "a video frame from the demo's camera", 60.0)
    page = B.open_page(ctx, demo.url("pilot"))
    B.wait_streaming(page, min_fps=1)

    def received() -> int:  # frames the station's video path delivered on the bus
        return demo.frames_seen

    # the web view's own part: frames the station gets keep reaching the page (their rate on this
    # machine is `gcs bench demo`'s and `gcs bench web-latency`'s figure, not a test's)
    n0, s0 = len(B.frames(page)), received()
    demo.wait(lambda: len(B.frames(page)) - n0 >= 5, "5 new frames on the page", 60.0)
    assert received() > s0
    # a name on the page: the matcher's tag, settled or still tentative (shown as "name?")
    found: list = []

    def named_tag() -> bool:
        found[:] = [t for t in list(st.state.tags.values()) if t.watch_id and t.state in ("tagged", "tentative")]
        return bool(found)

    try:
        demo.wait(named_tag, "a tagged person", 180.0)
    except AssertionError:
        s_ = st.state
        raise AssertionError(
            f"no tag with a watch after 180 s: watches {sorted(s_.watches)} "
            f"(online {sum(w.online for w in s_.watches.values())}), tags "
            f"{sorted({t.state for t in s_.tags.values()})}, tracks {len(s_.tracks)}") from None
    tagged = found[0]
    prof = st.state.profiles.get(tagged.watch_id)
    shown = prof.name if prof is not None and prof.consent and prof.name else tagged.watch_id
    page.locator("[data-aerotag=people]").get_by_text(shown).first.wait_for(timeout=10_000)
    page.screenshot(path=str(ARTIFACTS / "demo_pilot_video.png"))
    page.close()


def test_clicking_land_lands_the_simulated_vehicle(demo, ctx):
    sim = demo.sim
    demo.wait(lambda: not sim.landed and sim.true_pose().up_m > 3.0, "the demo's takeoff", 90.0)
    page = B.open_page(ctx, demo.url("pilot"))
    page.locator("[data-aerotag=telemetry]").get_by_text("in air", exact=True).wait_for(timeout=30_000)
    page.screenshot(path=str(ARTIFACTS / "demo_pilot_in_air.png"))
    B.take_control(page)  # an earlier test's page may not have let go yet
    page.get_by_role("tab", name="Controls").click()
    page.get_by_role("button", name="Land", exact=True).click()
    demo.wait(lambda: sim.flight_mode == "LAND", "the vehicle to switch to LAND", 15.0)
    demo.wait(lambda: sim.landed, "the vehicle to touch down", 60.0)
    B.dismiss_toasts(page)
    page.get_by_role("tab", name="Status").click()
    page.locator("[data-aerotag=telemetry]").get_by_text("on ground", exact=True).wait_for(timeout=20_000)
    page.screenshot(path=str(ARTIFACTS / "demo_pilot_landed.png"))
    page.close()


def test_demo_supervisor_page_has_no_controls(demo, ctx):
    page = B.open_page(ctx, demo.url("supervisor"))
    page.locator("[data-aerotag=telemetry]").get_by_text("connected", exact=True).wait_for(timeout=60_000)
    assert "read-only" in page.inner_text("body")
    for name in ("Land", "Arm", "Take off", "Return to launch", "Hold", "Start mission", "Set gimbal"):
        assert page.get_by_role("button", name=name, exact=True).count() == 0, name
    assert page.get_by_role("tab", name="Controls").count() == 0
    page.screenshot(path=str(ARTIFACTS / "demo_supervisor.png"))
    page.close()
