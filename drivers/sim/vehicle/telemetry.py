"""What the vehicle streams unasked: heartbeats of its three components (1 Hz), position (10 Hz),
attitude (50 Hz), gimbal attitude (10 Hz), a rangefinder if fitted (10 Hz) - each of these at the
rate a station set (MAV_CMD_SET_MESSAGE_INTERVAL, drivers/sim/vehicle/message_intervals.py) - GPS, landed
state, battery, mission progress and gimbal-manager status (2 Hz), home (1 Hz)."""
from __future__ import annotations

import math
import time

from drivers.sim.vehicle.frames import euler_to_q, wrap180
from drivers.sim.vehicle.px4 import MAIN_AUTO, mavlink


class Telemetry:
    def _telemetry(self) -> None:
        ap = self._ap
        if self._due("hb", 1.0):
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.main_mode == MAIN_AUTO:
                base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            custom = (self.main_mode << 16) | ((self.sub_mode if self.main_mode == MAIN_AUTO else 0) << 24)
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            if self.battery_remaining_pct() < self.params["BAT_CRIT_THR"][0] * 100:
                status = mavlink.MAV_STATE_CRITICAL
            if time.monotonic() >= self.faults.heartbeats_until_s:
                self._send(ap, ap.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                       base, custom, status))
            self._send(self._gimbal, self._gimbal.mav.heartbeat_encode(
                mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
            self._send(self._camera, self._camera.mav.heartbeat_encode(
                mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
        gps_ok = not self.faults.gps_lost
        p = self.position()
        if gps_ok and self._stream_due(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            self._send(ap, ap.mav.global_position_int_encode(
                self._boot_ms(), int(p.latitude_deg * 1e7), int(p.longitude_deg * 1e7),
                int(p.absolute_altitude_m * 1000), int(self.u * 1000), int(self.vn * 100), int(self.ve * 100),
                int(-self.vu * 100), int((self.yaw % 360) * 100)))
        if self._due("pos", 0.1):
            ms = self._boot_ms()
            self._send(ap, ap.mav.local_position_ned_encode(ms, self.n, self.e, -self.u, self.vn, self.ve, -self.vu))
            self._send(ap, ap.mav.vfr_hud_encode(math.hypot(self.ve, self.vn), math.hypot(self.ve, self.vn),
                                                 int(self.yaw % 360), 50 if self.armed else 0,
                                                 p.absolute_altitude_m, self.vu))
        if self._stream_due(mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS):
            self._gimbal_status(self._boot_ms())
        r, pi, y = math.radians(self.roll), math.radians(self.pitch), math.radians(wrap180(self.yaw))
        if self._stream_due(mavlink.MAVLINK_MSG_ID_ATTITUDE):
            self._send(ap, ap.mav.attitude_encode(self._boot_ms(), r, pi, y, 0.0, 0.0, 0.0))
        if self._stream_due(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            self._send(ap, ap.mav.attitude_quaternion_encode(self._boot_ms(), *euler_to_q(r, pi, y), 0.0, 0.0, 0.0))
        if self._stream_due(mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR):
            self._distance_sensor()
        if self._due("slow", 0.5):
            ms = self._boot_ms()
            fix = mavlink.GPS_FIX_TYPE_3D_FIX if gps_ok else mavlink.GPS_FIX_TYPE_NO_FIX
            self._send(ap, ap.mav.gps_raw_int_encode(
                int(self.now() * 1e6), fix, int(p.latitude_deg * 1e7) if gps_ok else 0,
                int(p.longitude_deg * 1e7) if gps_ok else 0, int(p.absolute_altitude_m * 1000) if gps_ok else 0,
                80 if gps_ok else 9999, 120 if gps_ok else 9999, int(math.hypot(self.ve, self.vn) * 100),
                int((math.degrees(math.atan2(self.ve, self.vn)) % 360) * 100), 14 if gps_ok else 0))
            landed = (mavlink.MAV_LANDED_STATE_ON_GROUND if self.landed else
                      mavlink.MAV_LANDED_STATE_TAKEOFF if self.flight_mode == "TAKEOFF" else
                      mavlink.MAV_LANDED_STATE_LANDING if self.flight_mode == "LAND" or
                      (self.flight_mode == "RTL" and self._rtl_phase() == "land") else mavlink.MAV_LANDED_STATE_IN_AIR)
            self._send(ap, ap.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_MC, landed))
            pct = self.battery_remaining_pct()
            volt = 4 * (3.5 + 0.7 * pct / 100)  # 4S pack, 3.5..4.2 V per cell
            sensors = 0x3FFFFFFF if gps_ok else 0x3FFFFFFF & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
            self._send(ap, ap.mav.sys_status_encode(sensors, sensors, sensors, 300, int(volt * 1000),
                                                    1500 if self.armed else 50, int(pct), 0, 0, 0, 0, 0, 0))
            cells = [int(volt / 4 * 1000)] * 4 + [65535] * 6
            self._send(ap, ap.mav.battery_status_encode(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells,
                1500 if self.armed else 50, -1, -1, int(pct)))
            total = len(self.mission)
            self._send(ap, ap.mav.mission_current_encode(min(self.mission_current, max(total - 1, 0)), total,
                                                         self.mission_state, 1 if self.flight_mode == "MISSION" else 0))
            self._gimbal_manager_status(ms)
        if self._due("home", 1.0) and not self.faults.gps_lost:
            self._send_home()
        if self._due("radio", 1.0):
            self._send(ap, ap.mav.radio_status_encode(*self.radio_status()))

    def radio_status(self) -> tuple[int, int, int, int, int, int, int]:
        """RADIO_STATUS fields (rssi, remrssi, txbuf, noise, remnoise, rxerrors, fixed), as a SiK radio
        reports them on 0-254: the signal fades with the distance from home over a ~2 km range."""
        d = math.hypot(self.e, self.n)
        rssi = int(round(254 * max(0.05, 1.0 - d / 2000.0)))
        return rssi, rssi, 100, 40, 40, 0, 0

    def _distance_sensor(self) -> None:
        if self.rangefinder_max_m is None:
            return
        tilt = math.cos(math.radians(self.roll)) * math.cos(math.radians(self.pitch))
        d = (self.u + self.field_below_home_m) / max(tilt, 1e-3)
        lo, hi = 20, int(self.rangefinder_max_m * 100)
        cm = int(round(d * 100)) if lo <= d * 100 <= hi else hi + 1  # out of reach: past max, as ArduPilot sends
        self._send(self._ap, self._ap.mav.distance_sensor_encode(
            self._boot_ms(), lo, hi, cm, mavlink.MAV_DISTANCE_SENSOR_LASER, 0, mavlink.MAV_SENSOR_ROTATION_PITCH_270,
            255, 0.05, 0.05, [0.0, 0.0, 0.0, 0.0], 100 if cm <= hi else 0))

    def _send_home(self) -> None:
        h = self.home
        self._send(self._ap, self._ap.mav.home_position_encode(
            int(h.latitude_deg * 1e7), int(h.longitude_deg * 1e7), int(h.absolute_altitude_m * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.now() * 1e6)))
        self.home_sent = True

    def _statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self._send(self._ap, self._ap.mav.statustext_encode(severity, text.encode()[:50]))
