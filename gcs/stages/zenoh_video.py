"""Station stage: the drone's camera over Zenoh -> bus "frame" (newest wins) and station.state.frame.

Wraps drivers.zenoh_video.ZenohVideoSource for `zenoh.drone_id` on the station's shared Zenoh session,
stamping frames on the station clock. It never ends on its own: a publisher that dies is reported
(log, `station.state.stats["video"]`, an Alert "video_lost" on the bus) and the stream resumes by
itself when it comes back.
"""
from __future__ import annotations

import asyncio
import time

from fusion.types import Alert
from gcs.stages._zenoh import acquire_session, release_session
from gcs.stages.geometry import with_camera_pose

STATS_S = 0.5


async def zenoh_video_stage(station) -> None:
    from drivers.zenoh_video import ZenohVideoSource

    session = acquire_session(station)
    drone_id = station.cfg.get("zenoh", {}).get("drone_id", "drone1")
    source = ZenohVideoSource(session, drone_id, clock=station.clock.now).start()
    raw = None
    rec = station.ctx.recorder
    if rec is not None and station.cfg.get("record", {}).get("raw_video", True):
        from gcs.recording.raw_video import RawVideoRecorder  # the drone's H.264 as MP4, not re-encoded

        raw = RawVideoRecorder(rec.path, fps_hint=float(station.cfg.get("video", {}).get("fps", 15.0)))
        source.on_encoded = raw.put
    was_connected, last_stats = False, 0.0
    try:
        while not station.stopping:
            frame = await asyncio.to_thread(source.read, STATS_S)
            if frame is not None:
                frame = with_camera_pose(station, frame)
                station.state.frame = frame
                station.bus.publish("frame", frame)
            now = time.monotonic()
            if now - last_stats >= STATS_S:
                last_stats = now
                stats = source.link_stats
                station.state.stats["video"] = stats
                connected = stats["online"] and not stats["stalled"]
                if was_connected and not connected:
                    station.bus.publish("alert", Alert(
                        station.clock.now(), "video_lost",
                        f"drone {drone_id} video " + ("publisher gone" if not stats["online"] else "stalled"),
                        subject=drone_id))
                was_connected = connected
    finally:
        station.state.stats["video"] = source.link_stats
        source.on_encoded = None
        source.close()
        if raw is not None:
            raw.close()
        release_session(station)


stage = zenoh_video_stage
