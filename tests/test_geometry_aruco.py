"""ground.source = "aruco": tracks' ground positions from ground markers rendered into the simulated
camera's frame, without any camera pose; bad marker files are refused with the reason."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from fusion.aruco import marker_image
from fusion.ground import foot_point, ground_homography
from fusion.types import CameraIntrinsics, CameraPose, Frame, TrackSnapshot
from gcs.config import load_config
from gcs.stages.geometry import GroundPositions

K = CameraIntrinsics.from_hfov(1280, 720, 70.0)
MARKERS = {3: (-6.0, 4.0), 7: (6.0, 4.0), 11: (6.0, -6.0), 19: (-6.0, -6.0)}
SIZE_M = 1.0


def lay_markers(image: np.ndarray, pose: CameraPose) -> np.ndarray:
    """Paint north-up markers flat on the ground into the picture, through the true camera pose."""
    out = image.copy()
    g2p = ground_homography(pose)
    for mid, (e, n) in MARKERS.items():
        px = 200
        tex = cv2.cvtColor(marker_image(mid, px, border_px=40), cv2.COLOR_GRAY2BGR)
        side = px + 80
        m_per_px = SIZE_M * side / px / side
        # texture pixel (u, v) -> ground: u east from the quiet zone's west edge, v south from its north edge
        half = SIZE_M * side / px / 2
        t2g = np.array([[m_per_px, 0, e - half], [0, -m_per_px, n + half], [0, 0, 1]])
        h = g2p @ t2g
        warped = cv2.warpPerspective(tex, h, (image.shape[1], image.shape[0]), flags=cv2.INTER_LINEAR)
        mask = cv2.warpPerspective(np.full(tex.shape[:2], 255, np.uint8), h, (image.shape[1], image.shape[0]))
        out[mask > 0] = warped[mask > 0]
    return out


def test_aruco_ground_positions_match_the_truth_without_a_camera_pose(tmp_path):
    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World

    world = World(load_scenario("demo"), seed=1)
    pose = CameraPose(0.0, 0.0, -22.0, 18.0, 0.0, -40.0, 0.0, K)
    image, truth = world.render(pose, 5.0)
    image = lay_markers(image, pose)
    path = tmp_path / "markers.json"
    path.write_text(json.dumps({"size_m": SIZE_M, "markers": {str(k): v for k, v in MARKERS.items()}}))
    ground = GroundPositions(load_config(overrides=["ground.source=aruco", f"ground.markers={path}"]))
    people = [p for p in truth.people if p.visible_fraction > 0.5]
    assert len(people) >= 2
    tracks = [TrackSnapshot(f"t{i}", tuple(p.box_xyxy), 0.9, 5, 5, 0) for i, p in enumerate(people)]
    got = ground(Frame(1, 8.0, 8.0, image, None), tracks)  # no camera pose at all
    from fusion.ground import pixel_to_ground

    for t, p in zip(got, people):
        assert t.ground_en_m is not None
        through_true = pixel_to_ground(pose, [foot_point(p.box_xyxy)])[0]
        assert np.hypot(*(np.array(t.ground_en_m) - through_true)) < 0.15  # the markers' plane is the ground's
    blank = np.full_like(image, 90)
    assert all(t.ground_en_m is None for t in ground(Frame(2, 8.1, 8.1, blank, None), tracks))
    assert ground.frames_without == 1


def test_ground_source_settings_are_checked(tmp_path):
    with pytest.raises(ValueError, match="not one of telemetry, aruco, none"):
        GroundPositions(load_config(overrides=["ground.source=lidar"]))
    with pytest.raises(ValueError, match="needs ground.markers"):
        GroundPositions(load_config(overrides=["ground.source=aruco"]))
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps({"markers": {"1": [0, 0]}}))
    with pytest.raises(ValueError, match="four are needed"):
        GroundPositions(load_config(overrides=["ground.source=aruco", f"ground.markers={bad}"]))
    bad.write_text("[]")
    with pytest.raises(ValueError, match="not a markers file"):
        GroundPositions(load_config(overrides=["ground.source=aruco", f"ground.markers={bad}"]))
    none = GroundPositions(load_config(overrides=["ground.source=none"]))
    tr = [TrackSnapshot("t1", (0, 0, 10, 10), 0.9, 1, 1, 0)]
    pose = CameraPose(0.0, 0.0, 0.0, 10.0, 0.0, -90.0, 0.0, K)
    assert none(Frame(1, 0, 0, np.zeros((720, 1280, 3), np.uint8), pose), tr)[0].ground_en_m is None
