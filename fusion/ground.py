"""Marker-less ground projection: pixels to ground-plane metres and back, from the camera pose.

Frames: the ground frame is local ENU (east, north, up metres). The camera pose (fusion.types.
CameraPose) gives its position and absolute orientation: yaw clockwise from north, pitch negative
looking down (-90 = nadir), roll right-side-down positive — vehicle attitude and gimbal composed.
Pixels are OpenCV's: u right, v down, origin at the top-left pixel corner; the camera frame is
x right, y down, z along the optical axis.

With a calibrated lens (intrinsics.dist_coeffs) a pixel is first undistorted onto the ideal pinhole
image (fusion/distortion.py) and a ground point's pixel is distorted the same way; the homography of
`ground_homography` is the pinhole part alone (a plane's image through a distorting lens is no
homography).

The ground is the plane up = pose.ground_up_m (home's plane unless the vehicle knew its height above
the ground); a `ground_up_m` argument is a height above that plane (a person's neck, say).

A pixel whose ray does not reach the ground in front of the camera (at or above the horizon) maps to
NaN, as does a ground point behind the camera; callers drop those.
"""
from __future__ import annotations

import math

import numpy as np

from fusion.types import CameraIntrinsics, CameraPose


def camera_rotation(pose: CameraPose) -> np.ndarray:
    """World-from-camera rotation: columns are the camera's x (right), y (down), z (forward) in ENU."""
    return rotation_from_angles(pose.yaw_deg, pose.pitch_deg, pose.roll_deg)


def rotation_from_angles(yaw_deg: float, pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """`camera_rotation` from the angles: yaw clockwise from north, pitch negative looking down, roll
    right-positive (fusion.types.CameraPose). The one camera rotation of the house: the ground
    projection, the simulator's renderer and the 3D scene all use it."""
    yaw, pitch, roll = (math.radians(float(a)) for a in (yaw_deg, pitch_deg, roll_deg))
    up = np.array([0.0, 0.0, 1.0])
    fwd_h = np.array([math.sin(yaw), math.cos(yaw), 0.0])  # level forward, yaw cw from north
    right = np.array([math.cos(yaw), -math.sin(yaw), 0.0])
    fwd = math.cos(pitch) * fwd_h + math.sin(pitch) * up
    down = -(-math.sin(pitch) * fwd_h + math.cos(pitch) * up)
    r = math.cos(roll) * right + math.sin(roll) * down
    d = math.cos(roll) * down - math.sin(roll) * right
    return np.stack([r, d, fwd], axis=1)


def _intrinsics(pose: CameraPose, intrinsics: CameraIntrinsics | None) -> CameraIntrinsics:
    k = intrinsics or pose.intrinsics
    if k is None:
        raise ValueError("ground projection needs camera intrinsics (pose.intrinsics or the argument)")
    return k


def pixel_rays(k: CameraIntrinsics, uv) -> np.ndarray:
    """(n, 2) pixels -> (n, 3) rays (x, y, 1) in the camera frame, through the lens' distortion."""
    from fusion.distortion import has_distortion, undistort

    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
    xy = np.stack([(uv[:, 0] - k.cx_px) / k.fx_px, (uv[:, 1] - k.cy_px) / k.fy_px], axis=1)
    if has_distortion(k.dist_coeffs):
        xy = undistort(xy, k.dist_coeffs)
    return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


def pixel_to_ground(pose: CameraPose, uv, *, intrinsics: CameraIntrinsics | None = None,
                    ground_up_m: float = 0.0) -> np.ndarray:
    """(n, 2) pixels -> (n, 2) ground (east, north) metres on the plane ground_up_m above the ground."""
    k = _intrinsics(pose, intrinsics)
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
    rays = pixel_rays(k, uv) @ camera_rotation(pose).T
    height = pose.up_m - pose.ground_up_m - ground_up_m
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -height / rays[:, 2]
    ok = (rays[:, 2] < -1e-9) & (s > 0) & np.isfinite(s)
    out = np.full((len(uv), 2), np.nan)
    out[ok, 0] = pose.east_m + s[ok] * rays[ok, 0]
    out[ok, 1] = pose.north_m + s[ok] * rays[ok, 1]
    return out


def ground_to_pixel(pose: CameraPose, en, *, intrinsics: CameraIntrinsics | None = None,
                    ground_up_m: float = 0.0) -> np.ndarray:
    """(n, 2) ground (east, north) metres -> (n, 2) pixels (NaN behind the camera)."""
    k = _intrinsics(pose, intrinsics)
    en = np.atleast_2d(np.asarray(en, dtype=np.float64))
    p = np.stack([en[:, 0] - pose.east_m, en[:, 1] - pose.north_m,
                  np.full(len(en), pose.ground_up_m + ground_up_m - pose.up_m)], axis=1)
    c = p @ camera_rotation(pose)  # camera coordinates (R^T p per row)
    from fusion.distortion import distort, has_distortion

    out = np.full((len(en), 2), np.nan)
    ok = c[:, 2] > 1e-9
    xy = c[ok, :2] / c[ok, 2:3]
    if has_distortion(k.dist_coeffs):
        xy = distort(xy, k.dist_coeffs)
    out[ok, 0] = k.fx_px * xy[:, 0] + k.cx_px
    out[ok, 1] = k.fy_px * xy[:, 1] + k.cy_px
    return out


def ground_homography(pose: CameraPose, *, intrinsics: CameraIntrinsics | None = None,
                      ground_up_m: float = 0.0) -> np.ndarray:
    """3x3 H with pixel ~ H @ (east, north, 1): the plane's image under the pose (for warping).

    Scaled so that H[2, 2] = 1, unless the ground origin lies on the camera's principal plane (its
    depth, H[2, 2], is 0): then scaled to unit norm, since a homography is defined up to scale."""
    k = _intrinsics(pose, intrinsics)
    r = camera_rotation(pose).T  # camera-from-world
    t = -r @ np.array([pose.east_m, pose.north_m, pose.up_m - pose.ground_up_m - ground_up_m])
    h = k.matrix() @ np.stack([r[:, 0], r[:, 1], t], axis=1)
    norm = float(np.linalg.norm(h))
    if abs(h[2, 2]) > 1e-9 * norm:
        return h / h[2, 2]
    return h / norm if norm > 0 else h


def foot_point(box_xyxy) -> tuple[float, float]:
    """Where a standing person touches the ground in the image: the bottom centre of the box."""
    x0, y0, x1, y1 = box_xyxy
    return (0.5 * (x0 + x1), float(y1))


def apply_homography(h: np.ndarray, pts) -> np.ndarray:
    """Map (n, 2) points through a 3x3 homography (NaN where the point goes to infinity)."""
    pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
    q = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ np.asarray(h, float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = q[:, :2] / q[:, 2:3]
    out[~np.isfinite(out).all(axis=1)] = np.nan
    return out
