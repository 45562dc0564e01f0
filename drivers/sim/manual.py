"""The simulated vehicle's sticks: MANUAL_CONTROL as PX4 flies it in its manual modes.

In POSCTL the sticks command velocities: x forward and y right (±1000 → ±`MPC_VEL_MANUAL` m/s,
relative to the heading), z throttle (0..1000, 500 holds the altitude; above climbs at up to
`MPC_Z_VEL_MAX_UP`, below descends at up to `MPC_Z_VEL_MAX_DN`), r yaw rate (±1000 →
±`MPC_MAN_Y_MAX` °/s). Centred sticks hold position (PX4's position lock). ALTCTL and MANUAL are
flown the same way here (the sim has no attitude dynamics). When no MANUAL_CONTROL has come for
`COM_RC_LOSS_T` seconds the sticks count as centred: the vehicle holds where it is, which is also what
the station's dead-man rule relies on.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

MANUAL_MODES = frozenset({"POSCTL", "ALTCTL", "MANUAL"})


@dataclass
class Sticks:
    x: float = 0.0  # -1..1
    y: float = 0.0
    z: float = 0.5  # 0..1
    r: float = 0.0
    at_s: float = 0.0  # monotonic time of the last MANUAL_CONTROL
    count: int = 0
    # the last arrivals (monotonic s): the rate a ground station sends at, for tests and benchmarks
    arrivals: deque = field(default_factory=lambda: deque(maxlen=256))

    def update(self, m) -> None:
        self.x, self.y = max(-1.0, min(1.0, m.x / 1000.0)), max(-1.0, min(1.0, m.y / 1000.0))
        self.z, self.r = max(0.0, min(1.0, m.z / 1000.0)), max(-1.0, min(1.0, m.r / 1000.0))
        self.at_s = time.monotonic()
        self.arrivals.append(self.at_s)
        self.count += 1

    def fresh(self, loss_s: float) -> bool:
        return time.monotonic() - self.at_s < loss_s


def fly(v, dt: float) -> None:
    """One step of manual flight for SimVehicle `v` (sets its velocities and yaw)."""
    s: Sticks = v.sticks
    p = v.params
    if not s.fresh(p["COM_RC_LOSS_T"][0]):
        x = y = r = 0.0
        z = 0.5
    else:
        x, y, z, r = s.x, s.y, s.z, s.r
    if v.landed and z <= 0.5:
        v.ve = v.vn = v.vu = 0.0
        return
    vmax = p["MPC_VEL_MANUAL"][0]
    yaw = math.radians(v.yaw)
    fwd, right = x * vmax, y * vmax
    v.ve = fwd * math.sin(yaw) + right * math.cos(yaw)
    v.vn = fwd * math.cos(yaw) - right * math.sin(yaw)
    dz = (z - 0.5) * 2.0
    v.vu = dz * (p["MPC_Z_VEL_MAX_UP"][0] if dz > 0 else p["MPC_Z_VEL_MAX_DN"][0])
    v.yaw = (v.yaw + r * p["MPC_MAN_Y_MAX"][0] * dt) % 360.0
