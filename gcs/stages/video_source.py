"""Station stage: `video.source` (a file, or an RTSP/UDP/HTTP stream; `gcs fly --video URL`) -> bus
"frame" (newest wins) and station.state.frame.

drivers.video.open_source reads in a worker thread (drivers.video.aframes); files are paced at their
own frame rate (realtime) so perception sees a live-like feed. A source that cannot be opened stops
this stage with the reason in the log and an Alert "video_lost"; the station's supervisor restarts
it with backoff (a stream that comes back is picked up). A plain camera does not know its pose: each
frame gets the one derived from the vehicle's telemetry at its capture time (gcs/stages/geometry.py).
"""
from __future__ import annotations

from fusion.types import Alert
from gcs.stages.geometry import with_camera_pose


async def video_source_stage(station) -> None:
    from drivers.video import VideoError, aframes, open_source

    uri = station.cfg.get("video", {}).get("source", "")
    try:
        source = open_source(uri, realtime=True, clock=station.clock.now)
    except VideoError as e:
        station.bus.publish("alert", Alert(station.clock.now(), "video_lost", f"video {uri}: {e}"))
        raise
    station.resources["video_source"] = source
    t0, n = station.clock.now(), 0
    try:
        async for frame in aframes(source):
            if station.stopping:
                break
            frame = with_camera_pose(station, frame)
            station.state.frame = frame
            station.bus.publish("frame", frame)
            n += 1
            stats = getattr(source, "stats", None)
            fields = {k: v for k, v in vars(stats).items() if isinstance(v, (int, float, bool, str))} if stats else {}
            station.state.stats["video"] = {"source": uri, **fields, "decoded": n,
                                            "fps": round(n / max(station.clock.now() - t0, 1e-9), 2)}
    finally:
        source.close()
        station.resources.pop("video_source", None)


stage = video_source_stage
