"""The drone-link stages: keep `station.state.vehicle` current, carry out the pilot's intents, alert.

`stage(station)` needs `station.ctx.vehicle` (a VehicleLink). It connects (retrying until the
station stops), then at 10 Hz stores the VehicleState in `station.state.vehicle` and publishes it on
the bus "vehicle"; it executes every "intent" the vehicle understands through the link, and raises
Alerts: `link_lost` (within `vehicle.link_loss_s` of the last heartbeat), `link_restored`,
`gps_lost`, `low_battery`, `command_failed` (with the link's clear error), `vehicle_message` (the
autopilot's warnings, e.g. "Arming denied: no GPS fix"). What the camera reports (a link with
`camera_events`: each photo taken and where, the video recording's status) goes to the pilot pages'
board and, on the bus "camera", into the mission.

`status_line_stage` prints one status line per second (headless mode); `flight_script_stage` flies
take off - hover - land within a time budget (the demo's flight until the scenario flies it).

A script never fights the pilot. `ScriptedFlight` is what a scripted flight (this file's flight script,
`gcs fly --plan`) commands through: the moment a pilot intent (any flight or gimbal intent) arrives,
or telemetry shows a flight mode (or a disarm) the script did not ask for - an RC switch, another
ground station, a failsafe - the script stops commanding for good, says so (log line and an alert
`pilot_control`: "pilot has control, script stopped"), and `station.ctx.pilot_control` says
when and why. `duration_stage` ends the station at `--duration`, but never under a pilot who is
flying: then it waits until the vehicle has landed and disarmed (or Ctrl-C).
"""
from __future__ import annotations

import asyncio
import logging
import sys
import time
from typing import TYPE_CHECKING

from drivers.vehicle import CaptureStatus, MissionPlan, NotConnected, PhotoTaken, VehicleError, VehicleLink
from fusion.geodesy import enu_to_geo, geo_to_enu
from fusion.types import Alert, AlertKind, GeoPoint, Intent, VehicleState
from gcs.stages import pilot_commands

if TYPE_CHECKING:
    from gcs.station import Station

log = logging.getLogger("gcs.stages.vehicle")

LOW_BATTERY_PCT = 20.0
VEHICLE_INTENTS = frozenset({"arm", "disarm", "takeoff", "land", "rtl", "hold", "goto", "mission_start",
                             "mission_pause", "mission_upload", "gimbal", "point_at", "follow", "photo",
                             "video_start", "video_stop"}) | pilot_commands.PILOT_COMMAND_INTENTS


def _alert(station: "Station", kind: AlertKind, message: str, subject: str = "") -> None:
    a = Alert(station.clock.now(), kind, message, subject)
    log.warning("alert %s: %s", kind, message)
    station.bus.publish("alert", a)


async def stage(station: "Station") -> None:
    link: VehicleLink = station.ctx.vehicle
    vcfg = station.cfg.get("vehicle", {})
    intents = station.bus.subscribe("intent")
    await _connect(station, link, float(vcfg.get("timeout_s", 10.0)))
    pilot_commands.publish_modes(station, link)
    tasks = [asyncio.create_task(_telemetry(station, link), name="vehicle:telemetry"),
             asyncio.create_task(_mission_on_board(station, link), name="vehicle:mission"),
             asyncio.create_task(_texts(station, link), name="vehicle:texts"),
             asyncio.create_task(_execute_intents(station, link, intents), name="vehicle:intents")]
    if callable(getattr(link, "camera_events", None)):
        tasks.append(asyncio.create_task(_camera_feedback(station, link), name="vehicle:camera"))
    try:
        await asyncio.gather(*tasks)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        intents.close()
        await link.close()


async def _connect(station: "Station", link: VehicleLink, timeout_s: float) -> None:
    warned = False
    while not station.stopping:
        try:
            await link.connect(timeout_s)
            return
        except NotConnected as e:
            if not warned:
                _alert(station, "link_lost", f"no vehicle: {e}; retrying")
                warned = True
            await asyncio.sleep(1.0)


async def _telemetry(station: "Station", link: VehicleLink) -> None:
    was: VehicleState | None = None
    async for s in link.states():
        station.state.vehicle = s
        station.bus.publish("vehicle", s)
        if was is not None:
            if was.connected and not s.connected:
                _alert(station, "link_lost", f"link to the vehicle lost (no heartbeat for {s.link_lost_s:.1f} s)")
            elif not was.connected and s.connected:
                _alert(station, "link_restored", "link to the vehicle restored")
            if s.connected and was.gps_fix in ("FIX_3D", "FIX_DGPS", "RTK_FLOAT", "RTK_FIXED") \
                    and s.gps_fix in ("NO_GPS", "NO_FIX", "FIX_2D"):
                _alert(station, "gps_lost", f"GPS lost ({s.gps_fix}, {s.gps_satellites} satellites)")
            if s.battery_remaining_pct < LOW_BATTERY_PCT <= was.battery_remaining_pct:
                _alert(station, "low_battery", f"battery low: {s.battery_remaining_pct:.0f} %")
        elif s.battery_remaining_pct < LOW_BATTERY_PCT:
            _alert(station, "low_battery", f"battery low: {s.battery_remaining_pct:.0f} %")
        was = s


def mission_enu(plan: MissionPlan, home: GeoPoint) -> list[tuple[float, float, float]]:
    """The plan's positioned items as (east, north, up) metres from home, for the map."""
    out = []
    for it in plan.items:
        if not it.is_nav or (it.latitude_deg == 0.0 and it.longitude_deg == 0.0):
            continue
        e, n = geo_to_enu(home, it.latitude_deg, it.longitude_deg)
        up = it.altitude_m if it.frame != 0 else it.altitude_m - home.absolute_altitude_m  # 0 = AMSL
        out.append((e, n, 0.0 if up != up else up))
    return out


def show_mission(station: "Station", plan: MissionPlan) -> None:
    home = station.state.vehicle.home or plan.home
    if home is not None:
        station.ctx.mission_enu_m = mission_enu(plan, home)
    station.ctx.mission_plan = plan


async def _mission_on_board(station: "Station", link: VehicleLink) -> None:
    """Once connected (and home known), show the mission the vehicle already holds."""
    while not (station.state.vehicle.connected and station.state.vehicle.home is not None):
        await asyncio.sleep(0.2)
    try:
        plan = await link.download_mission()
    except VehicleError as e:
        log.info("no mission read from the vehicle: %s", e)
        return
    if plan.items and station.ctx.mission_plan is None:
        show_mission(station, plan)


async def _texts(station: "Station", link: VehicleLink) -> None:
    async for text in link.status_texts():
        level, _, body = text.partition(": ")
        if body.lower().startswith("geofence"):
            station.bus.publish("alert", Alert(station.clock.now(), "geofence_breach", body, "vehicle",
                                               severity="critical"))
        elif level in ("WARNING", "ERROR", "CRITICAL", "ALERT", "EMERGENCY"):
            _alert(station, "vehicle_message", body)
        else:
            log.info("vehicle: %s", body)


async def _camera_feedback(station: "Station", link) -> None:
    """What the camera reports goes to every pilot page (the board) and, photos and each start or stop
    of recording, into the mission (bus "camera": the record stage writes them as events)."""
    recording = False
    async for ev in link.camera_events():
        b = pilot_commands.board(station)
        if isinstance(ev, PhotoTaken):
            b.result("photo_taken", pilot_commands.ALL_PAGES, ev.success, ev.describe())
            station.bus.publish("camera", ev)
            log.info("camera: %s", ev.describe())
        elif isinstance(ev, CaptureStatus):
            b.set_capture(ev)
            if ev.recording != recording:  # starts and stops only: the status comes every second
                station.bus.publish("camera", ev)
            recording = ev.recording


# ---------------------------------------------------------------- intents

def en_to_geo(origin: GeoPoint, east_m: float, north_m: float) -> tuple[float, float]:
    g = enu_to_geo(origin, east_m, north_m)
    return g.latitude_deg, g.longitude_deg


def _target(station: "Station", args: dict, *, altitude: str) -> tuple[float, float, float]:
    """lat, lon, AMSL altitude from intent args: latitude_deg/longitude_deg or east_m/north_m (from home),
    and absolute_altitude_m or relative_altitude_m (default: current altitude for goto, ground for ROI)."""
    v = station.state.vehicle
    home = v.home or v.position
    if "latitude_deg" in args and "longitude_deg" in args:
        lat, lon = float(args["latitude_deg"]), float(args["longitude_deg"])
    elif "east_m" in args and "north_m" in args:
        if home is None:
            raise VehicleError("no home position yet to place east/north metres")
        lat, lon = en_to_geo(home, float(args["east_m"]), float(args["north_m"]))
    else:
        raise VehicleError("needs latitude_deg/longitude_deg or east_m/north_m")
    if "absolute_altitude_m" in args and args["absolute_altitude_m"] is not None:
        alt = float(args["absolute_altitude_m"])
    else:
        base = home.absolute_altitude_m if home else 0.0
        default = v.relative_altitude_m if altitude == "current" else 0.0
        alt = base + float(args.get("relative_altitude_m", args.get("altitude_m", default)))
    return lat, lon, alt


async def execute(station: "Station", link: VehicleLink, intent: Intent) -> str | None:
    """One pilot intent through the link; raises VehicleError with a message for the pilot."""
    a = intent.args
    n = intent.name
    if n in pilot_commands.PILOT_COMMAND_INTENTS:
        return await pilot_commands.execute(station, link, intent)
    if n == "arm":
        await link.arm()
    elif n == "disarm":
        await link.disarm()
    elif n == "takeoff":
        await link.takeoff(float(a["altitude_m"]) if a.get("altitude_m") is not None else None)
    elif n == "land":
        await link.land()
    elif n == "rtl":
        await link.return_to_launch()
    elif n == "hold":
        await link.hold()
    elif n == "goto":
        await link.goto(*_target(station, a, altitude="current"), float(a.get("yaw_deg", float("nan"))))
    elif n == "mission_upload":
        from drivers.qgc_plan import load_plan

        plan = a["plan"] if isinstance(a.get("plan"), MissionPlan) else load_plan(a["path"])
        await link.upload_mission(plan)
        show_mission(station, plan)
    elif n == "mission_start":
        await link.start_mission()
    elif n == "mission_pause":
        await link.pause_mission()
    elif n in ("gimbal", "point_at"):
        await _gimbal_control(station, link)
        if n == "gimbal":
            await link.set_gimbal(float(a.get("pitch_deg", -45.0)), float(a.get("yaw_deg", 0.0)))
        else:
            await link.point_gimbal_at(*_target(station, a, altitude="ground"))
    elif n == "follow":
        station.ctx.follow = a.get("key") or a.get("track_id")
    elif n == "photo":
        await link.take_photo()
    elif n == "video_start":
        await link.start_video()
    elif n == "video_stop":
        await link.stop_video()


async def _gimbal_control(station: "Station", link: VehicleLink) -> None:
    if not station.ctx.gimbal_controlled:
        await link.gimbal_take_control()
        station.ctx.gimbal_controlled = True


async def _run_intent(station: "Station", link: VehicleLink, intent: Intent) -> None:
    try:
        said = await execute(station, link, intent)
        log.info("intent %s done (%s)", intent.name, intent.origin)
        pilot_commands.record(station, intent, True, said or f"{intent.name.replace('_', ' ')}: done")
    except (VehicleError, KeyError, TypeError, ValueError) as e:
        what = f"missing argument {e}" if isinstance(e, KeyError) else str(e)
        _alert(station, "command_failed", f"{intent.name} failed: {what}")
        pilot_commands.record(station, intent, False, f"{intent.name} failed: {what}")
        if isinstance(e, NotConnected):
            station.ctx.gimbal_controlled = False


# Intents run in order within a lane (a `hold` then `land` must not land first and then hold), and
# the lanes run side by side, so a slow gimbal or camera command never delays a flight command.
LANES = {"gimbal": "gimbal", "point_at": "gimbal", "follow": "gimbal",
         "photo": "camera", "video_start": "camera", "video_stop": "camera", **pilot_commands.LANES}


async def _lane_worker(station: "Station", link: VehicleLink, queue: asyncio.Queue, lane: str) -> None:
    if lane == "manual":
        return await pilot_commands.manual_lane(station, link, queue, lambda i: _run_intent(station, link, i))
    while True:
        intent = await queue.get()
        if lane != "camera" and intent.name not in pilot_commands.NOT_A_TAKEOVER:
            # the pilot has taken over: a running script stops commanding for good; a script command
            # already on its way finishes first, so the pilot's command is the last word
            pilot_took_control(station, f"{intent.name} from {intent.origin or 'the pilot'}")
            async with script_lock(station):
                pass
        await _run_intent(station, link, intent)


async def _execute_intents(station: "Station", link: VehicleLink, intents) -> None:
    lanes: dict[str, asyncio.Queue] = {name: asyncio.Queue() for name in ("flight", "gimbal", "camera", "manual",
                                                                          "params")}
    workers = [asyncio.create_task(_lane_worker(station, link, q, name), name=f"vehicle:intents:{name}")
               for name, q in lanes.items()]
    workers.append(asyncio.create_task(_follow_loop(station, link), name="vehicle:follow"))
    try:
        async for intent in intents:
            if intent.name in VEHICLE_INTENTS:
                lanes[LANES.get(intent.name, "flight")].put_nowait(intent)
    finally:
        for t in workers:
            t.cancel()


async def _follow_loop(station: "Station", link: VehicleLink, period_s: float = 1.0) -> None:
    """Keep the camera on the followed person: their track's ground point, re-aimed every second."""
    while True:
        await asyncio.sleep(period_s)
        key = station.ctx.follow
        if not key:
            continue
        track_id = key
        if key.startswith("watch:"):
            track_id = next((t.track_id for t in station.state.tags.values() if t.watch_id == key[6:]), None)
        track = next((t for t in station.state.tracks if t.track_id == track_id), None)
        if track is None or track.ground_en_m is None or not station.state.vehicle.connected:
            continue
        try:
            await _gimbal_control(station, link)
            cam = getattr(station.state.frame, "camera", None)  # the ground the track was placed on
            await link.point_gimbal_at(*_target(station, {"east_m": track.ground_en_m[0],
                                                          "north_m": track.ground_en_m[1],
                                                          "relative_altitude_m": cam.ground_up_m if cam else 0.0},
                                                altitude="ground"))
        except VehicleError as e:
            log.info("follow: %s", e)


# ---------------------------------------------------------------- status line and flight script

def status_line(s: VehicleState, t_s: float) -> str:
    link = "LINK OK  " if s.connected else f"LINK LOST {s.link_lost_s:4.1f}s" if s.link_lost_s > 0 else "CONNECTING"
    arm = "ARMED   " if s.armed else "disarmed"
    mission = f"  wp {s.mission_current}/{s.mission_total}" if s.mission_total else ""
    bat = f"{s.battery_remaining_pct:3.0f}%" if s.battery_remaining_pct == s.battery_remaining_pct else "  ?%"
    return (f"t={t_s:6.1f}s  {link}  {arm}  {s.flight_mode:<8} {s.landed_state:<10} alt {s.relative_altitude_m:5.1f} m"
            f"  v {s.ground_speed_m_s:4.1f} m/s  hdg {s.heading_deg:5.1f}  bat {bat}  gps {s.gps_fix}({s.gps_satellites})"
            f"  gimbal {s.gimbal_pitch_deg:5.1f}/{s.gimbal_yaw_deg:5.1f}{mission}")


async def status_line_stage(station: "Station", *, stream=None, period_s: float = 1.0) -> None:
    out = stream or sys.stdout
    while True:
        await asyncio.sleep(period_s)
        line = status_line(station.state.vehicle, station.clock.now())
        pilot = station.ctx.pilot_control
        if pilot and pilot.get("script"):
            line += f"  PILOT HAS CONTROL ({pilot['script']} stopped)"
        print(line, file=out, flush=True)


# ---------------------------------------------------------------- the pilot before any script

class PilotHasControl(Exception):
    """Raised inside a scripted flight once the pilot has taken over: the script stops, for good."""


def script_lock(station: "Station") -> asyncio.Lock:
    """Held while a script sends a command; the pilot's intents wait for it, so theirs come last."""
    lock = station.ctx.flight_script_lock
    if lock is None:
        lock = station.ctx.flight_script_lock = asyncio.Lock()
    return lock


def pilot_took_control(station: "Station", reason: str) -> bool:
    """The pilot (or the vehicle: RC, another GCS, a failsafe) is in charge from now on. Says so once,
    with an alert, when a script was flying. True the first time."""
    if station.ctx.pilot_control:
        return False
    script = station.ctx.script_name
    station.ctx.pilot_control = {"t_s": station.clock.now(), "reason": reason, "script": script}
    if script:
        _alert(station, "pilot_control", f"pilot has control, script stopped ({reason})", script)
    return True


class ScriptedFlight:
    """The door a scripted flight commands through (STYLE: a narrow context, not the station).

    `expect(...)` names the flight modes the script's next command leads to (and whether it wants the
    vehicle armed); `command(fn)` sends one command unless the pilot has control (PilotHasControl);
    `watch()` runs beside the script and hands control to the pilot when telemetry shows, for longer
    than `grace_s`, a flight mode the script did not ask for or a disarm in flight."""

    def __init__(self, station: "Station", name: str, *, grace_s: float = 1.0) -> None:
        self.station = station
        self.name = name
        self.grace_s = grace_s
        self._modes: frozenset[str] | None = None  # None: nothing commanded yet, any mode is the pilot's
        self._armed: bool | None = None
        self.allow = None  # optional extra predicate (mode -> bool), e.g. "the mission has finished"
        station.ctx.script_name = name

    @property
    def stopped(self) -> bool:
        return bool(self.station.ctx.pilot_control)

    def check(self) -> None:
        if self.stopped:
            raise PilotHasControl(self.station.ctx.pilot_control["reason"])

    def expect(self, *modes: str, armed: bool | None = None) -> None:
        """From now on these modes (and the one the vehicle is in now) are the script's doing."""
        self._modes = frozenset(modes) | {self.station.state.vehicle.flight_mode}
        self._armed = armed

    async def command(self, fn):
        async with script_lock(self.station):
            self.check()
            return await fn()

    async def wait_for(self, pred, what: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not pred(self.station.state.vehicle):
            self.check()
            if time.monotonic() > deadline:
                raise VehicleError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            await asyncio.sleep(0.1)
        self.check()

    async def sleep_until(self, t_s: float) -> None:
        while self.station.clock.now() < t_s:
            self.check()
            await asyncio.sleep(0.1)
        self.check()

    def _unexpected(self, s: VehicleState) -> str | None:
        if self._modes is None or not s.connected:
            return None
        if self._armed and not s.armed:
            return "the vehicle disarmed, not by the script"
        if s.flight_mode not in self._modes and not (self.allow and self.allow(s.flight_mode)):
            return f"flight mode {s.flight_mode}, not set by the script"
        return None

    async def watch(self, period_s: float = 0.1) -> None:
        since = None
        while not self.stopped:
            await asyncio.sleep(period_s)
            why = self._unexpected(self.station.state.vehicle)
            if why is None:
                since = None
            elif since is None:
                since = time.monotonic()
            elif time.monotonic() - since >= self.grace_s:
                pilot_took_control(self.station, why)

    def close(self) -> None:
        self.station.ctx.script_name = None


def pilot_flying(s: VehicleState) -> bool:
    return s.armed or s.in_air or s.landed_state not in ("on_ground", "unknown")


async def duration_stage(station: "Station", *, duration_s: float, stream=None, period_s: float = 0.2) -> None:
    """Stop the station `duration_s` after it started running, except under a pilot who is flying: then the
    station says so and stays up until the vehicle has landed and disarmed (or Ctrl-C). Ending the
    ground station under a pilot would drop their link (a real PX4 then starts its datalink-loss
    failsafe, NAV_DLL_ACT): the station would be fighting them by other means."""
    out = stream or sys.stdout
    end_s = station.clock.now() + duration_s  # from the station's start (set-up before it is not counted)
    while station.clock.now() < end_s:
        await asyncio.sleep(period_s)
    if station.ctx.pilot_control and pilot_flying(station.state.vehicle):
        msg = (f"--duration {duration_s:g} s is up, but the pilot has control and the vehicle is flying: the "
               "station stays up until it has landed and disarmed (Ctrl-C to quit and leave it as it is)")
        log.warning("%s", msg)
        print(f"gcs: {msg}", file=out, flush=True)
        while pilot_flying(station.state.vehicle) or not station.state.vehicle.connected:
            await asyncio.sleep(period_s)
        print("gcs: the vehicle has landed and disarmed: the station stops", file=out, flush=True)
    station.stop()


async def flight_script_stage(station: "Station", *, duration_s: float | None, altitude_m: float = 10.0,
                              path=None, path_period_s: float = 1.0) -> None:
    """Arm, take off, hover, land so that the vehicle is down before `duration_s` (station time) runs out;
    with no duration it stays up until the pilot acts. Writes the outcome to station.ctx.flight_script
    (took_off, landed, error, pilot: the reason the pilot has control, if they took it).

    `path(t_s)` (optional, e.g. a scenario's `drone_at`) gives where the drone should be at t: an object
    with east_m, north_m, up_m (metres from home), yaw_deg and gimbal_pitch_deg. The script then flies
    there through the link (goto + gimbal, re-aimed every `path_period_s`) instead of hovering over home.
    Once the pilot has control (see ScriptedFlight) the script sends nothing more - no landing at the
    end of `duration_s` either."""
    result = station.ctx.flight_script = {"took_off": False, "landed": False, "error": None, "pilot": None}
    link: VehicleLink = station.ctx.vehicle
    script = ScriptedFlight(station, "flight script")
    watcher = asyncio.create_task(script.watch(), name="flight_script:watch")
    try:
        await script.wait_for(lambda s: s.connected and s.gps_fix == "FIX_3D" and s.home is not None,
                              "the vehicle's GPS fix and home", 30.0)
        if path is not None:
            altitude_m = float(path(station.clock.now()).up_m)
        if duration_s is not None:
            left = duration_s - station.clock.now()
            # climb at ~3 m/s, descend at ~2 m/s, 2 s auto-disarm, margins: pick an altitude that fits
            altitude_m = max(2.0, min(altitude_m, (left - 9.0) / (1 / 3 + 1 / 2)))
        script.expect("TAKEOFF", "HOLD", "READY")
        await script.command(link.arm)
        await script.command(lambda: link.takeoff(altitude_m))
        await script.wait_for(lambda s: s.relative_altitude_m > 0.9 * altitude_m, "takeoff altitude", 60.0)
        script.expect("TAKEOFF", "HOLD", armed=True)
        result["took_off"] = True
        land_at = None if duration_s is None else duration_s - (altitude_m / 2.0 + 5.0)
        if path is not None:
            await _follow_path(script, link, path, land_at, path_period_s,
                               altitude_cap_m=altitude_m if duration_s is not None else None)
        if land_at is None:
            await script.wait_for(lambda s: False, "the pilot", float("inf"))  # hover until the pilot acts
        await script.sleep_until(land_at)
        script.expect("LAND", "HOLD")
        await script.command(link.land)
        await script.wait_for(lambda s: s.landed_state == "on_ground" and not s.in_air, "landing", 60.0)
        result["landed"] = True
    except PilotHasControl as e:
        result["pilot"] = str(e)
        log.warning("flight script: the pilot has control (%s); the script sends no more commands", e)
    except VehicleError as e:
        result["error"] = str(e)
        _alert(station, "command_failed", f"flight script: {e}")
    finally:
        watcher.cancel()
        script.close()


async def _follow_path(script: ScriptedFlight, link: VehicleLink, path, until_s: float | None, period_s: float,
                       *, altitude_cap_m: float | None) -> None:
    station = script.station
    last_goto, last_pitch = None, None
    script.expect("HOLD", "TAKEOFF", armed=True)  # DO_REPOSITION flies in Hold (PX4)
    await script.command(lambda: _gimbal_control(station, link))
    while until_s is None or station.clock.now() < until_s:
        script.check()
        p = path(station.clock.now())
        home = station.state.vehicle.home
        up = p.up_m if altitude_cap_m is None else min(p.up_m, altitude_cap_m)
        goal = (round(p.east_m, 1), round(p.north_m, 1), round(up, 1), round(p.yaw_deg, 0))
        try:
            if goal != last_goto and home is not None:
                lat, lon = en_to_geo(home, p.east_m, p.north_m)
                await script.command(lambda: link.goto(lat, lon, home.absolute_altitude_m + up, p.yaw_deg))
                last_goto = goal
            if last_pitch is None or abs(p.gimbal_pitch_deg - last_pitch) > 0.5:
                await script.command(lambda: link.set_gimbal(p.gimbal_pitch_deg, 0.0))
                last_pitch = p.gimbal_pitch_deg
        except NotConnected:
            last_goto = last_pitch = None  # say it again once the link is back
        await asyncio.sleep(period_s)
