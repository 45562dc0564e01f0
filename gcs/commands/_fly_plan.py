"""The `gcs fly --plan` flight (upload, arm, start, follow progress, come home, land, stop the station)
and `--save-plan` (the vehicle's mission back into a QGroundControl .plan)."""
from __future__ import annotations

import asyncio
import logging
import time
from typing import TYPE_CHECKING

from drivers.vehicle import NAV_LAND, NAV_RETURN_TO_LAUNCH, MissionPlan, VehicleError
from gcs.stages.vehicle import PilotHasControl, ScriptedFlight, pilot_flying, show_mission

if TYPE_CHECKING:
    from gcs.station import Station

log = logging.getLogger("gcs.fly")


async def _until(station: "Station", pred, what: str, deadline: float) -> None:
    while not pred(station.state.vehicle):
        if time.monotonic() > deadline:
            raise VehicleError(f"timed out waiting for {what}")
        await asyncio.sleep(0.2)


async def fly_plan_stage(station: "Station", *, plan: MissionPlan, outcome: dict, timeout_s: float) -> None:
    """Fly the plan through a ScriptedFlight: it never fights the pilot. Once they take control (a flight
    or gimbal intent, or a flight mode the plan flight did not set) it sends nothing more, and the
    station stays up until the vehicle has landed and disarmed."""
    link = station.ctx.vehicle
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    script = ScriptedFlight(station, "plan flight", grace_s=2.0)

    def at_the_end(mode: str) -> bool:  # PX4 holds at the mission's end (lands or returns where it says so)
        v = station.state.vehicle
        return mode in ("HOLD", "RTL", "LAND") and v.mission_total > 0 and v.mission_current >= v.mission_total - 1

    script.allow = at_the_end
    watcher = asyncio.create_task(script.watch(), name="plan:watch")
    pilot = False
    try:
        await _until(station, lambda s: s.connected and s.gps_fix == "FIX_3D" and s.home is not None,
                     "the vehicle's GPS fix and home position", deadline)
        await script.command(lambda: link.upload_mission(plan))
        show_mission(station, plan)
        station.ctx.mission_uploaded = True
        print(f"gcs fly: uploaded {len(plan.items)} mission items", flush=True)
        script.expect("MISSION")
        await script.command(link.arm)
        await script.command(link.start_mission)
        t_start = time.monotonic()
        last = -1
        while True:
            p = await script.command(link.mission_progress)
            if p.total and p.current != last:
                print(f"gcs fly: mission item {p.current}/{p.total}", flush=True)
                last = p.current
            if p.finished:
                script.allow = None
                script.expect("MISSION", "HOLD", "RTL", "LAND")
                break
            if time.monotonic() > deadline:
                raise VehicleError("mission did not finish in time")
            await asyncio.sleep(0.5)
        if plan.items[-1].command not in (NAV_LAND, NAV_RETURN_TO_LAUNCH) and station.state.vehicle.in_air:
            print("gcs fly: mission finished in the air: returning to launch", flush=True)
            script.expect("RTL", "LAND", "HOLD")
            await script.command(link.return_to_launch)
        await script.wait_for(lambda s: s.landed_state == "on_ground" and not s.armed, "landing and disarm",
                              max(1.0, deadline - time.monotonic()))
        outcome.update(ok=True, items=len(plan.items), flight_s=time.monotonic() - t_start)
    except PilotHasControl as e:
        pilot = True
        outcome.update(ok=False, pilot=str(e), error=f"the pilot took control ({e})")
        print(f"gcs fly: pilot has control, plan flight stopped ({e}); the station stays up until the vehicle "
              "has landed and disarmed (Ctrl-C to quit)", flush=True)
    except VehicleError as e:
        outcome.update(ok=False, error=str(e))
    finally:
        watcher.cancel()
        script.close()
        if not pilot:
            station.stop()
    while pilot_flying(station.state.vehicle) or not station.state.vehicle.connected:
        await asyncio.sleep(0.2)  # the pilot flies; the station is theirs until the vehicle is down
    station.stop()


async def save_plan_stage(station: "Station", *, path: str, after_upload: bool) -> None:
    from drivers.qgc_plan import save_plan

    link = station.ctx.vehicle
    deadline = time.monotonic() + 120.0
    try:
        await _until(station, lambda s: s.connected and s.home is not None, "the vehicle", deadline)
        while after_upload and not station.ctx.mission_uploaded:
            if time.monotonic() > deadline:
                raise VehicleError("the plan was never uploaded")
            await asyncio.sleep(0.2)
        plan = await link.download_mission()
        out = save_plan(plan, path)
        print(f"gcs fly: the vehicle's mission ({len(plan.items)} items) saved to {out}", flush=True)
    except (VehicleError, OSError) as e:
        print(f"gcs fly: could not save the vehicle's mission: {e}", flush=True)
