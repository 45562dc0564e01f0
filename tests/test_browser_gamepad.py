"""Manual control from the browser's Gamepad API, in real headless chromium against the simulated
PX4 vehicle over MAVSDK/UDP: the pilot page in control flies the vehicle by a gamepad's sticks
(a stream of MANUAL_CONTROL, POSCTL; its rate is `gcs bench gamepad-rate`'s), released sticks and a hidden page hold; a pilot page without
control and the supervisor's page send nothing; the stick link refuses a connection without a page's
key and messages that are not sticks. Headless chromium has no gamepad device: an init script gives
`navigator.getGamepads()` one pad whose axes the test sets (the only stand-in). The Vehicle tab's
screenshot for docs/webview.md is taken here (docs/webview-vehicle.png).
"""
from __future__ import annotations

import json
import logging
import math
import statistics
from pathlib import Path

import pytest

from _vehicle_harness import wait_until, web_station_on_sim_vehicle
from drivers.sim.vehicle import SimVehicle
from gcs.lab.benchmarks import _browser as B

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not B.chromium_available(), reason="needs Debian chromium (make sysdeps)")]

DOCS = Path(__file__).resolve().parent.parent / "docs"
ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"

# One standard-mapping pad; window.__pad.axes = [yaw, throttle (up = -1), roll, pitch (up = -1)].
PAD_JS = """
window.__pad = {axes: [0, 0, 0, 0], pressed: false};
Object.defineProperty(navigator, 'getGamepads', {configurable: true, value: () => [{
  id: 'Test pad (STANDARD GAMEPAD)', index: 0, connected: true, mapping: 'standard',
  timestamp: performance.now(), axes: window.__pad.axes.slice(),
  buttons: Array.from({length: 17}, (_, i) => ({pressed: i === 0 && window.__pad.pressed, touched: false, value: 0}))}]});
"""
HIDE_JS = """(hidden) => {
  Object.defineProperty(document, 'visibilityState', {configurable: true, get: () => hidden ? 'hidden' : 'visible'});
  Object.defineProperty(document, 'hidden', {configurable: true, get: () => hidden});
  document.dispatchEvent(new Event('visibilitychange'));
}"""


@pytest.fixture(scope="module")
def running():
    with web_station_on_sim_vehicle() as st:
        yield st


@pytest.fixture(scope="module")
def ctx():
    ARTIFACTS.mkdir(exist_ok=True)
    with B.browser(viewport=(1280, 900)) as c:
        c.add_init_script(PAD_JS)
        yield c


@pytest.fixture
def opened(ctx):
    """Pages a test opens, closed after it whatever happened (a page left open would hold control)."""
    pages: list = []
    yield pages
    for p in pages:
        if not p.is_closed():
            p.close()


def open_page(opened, ctx, url: str):
    page = B.open_page(ctx, url, timeout_ms=180_000)  # the first 3D render in software WebGL, under load
    opened.append(page)
    return page


def sim_of(running) -> SimVehicle:
    return running.station.ctx.sim_vehicle


def server_page(running, page_index: int = -1):
    return list(running.station.ctx.web["pilot"].pages.values())[page_index]


def gamepad_state(page, state: str, text: str = "", timeout_ms: int = 30_000) -> str:
    """Wait until the page's gamepad line says `state` (and shows `text`); returns the line."""
    loc = page.locator(f"[data-aerotag=gamepad][data-state={state}]", has_text=text)
    loc.wait_for(timeout=timeout_ms)
    return loc.inner_text()


def sticks(page, **axes: float) -> None:
    order = ("yaw", "throttle", "roll", "pitch")
    page.evaluate("(a) => { window.__pad.axes = a; }", [float(axes.get(k, 0.0)) for k in order])


def rate_hz(sim, since_count: int) -> float:
    """MANUAL_CONTROL messages per second at the vehicle, from the median gap since `since_count`."""
    arrivals = list(sim.sticks.arrivals)[-(sim.sticks.count - since_count):]
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:])]
    return 1.0 / statistics.median(gaps)


def pilot_in_control(running, ctx, opened):
    page = open_page(opened, ctx, running.station.ctx.web["pilot"].url)
    page.set_default_timeout(60_000)  # two shared cores: chromium, MAVSDK and the sim under others' load
    B.take_control(page, timeout_ms=90_000)
    leftover = page.get_by_role("button", name="Yes, take control", exact=True)
    if leftover.count() and leftover.is_visible():
        leftover.click()
    gamepad_state(page, "ready", "Test pad")
    return page


def hover(running, page, altitude_m: float = 4.0) -> SimVehicle:
    sim = sim_of(running)
    if sim.armed and not sim.landed and sim.flight_mode == "HOLD":
        return sim  # still hovering after the test before
    panel = server_page(running).vehicle_panel
    panel.send("arm")
    panel.send("takeoff", altitude_m=altitude_m)
    wait_until(lambda: sim.u > altitude_m - 0.4 and sim.flight_mode == "HOLD", "hovering", 40.0)
    return sim


def still(sim, page, seconds: float = 1.0) -> float:
    """How far the vehicle moved (m) and whether sticks kept coming over `seconds` of page time."""
    e0, n0, c0 = sim.e, sim.n, sim.sticks.count
    page.wait_for_timeout(seconds * 1000)
    assert sim.sticks.count == c0, "MANUAL_CONTROL kept coming after the hold"
    return math.hypot(sim.e - e0, sim.n - n0)


def land(running) -> None:
    sim = sim_of(running)
    server_page(running).vehicle_panel.send("land")
    wait_until(lambda: sim.landed and not sim.armed, "landed", 40.0)


def test_gamepad_flies_the_vehicle_by_a_stream_of_sticks_and_released_sticks_hold(running, ctx, opened):
    page = pilot_in_control(running, ctx, opened)
    sim = hover(running, page)
    n0, c0 = sim.n, sim.sticks.count
    sticks(page, pitch=-1.0)  # right stick fully forward; heading north
    gamepad_state(page, "flying", "flying by the sticks")
    wait_until(lambda: sim.flight_mode == "POSCTL" and sim.sticks.count - c0 >= 60 and sim.n - n0 > 4.0,
               "the vehicle flying forward by the sticks", 40.0,
               show=lambda: (sim.flight_mode, sim.sticks.count - c0, round(sim.n - n0, 1)))
    assert sim.sticks.x == pytest.approx(1.0) and sim.sticks.z == pytest.approx(0.5)
    # Never faster than 50 Hz (the page ticks every 40 ms; the station keeps only the newest sticks).
    # How close to 25 Hz it stays depends on the machine (a loaded box stalls chromium's main thread),
    # so the 20-50 Hz figure is `gcs bench gamepad-rate`'s, not an assert here.
    assert rate_hz(sim, c0 + 5) <= 50.0
    # climb on the left stick while turning right
    u0, yaw0 = sim.u, sim.yaw
    sticks(page, throttle=-1.0, yaw=0.6)
    wait_until(lambda: sim.u > u0 + 1.0 and sim.sticks.z > 0.9 and sim.sticks.r > 0.5, "climbing and turning",
               show=lambda: (round(sim.u - u0, 1), sim.sticks.z, sim.sticks.r))
    assert (sim.yaw - yaw0) % 360.0 > 5.0
    # released: all centred, no button -> Hold, and nothing more comes
    sticks(page)
    wait_until(lambda: sim.flight_mode == "HOLD", "Hold after the sticks were released", 10.0)
    gamepad_state(page, "ready", "sticks centred")
    assert still(sim, page) < 0.3
    page.get_by_role("tab", name="Vehicle").click()
    page.get_by_role("button", name="Set mode", exact=True).wait_for()
    B.dismiss_toasts(page)
    page.screenshot(path=str(DOCS / "webview-vehicle.png"))
    page.close()


def test_hidden_page_holds_and_sticks_resume_when_it_shows_again(running, ctx, opened):
    page = pilot_in_control(running, ctx, opened)
    sim = hover(running, page)
    c0 = sim.sticks.count
    sticks(page, roll=0.8)
    wait_until(lambda: sim.flight_mode == "POSCTL" and sim.sticks.count - c0 >= 20, "flying by the sticks", 30.0)
    page.evaluate(HIDE_JS, True)  # the pilot switched tabs, sticks still deflected
    wait_until(lambda: sim.flight_mode == "HOLD", "Hold once the page was hidden", 10.0)
    gamepad_state(page, "hidden", "page hidden")
    assert still(sim, page) < 0.3
    assert any(r.intent == "manual_stop" and r.ok for r in running.station.ctx.vehicle_board.results())
    page.evaluate(HIDE_JS, False)
    c1 = sim.sticks.count
    wait_until(lambda: sim.flight_mode == "POSCTL" and sim.sticks.count - c1 >= 10, "the sticks again", 30.0)
    sticks(page)
    wait_until(lambda: sim.flight_mode == "HOLD", "Hold after the sticks were released", 10.0)
    land(running)
    page.close()


def test_pilot_without_control_and_supervisor_send_no_sticks(running, ctx, opened, caplog):
    st, sim = running.station, sim_of(running)
    holder = pilot_in_control(running, ctx, opened)
    second = open_page(opened, ctx, st.ctx.web["pilot"].url)
    second.locator("[data-aerotag=control]", has_text="read-only").wait_for(timeout=90_000)
    c0 = sim.sticks.count
    with caplog.at_level(logging.WARNING, logger="ui.control"):
        sticks(second, pitch=-1.0)
        text = gamepad_state(second, "refused", "this page is not in control")
        assert "Take control" in text
        second.get_by_text("manual control: this page is not in control").first.wait_for(timeout=10_000)
        second.wait_for_timeout(1500)
    assert sim.sticks.count == c0
    refusals = [r for r in caplog.records if "REFUSED manual_control" in r.getMessage()]
    assert 1 <= len(refusals) <= 2  # audited once per 5 s, not 25 times a second
    sticks(second)
    sup = open_page(opened, ctx, st.ctx.web["supervisor"].url)
    sticks(sup, pitch=-1.0)
    sup.wait_for_timeout(1500)
    assert sup.locator("[data-aerotag=gamepad]").count() == 0
    assert sup.evaluate("() => window.__aerotagGamepad === undefined")
    assert sim.sticks.count == c0
    sup.close()
    second.close()
    holder.close()


def test_stick_link_refuses_a_connection_without_a_key_and_messages_that_are_not_sticks(running, ctx, opened):
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    sim = sim_of(running)
    page = pilot_in_control(running, ctx, opened)
    view = running.station.ctx.web["pilot"]
    base = f"ws://127.0.0.1:{view.sticks.port}/sticks"
    with connect(f"{base}?key=not-a-page-key") as ws:
        with pytest.raises(ConnectionClosed) as e:
            ws.recv(timeout=10)
        assert e.value.rcvd.code == 1008 and "unknown or expired page key" in e.value.rcvd.reason
    c0 = sim.sticks.count
    with connect(f"{base}?key={server_page(running).gamepad.key}") as ws:  # what a broken page could send
        ws.send("x=1")
        assert "not a stick message" in json.loads(ws.recv(timeout=10))["message"]
        ws.send(json.dumps({"t": "sticks", "x": 5, "y": 0, "z": 0.5, "r": 0}))
        assert "x must be a number in -1..1" in json.loads(ws.recv(timeout=10))["message"]
        ws.send(json.dumps({"t": "sticks", "x": 0, "y": 0, "z": None, "r": 0}))
        assert "z must be a number in 0..1" in json.loads(ws.recv(timeout=10))["message"]
        ws.send(json.dumps({"t": "fly"}))
        assert "unknown stick message 'fly'" in json.loads(ws.recv(timeout=10))["message"]
    page.wait_for_timeout(500)
    assert sim.sticks.count == c0
    gamepad_state(page, "ready", "Test pad")  # the page itself still works
    key = server_page(running).gamepad.key
    page.close()
    wait_until(lambda: not view.pages, "the page to close at the station")
    with connect(f"{base}?key={key}") as ws:  # a closed page's key opens nothing
        with pytest.raises(ConnectionClosed) as e:
            ws.recv(timeout=10)
        assert e.value.rcvd.code == 1008
