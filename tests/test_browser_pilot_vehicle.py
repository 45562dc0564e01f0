"""The pilot page's Vehicle tab in real headless chromium against the simulated PX4 vehicle over
MAVSDK/UDP: each control's click, the MAVLink the vehicle received (its own state and command log),
the page's feedback; bad input (an unknown mode, a `.params` line that does not parse, a fence that
does not close) changes nothing and says why; a pilot page without control and the supervisor's
page cannot command. Screenshots in artifacts/.
"""
from __future__ import annotations

import logging
import re
from pathlib import Path

import pytest

from _vehicle_harness import wait_until, web_station_on_sim_vehicle
from drivers.sim.vehicle import SimVehicle, enu_to_geo
from drivers.vehicle import MissionPlan
from fusion.types import Intent
from gcs.lab.benchmarks import _browser as B

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not B.chromium_available(), reason="needs Debian chromium (make sysdeps)")]

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"
DO_SET_MODE, DO_CHANGE_SPEED, DO_REPOSITION = 176, 178, 192


@pytest.fixture(scope="module")
def running():
    with web_station_on_sim_vehicle() as st:
        yield st


@pytest.fixture(scope="module")
def ctx():
    ARTIFACTS.mkdir(exist_ok=True)
    with B.browser(viewport=(1280, 900)) as c:
        yield c


def sim_of(running) -> SimVehicle:
    return running.station.ctx.sim_vehicle


def vehicle_tab(running, ctx):
    page = B.open_page(ctx, running.station.ctx.web["pilot"].url)
    page.set_default_timeout(60_000)  # two shared cores: chromium, MAVSDK and the sim under others' load
    try:
        B.take_control(page, timeout_ms=90_000)
    except Exception:
        page.screenshot(path=str(ARTIFACTS / "browser_vehicle_failed.png"))
        raise
    leftover = page.get_by_role("button", name="Yes, take control", exact=True)
    if leftover.count() and leftover.is_visible():  # the confirmation came after the helper stopped waiting
        leftover.click()
    page.get_by_role("tab", name="Vehicle").click()
    return page


def feedback(page, text: str, ok: bool = True, timeout_ms: int = 15_000) -> str:
    loc = page.locator(f"[data-aerotag=vehicle-result][data-ok='{int(ok)}']", has_text=text).first
    loc.wait_for(timeout=timeout_ms)
    return loc.inner_text()


def field(page, label: str):
    """A text/number input by its label (viser's labels name no input of theirs for the accessibility tree)."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']/following::*[self::input or self::textarea][1]")


def typed(running, page, label: str, text: str, attr: str) -> None:
    """Type into a field and wait until the station has it (viser sends the value after the keystrokes)."""
    field(page, label).fill(text)
    panel = server_page(running).vehicle_panel
    wait_until(lambda: str(getattr(panel, attr).value) == text, f"the station to have {label} = {text}")


def confirm(page, title: str, yes: str) -> None:
    """Answer a confirmation dialog and wait until it has gone (its overlay would take the next click)."""
    page.get_by_text(f"Confirm: {title}").wait_for()
    page.get_by_role("button", name=yes, exact=True).click()
    page.get_by_text(f"Confirm: {title}").wait_for(state="hidden")


def server_page(running, page_index: int = -1):
    """The station's side of an open pilot page: what a forged websocket click would reach."""
    return list(running.station.ctx.web["pilot"].pages.values())[page_index]


def commands(sim, cmd: int) -> list:
    return [c for c in list(sim.commands_seen) if c[0] == cmd]


def test_mode_selector_lists_px4_modes_and_switches_with_confirmation(running, ctx):
    sim = sim_of(running)
    page = vehicle_tab(running, ctx)
    page.get_by_label("Mode (PX4)").click()
    options = page.get_by_role("option").all_inner_texts()
    assert {"POSCTL", "ALTCTL", "MISSION", "HOLD", "RTL"} <= set(options) and "LOITER" not in options
    page.get_by_role("option", name="POSCTL", exact=True).click()
    n0 = len(commands(sim, DO_SET_MODE))
    page.get_by_role("button", name="Set mode", exact=True).click()
    page.get_by_text("Confirm: Mode POSCTL").wait_for()
    page.wait_for_timeout(300)
    assert len(commands(sim, DO_SET_MODE)) == n0  # nothing sent before confirming
    confirm(page, "Mode POSCTL", "Yes, mode posctl")
    wait_until(lambda: sim.flight_mode == "POSCTL", "the vehicle in POSCTL")
    assert commands(sim, DO_SET_MODE)[-1][2] == 1.0
    feedback(page, "flight mode POSCTL: accepted by the vehicle")
    page.screenshot(path=str(ARTIFACTS / "browser_vehicle_tab.png"))
    # Hold is a safe mode: one click
    page.get_by_label("Mode (PX4)").click()
    page.get_by_role("option", name="HOLD", exact=True).click()
    page.get_by_role("button", name="Set mode", exact=True).click()
    wait_until(lambda: sim.flight_mode == "HOLD", "the vehicle in HOLD")
    page.close()


def test_unknown_mode_is_refused_with_the_known_names_and_changes_nothing(running, ctx):
    sim = sim_of(running)
    page = vehicle_tab(running, ctx)
    mode, n0 = sim.flight_mode, len(commands(sim, DO_SET_MODE))
    server_page(running).vehicle_panel.send("set_mode", mode="LOITER")  # what a forged click sends
    text = feedback(page, "unknown PX4 flight mode 'LOITER'", ok=False)
    assert "POSCTL" in text
    assert sim.flight_mode == mode and len(commands(sim, DO_SET_MODE)) == n0
    page.close()


def test_parameters_read_search_edit_import_export(running, ctx):
    sim = sim_of(running)
    page = vehicle_tab(running, ctx)
    page.get_by_role("button", name="Read parameters", exact=True).click()
    feedback(page, f"{len(sim.params)} parameters read")
    table = page.locator("[data-aerotag=params]")
    table.locator("[data-param=MPC_XY_CRUISE]").wait_for()
    field(page, "Search").fill("gf_")
    page.locator("[data-aerotag=params] [data-param=MPC_XY_CRUISE]").wait_for(state="detached")
    assert set(table.locator("tr").evaluate_all("rs => rs.map(r => r.dataset.param)")) == \
        {"GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"}
    # edit with confirmation
    typed(running, page, "Name", "GF_ACTION", "p_name")
    typed(running, page, "Value", "3", "p_value")
    page.get_by_role("button", name="Set parameter", exact=True).click()
    page.get_by_text("Confirm: Set GF_ACTION").wait_for()
    assert "from 2 to 3?" in page.get_by_role("dialog").inner_text()  # the old value and the new
    confirm(page, "Set GF_ACTION", "Yes, set gf_action")
    feedback(page, "GF_ACTION = 3")
    assert sim.params["GF_ACTION"][0] == 3
    # a file with one line that does not parse: a clear message, nothing changed
    before = {k: v[0] for k, v in sim.params.items()}
    typed(running, page, "Import .params", "MPC_XY_CRUISE,4\nMPC_Z_VEL_MAX_UP three\nGF_ACTION,1\n", "p_file")
    page.get_by_role("button", name="Import", exact=True).click()
    confirm(page, "Import parameters", "Yes, import parameters")
    feedback(page, "line 2: value 'three' of MPC_Z_VEL_MAX_UP is not a number", ok=False)
    assert {k: v[0] for k, v in sim.params.items()} == before
    # a good one (QGroundControl's format)
    typed(running, page, "Import .params",
          "# Vehicle-Id Component-Id Name Value Type\n1\t1\tMPC_XY_CRUISE\t4.5\t9\n1\t1\tGF_ACTION\t5\t6\n", "p_file")
    page.get_by_role("button", name="Import", exact=True).click()
    confirm(page, "Import parameters", "Yes, import parameters")
    feedback(page, "2 parameters imported")
    assert sim.params["MPC_XY_CRUISE"][0] == pytest.approx(4.5) and sim.params["GF_ACTION"][0] == 5
    with page.expect_download() as dl:
        page.get_by_role("button", name="Export .params", exact=True).click()
    text = Path(dl.value.path()).read_text()
    assert "1\t1\tGF_ACTION\t5\t6" in text and "MPC_XY_CRUISE\t4.5" in text
    page.close()


def _plan_with_fence(polygon) -> MissionPlan:
    return MissionPlan(items=(), extra={"geoFence": {"version": 2, "circles": [],
                                                     "polygons": [{"inclusion": True, "polygon": polygon}]}})


def test_geofence_that_does_not_close_is_not_uploaded_and_a_good_one_is(running, ctx):
    sim, st = sim_of(running), running.station
    page = vehicle_tab(running, ctx)
    h = sim.home
    st.ctx.mission_plan = _plan_with_fence([[h.latitude_deg, h.longitude_deg],
                                                     [h.latitude_deg + 0.001, h.longitude_deg]])
    page.get_by_role("button", name="Upload plan's geofence", exact=True).click()
    confirm(page, "Upload geofence", "Yes, upload geofence")
    feedback(page, "inclusion polygon 1 does not close", ok=False)
    assert sim.fence.items[1] == []
    corners = [enu_to_geo(h, e, n, 0) for e, n in ((-30, -30), (30, -30), (30, 30), (-30, 30))]
    st.ctx.mission_plan = _plan_with_fence([[c.latitude_deg, c.longitude_deg] for c in corners])
    page.get_by_role("button", name="Upload plan's geofence", exact=True).click()
    confirm(page, "Upload geofence", "Yes, upload geofence")
    feedback(page, "geofence uploaded: 1 polygon(s)")
    assert len(sim.fence.items[1]) == 4 and sim.fence.items[1][0].command == 5001
    page.close()


def test_camera_buttons_reach_the_camera_and_the_page_says_what_it_did(running, ctx):
    sim = sim_of(running)
    page = vehicle_tab(running, ctx)
    shots = sim.image_index
    page.get_by_role("button", name="Take photo", exact=True).click()
    wait_until(lambda: sim.image_index == shots + 1, "a photo")
    at = sim.position()  # on the ground, where CAMERA_IMAGE_CAPTURED says the camera was
    feedback(page, f"photo {shots + 1} taken at {at.latitude_deg:.6f}, {at.longitude_deg:.6f}")
    page.get_by_role("button", name="Start video", exact=True).click()
    wait_until(lambda: sim.recording_since is not None, "video recording")
    status = page.locator("[data-aerotag=camera-status][data-recording='1']")
    status.filter(has_text="recording video 0:0").wait_for(timeout=15_000)
    status.filter(has_text=re.compile(r"recording video 0:0[2-9]")).wait_for(timeout=15_000)  # the time runs
    page.get_by_role("button", name="Stop video", exact=True).click()
    wait_until(lambda: sim.recording_since is None, "video stopped")
    page.locator("[data-aerotag=camera-status][data-recording='0']",
                 has_text=f"not recording video (photos taken: {shots + 1})").wait_for(timeout=15_000)
    feedback(page, "video stop: done")
    page.screenshot(path=str(ARTIFACTS / "browser_vehicle_camera.png"))
    page.close()


def test_altitude_speed_goto_roi_and_waypoint_in_flight(running, ctx):
    sim, st = sim_of(running), running.station
    page = vehicle_tab(running, ctx)
    panel = server_page(running).vehicle_panel
    panel.send("arm")
    panel.send("takeoff", altitude_m=4.0)
    wait_until(lambda: sim.u > 3.6 and sim.flight_mode == "HOLD", "hovering at 4 m", 30.0)
    field(page, "Altitude (m)").fill("8")
    page.get_by_role("button", name="Change altitude", exact=True).click()
    page.get_by_text("Climb or descend to 8.0 m above home here?").wait_for()
    confirm(page, "Change altitude", "Yes, change altitude")
    wait_until(lambda: abs(sim.u - 8.0) < 0.5, "8 m", 30.0)
    field(page, "Speed (m/s)").fill("3")
    page.get_by_role("button", name="Set speed", exact=True).click()
    wait_until(lambda: sim.speed_m_s == pytest.approx(3.0), "3 m/s")
    assert commands(sim, DO_CHANGE_SPEED)
    # what the map's clicks send (docs/webview.md): goto with a relative altitude, roi, add_waypoint
    target = enu_to_geo(sim.home, 10.0, 5.0, 0.0)
    panel.send("goto", latitude_deg=target.latitude_deg, longitude_deg=target.longitude_deg, altitude_m=6.0)
    wait_until(lambda: abs(sim.e - 10) < 1.6 and abs(sim.n - 5) < 1.6 and abs(sim.u - 6) < 0.5, "at the goto", 30.0)
    panel.send("roi", latitude_deg=sim.home.latitude_deg, longitude_deg=sim.home.longitude_deg, altitude_m=0.0)
    wait_until(lambda: sim.roi is not None and abs(sim.roi[0]) < 0.5 and abs(sim.roi[2]) < 0.5, "the ROI at home")
    panel.send("add_waypoint", latitude_deg=target.latitude_deg, longitude_deg=target.longitude_deg, altitude_m=12.0)
    wait_until(lambda: len(sim.mission) == 2, "a mission of take-off + the new waypoint")
    assert sim.mission[1].command == 16 and sim.mission[1].z == pytest.approx(12.0)
    feedback(page, "waypoint 2 added")
    panel.send("land")
    wait_until(lambda: sim.landed and not sim.armed, "landed", 40.0)
    page.close()


def test_pilot_without_control_and_supervisor_cannot_command(running, ctx, caplog):
    sim, st = sim_of(running), running.station
    holder = vehicle_tab(running, ctx)
    second = B.open_page(ctx, st.ctx.web["pilot"].url)
    second.set_default_timeout(60_000)  # as vehicle_tab: two shared cores under others' load
    second.locator("[data-aerotag=control]", has_text="read-only").wait_for(timeout=90_000)
    try:
        second.get_by_role("tab", name="Vehicle").click(timeout=90_000)
    except Exception:
        second.screenshot(path=str(ARTIFACTS / "browser_vehicle_second_failed.png"))
        raise
    for name in ("Set mode", "Change altitude", "Set speed", "Take photo", "Upload plan's geofence"):
        assert second.get_by_role("button", name=name, exact=True).is_disabled(), name
    n0, mode = len(sim.commands_seen), sim.flight_mode
    with caplog.at_level(logging.WARNING, logger="ui.control"):
        server_page(running).vehicle_panel.send("set_mode", mode="POSCTL")  # a forged click
        second.get_by_text("this page is not in control").first.wait_for(timeout=10_000)
    assert any("REFUSED set_mode" in r.getMessage() for r in caplog.records)
    second.wait_for_timeout(500)
    assert sim.flight_mode == mode and not [c for c in sim.commands_seen[n0:] if c[0] == DO_SET_MODE]
    sup = B.open_page(ctx, st.ctx.web["supervisor"].url)
    assert sup.get_by_role("tab", name="Vehicle").count() == 0
    assert sup.get_by_role("button", name="Set mode", exact=True).count() == 0
    view = st.ctx.web["supervisor"]
    assert not view.submit(next(iter(view.pages.values())), Intent("set_mode", {"mode": "POSCTL"}))
    sup.close()
    second.close()
    holder.close()
