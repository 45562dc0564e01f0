"""The MAVLink vehicle plugin: MAVSDK 4.x (the native library) behind `VehicleLink`.

We own the socket (drivers/mavlink_transport.py) and feed MAVSDK through a `raw://` connection, so
every packet of both directions lands in the tlog, and so the link's health is measured here from
the autopilot's heartbeats (MAVSDK's own flag flips ~3 s late). The gimbal's attitude is read from
GIMBAL_DEVICE_ATTITUDE_STATUS on the same tap.

MAVSDK 4.1's camera plugin takes every component that sends a heartbeat for a possible camera and,
every 5 s (20 s for VIDEO_STREAM_INFORMATION), asks each of them for the camera's status, for ever,
whatever they answer; a refusal (UNSUPPORTED or, as PX4 answers, DENIED) even makes it ask again and
then try the legacy command (~8 requests/s to an autopilot and a gimbal that are no cameras). So the
driver keeps those requests off the wire (`CameraRequestFilter`): camera-status requests to a
component whose heartbeat says it is no camera and that never sent CAMERA_INFORMATION are not sent
(counted in `camera_requests_filtered`). Discovery (CAMERA_INFORMATION) still goes to everyone, so
an autopilot that runs a camera (PX4's camera manager) is found and then polled as a camera.

Every command is bounded: `NotConnected` at once while the link is down, `CommandTimeout` after
`command_timeout_s`, `CommandDenied` when the vehicle refuses. MAVSDK reconnects by itself when
heartbeats come back; nothing needs restarting.
"""
from __future__ import annotations

import asyncio
import logging
import math
import os
import struct
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from drivers.mavlink_transport import Transport, TransportError
from drivers.mavsdk_pilot import PilotCommands
from drivers.tlog import TlogWriter
from drivers.vehicle_pose import TelemetryGeometry
from drivers.vehicle import (CommandDenied, CommandTimeout, MissionItem, MissionPlan, MissionProgress,
                             NotConnected, VehicleError)
from fusion.types import GeoPoint, VehicleState

log = logging.getLogger("drivers.mavsdk_vehicle")

_FLIGHT_MODES = {  # MAVSDK FlightMode names -> ours (PX4 words a pilot knows)
    "RETURN_TO_LAUNCH": "RTL", "STABILIZED": "STABILIZED",
}
_LANDED = {0: "unknown", 1: "on_ground", 2: "in_air", 3: "taking_off", 4: "landing"}
_FIX = {0: "NO_GPS", 1: "NO_FIX", 2: "FIX_2D", 3: "FIX_3D", 4: "FIX_DGPS", 5: "RTK_FLOAT", 6: "RTK_FIXED"}
_DENIED_WORDS = ("DENIED", "REJECTED", "UNSUPPORTED", "NOT_LANDED", "INVALID", "PARAMETER_ERROR", "FAILED",
                 "UNKNOWN")
_mavsdk_log_hooked = False


def _hook_mavsdk_logging() -> None:
    """Route MAVSDK's own log lines (it prints to stdout by default) into Python logging."""
    global _mavsdk_log_hooked
    if _mavsdk_log_hooked:
        return
    from mavsdk.logging import LogLevel, log_subscribe

    mlog = logging.getLogger("mavsdk")
    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.DEBUG, LogLevel.WARN: logging.INFO,
              LogLevel.ERROR: logging.WARNING}

    def handler(level, message, file, line) -> bool:
        mlog.log(levels.get(level, logging.INFO), "%s", message)
        return True

    log_subscribe(handler)
    _mavsdk_log_hooked = True


_MAV_TYPE_CAMERA = 30
_MSG_HEARTBEAT, _MSG_COMMAND_LONG, _MSG_CAMERA_INFORMATION = 0, 76, 259
_CMD_REQUEST_MESSAGE = 512
# CAMERA_SETTINGS, STORAGE_INFORMATION, CAMERA_CAPTURE_STATUS, CAMERA_IMAGE_CAPTURED,
# VIDEO_STREAM_INFORMATION, VIDEO_STREAM_STATUS
_CAMERA_STATUS_MSGS = frozenset({260, 261, 262, 263, 269, 270})
# their legacy request commands: REQUEST_CAMERA_SETTINGS, _STORAGE_INFORMATION, _CAMERA_CAPTURE_STATUS,
# _CAMERA_IMAGE_CAPTURE, _VIDEO_STREAM_INFORMATION, _VIDEO_STREAM_STATUS
_CAMERA_STATUS_CMDS = frozenset({522, 525, 527, 2504, 2505, 2506})


def _frames(data: bytes):
    """(offset, length, msgid, payload) of each MAVLink 2 frame in `data`; None where it is not one."""
    i, n = 0, len(data)
    while i < n:
        if data[i] != 0xFD or i + 10 > n:
            yield None
            return
        plen, incompat = data[i + 1], data[i + 2]
        size = 12 + plen + (13 if incompat & 0x01 else 0)
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        yield i, size, msgid, data[i + 10:i + 10 + plen]
        i += size


class CameraRequestFilter:
    """Keeps MAVSDK's camera-status polling of components that are no cameras off the wire.

    `seen(data)` learns from the vehicle's bytes: heartbeats give each component's type,
    CAMERA_INFORMATION marks a camera (an autopilot may run one). `keep(data)` returns the outgoing
    bytes without the COMMAND_LONGs that ask a known non-camera component for camera status."""

    def __init__(self) -> None:
        self.types: dict[int, int] = {}  # component id -> MAV_TYPE from its heartbeat
        self.cameras: set[int] = set()
        self.filtered = 0

    def seen(self, data: bytes) -> None:
        for f in _frames(data):
            if f is None:
                return
            _, _, msgid, payload = f
            comp = data[f[0] + 6]
            if msgid == _MSG_HEARTBEAT and len(payload) >= 5:
                self.types[comp] = payload[4]
            elif msgid == _MSG_CAMERA_INFORMATION:
                self.cameras.add(comp)

    def _no_camera(self, comp: int) -> bool:
        t = self.types.get(comp)
        return t is not None and t != _MAV_TYPE_CAMERA and comp not in self.cameras

    def keep(self, data: bytes) -> bytes:
        out, dropped, pos = [], False, 0
        for f in _frames(data):
            if f is None:  # not (or no longer) MAVLink 2: pass the rest on as it is
                return b"".join(out) + data[pos:] if dropped else data
            start, size, msgid, payload = f
            pos = start + size
            if msgid == _MSG_COMMAND_LONG:
                p = payload.ljust(33, b"\0")  # MAVLink 2 trims trailing zero bytes
                param1 = struct.unpack_from("<f", p, 0)[0]
                command, target = struct.unpack_from("<H", p, 28)[0], p[31]
                status = command in _CAMERA_STATUS_CMDS or (
                    command == _CMD_REQUEST_MESSAGE and param1 == param1 and int(param1) in _CAMERA_STATUS_MSGS)
                if status and self._no_camera(target):
                    self.filtered += 1
                    dropped = True
                    continue
            out.append(data[start:start + size])
        return b"".join(out) if dropped else data


class MavsdkVehicle(PilotCommands):
    """A MAVLink vehicle through MAVSDK. `url`: udpin://, udpout://, tcpout://, serial:// (see transport).

    Options: `tlog` (path to record both directions), `link_loss_s` (loss is reported within this many
    seconds of the last heartbeat), `command_timeout_s`, `clock` (a callable returning station seconds),
    `camera_poll_filter` (keep MAVSDK's camera polling of non-cameras off the wire; default on).
    """

    def __init__(self, url: str, *, tlog: str | Path | None = None, link_loss_s: float = 3.0,
                 command_timeout_s: float = 3.0, mission_timeout_s: float = 15.0, clock=None,
                 signing_key: str | bytes | None = None, camera_poll_filter: bool = True,
                 **_ignored: Any) -> None:
        self.url = url
        # MAVLink 2 signing on the owned socket (drivers/signing.py): MAVSDK's bytes are signed on the
        # way out, and only validly signed frames from the vehicle reach MAVSDK.
        self.signer = None
        if signing_key is not None:
            from drivers.signing import MavlinkSigner
            self.signer = MavlinkSigner(signing_key)
        self.transport = Transport(url, self._on_bytes)  # raises TransportError for a bad URL
        self.tlog_path = Path(tlog) if tlog else None
        self._tlog: TlogWriter | None = None
        # A heartbeat comes every second: declare the link lost 0.5 s before `link_loss_s` is up, so
        # the report lands within `link_loss_s` of the last heartbeat however the second falls.
        self.link_loss_s = link_loss_s
        self._loss_after_s = max(1.5, link_loss_s - 0.5)
        self.command_timeout_s = command_timeout_s
        self.mission_timeout_s = mission_timeout_s
        self._clock = clock or time.monotonic
        self._mavsdk = None
        self._system = None
        self._plugins: dict[str, Any] = {}
        self._tasks: list[asyncio.Task] = []
        self._s: dict[str, Any] = {}
        self._last_hb = 0.0  # monotonic time of the autopilot's last heartbeat (reader thread writes)
        self._autopilot_id: tuple[int, int] | None = None
        self._gimbal = (0.0, 0.0)  # pitch, yaw (vehicle frame), from GIMBAL_DEVICE_ATTITUDE_STATUS
        self._text_queues: list[asyncio.Queue] = []
        self._parser = None
        self._gimbal_id: int | None = None
        self._camera_id: int | None = None
        self.reconnects = 0
        self.camera_requests = CameraRequestFilter()
        self._camera_poll_filter = camera_poll_filter
        self._mission_lock: asyncio.Lock | None = None  # one mission transfer at a time (MAVSDK says BUSY)
        # The camera's pose per frame comes from this link's own telemetry (drivers/vehicle_pose.py);
        # the station may replace it with one built from its settings before connecting.
        self.camera_geometry = TelemetryGeometry()
        from drivers.message_rates import RateRequests

        self.rate_requests = RateRequests(self._send_bytes)  # as MAVSDK's own id, a ground station's

    # ------------------------------------------------------------------ connection

    async def connect(self, timeout_s: float = 10.0) -> None:
        if self._system is not None:
            return
        os.environ.setdefault("MAVLINK20", "1")
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from pymavlink.dialects.v20 import common as mavlink

        _hook_mavsdk_logging()
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        if self.tlog_path:
            self._tlog = TlogWriter(self.tlog_path)
        try:
            self.transport.open()
        except TransportError as e:
            await self.close()
            raise NotConnected(str(e)) from e
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        # Subscribe before the connection exists, so that MAVSDK's very first packet goes out (it
        # notes at INFO that the subscription waits for the raw connection; that is expected).
        self._mavsdk._mavsdk.subscribe_raw_bytes_to_be_sent(self._send_bytes)
        await self._mavsdk.add_any_connection("raw://")
        system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            await self.close()
            raise NotConnected(f"no autopilot answered on {self.url} within {timeout_s:.0f} s")
        self._system = system
        self._start_plugins()
        self._tasks.append(asyncio.ensure_future(self.rate_requests.request(self._autopilot_id or (1, 1))))
        log.info("vehicle connected on %s", self.url)

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()
        self.transport.close()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        self._system = None
        if self._tlog:
            self._tlog.close()

    async def __aenter__(self) -> "MavsdkVehicle":
        await self.connect()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    @property
    def camera_requests_filtered(self) -> int:
        """MAVSDK's camera-status requests to components that are no cameras, kept off the wire."""
        return self.camera_requests.filtered

    def _send_bytes(self, data: bytes) -> None:  # MAVSDK's thread
        if self._camera_poll_filter:
            data = self.camera_requests.keep(data)
            if not data:
                return
        if self.signer is not None:
            data = self.signer.sign(data)
            if not data:
                return
        self.transport.send(data)
        if self._tlog:
            self._tlog.write(data, "out")

    def _on_bytes(self, data: bytes) -> None:  # the transport's reader thread
        if self._tlog:
            self._tlog.write(data, "in")
        if self.signer is not None:
            data = self.signer.verify(data)
            if not data:
                return
        self._tap(data)
        self.camera_requests.seen(data)
        m = self._mavsdk
        if m is not None:
            m._mavsdk.pass_received_raw_bytes(data)

    def _tap(self, data: bytes) -> None:
        """Heartbeats (link health) and the gimbal device's attitude, from the raw stream."""
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:
            return
        now = self._clock()
        for msg in msgs:
            self.camera_geometry.on_message(msg, now)
            self.rate_requests.on_message(msg)
            t = msg.get_type()
            if t == "HEARTBEAT":
                if msg.autopilot == 8 or msg.type in (6, 26, 27, 30):  # not a flight controller
                    continue
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                if self._autopilot_id is None:
                    self._autopilot_id = src
                    self._autopilot_type = msg.autopilot
                if src == self._autopilot_id:
                    now = time.monotonic()
                    if self._last_hb and now - self._last_hb >= self._loss_after_s:
                        self.reconnects += 1
                    self._last_hb = now
            elif t == "GIMBAL_DEVICE_ATTITUDE_STATUS":
                w, x, y, z = msg.q
                if any(math.isnan(v) for v in (w, x, y, z)):
                    continue
                pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
                yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
                if msg.flags & 64:  # yaw in earth frame: make it relative to the vehicle
                    yaw = (yaw - self._s.get("yaw_deg", 0.0) + 180.0) % 360.0 - 180.0
                self._gimbal = (pitch, yaw)

    # ------------------------------------------------------------------ state

    @property
    def connected(self) -> bool:
        return self._system is not None and self._last_hb > 0 and \
            time.monotonic() - self._last_hb < self._loss_after_s

    @property
    def state(self) -> VehicleState:
        s = self._s
        since = time.monotonic() - self._last_hb if self._last_hb else 0.0
        return VehicleState(
            arrival_s=self._clock(), connected=self.connected, armed=s.get("armed", False),
            flight_mode=s.get("flight_mode", "UNKNOWN"), landed_state=s.get("landed_state", "unknown"),
            in_air=s.get("in_air", False), position=s.get("position"),
            relative_altitude_m=s.get("relative_altitude_m", 0.0), roll_deg=s.get("roll_deg", 0.0),
            pitch_deg=s.get("pitch_deg", 0.0), yaw_deg=s.get("yaw_deg", 0.0),
            velocity_ned_m_s=s.get("velocity_ned_m_s", (0.0, 0.0, 0.0)), heading_deg=s.get("yaw_deg", 0.0) % 360.0,
            battery_remaining_pct=s.get("battery_pct", float("nan")),
            battery_voltage_v=s.get("battery_v", float("nan")), gps_fix=s.get("gps_fix", "NO_GPS"),
            gps_satellites=s.get("gps_satellites", 0), home=s.get("home"),
            mission_current=s.get("mission_current", 0), mission_total=s.get("mission_total", 0),
            gimbal_pitch_deg=self._gimbal[0], gimbal_yaw_deg=self._gimbal[1],
            link_lost_s=0.0 if self.connected else since,
            radio_rssi_pct=s.get("rssi_pct", float("nan")) if self.connected else float("nan"))

    async def states(self, period_s: float = 0.1) -> AsyncIterator[VehicleState]:
        """The state, every `period_s` (telemetry comes at up to 10 Hz)."""
        while True:
            yield self.state
            await asyncio.sleep(period_s)

    async def status_texts(self) -> AsyncIterator[str]:
        q: asyncio.Queue = asyncio.Queue(maxsize=200)
        self._text_queues.append(q)
        try:
            while True:
                yield await q.get()
        finally:
            self._text_queues.remove(q)

    def _start_plugins(self) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.camera import CameraAsync
        from mavsdk.asyncio.plugins.gimbal import GimbalAsync
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        sysm = self._system
        self._plugins = {"telemetry": TelemetryAsync(sysm), "action": ActionAsync(sysm),
                         "mission": MissionRawAsync(sysm), "gimbal": GimbalAsync(sysm),
                         "camera": CameraAsync(sysm), "param": ParamAsync(sysm),
                         "direct": MavlinkDirectAsync(sysm)}
        tel = self._plugins["telemetry"]
        s = self._s

        def on_position(p):
            s["position"] = GeoPoint(p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)
            s["relative_altitude_m"] = p.relative_altitude_m

        def on_home(p):
            s["home"] = GeoPoint(p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)

        def on_attitude(a):
            s["roll_deg"], s["pitch_deg"], s["yaw_deg"] = a.roll_deg, a.pitch_deg, a.yaw_deg

        def on_velocity(v):
            s["velocity_ned_m_s"] = (v.north_m_s, v.east_m_s, v.down_m_s)

        def on_gps(g):
            s["gps_fix"] = _FIX.get(int(g.fix_type), str(g.fix_type))
            s["gps_satellites"] = g.num_satellites

        def on_battery(b):
            s["battery_pct"] = b.remaining_percent
            s["battery_v"] = b.voltage_v

        def on_mode(m):
            name = m.name if hasattr(m, "name") else str(m)
            s["flight_mode"] = _FLIGHT_MODES.get(name, name)

        def on_landed(x):
            s["landed_state"] = _LANDED.get(int(x), "unknown")

        def on_progress(p):
            s["mission_current"], s["mission_total"] = max(0, p.current), max(0, p.total)  # -1: no mission

        def on_text(t):
            text = f"{t.type.name if hasattr(t.type, 'name') else t.type}: {t.text}"
            for q in self._text_queues:
                if not q.full():
                    q.put_nowait(text)

        def radio_status():  # the telemetry plugin has no RADIO_STATUS: read the message itself
            return self._plugins["direct"].subscribe_message("RADIO_STATUS")

        def on_radio(m):
            import json

            rssi = int(json.loads(m.fields_json or "{}").get("rssi", 255))
            s["rssi_pct"] = float("nan") if rssi == 255 else rssi / 254 * 100  # 255: not known

        streams = [
            (radio_status, on_radio),
            (tel.subscribe_position, on_position), (tel.subscribe_home, on_home),
            (tel.subscribe_attitude_euler, on_attitude), (tel.subscribe_velocity_ned, on_velocity),
            (tel.subscribe_gps_info, on_gps), (tel.subscribe_battery, on_battery),
            (tel.subscribe_flight_mode, on_mode), (tel.subscribe_landed_state, on_landed),
            (tel.subscribe_armed, lambda a: s.__setitem__("armed", bool(a))),
            (tel.subscribe_in_air, lambda a: s.__setitem__("in_air", bool(a))),
            (tel.subscribe_status_text, on_text),
            (self._plugins["mission"].subscribe_mission_progress, on_progress),
        ]
        for subscribe, handler in streams:
            self._tasks.append(asyncio.create_task(self._follow(subscribe, handler),
                                                   name=f"mavsdk:{subscribe.__name__}"))

    @staticmethod
    async def _follow(subscribe, handler) -> None:
        while True:
            try:
                async for item in subscribe():
                    handler(item)
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("telemetry stream %s failed; resubscribing", subscribe.__name__)
                await asyncio.sleep(1.0)

    # ------------------------------------------------------------------ commands

    async def _do(self, what: str, call, *, timeout_s: float | None = None):
        if self._system is None:
            raise NotConnected(f"{what}: not connected to a vehicle")
        if not self.connected:
            since = time.monotonic() - self._last_hb if self._last_hb else float("nan")
            raise NotConnected(f"{what}: link to the vehicle is down (no heartbeat for {since:.1f} s)")
        from mavsdk.exceptions import MavsdkError

        limit = timeout_s or self.command_timeout_s
        try:
            return await asyncio.wait_for(call(), limit)
        except asyncio.TimeoutError:
            raise CommandTimeout(f"{what}: no answer from the vehicle within {limit:.1f} s") from None
        except MavsdkError as e:
            result = getattr(getattr(e, "result", None), "name", str(e))
            if "TIMEOUT" in result:
                raise CommandTimeout(f"{what}: the vehicle did not acknowledge ({result})") from None
            if result in ("NO_SYSTEM", "CONNECTION_ERROR"):
                raise NotConnected(f"{what}: {result}") from None
            if any(w in result for w in _DENIED_WORDS):
                raise CommandDenied(f"{what}: refused by the vehicle ({result})") from None
            raise VehicleError(f"{what}: failed ({result})") from None

    async def arm(self) -> None:
        await self._do("arm", lambda: self._plugins["action"].arm())

    async def disarm(self) -> None:
        await self._do("disarm", lambda: self._plugins["action"].disarm())

    async def takeoff(self, altitude_m: float | None = None) -> None:
        if altitude_m is not None:
            if not 1.0 <= altitude_m <= 500.0:
                raise VehicleError(f"takeoff: altitude {altitude_m} m out of range (1..500 m)")
            await self._do("set takeoff altitude", lambda: self._plugins["action"].set_takeoff_altitude(altitude_m))
        await self._do("takeoff", lambda: self._plugins["action"].takeoff())

    async def land(self) -> None:
        await self._do("land", lambda: self._plugins["action"].land())

    async def return_to_launch(self) -> None:
        await self._do("return to launch", lambda: self._plugins["action"].return_to_launch())

    async def hold(self) -> None:
        await self._do("hold", lambda: self._plugins["action"].hold())

    async def goto(self, latitude_deg: float, longitude_deg: float, altitude_amsl_m: float,
                   yaw_deg: float = float("nan")) -> None:
        if not (-90 <= latitude_deg <= 90 and -180 <= longitude_deg <= 180) or math.isnan(altitude_amsl_m):
            raise VehicleError(f"goto: invalid position {latitude_deg}, {longitude_deg}, {altitude_amsl_m} m")
        await self._do("goto", lambda: self._plugins["action"].goto_location(
            latitude_deg, longitude_deg, altitude_amsl_m, yaw_deg))

    # missions (item by item, as the plan holds them: MissionRaw)
    async def upload_mission(self, plan: MissionPlan) -> None:
        from mavsdk.plugins.mission_raw import MissionItem as RawItem

        if not plan.items:
            raise VehicleError("upload mission: the plan has no items")
        items = [RawItem(seq=i, frame=it.frame, command=it.command, current=1 if i == 0 else 0,
                         autocontinue=1 if it.autocontinue else 0, param1=it.params[0], param2=it.params[1],
                         param3=it.params[2], param4=it.params[3], x=int(round(it.latitude_deg * 1e7)),
                         y=int(round(it.longitude_deg * 1e7)), z=float(it.altitude_m), mission_type=0)
                 for i, it in enumerate(plan.items)]
        async with self._transfer():
            await self._do("upload mission", lambda: self._plugins["mission"].upload_mission(items),
                           timeout_s=self.mission_timeout_s)

    async def download_mission(self) -> MissionPlan:
        async with self._transfer():
            raw = await self._do("download mission", lambda: self._plugins["mission"].download_mission(),
                                 timeout_s=self.mission_timeout_s)
        items = tuple(MissionItem(command=r.command, frame=r.frame, params=(r.param1, r.param2, r.param3, r.param4),
                                  latitude_deg=r.x / 1e7, longitude_deg=r.y / 1e7, altitude_m=r.z,
                                  autocontinue=bool(r.autocontinue)) for r in raw)
        return MissionPlan(items=items, home=self._s.get("home"))

    async def start_mission(self) -> None:
        await self._do("start mission", lambda: self._plugins["mission"].start_mission())

    async def pause_mission(self) -> None:
        await self._do("pause mission", lambda: self._plugins["mission"].pause_mission())

    async def clear_mission(self) -> None:
        async with self._transfer():
            await self._do("clear mission", lambda: self._plugins["mission"].clear_mission())

    def _transfer(self) -> asyncio.Lock:
        if self._mission_lock is None:
            self._mission_lock = asyncio.Lock()
        return self._mission_lock

    async def mission_progress(self) -> MissionProgress:
        finished = await self._do("mission progress", lambda: self._plugins["mission"].is_mission_finished())
        return MissionProgress(self._s.get("mission_current", 0), self._s.get("mission_total", 0), bool(finished))

    # gimbal (protocol v2, through the vehicle's gimbal manager)
    async def _gimbal_ident(self) -> int:
        if self._gimbal_id is None:
            glist = await self._do("gimbal list", lambda: self._plugins["gimbal"].gimbal_list())
            if not glist.gimbals:
                raise VehicleError("gimbal: the vehicle reports no gimbal (no GIMBAL_MANAGER_INFORMATION)")
            self._gimbal_id = glist.gimbals[0].gimbal_id
        return self._gimbal_id

    async def gimbal_take_control(self) -> None:
        from mavsdk.plugins.gimbal import ControlMode

        gid = await self._gimbal_ident()
        await self._do("gimbal take control", lambda: self._plugins["gimbal"].take_control(gid, ControlMode.PRIMARY))

    async def gimbal_release_control(self) -> None:
        gid = await self._gimbal_ident()
        await self._do("gimbal release control", lambda: self._plugins["gimbal"].release_control(gid))

    async def set_gimbal(self, pitch_deg: float, yaw_deg: float = 0.0) -> None:
        """Pitch (negative down) and yaw relative to the vehicle's heading."""
        from mavsdk.plugins.gimbal import GimbalMode, SendMode

        if not -90.0 <= pitch_deg <= 30.0 or math.isnan(yaw_deg):
            raise VehicleError(f"gimbal: pitch {pitch_deg} deg out of range (-90..30)")
        gid = await self._gimbal_ident()
        await self._do("gimbal angles", lambda: self._plugins["gimbal"].set_angles(
            gid, 0.0, pitch_deg, yaw_deg, GimbalMode.YAW_FOLLOW, SendMode.ONCE))

    async def point_gimbal_at(self, latitude_deg: float, longitude_deg: float, altitude_amsl_m: float) -> None:
        """Region of interest: the gimbal manager keeps the camera on this ground point as the vehicle moves."""
        gid = await self._gimbal_ident()
        await self._do("gimbal point at", lambda: self._plugins["gimbal"].set_roi_location(
            gid, latitude_deg, longitude_deg, altitude_amsl_m))

    # camera
    async def _camera_ident(self) -> int:
        if self._camera_id is None:
            deadline = time.monotonic() + self.command_timeout_s
            while True:
                clist = await self._do("camera list", lambda: self._plugins["camera"].camera_list())
                if clist.cameras:
                    self._camera_id = clist.cameras[0].component_id
                    break
                if time.monotonic() > deadline:
                    raise VehicleError("camera: the vehicle reports no camera (no CAMERA_INFORMATION)")
                await asyncio.sleep(0.2)
        return self._camera_id

    async def take_photo(self) -> None:
        cid = await self._camera_ident()
        await self._do("take photo", lambda: self._plugins["camera"].take_photo(cid))

    async def start_video(self) -> None:
        cid = await self._camera_ident()
        await self._do("start video", lambda: self._plugins["camera"].start_video(cid))
        self._video_on = self._capture_status_due = True  # camera_events reports the recording time

    async def stop_video(self) -> None:
        cid = await self._camera_ident()
        await self._do("stop video", lambda: self._plugins["camera"].stop_video(cid))
        self._video_on, self._capture_status_due = False, True

    async def video_stream_uri(self) -> str:
        cid = await self._camera_ident()
        deadline = time.monotonic() + self.command_timeout_s
        while True:
            try:
                info = await self._do("video stream info", lambda: self._plugins["camera"].get_video_stream_info(cid))
            except VehicleError:
                info = None
            if info is not None and info.settings.uri:
                return info.settings.uri
            if time.monotonic() > deadline:
                raise CommandTimeout("video stream info: the camera sent no VIDEO_STREAM_INFORMATION")
            await asyncio.sleep(0.2)

    # parameters
    async def get_param(self, name: str) -> float:
        return await self._do(f"get parameter {name}", lambda: self._plugins["param"].get_param_float(name))

    async def set_param(self, name: str, value: float) -> None:
        await self._do(f"set parameter {name}", lambda: self._plugins["param"].set_param_float(name, float(value)))

    def __repr__(self) -> str:
        return f"MavsdkVehicle({self.url!r}, connected={self.connected})"
