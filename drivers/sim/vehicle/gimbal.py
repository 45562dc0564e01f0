"""The gimbal (Gimbal protocol v2): the manager, which PX4 runs inside the autopilot, turns setpoints and
regions of interest into angles for the device (component 154), which slews there at a finite rate and
streams GIMBAL_DEVICE_ATTITUDE_STATUS."""
from __future__ import annotations

import math

from drivers.sim.vehicle.command import Command
from drivers.sim.vehicle.frames import euler_to_q, q_to_euler, wrap180
from drivers.sim.vehicle.px4 import GIMBAL_COMP, Component, mavlink, param_int
from fusion.geodesy import geo_to_enu


def _control_id(sys_p: float, comp_p: float, src: tuple[int, int], old: tuple[int, int]) -> tuple[int, int]:
    s = param_int(sys_p)
    if s == -1:
        return old
    if s == -2:
        return src
    if s == -3:
        return (0, 0)
    return (s, param_int(comp_p))


class GimbalComponent:
    """State: the manager's setpoint (`g_sp_pitch`, `g_sp_yaw`, `g_yaw_lock`, `roi`), the device's attitude
    (`g_pitch`, `g_yaw`; degrees, yaw relative to the vehicle), and who is in control (`g_primary`,
    `g_secondary`)."""

    def _reset_gimbal(self) -> None:
        self.g_pitch = self.g_yaw = 0.0
        self.g_sp_pitch = self.g_sp_yaw = 0.0
        self.g_yaw_lock = False  # setpoint yaw in earth frame
        self.roi: tuple[float, float, float] | None = None  # e, n, u of the ROI
        self.g_primary = (0, 0)
        self.g_secondary = (0, 0)

    def _gimbal_manager_comp(self) -> Component:
        return self._ap  # PX4 runs the gimbal manager in the autopilot

    def _gimbal_step(self, dt: float) -> None:
        if self.roi is not None:
            de, dn, du = self.roi[0] - self.e, self.roi[1] - self.n, self.roi[2] - self.u
            self.g_sp_pitch = math.degrees(math.atan2(du, math.hypot(de, dn)))
            self.g_sp_yaw = wrap180(math.degrees(math.atan2(de, dn)) - self.yaw)
            want_yaw = self.g_sp_yaw
        elif self.g_yaw_lock:
            want_yaw = wrap180(self.g_sp_yaw - self.yaw)
        else:
            want_yaw = self.g_sp_yaw
        want_pitch = max(-90.0, min(30.0, self.g_sp_pitch))
        rp, ry = self.params["MNT_RATE_PITCH"][0] * dt, self.params["MNT_RATE_YAW"][0] * dt
        self.g_pitch += max(-rp, min(rp, want_pitch - self.g_pitch))
        self.g_yaw = wrap180(self.g_yaw + max(-ry, min(ry, wrap180(want_yaw - self.g_yaw))))

    def _gimbal_setpoint(self, pitch: float, yaw: float, flags: int) -> None:
        self.roi = None
        if pitch == pitch:
            self.g_sp_pitch = pitch
        if yaw == yaw:
            self.g_sp_yaw = yaw
        self.g_yaw_lock = bool(flags & mavlink.GIMBAL_MANAGER_FLAGS_YAW_LOCK)

    # ---- what the two components send

    def _gimbal_status(self, ms: int) -> None:
        flags = (mavlink.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mavlink.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
                 | mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME)
        q = euler_to_q(0.0, math.radians(self.g_pitch), math.radians(self.g_yaw))
        self._send(self._gimbal, self._gimbal.mav.gimbal_device_attitude_status_encode(
            0, 0, ms, flags, q, 0.0, 0.0, 0.0, 0, math.radians(wrap180(self.yaw)), float("nan"), 0))

    def _gimbal_manager_status(self, ms: int) -> None:
        comp = self._gimbal_manager_comp()
        self._send(comp, comp.mav.gimbal_manager_status_encode(ms, 0, GIMBAL_COMP, *self.g_primary, *self.g_secondary))

    def _send_gimbal_manager_information(self) -> int:
        caps = (mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
                | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
                | mavlink.GIMBAL_MANAGER_CAP_FLAGS_CAN_POINT_LOCATION_GLOBAL
                | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW)
        comp = self._gimbal_manager_comp()
        self._send(comp, comp.mav.gimbal_manager_information_encode(
            self._boot_ms(), caps, GIMBAL_COMP, 0, 0, math.radians(-90), math.radians(30),
            math.radians(-180), math.radians(180)))
        return mavlink.MAV_RESULT_ACCEPTED

    def _send_gimbal_manager_status_now(self) -> int:
        self._next["slow"] = 0.0
        return mavlink.MAV_RESULT_ACCEPTED

    def _send_gimbal_device_information(self) -> int:
        caps = (mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS
                | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_LOCK | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_LOCK
                | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW)
        self._send(self._gimbal, self._gimbal.mav.gimbal_device_information_encode(
            self._boot_ms(), b"AeroTag", b"SimGimbal", b"", 1, 1, 154, caps, 0, 0, 0,
            math.radians(-90), math.radians(30), math.radians(-180), math.radians(180), 0))
        return mavlink.MAV_RESULT_ACCEPTED

    # ---- the manager's commands (addressed to the autopilot) and message

    def _cmd_gimbal_configure(self, c: Command) -> int:
        self.g_primary = _control_id(c.p[0], c.p[1], c.src, self.g_primary)
        self.g_secondary = _control_id(c.p[2], c.p[3], c.src, self.g_secondary)
        self._next["slow"] = 0.0
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_gimbal_pitchyaw(self, c: Command) -> int:
        self._gimbal_setpoint(c.p[0], c.p[1], param_int(c.p[4]))
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_mount_control(self, c: Command) -> int:
        self._gimbal_setpoint(c.p[0], c.p[2], 0)
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_roi_location(self, c: Command) -> int:
        e, n = geo_to_enu(self.home, *c.lat_lon_deg())
        self.roi = (e, n, c.p[6] - self.home.absolute_altitude_m)
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_roi_none(self, c: Command) -> int:
        self.roi = None
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_gimbal_manager_set_attitude(self, m) -> None:
        _roll, pitch, yaw = q_to_euler(m.q)
        self._gimbal_setpoint(math.degrees(pitch), math.degrees(yaw), m.flags)

    GIMBAL_MANAGER_COMMANDS = {
        mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: _cmd_gimbal_configure,
        mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: _cmd_gimbal_pitchyaw,
        mavlink.MAV_CMD_DO_MOUNT_CONTROL: _cmd_mount_control,
        mavlink.MAV_CMD_DO_SET_ROI_LOCATION: _cmd_roi_location,
        mavlink.MAV_CMD_DO_SET_ROI_NONE: _cmd_roi_none,
    }
    GIMBAL_MANAGER_REQUESTS = {
        mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION: _send_gimbal_manager_information,
        mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS: _send_gimbal_manager_status_now,
    }
    GIMBAL_DEVICE_REQUESTS = {
        mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION: _send_gimbal_device_information,
    }
    GIMBAL_MESSAGES = {"GIMBAL_MANAGER_SET_ATTITUDE": _on_gimbal_manager_set_attitude}
