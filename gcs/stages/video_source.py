"""Station stage: `video.source` (a file, or an RTSP/UDP/HTTP stream; `gcs fly --video URL`) -> bus
"frame" (newest wins) and station.state.frame.

drivers.video.open_source reads in a worker thread (drivers.video.aframes); files are paced at their
own frame rate (realtime) so perception sees a live-like feed. A source that cannot be opened stops
this stage with the reason in the log and an Alert "video_lost"; the station's supervisor restarts
it with backoff (a stream that comes back is picked up). A plain camera does not know its pose: each
frame gets the one derived from the vehicle's telemetry at its capture time (gcs/stages/geometry.py).
"""
from __future__ import annotations

import asyncio
import logging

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


log = logging.getLogger("gcs.stages.video_source")
DISCOVER = "mavlink"  # video.source that means: ask the vehicle's MAVLink camera


async def discovered_video_stage(station) -> None:
    """`video.source = "mavlink"`: the stream the vehicle's camera names in VIDEO_STREAM_INFORMATION
    (MAVSDK's camera plugin), opened as video.source would be. A camera that does not answer fails
    this stage (CommandTimeout), and the supervisor asks again with backoff."""
    link = station.ctx.vehicle
    ask = getattr(link, "video_stream_uri", None)
    if ask is None:
        raise RuntimeError("video.source = mavlink: this vehicle link cannot ask the camera for its stream")
    while not getattr(link, "connected", False):
        await asyncio.sleep(0.5)
    from drivers.video import STREAM_SCHEMES

    uri = await ask()
    if not uri.startswith(STREAM_SCHEMES):
        station.bus.publish("alert", Alert(station.clock.now(), "video_lost",
                                           f"the camera's stream {uri!r} is no URL this station opens"))
        raise RuntimeError(f"the camera's VIDEO_STREAM_INFORMATION names {uri!r}, not an RTSP/UDP/HTTP stream "
                           "(a Zenoh camera: use --zenoh)")
    log.info("video: the camera's stream is %s", uri)
    station.cfg["video"]["source"] = uri
    try:
        await video_source_stage(station)
    finally:
        station.cfg["video"]["source"] = DISCOVER


stage = video_source_stage


async def default_video_stage(station, *, then=(), tries: int = 3) -> None:
    """No `video.source` and no Zenoh video: ask the vehicle's MAVLink camera for its stream
    (VIDEO_STREAM_INFORMATION) and, if it names one this station opens, open it and start `then`
    (the perception stages, as (name, stage) pairs) - so a station with no camera loads no models.
    A vehicle without a camera, or one whose stream is no URL, leaves the station without video and
    says why in station.state.stats["video"]; asking again is `gcs fly --video mavlink`."""
    from drivers.vehicle import VehicleError
    from drivers.video import STREAM_SCHEMES

    link = station.ctx.vehicle
    while not getattr(link, "connected", False):
        await asyncio.sleep(0.5)
    uri, why = "", ""
    for _ in range(tries):
        try:
            uri = await link.video_stream_uri()
            break
        except VehicleError as e:
            why = str(e)
            await asyncio.sleep(1.0)
    if uri and not uri.startswith(STREAM_SCHEMES):
        why, uri = f"the camera's stream {uri!r} is no RTSP/UDP/HTTP URL (a Zenoh camera: use --zenoh)", ""
    if not uri:
        log.info("video: none (%s); the station runs without video perception", why)
        station.state.stats["video"] = {"source": "", "reason": why}
        return
    log.info("video: the camera's stream is %s (found over MAVLink)", uri)
    station.cfg["video"]["source"] = uri
    station.ctx.perception_mode = "real" if then else "none"
    for name, stage in then:
        station.start_stage(name, stage)
    station.start_stage("video_source", video_source_stage)
