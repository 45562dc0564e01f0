"""The video off the page's main thread (ui/video_link.py, ui/video.js) in real headless chromium.

What a pilot and a supervisor would notice: the video keeps coming, drawn by the page's worker on its
canvas where the video is (viser's image hidden), on both pages; a browser without OffscreenCanvas,
and a page whose video link goes down, still get the video through viser's image; a connection to
the video socket without a live page key gets no frame. Its latency is `gcs bench web-latency`'s
figure, not a test's.
"""
import numpy as np
import pytest

from conftest import wait_until
from gcs.lab.benchmarks import _browser as B
from test_browser_web import ARTIFACTS, ctx, make_station, urls  # noqa: F401 (ctx: the browser fixture)

import ui_synthetic as syn

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not B.chromium_available(), reason="needs Debian chromium (make sysdeps)")]

NO_OFFSCREEN_JS = "delete HTMLCanvasElement.prototype.transferControlToOffscreen;"


@pytest.fixture(scope="module")
def running():
    st = syn.StationThread(make_station(), duration_s=3600.0).start()  # outlasts the module's pages under load
    yield st
    st.stop()


def new_frames(page, path: str, after_seq: int) -> list:
    return [f for f in B.frames(page) if f[3] == path and f[0] > after_seq and f[2]]


def wait_frames(page, station, path: str, n: int = 5, timeout_s: float = 60.0) -> list:
    s0 = station.state.frame.seq
    return wait_until(lambda: len(new_frames(page, path, s0)) >= n and new_frames(page, path, s0),
                      f"{n} new frames painted by the {path} path", timeout_s, 0.2,
                      show=lambda: (page.evaluate("window.__aerotagVideo && window.__aerotagVideo.state"),
                                    [f[3] for f in B.frames(page)[-10:]]))


def page_of(view):
    """The station's side of the browser page most recently opened on `view`."""
    return wait_until(lambda: max(view.pages.items(), default=(None, None))[1], "the page on the station", 30.0)


def viser_image_hidden(page) -> bool:
    return page.evaluate("""() => [...document.querySelectorAll('img')].every(i => !i.src.startsWith('blob:')
                                     || i.offsetParent === null)""")


@pytest.mark.parametrize("role", ["pilot", "supervisor"])
def test_the_worker_paints_the_video_on_both_pages(running, ctx, role):
    page = B.open_page(ctx, urls(running)[role])
    frames = wait_frames(page, running.station, "worker")
    assert max(f[0] for f in frames) <= running.station.state.frame.seq  # only frames the station made
    assert all(f[1] <= f[2] for f in frames)  # painted after it arrived
    canvas = page.locator("[data-aerotag=video-canvas]")
    canvas.wait_for(state="visible")
    wait_until(lambda: viser_image_hidden(page), "viser's image hidden while the worker draws", 30.0, 0.2)
    box = canvas.bounding_box()
    assert box["width"] > 400 and 0.4 < box["height"] / box["width"] < 0.8  # the 16:9 video, panel-wide
    shot = ARTIFACTS / f"browser_video_worker_{role}.png"
    canvas.screenshot(path=str(shot))
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and float(np.std(img)) > 10  # a picture with people, not a blank canvas
    page.close()


def test_without_offscreen_canvas_the_viser_image_is_the_video(running, ctx):
    page = ctx.new_page()
    page.add_init_script(NO_OFFSCREEN_JS)
    page.add_init_script(B.FRAME_PROBE_JS)
    page.goto(urls(running)["supervisor"])
    page.get_by_text("Select person").wait_for(timeout=180_000)
    wait_frames(page, running.station, "img")
    assert page.evaluate("window.__aerotagVideo.state") == "unsupported"
    assert [f for f in B.frames(page) if f[3] == "worker"] == []
    assert page.locator("[data-aerotag=video-canvas]").count() == 0
    page.close()


def test_a_page_whose_video_link_goes_down_gets_viser_image_again(running, ctx):
    view = running.station.ctx.web["pilot"]
    page = B.open_page(ctx, view.url)
    wait_frames(page, running.station, "worker")
    station_page = page_of(view)
    wait_until(lambda: station_page.video_line.drawing, "the station told the worker draws", 30.0)
    view.video_link.close(station_page.video_line.key)  # the page's key revoked: its socket is closed
    wait_until(lambda: not station_page.video_line.drawing, "the station told the worker has gone", 30.0)
    wait_frames(page, running.station, "img")
    page.locator("[data-aerotag=video-canvas]").wait_for(state="hidden")
    page.close()


def test_the_video_socket_refuses_a_connection_without_a_live_page_key(running):
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    link = running.station.ctx.web["supervisor"].video_link
    expired = link.open(lambda _m: None)
    link.close(expired)
    for query in ("?key=not-a-page-key", f"?key={expired}", ""):
        with connect(f"ws://127.0.0.1:{link.port}/video{query}", open_timeout=10) as ws:
            try:
                got = ws.recv(timeout=10)
            except ConnectionClosed as e:
                got, code = None, e.rcvd.code if e.rcvd else None
            assert got is None and code == 1008, f"{query!r}: a frame or no refusal ({type(got).__name__})"
