"""Station stage: bus "posture" -> fusion.identity_engine.FusionEngine -> bus "tags".

The matcher is the one configured (`fusion.method`, default aerotag), fed online and causally from the
one posture stream (the estimates carry the ground positions and watch motion fusion needs). The
posture stage publishes an emission at once, so once the queue is empty the emission is complete and
its step is fused at once rather than next period. Each step's tags are published on "tags"
(list[Tag]) and kept in `station.state.tags`.
"""
from __future__ import annotations

import asyncio
import logging

from fusion.identity_engine import FusionEngine

log = logging.getLogger("gcs.stages.fusion")


async def fusion_stage(station) -> None:
    engine = FusionEngine.from_settings(station.cfg.get("fusion"))
    station.ctx.fusion = engine
    postures = station.bus.subscribe("posture")
    try:
        while not station.stopping:
            try:
                first = await asyncio.wait_for(postures.get(), timeout=0.25)
            except asyncio.TimeoutError:
                continue
            for tags in engine.feed([first] + postures.drain()):
                station.state.tags = dict(engine.tags)
                station.bus.publish("tags", tags)
            frame = station.state.frame
            cues = "postures and ground motion" if frame is not None and frame.camera is not None \
                else "postures only (no camera geometry)"
            if station.state.stats.setdefault("fusion", {}).get("cues") != cues:
                log.info("fusion: %s", cues)
                station.state.stats["fusion"]["cues"] = cues
    finally:
        postures.close()
