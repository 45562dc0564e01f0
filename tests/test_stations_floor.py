"""Several stations and a supervisor floor over Zenoh (drivers/station_link.py, gcs watch-floor):
three stations on one machine over loopback, peer-to-peer and through a Zenoh session in router mode;
a watch seen by two drones is one person on the floor's map, in the right place although the two
stations measure from different origins."""
from __future__ import annotations

import asyncio
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from drivers.station_link import (Floor, StationLinkError, decode_alert, decode_people, en_between, encode_alert,
                                  encode_people, people_message)
from drivers.zenoh_session import free_tcp_endpoint, open_session
from fusion.types import Alert, GeoPoint, Tag, TrackSnapshot
from gcs.stages.station_link import station_link_stage
from gcs.station import Station
from conftest import wait_until

ROOT = Path(__file__).resolve().parents[1]
HOME_A = GeoPoint(47.3977, 8.5456, 488.0)
HOME_B = GeoPoint(47.3978, 8.5458, 488.0)  # ~11 m north, ~15 m east of A
HOME_C = GeoPoint(47.3975, 8.5452, 488.0)


# ------------------------------------------------------------------ format and merging (no network)

def test_people_round_trip_and_bad_messages():
    tracks = [TrackSnapshot("v3", (0, 0, 1, 1), 0.9, 5, 5, 0, None, (1.5, -2.0)),
              TrackSnapshot("v4", (0, 0, 1, 1), 0.9, 5, 5, 0, None, None)]
    tags = {"v3": Tag(1.0, "v3", "w01", 0.8, "tagged"), "v4": Tag(1.0, "v4", "w02", 0.2, "unknown")}
    pic = decode_people(encode_people("gcs1", 12.5, tracks, tags, HOME_A))
    assert pic.station_id == "gcs1" and pic.origin == HOME_A
    assert [(p.track_id, p.watch_id, p.en_m) for p in pic.people] == [("v3", "w01", (1.5, -2.0)), ("v4", None, None)]
    for bad, why in [(b"\xff", "not JSON"), (b"[]", "version 1"), (b'{"v":1,"station_id":"a","people":{}}', "list"),
                     (b'{"v":1,"station_id":"a","t_s":1,"people":[{"track":"v1","en":[1,"x"]}]}', "number"),
                     (b'{"v":1,"station_id":"a","t_s":1,"people":[],"origin":{"lat":99,"lon":0}}', "on Earth")]:
        with pytest.raises(StationLinkError, match=why):
            decode_people(bad)
    sid, a = decode_alert(encode_alert("gcs2", Alert(3.0, "fall", "a person fell", "v2", (1.0, 2.0), id=7)))
    assert sid == "gcs2" and a.id == 7 and a.position_en_m == (1.0, 2.0)
    with pytest.raises(StationLinkError):
        decode_alert(b'{"v":1}')


def test_geometry_between_station_frames():
    e, n = en_between((0.0, 0.0), HOME_B, HOME_A)
    assert e == pytest.approx(15.07, abs=0.1) and n == pytest.approx(11.13, abs=0.1)
    assert en_between((5.0, 5.0), HOME_A, HOME_A) == (5.0, 5.0)


def test_floor_merges_a_watch_seen_by_two_stations():
    t = [0.0]
    floor = Floor(clock=lambda: t[0], stale_s=3.0)
    # The same person (w01) at A-frame (10, 5): B measures it from its own origin.
    be, bn = en_between((10.0, 5.0), HOME_A, HOME_B)
    floor.add(decode_people(people_message("gcs1", 1.0, [("v3", "w01", 0.9, (10.0, 5.0)),
                                                           ("v4", None, 0.0, (0.0, 0.0))], HOME_A), received_s=0.0))
    floor.add(decode_people(people_message("gcs2", 1.0, [("v1", "w01", 0.6, (be + 0.4, bn)),
                                                           ("v2", None, 0.0, (1.0, 1.0))], HOME_B), received_s=0.0))
    people = {p.key: p for p in floor.people()}
    assert set(people) == {"watch:w01", "gcs1/v4", "gcs2/v2"}
    w = people["watch:w01"]
    assert w.seen_by == ("gcs1/v3", "gcs2/v1") and w.state == "tagged"
    assert w.en_m[0] == pytest.approx(10.16, abs=0.05) and w.en_m[1] == pytest.approx(5.0, abs=0.05)
    assert w.spread_m < 0.5
    t[0] = 5.0  # both stations silent for longer than stale_s: the map empties
    assert floor.people() == [] and floor.stations() == []


# ------------------------------------------------------------------ three stations over Zenoh

class RunningStation:
    """A real Station running only the station-link stage on its own Zenoh session, its state set by hand
    (what perception and fusion would have put there)."""

    def __init__(self, sid: str, session, home: GeoPoint, people) -> None:
        self.station = Station({"station": {"id": sid}, "stations": {"people_hz": 10}})
        self.station.ctx.zenoh = session
        st = self.station.state
        from dataclasses import replace
        st.vehicle = replace(st.vehicle, home=home)
        st.tracks = [TrackSnapshot(tr, (0, 0, 1, 1), 0.9, 5, 5, 0, None, en) for tr, _, _, en in people]
        st.tags = {tr: Tag(0.0, tr, w, c, "tagged" if w else "unknown") for tr, w, c, _ in people}
        self.station.add_stage("station_link", station_link_stage)
        self.session = session
        self.thread = threading.Thread(target=lambda: asyncio.run(self.station.run()), daemon=True)
        self.thread.start()

    def alert(self, a: Alert) -> None:
        self.station.bus.publish("alert", a)

    def stop(self) -> None:
        self.station.stop()
        self.thread.join(timeout=10)
        self.session.close()


def _three(sessions):
    be, bn = en_between((10.0, 5.0), HOME_A, HOME_B)
    return [RunningStation("gcs1", sessions[0], HOME_A, [("v3", "w01", 0.9, (10.0, 5.0)), ("v4", None, 0.0, (2.0, 2.0))]),
            RunningStation("gcs2", sessions[1], HOME_B, [("v1", "w01", 0.7, (be, bn)), ("v9", "w05", 0.8, (0.0, 3.0))]),
            RunningStation("gcs3", sessions[2], HOME_C, [("v2", None, 0.0, (1.0, -1.0))])]


def _check_floor(floor, stations):
    wait_until(lambda: floor.stations() == ["gcs1", "gcs2", "gcs3"], "all three stations on the floor")
    people = {p.key: p for p in floor.people()}
    assert set(people) == {"watch:w01", "watch:w05", "gcs1/v4", "gcs3/v2"}, set(people)
    assert people["watch:w01"].seen_by == ("gcs1/v3", "gcs2/v1")
    # On the floor's map (its origin: the first station heard), where gcs1 put the person.
    e, n = en_between((10.0, 5.0), HOME_A, floor.origin)
    assert people["watch:w01"].en_m[0] == pytest.approx(e, abs=0.2)
    assert people["watch:w01"].en_m[1] == pytest.approx(n, abs=0.2)
    assert people["watch:w01"].spread_m < 0.2
    stations[2].alert(Alert(2.0, "fall", "a person fell", "v2", (1.0, -1.0), id=1))
    wait_until(lambda: [(s, a.kind) for s, a in floor.open_alerts()] == [("gcs3", "fall")], "gcs3's alert on the floor")
    stations[2].stop()  # a station goes away: its token goes, and it leaves the map at once
    wait_until(lambda: floor.stations() == ["gcs1", "gcs2"], "gcs3 gone from the floor", 5.0)
    assert "gcs3/v2" not in {p.key for p in floor.people()}


def _three_stations_on_a_floor(sessions, floor_session):
    stations = _three(sessions)
    floor = Floor(floor_session).start()
    try:
        _check_floor(floor, stations)
    finally:
        floor.close()
        for s in stations:
            if s.thread.is_alive():
                s.stop()
        floor_session.close()


def test_three_stations_peer_to_peer():
    eps = [free_tcp_endpoint() for _ in range(3)]
    sessions = [open_session(mode="peer", listen=[eps[0]]),
                open_session(mode="peer", listen=[eps[1]], connect=[eps[0]]),
                open_session(mode="peer", listen=[eps[2]], connect=[eps[0], eps[1]])]
    floor_session = open_session(mode="peer", connect=eps)
    _three_stations_on_a_floor(sessions, floor_session)


@pytest.fixture
def router():
    ep = free_tcp_endpoint()
    r = open_session(mode="router", listen=[ep])
    yield ep
    r.close()


def test_three_stations_through_a_router(router):
    sessions = [open_session(mode="client", connect=[router]) for _ in range(3)]
    floor_session = open_session(mode="client", connect=[router])
    _three_stations_on_a_floor(sessions, floor_session)


@pytest.mark.slow
def test_watch_floor_command_shows_every_drones_people(router):
    sessions = [open_session(mode="client", connect=[router]) for _ in range(3)]
    stations = _three(sessions)
    try:
        r = subprocess.run([sys.executable, "-m", "gcs.cli", "watch-floor", "--headless", "--duration", "6",
                            "--zenoh", router, "--mode", "client"], cwd=ROOT, capture_output=True, text=True,
                           timeout=120)
    finally:
        for s in stations:
            s.stop()
    assert r.returncode == 0, r.stderr[-2000:]
    last = [l for l in r.stdout.splitlines() if "stations gcs1,gcs2,gcs3" in l]
    assert last, r.stdout[-2000:]
    assert "people 4 (2 identified, 2 unknown)" in last[-1]
    assert "w01@gcs1/v3+gcs2/v1" in last[-1] and "w05@gcs2/v9" in last[-1]


def test_watch_floor_command_bad_input():
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "watch-floor", "--headless"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--zenoh" in r.stderr
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "watch-floor", "--headless", "--zenoh", "bogus:1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "PROTOCOL/ADDRESS" in r.stderr


def test_floor_view_state_renders_every_drones_people_in_the_supervisor_view():
    """What `gcs watch-floor` shows: one row and one 3D figure per merged person, alerts by station; a
    connected page (a wire-level client) gets the people list without errors."""
    from gcs.commands.watch_floor import describe, view_state
    from tests.test_security_web import RawViserClient
    from ui.web import WebView

    t = [0.0]
    floor = Floor(clock=lambda: t[0])
    be, bn = en_between((10.0, 5.0), HOME_A, HOME_B)
    floor.add(decode_people(people_message("gcs1", 1.0, [("v3", "w01", 0.9, (10.0, 5.0))], HOME_A)))
    floor.add(decode_people(people_message("gcs2", 1.0, [("v1", "w01", 0.7, (be, bn)),
                                                           ("v2", None, 0.0, (0.0, 0.0))], HOME_B)))
    floor.alerts[("gcs2", 1)] = Alert(1.0, "fall", "a person fell", "v2", (0.0, 0.0), id=1)
    vs = view_state(floor, 1.0)
    assert [r.key for r in vs.rows] == ["gcs2/v2", "watch:w01"]
    assert [r.label for r in vs.rows] == ["UNKNOWN", "w01"]
    assert vs.rows[1].ground_en_m == pytest.approx((10.0, 5.0), abs=0.3)
    assert [a.message for a in vs.alerts] == ["[gcs2] a person fell"] and vs.alerts[0].subject == "gcs2:v2"
    assert "w01@gcs1/v3+gcs2/v1" in describe(floor)
    view = WebView(role="supervisor", port=0, title="AeroTag watch floor").start()
    c = RawViserClient(view.port)
    try:
        wait_until(lambda: view.pages, "the floor page to open")
        for _ in range(8):  # the page updates its panels a few times a second
            view.render(vs)
            c.pump(0.3)
        blob = str(c.messages)
        assert "w01" in blob and "UNKNOWN" in blob
    finally:
        c.close()
        view.stop()
