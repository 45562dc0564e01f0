"""The simulated vehicle's home and angles: quaternions, wrapped degrees (positions: fusion.geodesy)."""
from __future__ import annotations

import math

from fusion.types import GeoPoint

# The scenario origin: PX4's default SITL home (Zurich). The one place this constant lives.
DEFAULT_HOME = GeoPoint(47.3977, 8.5456, 488.0)


def wrap180(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def euler_to_q(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def q_to_euler(q) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
