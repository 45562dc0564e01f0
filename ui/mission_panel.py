"""The pilot page's mission editor (a folder under the Map tab): a small mission editor saved as a QGroundControl `.plan`.

Waypoints (at E/N metres from the mission origin, at the drone, or clicked on the map with *Add
waypoint*), an altitude, a point of interest (ROI) on the selected person, and an orbit around the
selected person: a ring of waypoints at the radius, with the camera held on them (an ROI before the
ring, ROI off after it), so it flies on any autopilot that flies waypoints. *Open .plan* reads a plan
from the plans folder (one QGroundControl wrote included: its survey items fly and are saved back
verbatim, drivers/qgc_plan.py); *Save .plan* writes one there; *Upload to vehicle* saves and sends a
`mission_upload` intent with the file's path, which, like every command, only the page in control gets
through (`WebView.submit`). Editing itself commands nothing, so any pilot page may prepare a mission.
"""
from __future__ import annotations

import html
import logging
import math
import re
from collections.abc import Callable
from pathlib import Path

from drivers.qgc_plan import PlanError, load_plan, save_plan
from drivers.vehicle import FRAME_GLOBAL_RELATIVE_ALT, MissionItem, MissionPlan
from fusion.types import GeoPoint, Intent
from fusion.geodesy import enu_to_geo, geo_to_enu

log = logging.getLogger("ui.mission")

NAV_WAYPOINT, NAV_RTL, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE = 16, 20, 195, 197
ORBIT_POINTS = 12  # a ring of 12 waypoints: 30 degrees apart, within 2 % of the circle's length
NAMES = {16: "waypoint", 20: "return to launch", 21: "land", 22: "take off", 195: "ROI", 197: "ROI off",
         178: "change speed", 206: "camera trigger distance", 530: "camera mode"}
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9 _.-]{0,80}$")


class MissionError(ValueError):
    pass


def plan_file(folder: Path, name: str) -> Path:
    """A file in the plans folder from what the pilot typed (no paths: the page names files, never folders)."""
    name = name.strip()
    if name.endswith(".plan"):
        name = name[:-5]
    if not _SAFE_NAME.match(name) or ".." in name:
        raise MissionError(f"'{name}' is not a plan name (letters, digits, space, _ . -; no folders)")
    return folder / f"{name}.plan"


def orbit_items(centre_en: tuple[float, float], radius_m: float, altitude_m: float, origin: GeoPoint,
                *, points: int = ORBIT_POINTS) -> list[MissionItem]:
    """ROI on the centre, a closed ring of waypoints around it (counter-clockwise from east), ROI off."""
    if not (radius_m > 0 and math.isfinite(radius_m)):
        raise MissionError(f"orbit radius must be a positive number of metres, not {radius_m}")
    c = enu_to_geo(origin, centre_en[0], centre_en[1])
    out = [MissionItem(DO_SET_ROI_LOCATION, FRAME_GLOBAL_RELATIVE_ALT, latitude_deg=c.latitude_deg,
                       longitude_deg=c.longitude_deg, altitude_m=0.0)]
    for k in range(points + 1):
        a = 2 * math.pi * k / points
        g = enu_to_geo(origin, centre_en[0] + radius_m * math.cos(a), centre_en[1] + radius_m * math.sin(a))
        out.append(MissionItem(NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, latitude_deg=g.latitude_deg,
                               longitude_deg=g.longitude_deg, altitude_m=altitude_m))
    out.append(MissionItem(DO_SET_ROI_NONE, FRAME_GLOBAL_RELATIVE_ALT))
    return out


def items_html(plan: MissionPlan, origin: GeoPoint | None, source: str) -> str:
    rows = []
    for i, it in enumerate(plan.items):
        where = ""
        if it.latitude_deg or it.longitude_deg:
            where = f"{it.latitude_deg:.6f}, {it.longitude_deg:.6f}"
            if origin is not None:
                e, n = geo_to_enu(origin, it.latitude_deg, it.longitude_deg)
                where += f" (E {e:.0f}, N {n:.0f} m)"
        alt = "" if it.altitude_m != it.altitude_m else f"{it.altitude_m:.0f} m"
        rows.append(f"<tr><td>{i + 1}</td><td>{html.escape(NAMES.get(it.command, str(it.command)))}</td>"
                    f"<td>{html.escape(where)}</td><td>{alt}</td></tr>")
    head = (f"<div data-aerotag='mission-count'>{len(plan.items)} items"
            + (f" · from {html.escape(source)}" if source else "") + "</div>")
    return ("<div data-aerotag='mission' style='font-size:12px;max-height:260px;overflow-y:auto'>" + head
            + "<table style='width:100%'><tr><th>#</th><th>item</th><th>where</th><th>alt</th></tr>"
            + "".join(rows) + "</table></div>")


class MissionEditor:
    def __init__(self, page, gui, *, folder: Path, submit: Callable[[Intent], bool]) -> None:
        self.page, self.gui, self.folder, self.submit = page, gui, Path(folder), submit
        self.plan = MissionPlan(items=())
        self.source = ""
        self.altitude = gui.add_number("Altitude above home (m)", initial_value=20.0, min=2.0, max=120.0, step=0.5)
        self.east = gui.add_number("East (m)", initial_value=0.0, step=1.0)
        self.north = gui.add_number("North (m)", initial_value=0.0, step=1.0)
        gui.add_button("Add waypoint at E/N").on_click(lambda _e: self._guard(self._add_en))
        gui.add_button("Add waypoint at the drone").on_click(lambda _e: self._guard(self._add_drone))
        gui.add_button("Point camera at selected person (ROI)").on_click(lambda _e: self._guard(self._roi))
        self.radius = gui.add_number("Orbit radius (m)", initial_value=15.0, min=2.0, max=200.0, step=1.0)
        gui.add_button("Orbit selected person").on_click(lambda _e: self._guard(self._orbit))
        gui.add_button("Return to launch at the end").on_click(
            lambda _e: self._guard(lambda: self._append([MissionItem(NAV_RTL, FRAME_GLOBAL_RELATIVE_ALT)])))
        gui.add_button("Remove last item").on_click(lambda _e: self._guard(self._remove_last))
        gui.add_button("Clear").on_click(lambda _e: self._guard(self._clear))
        self.name = gui.add_text("Plan name", initial_value="mission")
        gui.add_button("Save .plan").on_click(lambda _e: self._guard(self._save))
        gui.add_button("Open .plan").on_click(lambda _e: self._guard(self._open))
        gui.add_button("Upload to vehicle", color="green").on_click(lambda _e: self._guard(self._upload))
        self.list = gui.add_html("")
        self.status = gui.add_html("")
        self._show()

    # ---------------------------------------------------------------- helpers
    def _guard(self, fn: Callable[[], None]) -> None:
        """A click's work; a bad input is told on the page and changes nothing."""
        try:
            fn()
        except (MissionError, PlanError) as e:
            self._say(str(e), error=True)
        except Exception as e:
            log.exception("mission editor")
            self._say(f"{type(e).__name__}: {e}", error=True)

    def _say(self, text: str, *, error: bool = False) -> None:
        colour = "#c00" if error else "#060"
        self.status.content = (f"<div data-aerotag='mission-status' style='font-size:12px;color:{colour}'>"
                               f"{html.escape(text)}</div>")

    def _origin(self) -> GeoPoint:
        origin = self.page.view.state.origin
        if origin is None:
            raise MissionError("no mission origin yet (the vehicle's home): waypoints cannot be placed")
        return origin

    def _alt(self) -> float:
        a = float(self.altitude.value)
        if not (2.0 <= a <= 120.0):
            raise MissionError(f"altitude {a:g} m is outside 2-120 m")
        return a

    def _append(self, items: list[MissionItem]) -> None:
        home = self.plan.home
        if home is None and self.page.view.state.origin is not None:
            home = self.page.view.state.origin
        self.plan = MissionPlan(items=self.plan.items + tuple(items), home=home,
                                cruise_speed_m_s=self.plan.cruise_speed_m_s, hover_speed_m_s=self.plan.hover_speed_m_s,
                                vehicle_type=self.plan.vehicle_type, firmware_type=self.plan.firmware_type,
                                extra=self.plan.extra)
        self._show()

    def _waypoint(self, east_m: float, north_m: float, altitude_m: float) -> MissionItem:
        if not (math.isfinite(east_m) and math.isfinite(north_m)):
            raise MissionError("the point is not a number")
        g = enu_to_geo(self._origin(), east_m, north_m)
        return MissionItem(NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, latitude_deg=g.latitude_deg,
                           longitude_deg=g.longitude_deg, altitude_m=altitude_m)

    def _selected_ground(self) -> tuple[float, float]:
        key = self.page.selected
        if key is None:
            raise MissionError("select a person first (Select person, or click them in the 3D map)")
        target = self.page.target_of(self.page.stable_key(key))
        if target is None:
            raise MissionError("the selected person has no ground position yet")
        return float(target["east_m"]), float(target["north_m"])

    def _show(self) -> None:
        self.list.content = items_html(self.plan, self.page.view.state.origin, self.source)

    # ---------------------------------------------------------------- actions
    def _add_en(self) -> None:
        self._append([self._waypoint(float(self.east.value), float(self.north.value), self._alt())])
        self._say(f"waypoint {len(self.plan.items)} added")

    def _add_drone(self) -> None:
        d = self.page.view.state.scene.drone_enu_m
        if d is None or not all(math.isfinite(v) for v in d[:2]):
            raise MissionError("the drone's position is not known")
        self._append([self._waypoint(float(d[0]), float(d[1]), self._alt())])
        self._say(f"waypoint {len(self.plan.items)} added at the drone")

    def add_from_map(self, args: dict) -> None:
        """The map's *Add waypoint* (its dialog was the confirmation)."""
        self._guard(lambda: (self._append([self._waypoint(float(args["east_m"]), float(args["north_m"]),
                                                           float(args.get("altitude_m", self._alt())))]),
                             self._say(f"waypoint {len(self.plan.items)} added from the map")))

    def _roi(self) -> None:
        e, n = self._selected_ground()
        g = enu_to_geo(self._origin(), e, n)
        self._append([MissionItem(DO_SET_ROI_LOCATION, FRAME_GLOBAL_RELATIVE_ALT, latitude_deg=g.latitude_deg,
                                  longitude_deg=g.longitude_deg, altitude_m=0.0)])
        self._say("camera on the selected person from here on")

    def _orbit(self) -> None:
        e, n = self._selected_ground()
        items = orbit_items((e, n), float(self.radius.value), self._alt(), self._origin())
        self._append(items)
        self._say(f"orbit of {float(self.radius.value):g} m around the selected person: {len(items)} items")

    def _remove_last(self) -> None:
        if not self.plan.items:
            raise MissionError("the mission is empty")
        self.plan = MissionPlan(items=self.plan.items[:-1], home=self.plan.home,
                                cruise_speed_m_s=self.plan.cruise_speed_m_s, hover_speed_m_s=self.plan.hover_speed_m_s,
                                vehicle_type=self.plan.vehicle_type, firmware_type=self.plan.firmware_type,
                                extra=self.plan.extra)
        self._show()
        self._say("last item removed")

    def _clear(self) -> None:
        self.plan, self.source = MissionPlan(items=()), ""
        self._show()
        self._say("mission cleared")

    def _save(self) -> Path:
        if not self.plan.items:
            raise MissionError("nothing to save: the mission is empty")
        path = plan_file(self.folder, str(self.name.value))
        save_plan(self.plan, path)
        self._say(f"saved {path.name} ({len(self.plan.items)} items) in {self.folder}")
        return path

    def _open(self) -> None:
        path = plan_file(self.folder, str(self.name.value))
        plan = load_plan(path)  # PlanError with the reason: nothing changes
        self.plan, self.source = plan, path.name
        self._show()
        self._say(f"opened {path.name}: {len(plan.items)} items")

    def _upload(self) -> None:
        path = self._save()
        if self.submit(Intent("mission_upload", {"path": str(path)}, origin=f"pilot@{self.page.address}")):
            self._say(f"uploading {path.name} ({len(self.plan.items)} items) to the vehicle")
