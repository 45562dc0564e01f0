"""One Zenoh session per station, shared by the stages that use Zenoh (watches, drone video).

The session is built from the station's `[zenoh]` settings (drivers.zenoh_session: explicit endpoints,
no multicast scouting or gossip, loopback unless told otherwise) by whichever stage starts first,
kept in `station.ctx.zenoh`, and closed when the last user lets go. A caller that already
has a session (a test, `gcs demo` with in-process simulators) puts it there first; it is then never
closed here.
"""
from __future__ import annotations

from typing import Any


def acquire_session(station) -> Any:
    from drivers.zenoh_session import config_from_settings, open_session

    users = station.ctx.zenoh_users
    if station.ctx.zenoh is None:
        station.ctx.zenoh = open_session(config_from_settings(station.cfg.get("zenoh", {})))
        station.ctx.zenoh_owned = True
    station.ctx.zenoh_users = users + 1
    return station.ctx.zenoh


def release_session(station) -> None:
    users = station.ctx.zenoh_users = max(station.ctx.zenoh_users - 1, 0)
    if users == 0 and station.ctx.zenoh_owned:
        session, station.ctx.zenoh, station.ctx.zenoh_owned = station.ctx.zenoh, None, False
        if session is not None:
            session.close()
