"""Station stage: the smartwatches over Zenoh -> bus "imu", "watch_status", "profile"; bus "tags" -> Zenoh.

Wraps drivers.zenoh_watch.WatchLink on the station's shared Zenoh session (merging each watch's
batches of a decode window). Events arrive on the link's threads (IMU a decode window at a time)
and reach the event loop through gcs/stages/_handoff.py (one wake-up per burst, IMU merged per watch, bounded by bytes), stamped on
the station clock; the bus then merges a lagging consumer's batches per watch. What is dropped at
any of the three bounds (the link's inbox, the hand-off, the bus) is counted and raises a critical
`data_dropped` alert (`station.state.stats["watches"]["dropped_overload"]`,
`stats["watch_handoff"]`, `stats["bus"]` = `Bus.stats()`). `station.state.watches` and `.profiles` follow the link (personal fields only with
consent), `station.state.stats["watches"]`
holds its counters (delivered, duplicate, lost, errors per kind, online), and the matcher's tags go
out on `aerotag/station/<station id>/tags` at most `tags_hz` times a second.
"""
from __future__ import annotations

import asyncio

from fusion.types import Alert, ImuBatch, WatchProfile, WatchStatus
from gcs.bus import DROP_REPORT_S
from gcs.stages._handoff import Handoff
from gcs.stages._zenoh import acquire_session, release_session

POLL_S = 0.2


async def watches_stage(station) -> None:
    from drivers.zenoh_watch import WatchLink

    loop = asyncio.get_running_loop()
    settings = station.cfg.get("zenoh", {})
    session = acquire_session(station)
    link = WatchLink(session, station_id=station.cfg["station"]["id"], clock=station.clock.now,
                     fetch_profiles=bool(settings.get("fetch_profiles", True)), merge=True)
    tags_sub = station.bus.subscribe("tags")
    state = station.state

    def handle(item) -> None:
        if isinstance(item, ImuBatch):
            station.bus.publish("imu", item)
        elif isinstance(item, WatchStatus):
            state.watches[item.watch_id] = item
            station.bus.publish("watch_status", item)
        elif isinstance(item, WatchProfile):
            state.profiles[item.watch_id] = item
            station.bus.publish("profile", item)

    handoff = Handoff(loop, handle)
    state.stats["watch_handoff"] = handoff.stats
    reported = [0, 0, -1e9]  # link drops, hand-off drops, when last alerted

    def alert_drops() -> None:
        link_drops, (handoff_drops, samples) = link.counts["dropped_overload"], handoff.dropped()
        now = station.clock.now()
        if (link_drops, handoff_drops) != tuple(reported[:2]) and now - reported[2] >= DROP_REPORT_S:
            reported[:] = [link_drops, handoff_drops, now]
            station.bus.publish("alert", Alert(
                now, "data_dropped", f"station overloaded: {link_drops + handoff_drops} watch IMU batches "
                f"dropped so far ({link_drops} at the link's inbox, {handoff_drops} ({samples} samples) "
                "before the event loop)", "imu", severity="critical"))

    link.add_many_listener(handoff.put_many)
    link.start()
    try:
        while not station.stopping:
            await asyncio.sleep(POLL_S)
            link.poll()
            alert_drops()
            for wid, status in list(link.statuses.items()):  # last seen and battery between changes
                if state.watches.get(wid, status).online == status.online:
                    state.watches[wid] = status
            tags = tags_sub.drain()
            if tags:
                link.publish_tags(station.clock.now(), tags[-1])
            state.stats["watches"] = link.stats
            state.stats["bus"] = station.bus.stats()
    finally:
        state.stats["watches"] = link.stats
        tags_sub.close()
        link.close()
        release_session(station)


stage = watches_stage
