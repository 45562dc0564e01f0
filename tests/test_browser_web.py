"""The web view in real headless chromium, on a station fed with synthetic people (no drone link).

What a pilot and a supervisor would notice: the page connects and renders WebGL, the video keeps
arriving (its rate is `gcs bench web-latency`'s figure) with names and UNKNOWN marks, selection
highlights, dangerous actions ask first, alerts are acknowledged from the page, the supervisor has
no controls, a token gates an exposed view.
Screenshots go to artifacts/.
"""
from pathlib import Path

import pytest

from fusion.types import Alert
from gcs.lab.benchmarks import _browser as B
from gcs.config import load_config
from gcs.stages.alerts import alerts_stage
from gcs.stages.web import web_stage
from gcs.station import Station

import ui_synthetic as syn

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not B.chromium_available(), reason="needs Debian chromium (make sysdeps)")]

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"


def make_station(*overrides, intents: list | None = None):
    cfg = load_config(None, ["web.port=0", "web.supervisor_port=0", *overrides])
    station = Station(cfg)
    station.add_stage("feed", syn.synthetic_feed)
    station.add_stage("alerts", alerts_stage)
    station.add_stage("intents", syn.intent_log([] if intents is None else intents))
    station.add_stage("web", web_stage)
    return station


@pytest.fixture(scope="module")
def running():
    intents: list = []
    # the module's pages share it: on a loaded machine they take longer than StationThread's default 10 min
    st = syn.StationThread(make_station(intents=intents), duration_s=3600.0).start()
    st.intents = intents  # what the web view published, for the tests that click
    yield st
    st.stop()


@pytest.fixture(scope="module")
def ctx():
    ARTIFACTS.mkdir(exist_ok=True)
    with B.browser(viewport=(1280, 800)) as c:
        yield c


def urls(st):
    return {k: v.url for k, v in st.station.ctx.web.items()}


def pilot_in_control(running, ctx):
    """A pilot page that holds control (an earlier test's page may not have let go yet)."""
    page = B.open_page(ctx, urls(running)["pilot"])
    B.take_control(page)
    return page


def poll(page, pred, timeout_s: float = 5.0) -> None:
    """Give the station time (generously) until pred() holds; the caller asserts what it then sees."""
    for _ in range(int(timeout_s * 10)):
        if pred():
            return
        page.wait_for_timeout(100)


def assert_streams(page, station, n=5, timeout_s=30.0):
    """The page keeps painting new frames of the station's video (its rate is a benchmark figure,
    `gcs bench web-latency`: on two shared cores a rate here would test the machine's load)."""
    B.wait_streaming(page, min_fps=1)
    s0 = station.state.frame.seq
    deadline = timeout_s * 1000
    while deadline > 0:
        fresh = [f for f in B.frames(page) if f[0] > s0 and f[2]]
        if len(fresh) >= n:
            break
        page.wait_for_timeout(200)
        deadline -= 200
    assert len(fresh) >= n, f"page painted {len(fresh)} new frames in {timeout_s:.0f} s " \
                            f"(station at frame {station.state.frame.seq}, was {s0})"
    assert max(f[0] for f in fresh) <= station.state.frame.seq  # only frames the station produced


def test_pilot_page_connects_renders_webgl_and_streams_tagged_video(running, ctx):
    page = B.open_page(ctx, urls(running)["pilot"])
    assert page.evaluate(B.WEBGL_CHECK_JS), "no WebGL context on the viser canvas"
    assert_streams(page, running.station)
    table = page.locator("[data-aerotag=people]")
    table.get_by_text("Alice Martin").wait_for()
    text = table.inner_text()
    assert "UNKNOWN" in text and "no consent" in text and "Bob" not in text  # w02 withheld consent
    assert "tentative" in text and "not in view" in text
    assert "You are the pilot" in page.inner_text("body")
    page.screenshot(path=str(ARTIFACTS / "browser_pilot.png"))
    page.close()


def test_selecting_a_person_highlights_the_row(running, ctx):
    page = B.open_page(ctx, urls(running)["pilot"])
    page.get_by_label("Select person").click()
    page.get_by_role("option", name="v3 — Carol Diaz?").click()
    row = page.locator("[data-aerotag=people] tr[data-person=v3]")
    row.get_by_text("▶").wait_for(timeout=5000)
    page.screenshot(path=str(ARTIFACTS / "browser_pilot_selected.png"))
    page.close()


def test_take_off_asks_for_confirmation_and_land_acts_at_once(running, ctx):
    log = running.intents
    page = pilot_in_control(running, ctx)
    page.get_by_role("tab", name="Controls").click()
    n0 = len(log)
    page.get_by_role("button", name="Take off", exact=True).click()
    page.get_by_text("Confirm: Take off").wait_for()
    page.wait_for_timeout(500)
    assert [i.name for i in log[n0:]] == []  # nothing sent before confirming
    page.get_by_role("button", name="Cancel", exact=True).click()
    page.get_by_role("button", name="Take off", exact=True).click()
    page.get_by_role("button", name="Yes, take off", exact=True).click()
    page.get_by_role("button", name="Land", exact=True).click()
    poll(page, lambda: [i.name for i in log[n0:]] == ["takeoff", "land"])
    assert [i.name for i in log[n0:]] == ["takeoff", "land"]
    assert log[-1].origin.startswith("pilot@127.0.0.1")
    page.close()


def test_point_camera_at_selected_person_sends_their_ground_position(running, ctx):
    log = running.intents
    page = B.open_page(ctx, urls(running)["pilot"])
    page.get_by_label("Select person").click()
    page.get_by_role("option", name="v1 — Alice Martin").click()
    B.take_control(page)
    page.get_by_role("tab", name="Controls").click()
    n0 = len(log)
    page.get_by_role("button", name="Point camera at selected person", exact=True).click()
    poll(page, lambda: any(i.name == "point_at" for i in log[n0:]))
    (intent,) = [i for i in log[n0:] if i.name == "point_at"]
    assert intent.args["track_id"] == "v1" and intent.args["watch_id"] == "w01"
    assert -16 < intent.args["east_m"] < -8 and 8 < intent.args["north_m"] < 12
    assert 47.39 < intent.args["latitude_deg"] < 47.40
    page.close()


def test_alert_is_shown_and_acknowledged_from_the_page(running, ctx):
    page = pilot_in_control(running, ctx)
    B.wait_streaming(page)
    st = running.station
    running.call(st.bus.publish, "alert", syn.fall_alert(st.clock.now(), aid=0))
    toast = page.locator("[data-aerotag=popups]", has_text="Alice Martin (w01) fell")
    toast.wait_for(timeout=20_000)  # the pilot is told at once, under the video they watch
    (fall,) = [a for a in st.state.alerts if a.kind == "fall"]
    page.get_by_role("tab", name="Alerts").click()
    button = page.get_by_role("button", name=f"Acknowledge #{fall.id} fall", exact=True)
    button.wait_for(timeout=10_000)
    assert "Alice Martin (w01) fell" in page.locator("[data-aerotag=alerts]").inner_text()
    page.screenshot(path=str(ARTIFACTS / "browser_pilot_alert.png"))
    button.click()
    poll(page, lambda: next(a for a in st.state.alerts if a.id == fall.id).acknowledged_s is not None)
    fall = next(a for a in st.state.alerts if a.id == fall.id)
    assert fall.acknowledged_by.startswith("pilot@127.0.0.1")
    page.locator(f"[data-alert='{fall.id}']").get_by_text("ack pilot@127.0.0.1").wait_for(timeout=5000)
    assert button.count() == 0  # no longer offered
    toast.wait_for(state="detached", timeout=5000)  # an acknowledged alert's pop-up goes
    page.close()


def _overlaps(a: dict, b: dict) -> bool:
    return not (a["x"] + a["width"] <= b["x"] or b["x"] + b["width"] <= a["x"]
                or a["y"] + a["height"] <= b["y"] or b["y"] + b["height"] <= a["y"])


def test_three_alert_popups_leave_every_tab_clickable_on_a_1280px_screen(running, ctx):
    page = pilot_in_control(running, ctx)  # the context's viewport is 1280 x 800
    st = running.station
    for i, (kind, who) in enumerate((("fall", "Dan Out (w04)"), ("unknown_person", "v4"),
                                     ("no_go_zone", "Carol Diaz (w03)"))):
        running.call(st.bus.publish, "alert", Alert(
            st.clock.now(), kind, f"popup test {i}: {who}", f"popup-{i}", (1.0 * i, 2.0), 0,
            "critical" if kind != "unknown_person" else "warning"))
    strip = page.locator("[data-aerotag=popups]")
    page.wait_for_function("() => document.querySelectorAll('[data-aerotag=popups] [data-popup]').length >= 3",
                           timeout=20_000, polling=200)
    assert "popup test 2" in strip.inner_text()
    page.screenshot(path=str(ARTIFACTS / "browser_pilot_three_popups.png"))
    box = strip.bounding_box()
    for name, shows in (("Controls", "Set gimbal"), ("Alerts", "Acknowledge all open alerts"),
                        ("Status", "Live 3D map")):
        tab = page.get_by_role("tab", name=name)
        assert not _overlaps(box, tab.bounding_box()), f"the pop-ups cover the {name} tab"
        tab.click(timeout=5000)  # playwright clicks only what is on top at that point
        page.get_by_text(shows, exact=True).first.wait_for(timeout=5000)
    # and no viser notification over the panels (viser's own software-WebGL notice is hidden by open_page)
    notes = [n.inner_text() for n in page.locator(".mantine-Notification-root").all() if n.is_visible()]
    assert notes == []
    page.close()


def test_second_pilot_page_is_read_only_until_it_takes_control(running, ctx):
    log = running.intents
    first = pilot_in_control(running, ctx)
    second = B.open_page(ctx, urls(running)["pilot"])
    line = second.locator("[data-aerotag=control]", has_text="read-only")
    line.wait_for(timeout=20_000)
    assert "In control: pilot@127.0.0.1" in line.inner_text()
    sup = B.open_page(ctx, urls(running)["supervisor"])
    sup.locator("[data-aerotag=control]", has_text="In control: pilot@127.0.0.1").wait_for(timeout=20_000)
    sup.close()
    second.get_by_role("tab", name="Controls").click()
    for name in ("Take off", "Hold", "Set gimbal"):
        assert second.get_by_role("button", name=name, exact=True).is_disabled(), name
    land = second.get_by_role("button", name="Land", exact=True)
    assert land.is_enabled()  # an emergency command stays with every pilot page ...
    n0 = len(log)
    land.click()
    second.get_by_text("not in control").wait_for(timeout=5000)  # ... after a confirmation
    second.get_by_role("button", name="Cancel", exact=True).click()
    second.wait_for_timeout(500)
    assert [i.name for i in log[n0:]] == []
    second.screenshot(path=str(ARTIFACTS / "browser_pilot_read_only.png"))

    second.get_by_role("button", name="Take control", exact=True).click()
    second.get_by_role("button", name="Yes, take control", exact=True).click()
    second.locator("[data-aerotag=control]", has_text="(you)").wait_for(timeout=20_000)
    assert second.get_by_role("button", name="Hold", exact=True).is_enabled()
    first.locator("[data-aerotag=popups]", has_text="Control taken").wait_for(timeout=20_000)
    first.locator("[data-aerotag=control]", has_text="read-only").wait_for(timeout=20_000)
    first.get_by_role("tab", name="Controls").click()
    assert first.get_by_role("button", name="Hold", exact=True).is_disabled()
    second.get_by_role("button", name="Hold", exact=True).click()
    poll(second, lambda: any(i.name == "hold" for i in log[n0:]))
    assert [i.name for i in log[n0:]] == ["hold"]
    first.screenshot(path=str(ARTIFACTS / "browser_pilot_control_taken.png"))
    second.close()
    first.close()


def test_supervisor_sees_people_but_has_no_controls(running, ctx):
    pilot = B.open_page(ctx, urls(running)["pilot"])
    page = B.open_page(ctx, urls(running)["supervisor"])
    page.locator("[data-aerotag=people]").get_by_text("Alice Martin").wait_for()
    assert_streams(page, running.station)
    body = page.inner_text("body")
    assert "read-only" in body
    for name in ("Land", "Arm", "Take off", "Return to launch", "Set gimbal", "Acknowledge all open alerts"):
        assert page.get_by_role("button", name=name, exact=True).count() == 0, name
    assert page.get_by_role("tab", name="Controls").count() == 0
    who = page.locator("[data-aerotag=presence]").inner_text()
    assert "pilot" in who and "supervisor" in who  # the page says who is connected
    page.screenshot(path=str(ARTIFACTS / "browser_supervisor.png"))
    page.close()
    pilot.close()


def test_viser_share_button_is_hidden_and_request_refused(running, ctx):
    view = running.station.ctx.web["pilot"]
    assert view.server.request_share_url() is None
    page = B.open_page(ctx, view.url)
    assert page.get_by_role("button", name="Share", exact=True).count() == 0
    page.close()


def test_token_gates_the_page_and_each_role_has_its_own_secret(ctx):
    st = syn.StationThread(make_station("web.token=correct-horse-battery",
                                        "web.supervisor_token=supervisor-staple-42")).start()
    pages = []
    try:
        page = ctx.new_page()
        pages.append(page)
        page.add_init_script(B.FRAME_PROBE_JS)
        page.goto(urls(st)["supervisor"])
        page.get_by_text("token required").wait_for(timeout=60_000)
        page.wait_for_timeout(1500)
        assert page.locator("[data-aerotag=people]").count() == 0  # nothing leaks before the token
        assert B.frames(page) == []
        page.locator("[role=dialog] input").fill("wrong-token")
        page.get_by_role("button", name="Enter", exact=True).click()
        page.get_by_text("Access refused").wait_for()
        assert page.locator("[data-aerotag=people]").count() == 0
        page.locator("[role=dialog] input").fill("supervisor-staple-42")
        page.get_by_role("button", name="Enter", exact=True).click()
        page.locator("[data-aerotag=people]").get_by_text("Alice Martin").wait_for(timeout=90_000)
        page.screenshot(path=str(ARTIFACTS / "browser_token.png"))
        page.close()
        # the supervisor's secret at the pilot's page: refused, no page, no controls
        page = ctx.new_page()
        pages.append(page)
        page.goto(urls(st)["pilot"])
        page.get_by_text("token required").wait_for(timeout=60_000)
        page.locator("[role=dialog] input").fill("supervisor-staple-42")
        page.get_by_role("button", name="Enter", exact=True).click()
        page.get_by_text("Access refused").wait_for()
        page.wait_for_timeout(1000)
        assert page.locator("[data-aerotag=people]").count() == 0
        assert page.get_by_role("button", name="Land", exact=True).count() == 0
        page.locator("[role=dialog] input").fill("correct-horse-battery")
        page.get_by_role("button", name="Enter", exact=True).click()
        page.get_by_text("Select person").wait_for(timeout=90_000)
    finally:
        for p in pages:
            p.close()  # a page left open would keep rendering and slow the next tests
        st.stop()


DOCS = Path(__file__).resolve().parent.parent / "docs"
DEMO_MAP = Path(__file__).resolve().parent.parent / "missions" / "maps" / "demo_field.jpg"


def test_map_hud_and_click_to_act_in_chromium(ctx):
    """The HUD under the video, the Map tab on the demo's orthophoto, and a click on the 3D ground that
    becomes a goto after the dialog; the screenshots are docs/webview-*.png."""
    log: list = []
    st = syn.StationThread(make_station(f'map.sources=["{DEMO_MAP}"]', intents=log)).start()
    page = sup = None
    try:
        page = B.open_page(ctx, urls(st)["pilot"])
        B.take_control(page)
        page.locator("[data-aerotag=hud] [data-aerotag=attitude]").wait_for(timeout=60_000)
        assert page.locator("[data-aerotag=hud-battery]").count() == 1
        B.wait_streaming(page, min_fps=3)
        B.dismiss_toasts(page)
        page.screenshot(path=str(DOCS / "webview-pilot.png"))
        page.get_by_role("tab", name="Map").click()
        page.locator("[data-aerotag=map-info]").get_by_text("demo_field.jpg").wait_for(timeout=60_000)
        page.wait_for_timeout(1500)
        page.screenshot(path=str(DOCS / "webview-map.png"))
        # the 3D view straight down on the origin, then a click on the ground between the panels
        view = st.station.ctx.web["pilot"]
        (mine,) = [p for p in view.pages.values() if view.control.holds(p.client.client_id)]
        mine.client.camera.up_direction = (0.0, 1.0, 0.0)
        mine.client.camera.position = (0.0, -0.01, 60.0)
        mine.client.camera.look_at = (0.0, 0.0, 0.0)
        page.get_by_text("Click on the map to act").click()
        page.wait_for_timeout(1500)
        n0 = len(log)
        page.mouse.click(780, 400)
        page.get_by_text("On the map").wait_for(timeout=30_000)
        page.screenshot(path=str(DOCS / "webview-click.png"))
        page.get_by_role("button", name="Go here", exact=True).click()
        poll(page, lambda: any(i.name == "goto" for i in log[n0:]), timeout_s=20)
        (goto,) = [i for i in log[n0:] if i.name == "goto"]
        assert abs(goto.args["east_m"]) < 60 and abs(goto.args["north_m"]) < 60
        assert 47.39 < goto.args["latitude_deg"] < 47.40 and goto.args["relative_altitude_m"] >= 2
        page.close()
        sup = B.open_page(ctx, urls(st)["supervisor"])
        sup.get_by_role("tab", name="Map").click()
        assert sup.get_by_text("Click on the map to act").count() == 0  # the supervisor cannot act
        sup.locator("[data-aerotag=hud]").wait_for(timeout=30_000)
    finally:
        for p in (page, sup):
            if p is not None and not p.is_closed():
                p.close()
        st.stop()
