"""Station stage: this station's people and alerts for other stations and the supervisor floor, over
Zenoh under aerotag/station/<id>/ (the protocol: drivers/station_link.py)."""
from __future__ import annotations

import asyncio

from drivers.station_link import ALERTS_KEY, ALIVE_KEY, PEOPLE_KEY, encode_alert, encode_people
from drivers.zenoh_session import undeclare_all
from gcs.stages._zenoh import acquire_session, release_session


async def station_link_stage(station) -> None:
    """Publish this station's people and alerts under aerotag/station/<id>/ (settings: [stations])."""
    cfg = station.cfg.get("stations", {})
    hz = float(cfg.get("people_hz", 5.0))
    sid = station.cfg["station"]["id"]
    session = acquire_session(station)
    people_pub = session.declare_publisher(PEOPLE_KEY.format(station_id=sid))
    alerts_pub = session.declare_publisher(ALERTS_KEY.format(station_id=sid))
    token = session.liveliness().declare_token(ALIVE_KEY.format(station_id=sid))
    alert_sub = station.bus.subscribe("alert")
    ack_sub = station.bus.subscribe("alert_ack")
    sent = {"people": 0, "alerts": 0}
    try:
        while not station.stopping:
            await asyncio.sleep(1.0 / hz if hz > 0 else 0.2)
            st = station.state
            frame = st.frame
            cam = frame.camera if frame is not None else None
            origin = cam.origin if cam is not None and cam.origin is not None else st.vehicle.home
            v = st.vehicle
            people_pub.put(encode_people(sid, station.clock.now(), st.tracks, st.tags, origin, v.position))
            sent["people"] += 1
            for a in alert_sub.drain() + ack_sub.drain():
                alerts_pub.put(encode_alert(sid, a))
                sent["alerts"] += 1
            station.state.stats["station_link"] = dict(sent)
    finally:
        alert_sub.close()
        ack_sub.close()
        undeclare_all((token, people_pub, alerts_pub))
        release_session(station)
