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

from fusion.types import Frame

log = logging.getLogger("gcs.stages.geometry")
DEFAULT_LATENCY_S = 0.12


def video_latency_s(station) -> float:
    v = station.cfg.get("video", {}).get("latency_s", DEFAULT_LATENCY_S)
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"video.latency_s must be seconds (a number), got {v!r}") from None
    if not 0.0 <= v <= 5.0:
        raise ValueError(f"video.latency_s must be between 0 and 5 s, got {v:g}")
    return v


class FramePoser:
    """Per station: the video's latency, its capture clock, and how many frames got a pose."""

    def __init__(self, latency_s: float) -> None:
        from drivers.vehicle_pose import SenderClock

        self.latency_s = latency_s
        self.capture_clock = SenderClock()
        self.stats = {"with_pose": 0, "without_pose": 0, "from_frame": 0, "reason": "", "latency_s": latency_s}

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
    poser = station.resources.get("frame_poser")
    if poser is None:
        poser = station.resources["frame_poser"] = FramePoser(video_latency_s(station))
        station.state.stats["geometry"] = poser.stats
    return poser.pose(getattr(station.resources.get("vehicle"), "camera_geometry", None), frame)
