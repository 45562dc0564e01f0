"""What a pilot does beyond arm/take off/land, through MAVSDK: flight modes by name (PX4 and
ArduPilot), speed and altitude changes, the current mission item, the camera's feedback (photos
taken, recording status), parameters (the param plugin), geofence and rally points (the geofence and
mission-raw plugins), manual control (MANUAL_CONTROL through the manual-control plugin). A mixin of
`MavsdkVehicle` (it relies on its `_do`, `_system`, `_plugins`, `_s`, `_follow`, `_camera_ident`).

Flight modes go as MAV_CMD_DO_SET_MODE through MAVSDK's mavlink-direct plugin (MAVSDK's action
plugin only knows its own handful of modes), to the component whose heartbeat named the autopilot,
and the COMMAND_ACK's result decides: anything but ACCEPTED is a `CommandDenied` naming it.
"""
from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import AsyncIterator

from drivers import flight_modes
from drivers.geofence import FenceCircle, FencePolygon, Geofence, RallyPoint
from drivers.params_file import ParamValue
from drivers.vehicle import CaptureStatus, CommandDenied, CommandTimeout, NotConnected, PhotoTaken, VehicleError

log = logging.getLogger("drivers.mavsdk_pilot")

_MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
               5: "IN_PROGRESS", 6: "CANCELLED"}
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_REQUEST_MESSAGE, MSG_CAMERA_CAPTURE_STATUS = 512, 262
MISSION_TYPE_RALLY = 2
RALLY_ACK_S = 1.5  # per try; MAVSDK's mission protocol waits about as long
MANUAL_STALE_S = 0.5  # the vehicle holds when sticks stop coming for this long (PX4's COM_RC_LOSS_T)


class PilotCommands:
    """Mixin: pilot commands for MavsdkVehicle."""

    _autopilot_type: int | None = None
    _manual_started = False
    _video_on = False  # between a start_video and a stop_video the camera accepted
    _capture_status_due = False  # ask for the capture status now (after a start/stop)

    # ---------------------------------------------------------------- flight modes

    @property
    def autopilot_family(self) -> flight_modes.Family:
        return flight_modes.family_of(self._autopilot_type)

    def flight_mode_names(self) -> list[str]:
        """The modes of the connected autopilot's family (PX4's until a heartbeat says otherwise)."""
        return flight_modes.mode_names(self.autopilot_family)

    async def _command_long(self, what: str, command: int, *params: float, component: int | None = None) -> None:
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        if "direct" not in self._plugins and self._system is not None:
            self._plugins["direct"] = MavlinkDirectAsync(self._system)
        sysid, comp = self._autopilot_id or (1, 1)
        p = list(params) + [0.0] * (7 - len(params))
        fields = {"target_system": sysid, "target_component": comp if component is None else component,
                  "command": command, "confirmation": 0, **{f"param{i + 1}": p[i] for i in range(7)}}
        msg = MavlinkMessage("COMMAND_LONG", 0, 0, sysid, fields["target_component"], json.dumps(fields))
        ack = await self._do(what, lambda: self._plugins["direct"].send_command(msg))
        result = int(json.loads(ack.fields_json or "{}").get("result", -1))
        if result != 0:
            raise CommandDenied(f"{what}: refused by the vehicle ({_MAV_RESULT.get(result, result)})")

    async def set_flight_mode(self, name: str) -> None:
        try:
            params = flight_modes.set_mode_params(self.autopilot_family, name)
        except ValueError as e:
            raise VehicleError(f"set mode: {e}") from None
        await self._command_long(f"set mode {str(name).upper()}", flight_modes.MAV_CMD_DO_SET_MODE, *params)

    # ---------------------------------------------------------------- speed and altitude

    async def set_speed(self, speed_m_s: float) -> None:
        """Ground speed from now on (DO_CHANGE_SPEED), in missions and gotos alike."""
        if not 0.5 <= float(speed_m_s) <= 30.0:
            raise VehicleError(f"set speed: {speed_m_s} m/s out of range (0.5..30 m/s)")
        await self._do("set speed", lambda: self._plugins["action"].set_current_speed(float(speed_m_s)))

    async def set_altitude(self, altitude_m: float) -> None:
        """Climb or descend to `altitude_m` above home where the vehicle is (a goto to its own position)."""
        alt = float(altitude_m)
        if not 1.0 <= alt <= 500.0:
            raise VehicleError(f"set altitude: {altitude_m} m out of range (1..500 m above home)")
        pos, home = self._s.get("position"), self._s.get("home")
        if pos is None or home is None:
            raise VehicleError("set altitude: no position or home yet")
        if not self._s.get("in_air", False):
            raise VehicleError("set altitude: the vehicle is not flying (take off first)")
        await self.goto(pos.latitude_deg, pos.longitude_deg, home.absolute_altitude_m + alt, float("nan"))

    # ---------------------------------------------------------------- missions

    async def set_mission_current(self, seq: int) -> None:
        """Fly on from item `seq` of the mission on board (MISSION_SET_CURRENT, MAVSDK's MissionRaw),
        e.g. after a re-upload, which starts a mission over from its first item."""
        seq = int(seq)
        if seq < 0:
            raise VehicleError(f"set current mission item: {seq} is not an item index")
        await self._do(f"set current mission item {seq}",
                       lambda: self._plugins["mission"].set_current_mission_item(seq))

    # ---------------------------------------------------------------- camera feedback

    async def camera_events(self) -> AsyncIterator[PhotoTaken | CaptureStatus]:
        """What the camera says: each photo it took (MAVSDK's capture-info stream, from
        CAMERA_IMAGE_CAPTURED) and its capture status (CAMERA_CAPTURE_STATUS), asked for once a second
        while video records and once after each start/stop (a camera sends it only when asked)."""
        q: asyncio.Queue = asyncio.Queue(maxsize=200)

        def put(ev) -> None:
            if not q.full():
                q.put_nowait(ev)

        def photos():
            return self._plugins["camera"].subscribe_capture_info()

        def on_photo(c) -> None:
            p = c.position
            put(PhotoTaken(int(c.index), p.latitude_deg, p.longitude_deg, p.absolute_altitude_m,
                           p.relative_altitude_m, bool(c.is_success), int(c.time_utc_us), c.file_url))

        def capture_statuses():
            return self._direct().subscribe_message("CAMERA_CAPTURE_STATUS")

        def on_status(m) -> None:
            f = json.loads(m.fields_json or "{}")
            put(CaptureStatus(int(f.get("video_status", 0)) == 1, float(f.get("recording_time_ms", 0)) / 1000.0,
                              int(f.get("image_count", 0))))

        tasks = [asyncio.ensure_future(self._follow(photos, on_photo)),
                 asyncio.ensure_future(self._follow(capture_statuses, on_status)),
                 asyncio.ensure_future(self._ask_capture_status())]
        try:
            while True:
                yield await q.get()
        finally:
            for t in tasks:
                t.cancel()

    async def _ask_capture_status(self, period_s: float = 1.0) -> None:
        """REQUEST_MESSAGE(CAMERA_CAPTURE_STATUS) to the camera, sent without waiting for its ack: the
        answer is the message itself, and a lost one is asked again a second later."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        last = 0.0
        while True:
            await asyncio.sleep(0.1)
            now = time.monotonic()
            if not (self._capture_status_due or (self._video_on and now - last >= period_s)):
                continue
            self._capture_status_due, last = False, now
            try:
                cid = await self._camera_ident()
                sysid = (self._autopilot_id or (1, 1))[0]
                fields = {"target_system": sysid, "target_component": cid, "command": MAV_CMD_REQUEST_MESSAGE,
                          "confirmation": 0, "param1": MSG_CAMERA_CAPTURE_STATUS,
                          **{f"param{i}": 0.0 for i in range(2, 8)}}
                msg = MavlinkMessage("COMMAND_LONG", 0, 0, sysid, cid, json.dumps(fields))
                await self._do("camera capture status", lambda: self._direct().send_message(msg))
            except VehicleError as e:
                log.debug("capture status not asked: %s", e)

    # ---------------------------------------------------------------- parameters

    async def list_params(self) -> dict[str, ParamValue]:
        """Every parameter the autopilot serves (PARAM_REQUEST_LIST through MAVSDK's param plugin)."""
        allp = await self._do("list parameters", lambda: self._plugins["param"].get_all_params(),
                              timeout_s=max(self.command_timeout_s, 10.0))
        out = {p.name: ParamValue(p.name, float(p.value), True) for p in allp.int_params}
        out.update({p.name: ParamValue(p.name, float(p.value), False) for p in allp.float_params})
        return out

    async def set_param_value(self, p: ParamValue) -> None:
        """Set one parameter as its type on board (an INT32 parameter set as a float would be garbage)."""
        if p.is_int and p.value != int(p.value):
            raise VehicleError(f"set parameter {p.name}: {p.value} is not a whole number")
        plugin = self._plugins.get("param")
        if plugin is None:
            raise NotConnected(f"set parameter {p.name}: not connected to a vehicle")
        setter, value = (plugin.set_param_int, int(p.value)) if p.is_int else (plugin.set_param_float, float(p.value))
        await self._do(f"set parameter {p.name}", lambda: setter(p.name, value))

    # ---------------------------------------------------------------- geofence and rally

    async def upload_geofence(self, fence: Geofence) -> None:
        from mavsdk.plugins.geofence import Circle, FenceType, GeofenceData, Point, Polygon

        def kind(inclusion: bool):
            return FenceType.INCLUSION if inclusion else FenceType.EXCLUSION

        data = GeofenceData(
            polygons=[Polygon([Point(la, lo) for la, lo in p.points], kind(p.inclusion)) for p in fence.polygons],
            circles=[Circle(Point(c.latitude_deg, c.longitude_deg), float(c.radius_m), kind(c.inclusion))
                     for c in fence.circles])
        self._geofence_plugin()
        async with self._transfer():
            if fence.empty:
                await self._do("clear geofence", lambda: self._plugins["geofence"].clear_geofence(),
                               timeout_s=self.mission_timeout_s)
            else:
                await self._do("upload geofence", lambda: self._plugins["geofence"].upload_geofence(data),
                               timeout_s=self.mission_timeout_s)
            if fence.rally:
                from mavsdk.plugins.mission_raw import MissionItem as RawItem
                items = [RawItem(seq=i, frame=3, command=5100, current=0, autocontinue=0, param1=0.0, param2=0.0,
                                 param3=0.0, param4=0.0, x=int(round(r.latitude_deg * 1e7)),
                                 y=int(round(r.longitude_deg * 1e7)), z=float(r.altitude_m), mission_type=2)
                         for i, r in enumerate(fence.rally)]
                await self._do("upload rally points", lambda: self._plugins["mission"].upload_rally_points(items),
                               timeout_s=self.mission_timeout_s)
            else:  # none left on board either: RTL would still fly to them
                await self._clear_rally_points()

    async def _clear_rally_points(self) -> None:
        """MISSION_CLEAR_ALL for the RALLY type until its MISSION_ACK (MAVSDK uploads no empty list)."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        direct = self._direct()
        sysid, comp = self._autopilot_id or (1, 1)
        msg = MavlinkMessage("MISSION_CLEAR_ALL", 0, 0, sysid, comp, json.dumps(
            {"target_system": sysid, "target_component": comp, "mission_type": MISSION_TYPE_RALLY}))

        async def ack() -> int:
            async for m in direct.subscribe_message("MISSION_ACK"):
                f = json.loads(m.fields_json or "{}")
                if int(f.get("mission_type", -1)) == MISSION_TYPE_RALLY:
                    return int(f.get("type", -1))

        for _ in range(3):  # a lost message or ack: the mission protocol's retries
            waiter = asyncio.ensure_future(ack())
            try:
                await asyncio.sleep(0)  # subscribed before the request goes out
                await self._do("clear rally points", lambda: direct.send_message(msg))
                result = await asyncio.wait_for(waiter, RALLY_ACK_S)
            except asyncio.TimeoutError:
                continue
            finally:
                waiter.cancel()
            if result != 0:
                raise CommandDenied(f"clear rally points: refused by the vehicle (MAV_MISSION_RESULT {result})")
            return
        raise CommandTimeout(f"clear rally points: no MISSION_ACK from the vehicle in {3 * RALLY_ACK_S:.0f} s")

    def _direct(self):
        if "direct" not in self._plugins and self._system is not None:
            from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
            self._plugins["direct"] = MavlinkDirectAsync(self._system)
        return self._plugins["direct"]

    async def download_geofence(self) -> Geofence:
        self._geofence_plugin()
        async with self._transfer():
            data = await self._do("download geofence", lambda: self._plugins["geofence"].download_geofence(),
                                  timeout_s=self.mission_timeout_s)
            try:
                raw = await self._do("download rally points", lambda: self._plugins["mission"].download_rallypoints(),
                                     timeout_s=self.mission_timeout_s)
            except VehicleError:
                raw = []
        polys = tuple(FencePolygon(tuple((pt.latitude_deg, pt.longitude_deg) for pt in p.points),
                                   int(p.fence_type) == 0) for p in data.polygons)
        circles = tuple(FenceCircle(c.point.latitude_deg, c.point.longitude_deg, c.radius, int(c.fence_type) == 0)
                        for c in data.circles)
        rally = tuple(RallyPoint(r.x / 1e7, r.y / 1e7, r.z) for r in raw)
        return Geofence(polys, circles, rally)

    def _geofence_plugin(self) -> None:
        if "geofence" not in self._plugins and self._system is not None:
            from mavsdk.asyncio.plugins.geofence import GeofenceAsync
            self._plugins["geofence"] = GeofenceAsync(self._system)

    # ---------------------------------------------------------------- manual control

    async def manual_control(self, x: float, y: float, z: float, r: float) -> None:
        """One MANUAL_CONTROL: x forward, y right, r yaw right in -1..1, z throttle 0..1 (0.5 holds the
        altitude). The first call also switches to position control (POSCTL), as a pilot's sticks do."""
        vals = [float(v) for v in (x, y, z, r)]
        if any(v != v for v in vals) or not all(-1.0 <= v <= 1.0 for v in (vals[0], vals[1], vals[3])) \
                or not 0.0 <= vals[2] <= 1.0:
            raise VehicleError(f"manual control: sticks {vals} out of range (x, y, r in -1..1; z in 0..1)")
        if "manual" not in self._plugins and self._system is not None:
            from mavsdk.asyncio.plugins.manual_control import ManualControlAsync
            self._plugins["manual"] = ManualControlAsync(self._system)
        await self._do("manual control", lambda: self._plugins["manual"].set_manual_control_input(*vals))
        if not self._manual_started or self._s.get("flight_mode") not in ("POSCTL", "ALTCTL", "MANUAL"):
            # PX4 (and MAVSDK) want sticks flowing before the switch to a manual mode
            if time.monotonic() - getattr(self, "_manual_switch_at", 0.0) > 1.0:
                self._manual_switch_at = time.monotonic()
                await self._do("manual control: position mode",
                               lambda: self._plugins["manual"].start_position_control())
                self._manual_started = True

    async def stop_manual_control(self) -> None:
        """Sticks released: centred sticks, then Hold (position and altitude kept)."""
        if "manual" in self._plugins:
            await self._do("manual control",
                           lambda: self._plugins["manual"].set_manual_control_input(0.0, 0.0, 0.5, 0.0))
        self._manual_started = False
        if self._s.get("flight_mode") in ("POSCTL", "ALTCTL", "MANUAL"):
            await self.hold()
