"""Flight-mode names a pilot knows, per autopilot family, and the DO_SET_MODE that selects each.

PX4 packs its mode into `custom_mode` as main mode << 16 | sub mode << 24 (its `px4_custom_mode.h`);
ArduCopter numbers its modes (its `mode.h`, `Mode::Number`). Either way MAV_CMD_DO_SET_MODE carries
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in param1 and the custom mode in param2 (and PX4's sub mode in
param3). The family comes from the autopilot's heartbeat (`MAV_AUTOPILOT`).
"""
from __future__ import annotations

from typing import Literal

Family = Literal["px4", "ardupilot"]
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 3, 12
MAV_CMD_DO_SET_MODE = 176
_CUSTOM_MODE_ENABLED = 1

# name -> (main, sub). The names are QGroundControl's PX4 words where MAVSDK's telemetry reports the
# same mode under another (MAVSDK says RTL for Return, HOLD for Hold; ours follow MAVSDK's).
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "ORBIT": (3, 1),
    "TAKEOFF": (4, 2), "HOLD": (4, 3), "MISSION": (4, 4), "RTL": (4, 5), "LAND": (4, 6),
    "FOLLOW_ME": (4, 8), "PRECLAND": (4, 9),
    "ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0),
}
ARDUCOPTER_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15, "POSHOLD": 16,
    "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20, "SMART_RTL": 21, "FLOWHOLD": 22,
    "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25, "AUTOROTATE": 26, "AUTO_RTL": 27,
}


def family_of(autopilot: int | None) -> Family:
    """The family a heartbeat's MAV_AUTOPILOT names; anything but ArduPilot is taken for PX4 (MAVSDK's
    own default), so a vehicle not heard from yet gets PX4's list."""
    return "ardupilot" if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA else "px4"


def mode_names(family: Family) -> list[str]:
    return list(ARDUCOPTER_MODES if family == "ardupilot" else PX4_MODES)


def set_mode_params(family: Family, name: str) -> tuple[float, float, float]:
    """param1..3 of the DO_SET_MODE for mode `name`; ValueError naming the family's modes otherwise."""
    key = str(name).strip().upper()
    if family == "ardupilot":
        if key in ARDUCOPTER_MODES:
            return float(_CUSTOM_MODE_ENABLED), float(ARDUCOPTER_MODES[key]), 0.0
    elif key in PX4_MODES:
        main, sub = PX4_MODES[key]
        return float(_CUSTOM_MODE_ENABLED), float(main), float(sub)
    label = "ArduPilot" if family == "ardupilot" else "PX4"
    raise ValueError(f"unknown {label} flight mode '{name}' (known: {', '.join(mode_names(family))})")
