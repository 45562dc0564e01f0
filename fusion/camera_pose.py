"""The camera's pose at a frame's capture time, from the vehicle's telemetry and the gimbal's attitude.

Pure maths over time-stamped samples: the drivers translate MAVLink (GLOBAL_POSITION_INT,
ATTITUDE_QUATERNION, GIMBAL_DEVICE_ATTITUDE_STATUS, CAMERA_INFORMATION) into the samples below,
stamped on the station clock; `CameraGeometry.locate(t)` interpolates each stream at `t` (position
linearly, rotations by quaternion slerp) and composes vehicle x gimbal x camera into a `CameraPose`.

Frames. Quaternions are MAVLink's: (w, x, y, z), the rotation from the body frame (FRD: forward,
right, down) to the local NED frame. A gimbal's frame is the camera's: its x is the optical axis,
y the image's right, z the image's down. CameraPose's (yaw, pitch, roll) are the ZYX Euler angles of
that frame in NED, which is exactly the convention fusion.ground.camera_rotation reads back.

Gimbal frames (MAVLink GIMBAL_DEVICE_ATTITUDE_STATUS): with YAW_IN_EARTH_FRAME the quaternion is
absolute; with YAW_IN_VEHICLE_FRAME (or neither flag and no YAW_LOCK) its yaw is relative to the
vehicle's heading while roll and pitch stay earth-referenced, so the absolute orientation is
q_yaw(vehicle heading) * q_gimbal. A camera without a gimbal is fixed to the body:
q_vehicle * q_mount.

Height above the ground. A downward rangefinder (DISTANCE_SENSOR) or the autopilot's terrain data
(TERRAIN_REPORT) say how far the vehicle is above the ground under it; where one of them has a sample
within `agl_hold_s` of the frame, the ground plane is put that far below the vehicle
(CameraPose.ground_up_m) instead of at home's height, so that a take-off from a roof or a hill does
not put everyone metres off. The field is taken to be flat and level with the ground under the vehicle.

A pose is given only when every stream it needs has samples on both sides of `t` no further apart
than `max_gap_s`, or a sample within `max_hold_s` of `t` at the ends of a stream (past the newest,
extrapolated from the last two): stale telemetry gives no pose (and a reason), never an old one
passed off as current.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from fusion.types import CameraIntrinsics, CameraPose, GeoPoint

EARTH_RADIUS_M = 6378137.0  # the sphere the rest of AeroTag uses for local ENU
Quat = tuple[float, float, float, float]


# ---------------------------------------------------------------- quaternions

def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """ZYX (yaw, then pitch, then roll) Euler angles as a body-to-NED quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """a * b: first b, then a (for frame rotations: a maps b's parent frame onward)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_normalized(q) -> Quat | None:
    """q scaled to unit norm; None when it is not a rotation (NaN, infinite, or far from unit norm:
    a corrupted or uninitialised field, which MAVLink senders fill with zeros or NaN)."""
    try:
        w, x, y, z = (float(v) for v in q)
    except (TypeError, ValueError):
        return None
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or abs(n - 1.0) > 0.1:
        return None
    return (w / n, x / n, y / n, z / n)


def slerp(q0: Quat, q1: Quat, f: float) -> Quat:
    """The rotation a fraction f of the way from q0 to q1 along the shorter arc (f > 1 goes on along it)."""
    a, b = np.asarray(q0, float), np.asarray(q1, float)
    dot = float(a @ b)
    if dot < 0.0:  # q and -q are the same rotation: take the short way
        b, dot = -b, -dot
    if dot > 1.0 - 1e-12:  # the same rotation: sin(theta) would vanish
        q = a + f * (b - a)
    else:
        theta = math.acos(min(1.0, dot))
        q = (math.sin((1 - f) * theta) * a + math.sin(f * theta) * b) / math.sin(theta)
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in q)


def quat_to_matrix(q: Quat) -> np.ndarray:
    """The 3x3 rotation matrix of q: columns are the body axes in the parent frame."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def euler_from_quat(q: Quat) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in degrees of a body-to-NED quaternion, yaw in [0, 360).

    At pitch -90 / +90 (a nadir camera) yaw and roll turn about the same axis; the rotation is then
    given to yaw alone, roll 0, so the angles still rebuild the same rotation."""
    r = quat_to_matrix(q)
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if abs(r[2, 0]) < 1.0 - 1e-9:
        yaw = math.atan2(r[1, 0], r[0, 0])
        roll = math.atan2(r[2, 1], r[2, 2])
    else:
        roll = 0.0
        yaw = math.atan2(-r[0, 1], r[1, 1])  # with roll 0 the body y axis alone fixes the heading
    return math.degrees(yaw) % 360.0, math.degrees(pitch), math.degrees(roll)


def yaw_of(q: Quat) -> float:
    """The heading (radians) of a body-to-NED quaternion."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


# ---------------------------------------------------------------- local frame

def geodetic_to_enu(origin: GeoPoint, latitude_deg: float, longitude_deg: float) -> tuple[float, float]:
    """(east, north) metres of a point from `origin`, on the local tangent plane."""
    north = math.radians(latitude_deg - origin.latitude_deg) * EARTH_RADIUS_M
    east = (math.radians(longitude_deg - origin.longitude_deg) * EARTH_RADIUS_M
            * math.cos(math.radians(origin.latitude_deg)))
    return east, north


def intrinsics_from_sensor(focal_length_mm: float, sensor_width_mm: float, sensor_height_mm: float,
                           width_px: int, height_px: int) -> CameraIntrinsics | None:
    """Pinhole intrinsics from CAMERA_INFORMATION's lens and sensor (square pixels, centred principal
    point); None when a field is missing, zero or absurd, as many cameras leave them."""
    vals = (focal_length_mm, sensor_width_mm, width_px, height_px)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in vals):
        return None
    if not (0.5 <= focal_length_mm <= 2000 and 0.5 <= sensor_width_mm <= 100 and width_px <= 20000
            and height_px <= 20000):
        return None
    fx = focal_length_mm / sensor_width_mm * width_px
    return CameraIntrinsics(int(width_px), int(height_px), fx, fx, width_px / 2, height_px / 2)


def scaled_intrinsics(k: CameraIntrinsics, width_px: int, height_px: int) -> CameraIntrinsics:
    """k for a video of another resolution: the stream scales the sensor's picture (same field of
    view horizontally; vertically what the aspect ratio keeps, centred)."""
    if (k.width_px, k.height_px) == (width_px, height_px):
        return k
    s = width_px / k.width_px
    return CameraIntrinsics(width_px, height_px, k.fx_px * s, k.fy_px * s,
                            k.cx_px * s, k.cy_px * s + (height_px - k.height_px * s) / 2, k.dist_coeffs)


# ---------------------------------------------------------------- samples and buffers

@dataclass(frozen=True, slots=True)
class PositionSample:
    t_s: float
    east_m: float
    north_m: float
    up_m: float  # above home (the ground plane of the local frame)


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    t_s: float
    q: Quat  # body-to-NED


@dataclass(frozen=True, slots=True)
class HeightSample:
    t_s: float
    agl_m: float  # the vehicle's height above the ground under it (vertical)


@dataclass(frozen=True, slots=True)
class GimbalSample:
    t_s: float
    q: Quat  # camera-to-NED (earth_frame) or camera-to-heading frame
    earth_frame: bool


class SampleBuffer:
    """Time-ordered samples of one stream, kept for `horizon_s` behind the newest."""

    def __init__(self, horizon_s: float = 5.0) -> None:
        self.horizon_s = horizon_s
        self._t: list[float] = []
        self._v: list = []

    def __len__(self) -> int:
        return len(self._t)

    def add(self, sample) -> None:
        t = sample.t_s
        if self._t and t <= self._t[-1]:
            i = bisect.bisect_left(self._t, t)
            if i < len(self._t) and self._t[i] == t:
                self._v[i] = sample  # a repeat of the same instant: the newer wins
                return
            self._t.insert(i, t)
            self._v.insert(i, sample)
        else:
            self._t.append(t)
            self._v.append(sample)
        cut = bisect.bisect_left(self._t, self._t[-1] - self.horizon_s)
        if cut:
            del self._t[:cut], self._v[:cut]

    def clear(self) -> None:
        self._t.clear()
        self._v.clear()

    @property
    def newest(self):
        return self._v[-1] if self._v else None

    def bracket(self, t_s: float, *, max_gap_s: float, max_hold_s: float):
        """(a, b, f) with a, b the samples around t and f its fraction between them, or a string
        saying why not. Within max_hold_s past the newest sample, a and b are the last two and f > 1
        (extrapolation at their rate); before the oldest, a is b."""
        if not self._t:
            return "no samples"
        i = bisect.bisect_right(self._t, t_s)
        if i == 0:
            if self._t[0] - t_s <= max_hold_s:
                return self._v[0], self._v[0], 0.0
            return f"{self._t[0] - t_s:.2f} s before the first sample"
        if i == len(self._t):
            if t_s - self._t[-1] > max_hold_s:
                return f"stale ({t_s - self._t[-1]:.2f} s since the last sample)"
            if len(self._t) >= 2 and 0 < self._t[-1] - self._t[-2] <= max_hold_s:
                # past the newest sample: go on as the last two did (f > 1 extrapolates)
                return self._v[-2], self._v[-1], (t_s - self._t[-2]) / (self._t[-1] - self._t[-2])
            return self._v[-1], self._v[-1], 0.0
        t0, t1 = self._t[i - 1], self._t[i]
        if t1 - t0 > max_gap_s:
            return f"a {t1 - t0:.2f} s gap in the samples"
        return self._v[i - 1], self._v[i], (t_s - t0) / (t1 - t0)


# ---------------------------------------------------------------- composing the pose

@dataclass(frozen=True, slots=True)
class GeometrySettings:
    """max_gap_s: the widest gap between two samples that is interpolated across; max_hold_s: how
    far past a stream's newest (or before its oldest) sample its value still holds; mount: the
    camera's fixed (pitch, yaw) degrees on the body when there is no gimbal, None = a gimbal is
    needed; mount_up_m: the camera's height above the vehicle's reported position; agl_hold_s: how
    far a height-above-ground sample holds (beyond: home's plane again)."""

    max_gap_s: float = 1.0
    max_hold_s: float = 0.25
    mount: tuple[float, float] | None = None
    mount_up_m: float = 0.0
    horizon_s: float = 5.0
    agl_hold_s: float = 0.5  # how old a height above ground may be and still set the ground plane
    max_range_tilt_deg: float = 30.0  # a body-fixed rangefinder tilted further hits the ground off to the side


class CameraGeometry:
    """Buffers of position, attitude and gimbal attitude; `locate(t)` gives the camera's pose at t."""

    def __init__(self, settings: GeometrySettings | None = None) -> None:
        self.settings = s = settings or GeometrySettings()
        self.position = SampleBuffer(s.horizon_s)
        self.attitude = SampleBuffer(s.horizon_s)
        self.gimbal = SampleBuffer(s.horizon_s)
        self.heights = {"rangefinder": SampleBuffer(s.horizon_s), "terrain": SampleBuffer(s.horizon_s)}
        self.ground_source = "home"  # where the last pose's ground plane came from
        self.origin: GeoPoint | None = None
        self.intrinsics: CameraIntrinsics | None = None

    def set_origin(self, origin: GeoPoint) -> None:
        """The local frame's origin (home). A new home moves the frame: older positions are void."""
        if self.origin is not None and origin != self.origin:
            self.position.clear()
        self.origin = origin

    def add_position(self, s: PositionSample) -> None:
        self.position.add(s)

    def add_attitude(self, s: AttitudeSample) -> None:
        self.attitude.add(s)

    def add_gimbal(self, s: GimbalSample) -> None:
        self.gimbal.add(s)

    def add_height(self, source: str, s: HeightSample) -> None:
        self.heights[source].add(s)

    def add_range(self, t_s: float, distance_m: float) -> str:
        """A body-fixed downward rangefinder's reading: its vertical height from the attitude at t_s.
        "" when taken, else why not (no attitude then, tilted too far)."""
        a = self._at(self.attitude, t_s)
        if isinstance(a, str):
            return f"no attitude at the reading ({a})"
        down = quat_to_matrix(slerp(a[0].q, a[1].q, min(1.0, a[2])))[2, 2]  # body z's share of NED down
        if down < math.cos(math.radians(self.settings.max_range_tilt_deg)):
            return f"tilted {math.degrees(math.acos(max(-1.0, min(1.0, down)))):.0f} deg"
        self.heights["rangefinder"].add(HeightSample(t_s, distance_m * down))
        return ""

    def _agl(self, t_s: float) -> tuple[float, str] | None:
        hold = self.settings.agl_hold_s
        for source in ("rangefinder", "terrain"):
            b = self.heights[source].bracket(t_s, max_gap_s=2 * hold, max_hold_s=hold)
            if not isinstance(b, str):
                f = min(1.0, max(0.0, b[2]))
                return b[0].agl_m + f * (b[1].agl_m - b[0].agl_m), source
        return None

    def _at(self, buf: SampleBuffer, t_s: float):
        s = self.settings
        return buf.bracket(t_s, max_gap_s=s.max_gap_s, max_hold_s=s.max_hold_s)

    def locate(self, t_s: float, *, intrinsics: CameraIntrinsics | None = None) -> tuple[CameraPose | None, str]:
        """(pose, "") or (None, why): the camera's pose at station time t_s."""
        if not math.isfinite(t_s):
            return None, "no capture time"
        k = intrinsics or self.intrinsics
        if k is None:
            return None, "no camera intrinsics (CAMERA_INFORMATION or a calibration file)"
        p = self._at(self.position, t_s)
        if isinstance(p, str):
            return None, f"position: {p}"
        a = self._at(self.attitude, t_s)
        if isinstance(a, str):
            return None, f"attitude: {a}"
        q_vehicle = slerp(a[0].q, a[1].q, a[2])
        if len(self.gimbal):
            g = self._at(self.gimbal, t_s)
            if isinstance(g, str):
                return None, f"gimbal: {g}"
            if g[0].earth_frame != g[1].earth_frame:  # the gimbal switched frames: take the nearer
                g = (g[0], g[0], 0.0) if g[2] < 0.5 else (g[1], g[1], 0.0)
            q_g = slerp(g[0].q, g[1].q, g[2])
            if g[0].earth_frame:
                q_cam = q_g
            else:
                q_cam = quat_multiply(quat_from_euler(0.0, 0.0, yaw_of(q_vehicle)), q_g)
        elif self.settings.mount is not None:
            pitch, yaw = self.settings.mount
            q_cam = quat_multiply(q_vehicle, quat_from_euler(0.0, math.radians(pitch), math.radians(yaw)))
        else:
            return None, "no gimbal attitude (and no fixed camera mount configured)"
        p0, p1, f = p
        east = p0.east_m + f * (p1.east_m - p0.east_m)
        north = p0.north_m + f * (p1.north_m - p0.north_m)
        vehicle_up = p0.up_m + f * (p1.up_m - p0.up_m)
        agl = self._agl(t_s)
        ground_up, self.ground_source = (0.0, "home") if agl is None else (vehicle_up - agl[0], agl[1])
        yaw, pitch, roll = euler_from_quat(q_cam)
        return CameraPose(t_s, east, north, vehicle_up + self.settings.mount_up_m, yaw, pitch, roll, k, self.origin,
                          ground_up), ""

    def pose_at(self, t_s: float, *, intrinsics: CameraIntrinsics | None = None) -> CameraPose | None:
        return self.locate(t_s, intrinsics=intrinsics)[0]
