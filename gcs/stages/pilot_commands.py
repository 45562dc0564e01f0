"""The pilot's commands beyond the basic flight actions, carried out through the VehicleLink:
flight mode by name, altitude, speed, camera ROI, add a waypoint, parameters (refresh, set, import
a `.params` file), the plan's geofence (upload, download), manual control with its dead-man rule.

Each outcome goes to the vehicle board (`station.ctx.vehicle_board`, gcs/vehicle_board.py) for
the page that sent it; a failure also raises the `command_failed` alert as every intent does.

Intents (args):
  set_mode {mode}                  a name of the vehicle's family (PX4 or ArduPilot)
  set_altitude {altitude_m}        above home, where the vehicle is
  set_speed {speed_m_s}
  roi {latitude_deg, longitude_deg, altitude_m}   camera on this point (altitude above home, 0 = ground)
  add_waypoint {latitude_deg, longitude_deg, altitude_m}   appended to the mission (before RTL/land) and uploaded
  params_refresh {}                read every parameter
  param_set {name, value}          typed as on board
  params_import {text}             a QGroundControl or Mission Planner file: all or nothing
  fence_upload {plan?}             the plan's geoFence/rallyPoints (a plan dict; default: the mission plan's)
  fence_download {}
  manual_control {x, y, z, r}      sticks, 20-50 Hz; none for MANUAL_DEAD_MAN_S = hold
  manual_stop {}                   sticks released (or the page hidden): hold now
"""
from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING

from drivers.geofence import fence_from_plan
from drivers.params_file import ParamValue, check_against, parse_params
from drivers.vehicle import (FRAME_GLOBAL_RELATIVE_ALT, NAV_LAND, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT,
                             MissionItem, MissionPlan, VehicleError)
from fusion.types import Intent

if TYPE_CHECKING:
    from gcs.station import Station

log = logging.getLogger("gcs.stages.pilot_commands")

PILOT_COMMAND_INTENTS = frozenset({"set_mode", "set_altitude", "set_speed", "roi", "add_waypoint", "params_refresh",
                                   "param_set", "params_import", "fence_upload", "fence_download",
                                   "manual_control", "manual_stop"})
LANES = {"roi": "gimbal", "manual_control": "manual", "manual_stop": "manual", "params_refresh": "params",
         "param_set": "params", "params_import": "params"}
NOT_A_TAKEOVER = frozenset({"params_refresh", "param_set", "params_import", "fence_download"})
MANUAL_DEAD_MAN_S = 0.5
ALL_PAGES = "*"  # the origin of a board result every pilot page shows (what the vehicle reports by itself)


def board(station: "Station"):
    b = station.ctx.vehicle_board
    if b is None:
        from gcs.vehicle_board import VehicleBoard
        b = station.ctx.vehicle_board = VehicleBoard()
    return b


def record(station: "Station", intent: Intent, ok: bool, message: str) -> None:
    board(station).result(intent.name, intent.origin, ok, message)


def publish_modes(station: "Station", link) -> None:
    names = getattr(link, "flight_mode_names", None)
    if callable(names):
        board(station).set_modes(getattr(link, "autopilot_family", "px4"), names())


def _home_amsl(station: "Station") -> float:
    v = station.state.vehicle
    home = v.home or v.position
    if home is None:
        raise VehicleError("no home position yet")
    return home.absolute_altitude_m


def _latlon(a: dict) -> tuple[float, float]:
    lat, lon = float(a["latitude_deg"]), float(a["longitude_deg"])
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise VehicleError(f"position {lat}, {lon} is not a latitude/longitude")
    return lat, lon


def waypoint_index(plan: MissionPlan | None) -> int:
    """Where `with_waypoint` puts the new waypoint: before the plan's final RTL/land items."""
    items = list(plan.items) if plan is not None and plan.items else [None]  # an empty plan gets a take-off first
    at = len(items)
    while at > 0 and items[at - 1] is not None and items[at - 1].command in (NAV_RETURN_TO_LAUNCH, NAV_LAND):
        at -= 1
    return at


def with_waypoint(plan: MissionPlan | None, lat: float, lon: float, alt_m: float) -> MissionPlan:
    """The plan with one more waypoint before its final RTL/land (a take-off first when it was empty)."""
    items = list(plan.items) if plan is not None else []
    wp = MissionItem(NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, 0.0, float("nan")), lat, lon, alt_m)
    at = waypoint_index(plan)
    if not items:
        items = [MissionItem(NAV_TAKEOFF, FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, 0.0, float("nan")), 0.0, 0.0, alt_m)]
    items.insert(at, wp)
    if plan is None:
        return MissionPlan(items=tuple(items))
    return MissionPlan(items=tuple(items), home=plan.home, cruise_speed_m_s=plan.cruise_speed_m_s,
                       hover_speed_m_s=plan.hover_speed_m_s, vehicle_type=plan.vehicle_type,
                       firmware_type=plan.firmware_type, extra=dict(plan.extra))


async def execute(station: "Station", link, intent: Intent) -> str:
    """Carry out one pilot command; returns what the page is told. Raises VehicleError/ValueError."""
    from gcs.stages.vehicle import show_mission

    a, n = intent.args, intent.name
    if n == "set_mode":
        mode = str(a["mode"]).strip().upper()
        await link.set_flight_mode(mode)
        return f"flight mode {mode}: accepted by the vehicle"
    if n == "set_altitude":
        await link.set_altitude(float(a["altitude_m"]))
        return f"climbing/descending to {float(a['altitude_m']):.1f} m above home"
    if n == "set_speed":
        await link.set_speed(float(a["speed_m_s"]))
        return f"speed {float(a['speed_m_s']):.1f} m/s: accepted"
    if n == "roi":
        lat, lon = _latlon(a)
        from gcs.stages.vehicle import _gimbal_control
        await _gimbal_control(station, link)
        await link.point_gimbal_at(lat, lon, _home_amsl(station) + float(a.get("altitude_m") or 0.0))
        station.ctx.follow = None  # a fixed point replaces a person being followed
        return f"camera on {lat:.6f}, {lon:.6f}"
    if n == "add_waypoint":
        lat, lon = _latlon(a)
        alt = float(a.get("altitude_m", station.state.vehicle.relative_altitude_m or 10.0))
        if not 1.0 <= alt <= 500.0:
            raise VehicleError(f"waypoint altitude {alt} m out of range (1..500 m above home)")
        old = station.ctx.mission_plan
        keep = await _item_under_way(station, link, old)
        plan = with_waypoint(old, lat, lon, alt)
        await link.upload_mission(plan)  # the vehicle starts the new mission from its first item...
        show_mission(station, plan)
        said = f"waypoint {len(plan.waypoints())} added and the mission uploaded ({len(plan.items)} items)"
        if keep is None:
            return said
        seq = keep if keep < waypoint_index(old) else keep + 1
        await link.set_mission_current(seq)  # ...so it is told to carry on with the item it was flying
        return f"{said}; carrying on with item {seq + 1}"
    if n == "params_refresh":
        params = await link.list_params()
        board(station).set_params(params)
        return f"{len(params)} parameters read"
    if n == "param_set":
        name = str(a["name"]).strip()
        on_board = board(station).params or await link.list_params()
        if name not in on_board:
            raise VehicleError(f"set parameter: the vehicle has no parameter '{name}'")
        p = ParamValue(name, float(a["value"]), on_board[name].is_int)
        await link.set_param_value(p)
        board(station).update_param(p)
        return f"{name} = {p.value:g}"
    if n == "params_import":
        params = parse_params(str(a["text"]))  # the whole file first: one bad line changes nothing
        on_board = await link.list_params()
        check_against(params, on_board)
        done = 0
        try:
            for p in params:
                await link.set_param_value(ParamValue(p.name, p.value, on_board[p.name].is_int))
                done += 1
        except VehicleError as e:
            raise VehicleError(f"import stopped after {done} of {len(params)} parameters: {e}") from None
        finally:
            board(station).set_params(await link.list_params())
        return f"{done} parameters imported"
    if n == "fence_upload":
        plan = a.get("plan")
        if plan is None:
            mp = station.ctx.mission_plan
            plan = dict(mp.extra) if mp is not None else {}
        fence = fence_from_plan(plan)  # FenceError (a fence that does not close): nothing is uploaded
        await link.upload_geofence(fence)
        return (f"geofence uploaded: {len(fence.polygons)} polygon(s), {len(fence.circles)} circle(s), "
                f"{len(fence.rally)} rally point(s)")
    if n == "fence_download":
        fence = await link.download_geofence()
        return f"geofence on board: {len(fence.polygons)} polygon(s), {len(fence.circles)} circle(s)"
    if n == "manual_stop":
        await link.stop_manual_control()
        return "sticks released: holding"
    raise VehicleError(f"'{n}' is not a pilot command")


async def _item_under_way(station: "Station", link, plan: MissionPlan | None) -> int | None:
    """The index of the mission item the vehicle is flying (or paused at) when that mission is `plan`;
    None when there is none to keep: no mission, not started, finished, or not this plan on board."""
    v = station.state.vehicle
    if plan is None or not plan.items or v.mission_total != len(plan.items) or v.mission_current <= 0 \
            or not callable(getattr(link, "set_mission_current", None)):
        return None
    try:
        progress = await link.mission_progress()
    except VehicleError as e:
        log.info("add waypoint: no mission progress (%s); the mission starts over", e)
        return None
    if progress.finished or not 0 < progress.current < len(plan.items):
        return None
    return progress.current


async def manual_lane(station: "Station", link, queue: asyncio.Queue, run_intent) -> None:
    """Sticks: only the newest matters (a late one is worse than none); when they stop coming for
    MANUAL_DEAD_MAN_S while flying by hand, centre them and hold (the browser's dead-man rule, here
    too in case the page dies without saying so)."""
    active = False
    while True:
        try:
            intent = await asyncio.wait_for(queue.get(), MANUAL_DEAD_MAN_S if active else None)
        except asyncio.TimeoutError:
            active = False
            log.warning("manual control: no sticks for %.1f s, holding", MANUAL_DEAD_MAN_S)
            await run_intent(Intent("manual_stop", {}, origin="dead-man"))
            continue
        while not queue.empty():
            nxt = queue.get_nowait()
            if nxt.name == "manual_stop" or intent.name != "manual_stop":
                intent = nxt
        if intent.name == "manual_stop":
            active = False
            await run_intent(intent)
            continue
        if not active:
            from gcs.stages.vehicle import pilot_took_control
            pilot_took_control(station, f"manual control from {intent.origin or 'the pilot'}")
        active = True
        a = intent.args
        try:
            await link.manual_control(float(a.get("x", 0.0)), float(a.get("y", 0.0)), float(a.get("z", 0.5)),
                                      float(a.get("r", 0.0)))
        except (VehicleError, ValueError, TypeError) as e:
            record(station, intent, False, str(e))
            log.info("manual control: %s", e)
