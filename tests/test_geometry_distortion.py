"""Lens distortion in the ground projection: a calibrated lens' pixels land where the ground is."""
import dataclasses
import json

import numpy as np
import pytest

from fusion.distortion import distort, undistort
from fusion.ground import ground_to_pixel, pixel_to_ground
from fusion.types import CameraIntrinsics, CameraPose

DIST = (-0.28, 0.09, 0.0012, -0.0008, -0.012)  # a wide action-camera lens, OpenCV order
K = CameraIntrinsics(1280, 720, 900.0, 905.0, 650.0, 350.0, DIST)
POSE = CameraPose(0.0, 3.0, -2.0, 30.0, 40.0, -45.0, 2.0, K)


def _ground_grid():
    # ground points that fill the picture, found through the pinhole part (their pixels are then distorted)
    uv = np.array([[u, v] for u in np.linspace(20, 1260, 9) for v in np.linspace(20, 700, 7)])
    return pixel_to_ground(dataclasses.replace(POSE, intrinsics=dataclasses.replace(K, dist_coeffs=())), uv)


def test_projection_matches_opencv_with_distortion():
    import cv2

    from fusion.ground import camera_rotation

    en = _ground_grid()
    pts = np.concatenate([en, np.zeros((len(en), 1))], axis=1)
    r_cw = camera_rotation(POSE).T
    t = -r_cw @ np.array([POSE.east_m, POSE.north_m, POSE.up_m])
    ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(r_cw)[0], t, K.matrix(), np.array(DIST))
    ours = ground_to_pixel(POSE, en)
    assert np.max(np.abs(ours - ref.reshape(-1, 2))) < 1e-6


def test_distorted_pixels_map_back_to_their_ground_point():
    en = _ground_grid()
    uv = ground_to_pixel(POSE, en)
    back = pixel_to_ground(POSE, uv)
    assert np.nanmax(np.linalg.norm(back - en, axis=1)) < 1e-3
    # the same pixels read as a pinhole camera would put people metres off at the picture's edge
    pinhole = pixel_to_ground(dataclasses.replace(POSE, intrinsics=dataclasses.replace(K, dist_coeffs=())), uv)
    assert np.nanmax(np.linalg.norm(pinhole - en, axis=1)) > 5.0


def test_undistort_inverts_distort():
    rng = np.random.default_rng(3)
    xy = rng.uniform([-0.7, -0.4], [0.7, 0.4], (200, 2))
    d = distort(xy, DIST)
    np.testing.assert_allclose(undistort(d, DIST), xy, atol=1e-7)


def test_a_point_the_model_cannot_invert_is_nan_not_a_wrong_place():
    # far outside the calibrated field the strong barrel model folds back: no ground position from it
    out = undistort(np.array([[5.0, 4.0], [0.1, 0.1]]), (-0.5, 0.0, 0.0, 0.0, 0.0))
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()


def test_calibration_file_distortion_reaches_the_pose(tmp_path):
    from drivers.vehicle_pose import geometry_from_config
    from fusion.camera_pose import scaled_intrinsics

    f = tmp_path / "cam.json"
    f.write_text(json.dumps({"camera_matrix": K.matrix().tolist(), "dist_coeffs": list(DIST),
                             "image_width": 1280, "image_height": 720}))
    geo = geometry_from_config({"camera": {"calibration": str(f)}})
    assert geo.geometry.intrinsics.dist_coeffs == pytest.approx(DIST)
    # a stream at another resolution keeps the lens (distortion lives in normalised coordinates)
    assert scaled_intrinsics(geo.geometry.intrinsics, 640, 360).dist_coeffs == pytest.approx(DIST)
