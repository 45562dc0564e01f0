"""Small frozen dataclasses that cross package borders.

fusion/ is the bottom layer (it imports nothing of ours), so the data types every stage exchanges live
here; drivers/ translate the outside world into them, gcs/ moves them between stages, ui/ renders them.
Units are in the names; times are seconds. `t_*` on the source's clock, `arrival_s` on the station's
monotonic clock.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

Posture = Literal["stand", "walk", "jump", "fall", "unknown"]
POSTURES: tuple[str, ...] = ("stand", "walk", "jump", "fall")  # the classes a model outputs
POSTURE_LABELS: tuple[str, ...] = POSTURES + ("unknown",)

FloatArray = npt.NDArray[np.float32]

# COCO-17 keypoint order, used by every skeleton in AeroTag.
COCO17: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)


# ---------------------------------------------------------------- the vehicle

@dataclass(frozen=True, slots=True)
class GeoPoint:
    latitude_deg: float
    longitude_deg: float
    absolute_altitude_m: float = 0.0


LandedState = Literal["unknown", "on_ground", "in_air", "taking_off", "landing"]


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the station knows of the vehicle at `arrival_s` (station clock)."""

    arrival_s: float = 0.0
    connected: bool = False
    armed: bool = False
    flight_mode: str = "UNKNOWN"
    landed_state: LandedState = "unknown"
    in_air: bool = False
    position: GeoPoint | None = None
    relative_altitude_m: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    battery_remaining_pct: float = float("nan")
    battery_voltage_v: float = float("nan")
    gps_fix: str = "NO_GPS"
    gps_satellites: int = 0
    home: GeoPoint | None = None
    mission_current: int = 0
    mission_total: int = 0
    gimbal_pitch_deg: float = 0.0
    gimbal_yaw_deg: float = 0.0  # relative to the vehicle's heading
    link_lost_s: float = 0.0  # seconds since the last heartbeat when the link is down
    radio_rssi_pct: float = float("nan")  # RADIO_STATUS rssi (0-254 scale) as %, NaN when not reported

    @property
    def ground_speed_m_s(self) -> float:
        n, e, _ = self.velocity_ned_m_s
        return float(np.hypot(n, e))


# ---------------------------------------------------------------- the camera

@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    # OpenCV's (k1, k2, p1, p2[, k3...]) on normalised coordinates (fusion/distortion.py); () = a pinhole
    dist_coeffs: tuple[float, ...] = ()

    @staticmethod
    def from_hfov(width_px: int, height_px: int, hfov_deg: float) -> "CameraIntrinsics":
        fx = (width_px / 2) / np.tan(np.radians(hfov_deg) / 2)
        return CameraIntrinsics(width_px, height_px, float(fx), float(fx), width_px / 2, height_px / 2)

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx_px, 0, self.cx_px], [0, self.fy_px, self.cy_px], [0, 0, 1]], float)


@dataclass(frozen=True, slots=True)
class CameraPose:
    """The camera in the local ground frame (ENU metres from the mission origin) at capture time.

    Angles are the camera's absolute orientation: yaw clockwise from north, pitch negative looking
    down (-90 = nadir), roll right-positive. Vehicle attitude and gimbal angles are already composed.
    """

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    yaw_deg: float
    pitch_deg: float
    roll_deg: float = 0.0
    intrinsics: CameraIntrinsics | None = None
    origin: GeoPoint | None = None
    # the ground plane's height in the same frame (0: home's plane; else from the vehicle's height above
    # the ground, a rangefinder or terrain data): fusion.ground projects onto it
    ground_up_m: float = 0.0


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One decoded video frame (BGR uint8)."""

    seq: int
    t_capture_s: float  # on the source's clock
    arrival_s: float  # on the station clock
    image: np.ndarray
    camera: CameraPose | None = None


# ---------------------------------------------------------------- perception

@dataclass(frozen=True, slots=True, eq=False)
class Detection:
    box_xyxy: tuple[float, float, float, float]
    score: float
    keypoints: np.ndarray | None = None  # (17, 3) x, y, score in pixels, COCO-17
    embedding: np.ndarray | None = None


@dataclass(frozen=True, slots=True, eq=False)
class TrackSnapshot:
    """A confirmed track as a tracker reports it after one update."""

    track_id: str
    box_xyxy: tuple[float, float, float, float]
    score: float
    age_frames: int
    hits: int
    time_since_update: int
    keypoints: np.ndarray | None = None  # (17, 3)
    ground_en_m: tuple[float, float] | None = None  # projected foot point, local ENU


# ---------------------------------------------------------------- watches

@dataclass(frozen=True, slots=True, eq=False)
class ImuBatch:
    """A batch of IMU samples from one watch. Sample k is at t_watch_s + k / rate_hz (watch clock)."""

    watch_id: str
    seq: int
    t_watch_s: float
    rate_hz: float
    acc_m_s2: np.ndarray  # (n, 3) specific force incl. gravity, watch frame
    gyro_rad_s: np.ndarray  # (n, 3)
    mag_ut: np.ndarray | None = None  # (n, 3) microtesla, or None
    arrival_s: float = 0.0
    battery_pct: float = float("nan")

    @property
    def n(self) -> int:
        return int(self.acc_m_s2.shape[0])


@dataclass(frozen=True, slots=True)
class WatchProfile:
    watch_id: str
    consent: bool
    name: str | None = None
    age: int | None = None
    role: str | None = None


@dataclass(frozen=True, slots=True)
class WatchStatus:
    watch_id: str
    online: bool
    last_seen_s: float
    battery_pct: float = float("nan")


# ---------------------------------------------------------------- posture and identity

@dataclass(frozen=True, slots=True)
class PostureEstimate:
    t_s: float
    src: Literal["video", "watch"]
    subject_id: str  # track id or watch id
    posture: str  # one of POSTURE_LABELS
    probs: tuple[float, ...] = field(default=())  # in POSTURES order, empty when hard-labelled
    # What identity fusion needs besides the posture, carried here so that it reads this one stream:
    # video: the track's ground position (local ENU m) at t_s, and the fusion step's time (the
    # emission's newest frame on the station clock); watch: the motion features of its IMU batch
    # nearest t_s (fusion.motion) and the station-clock time the watch's t_s corresponds to.
    en_m: tuple[float, float] | None = None
    t_step_s: float | None = None
    acc_lin_m_s2: float | None = None
    heading_deg: float | None = None
    arrival_s: float | None = None
    emission: int = 0  # the posture engine's emission number: its video estimates make one fusion step
    yaw_rate_deg_s: float | None = None  # watch: the gyro's turn rate about gravity (fusion.motion_terms)


@dataclass(frozen=True, slots=True)
class Tag:
    """The station's belief about one video track at time t_s."""

    t_s: float
    track_id: str
    watch_id: str | None  # None = unknown
    confidence: float
    state: Literal["tagged", "tentative", "unknown"] = "unknown"


# ---------------------------------------------------------------- the station's state

# What the station alerts the pilot about (gcs/stages/alerts.py raises the first five; other stages the rest).
AlertKind = Literal["fall", "unknown_person", "watch_offline", "link_lost", "no_go_zone", "link_restored",
                    "low_battery", "gps_lost", "command_failed", "pilot_control", "vehicle_message", "video_lost",
                    "recording_stopped", "data_dropped", "previous_crash", "geofence_breach"]
# What the pilot can ask of the station (ui/controls.py, the web view; the vehicle stage carries them out).
IntentName = Literal["arm", "disarm", "takeoff", "land", "rtl", "hold", "goto", "mission_start", "mission_pause",
                     "mission_upload", "gimbal", "point_at", "follow", "photo", "video_start", "video_stop",
                     "ack_alert",
                     # pilot commands (gcs/stages/pilot_commands.py; docs/webview.md, "Intents")
                     "roi", "add_waypoint", "set_altitude", "set_speed", "set_mode", "params_refresh",
                     "param_set", "params_import", "fence_upload", "fence_download", "manual_control",
                     "manual_stop"]


@dataclass(frozen=True, slots=True)
class Alert:
    t_s: float
    kind: AlertKind
    message: str  # no profile data beyond what the pilot may see
    subject: str = ""  # track or watch id
    position_en_m: tuple[float, float] | None = None
    id: int = 0  # 0 until the alerts stage (gcs/stages/alerts.py) numbers it
    severity: Literal["info", "warning", "critical"] = "warning"
    acknowledged_s: float | None = None  # station clock; set by the alerts stage on ack_alert
    acknowledged_by: str = ""  # who acknowledged, e.g. "pilot@127.0.0.1"


@dataclass(frozen=True, slots=True)
class Intent:
    """A request from the pilot (web view) to the station: name + arguments."""

    name: IntentName
    args: dict = field(default_factory=dict)
    origin: str = "ui"


@dataclass
class StationState:
    """The latest of everything, for the UI and status lines. Written only from the loop thread."""

    vehicle: VehicleState = field(default_factory=VehicleState)
    frame: Frame | None = None
    tracks: list[TrackSnapshot] = field(default_factory=list)
    watches: dict[str, WatchStatus] = field(default_factory=dict)
    profiles: dict[str, WatchProfile] = field(default_factory=dict)
    tags: dict[str, Tag] = field(default_factory=dict)
    alerts: list[Alert] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
