"""Station stage: bus "tracks" and "imu" -> fusion.posture_engine.PostureEngine -> bus "posture".

Every `fusion.posture_period_s` (0.5 s) of station time the stage hands the engine what came in and
publishes its emission (one PostureEstimate per subject, video first) in one go, so that the fusion
stage always sees whole emissions. What the estimates hold: fusion/posture_engine.py.
"""
from __future__ import annotations

import asyncio
import logging

from fusion.posture_engine import PostureEngine

log = logging.getLogger("gcs.stages.posture")


def load_engine(cfg: dict) -> PostureEngine:
    """The engine with the committed models (paths overridable in cfg["posture"] when present)."""
    from fusion.video_posture import DEFAULT_MODEL as VIDEO, VideoPostureModel
    from fusion.watch_posture import DEFAULT_MODEL as WATCH, WatchPostureModel

    pc = cfg.get("posture", {}) if isinstance(cfg.get("posture"), dict) else {}
    conf = float(pc.get("min_confidence", 0.6))
    threads = pc.get("threads")
    return PostureEngine(VideoPostureModel(pc.get("video_model") or VIDEO, threads=threads, min_confidence=conf),
                         WatchPostureModel(pc.get("watch_model") or WATCH, threads=threads, min_confidence=conf),
                         max_camera_rate_deg_s=float(pc.get("max_camera_rate_deg_s", 30.0)))


async def posture_stage(station) -> None:
    """Wire a PostureEngine to the bus; station.state.stats["posture"] counts what it did."""
    engine = await asyncio.to_thread(load_engine, station.cfg)
    period = float(station.cfg.get("fusion", {}).get("posture_period_s", 0.5))
    tracks = station.bus.subscribe("tracks")
    imu = station.bus.subscribe("imu")
    status = station.bus.subscribe("watch_status")
    stats = station.state.stats.setdefault("posture", {"emitted": 0, "video": 0, "watch": 0, "latency_s": 0.0})
    try:
        next_t = station.clock.now() + period
        while not station.stopping:
            await asyncio.sleep(max(0.0, next_t - station.clock.now()))
            next_t += period
            if next_t < station.clock.now():  # fell behind (slow machine): skip, do not burst
                next_t = station.clock.now() + period
            for frame, snaps in tracks.drain():
                engine.add_tracks(frame, snaps)
            for batch in imu.drain():
                engine.add_imu(batch)
            for st in status.drain():
                if not st.online:
                    engine.forget_watch(st.watch_id)
            t0 = station.clock.now()
            estimates = await asyncio.to_thread(engine.estimate)
            for e in estimates:
                station.bus.publish("posture", e)
            stats["emitted"] += len(estimates)
            stats["video"] = sum(1 for e in estimates if e.src == "video")
            stats["watch"] = sum(1 for e in estimates if e.src == "watch")
            stats["latency_s"] = station.clock.now() - t0
    finally:
        tracks.close()
        imu.close()
        status.close()
