"""The autopilot's parameters and the MAVLink parameter protocol (PARAM_REQUEST_LIST/READ, PARAM_SET)."""
from __future__ import annotations

import struct

from drivers.sim.vehicle.px4 import AUTOPILOT_COMP, mavlink

DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    # name: (value, MAV_PARAM_TYPE). PX4 names and units; defaults chosen so a demo flight is short.
    "MIS_TAKEOFF_ALT": (10.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "RTL_RETURN_ALT": (20.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "RTL_DESCEND_ALT": (10.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "RTL_TYPE": (0.0, mavlink.MAV_PARAM_TYPE_INT32),  # drivers/sim/fence.py RTL_TYPES; 0 = closest of home/rally
    "MPC_XY_CRUISE": (8.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_UP": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_DN": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_LAND_SPEED": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_YAWRAUTO_MAX": (90.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "NAV_ACC_RAD": (1.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "COM_DISARM_LAND": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "BAT_LOW_THR": (0.15, mavlink.MAV_PARAM_TYPE_REAL32),
    "BAT_CRIT_THR": (0.07, mavlink.MAV_PARAM_TYPE_REAL32),
    "MNT_RATE_PITCH": (60.0, mavlink.MAV_PARAM_TYPE_REAL32),  # gimbal slew, deg/s
    "MNT_RATE_YAW": (60.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "COM_RC_IN_MODE": (4.0, mavlink.MAV_PARAM_TYPE_INT32),  # 4 = no RC needed
    "COM_RC_LOSS_T": (0.5, mavlink.MAV_PARAM_TYPE_REAL32),  # sticks older than this count as centred
    "MPC_VEL_MANUAL": (10.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_MAN_Y_MAX": (150.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "GF_ACTION": (2.0, mavlink.MAV_PARAM_TYPE_INT32),  # drivers/sim/fence.py GF_ACTIONS; 2 = Hold
    "GF_MAX_HOR_DIST": (0.0, mavlink.MAV_PARAM_TYPE_REAL32),  # 0 = no limit
    "GF_MAX_VER_DIST": (0.0, mavlink.MAV_PARAM_TYPE_REAL32),
}


def check_overrides(params: dict[str, float] | None) -> dict[str, float]:
    unknown = set(params or ()) - set(DEFAULT_PARAMS)
    if unknown:
        raise ValueError(f"unknown sim parameters {sorted(unknown)} (known: {', '.join(DEFAULT_PARAMS)})")
    return dict(params or {})


def _int_to_bytewise(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


def _bytewise_to_int(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


class ParameterProtocol:
    """`params` (name -> [value, MAV_PARAM_TYPE], in PX4's order) and the messages that read and set them.
    Integer parameters travel byte-wise in the float field (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""

    def _default_params(self) -> dict[str, list]:
        return {k: [float(self._param_overrides.get(k, v)), t] for k, (v, t) in DEFAULT_PARAMS.items()}

    def _param_value(self, name: str, index: int) -> None:
        value, ptype = self.params[name]
        wire = value if ptype == mavlink.MAV_PARAM_TYPE_REAL32 else _int_to_bytewise(int(value))
        self._send(self._ap, self._ap.mav.param_value_encode(name.encode(), wire, ptype, len(self.params), index))

    def _on_param_request_list(self, m) -> None:
        if m.target_component in (0, AUTOPILOT_COMP):
            for i, name in enumerate(self.params):
                self._param_value(name, i)

    def _on_param_request_read(self, m) -> None:
        if m.target_component in (0, AUTOPILOT_COMP):
            names = list(self.params)
            name = m.param_id if m.param_index < 0 else (names[m.param_index] if m.param_index < len(names) else None)
            if name in self.params:
                self._param_value(name, names.index(name))

    def _on_param_set(self, m) -> None:
        if m.target_component in (0, AUTOPILOT_COMP) and m.param_id in self.params:
            self.params[m.param_id][0] = float(m.param_value) if self.params[m.param_id][1] == mavlink.MAV_PARAM_TYPE_REAL32 \
                else float(_bytewise_to_int(m.param_value))
            self._param_value(m.param_id, list(self.params).index(m.param_id))

    PARAM_MESSAGES = {
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
    }
