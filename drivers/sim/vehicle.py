"""A simulated PX4-flavour multicopter speaking real MAVLink 2 over UDP (pymavlink).

No SITL can be installed here, so this is the vehicle MAVSDK drives in the demo and the tests. It is
three MAVLink components of system 1, each with its own heartbeat and sequence numbers:

- the autopilot (component 1): PX4 custom modes, telemetry, parameters, command acks, the mission
  protocol (MISSION_CURRENT with mission_state, MISSION_ITEM_REACHED), kinematic flight (climb,
  cruise, land, RTL), battery drain, GPS, and the gimbal *manager* (Gimbal protocol v2);
- the gimbal device (component 154): slews towards the manager's setpoint at a finite rate and
  streams GIMBAL_DEVICE_ATTITUDE_STATUS;
- the camera (component 100): CAMERA_INFORMATION (empty definition URI), photos, video capture,
  VIDEO_STREAM_INFORMATION.

Faults are injected through `SimVehicle.faults` (or the helpers `deny`, `drop_acks`, `silence`,
`lose_gps`, `set_battery`), from tests or from `gcs sim --fault ...`.

Everything runs in one thread (`start()`/`stop()`); `true_pose()` gives the ground truth the world
renderer needs (thread-safe snapshot).
"""
from __future__ import annotations

import logging
import math
import os
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from urllib.parse import urlsplit

import numpy as np

from drivers.sim import fence as sim_fence
from drivers.sim import manual as sim_manual
from fusion.types import CameraIntrinsics, CameraPose, GeoPoint

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

log = logging.getLogger("drivers.sim.vehicle")

# The scenario origin: PX4's default SITL home (Zurich). The one place this constant lives.
DEFAULT_HOME = GeoPoint(47.3977, 8.5456, 488.0)
EARTH_RADIUS_M = 6378137.0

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


def enu_to_geo(home: GeoPoint, east_m: float, north_m: float, up_m: float) -> GeoPoint:
    lat = home.latitude_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = home.longitude_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(home.latitude_deg))))
    return GeoPoint(lat, lon, home.absolute_altitude_m + up_m)


def geo_to_enu(home: GeoPoint, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    north = math.radians(lat_deg - home.latitude_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - home.longitude_deg) * EARTH_RADIUS_M * math.cos(math.radians(home.latitude_deg))
    return east, north


def _wrap180(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _euler_to_q(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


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


@dataclass
class _Item:
    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float
    autocontinue: int = 1


DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    # name: (value, MAV_PARAM_TYPE). PX4 names and units; defaults chosen so a demo flight is short.
    "MIS_TAKEOFF_ALT": (10.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "RTL_RETURN_ALT": (20.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "RTL_DESCEND_ALT": (10.0, mavlink.MAV_PARAM_TYPE_REAL32),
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


class _Component:
    """One MAVLink component: its own encoder and sequence numbers."""

    def __init__(self, comp_id: int) -> None:
        self.id = comp_id
        self.mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=comp_id)


class SimVehicle:
    """The simulated drone. `url` is where it talks: `udpout://HOST:PORT` sends to a station that
    listens there (as PX4 SITL does to 14540); `udpin://HOST:PORT` listens (port 0 = any free port,
    see `.port`) and answers whoever spoke last."""

    def __init__(self, url: str = "udpout://127.0.0.1:14540", *, home: GeoPoint = DEFAULT_HOME,
                 video_uri: str = "zenoh:aerotag/drone/1/video", battery_drain_pct_s: float = 0.05,
                 rate_hz: float = 50.0, params: dict[str, float] | None = None,
                 signing_key: str | bytes | None = None, secure_link: bool = False,
                 wind: Wind | None = None) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("udpin", "udpout") or not parts.hostname or parts.port is None:
            raise ValueError(f"sim vehicle URL must be udpin://HOST:PORT or udpout://HOST:PORT, got '{url}'")
        self.url = url
        self.home = home
        self.video_uri = video_uri
        self.battery_drain_pct_s = battery_drain_pct_s
        self.wind = wind or Wind()
        self.dt = 1.0 / rate_hz
        self.attitude_hz = min(50.0, rate_hz)
        # what CAMERA_INFORMATION reports: the lens and sensor of the picture the world renders
        self.camera_sensor = (4.406, 6.17, 3.47, 1280, 720)  # focal, sensor w, h (mm), resolution (70 deg hfov)
        self.faults = Faults()
        unknown = set(params or ()) - set(DEFAULT_PARAMS)
        if unknown:
            raise ValueError(f"unknown sim parameters {sorted(unknown)} (known: {', '.join(DEFAULT_PARAMS)})")
        self._param_overrides = dict(params or {})
        self.params: dict[str, list] = self._default_params()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if parts.scheme == "udpin":
            self._sock.bind((parts.hostname, parts.port))
            self._remote: tuple[str, int] | None = None
        else:
            self._sock.bind(("127.0.0.1" if parts.hostname in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
            self._remote = (parts.hostname, parts.port)
        self._sock.setblocking(False)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._ap, self._gimbal, self._camera = (_Component(c) for c in (AUTOPILOT_COMP, GIMBAL_COMP, CAMERA_COMP))
        # MAVLink 2 signing (drivers/signing.py): with a key, every frame sent is signed and every
        # unsigned, badly signed or replayed frame received is refused (counted in .rejected_frames).
        self.signing = False
        if signing_key is not None:
            self._set_signing_key(signing_key)
        # SETUP_SIGNING (drivers/signing.py provision_key): the key can be set over the link as MAVLink 2
        # specifies. `secure_link` says this link is a secure one (the USB cable or bench link a vehicle is
        # first set up over): there an unsigned SETUP_SIGNING sets the first key. On any other link only a
        # SETUP_SIGNING signed with the current key is obeyed (a key change), so nobody on the radio can
        # set, change or clear a key they do not hold.
        self.secure_link = secure_link
        self.signing_setups = 0  # SETUP_SIGNING messages obeyed
        self.signing_setups_refused = 0
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._t0 = time.monotonic()
        self.received: dict[str, int] = {}  # message counts by type, for tests and diagnostics
        self.commands_seen: list[int] = []
        self._reset_state()

    # ------------------------------------------------------------------ lifecycle

    @property
    def rejected_frames(self) -> int:
        """Frames refused for want of a valid signature (0 without signing)."""
        return self._parser.signing.reject_count if self.signing else 0

    def _set_signing_key(self, key: str | bytes, initial_timestamp: int = 0) -> None:
        from drivers.signing import sign_pymavlink

        sign_pymavlink(self._parser, key, sign_outgoing=False, allow_unsigned=lambda mav, msg_id: False)
        for comp in (self._ap, self._gimbal, self._camera):
            sign_pymavlink(comp.mav, key)
            comp.mav.signing.timestamp = max(comp.mav.signing.timestamp, int(initial_timestamp))
        self.signing = True

    def _clear_signing_key(self) -> None:
        for mav in (self._parser, self._ap.mav, self._gimbal.mav, self._camera.mav):
            mav.signing.secret_key = None
            mav.signing.sign_outgoing = False
            mav.signing.allow_unsigned_callback = None
        self.signing = False

    def _setup_signing(self, m) -> None:
        """SETUP_SIGNING: a new key (or, all zero with a zero timestamp, signing off), as MAVLink 2 says.
        It must name this vehicle (never a broadcast), and come signed with the current key or, while
        the vehicle has none, over the secure link. MAVLink defines no reply; the station sees the
        vehicle's next heartbeats signed with the new key."""
        key = bytes(m.secret_key)
        targeted = m.target_system == SYSTEM_ID and m.target_component in (AUTOPILOT_COMP, 0)
        # with a key set, the parser only lets validly signed frames through: this one was signed with it
        authorised = self.signing or self.secure_link
        if not targeted or not authorised or len(key) != 32:
            self.signing_setups_refused += 1
            log.warning("sim: SETUP_SIGNING refused (%s)", "not addressed to this vehicle" if not targeted else
                        "unsigned, on a link that is not secure" if not authorised else "bad key length")
            return
        if not any(key) and m.initial_timestamp == 0:
            self._clear_signing_key()
        else:
            self._set_signing_key(key, m.initial_timestamp)
        self.signing_setups += 1
        self._next.clear()  # say so at once: the next heartbeat goes out under the new key

    @property
    def port(self) -> int:
        return self._sock.getsockname()[1]

    def start(self) -> "SimVehicle":
        self._running.set()
        self._thread = threading.Thread(target=self._run, name="sim-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running.clear()
        if self._thread:
            self._thread.join(timeout=2)
        self._sock.close()

    def __enter__(self) -> "SimVehicle":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def set_camera(self, width_px: int, height_px: int, hfov_deg: float) -> None:
        """Report the rendered camera in CAMERA_INFORMATION (a 6.17 mm wide sensor, the lens for hfov)."""
        sensor_w = 6.17
        focal = sensor_w / 2 / math.tan(math.radians(hfov_deg) / 2)
        self.camera_sensor = (focal, sensor_w, sensor_w * height_px / width_px, int(width_px), int(height_px))

    def reset(self) -> None:
        """Back on the ground at home, disarmed, no faults, no mission (between tests)."""
        with self._lock:
            self.faults = Faults()
            self.params = self._default_params()
            self._reset_state()

    def _default_params(self) -> dict[str, list]:
        return {k: [float(self._param_overrides.get(k, v)), t] for k, (v, t) in DEFAULT_PARAMS.items()}

    def _reset_state(self) -> None:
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
        self.home_sent = False
        self.mission: list[_Item] = []
        self.mission_current = 0
        self.mission_reached = -1
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self.hold_until = 0.0
        self._upload: dict | None = None
        self._download_count = 0
        # gimbal: manager setpoint and device attitude (deg; yaw relative to the vehicle)
        self.g_pitch = self.g_yaw = 0.0
        self.g_sp_pitch = self.g_sp_yaw = 0.0
        self.g_yaw_lock = False  # setpoint yaw in earth frame
        self.roi: tuple[float, float, float] | None = None  # e, n, u of the ROI
        self.g_primary = (0, 0)
        self.g_secondary = (0, 0)
        # wind: the gusts' state, the controller's learnt wind, the air velocity now (east, north)
        self._gust = np.zeros(2)
        self._wind_rng = np.random.default_rng([self.wind.seed, 17])
        self.wind_learnt = np.zeros(2)
        self.wind_now = np.array(self.wind.steady_en())
        self.fence = sim_fence.FenceStore()
        self.sticks = sim_manual.Sticks()
        # camera
        self.image_index = 0
        self.recording_since: float | None = None
        self._next: dict[str, float] = {}
        self._low_battery_warned = False

    # ------------------------------------------------------------------ faults (any thread)

    def deny(self, *commands: int | str) -> None:
        self.faults.deny |= {c if isinstance(c, int) else command_id(c) for c in commands}

    def drop_acks(self, *commands: int | str) -> None:
        """Never ack these commands (all commands when none is named)."""
        if not commands:
            self.faults.drop_all_acks = True
        self.faults.drop_acks |= {c if isinstance(c, int) else command_id(c) for c in commands}

    def silence(self, seconds: float) -> None:
        """Link loss: send and hear nothing for `seconds` (heartbeats included)."""
        self.faults.silent_until_s = time.monotonic() + seconds

    def stop_heartbeats(self, seconds: float) -> None:
        """The autopilot's heartbeats stop for `seconds`; telemetry goes on (a hung flight stack)."""
        self.faults.heartbeats_until_s = time.monotonic() + seconds

    def lose_gps(self, lost: bool = True) -> None:
        self.faults.gps_lost = lost

    def set_battery(self, pct: float | None) -> None:
        self.faults.battery_pct = pct

    def switch_mode(self, name: str) -> None:
        """The flight mode changed on board, not by this link: the RC pilot flipped the mode switch, or
        another ground station sent it (`POSCTL`, `RTL`, `LAND`, `HOLD`, ... as in MODE_NAMES)."""
        modes = {v: k for k, v in MODE_NAMES.items()}
        if name not in modes:
            raise ValueError(f"unknown flight mode '{name}' (known: {', '.join(modes)})")
        main, sub = modes[name]
        with self._lock:
            if name == "HOLD":
                self.target, self.target_yaw = (self.e, self.n, self.u), None
            self._set_mode(main, sub)

    # ------------------------------------------------------------------ ground truth

    def true_pose(self) -> SimPose:
        with self._lock:
            return SimPose(self.now(), self.e, self.n, self.u, self.yaw % 360.0, self.pitch, self.roll,
                           self.g_pitch, self.g_yaw, self.home)

    def now(self) -> float:
        return time.monotonic() - self._t0

    @property
    def flight_mode(self) -> str:
        return MODE_NAMES.get((self.main_mode, self.sub_mode if self.main_mode == MAIN_AUTO else 0), "UNKNOWN")

    def position(self) -> GeoPoint:
        return enu_to_geo(self.home, self.e, self.n, self.u)

    # ------------------------------------------------------------------ the loop

    def _run(self) -> None:
        last = time.monotonic()
        while self._running.is_set():
            try:
                r, _, _ = select.select([self._sock], [], [], self.dt)
            except (OSError, ValueError):
                return
            if r:
                self._receive()
            now = time.monotonic()
            if now - last >= self.dt:
                with self._lock:
                    self._step(min(now - last, 0.2))
                    self._telemetry()
                last = now

    def _silent(self) -> bool:
        return time.monotonic() < self.faults.silent_until_s

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, OSError):
                return
            if self._silent():
                continue
            if self.url.startswith("udpin") and addr != self._remote:
                self._remote = addr
                self._next.clear()  # a new station: introduce ourselves at once
            try:
                msgs = self._parser.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for m in msgs:
                name = m.get_type()
                if name == "BAD_DATA":
                    continue
                self.received[name] = self.received.get(name, 0) + 1
                with self._lock:
                    try:
                        self._handle(m)
                    except Exception:  # one malformed message must not kill the vehicle
                        log.exception("sim: failed to handle %s", name)

    def _send(self, comp: _Component, msg) -> None:
        if self._remote is None or self._silent():
            return
        try:
            self._sock.sendto(msg.pack(comp.mav), self._remote)
        except OSError:
            pass

    def _due(self, key: str, period_s: float) -> bool:
        now = time.monotonic()
        if now >= self._next.get(key, 0.0):
            self._next[key] = now + period_s
            return True
        return False

    def _boot_ms(self) -> int:
        return int(self.now() * 1000) & 0xFFFFFFFF

    # ------------------------------------------------------------------ telemetry

    def _telemetry(self) -> None:
        ap = self._ap
        if self._due("hb", 1.0):
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.main_mode == MAIN_AUTO:
                base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            custom = (self.main_mode << 16) | ((self.sub_mode if self.main_mode == MAIN_AUTO else 0) << 24)
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            if self.battery_remaining_pct() < self.params["BAT_CRIT_THR"][0] * 100:
                status = mavlink.MAV_STATE_CRITICAL
            if time.monotonic() >= self.faults.heartbeats_until_s:
                self._send(ap, ap.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                       base, custom, status))
            self._send(self._gimbal, self._gimbal.mav.heartbeat_encode(
                mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
            self._send(self._camera, self._camera.mav.heartbeat_encode(
                mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
        gps_ok = not self.faults.gps_lost
        p = self.position()
        if self._due("pos", 0.1):
            ms = self._boot_ms()
            if gps_ok:
                self._send(ap, ap.mav.global_position_int_encode(
                    ms, int(p.latitude_deg * 1e7), int(p.longitude_deg * 1e7), int(p.absolute_altitude_m * 1000),
                    int(self.u * 1000), int(self.vn * 100), int(self.ve * 100), int(-self.vu * 100),
                    int((self.yaw % 360) * 100)))
            self._send(ap, ap.mav.local_position_ned_encode(ms, self.n, self.e, -self.u, self.vn, self.ve, -self.vu))
            self._send(ap, ap.mav.vfr_hud_encode(math.hypot(self.ve, self.vn), math.hypot(self.ve, self.vn),
                                                 int(self.yaw % 360), 50 if self.armed else 0,
                                                 p.absolute_altitude_m, self.vu))
            self._gimbal_status(ms)
        if self._due("att", 1.0 / self.attitude_hz):  # PX4's default ATTITUDE(_QUATERNION) stream rate
            ms = self._boot_ms()
            r, pi, y = math.radians(self.roll), math.radians(self.pitch), math.radians(_wrap180(self.yaw))
            self._send(ap, ap.mav.attitude_encode(ms, r, pi, y, 0.0, 0.0, 0.0))
            self._send(ap, ap.mav.attitude_quaternion_encode(ms, *_euler_to_q(r, pi, y), 0.0, 0.0, 0.0))
        if self._due("slow", 0.5):
            ms = self._boot_ms()
            fix = mavlink.GPS_FIX_TYPE_3D_FIX if gps_ok else mavlink.GPS_FIX_TYPE_NO_FIX
            self._send(ap, ap.mav.gps_raw_int_encode(
                int(self.now() * 1e6), fix, int(p.latitude_deg * 1e7) if gps_ok else 0,
                int(p.longitude_deg * 1e7) if gps_ok else 0, int(p.absolute_altitude_m * 1000) if gps_ok else 0,
                80 if gps_ok else 9999, 120 if gps_ok else 9999, int(math.hypot(self.ve, self.vn) * 100),
                int((math.degrees(math.atan2(self.ve, self.vn)) % 360) * 100), 14 if gps_ok else 0))
            landed = (mavlink.MAV_LANDED_STATE_ON_GROUND if self.landed else
                      mavlink.MAV_LANDED_STATE_TAKEOFF if self.flight_mode == "TAKEOFF" else
                      mavlink.MAV_LANDED_STATE_LANDING if self.flight_mode == "LAND" or
                      (self.flight_mode == "RTL" and self._rtl_phase() == "land") else mavlink.MAV_LANDED_STATE_IN_AIR)
            self._send(ap, ap.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_MC, landed))
            pct = self.battery_remaining_pct()
            volt = 4 * (3.5 + 0.7 * pct / 100)  # 4S pack, 3.5..4.2 V per cell
            sensors = 0x3FFFFFFF if gps_ok else 0x3FFFFFFF & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
            self._send(ap, ap.mav.sys_status_encode(sensors, sensors, sensors, 300, int(volt * 1000),
                                                    1500 if self.armed else 50, int(pct), 0, 0, 0, 0, 0, 0))
            cells = [int(volt / 4 * 1000)] * 4 + [65535] * 6
            self._send(ap, ap.mav.battery_status_encode(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells,
                1500 if self.armed else 50, -1, -1, int(pct)))
            total = len(self.mission)
            self._send(ap, ap.mav.mission_current_encode(min(self.mission_current, max(total - 1, 0)), total,
                                                         self.mission_state, 1 if self.flight_mode == "MISSION" else 0))
            self._send(self._gimbal_manager_comp(), self._gimbal_manager_comp().mav.gimbal_manager_status_encode(
                ms, 0, GIMBAL_COMP, *self.g_primary, *self.g_secondary))
        if self._due("home", 1.0) and not self.faults.gps_lost:
            self._send_home()
        if self._due("radio", 1.0):
            self._send(ap, ap.mav.radio_status_encode(*self.radio_status()))

    def radio_status(self) -> tuple[int, int, int, int, int, int, int]:
        """RADIO_STATUS fields (rssi, remrssi, txbuf, noise, remnoise, rxerrors, fixed), as a SiK radio
        reports them on 0-254: the signal fades with the distance from home over a ~2 km range."""
        d = math.hypot(self.e, self.n)
        rssi = int(round(254 * max(0.05, 1.0 - d / 2000.0)))
        return rssi, rssi, 100, 40, 40, 0, 0

    def _gimbal_manager_comp(self) -> _Component:
        return self._ap  # PX4 runs the gimbal manager in the autopilot

    def _gimbal_status(self, ms: int) -> None:
        flags = (mavlink.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mavlink.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
                 | mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME)
        q = _euler_to_q(0.0, math.radians(self.g_pitch), math.radians(self.g_yaw))
        self._send(self._gimbal, self._gimbal.mav.gimbal_device_attitude_status_encode(
            0, 0, ms, flags, q, 0.0, 0.0, 0.0, 0, math.radians(_wrap180(self.yaw)), float("nan"), 0))

    def _send_home(self) -> None:
        h = self.home
        self._send(self._ap, self._ap.mav.home_position_encode(
            int(h.latitude_deg * 1e7), int(h.longitude_deg * 1e7), int(h.absolute_altitude_m * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.now() * 1e6)))
        self.home_sent = True

    def _statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self._send(self._ap, self._ap.mav.statustext_encode(severity, text.encode()[:50]))

    def battery_remaining_pct(self) -> float:
        return self.faults.battery_pct if self.faults.battery_pct is not None else self.battery_pct

    # ------------------------------------------------------------------ flight

    def _set_mode(self, main: int, sub: int = 0) -> None:
        if (main, sub) != (self.main_mode, self.sub_mode):
            self._next["hb"] = 0.0  # PX4 publishes a mode change at once, not on the next 1 Hz beat
        self.main_mode, self.sub_mode = main, sub
        if (main, sub) != (MAIN_AUTO, SUB_MISSION) and self.mission_state == mavlink.MISSION_STATE_ACTIVE:
            self.mission_state = mavlink.MISSION_STATE_PAUSED

    def _rtl_phase(self) -> str:
        if math.hypot(self.e, self.n) > 1.0:
            return "cruise"
        return "land"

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
        err = _wrap180(yaw - self.yaw)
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
            elif self._rtl_phase() == "cruise":
                alt = max(self.u, self.params["RTL_RETURN_ALT"][0])
                if self.u < alt - 0.5:
                    self._fly_towards(dt, self.e, self.n, alt)
                else:
                    self._fly_towards(dt, 0.0, 0.0, alt)
            else:
                self._descend(dt)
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
        # battery
        if self.armed:
            self.battery_pct = max(0.0, self.battery_pct - self.battery_drain_pct_s * dt * (1.5 if not self.landed else 0.3))
        if self.battery_remaining_pct() < self.params["BAT_LOW_THR"][0] * 100 and not self._low_battery_warned:
            self._low_battery_warned = True
            self._statustext("Low battery level", mavlink.MAV_SEVERITY_WARNING)
        # gimbal: the manager turns the setpoint (or the ROI) into device angles; the device slews
        self._gimbal_step(dt)
        self._fence_step()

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

    def _gimbal_step(self, dt: float) -> None:
        if self.roi is not None:
            de, dn, du = self.roi[0] - self.e, self.roi[1] - self.n, self.roi[2] - self.u
            self.g_sp_pitch = math.degrees(math.atan2(du, math.hypot(de, dn)))
            self.g_sp_yaw = _wrap180(math.degrees(math.atan2(de, dn)) - self.yaw)
            want_yaw = self.g_sp_yaw
        elif self.g_yaw_lock:
            want_yaw = _wrap180(self.g_sp_yaw - self.yaw)
        else:
            want_yaw = self.g_sp_yaw
        want_pitch = max(-90.0, min(30.0, self.g_sp_pitch))
        rp, ry = self.params["MNT_RATE_PITCH"][0] * dt, self.params["MNT_RATE_YAW"][0] * dt
        self.g_pitch += max(-rp, min(rp, want_pitch - self.g_pitch))
        self.g_yaw = _wrap180(self.g_yaw + max(-ry, min(ry, _wrap180(want_yaw - self.g_yaw))))

    # ------------------------------------------------------------------ mission execution

    def _item_target(self, it: _Item) -> tuple[float, float, float]:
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
            elif math.hypot(self.e, self.n) > 1.0:
                alt = max(self.u, self.params["RTL_RETURN_ALT"][0])
                self._fly_towards(dt, 0.0, 0.0, alt) if self.u >= alt - 0.5 else self._fly_towards(dt, self.e, self.n, alt)
            else:
                self._descend(dt)
        elif c == mavlink.MAV_CMD_NAV_LAND:
            e, n, _ = self._item_target(it)
            if self.landed:
                self._mission_reached(now)
            elif math.hypot(e - self.e, n - self.n) > 1.0:
                self._fly_towards(dt, e, n, self.u)
            else:
                self._descend(dt)
        else:
            self._do_command(c, it.params, it)
            self._mission_reached(now)

    def _do_command(self, c: int, p: tuple, it: _Item | None = None) -> None:
        """Mission DO items (also used by their command equivalents)."""
        if c == mavlink.MAV_CMD_DO_CHANGE_SPEED and p[1] > 0:
            self.speed_m_s = p[1]
        elif c == mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            self._gimbal_setpoint(p[0], p[1], _i(p[4]) if len(p) > 4 else 0)
        elif c == mavlink.MAV_CMD_DO_MOUNT_CONTROL:
            self._gimbal_setpoint(p[0], p[2], 0)
        elif c == mavlink.MAV_CMD_DO_SET_ROI_LOCATION and it is not None:
            e, n, u = self._item_target(it)
            self.roi = (e, n, u)
        elif c == mavlink.MAV_CMD_DO_SET_ROI_NONE:
            self.roi = None
        elif c == mavlink.MAV_CMD_IMAGE_START_CAPTURE:
            self._take_photo()

    def _gimbal_setpoint(self, pitch: float, yaw: float, flags: int) -> None:
        self.roi = None
        if pitch == pitch:
            self.g_sp_pitch = pitch
        if yaw == yaw:
            self.g_sp_yaw = yaw
        self.g_yaw_lock = bool(flags & mavlink.GIMBAL_MANAGER_FLAGS_YAW_LOCK)

    def _take_photo(self) -> None:
        self.image_index += 1
        p = self.position()
        q = _euler_to_q(0.0, math.radians(self.g_pitch), math.radians(self.yaw + self.g_yaw))
        self._send(self._camera, self._camera.mav.camera_image_captured_encode(
            self._boot_ms(), int(time.time() * 1e6), 0, int(p.latitude_deg * 1e7), int(p.longitude_deg * 1e7),
            int(p.absolute_altitude_m * 1000), int(self.u * 1000), q, self.image_index - 1, 1,
            f"sim://photo/{self.image_index:05d}.jpg".encode()))

    # ------------------------------------------------------------------ message handling

    def _handle(self, m) -> None:
        t = m.get_type()
        tsys = getattr(m, "target_system", SYSTEM_ID)
        if tsys not in (0, SYSTEM_ID):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(m, t == "COMMAND_INT")
        elif t == "PARAM_REQUEST_LIST":
            if m.target_component in (0, AUTOPILOT_COMP):
                for i, name in enumerate(self.params):
                    self._param_value(name, i)
        elif t == "PARAM_REQUEST_READ":
            if m.target_component in (0, AUTOPILOT_COMP):
                names = list(self.params)
                name = m.param_id if m.param_index < 0 else (names[m.param_index] if m.param_index < len(names) else None)
                if name in self.params:
                    self._param_value(name, names.index(name))
        elif t == "PARAM_SET":
            if m.target_component in (0, AUTOPILOT_COMP) and m.param_id in self.params:
                self.params[m.param_id][0] = float(m.param_value) if self.params[m.param_id][1] == mavlink.MAV_PARAM_TYPE_REAL32 \
                    else float(_bytewise_to_int(m.param_value))
                self._param_value(m.param_id, list(self.params).index(m.param_id))
        elif t == "MISSION_COUNT":
            self._mission_count(m)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._mission_item(m, t == "MISSION_ITEM")
        elif t == "MISSION_REQUEST_LIST":
            mtype = getattr(m, "mission_type", 0)
            n = len(self.mission) if mtype == mavlink.MAV_MISSION_TYPE_MISSION else len(self.fence.items.get(mtype, []))
            self._send(self._ap, self._ap.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), n, mtype))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._mission_send_item(m)
        elif t == "MISSION_CLEAR_ALL":
            ctype = getattr(m, "mission_type", 0)
            if ctype in (0, mavlink.MAV_MISSION_TYPE_ALL):
                self.mission, self.mission_current, self.mission_reached = [], 0, -1
                self.mission_state = mavlink.MISSION_STATE_NO_MISSION
            for t in self.fence.items:
                if ctype in (t, mavlink.MAV_MISSION_TYPE_ALL):
                    self.fence.items[t] = []
            self._send(self._ap, self._ap.mav.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(),
                                                                 mavlink.MAV_MISSION_ACCEPTED, getattr(m, "mission_type", 0)))
        elif t == "MISSION_SET_CURRENT":
            if 0 <= m.seq < len(self.mission):
                self.mission_current = m.seq
                self._next["slow"] = 0.0
        elif t == "GIMBAL_MANAGER_SET_ATTITUDE":
            roll, pitch, yaw = _q_to_euler(m.q)
            self._gimbal_setpoint(math.degrees(pitch), math.degrees(yaw), m.flags)
        elif t == "SETUP_SIGNING":
            self._setup_signing(m)
        elif t == "MANUAL_CONTROL":
            if m.target in (0, SYSTEM_ID):
                self.sticks.update(m)

    def _param_value(self, name: str, index: int) -> None:
        value, ptype = self.params[name]
        wire = value if ptype == mavlink.MAV_PARAM_TYPE_REAL32 else _int_to_bytewise(int(value))
        self._send(self._ap, self._ap.mav.param_value_encode(name.encode(), wire, ptype, len(self.params), index))

    # mission upload: MISSION_COUNT -> we request each item -> MISSION_ACK
    def _mission_count(self, m) -> None:
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mtype not in (0, sim_fence.MISSION_TYPE_FENCE, sim_fence.MISSION_TYPE_RALLY) or m.count == 0:
            if mtype in self.fence.items:
                self.fence.items[mtype] = []
            if mtype == mavlink.MAV_MISSION_TYPE_MISSION:
                self.mission, self.mission_current, self.mission_state = [], 0, mavlink.MISSION_STATE_NO_MISSION
            self._send(self._ap, self._ap.mav.mission_ack_encode(*src, mavlink.MAV_MISSION_ACCEPTED, mtype))
            return
        self._upload = {"count": m.count, "items": {}, "src": src, "mtype": mtype}
        self._send(self._ap, self._ap.mav.mission_request_int_encode(*src, 0, mtype))

    def _mission_item(self, m, legacy: bool) -> None:
        up = self._upload
        if up is None:
            return
        x, y = (int(m.x * 1e7), int(m.y * 1e7)) if legacy else (m.x, m.y)
        up["items"][m.seq] = _Item(m.seq, m.frame, m.command, (m.param1, m.param2, m.param3, m.param4), x, y, m.z,
                                   m.autocontinue)
        nxt = m.seq + 1
        if nxt < up["count"]:
            self._send(self._ap, self._ap.mav.mission_request_int_encode(*up["src"], nxt, up["mtype"]))
            return
        if len(up["items"]) != up["count"]:
            missing = min(set(range(up["count"])) - set(up["items"]))
            self._send(self._ap, self._ap.mav.mission_request_int_encode(*up["src"], missing, up["mtype"]))
            return
        if up["mtype"] in self.fence.items:
            self.fence.items[up["mtype"]] = [up["items"][i] for i in range(up["count"])]
            self.fence.breached = None
            self._upload = None
            self._send(self._ap, self._ap.mav.mission_ack_encode(*up["src"], mavlink.MAV_MISSION_ACCEPTED, up["mtype"]))
            return
        self.mission = [up["items"][i] for i in range(up["count"])]
        self.mission_current, self.mission_reached = 0, -1
        self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self._upload = None
        self._send(self._ap, self._ap.mav.mission_ack_encode(*up["src"], mavlink.MAV_MISSION_ACCEPTED, up["mtype"]))
        self._next["slow"] = 0.0

    def _mission_send_item(self, m) -> None:
        mtype = getattr(m, "mission_type", 0)
        items = self.fence.items.get(mtype, self.mission) if mtype else self.mission
        if not 0 <= m.seq < len(items):
            self._send(self._ap, self._ap.mav.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(),
                                                                 mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype))
            return
        it = items[m.seq]
        self._send(self._ap, self._ap.mav.mission_item_int_encode(
            m.get_srcSystem(), m.get_srcComponent(), it.seq, it.frame, it.command,
            1 if it.seq == self.mission_current else 0, it.autocontinue, *it.params, it.x, it.y, it.z,
            getattr(m, "mission_type", 0)))

    # commands
    def _command(self, m, is_int: bool) -> None:
        cmd = m.command
        self.commands_seen.append((cmd, m.target_component, m.param1))
        target = m.target_component
        comp = {GIMBAL_COMP: self._gimbal, CAMERA_COMP: self._camera}.get(target, self._ap)
        p = (m.param1, m.param2, m.param3, m.param4, m.param5 if not is_int else m.x,
             m.param6 if not is_int else m.y, m.param7 if not is_int else m.z)
        if cmd in self.faults.deny:
            result = mavlink.MAV_RESULT_DENIED
        else:
            handler = {AUTOPILOT_COMP: self._ap_command, CAMERA_COMP: self._camera_command,
                       GIMBAL_COMP: self._gimbal_device_command}.get(comp.id)
            result = handler(cmd, p, m, is_int)
        if self.faults.drop_all_acks or cmd in self.faults.drop_acks:
            return
        self._send(comp, comp.mav.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def _request_message(self, comp_id: int, msg_id: int, p: tuple) -> int:
        A = mavlink.MAV_RESULT_ACCEPTED
        if comp_id == AUTOPILOT_COMP:
            if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
                self._send(self._ap, self._ap.mav.autopilot_version_encode(
                    caps, (1 << 24) | (15 << 16) | (0 << 8) | 255, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1))
                return A
            if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
                self._send_home()
                return A
            if msg_id == mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION:
                caps = (mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
                        | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
                        | mavlink.GIMBAL_MANAGER_CAP_FLAGS_CAN_POINT_LOCATION_GLOBAL
                        | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW)
                self._send(self._ap, self._ap.mav.gimbal_manager_information_encode(
                    self._boot_ms(), caps, GIMBAL_COMP, 0, 0, math.radians(-90), math.radians(30),
                    math.radians(-180), math.radians(180)))
                return A
            if msg_id == mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS:
                self._next["slow"] = 0.0
                return A
        elif comp_id == GIMBAL_COMP:
            if msg_id == mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION:
                caps = (mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS
                        | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_LOCK | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_LOCK
                        | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW)
                self._send(self._gimbal, self._gimbal.mav.gimbal_device_information_encode(
                    self._boot_ms(), b"AeroTag", b"SimGimbal", b"", 1, 1, 154, caps, 0, 0, 0,
                    math.radians(-90), math.radians(30), math.radians(-180), math.radians(180), 0))
                return A
        elif comp_id == CAMERA_COMP:
            return self._camera_message(msg_id)
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _ap_command(self, cmd: int, p: tuple, m, is_int: bool) -> int:
        A, D, T = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        now = time.monotonic()
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(AUTOPILOT_COMP, _i(p[0]), p)
        if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            self._send_home()
            return A
        if cmd in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                self._request_message(AUTOPILOT_COMP, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, p)
            return A
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = _i(p[1]) == 21196
            if p[0] >= 0.5:
                if self.armed:
                    return A
                if not force and self.faults.gps_lost:
                    self._statustext("Arming denied: no GPS fix", mavlink.MAV_SEVERITY_CRITICAL)
                    return D
                if not force and self.battery_remaining_pct() < self.params["BAT_CRIT_THR"][0] * 100:
                    self._statustext("Arming denied: battery critical", mavlink.MAV_SEVERITY_CRITICAL)
                    return D
                self.armed, self.armed_at, self.was_in_air = True, now, False
                self.home = enu_to_geo(self.home, self.e, self.n, 0.0) if (self.e or self.n) else self.home
                self.e = self.n = 0.0
                self._send_home()
                self._next["hb"] = 0.0
                return A
            if not self.armed:
                return A
            if not self.landed and not force:
                self._statustext("Disarming denied: not landed", mavlink.MAV_SEVERITY_CRITICAL)
                return D
            self._disarm("command")
            self._next["hb"] = 0.0
            return A
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                self._statustext("Takeoff denied: disarmed", mavlink.MAV_SEVERITY_CRITICAL)
                return D
            if self.faults.gps_lost:
                return D
            alt = p[6]
            if alt == alt:  # AMSL altitude given
                alt = alt - self.home.absolute_altitude_m
            else:
                alt = self.params["MIS_TAKEOFF_ALT"][0]
            self.target = (self.e, self.n, max(alt, 1.0))
            self._set_mode(MAIN_AUTO, SUB_TAKEOFF)
            self._next["hb"] = 0.0
            return A
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            if self.landed and not self.armed:
                return T
            self._set_mode(MAIN_AUTO, SUB_LAND)
            self._next["hb"] = 0.0
            return A
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._set_mode(MAIN_AUTO, SUB_RTL)
            self._next["hb"] = 0.0
            return A
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            main, sub = _i(p[1]), _i(p[2])
            if (main, sub if main == MAIN_AUTO else 0) not in MODE_NAMES:
                return mavlink.MAV_RESULT_UNSUPPORTED
            if main == MAIN_AUTO and sub == SUB_MISSION:
                if not self.mission:
                    self._statustext("Mission rejected: no mission", mavlink.MAV_SEVERITY_CRITICAL)
                    return D
                if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
                    self.mission_current, self.mission_state = 0, mavlink.MISSION_STATE_NOT_STARTED
            if main == MAIN_AUTO and sub == SUB_LOITER:
                self.target, self.target_yaw = (self.e, self.n, self.u), None
            if self.faults.gps_lost and main in (MAIN_POSCTL, MAIN_AUTO) and sub != SUB_LAND:
                return D
            self._set_mode(main, sub if main == MAIN_AUTO else 0)
            self._next["hb"] = 0.0
            return A
        if cmd == mavlink.MAV_CMD_MISSION_START:
            if not self.mission:
                return D
            first = _i(p[0])
            if 0 <= first < len(self.mission):
                self.mission_current = first
            self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
            self._set_mode(MAIN_AUTO, SUB_MISSION)
            self._next["hb"] = 0.0
            return A
        if cmd == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = _i(p[0])
            if not 0 <= seq < len(self.mission):
                return D
            self.mission_current = seq
            if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
                self.mission_state = mavlink.MISSION_STATE_PAUSED
            self._next["slow"] = 0.0
            return A
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            if not self.armed or self.faults.gps_lost:
                return D
            lat, lon = (p[4] / 1e7, p[5] / 1e7) if is_int else (p[4], p[5])
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return D
            e, n = geo_to_enu(self.home, lat, lon)
            alt = p[6] - self.home.absolute_altitude_m if p[6] == p[6] else self.u
            if is_int and m.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                alt = p[6]
            if p[0] > 0:
                self.speed_m_s = p[0]
            self.target_yaw = math.degrees(p[3]) % 360.0 if p[3] == p[3] else None  # PX4: radians
            self.target = (e, n, max(alt, 1.0))
            self._set_mode(MAIN_AUTO, SUB_LOITER)
            self._next["hb"] = 0.0
            return A
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            self._do_command(cmd, p)
            return A
        # Gimbal manager (PX4 runs it in the autopilot)
        if cmd == mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
            src = (m.get_srcSystem(), m.get_srcComponent())
            self.g_primary = _control_id(p[0], p[1], src, self.g_primary)
            self.g_secondary = _control_id(p[2], p[3], src, self.g_secondary)
            self._next["slow"] = 0.0
            return A
        if cmd == mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            self._gimbal_setpoint(p[0], p[1], _i(p[4]))
            return A
        if cmd == mavlink.MAV_CMD_DO_MOUNT_CONTROL:
            self._gimbal_setpoint(p[0], p[2], 0)
            return A
        if cmd == mavlink.MAV_CMD_DO_SET_ROI_LOCATION:
            lat, lon = (p[4] / 1e7, p[5] / 1e7) if is_int else (p[4], p[5])
            e, n = geo_to_enu(self.home, lat, lon)
            self.roi = (e, n, p[6] - self.home.absolute_altitude_m)
            return A
        if cmd == mavlink.MAV_CMD_DO_SET_ROI_NONE:
            self.roi = None
            return A
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _gimbal_device_command(self, cmd: int, p: tuple, m, is_int: bool) -> int:
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(GIMBAL_COMP, _i(p[0]), p)
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _camera_message(self, msg_id: int) -> int:
        cam, ms = self._camera, self._boot_ms()
        if msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            flags = (mavlink.CAMERA_CAP_FLAGS_CAPTURE_VIDEO | mavlink.CAMERA_CAP_FLAGS_CAPTURE_IMAGE
                     | mavlink.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM)
            self._send(cam, cam.mav.camera_information_encode(
                ms, list(b"AeroTag".ljust(32, b"\0")), list(b"SimCam".ljust(32, b"\0")), 1, *self.camera_sensor,
                0, flags, 0, b"", GIMBAL_COMP))
            self._camera_message(mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION)  # MAVSDK does not ask for it
        elif msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_SETTINGS:
            self._send(cam, cam.mav.camera_settings_encode(ms, mavlink.CAMERA_MODE_IMAGE, 1.0, float("nan")))
        elif msg_id == mavlink.MAVLINK_MSG_ID_STORAGE_INFORMATION:
            self._send(cam, cam.mav.storage_information_encode(
                ms, 1, 1, mavlink.STORAGE_STATUS_READY, 64000.0, 1000.0 + self.image_index * 4, 63000.0, 90.0, 40.0))
        elif msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS:
            rec = self.recording_since is not None
            self._send(cam, cam.mav.camera_capture_status_encode(
                ms, 0, 1 if rec else 0, 0.0, int((time.monotonic() - self.recording_since) * 1000) if rec else 0,
                63000.0, self.image_index))
        elif msg_id == mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION:
            self._send(cam, cam.mav.video_stream_information_encode(
                1, 1, mavlink.VIDEO_STREAM_TYPE_RTPUDP, mavlink.VIDEO_STREAM_STATUS_FLAGS_RUNNING, 15.0, 1280, 720,
                4000, 0, 70, b"sim", self.video_uri.encode()[:160]))
        elif msg_id == mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_STATUS:
            self._send(cam, cam.mav.video_stream_status_encode(
                1, mavlink.VIDEO_STREAM_STATUS_FLAGS_RUNNING, 15.0, 1280, 720, 4000, 0, 70))
        else:
            return mavlink.MAV_RESULT_UNSUPPORTED
        return mavlink.MAV_RESULT_ACCEPTED

    def _camera_command(self, cmd: int, p: tuple, m, is_int: bool) -> int:
        A = mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(CAMERA_COMP, _i(p[0]), p)
        if cmd == mavlink.MAV_CMD_REQUEST_CAMERA_INFORMATION:
            return self._camera_message(mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION)
        if cmd == mavlink.MAV_CMD_IMAGE_START_CAPTURE:
            self._take_photo()
            return A
        if cmd == mavlink.MAV_CMD_VIDEO_START_CAPTURE:
            self.recording_since = time.monotonic()
            return A
        if cmd == mavlink.MAV_CMD_VIDEO_STOP_CAPTURE:
            self.recording_since = None
            return A
        if cmd in (mavlink.MAV_CMD_SET_CAMERA_MODE, mavlink.MAV_CMD_VIDEO_START_STREAMING,
                   mavlink.MAV_CMD_VIDEO_STOP_STREAMING):
            return A
        return mavlink.MAV_RESULT_UNSUPPORTED


def _i(x: float) -> int:
    """A command parameter as an integer; NaN ("not given") is 0."""
    return int(x) if x == x else 0


def _control_id(sys_p: float, comp_p: float, src: tuple[int, int], old: tuple[int, int]) -> tuple[int, int]:
    s = _i(sys_p)
    if s == -1:
        return old
    if s == -2:
        return src
    if s == -3:
        return (0, 0)
    return (s, _i(comp_p))


def _q_to_euler(q) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _int_to_bytewise(v: int) -> float:
    import struct
    return struct.unpack("<f", struct.pack("<i", v))[0]


def _bytewise_to_int(f: float) -> int:
    import struct
    return struct.unpack("<i", struct.pack("<f", f))[0]
