"""Who the simulated vehicle is on the wire: MAVLink ids of its three components and PX4's flight modes."""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

SYSTEM_ID = 1
AUTOPILOT_COMP = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
GIMBAL_COMP = mavlink.MAV_COMP_ID_GIMBAL  # 154
CAMERA_COMP = mavlink.MAV_COMP_ID_CAMERA  # 100

# PX4 custom modes: custom_mode = main << 16 | sub << 24
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO = 1, 2, 3, 4
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6
MODE_NAMES = {
    (MAIN_MANUAL, 0): "MANUAL", (MAIN_ALTCTL, 0): "ALTCTL", (MAIN_POSCTL, 0): "POSCTL",
    (MAIN_AUTO, SUB_READY): "READY", (MAIN_AUTO, SUB_TAKEOFF): "TAKEOFF", (MAIN_AUTO, SUB_LOITER): "HOLD",
    (MAIN_AUTO, SUB_MISSION): "MISSION", (MAIN_AUTO, SUB_RTL): "RTL", (MAIN_AUTO, SUB_LAND): "LAND",
}


class Component:
    """One MAVLink component: its own encoder and sequence numbers."""

    def __init__(self, comp_id: int) -> None:
        self.id = comp_id
        self.mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=comp_id)


def param_int(x: float) -> int:
    """A command parameter as an integer; NaN ("not given") is 0."""
    return int(x) if x == x else 0
