"""`gcs calibrate`: intrinsics from the simulated camera's views of a checkerboard; the file it writes is
what the station reads; bad input is refused with the reason."""
from __future__ import annotations

import dataclasses

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from drivers.calibration import CalibrationError, load_calibration
from drivers.sim.calibration_board import render_board
from fusion.types import CameraIntrinsics

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
K = CameraIntrinsics(640, 480, 520.0, 520.0, 322.0, 236.0)
POSES = [((0, 0, 0), (0, 0), 0.45), ((25, 0, 5), (0.12, 0.07), 0.5), ((-25, 10, 0), (-0.12, 0.07), 0.5),
         ((0, 30, -8), (0.12, -0.07), 0.55), ((10, -30, 10), (-0.12, -0.07), 0.5), ((-15, -20, 20), (-0.1, 0), 0.6),
         ((30, 20, 0), (0.1, 0), 0.55), ((-30, -10, -15), (0, 0.08), 0.5), ((20, -15, 30), (0, -0.08), 0.5)]


def gcs(*args):
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], cwd=ROOT, env=ENV, capture_output=True,
                          text=True, timeout=120)


def test_calibrate_a_folder_of_board_views(tmp_path):
    for i, (tilt, off, dist) in enumerate(POSES):
        img = render_board(K, tilt_deg=tilt, offset_m=off, distance_m=dist, k1=-0.08, seed=i)
        cv2.imwrite(str(tmp_path / f"view{i}.png"), img)
    out = tmp_path / "camera.json"
    r = gcs("calibrate", str(tmp_path), "-o", str(out), "--board", "9x6", "--square", "0.025")
    assert r.returncode == 0, r.stderr
    assert "9 views" in r.stdout
    c = load_calibration(out)
    k = c.intrinsics
    assert (k.width_px, k.height_px) == (640, 480)
    assert k.fx_px == pytest.approx(520.0, rel=0.02) and k.fy_px == pytest.approx(520.0, rel=0.02)
    assert k.cx_px == pytest.approx(322.0, abs=6) and k.cy_px == pytest.approx(236.0, abs=6)
    k1, k2, _, _, k3 = c.dist_coeffs[:5]
    for r in (0.3, 0.5):  # the barrel distortion the views had, 1 - 0.08 r^2, whatever the terms' split
        assert 1 + k1 * r**2 + k2 * r**4 + k3 * r**6 == pytest.approx(1 - 0.08 * r**2, abs=0.003)
    assert c.rms_px < 0.5


def test_calibrate_says_what_is_wrong(tmp_path):
    r = gcs("calibrate", str(tmp_path), "-o", str(tmp_path / "c.json"))
    assert r.returncode == 2 and "no pictures" in r.stderr
    cv2.imwrite(str(tmp_path / "blank.png"), render_board(K, distance_m=50.0))  # the board too far to see
    r = gcs("calibrate", str(tmp_path), "-o", str(tmp_path / "c.json"))
    assert r.returncode == 2 and "found in 0 of 1 views" in r.stderr
    r = gcs("calibrate", str(tmp_path), "-o", str(tmp_path / "c.json"), "--board", "nine")
    assert r.returncode == 2 and "COLSxROWS" in r.stderr


def test_calibration_files_opencv_yaml_and_json(tmp_path):
    yml = tmp_path / "cam.yml"
    fs = cv2.FileStorage(str(yml), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    import numpy as np

    fs.write("camera_matrix", np.array([[900.0, 0, 640], [0, 905.0, 360], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[-0.1, 0.01, 0, 0, 0]]))
    fs.release()
    c = load_calibration(yml)
    assert (c.intrinsics.fx_px, c.intrinsics.fy_px, c.intrinsics.cy_px) == (900.0, 905.0, 360.0)
    assert c.dist_coeffs[:2] == (-0.1, 0.01)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"camera_matrix": [[0, 0, 0], [0, 0, 0], [0, 0, 1]], "image_width": 10,
                               "image_height": 10}))
    with pytest.raises(CalibrationError, match="positive focal lengths"):
        load_calibration(bad)
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "none.json")
    bad.write_text("{")
    with pytest.raises(CalibrationError, match="not a calibration JSON"):
        load_calibration(bad)


def test_the_station_uses_the_calibration_file(tmp_path):
    from drivers.calibration import Calibration, save_calibration
    from drivers.vehicle_pose import geometry_from_config
    from gcs.config import load_config

    path = tmp_path / "cam.json"
    save_calibration(path, Calibration(K, (-0.1,), 0.2))
    geo = geometry_from_config(load_config(overrides=[f"camera.calibration={path}"]))
    # the lens' distortion travels with the intrinsics, so the ground projection undistorts
    assert geo.geometry.intrinsics == dataclasses.replace(K, dist_coeffs=(-0.1,)) == geo.calibrated


def test_calibrate_from_charuco_views_partial_ones_included(tmp_path):
    from fusion.calibration import Charuco

    board = Charuco((7, 5), 0.04, 0.03, "DICT_4X4_50")
    # the same poses as the checkerboard's, plus views with part of the board out of the picture
    from fusion.calibration import find_board, find_charuco

    poses = POSES + [((0, 0, 0), (0.3, 0.0), 0.45), ((10, 20, 0), (-0.36, 0.1), 0.5)]
    for i, (tilt, off, dist) in enumerate(poses):
        img = render_board(K, tilt_deg=tilt, offset_m=off, distance_m=dist * 1.4, k1=-0.08, seed=i, charuco=board)
        cv2.imwrite(str(tmp_path / f"view{i}.png"), img)
        if i >= len(POSES):  # part of the board out of the picture: no checkerboard, but ChArUco corners
            assert find_board(img, (6, 4)) is None and find_charuco(img, board.board()) is not None
    out = tmp_path / "camera.json"
    r = gcs("calibrate", str(tmp_path), "-o", str(out), "--charuco", "DICT_4X4_50", "--board", "7x5",
            "--square", "0.04", "--marker", "0.03")
    assert r.returncode == 0, r.stderr
    assert f"{len(poses)} views" in r.stdout
    c = load_calibration(out)
    k = c.intrinsics
    assert k.fx_px == pytest.approx(520.0, rel=0.02) and k.fy_px == pytest.approx(520.0, rel=0.02)
    assert k.cx_px == pytest.approx(322.0, abs=6) and k.cy_px == pytest.approx(236.0, abs=6)
    k1, k2, _, _, k3 = c.dist_coeffs[:5]
    for rr in (0.3, 0.5):
        assert 1 + k1 * rr**2 + k2 * rr**4 + k3 * rr**6 == pytest.approx(1 - 0.08 * rr**2, abs=0.005)
    # a wrong dictionary finds no board; bad board settings are refused
    r = gcs("calibrate", str(tmp_path), "-o", str(tmp_path / "x.json"), "--charuco", "DICT_6X6_250", "--square", "0.04")
    assert r.returncode == 2 and "ChArUco board of 7x5 squares (DICT_6X6_250) was found in 0 of" in r.stderr
    r = gcs("calibrate", str(tmp_path), "-o", str(tmp_path / "x.json"), "--charuco", "DICT_NOPE")
    assert r.returncode == 2 and "unknown ArUco dictionary 'DICT_NOPE'" in r.stderr
    r = gcs("calibrate", str(tmp_path), "-o", str(tmp_path / "x.json"), "--charuco", "DICT_4X4_50", "--marker", "0.05")
    assert r.returncode == 2 and "must be smaller than the squares" in r.stderr
