"""Zenoh over mutual TLS with access control (drivers/zenoh_acl.py), on loopback with certificates this
test makes: enrolled watches reach the station under their own ID only; a watch cannot speak for
another, read another's data or query profiles; a device the exercise CA did not sign cannot connect."""
from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from drivers.sim.watch import SimWatch
from drivers.watch_protocol import encode_imu
from fusion.types import ImuBatch, WatchProfile
from drivers.zenoh_acl import PkiError, acl_config, issue, new_ca
from drivers.zenoh_session import ZenohConfigError, open_session, secure_config
from drivers.zenoh_watch import WatchLink
from conftest import wait_until


def _free_tls() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tls/127.0.0.1:{s.getsockname()[1]}"


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    ca = new_ca(d / "ca")
    rogue_ca = new_ca(d / "rogue", "Not the exercise CA")
    ids = {n: issue(ca, n, d / "certs") for n in ("hub", "gcs1", "w01", "w03", "w09")}
    ids["w02-rogue"] = issue(rogue_ca, "w02", d / "rogue-certs")
    return ids


@pytest.fixture(scope="module")
def hub(pki):
    """The node everyone connects to (a Zenoh session in router mode) enforcing the ACL; w09 has a CA
    certificate but was never enrolled in the ACL."""
    ep = _free_tls()
    acl = acl_config(watches=["w01", "w03"], stations=["gcs1"])
    router = open_session(secure_config(pki["hub"], mode="router", listen=[ep], acl=acl))
    yield ep
    router.close()


def _client(pki, name, ep):
    return open_session(secure_config(pki[name], mode="client", connect=[ep]))


def _batch(n=5):
    acc = np.tile(np.array([0.0, 0.0, 9.81], np.float32), (n, 1))
    return acc, np.zeros((n, 3), np.float32)


@pytest.fixture(scope="module")
def station(pki, hub):
    s = _client(pki, "gcs1", hub)
    link = WatchLink(s, station_id="gcs1", profile_timeout_s=1.0, profile_tries=1).start()
    got: list = []
    link.add_listener(got.append)
    yield link, got
    link.close()
    s.close()


def _imu_from(got, wid):
    return [e for e in got if isinstance(e, ImuBatch) and e.watch_id == wid]


def test_enrolled_watch_reaches_the_station_with_its_profile(pki, hub, station):
    link, got = station
    s = _client(pki, "w01", hub)
    w = SimWatch(s, "w01", profile=WatchProfile("w01", True, "Ada", 34, "medic")).start()
    try:
        wait_until(lambda: "w01" in link.profiles, "the station to read w01's profile over mTLS")
        assert link.profiles["w01"].name == "Ada"

        def sent():
            w.send(*_batch())
            return bool(_imu_from(got, "w01"))
        wait_until(sent, "w01's IMU at the station")
    finally:
        w.close()
        s.close()


def test_watch_cannot_publish_under_another_id(pki, hub, station):
    """w01's genuine certificate publishing under w03's keys (token and data, marked t=12345 s) while the
    real w03 streams: the station hears only the real w03."""
    link, got = station
    s1, s3 = _client(pki, "w01", hub), _client(pki, "w03", hub)
    real = SimWatch(s3, "w03").start()
    impostor_token = s1.liveliness().declare_token("aerotag/watch/w03/alive")
    try:
        def real_arrived():
            real.send(*_batch())
            return bool(_imu_from(got, "w03"))
        wait_until(real_arrived, "the real w03's data (the link works)")
        for k in range(20):
            forged = ImuBatch("w03", 1000 + k, 12345.0 + k, 50.0, *_batch())
            s1.put("aerotag/watch/w03/imu", encode_imu(forged))
            real.send(*_batch())
            time.sleep(0.02)
        wait_until(lambda: len(_imu_from(got, "w03")) >= 15, "the real w03's later batches")
        time.sleep(0.3)
        forged_seen = [e for e in _imu_from(got, "w03") if 12345.0 <= e.t_watch_s < 12400.0]
        assert forged_seen == [], "data published by w01 under w03's key reached the station"
    finally:
        impostor_token.undeclare()
        real.close()
        s1.close()
        s3.close()


def test_only_stations_read_profiles_and_watches_hear_nothing_else(pki, hub, station):
    s1, s3 = _client(pki, "w01", hub), _client(pki, "w03", hub)
    w1 = SimWatch(s1, "w01", profile=WatchProfile("w01", True, "Ada", 34, "medic")).start()
    heard: list = []
    sub = s3.declare_subscriber("aerotag/**", lambda sample: heard.append(str(sample.key_expr)))
    try:
        wait_until(lambda: w1.queries >= 1, "the station's profile query (stations may)")
        before = w1.queries
        replies = list(s3.get("aerotag/watch/w01/profile", timeout=1.5))
        assert not [r for r in replies if r.ok is not None], "a watch read another watch's profile"
        assert w1.queries == before, "the query from a watch reached the profile's owner"
        for _ in range(10):
            w1.send(*_batch())
            time.sleep(0.02)
        time.sleep(0.5)
        assert heard == [], f"watch w03 heard {heard[:3]}"
    finally:
        sub.undeclare()
        w1.close()
        s1.close()
        s3.close()


def test_watch_with_a_certificate_from_another_ca_cannot_connect(pki, hub):
    with pytest.raises(ZenohConfigError, match="cannot open zenoh session"):
        _client(pki, "w02-rogue", hub)


def test_ca_signed_but_unenrolled_watch_gets_nothing_through(pki, hub, station):
    link, got = station
    s = _client(pki, "w09", hub)
    w = SimWatch(s, "w09").start()
    try:
        for _ in range(20):
            w.send(*_batch())
            time.sleep(0.02)
        time.sleep(0.5)
        assert not _imu_from(got, "w09")
        assert "w09" not in link.profiles and w.queries == 0
    finally:
        w.close()
        s.close()


def test_plain_tcp_is_refused_for_a_secured_session(pki):
    with pytest.raises(ZenohConfigError, match="tls/ endpoints only"):
        secure_config(pki["w01"], connect=["tcp/127.0.0.1:7447"])


def test_bad_certificate_names_are_refused(pki, tmp_path):
    ca = new_ca(tmp_path)
    with pytest.raises(PkiError, match="certificate name"):
        issue(ca, "w01/../x")
    with pytest.raises(ValueError, match="watch id"):
        acl_config(watches=["bad id"], stations=["gcs1"])


def test_a_station_in_router_mode_enforces_the_acl_from_its_config(pki):
    """The [zenoh] table as a station's config file has it (mode router, tls, acl): the station's own
    WatchLink hears the enrolled watch, and a forged key from it never arrives."""
    from drivers.zenoh_acl import tls_settings
    from drivers.zenoh_session import config_from_settings

    ep = _free_tls()
    settings = {"mode": "router", "listen": [ep], "tls": tls_settings(pki["gcs1"]),
                "acl": {"watches": ["w01"], "stations": ["gcs1"]}}
    s = open_session(config_from_settings(settings))
    link = WatchLink(s, station_id="gcs1", fetch_profiles=False).start()
    got: list = []
    link.add_listener(got.append)
    ws = _client(pki, "w01", ep)
    w = SimWatch(ws, "w01").start()
    forged_token = ws.liveliness().declare_token("aerotag/watch/w03/alive")
    try:
        def arrived():
            w.send(*_batch())
            ws.put("aerotag/watch/w03/imu", encode_imu(ImuBatch("w03", 1, 12345.0, 50.0, *_batch())))
            return bool(_imu_from(got, "w01"))
        wait_until(arrived, "w01's data at the station")
        time.sleep(0.5)
        assert not _imu_from(got, "w03") and "w03" not in link.statuses
    finally:
        forged_token.undeclare()
        w.close()
        link.close()
        ws.close()
        s.close()


def test_bad_acl_settings_are_refused():
    from drivers.zenoh_session import config_from_settings

    with pytest.raises(ZenohConfigError, match="unknown"):
        config_from_settings({"acl": {"watch": ["w01"]}})
    with pytest.raises(ZenohConfigError, match="watch id"):
        config_from_settings({"acl": {"watches": ["no spaces"], "stations": ["gcs1"]}})
