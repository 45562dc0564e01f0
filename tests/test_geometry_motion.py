"""Without camera geometry: the camera's motion from the pictures keeps tracks through a pan; the video's
latency estimated from image motion against telemetry; the pilot is told there is no camera geometry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.ego_motion import image_motion
from fusion.ground import apply_homography
from fusion.sort import SortTracker
from fusion.types import CameraIntrinsics, CameraPose, Detection, Frame, StationState
from gcs.context import StationContext
from gcs.perception import ego_motion_from_poses

K = CameraIntrinsics.from_hfov(640, 360, 70.0)


@pytest.fixture(scope="module")
def world():
    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World

    return World(load_scenario("demo"), seed=3)


def pan(i: int) -> CameraPose:
    """Hovering south of the field at 20 m, panning 4 deg a frame (60 deg/s at 15 fps)."""
    return CameraPose(i / 15, 0.0, -22.0, 20.0, -30.0 + 4.0 * i, -50.0, 0.0, K)


def test_image_motion_is_the_grounds_motion(world):
    a, ta = world.render(pan(0), 5.0)
    b, _ = world.render(pan(1), 5.0 + 1 / 15)
    h = image_motion(a, b, exclude_boxes=[p.box_xyxy for p in ta.people])
    assert h is not None
    pts = np.array([[x, y] for x in (100, 320, 540) for y in (150, 250, 330)], float)
    want = apply_homography(ego_motion_from_poses(pan(0), pan(1)), pts)
    assert np.max(np.linalg.norm(apply_homography(h, pts) - want, axis=1)) < 3.0  # of a 12-30 px motion
    assert np.median(np.linalg.norm(want - pts, axis=1)) > 20  # a real pan, not a still


def test_no_motion_from_a_blank_picture():
    blank = np.full((360, 640, 3), 90, np.uint8)
    assert image_motion(blank, blank) is None


def _tracking_through_a_pan(world, ego: str) -> tuple[float, int, int]:
    """(share of the people in view held by a confirmed track, after the first 3 frames; track ids
    reported; people in view) over a fast pan, with the truth's boxes as detections."""
    tracker, prev, ids, held = SortTracker(), None, set(), []
    for i in range(14):
        img, truth = world.render(pan(i), 5.0 + i / 15)
        dets = [Detection(tuple(p.box_xyxy), 0.9) for p in truth.people if p.visible_fraction > 0.6]
        h = None
        if prev is not None and ego == "image":
            h = image_motion(prev[0], img, exclude_boxes=prev[1])
        snaps = tracker.update(dets, ego_motion=h)
        ids.update(s.track_id for s in snaps)
        if i >= 3 and dets:
            held.append(sum(s.time_since_update == 0 for s in snaps) / len(dets))
        prev = (img, [d.box_xyxy for d in dets])
    return float(np.mean(held)), len(ids), len(dets)


def test_tracks_survive_a_pan_with_image_ego_motion_and_not_without(world):
    held, ids, people = _tracking_through_a_pan(world, "image")
    held_without, _, _ = _tracking_through_a_pan(world, "none")
    assert people >= 2
    assert held >= 0.8 and ids <= people + 2  # (people enter and leave the view as it pans)
    assert held_without <= 0.3  # boxes that jump 20-30 px a frame lose their tracks without the camera's motion


def test_latency_estimated_from_image_motion_against_telemetry():
    from gcs.lab.benchmarks.geometry import estimate_latency

    est = estimate_latency(0.2, frames=30, seed=2)
    assert est is not None and est.pairs >= 10
    assert est.latency_s == pytest.approx(0.205, abs=0.02)  # 0.2 s capture + the least 5 ms of decoding


def test_the_pilot_sees_no_camera_geometry_and_fusion_is_on_postures_alone():
    from gcs.stages.web import ViewStateBuilder

    img = np.zeros((360, 640, 3), np.uint8)
    st = StationState(frame=Frame(1, 0.0, 0.0, img, None))
    assert "NO CAMERA GEOMETRY" in ViewStateBuilder().build(st, now_s=0.0, wall_offset_s=0.0).hud
    st = StationState(frame=Frame(1, 0.0, 0.0, img, CameraPose(0, 0, 0, 20, 0, -45, 0, K)))
    assert "NO CAMERA GEOMETRY" not in ViewStateBuilder().build(st, now_s=0.0, wall_offset_s=0.0).hud


def test_a_still_camera_hands_on_no_motion():
    from types import SimpleNamespace

    from gcs.stages.geometry import FrameMotion

    rng = np.random.default_rng(0)
    img = (rng.random((360, 640, 3)) * 255).astype(np.uint8)
    motion = FrameMotion(SimpleNamespace(ctx=StationContext()))
    assert motion.between(Frame(1, 0.0, 0.0, img)) is None
    assert motion.between(Frame(2, 0.1, 0.1, img.copy())) is None and motion.source == "none"
    shifted = np.roll(img, 5, axis=1)
    h = motion.between(Frame(3, 0.2, 0.2, shifted))
    assert motion.source == "image" and h[0, 2] == pytest.approx(5.0, abs=0.3)
    assert math.isfinite(h[1, 2])


def test_auto_latency_settles_on_the_true_latency_and_is_used():
    """video.latency_s = "auto": the station's own path (FramePoser + FrameMotion) learns 0.25 s while
    the drone yaws, starting from the 0.12 s default."""
    from types import SimpleNamespace

    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World
    from drivers.vehicle_pose import TelemetryGeometry
    from gcs.lab.benchmarks.geometry import _Drone, _frames, _scan
    from gcs.stages.geometry import FrameMotion, FramePoser

    rng = np.random.default_rng(4)
    drone = _Drone(_scan, alt_m=30.0, pitch_deg=-45.0, attitude_hz=50.0, duration_s=12.0, rng=rng,
                   width_px=640, height_px=360)
    world = World(load_scenario("demo"), seed=4)
    geo, poser = TelemetryGeometry(), FramePoser(0.12, estimate=True)
    station = SimpleNamespace(ctx=StationContext(vehicle=SimpleNamespace(camera_geometry=geo), frame_poser=poser))
    motion = FrameMotion(station)
    for arrival, t_cap in _frames(0.25, 12.0, rng):
        drone.feed(geo, arrival)
        image, truth = world.render(drone.true_camera(t_cap), t_cap)
        frame = poser.pose(geo, Frame(0, t_cap + 5000.0, arrival, image))
        motion.between(frame, [p.box_xyxy for p in truth.people])
        if not poser.estimating:
            break
    assert poser.stats["latency_estimated"], poser.stats
    assert poser.latency_s == pytest.approx(0.255, abs=0.02)
