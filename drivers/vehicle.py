"""The station's one way to a vehicle: the `VehicleLink` protocol, its errors, mission types, plugins.

A vehicle plugin is any class whose instances satisfy `VehicleLink`. Plugins are found by entry point
(group `aerotag.vehicles`, e.g. `mavlink = "drivers.mavsdk_vehicle:MavsdkVehicle"` in pyproject.toml),
or named directly as `module:attribute`. The factory is called as `factory(url, **options)`.

Every command either completes or raises a `VehicleError` within a bounded time (`NotConnected`
at once when the link is down, `CommandTimeout` when the vehicle never answers, `CommandDenied`
when it says no) — never hangs the station.
"""
from __future__ import annotations

import importlib
import importlib.metadata
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from fusion.types import GeoPoint, VehicleState

ENTRY_POINT_GROUP = "aerotag.vehicles"


# ---------------------------------------------------------------- errors

class VehicleError(RuntimeError):
    """A vehicle command failed; the message says what and why, for the pilot."""


class NotConnected(VehicleError):
    pass


class CommandTimeout(VehicleError):
    pass


class CommandDenied(VehicleError):
    pass


class PluginError(VehicleError):
    pass


# ---------------------------------------------------------------- missions

# MAVLink command and frame numbers the plan format and the drivers share (from common.xml).
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF = 16, 17, 19, 20, 21, 22
DO_CHANGE_SPEED, DO_SET_ROI_LOCATION, DO_MOUNT_CONTROL, DO_GIMBAL_MANAGER_PITCHYAW = 178, 195, 205, 1000
IMAGE_START_CAPTURE = 2000
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT = 0, 2, 3
NAV_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF})


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MAVLink mission item, as QGroundControl's SimpleItem holds it (lat/lon in degrees)."""

    command: int
    frame: int = FRAME_GLOBAL_RELATIVE_ALT
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    latitude_deg: float = 0.0
    longitude_deg: float = 0.0
    altitude_m: float = 0.0  # relative to home in FRAME_GLOBAL_RELATIVE_ALT, AMSL in FRAME_GLOBAL
    autocontinue: bool = True

    @property
    def is_nav(self) -> bool:
        return self.command in NAV_COMMANDS


@dataclass(frozen=True, slots=True)
class MissionPlan:
    items: tuple[MissionItem, ...]
    home: GeoPoint | None = None  # the planned home position
    cruise_speed_m_s: float = 8.0
    hover_speed_m_s: float = 5.0
    vehicle_type: int = 2  # MAV_TYPE_QUADROTOR
    firmware_type: int = 12  # MAV_AUTOPILOT_PX4
    extra: dict = field(default_factory=dict, compare=False)  # geoFence, rallyPoints kept for export

    def waypoints(self) -> list[MissionItem]:
        return [i for i in self.items if i.is_nav and i.command != NAV_RETURN_TO_LAUNCH]


@dataclass(frozen=True, slots=True)
class PhotoTaken:
    """A photo the vehicle's camera says it took (CAMERA_IMAGE_CAPTURED): where, and whether it worked."""

    index: int  # the camera's image index, from 0
    latitude_deg: float
    longitude_deg: float
    absolute_altitude_m: float
    relative_altitude_m: float
    success: bool
    time_utc_us: int = 0
    file_url: str = ""
    kind = "photo"

    def describe(self) -> str:
        where = f"{self.latitude_deg:.6f}, {self.longitude_deg:.6f}"
        if not self.success:
            return f"photo {self.index + 1} failed (camera at {where})"
        return f"photo {self.index + 1} taken at {where} ({self.relative_altitude_m:.1f} m above home)"


@dataclass(frozen=True, slots=True)
class CaptureStatus:
    """The camera's capture status (CAMERA_CAPTURE_STATUS): video recording and for how long, photos taken."""

    recording: bool
    recording_time_s: float
    image_count: int
    kind = "video"

    def describe(self) -> str:
        if self.recording:
            m, s = divmod(int(self.recording_time_s), 60)
            return f"recording video {m}:{s:02d}"
        return f"not recording video (photos taken: {self.image_count})"


@dataclass(frozen=True, slots=True)
class MissionProgress:
    current: int
    total: int
    finished: bool


# ---------------------------------------------------------------- the protocol

@runtime_checkable
class VehicleLink(Protocol):
    """What the station needs of a vehicle. Altitudes: `relative` to home unless named `amsl`."""

    @property
    def state(self) -> VehicleState: ...

    async def connect(self, timeout_s: float = 10.0) -> None: ...

    async def close(self) -> None: ...

    def states(self) -> AsyncIterator[VehicleState]: ...

    def status_texts(self) -> AsyncIterator[str]: ...

    async def arm(self) -> None: ...

    async def disarm(self) -> None: ...

    async def takeoff(self, altitude_m: float | None = None) -> None: ...

    async def land(self) -> None: ...

    async def return_to_launch(self) -> None: ...

    async def hold(self) -> None: ...

    async def goto(self, latitude_deg: float, longitude_deg: float, altitude_amsl_m: float,
                   yaw_deg: float = float("nan")) -> None: ...

    async def upload_mission(self, plan: MissionPlan) -> None: ...

    async def download_mission(self) -> MissionPlan: ...

    async def start_mission(self) -> None: ...

    async def pause_mission(self) -> None: ...

    async def clear_mission(self) -> None: ...

    async def mission_progress(self) -> MissionProgress: ...

    async def gimbal_take_control(self) -> None: ...

    async def gimbal_release_control(self) -> None: ...

    async def set_gimbal(self, pitch_deg: float, yaw_deg: float = 0.0) -> None: ...

    async def point_gimbal_at(self, latitude_deg: float, longitude_deg: float, altitude_amsl_m: float) -> None: ...

    async def take_photo(self) -> None: ...

    async def start_video(self) -> None: ...

    async def stop_video(self) -> None: ...

    async def video_stream_uri(self) -> str: ...

    async def get_param(self, name: str) -> float: ...

    async def set_param(self, name: str, value: float) -> None: ...


# ---------------------------------------------------------------- plugins

def vehicle_plugins() -> dict[str, importlib.metadata.EntryPoint]:
    """Installed vehicle plugins by name."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def load_vehicle_plugin(name: str) -> Callable[..., VehicleLink]:
    """The factory for plugin `name` (an entry point name, or `module:attribute`)."""
    try:
        if ":" in name:
            module, _, attr = name.partition(":")
            return getattr(importlib.import_module(module), attr)
        plugins = vehicle_plugins()
        if name not in plugins:
            raise PluginError(f"no vehicle plugin '{name}' (installed: {', '.join(sorted(plugins)) or 'none'}; "
                              f"or name one as module:attribute)")
        return plugins[name].load()
    except PluginError:
        raise
    except Exception as e:  # a broken plugin must say so, not take the station down with a traceback
        raise PluginError(f"vehicle plugin '{name}' failed to load: {e}") from e


def open_vehicle(plugin: str, url: str, **options: Any) -> VehicleLink:
    factory = load_vehicle_plugin(plugin)
    try:
        link = factory(url, **options)
    except VehicleError:
        raise
    except Exception as e:
        raise PluginError(f"vehicle plugin '{plugin}' could not open '{url}': {e}") from e
    missing = [m for m in ("connect", "close", "states", "arm", "land") if not callable(getattr(link, m, None))]
    if missing:
        raise PluginError(f"vehicle plugin '{plugin}' lacks {', '.join(missing)} of VehicleLink")
    return link
