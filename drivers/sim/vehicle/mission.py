"""Missions: the item-by-item upload and download protocol (MISSION_COUNT, MISSION_REQUEST_INT,
MISSION_ITEM_INT, MISSION_ACK), and flying a mission item by item (MISSION_CURRENT with mission_state,
MISSION_ITEM_REACHED)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from fusion.geodesy import geo_to_enu
from drivers.sim import fence as sim_fence
from drivers.sim.vehicle.px4 import MAIN_AUTO, SUB_LOITER, mavlink


@dataclass
class MissionItem:
    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float
    autocontinue: int = 1


class MissionProtocol:
    """State: `mission` (the items), `mission_current`, `mission_reached`, `mission_state`, `hold_until`
    (monotonic s a loiter item waits until) and the upload in progress."""

    def _reset_mission(self) -> None:
        self.mission: list[MissionItem] = []
        self.mission_current = 0
        self.mission_reached = -1
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self.hold_until = 0.0
        self._upload: dict | None = None

    def _mission_ack(self, src: tuple[int, int], result: int, mtype: int) -> None:
        self._send(self._ap, self._ap.mav.mission_ack_encode(*src, result, mtype))

    # ---- upload: MISSION_COUNT -> we request each item -> MISSION_ACK

    def _on_mission_count(self, m) -> None:
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mtype not in (0, sim_fence.MISSION_TYPE_FENCE, sim_fence.MISSION_TYPE_RALLY) or m.count == 0:
            if mtype in self.fence.items:
                self.fence.items[mtype] = []
            if mtype == mavlink.MAV_MISSION_TYPE_MISSION:
                self.mission, self.mission_current, self.mission_state = [], 0, mavlink.MISSION_STATE_NO_MISSION
            self._mission_ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        self._upload = {"count": m.count, "items": {}, "src": src, "mtype": mtype}
        self._send(self._ap, self._ap.mav.mission_request_int_encode(*src, 0, mtype))

    def _on_mission_item(self, m) -> None:
        up = self._upload
        if up is None:
            return
        legacy = m.get_type() == "MISSION_ITEM"
        x, y = (int(m.x * 1e7), int(m.y * 1e7)) if legacy else (m.x, m.y)
        up["items"][m.seq] = MissionItem(m.seq, m.frame, m.command, (m.param1, m.param2, m.param3, m.param4),
                                         x, y, m.z, m.autocontinue)
        nxt = m.seq + 1
        if nxt < up["count"]:
            self._send(self._ap, self._ap.mav.mission_request_int_encode(*up["src"], nxt, up["mtype"]))
            return
        if len(up["items"]) != up["count"]:
            missing = min(set(range(up["count"])) - set(up["items"]))
            self._send(self._ap, self._ap.mav.mission_request_int_encode(*up["src"], missing, up["mtype"]))
            return
        if up["mtype"] in self.fence.items:  # a geofence or rally points: stored, enforced by the flight model
            self.fence.items[up["mtype"]] = [up["items"][i] for i in range(up["count"])]
            self.fence.breached = None
            self._upload = None
            self._mission_ack(up["src"], mavlink.MAV_MISSION_ACCEPTED, up["mtype"])
            return
        self.mission = [up["items"][i] for i in range(up["count"])]
        self.mission_current, self.mission_reached = 0, -1
        self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self._upload = None
        self._mission_ack(up["src"], mavlink.MAV_MISSION_ACCEPTED, up["mtype"])
        self._next["slow"] = 0.0

    # ---- download: MISSION_REQUEST_LIST -> MISSION_COUNT, then item by item as asked

    def _on_mission_request_list(self, m) -> None:
        mtype = getattr(m, "mission_type", 0)
        n = len(self.mission) if mtype == mavlink.MAV_MISSION_TYPE_MISSION else len(self.fence.items.get(mtype, []))
        self._send(self._ap, self._ap.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), n, mtype))

    def _on_mission_request(self, m) -> None:
        mtype = getattr(m, "mission_type", 0)
        items = self.fence.items.get(mtype, self.mission) if mtype else self.mission
        if not 0 <= m.seq < len(items):
            self._mission_ack((m.get_srcSystem(), m.get_srcComponent()), mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[m.seq]
        self._send(self._ap, self._ap.mav.mission_item_int_encode(
            m.get_srcSystem(), m.get_srcComponent(), it.seq, it.frame, it.command,
            1 if it.seq == self.mission_current else 0, it.autocontinue, *it.params, it.x, it.y, it.z,
            getattr(m, "mission_type", 0)))

    def _on_mission_clear_all(self, m) -> None:
        ctype = getattr(m, "mission_type", 0)
        if ctype in (0, mavlink.MAV_MISSION_TYPE_ALL):
            self.mission, self.mission_current, self.mission_reached = [], 0, -1
            self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        for t in self.fence.items:
            if ctype in (t, mavlink.MAV_MISSION_TYPE_ALL):
                self.fence.items[t] = []
        self._mission_ack((m.get_srcSystem(), m.get_srcComponent()), mavlink.MAV_MISSION_ACCEPTED,
                          getattr(m, "mission_type", 0))

    def _on_mission_set_current(self, m) -> None:
        if 0 <= m.seq < len(self.mission):
            self.mission_current = m.seq
            self._next["slow"] = 0.0

    MISSION_MESSAGES = {
        "MISSION_COUNT": _on_mission_count,
        "MISSION_ITEM_INT": _on_mission_item,
        "MISSION_ITEM": _on_mission_item,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "MISSION_REQUEST_INT": _on_mission_request,
        "MISSION_REQUEST": _on_mission_request,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "MISSION_SET_CURRENT": _on_mission_set_current,
    }

    # ---- flying it

    def _item_target(self, it: MissionItem) -> tuple[float, float, float]:
        if it.x == 0 and it.y == 0:
            e, n = self.e, self.n
        else:
            e, n = geo_to_enu(self.home, it.x / 1e7, it.y / 1e7)
        if it.frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            u = it.z - self.home.absolute_altitude_m
        else:
            u = it.z
        if math.isnan(u):
            u = self.u
        return e, n, u

    def _mission_reached(self, now: float) -> None:
        seq = self.mission_current
        self._rtl_dest = None
        self.mission_reached = seq
        self._send(self._ap, self._ap.mav.mission_item_reached_encode(seq))
        self.hold_until = 0.0
        if seq + 1 >= len(self.mission):
            self.mission_state = mavlink.MISSION_STATE_COMPLETE
            self._statustext("Mission finished")
            if not self.landed:
                self.target = (self.e, self.n, self.u)
                self._set_mode(MAIN_AUTO, SUB_LOITER)
        else:
            self.mission_current = seq + 1
        self._next["slow"] = 0.0  # MISSION_CURRENT at once

    def _mission_step(self, dt: float, now: float) -> None:
        if not self.mission or self.mission_state == mavlink.MISSION_STATE_COMPLETE:
            self.ve = self.vn = self.vu = 0.0
            return
        self.mission_state = mavlink.MISSION_STATE_ACTIVE
        it = self.mission[self.mission_current]
        c = it.command
        if c == mavlink.MAV_CMD_NAV_TAKEOFF:
            e, n, u = self._item_target(it)
            if self._fly_towards(dt, self.e, self.n, u):
                self._mission_reached(now)
        elif c in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_LOITER_UNLIM):
            e, n, u = self._item_target(it)
            if self.landed and self.u < 0.5:
                self._fly_towards(dt, self.e, self.n, u)  # implicit takeoff
                return
            if self._fly_towards(dt, e, n, u):
                wait = it.params[0] if c != mavlink.MAV_CMD_NAV_LOITER_UNLIM else float("inf")
                if self.hold_until == 0.0:
                    self.hold_until = now + (wait if wait == wait else 0.0)
                if now >= self.hold_until:
                    self._mission_reached(now)
        elif c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if self.landed:
                self._mission_reached(now)
            else:
                self._return_step(dt)
        elif c == mavlink.MAV_CMD_NAV_LAND:
            e, n, _ = self._item_target(it)
            if self.landed:
                self._mission_reached(now)
            elif math.hypot(e - self.e, n - self.n) > 1.0:
                self._fly_towards(dt, e, n, self.u)
            else:
                self._descend(dt)
        else:
            self._do_item(it)
            self._mission_reached(now)

    def _do_item(self, it: MissionItem) -> None:
        """A mission's DO item, done as its command equivalent would be."""
        c, p = it.command, it.params
        if c == mavlink.MAV_CMD_DO_CHANGE_SPEED and p[1] > 0:
            self.speed_m_s = p[1]
        elif c == mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            self._gimbal_setpoint(p[0], p[1], 0)  # an item has no flags field: its param 5 is x
        elif c == mavlink.MAV_CMD_DO_MOUNT_CONTROL:
            self._gimbal_setpoint(p[0], p[2], 0)
        elif c == mavlink.MAV_CMD_DO_SET_ROI_LOCATION:
            self.roi = self._item_target(it)
        elif c == mavlink.MAV_CMD_DO_SET_ROI_NONE:
            self.roi = None
        elif c == mavlink.MAV_CMD_IMAGE_START_CAPTURE:
            self._take_photo()
