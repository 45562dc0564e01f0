"""A simulated PX4-flavour multicopter speaking real MAVLink 2 over UDP (pymavlink).

No SITL can be installed here, so this is the vehicle MAVSDK drives in the demo and the tests. It is
three MAVLink components of system 1, each with its own heartbeat and sequence numbers:

- the autopilot (component 1): PX4 custom modes, telemetry (telemetry.py), parameters (params.py),
  command acks (commands.py), the mission protocol (mission.py), kinematic flight with wind and battery
  (flight.py), and the gimbal *manager* (Gimbal protocol v2, gimbal.py);
- the gimbal device (component 154): slews towards the manager's setpoint at a finite rate and
  streams GIMBAL_DEVICE_ATTITUDE_STATUS (gimbal.py);
- the camera (component 100): CAMERA_INFORMATION (empty definition URI), photos, video capture,
  VIDEO_STREAM_INFORMATION (camera.py).

This module holds the vehicle itself: the UDP link, the loop, the faults, the ground truth, and the
tables that route each received message and command to the component that owns it.

Faults are injected through `SimVehicle.faults` (or the helpers `deny`, `drop_acks`, `silence`,
`lose_gps`, `set_battery`), from tests or from `gcs sim --fault ...`.

Everything runs in one thread (`start()`/`stop()`); `true_pose()` gives the ground truth the world
renderer needs (thread-safe snapshot).
"""
from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from urllib.parse import urlsplit

from drivers.sim.vehicle.camera import CameraComponent
from drivers.sim.vehicle.commands import AutopilotCommands
from drivers.sim.vehicle.faults import Faults, command_id
from drivers.sim.vehicle.flight import FlightModel, SimPose, Wind
from drivers.sim.vehicle.frames import DEFAULT_HOME
from drivers.sim.vehicle.gimbal import GimbalComponent
from drivers.sim.vehicle.mission import MissionProtocol
from drivers.sim.vehicle.params import ParameterProtocol, check_overrides
from drivers.sim.vehicle.px4 import (
    AUTOPILOT_COMP, CAMERA_COMP, GIMBAL_COMP, MODE_NAMES, SYSTEM_ID, Component, mavlink,
)
from drivers.sim.vehicle.signing import SigningComponent
from drivers.sim.vehicle.telemetry import Telemetry
from fusion.types import GeoPoint

log = logging.getLogger("drivers.sim.vehicle")


class SimVehicle(FlightModel, Telemetry, AutopilotCommands, MissionProtocol, ParameterProtocol,
                 GimbalComponent, CameraComponent, SigningComponent):
    """The simulated drone. `url` is where it talks: `udpout://HOST:PORT` sends to a station that
    listens there (as PX4 SITL does to 14540); `udpin://HOST:PORT` listens (port 0 = any free port,
    see `.port`) and answers whoever spoke last.

    Each component is a base class in its own module that owns its part of the state (set in its
    `_reset_*`) and its handlers; the tables below route to them."""

    MESSAGES = {
        "COMMAND_LONG": AutopilotCommands._on_command,
        "COMMAND_INT": AutopilotCommands._on_command,
        **ParameterProtocol.PARAM_MESSAGES,
        **MissionProtocol.MISSION_MESSAGES,
        **GimbalComponent.GIMBAL_MESSAGES,
        **SigningComponent.SIGNING_MESSAGES,
        "MANUAL_CONTROL": FlightModel._on_manual_control,
    }
    # PX4 runs the gimbal manager in the autopilot: its commands are the autopilot's
    AUTOPILOT_COMMANDS = {**AutopilotCommands.AUTOPILOT_COMMANDS, **GimbalComponent.GIMBAL_MANAGER_COMMANDS}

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
        from drivers.sim.vehicle.message_intervals import MessageIntervals

        # the streams a station may set the rate of (MAV_CMD_SET_MESSAGE_INTERVAL)
        self.intervals = MessageIntervals({
            mavlink.MAVLINK_MSG_ID_ATTITUDE: 1.0 / self.attitude_hz,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1.0 / self.attitude_hz,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
            mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS: 0.1,
            mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: 0.1})
        # what CAMERA_INFORMATION reports: the lens and sensor of the picture the world renders
        self.camera_sensor = (4.406, 6.17, 3.47, 1280, 720)  # focal, sensor w, h (mm), resolution (70 deg hfov)
        # a downward rangefinder's reach (m; None: none fitted) over a flat field `field_below_home_m`
        # under home (a take-off from a roof)
        self.rangefinder_max_m: float | None = None
        self.field_below_home_m = 0.0
        self.zoom_level = 0.0  # CAMERA_SETTINGS' percent of the zoom range (the rendered camera does not zoom)
        self.faults = Faults()
        self._param_overrides = check_overrides(params)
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
        self._ap, self._gimbal, self._camera = (Component(c) for c in (AUTOPILOT_COMP, GIMBAL_COMP, CAMERA_COMP))
        self.signing = False
        if signing_key is not None:
            self._set_signing_key(signing_key)
        self.secure_link = secure_link
        self.signing_setups = 0  # SETUP_SIGNING messages obeyed
        self.signing_setups_refused = 0
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._t0 = time.monotonic()
        self.received: dict[str, int] = {}  # message counts by type, for tests and diagnostics
        self.commands_seen: list[tuple[int, int, float]] = []  # (command, target component, param 1)
        self._reset_state()

    # ------------------------------------------------------------------ lifecycle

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

    def _reset_state(self) -> None:
        self._reset_flight()
        self._reset_mission()
        self._reset_gimbal()
        self._reset_camera()
        self.home_sent = False
        self._next: dict[str, float] = {}  # monotonic time each periodic message is next due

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

    def _handle(self, m) -> None:
        if getattr(m, "target_system", SYSTEM_ID) not in (0, SYSTEM_ID):
            return
        handler = self.MESSAGES.get(m.get_type())
        if handler is not None:
            handler(self, m)

    def _send(self, comp: Component, msg) -> None:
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

    def _stream_due(self, msg_id: int) -> bool:
        period = self.intervals.period_s(msg_id)
        return period is not None and self._due(f"msg{msg_id}", period)

    def _boot_ms(self) -> int:
        return int(self.now() * 1000) & 0xFFFFFFFF
