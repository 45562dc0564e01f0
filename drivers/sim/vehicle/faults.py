"""What can be made to go wrong with the simulated vehicle, and the command names faults are given by."""
from __future__ import annotations

from dataclasses import dataclass, field

from drivers.sim.vehicle.px4 import mavlink

# Commands by the names the CLI accepts for faults (`--fault deny=takeoff`).
COMMAND_NAMES: dict[str, int] = {
    "arm": mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    "takeoff": mavlink.MAV_CMD_NAV_TAKEOFF,
    "land": mavlink.MAV_CMD_NAV_LAND,
    "mode": mavlink.MAV_CMD_DO_SET_MODE,  # also RTL, hold and mission start (PX4 mode switches)
    "goto": mavlink.MAV_CMD_DO_REPOSITION,
    "gimbal": mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    "gimbal-configure": mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    "roi": mavlink.MAV_CMD_DO_SET_ROI_LOCATION,
    "photo": mavlink.MAV_CMD_IMAGE_START_CAPTURE,
    "video-start": mavlink.MAV_CMD_VIDEO_START_CAPTURE,
    "video-stop": mavlink.MAV_CMD_VIDEO_STOP_CAPTURE,
    "mission-start": mavlink.MAV_CMD_MISSION_START,
}


def command_id(name: str) -> int:
    """A command by CLI name (`takeoff`) or number (`22`); ValueError listing the names otherwise."""
    if name.isdigit():
        return int(name)
    try:
        return COMMAND_NAMES[name]
    except KeyError:
        raise ValueError(f"unknown command '{name}' (known: {', '.join(COMMAND_NAMES)} or a number)") from None


@dataclass
class Faults:
    """What is wrong with the vehicle right now. Mutate from any thread; the sim reads it each tick."""

    deny: set[int] = field(default_factory=set)  # commands answered MAV_RESULT_DENIED
    drop_acks: set[int] = field(default_factory=set)  # commands whose acks are never sent
    drop_all_acks: bool = False
    silent_until_s: float = 0.0  # monotonic time until which nothing is sent or heard (link loss)
    heartbeats_until_s: float = 0.0  # monotonic time until which the autopilot sends no heartbeat
    gps_lost: bool = False
    battery_pct: float | None = None  # forced state of charge (low battery)
    photos_fail: bool = False  # the camera accepts IMAGE_START_CAPTURE but the capture fails (a full card)
