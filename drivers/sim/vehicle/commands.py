"""The autopilot's command handling: one handler per MAV_CMD, looked up in a table. Each handler takes the
`Command` and returns the MAV_RESULT the ack carries; a command with no handler is answered
MAV_RESULT_UNSUPPORTED at once (MAVSDK retries a command that gets no answer)."""
from __future__ import annotations

import math
import time
from typing import Callable

from drivers.sim.vehicle.command import Command
from fusion.geodesy import enu_to_geo, geo_to_enu
from drivers.sim.vehicle.px4 import (
    CAMERA_COMP, GIMBAL_COMP, MAIN_AUTO, MAIN_POSCTL, MODE_NAMES, SUB_LAND, SUB_LOITER,
    SUB_MISSION, SUB_RTL, SUB_TAKEOFF, mavlink, param_int,
)

ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
TEMPORARILY_REJECTED, UNSUPPORTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_UNSUPPORTED
FORCE_MAGIC = 21196  # ARM_DISARM param 2: arm or disarm whatever the checks say

Handler = Callable[..., int]  # (vehicle, Command) -> MAV_RESULT


class AutopilotCommands:
    """COMMAND_LONG / COMMAND_INT: ack from the component addressed, after the handler of its table."""

    def _on_command(self, m) -> None:
        c = Command.from_message(m)
        self.commands_seen.append((c.id, m.target_component, m.param1))
        comp, table = {GIMBAL_COMP: (self._gimbal, self.GIMBAL_DEVICE_COMMANDS),
                       CAMERA_COMP: (self._camera, self.CAMERA_COMMANDS)}.get(
            m.target_component, (self._ap, self.AUTOPILOT_COMMANDS))
        if c.id in self.faults.deny:
            result = DENIED
        else:
            handler = table.get(c.id)
            result = handler(self, c) if handler else UNSUPPORTED
        if self.faults.drop_all_acks or c.id in self.faults.drop_acks:
            return
        self._send(comp, comp.mav.command_ack_encode(c.id, result, 0, 0, *c.src))

    # ---- messages on request

    def _send_autopilot_version(self) -> int:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
        self._send(self._ap, self._ap.mav.autopilot_version_encode(
            caps, (1 << 24) | (15 << 16) | (0 << 8) | 255, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1))
        return ACCEPTED

    def _send_home_on_request(self) -> int:
        self._send_home()
        return ACCEPTED

    def _cmd_request_message(self, c: Command) -> int:
        requests = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: AutopilotCommands._send_autopilot_version,
                    mavlink.MAVLINK_MSG_ID_HOME_POSITION: AutopilotCommands._send_home_on_request,
                    **self.GIMBAL_MANAGER_REQUESTS}
        send = requests.get(param_int(c.p[0]))
        return send(self) if send else UNSUPPORTED

    def _cmd_get_home(self, c: Command) -> int:
        return self._send_home_on_request()

    def _cmd_message_interval(self, c: Command) -> int:
        return ACCEPTED if self.intervals.set(c.p[0], c.p[1]) else DENIED

    def _cmd_request_capabilities(self, c: Command) -> int:
        self._send_autopilot_version()
        return ACCEPTED

    # ---- flight

    def _cmd_arm_disarm(self, c: Command) -> int:
        force = param_int(c.p[1]) == FORCE_MAGIC
        if c.p[0] >= 0.5:
            if self.armed:
                return ACCEPTED
            if not force and self.faults.gps_lost:
                self._statustext("Arming denied: no GPS fix", mavlink.MAV_SEVERITY_CRITICAL)
                return DENIED
            if not force and self.battery_remaining_pct() < self.params["BAT_CRIT_THR"][0] * 100:
                self._statustext("Arming denied: battery critical", mavlink.MAV_SEVERITY_CRITICAL)
                return DENIED
            self.armed, self.armed_at, self.was_in_air = True, time.monotonic(), False
            self.home = enu_to_geo(self.home, self.e, self.n, 0.0) if (self.e or self.n) else self.home
            self.e = self.n = 0.0
            self._send_home()
            self._next["hb"] = 0.0
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self._statustext("Disarming denied: not landed", mavlink.MAV_SEVERITY_CRITICAL)
            return DENIED
        self._disarm("command")
        self._next["hb"] = 0.0
        return ACCEPTED

    def _cmd_takeoff(self, c: Command) -> int:
        if not self.armed:
            self._statustext("Takeoff denied: disarmed", mavlink.MAV_SEVERITY_CRITICAL)
            return DENIED
        if self.faults.gps_lost:
            return DENIED
        alt = c.p[6]
        if alt == alt:  # AMSL altitude given
            alt = alt - self.home.absolute_altitude_m
        else:
            alt = self.params["MIS_TAKEOFF_ALT"][0]
        self.target = (self.e, self.n, max(alt, 1.0))
        self._set_mode(MAIN_AUTO, SUB_TAKEOFF)
        self._next["hb"] = 0.0
        return ACCEPTED

    def _cmd_land(self, c: Command) -> int:
        if self.landed and not self.armed:
            return TEMPORARILY_REJECTED
        self._set_mode(MAIN_AUTO, SUB_LAND)
        self._next["hb"] = 0.0
        return ACCEPTED

    def _cmd_rtl(self, c: Command) -> int:
        self._set_mode(MAIN_AUTO, SUB_RTL)
        self._next["hb"] = 0.0
        return ACCEPTED

    def _cmd_set_mode(self, c: Command) -> int:
        main, sub = param_int(c.p[1]), param_int(c.p[2])
        if (main, sub if main == MAIN_AUTO else 0) not in MODE_NAMES:
            return UNSUPPORTED
        if main == MAIN_AUTO and sub == SUB_MISSION:
            if not self.mission:
                self._statustext("Mission rejected: no mission", mavlink.MAV_SEVERITY_CRITICAL)
                return DENIED
            if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
                self.mission_current, self.mission_state = 0, mavlink.MISSION_STATE_NOT_STARTED
        if main == MAIN_AUTO and sub == SUB_LOITER:
            self.target, self.target_yaw = (self.e, self.n, self.u), None
        if self.faults.gps_lost and main in (MAIN_POSCTL, MAIN_AUTO) and sub != SUB_LAND:
            return DENIED
        self._set_mode(main, sub if main == MAIN_AUTO else 0)
        self._next["hb"] = 0.0
        return ACCEPTED

    def _cmd_reposition(self, c: Command) -> int:
        if not self.armed or self.faults.gps_lost:
            return DENIED
        lat, lon = c.lat_lon_deg()
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return DENIED
        e, n = geo_to_enu(self.home, lat, lon)
        p = c.p
        alt = p[6] - self.home.absolute_altitude_m if p[6] == p[6] else self.u
        if c.is_int and c.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt = p[6]
        if p[0] > 0:
            self.speed_m_s = p[0]
        self.target_yaw = math.degrees(p[3]) % 360.0 if p[3] == p[3] else None  # PX4: radians
        self.target = (e, n, max(alt, 1.0))
        self._set_mode(MAIN_AUTO, SUB_LOITER)
        self._next["hb"] = 0.0
        return ACCEPTED

    def _cmd_change_speed(self, c: Command) -> int:
        if c.p[1] > 0:
            self.speed_m_s = c.p[1]
        return ACCEPTED

    # ---- missions

    def _cmd_mission_start(self, c: Command) -> int:
        if not self.mission:
            return DENIED
        first = param_int(c.p[0])
        if 0 <= first < len(self.mission):
            self.mission_current = first
        self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self._set_mode(MAIN_AUTO, SUB_MISSION)
        self._next["hb"] = 0.0
        return ACCEPTED

    def _cmd_set_mission_current(self, c: Command) -> int:
        seq = param_int(c.p[0])
        if not 0 <= seq < len(self.mission):
            return DENIED
        self.mission_current = seq
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
            self.mission_state = mavlink.MISSION_STATE_PAUSED
        self._next["slow"] = 0.0
        return ACCEPTED

    # ---- the gimbal device's own (it only answers requests for its information)

    def _gimbal_device_request_message(self, c: Command) -> int:
        send = self.GIMBAL_DEVICE_REQUESTS.get(param_int(c.p[0]))
        return send(self) if send else UNSUPPORTED

    AUTOPILOT_COMMANDS: dict[int, Handler] = {
        mavlink.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        mavlink.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_message_interval,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_request_capabilities,
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm_disarm,
        mavlink.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        mavlink.MAV_CMD_NAV_LAND: _cmd_land,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        mavlink.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        mavlink.MAV_CMD_DO_REPOSITION: _cmd_reposition,
        mavlink.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
        mavlink.MAV_CMD_MISSION_START: _cmd_mission_start,
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: _cmd_set_mission_current,
    }
    GIMBAL_DEVICE_COMMANDS: dict[int, Handler] = {
        mavlink.MAV_CMD_REQUEST_MESSAGE: _gimbal_device_request_message,
    }
