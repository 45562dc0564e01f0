"""The pilot page's mission editor in headless chromium against the simulated vehicle over MAVSDK:
waypoints typed in, saved as a .plan and uploaded (the vehicle's own mission list is checked), a
QGroundControl survey plan opened and uploaded whole, bad names and corrupt files refused with a
message and nothing changed, a pilot page without control refused, no mission editor for the supervisor."""
import asyncio
import copy
import json
import shutil
import threading
import time
from pathlib import Path

import pytest

from gcs.lab.benchmarks import _browser as B

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not B.chromium_available(), reason="needs Debian chromium (make sysdeps)")]

REAL = Path(__file__).parent / "data" / "qgc_survey.plan"


class Station:
    def __init__(self, plans: Path) -> None:
        from drivers.sim.vehicle import SimVehicle
        from gcs.config import load_config

        self.sim = SimVehicle("udpin://127.0.0.1:0").start()
        self.cfg = copy.deepcopy(load_config(None, [f"web.plans_dir={plans}"]))
        self.cfg["web"].update(port=0, supervisor_port=0)
        self.cfg["vehicle"]["connect"] = f"udpout://127.0.0.1:{self.sim.port}"
        self.holder: dict = {}
        self.thread = threading.Thread(target=self._main, name="station", daemon=True)

    def _main(self) -> None:
        from gcs.bootstrap import bootstrap

        async def go():
            st = bootstrap(self.cfg, sim=self.sim, web=True, zenoh=False)
            self.holder["station"], self.holder["loop"] = st, asyncio.get_running_loop()
            await st.run(600)

        asyncio.run(go())

    def start(self) -> "Station":
        self.thread.start()
        deadline = time.monotonic() + 60
        while "station" not in self.holder or self.holder["station"].ctx.web is None \
                or self.holder["station"].state.vehicle.home is None:
            assert time.monotonic() < deadline and self.thread.is_alive(), "the station did not start"
            time.sleep(0.1)
        return self

    def url(self, role: str) -> str:
        return self.holder["station"].ctx.web[role].url

    def stop(self) -> None:
        if "loop" in self.holder:
            self.holder["loop"].call_soon_threadsafe(self.holder["station"].stop)
        self.thread.join(timeout=60)
        self.sim.stop()


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    return tmp_path_factory.mktemp("plans")


@pytest.fixture(scope="module")
def st(plans):
    s = Station(plans).start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def ctx():
    with B.browser(viewport=(1280, 800)) as c:
        yield c


def wait(pred, what: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, f"timed out after {timeout_s:.0f} s waiting for {what}"
        time.sleep(0.1)


def set_field(page, label: str, value) -> None:
    # the input after its label (viser's text input is not tied to its label by id)
    box = page.locator("label").filter(has_text=label).first.locator("xpath=following::input[1]")
    box.fill(str(value))
    box.press("Tab")  # viser sends the value on change
    page.wait_for_timeout(300)


def open_editor(page) -> None:
    page.get_by_role("tab", name="Map").click(timeout=90_000)
    page.get_by_text("Mission editor", exact=True).click(timeout=60_000)
    page.get_by_text("Add waypoint at E/N", exact=True).wait_for(timeout=30_000)


def count_text(page) -> str:
    return page.locator("[data-aerotag=mission-count]").inner_text()


def status_text(page) -> str:
    return page.locator("[data-aerotag=mission-status]").inner_text()


def test_typed_waypoints_saved_and_uploaded_to_the_vehicle(st, ctx, plans):
    from drivers.qgc_plan import load_plan

    page = B.open_page(ctx, st.url("pilot"))
    try:
        B.take_control(page, timeout_ms=90_000)
        open_editor(page)
        set_field(page, "Altitude above home (m)", 25)
        for e, n in ((10, 20), (-10, 20)):
            set_field(page, "East (m)", e)
            set_field(page, "North (m)", n)
            page.get_by_role("button", name="Add waypoint at E/N", exact=True).click()
        page.get_by_role("button", name="Return to launch at the end", exact=True).click()
        page.locator("[data-aerotag=mission-count]").filter(has_text="3 items").wait_for(timeout=30_000)

        set_field(page, "Plan name", "../outside")  # bad input: refused, nothing written, nothing lost
        page.get_by_role("button", name="Save .plan", exact=True).click()
        page.get_by_text("is not a plan name").wait_for(timeout=30_000)
        assert not (plans.parent / "outside.plan").exists() and "3 items" in count_text(page)

        set_field(page, "Plan name", "field")
        page.get_by_role("button", name="Upload to vehicle", exact=True).click()
        wait(lambda: [i.command for i in st.sim.mission] == [16, 16, 20], "the vehicle holding the 3 items")
        page.locator("[data-aerotag=mission-status]").filter(has_text="uploading field.plan").wait_for(timeout=30_000)
        saved = load_plan(plans / "field.plan")
        assert [round(i.altitude_m) for i in saved.items[:2]] == [25, 25]
        home = st.holder["station"].state.vehicle.home
        assert saved.items[0].latitude_deg > home.latitude_deg  # 20 m north of home
        assert [i.x for i in st.sim.mission[:2]] == \
            [round(i.latitude_deg * 1e7) for i in saved.items[:2]]
    finally:
        page.close()


def test_qgroundcontrol_survey_opened_and_uploaded_whole(st, ctx, plans):
    shutil.copy(REAL, plans / "survey.plan")
    (plans / "broken.plan").write_text("{not json")
    page = B.open_page(ctx, st.url("pilot"))
    try:
        B.take_control(page, timeout_ms=90_000)
        open_editor(page)
        set_field(page, "Plan name", "survey")
        page.get_by_role("button", name="Open .plan", exact=True).click()
        page.locator("[data-aerotag=mission-count]").filter(has_text="13 items").wait_for(timeout=30_000)
        set_field(page, "Plan name", "broken")
        page.get_by_role("button", name="Open .plan", exact=True).click()
        page.get_by_text("not JSON").wait_for(timeout=30_000)
        # the survey is still there
        page.locator("[data-aerotag=mission-count]").filter(has_text="13 items").wait_for(timeout=30_000)
        set_field(page, "Plan name", "survey copy")
        page.get_by_role("button", name="Upload to vehicle", exact=True).click()
        wait(lambda: len(st.sim.mission) == 13, "the vehicle holding the survey's 13 items", 60)
        orig = json.loads(REAL.read_text())["mission"]["items"]
        assert json.loads((plans / "survey copy.plan").read_text())["mission"]["items"] == orig
    finally:
        page.close()


def test_a_pilot_page_without_control_cannot_upload_and_the_supervisor_has_no_editor(st, ctx):
    holder = B.open_page(ctx, st.url("pilot"))
    other = B.open_page(ctx, st.url("pilot"))
    sup = B.open_page(ctx, st.url("supervisor"))
    try:
        B.take_control(holder, timeout_ms=90_000)
        before = [i.command for i in st.sim.mission]
        open_editor(other)
        set_field(other, "East (m)", 5)
        other.get_by_role("button", name="Add waypoint at E/N", exact=True).click()
        other.locator("[data-aerotag=mission-count]").filter(has_text="1 items").wait_for(timeout=30_000)  # preparing a mission commands nothing
        set_field(other, "Plan name", "not mine")
        other.get_by_role("button", name="Upload to vehicle", exact=True).click()
        other.get_by_text("this page is not in control").first.wait_for(timeout=30_000)
        time.sleep(1.0)
        assert [i.command for i in st.sim.mission] == before
        sup.get_by_role("tab", name="Map").click(timeout=90_000)
        sup.locator("[data-aerotag=map-info]").wait_for(timeout=60_000)
        assert sup.get_by_text("Mission editor").count() == 0
    finally:
        for p in (holder, other, sup):
            p.close()
