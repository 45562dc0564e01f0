"""Station stage: bus "frame" (latest wins) -> perception -> bus ("tracks", (frame, [TrackSnapshot]))
and ("detections", (frame, [Detection])), the detector's output the tracker was given (recorded, so
a review can re-run a tracker on a mission without the detector). "tracks" is the matched pair: a
frame with that frame's own tracks, what the posture stage reads and the web view draws.

Inference runs in a worker thread (the stack itself spreads over the cores), so the event loop keeps
serving telemetry and watches; while it works, newer frames replace older ones in the queue of one,
so the stage always processes the newest frame and never builds a backlog. The camera's motion since
the last processed frame is handed to the tracker (from the frames' camera poses, or from the
pictures' background when there are none: gcs/stages/geometry.FrameMotion), and with camera poses
each track gets its ground position (`TrackSnapshot.ground_en_m`, the box's foot point projected;
`ground.source`: through the camera pose, or ArUco ground markers, or none). With
`perception.fixed_lag_frames` = N > 0, "tracks" is fusion/fixed_lag.py's output, N frames late
("detections" and `station.state.tracks` stay those of the newest frame). The live Perception is
left in `station.ctx.perception` (the posture stage reads track histories from its
tracker) and per-frame stats in `station.state.stats["perception"]`.
"""
from __future__ import annotations

import asyncio
import dataclasses
import time

from gcs.perception import FIXED_LAG, Perception, PerceptionConfig, fixed_lag_tracker
from gcs.stages.geometry import FrameMotion, GroundPositions


async def perception_stage(station) -> None:
    sub = station.bus.subscribe("frame", policy="latest")
    # loading the models takes a second or more: not on the event loop
    lagged = fixed_lag_output(station.cfg, str(station.cfg.get("perception", {}).get("id_prefix", "")))
    pc = PerceptionConfig.from_settings(station.cfg)
    if lagged is not None:  # the fixed-lag output's own tracker settings, under the user's
        pc = dataclasses.replace(pc, tracker_params={
            **pc.tracker_params, **fixed_lag_tracker(lagged.params.lag),
            **station.cfg.get("perception", {}).get("tracker_params", {})})
    perception = await asyncio.to_thread(Perception, pc)
    station.ctx.perception = perception
    stats = station.state.stats.setdefault("perception", {})
    frames = 0
    t_start = time.monotonic()
    motion = FrameMotion(station)
    ground = GroundPositions(station.cfg)
    held: dict[int, object] = {}  # processed frame number -> frame, while its tracks are held back
    try:
        while not station.stopping:
            frame = await sub.get()
            t0 = time.monotonic()
            # the drone moves: tracks are carried by the ground's image motion since the last
            # processed frame (from the camera poses, or the pictures without them) before they are matched
            ego = await asyncio.to_thread(motion.between, frame, [t.box_xyxy for t in station.state.tracks])
            stats["ego_motion"] = motion.source
            dets, tracks = await asyncio.to_thread(_step, perception, frame.image, ego)
            tracks = ground(frame, tracks)
            frames += 1
            stats.update(frames=frames, dropped=sub.dropped, tracks=len(tracks),
                         latency_s=time.monotonic() - t0,
                         fps=frames / max(time.monotonic() - t_start, 1e-9))
            station.state.tracks = tracks
            station.bus.publish("detections", (frame, dets))
            if lagged is None:
                station.bus.publish("tracks", (frame, tracks))
                continue
            held[frames] = frame
            for k, snaps in lagged.observe(frames, perception.tracker, tracks):
                old = held.pop(k)
                station.bus.publish("tracks", (old, ground(old, snaps)))
    finally:
        sub.close()
        perception.close()
        station.ctx.perception = None


def fixed_lag_output(cfg: dict, id_prefix: str = ""):
    """The `perception.fixed_lag_frames` setting (0 or absent: off, "tracks" is the causal output
    of each frame; N > 0: "tracks" carries each processed frame N frames late, with the frames
    before a track's confirmation and the gaps that closed since, fusion/fixed_lag.py). Keep
    N / the processed frame rate <= 0.5 s: at 7 fps, 3."""
    import dataclasses

    from fusion.fixed_lag import FixedLagOutput

    n = cfg.get("perception", {}).get("fixed_lag_frames", 0)
    if not isinstance(n, int) or isinstance(n, bool) or n < 0:
        raise ValueError(f"perception.fixed_lag_frames must be a whole number of frames >= 0, got {n!r}")
    if n == 0:
        return None
    return FixedLagOutput(dataclasses.replace(FIXED_LAG, lag=n), id_prefix=id_prefix)


def _step(perception: Perception, image, ego):
    dets = perception.detect_frame(image)
    return dets, perception.track_frame(image, dets, ego_motion=ego)


stage = perception_stage
