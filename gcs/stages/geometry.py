"""The camera pose of each frame, from the vehicle's MAVLink: the one path for the field and the simulator.

`with_camera_pose(station, frame)` is called by the video stages on every frame before it goes on the
bus. A frame that already carries a pose (a companion computer that composed it at capture, per
docs/protocol.md) keeps it; otherwise the vehicle link's camera geometry (drivers/vehicle_pose.py)
is asked for the pose at the frame's capture time on the station clock. That time is the frame's own
capture stamp (`t_capture_s`, on the sender's clock) mapped onto the station clock by the least
delayed frame seen (drivers.vehicle_pose.SenderClock), minus `video.latency_s`: the least time the
camera, encoder, link and decoder take between the shutter and the decoded picture. So frames that
queue behind a busy decoder keep their real capture times instead of taking the delay as motion. When
there is none (no telemetry yet, stale telemetry, no intrinsics) the frame goes on without a pose and
`station.state.stats["geometry"]` says why; the tracks of such frames get no ground positions.
"""
from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from fusion.types import Frame

log = logging.getLogger("gcs.stages.geometry")
DEFAULT_LATENCY_S = 0.12


def video_latency_s(station) -> tuple[float, bool]:
    """(latency, estimate it): `video.latency_s` seconds, or "auto" (start at the default, then the
    estimate from image motion against telemetry, fusion/ego_motion.py)."""
    v = station.cfg.get("video", {}).get("latency_s", DEFAULT_LATENCY_S)
    if v == "auto":
        return DEFAULT_LATENCY_S, True
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"video.latency_s must be seconds or \"auto\", got {v!r}") from None
    if not 0.0 <= v <= 5.0:
        raise ValueError(f"video.latency_s must be between 0 and 5 s, got {v:g}")
    return v, False


class FramePoser:
    """Per station: the video's latency, its capture clock, and how many frames got a pose."""

    def __init__(self, latency_s: float, *, estimate: bool = False) -> None:
        from drivers.vehicle_pose import SenderClock

        self.latency_s = latency_s
        self.estimating = estimate
        self.capture_clock = SenderClock()
        self.stats = {"with_pose": 0, "without_pose": 0, "from_frame": 0, "reason": "", "latency_s": latency_s,
                      "latency_estimated": False}

    def capture_time(self, frame: Frame) -> float:
        """The frame's capture time on the station clock."""
        if not math.isfinite(frame.t_capture_s):
            return frame.arrival_s - self.latency_s
        return self.capture_clock.station_time(frame.t_capture_s, frame.arrival_s) - self.latency_s

    def pose(self, geometry, frame: Frame) -> Frame:
        if frame.camera is not None:
            self.stats["from_frame"] += 1
            return frame
        if geometry is None:
            pose, why = None, "the vehicle link gives no camera geometry"
        else:
            h, w = frame.image.shape[:2]
            pose, why = geometry.locate(self.capture_time(frame), width_px=w, height_px=h)
        if pose is None:
            self.stats["without_pose"] += 1
            if why != self.stats["reason"]:
                log.info("frames have no camera pose: %s", why)
            self.stats["reason"] = why
            return frame
        self.stats["with_pose"] += 1
        self.stats["reason"] = ""
        return dataclasses.replace(frame, camera=pose)


def with_camera_pose(station, frame: Frame) -> Frame:
    poser = station.ctx.frame_poser
    if poser is None:
        latency, estimate = video_latency_s(station)
        poser = station.ctx.frame_poser = FramePoser(latency, estimate=estimate)
        station.state.stats["geometry"] = poser.stats
    return poser.pose(getattr(station.ctx.vehicle, "camera_geometry", None), frame)


class FrameMotion:
    """The camera's motion between two processed frames, for the tracker: from the two camera poses when
    both frames have one, else from the pictures (fusion.ego_motion.image_motion), so tracks survive a
    pan even with no camera geometry at all. With `video.latency_s = "auto"` it also feeds the latency
    estimator and, once the estimate is settled, sets the latency the frames' poses are taken at."""

    SETTLE_PAIRS = 40
    SETTLE_SPREAD_S = 0.03

    def __init__(self, station) -> None:
        self.station = station
        self.prev: Frame | None = None
        self.estimator = None
        self._pending: list[tuple] = []
        self.source = "none"  # where the last motion came from: pose, image or none

    def between(self, frame: Frame, boxes=()) -> "np.ndarray | None":
        from fusion.ego_motion import image_motion
        from gcs.perception import ego_motion_from_poses

        prev, self.prev = self.prev, frame
        if prev is None or prev.image.shape != frame.image.shape:
            self.source = "none"
            return None
        h = ego_motion_from_poses(prev.camera, frame.camera)
        poser = self.station.ctx.frame_poser
        estimating = poser is not None and poser.estimating and prev.camera is not None and frame.camera is not None
        if h is not None and not estimating:
            self.source = "pose"
            return h
        seen = image_motion(prev.image, frame.image, exclude_boxes=boxes)
        if estimating and seen is not None:
            self._estimate(poser, prev, frame, seen)
        if h is not None:
            self.source = "pose"
            return h
        if seen is not None and _still(seen, frame.image.shape):
            seen = None  # a camera that does not move (a mast, a tripod): no motion to hand on
        self.source = "image" if seen is not None else "none"
        return seen

    def _estimate(self, poser: FramePoser, prev: Frame, frame: Frame, seen) -> None:
        from fusion.ego_motion import LatencyEstimator

        geometry = getattr(self.station.ctx.vehicle, "camera_geometry", None)
        if geometry is None:
            return
        hgt, wid = frame.image.shape[:2]
        if self.estimator is None:
            self.estimator = LatencyEstimator(lambda t: geometry.locate(t, width_px=wid, height_px=hgt)[0])
        # a pair is scored once the telemetry after it is in (the slowest stream comes at 10 Hz)
        self._pending.append((poser.capture_time(prev) + poser.latency_s, poser.capture_time(frame) + poser.latency_s,
                              seen, wid, hgt))
        now = frame.arrival_s
        while self._pending and self._pending[0][1] < now - 0.6:
            self.estimator.add(*self._pending.pop(0))
        est = self.estimator.estimate()
        if est is not None and est.pairs >= self.SETTLE_PAIRS and est.spread_s <= self.SETTLE_SPREAD_S:
            poser.latency_s = max(0.0, est.latency_s)
            poser.estimating = False
            poser.stats.update(latency_s=round(poser.latency_s, 3), latency_estimated=True,
                               latency_spread_s=round(est.spread_s, 3), latency_pairs=est.pairs)
            log.info("video latency estimated at %.3f s (+-%.3f s, %d frame pairs): frames' poses use it",
                     poser.latency_s, est.spread_s, est.pairs)


def _still(h, shape, px: float = 0.5) -> bool:
    from fusion.ground import apply_homography

    hgt, wid = shape[:2]
    pts = np.array([[wid * x, hgt * y] for x in (0.2, 0.5, 0.8) for y in (0.2, 0.5, 0.8)])
    return float(np.max(np.linalg.norm(apply_homography(h, pts) - pts, axis=1))) < px


class GroundPositions:
    """Tracks' ground positions by `ground.source`: "telemetry" (the frame's camera pose), "aruco" (the
    homography from ground markers in the frame, fusion/aruco.py; `ground.markers` names their file),
    or "none". A frame without what its source needs gives tracks without ground positions."""

    def __init__(self, cfg: dict) -> None:
        g = cfg.get("ground", {})
        self.source = g.get("source", "telemetry")
        if self.source not in ("telemetry", "aruco", "none"):
            raise ValueError(f"ground.source '{self.source}' is not one of telemetry, aruco, none")
        self.dictionary = g.get("dictionary", "DICT_4X4_50")
        self.markers: dict[int, tuple[float, float]] = {}
        self.size_m: float | None = None
        if self.source == "aruco":
            self.markers, self.size_m = load_markers(g.get("markers", ""))
        self.frames_without = 0

    def __call__(self, frame: Frame, tracks: list) -> list:
        from gcs.perception import with_ground_positions

        if self.source == "telemetry":
            return with_ground_positions(tracks, frame.camera)
        if self.source == "none" or not tracks:
            return tracks
        from fusion.aruco import detect_markers, homography_from_markers, pixels_to_ground
        from fusion.ground import foot_point

        try:
            h = homography_from_markers(detect_markers(frame.image, dictionary=self.dictionary), self.markers,
                                        size_m=self.size_m)
        except ValueError:
            self.frames_without += 1
            return tracks
        en = pixels_to_ground(h, np.array([foot_point(t.box_xyxy) for t in tracks]))
        return [dataclasses.replace(t, ground_en_m=(float(e), float(n))) if np.isfinite([e, n]).all() else t
                for t, (e, n) in zip(tracks, en)]


def load_markers(path: str) -> tuple[dict[int, tuple[float, float]], float | None]:
    """({marker id: (east, north)}, size or None) from a markers file; ValueError saying what is wrong."""
    import json
    from pathlib import Path

    if not path:
        raise ValueError("ground.source = aruco needs ground.markers, a JSON file of the markers' positions")
    try:
        d = json.loads(Path(path).read_text())
        markers = {int(k): (float(v[0]), float(v[1])) for k, v in d["markers"].items()}
        size = d.get("size_m")
        size = None if size is None else float(size)
    except FileNotFoundError:
        raise ValueError(f"markers file not found: {path}") from None
    except (ValueError, KeyError, TypeError, IndexError) as e:
        raise ValueError(f"{path}: not a markers file ({e}); expected "
                         '{"size_m": 0.5, "markers": {"3": [east_m, north_m]}}') from None
    if len(markers) < (1 if size else 4):
        raise ValueError(f"{path}: {len(markers)} markers; four are needed (or one with size_m)")
    return markers, size
