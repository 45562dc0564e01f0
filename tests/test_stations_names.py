"""The watch floor names people by their watch's profile, as a station gets it over Zenoh, and only with
consent: real Zenoh sessions on loopback, the simulated watches' real profile queryables, a real
Station publishing its people."""
from __future__ import annotations

import logging
import time

import pytest

from drivers.sim.watch import SimWatch
from drivers.zenoh_session import free_tcp_endpoint, open_session
from fusion.types import WatchProfile
from gcs.commands.watch_floor import describe, view_state
from drivers.station_link import Floor
from conftest import wait_until
from tests.test_stations_floor import HOME_A, RunningStation

ALICE = "Alice Quennell-Zybrowski"
BOB = "Bob Tamberlane"


@pytest.fixture
def net():
    eps = [free_tcp_endpoint() for _ in range(2)]
    watches_s = open_session(mode="peer", listen=[eps[0]])
    station_s = open_session(mode="peer", listen=[eps[1]], connect=[eps[0]])
    floor_s = open_session(mode="peer", connect=eps)
    made = {"watches": [], "stations": [], "floors": []}
    yield watches_s, station_s, floor_s, made
    for f in made["floors"]:
        f.close()
    for st in made["stations"]:
        if st.thread.is_alive():
            st.stop()
    for w in made["watches"]:
        w.close()
    floor_s.close()
    watches_s.close()


def _people(floor) -> dict:
    return {p.key: p for p in floor.people()}


def _rows(floor) -> dict:
    return {r.key: r for r in view_state(floor, time.monotonic()).rows}


def test_floor_shows_the_consented_name_and_follows_a_change_of_consent(net, caplog):
    caplog.set_level(logging.DEBUG)
    watches_s, station_s, floor_s, made = net
    alice = SimWatch(watches_s, "w01", profile=WatchProfile("w01", True, ALICE, 34, "medic")).start()
    # a badly written app sends Bob's name although he said no: the floor must not show it
    bob = SimWatch(watches_s, "w05", profile=WatchProfile("w05", False, BOB, 51), leak_profile=True).start()
    made["watches"] += [alice, bob]
    made["stations"].append(RunningStation("gcs1", station_s, HOME_A, [
        ("v3", "w01", 0.9, (10.0, 5.0)), ("v9", "w05", 0.8, (0.0, 3.0)),
        ("v7", "w07", 0.8, (4.0, 3.0)),  # a watch nobody answers for
        ("v4", None, 0.0, (2.0, 2.0))]))
    floor = Floor(floor_s, profile_timeout_s=1.0).start()
    made["floors"].append(floor)

    wait_until(lambda: _people(floor).get("watch:w01") is not None and _people(floor)["watch:w01"].name == ALICE,
          "Alice's name on the floor")
    wait_until(lambda: floor.profile("w05") is not None, "Bob's watch to answer")
    people = _people(floor)
    assert people["watch:w01"].age == 34
    assert people["watch:w05"].name is None and people["watch:w05"].age is None
    assert people["watch:w07"].name is None and people["gcs1/v4"].name is None
    rows = _rows(floor)
    assert rows["watch:w01"].label == ALICE and rows["watch:w01"].consent
    assert rows["watch:w05"].label == "w05" and not rows["watch:w05"].consent and rows["watch:w05"].name is None
    assert rows["watch:w07"].label == "w07" and rows["gcs1/v4"].label == "UNKNOWN"
    assert ALICE not in describe(floor)  # the headless lines (stdout, often a log file) carry ids only

    alice.set_consent(False)  # she changes her mind: the watch puts its new profile, the name goes at once
    wait_until(lambda: _people(floor)["watch:w01"].name is None, "Alice's name gone after she withdrew consent", 5.0)
    assert _rows(floor)["watch:w01"].label == "w01" and _people(floor)["watch:w01"].age is None
    alice.set_consent(True)
    wait_until(lambda: _people(floor)["watch:w01"].name == ALICE, "Alice's name back with consent", 5.0)

    logged = "\n".join(r.getMessage() for r in caplog.records)
    assert ALICE not in logged and BOB not in logged


def test_floor_without_profiles_never_asks(net):
    watches_s, station_s, floor_s, made = net
    alice = SimWatch(watches_s, "w01", profile=WatchProfile("w01", True, ALICE, 34)).start()
    made["watches"].append(alice)
    made["stations"].append(RunningStation("gcs1", station_s, HOME_A, [("v3", "w01", 0.9, (10.0, 5.0))]))
    floor = Floor(floor_s, fetch_profiles=False).start()
    made["floors"].append(floor)
    wait_until(lambda: "watch:w01" in _people(floor), "w01 on the floor")
    time.sleep(1.0)
    assert alice.queries == 0 and _people(floor)["watch:w01"].name is None
    assert _rows(floor)["watch:w01"].label == "w01"


def test_a_garbled_profile_is_counted_and_names_nobody(net):
    watches_s, station_s, floor_s, made = net
    q = watches_s.declare_queryable("aerotag/watch/w02/profile",
                                    lambda query: query.reply("aerotag/watch/w02/profile", b'{"v":1,"watch_id":"w02"'))
    try:
        made["stations"].append(RunningStation("gcs1", station_s, HOME_A, [("v3", "w02", 0.9, (1.0, 1.0)),
                                                                           ("v5", "bad/*id", 0.9, (2.0, 1.0))]))
        floor = Floor(floor_s, profile_timeout_s=1.0).start()
        made["floors"].append(floor)
        wait_until(lambda: floor.errors >= 1, "the garbled profile to be counted")
        people = _people(floor)
        assert people["watch:w02"].name is None and floor.profile("w02") is None
        assert people["watch:bad/*id"].name is None  # never put into a key expression, never asked
    finally:
        q.undeclare()


def test_over_tls_only_a_floor_enrolled_as_a_station_reads_names(tmp_path):
    """The ACL of docs/security.md: profiles are for stations. A floor with a station certificate gets the
    consented name; a floor whose CA-signed certificate is not enrolled gets nothing through at all."""
    import socket

    from drivers.zenoh_acl import acl_config, issue, new_ca
    from drivers.zenoh_session import secure_config

    ca = new_ca(tmp_path / "ca")
    ids = {n: issue(ca, n, tmp_path / "certs") for n in ("hub", "gcs1", "floor1", "floor9", "w01")}
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tls/127.0.0.1:{s.getsockname()[1]}"
    hub = open_session(secure_config(ids["hub"], mode="router", listen=[ep],
                                     acl=acl_config(watches=["w01"], stations=["gcs1", "floor1"])))
    sessions = {n: open_session(secure_config(ids[n], mode="client", connect=[ep]))
                for n in ("w01", "gcs1", "floor1", "floor9")}
    watch = SimWatch(sessions["w01"], "w01", profile=WatchProfile("w01", True, ALICE, 34)).start()
    station = RunningStation("gcs1", sessions["gcs1"], HOME_A, [("v3", "w01", 0.9, (10.0, 5.0))])
    enrolled = Floor(sessions["floor1"], profile_timeout_s=1.0).start()
    stranger = Floor(sessions["floor9"], profile_timeout_s=1.0).start()
    try:
        wait_until(lambda: "watch:w01" in _people(enrolled) and _people(enrolled)["watch:w01"].name == ALICE,
              "the enrolled floor to show Alice's name")
        time.sleep(1.5)
        assert stranger.stations() == [] and stranger.people() == [] and stranger.profile("w01") is None
    finally:
        stranger.close()
        enrolled.close()
        station.stop()  # closes the station's session
        watch.close()
        for n in ("w01", "floor1", "floor9"):
            sessions[n].close()
        hub.close()
