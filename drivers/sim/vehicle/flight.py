"""The flight model: kinematic flight per PX4 mode (climb, cruise, hold, land, RTL, mission), wind and
how position hold meets it, the battery, the true pose the world renderer draws."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from drivers.sim import fence as sim_fence
from drivers.sim import manual as sim_manual
from drivers.sim.vehicle.frames import DEFAULT_HOME, wrap180
from drivers.sim.vehicle.px4 import MAIN_AUTO, MODE_NAMES, SUB_LAND, SUB_LOITER, SUB_MISSION, SUB_RTL, SYSTEM_ID, mavlink
from fusion.geodesy import enu_to_geo, geo_to_enu
from fusion.types import CameraIntrinsics, CameraPose, GeoPoint


@dataclass(frozen=True, slots=True)
class Wind:
    """Wind over the field: a steady part (`speed_m_s` from `from_deg`, clockwise from north, the way
    weather reports give it) plus gusts, a Gauss-Markov process per horizontal axis with standard
    deviation `gust_m_s` and time scale `gust_s`, repeatable for a seed."""

    speed_m_s: float = 0.0
    from_deg: float = 0.0
    gust_m_s: float = 0.0
    gust_s: float = 4.0
    seed: int = 0

    @property
    def calm(self) -> bool:
        return self.speed_m_s == 0.0 and self.gust_m_s == 0.0

    @classmethod
    def from_settings(cls, settings, *, seed: int = 0) -> "Wind":
        """From `[vehicle]` wind_* settings (a scenario's `wind` pairs or a dict)."""
        d = dict(settings)
        return cls(float(d.get("wind_speed_m_s", 0.0)), float(d.get("wind_from_deg", 0.0)),
                   float(d.get("wind_gust_m_s", 0.0)), float(d.get("wind_gust_s", 4.0)), seed)

    def steady_en(self) -> tuple[float, float]:
        """The steady air velocity (east, north), m/s: blowing towards from_deg + 180."""
        a = math.radians(self.from_deg)
        return -self.speed_m_s * math.sin(a), -self.speed_m_s * math.cos(a)


# How a multicopter meets the wind (PX4-like position hold): its velocity controller's integrator
# learns the wind within WIND_LEARN_S; until it has, the unlearnt part carries the vehicle along, and
# the position loop brings it back. It leans into the wind it holds against (LEAN_DEG_PER_M_S).
WIND_LEARN_S = 2.0
LEAN_DEG_PER_M_S = 2.0


@dataclass(frozen=True, slots=True)
class SimPose:
    """The vehicle's true pose: local ENU metres from home, body angles, gimbal angles (vehicle frame)."""

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    yaw_deg: float  # clockwise from north
    pitch_deg: float
    roll_deg: float
    gimbal_pitch_deg: float  # negative down, -90 = nadir
    gimbal_yaw_deg: float  # relative to the vehicle's heading
    origin: GeoPoint = DEFAULT_HOME

    @property
    def camera_yaw_deg(self) -> float:
        return (self.yaw_deg + self.gimbal_yaw_deg) % 360.0

    def camera_pose(self, intrinsics: CameraIntrinsics | None = None, *, t_s: float | None = None) -> CameraPose:
        """The camera's pose for the world renderer. The gimbal holds roll and pitch in the earth frame
        (ROLL_LOCK | PITCH_LOCK) and follows the vehicle's yaw, so the camera looks along vehicle yaw +
        gimbal yaw, at the gimbal's pitch, level."""
        return CameraPose(self.t_s if t_s is None else t_s, self.east_m, self.north_m, self.up_m,
                          self.camera_yaw_deg, self.gimbal_pitch_deg, 0.0, intrinsics, self.origin)


class FlightModel:
    """State: position `e n u` (m from home, ENU) and velocity `ve vn vu`, body angles `yaw pitch roll`
    (deg), `armed`, the PX4 mode (`main_mode`, `sub_mode`), `landed`, the position `target` and
    `target_yaw`, the commanded `speed_m_s`, `battery_pct`, the wind's state."""

    def _reset_flight(self) -> None:
        self.e = self.n = self.u = 0.0
        self.ve = self.vn = self.vu = 0.0
        self.yaw = 0.0  # deg, clockwise from north
        self.roll = self.pitch = 0.0
        self.armed = False
        self.main_mode, self.sub_mode = MAIN_AUTO, SUB_LOITER
        self.landed = True
        self.target: tuple[float, float, float] | None = None  # e, n, u
        self.target_yaw: float | None = None  # heading to turn to once at the target (DO_REPOSITION)
        self.speed_m_s: float | None = None
        self.battery_pct = 100.0
        self.armed_at = 0.0
        self.landed_at = 0.0
        self.was_in_air = False
        self._low_battery_warned = False
        # wind: the gusts' state, the controller's learnt wind, the air velocity now (east, north)
        self._gust = np.zeros(2)
        self._wind_rng = np.random.default_rng([self.wind.seed, 17])
        self.wind_learnt = np.zeros(2)
        self.wind_now = np.array(self.wind.steady_en())
        self.sticks = sim_manual.Sticks()  # MANUAL_CONTROL, flown in the manual modes
        self.fence = sim_fence.FenceStore()  # geofence and rally points, enforced every step
        self._rtl_dest: tuple[float, float] | None = None  # where the return under way goes (e, n)

    @property
    def flight_mode(self) -> str:
        return MODE_NAMES.get((self.main_mode, self.sub_mode if self.main_mode == MAIN_AUTO else 0), "UNKNOWN")

    def position(self) -> GeoPoint:
        return enu_to_geo(self.home, self.e, self.n, self.u)

    def battery_remaining_pct(self) -> float:
        return self.faults.battery_pct if self.faults.battery_pct is not None else self.battery_pct

    def _set_mode(self, main: int, sub: int = 0) -> None:
        if (main, sub) != (self.main_mode, self.sub_mode):
            self._next["hb"] = 0.0  # PX4 publishes a mode change at once, not on the next 1 Hz beat
            self._rtl_dest = None  # a new return chooses its destination again
        self.main_mode, self.sub_mode = main, sub
        if (main, sub) != (MAIN_AUTO, SUB_MISSION) and self.mission_state == mavlink.MISSION_STATE_ACTIVE:
            self.mission_state = mavlink.MISSION_STATE_PAUSED

    def rtl_destination(self) -> tuple[float, float]:
        """Where the return under way lands (e, n from home), chosen when it starts (RTL_TYPE)."""
        if self._rtl_dest is None:
            rally = self.fence.rally_en(lambda la, lo: geo_to_enu(self.home, la, lo))
            name, self._rtl_dest = sim_fence.rtl_destination(self.e, self.n, rally, int(self.params["RTL_TYPE"][0]))
            self._statustext(f"RTL: return to {name}")
        return self._rtl_dest

    def _rtl_phase(self) -> str:
        de, dn = self.rtl_destination()
        return "cruise" if math.hypot(self.e - de, self.n - dn) > 1.0 else "land"

    def _return_step(self, dt: float) -> None:
        """RTL: up to RTL_RETURN_ALT (or stay higher), straight to the destination, land there."""
        if self._rtl_phase() == "cruise":
            alt = max(self.u, self.params["RTL_RETURN_ALT"][0])
            if self.u < alt - 0.5:
                self._fly_towards(dt, self.e, self.n, alt)
            else:
                self._fly_towards(dt, *self.rtl_destination(), alt)
        else:
            self._descend(dt)

    def _cruise(self) -> float:
        return self.speed_m_s or self.params["MPC_XY_CRUISE"][0]

    def _fly_towards(self, dt: float, e: float, n: float, u: float) -> bool:
        """Move at most one step towards (e, n, u); True when there (within the acceptance radius)."""
        de, dn, du = e - self.e, n - self.n, u - self.u
        dist_h = math.hypot(de, dn)
        v_h = min(self._cruise(), dist_h / max(dt, 1e-3), dist_h * 2.0 + 0.3)
        self.ve, self.vn = (de / dist_h * v_h, dn / dist_h * v_h) if dist_h > 1e-3 else (0.0, 0.0)
        up_max, down_max = self.params["MPC_Z_VEL_MAX_UP"][0], self.params["MPC_Z_VEL_MAX_DN"][0]
        self.vu = max(-down_max, min(up_max, du * 2.5, du / max(dt, 1e-3))) if abs(du) > 0.01 else 0.0
        if dist_h > 2.0:
            self._yaw_towards(dt, math.degrees(math.atan2(de, dn)))
        acc = self.params["NAV_ACC_RAD"][0]
        return dist_h < acc and abs(du) < 0.5

    def _yaw_towards(self, dt: float, yaw: float) -> None:
        err = wrap180(yaw - self.yaw)
        step = self.params["MPC_YAWRAUTO_MAX"][0] * dt
        self.yaw = (self.yaw + max(-step, min(step, err))) % 360.0

    def _descend(self, dt: float) -> None:
        self.ve = self.vn = 0.0
        self.vu = -self.params["MPC_LAND_SPEED"][0]
        if self.u < 2.0:
            self.vu = -max(0.8, self.u)

    def _step(self, dt: float) -> None:
        now = time.monotonic()
        mode = self.flight_mode
        if not self.armed:
            self.ve = self.vn = self.vu = 0.0
        elif self.faults.gps_lost and not self.landed and mode not in ("LAND",):
            # No position estimate: PX4 falls back to altitude control and descends (failsafe land).
            if mode != "LAND":
                self._set_mode(MAIN_AUTO, SUB_LAND)
                self._statustext("Failsafe: no GPS, landing", mavlink.MAV_SEVERITY_CRITICAL)
            self._descend(dt)
        elif mode == "TAKEOFF":
            alt = self.target[2] if self.target else self.params["MIS_TAKEOFF_ALT"][0]
            if self._fly_towards(dt, self.e, self.n, alt):
                self._set_mode(MAIN_AUTO, SUB_LOITER)
                self.target = (self.e, self.n, alt)
        elif mode == "HOLD":
            if self.landed:
                self.ve = self.vn = self.vu = 0.0
            else:
                if self.target is None:
                    self.target = (self.e, self.n, self.u)
                if self._fly_towards(dt, *self.target) and self.target_yaw is not None:
                    self._yaw_towards(dt, self.target_yaw)
        elif mode == "LAND":
            if self.landed:
                self.ve = self.vn = self.vu = 0.0
            else:
                self._descend(dt)
        elif mode == "RTL":
            if self.landed:
                self.ve = self.vn = self.vu = 0.0
            else:
                self._return_step(dt)
        elif mode == "MISSION":
            self._mission_step(dt, now)
        elif mode in sim_manual.MANUAL_MODES:
            sim_manual.fly(self, dt)
        else:
            self.ve = self.vn = self.vu = 0.0
        drift = self._wind_step(dt)
        # integrate
        self.e += self.ve * dt
        self.n += self.vn * dt
        self.u += self.vu * dt
        if self.armed and self.vu > 0.05 and self.landed:
            self.landed = False
            self.was_in_air = True
            self._next["slow"] = 0.0
        if self.u <= 0.0:
            self.u = 0.0
            if not self.landed and self.vu <= 0:
                self.landed = True
                self.landed_at = now
                self.vu = 0.0
                self._next["slow"] = 0.0
                self._statustext("Landing detected")
        # cosmetic attitude from the velocity through the air the vehicle holds (leaning into the wind)
        ae, an = self.ve - drift[0] - self.wind_learnt[0], self.vn - drift[1] - self.wind_learnt[1]
        fwd = an * math.cos(math.radians(self.yaw)) + ae * math.sin(math.radians(self.yaw))
        side = -an * math.sin(math.radians(self.yaw)) + ae * math.cos(math.radians(self.yaw))
        self.pitch, self.roll = -LEAN_DEG_PER_M_S * fwd, LEAN_DEG_PER_M_S * side
        # auto-disarm after landing (COM_DISARM_LAND) and 10 s after an arm without takeoff
        if self.armed and self.landed:
            if self.was_in_air and now - self.landed_at > self.params["COM_DISARM_LAND"][0]:
                self._disarm("landed")
            elif not self.was_in_air and now - self.armed_at > 10.0 and mode not in ("TAKEOFF", "MISSION"):
                self._disarm("no takeoff")
        self._battery_step(dt)
        # gimbal: the manager turns the setpoint (or the ROI) into device angles; the device slews
        self._gimbal_step(dt)
        self._fence_step()
        self._camera_step()

    def _on_manual_control(self, m) -> None:
        if m.target in (0, SYSTEM_ID):
            self.sticks.update(m)

    def _fence_step(self) -> None:
        if not self.armed or self.landed:
            self.fence.breached = None
            return
        why = self.fence.check(self.e, self.n, self.u, lambda la, lo: geo_to_enu(self.home, la, lo),
                               self.params["GF_MAX_HOR_DIST"][0], self.params["GF_MAX_VER_DIST"][0])
        if why is None:
            return
        action = sim_fence.GF_ACTIONS.get(int(self.params["GF_ACTION"][0]), "hold")
        self._statustext(f"Geofence breached: {why}; action {action}"[:50], mavlink.MAV_SEVERITY_CRITICAL)
        if action == "hold":
            self.target, self.target_yaw = (self.e, self.n, self.u), None
            self._set_mode(MAIN_AUTO, SUB_LOITER)
        elif action == "return":
            self._set_mode(MAIN_AUTO, SUB_RTL)
        elif action in ("land", "terminate"):
            self._set_mode(MAIN_AUTO, SUB_LAND)

    def _battery_step(self, dt: float) -> None:
        if self.armed:
            self.battery_pct = max(0.0, self.battery_pct - self.battery_drain_pct_s * dt * (1.5 if not self.landed else 0.3))
        if self.battery_remaining_pct() < self.params["BAT_LOW_THR"][0] * 100 and not self._low_battery_warned:
            self._low_battery_warned = True
            self._statustext("Low battery level", mavlink.MAV_SEVERITY_WARNING)

    def _wind_step(self, dt: float) -> np.ndarray:
        """Advance the wind; in the air, add the part the controller has not learnt yet to the ground
        velocity (the drift). Returns that drift (east, north)."""
        w = self.wind
        if w.calm:
            return np.zeros(2)
        if w.gust_m_s > 0:
            a = math.exp(-dt / w.gust_s)
            self._gust = self._gust * a + math.sqrt(1 - a * a) * w.gust_m_s * self._wind_rng.standard_normal(2)
        self.wind_now = np.array(w.steady_en()) + self._gust
        if not self.armed or self.landed:
            self.wind_learnt = np.zeros(2)  # on the ground the integrator starts again
            return np.zeros(2)
        self.wind_learnt = self.wind_learnt + (self.wind_now - self.wind_learnt) * (1 - math.exp(-dt / WIND_LEARN_S))
        drift = self.wind_now - self.wind_learnt
        self.ve += float(drift[0])
        self.vn += float(drift[1])
        return drift

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._next["hb"] = 0.0
        self.target = None
        self.was_in_air = False
        self._statustext(f"Disarmed by {why}")
        if self.flight_mode in ("LAND", "RTL", "TAKEOFF"):
            self._set_mode(MAIN_AUTO, SUB_LOITER)
