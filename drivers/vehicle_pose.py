"""MAVLink to camera geometry: the vehicle's own telemetry as fusion.camera_pose samples.

`TelemetryGeometry.on_message(msg, arrival_s)` takes each parsed pymavlink message of the vehicle's
link (the MAVSDK driver's tap hands them over on its reader thread) and feeds a
`fusion.camera_pose.CameraGeometry`:

- HOME_POSITION: the local frame's origin;
- GLOBAL_POSITION_INT: position (east, north from home; up = relative_alt, above home);
- ATTITUDE_QUATERNION (preferred) or ATTITUDE: the body's attitude at the rate it comes;
- GIMBAL_DEVICE_ATTITUDE_STATUS: the camera's attitude, in the earth or the vehicle frame its flags
  name (MAVLink's rule for neither flag: YAW_LOCK means earth frame);
- DISTANCE_SENSOR (a downward rangefinder, orientation PITCH_270) and TERRAIN_REPORT (the autopilot's
  terrain data): the vehicle's height above the ground, which sets the ground plane while fresh
  (fusion/camera_pose.py); a reading outside the sensor's own range or flagged invalid gives none;
- CAMERA_INFORMATION (lens, sensor, resolution) and CAMERA_FOV_STATUS (the field of view, which
  follows the zoom): intrinsics, unless a calibration file gave them;
- CAMERA_SETTINGS' zoomLevel (percent of the zoom range) scales the focal length of those (or of
  the calibration, taken at the wide end) linearly from 1x to `zoom_ratio`x - only with
  `camera.zoom_ratio` > 1 set, since MAVLink does not say the lens' range, and only while no
  CAMERA_FOV_STATUS (which says the field of view itself) has come.

Sample times are the sender's `time_boot_ms` mapped onto the station clock per component (the
smallest arrival-minus-boot offset seen: the least delayed packet), so a burst of packets that queued
on the radio keeps its real spacing. A message with values out of range is refused with one log line
per kind and component every `LOG_EVERY_S` (counted in `refused`), and gives no sample.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
from typing import Any

from fusion.camera_pose import (AttitudeSample, CameraGeometry, GeometrySettings, GimbalSample, HeightSample,
                                PositionSample,
                                geodetic_to_enu, intrinsics_from_sensor, quat_from_euler, quat_normalized)
from fusion.types import CameraIntrinsics, CameraPose, GeoPoint

log = logging.getLogger("drivers.vehicle_pose")

LOG_EVERY_S = 10.0
FLAG_YAW_LOCK, FLAG_YAW_IN_VEHICLE_FRAME, FLAG_YAW_IN_EARTH_FRAME = 16, 32, 64
MAX_ALTITUDE_M = 20000.0
SENSOR_ROTATION_DOWN = 25  # MAV_SENSOR_ROTATION_PITCH_270
DRIFT_PER_S = 1e-4  # how fast the clock offset may creep up: well above any crystal's drift


class SenderClock:
    """A sender's clock (a component's time_boot_ms, a camera's capture stamps) onto the station clock:
    its time plus the smallest arrival-minus-sent seen (the least delayed message), allowed to creep up
    at DRIFT_PER_S; restarted when the sender's clock jumps back (a reboot, a new stream)."""

    def __init__(self) -> None:
        self.offset_s: float | None = None
        self._last_boot_s = 0.0
        self._last_arrival_s = 0.0

    def station_time(self, boot_s: float, arrival_s: float) -> float:
        seen = arrival_s - boot_s
        if self.offset_s is None or boot_s < self._last_boot_s - 1.0:  # first, or the sender rebooted
            self.offset_s = seen
        elif seen < self.offset_s:
            self.offset_s = seen
        else:
            self.offset_s += min(seen - self.offset_s, DRIFT_PER_S * max(0.0, arrival_s - self._last_arrival_s))
        self._last_boot_s, self._last_arrival_s = boot_s, arrival_s
        return boot_s + self.offset_s


class TelemetryGeometry:
    """Camera geometry from one vehicle's MAVLink. Thread-safe: fed on the link's reader thread, read
    from the station's video path."""

    def __init__(self, settings: GeometrySettings | None = None, *,
                 intrinsics: CameraIntrinsics | None = None, clock=None, zoom_ratio: float = 1.0) -> None:
        self.geometry = CameraGeometry(settings)
        self.calibrated = intrinsics  # a calibration file's intrinsics win over the camera's word
        self.geometry.intrinsics = intrinsics
        self._clock = clock
        self._lock = threading.Lock()
        self._boot: dict[tuple[int, int], SenderClock] = {}
        self._quaternion_seen = False
        self._camera_info: tuple[float, float, float, int, int] | None = None
        if not (math.isfinite(zoom_ratio) and 1.0 <= zoom_ratio <= 200.0):
            raise ValueError(f"camera.zoom_ratio must be between 1 and 200, got {zoom_ratio:g}")
        self.zoom_ratio = zoom_ratio
        self.zoom_level: float | None = None  # percent, from CAMERA_SETTINGS
        self._wide = intrinsics  # the intrinsics at zoom 0 (the calibration's, or CAMERA_INFORMATION's)
        self._fov_seen = False
        self.refused: dict[str, int] = {}
        self._logged: dict[tuple[str, int, int, str], float] = {}
        self.counts: dict[str, int] = {}
        self.gimbal_seen = False
        self.system_id: int | None = None

    # ------------------------------------------------------------------ in

    def _refuse(self, msg: Any, why: str, arrival_s: float) -> None:
        name = msg.get_type()
        self.refused[name] = self.refused.get(name, 0) + 1
        # one line per kind of fault (its first words), sender and message every LOG_EVERY_S
        key = (name, msg.get_srcSystem(), msg.get_srcComponent(), " ".join(why.split()[:3]))
        if arrival_s - self._logged.get(key, -math.inf) >= LOG_EVERY_S:
            self._logged[key] = arrival_s
            log.warning("telemetry: %s from %d/%d refused (%s); no camera pose from it (%d refused so far)",
                        name, key[1], key[2], why, self.refused[name])

    def _t(self, msg: Any, arrival_s: float) -> float:
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        clock = self._boot.get(key)
        if clock is None:
            clock = self._boot[key] = SenderClock()
        return clock.station_time(msg.time_boot_ms / 1000.0, arrival_s)

    def on_message(self, msg: Any, arrival_s: float) -> None:
        handler = _HANDLERS.get(msg.get_type())
        if handler is None:
            return
        # one vehicle's geometry: the first system that sends any of it (a second drone or a GCS
        # relaying on the same link must not mix its position in)
        sysid = msg.get_srcSystem()
        if self.system_id is None:
            self.system_id = sysid
        elif sysid != self.system_id:
            self.counts["other_system"] = self.counts.get("other_system", 0) + 1
            return
        with self._lock:
            try:
                handler(self, msg, arrival_s)
            except (AttributeError, TypeError, ValueError, OverflowError) as e:
                self._refuse(msg, f"unreadable: {e}", arrival_s)

    def _home(self, msg: Any, arrival_s: float) -> None:
        lat, lon, alt = msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0
        if not (-90 <= lat <= 90 and -180 <= lon <= 180) or (lat == 0 and lon == 0):
            return self._refuse(msg, f"home at {lat:.7f}, {lon:.7f} is not a place", arrival_s)
        self.geometry.set_origin(GeoPoint(lat, lon, alt))

    def _position(self, msg: Any, arrival_s: float) -> None:
        lat, lon, rel = msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0
        if not (-90 <= lat <= 90 and -180 <= lon <= 180) or (lat == 0 and lon == 0):
            return self._refuse(msg, f"position {lat:.7f}, {lon:.7f} is not a place (no GPS fix?)", arrival_s)
        if abs(rel) > MAX_ALTITUDE_M:
            return self._refuse(msg, f"relative altitude {rel:.0f} m out of range", arrival_s)
        origin = self.geometry.origin
        if origin is None:
            return  # no home yet: the local frame has no origin
        if abs(lat - origin.latitude_deg) > 1.0 or abs(lon - origin.longitude_deg) > 1.0:
            return self._refuse(msg, "position more than a degree from home", arrival_s)
        e, n = geodetic_to_enu(origin, lat, lon)
        self.geometry.add_position(PositionSample(self._t(msg, arrival_s), e, n, rel))
        self.counts["position"] = self.counts.get("position", 0) + 1

    def _attitude_q(self, msg: Any, arrival_s: float) -> None:
        q = quat_normalized((msg.q1, msg.q2, msg.q3, msg.q4))
        if q is None:
            return self._refuse(msg, f"not a unit quaternion {(msg.q1, msg.q2, msg.q3, msg.q4)}", arrival_s)
        self._quaternion_seen = True
        self.geometry.add_attitude(AttitudeSample(self._t(msg, arrival_s), q))
        self.counts["attitude"] = self.counts.get("attitude", 0) + 1

    def _attitude(self, msg: Any, arrival_s: float) -> None:
        if self._quaternion_seen:
            return  # the same attitude, without Euler angles' rounding and singularity
        r, p, y = msg.roll, msg.pitch, msg.yaw
        if not all(math.isfinite(v) and abs(v) <= 2 * math.pi for v in (r, p, y)) or abs(p) > math.pi / 2 + 1e-3:
            return self._refuse(msg, f"angles out of range (roll {r}, pitch {p}, yaw {y} rad)", arrival_s)
        self.geometry.add_attitude(AttitudeSample(self._t(msg, arrival_s), quat_from_euler(r, p, y)))
        self.counts["attitude"] = self.counts.get("attitude", 0) + 1

    def _gimbal(self, msg: Any, arrival_s: float) -> None:
        if self.geometry.settings.mount is not None:
            return  # the camera is fixed to the body: a gimbal on the link carries something else
        flags = msg.flags
        in_vehicle, in_earth = bool(flags & FLAG_YAW_IN_VEHICLE_FRAME), bool(flags & FLAG_YAW_IN_EARTH_FRAME)
        if in_vehicle and in_earth:
            return self._refuse(msg, "flags say both vehicle and earth frame", arrival_s)
        earth = in_earth or (not in_vehicle and bool(flags & FLAG_YAW_LOCK))
        q = quat_normalized(msg.q)
        if q is None:
            return self._refuse(msg, f"not a unit quaternion {tuple(msg.q)}", arrival_s)
        self.gimbal_seen = True
        self.geometry.add_gimbal(GimbalSample(self._t(msg, arrival_s), q, earth))
        self.counts["gimbal"] = self.counts.get("gimbal", 0) + 1

    def _distance(self, msg: Any, arrival_s: float) -> None:
        if msg.orientation != SENSOR_ROTATION_DOWN:
            self.counts["range_not_down"] = self.counts.get("range_not_down", 0) + 1
            return  # an obstacle sensor looking sideways says nothing of the ground
        lo, hi, d = msg.min_distance, msg.max_distance, msg.current_distance
        if not 0 <= lo < hi:
            return self._refuse(msg, f"range limits {lo}..{hi} cm are no range", arrival_s)
        if not lo <= d <= hi or getattr(msg, "signal_quality", 0) == 1:
            self.counts["range_out"] = self.counts.get("range_out", 0) + 1
            return  # beyond its reach (too high) or flagged invalid: home's plane holds meanwhile
        why = self.geometry.add_range(self._t(msg, arrival_s), d / 100.0)
        if why:
            self.counts["range_unused"] = self.counts.get("range_unused", 0) + 1
            return
        self.counts["range"] = self.counts.get("range", 0) + 1

    def _terrain(self, msg: Any, arrival_s: float) -> None:
        h = msg.current_height
        if not (math.isfinite(h) and -100.0 <= h <= MAX_ALTITUDE_M):
            return self._refuse(msg, f"height above terrain {h} m out of range", arrival_s)
        if msg.pending and not msg.loaded:
            return  # no terrain tiles around yet: its height is a guess
        # no time stamp in the message: the arrival (terrain height changes slowly against the link's delay)
        self.geometry.add_height("terrain", HeightSample(arrival_s, float(h)))
        self.counts["terrain"] = self.counts.get("terrain", 0) + 1

    def _camera_information(self, msg: Any, arrival_s: float) -> None:
        info = (msg.focal_length, msg.sensor_size_h, msg.sensor_size_v, msg.resolution_h, msg.resolution_v)
        k = intrinsics_from_sensor(*info)
        if k is None:
            return self._refuse(msg, f"no usable lens/sensor/resolution {info}", arrival_s)
        self._camera_info = info
        if self.calibrated is None:
            self._wide = k
            self.geometry.intrinsics = self._zoomed(k)

    def _fov(self, msg: Any, arrival_s: float) -> None:
        hfov = msg.hfov
        if not (math.isfinite(hfov) and 1.0 <= hfov <= 179.0):
            return self._refuse(msg, f"horizontal field of view {hfov} deg out of range", arrival_s)
        if self.calibrated is None and self.geometry.intrinsics is not None:
            k = self.geometry.intrinsics
            self._fov_seen = True
            self.geometry.intrinsics = CameraIntrinsics.from_hfov(k.width_px, k.height_px, hfov)

    def _zoomed(self, k: CameraIntrinsics) -> CameraIntrinsics:
        if self.zoom_ratio <= 1.0 or self.zoom_level is None:
            return k
        s = 1.0 + (self.zoom_ratio - 1.0) * self.zoom_level / 100.0
        return dataclasses.replace(k, fx_px=k.fx_px * s, fy_px=k.fy_px * s)

    def _settings(self, msg: Any, arrival_s: float) -> None:
        z = msg.zoomLevel
        if not math.isfinite(z):
            return  # the camera does not know its zoom (MAVLink's NaN)
        if not 0.0 <= z <= 100.0:
            return self._refuse(msg, f"zoom level {z}% out of range", arrival_s)
        self.zoom_level = float(z)
        if self.zoom_ratio > 1.0 and self._wide is not None and not self._fov_seen:
            self.geometry.intrinsics = self._zoomed(self._wide)

    # ------------------------------------------------------------------ out

    def locate(self, t_s: float, *, width_px: int | None = None,
               height_px: int | None = None) -> tuple[CameraPose | None, str]:
        """The camera's pose at station time t_s for a video of that size, or (None, why)."""
        from fusion.camera_pose import scaled_intrinsics

        with self._lock:
            k = self.geometry.intrinsics
            if k is not None and width_px and height_px:
                k = scaled_intrinsics(k, width_px, height_px)
            if self.geometry.origin is None:
                return None, "no home position yet"
            return self.geometry.locate(t_s, intrinsics=k)

    def pose_at(self, t_s: float) -> CameraPose | None:
        return self.locate(t_s)[0]


_HANDLERS = {
    "HOME_POSITION": TelemetryGeometry._home,
    "GLOBAL_POSITION_INT": TelemetryGeometry._position,
    "ATTITUDE_QUATERNION": TelemetryGeometry._attitude_q,
    "ATTITUDE": TelemetryGeometry._attitude,
    "GIMBAL_DEVICE_ATTITUDE_STATUS": TelemetryGeometry._gimbal,
    "CAMERA_INFORMATION": TelemetryGeometry._camera_information,
    "DISTANCE_SENSOR": TelemetryGeometry._distance,
    "TERRAIN_REPORT": TelemetryGeometry._terrain,
    "CAMERA_FOV_STATUS": TelemetryGeometry._fov,
    "CAMERA_SETTINGS": TelemetryGeometry._settings,
}


def settings_from_config(cfg: dict) -> GeometrySettings:
    """GeometrySettings from the `camera` section of the station's settings (gcs/config.py)."""
    c = cfg.get("camera", {})
    mount = c.get("mount", "gimbal")
    if mount not in ("gimbal", "fixed"):
        raise ValueError(f"camera.mount '{mount}' is not one of gimbal, fixed")
    fixed = (float(c.get("mount_pitch_deg", -90.0)), float(c.get("mount_yaw_deg", 0.0))) if mount == "fixed" else None
    return GeometrySettings(max_gap_s=float(c.get("max_gap_s", 1.0)), max_hold_s=float(c.get("max_hold_s", 0.25)),
                            mount=fixed, mount_up_m=float(c.get("mount_up_m", 0.0)))


def geometry_from_config(cfg: dict) -> TelemetryGeometry:
    """The station's TelemetryGeometry: `camera.*` settings, intrinsics from `camera.calibration` if set."""
    from drivers.calibration import load_calibration

    path = cfg.get("camera", {}).get("calibration", "")
    intrinsics = load_calibration(path).intrinsics if path else None
    return TelemetryGeometry(settings_from_config(cfg), intrinsics=intrinsics,
                             zoom_ratio=float(cfg.get("camera", {}).get("zoom_ratio", 1.0)))


class MavlinkPoseListener:
    """The vehicle's camera geometry from a MAVLink connection of its own (a companion computer on a
    MAVLink router's port): no MAVSDK, only listening, plus what a listener must send to be heard -
    a heartbeat a second (an onboard computer's) and, until the camera has answered,
    REQUEST_MESSAGE(CAMERA_INFORMATION) every 2 s; once, the telemetry rates the pose needs
    (drivers/message_rates.py, as this listener's own component)."""

    def __init__(self, url: str, geometry: TelemetryGeometry | None = None, *, clock=None,
                 system_id: int = 1, component_id: int = 191) -> None:
        import time

        from drivers.mavlink_transport import Transport

        self.geometry = geometry or TelemetryGeometry()
        self._clock = clock or time.monotonic
        self.transport = Transport(url, self._on_bytes)  # TransportError for a bad URL
        self._sysid, self._compid = system_id, component_id
        self._parser = self._mav = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.messages = 0
        self.rate_requests = None

    def start(self) -> "MavlinkPoseListener":
        import os

        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._mav = mavlink.MAVLink(None, srcSystem=self._sysid, srcComponent=self._compid)
        from drivers.message_rates import RateRequests

        self.rate_requests = RateRequests(self.transport.send, source=(self._sysid, self._compid))
        self.transport.open()
        self._thread = threading.Thread(target=self._announce, name="pose-listener", daemon=True)
        self._thread.start()
        return self

    def _on_bytes(self, data: bytes) -> None:  # the transport's reader thread
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:
            return
        now = self._clock()
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                self.messages += 1
                self.geometry.on_message(m, now)
                self.rate_requests.on_message(m)

    def _announce(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        n = 0
        rates = None
        while not self._stop.is_set():
            self.transport.send(self._mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_ACTIVE).pack(self._mav))
            if self.geometry.geometry.intrinsics is None and n % 2 == 0:
                self.transport.send(self._mav.command_long_encode(
                    0, mavlink.MAV_COMP_ID_CAMERA, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                    mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION,
                    0, 0, 0, 0, 0, 0).pack(self._mav))
            n += 1
            if rates is None and self.geometry.system_id is not None:  # the vehicle has spoken: ask it
                rates = threading.Thread(target=self.rate_requests.request_blocking, name="pose-listener-rates",
                                         args=((self.geometry.system_id, 1),), kwargs={"stop": self._stop},
                                         daemon=True)
                rates.start()
            self._stop.wait(1.0)

    def locate(self, t_s: float, **kw) -> tuple[CameraPose | None, str]:
        return self.geometry.locate(t_s, **kw)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.transport.close()
