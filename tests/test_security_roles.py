"""Roles that hold at the wire: the pilot and the supervisor each have their own secret, a supervisor's
secret opens no pilot page and sends nothing, the view speaks HTTPS with a certificate file (and refuses
to listen beyond this machine in clear), and every refusal and control change lands in the mission.

The clients are hand-rolled viser clients (tests/test_security_web.py's: the browser's own wire
protocol, so nothing a page hides can stop them) and raw HTTP/TLS sockets.
"""
from __future__ import annotations

import asyncio
import http.client
import socket
import ssl
import subprocess
import threading
import time

import pytest

from gcs.config import load_config
from gcs.stages.web import start_views
from ui.roles import ExposureError, role_secrets
from ui.tls import TlsError

from test_security_web import RawViserClient, _log_in

PILOT, SUPERVISOR = "pilot-secret-1234", "supervisor-secret-5678"


def _web(**kw) -> dict:
    return {**load_config(None, [])["web"], "port": 0, "supervisor_port": 0, **kw}


@pytest.fixture(scope="module")
def cert(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                    "-keyout", str(d / "web.key"), "-out", str(d / "web.pem"), "-days", "2", "-subj", "/CN=localhost",
                    "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"], check=True, capture_output=True)
    return str(d / "web.pem"), str(d / "web.key")


def _wait(pred, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


# ------------------------------------------------------------------ the rules, before anything binds

def test_exposed_view_needs_two_distinct_secrets_and_https(cert):
    with pytest.raises(ExposureError, match="set a token"):
        role_secrets(_web(host="0.0.0.0"))
    with pytest.raises(ExposureError, match="supervisor's own secret"):
        role_secrets(_web(host="0.0.0.0", token=PILOT))
    with pytest.raises(ExposureError, match="secret of their own"):
        role_secrets(_web(host="0.0.0.0", token=PILOT, supervisor_token=PILOT))
    with pytest.raises(ExposureError, match="in clear"):
        role_secrets(_web(host="0.0.0.0", token=PILOT, supervisor_token=SUPERVISOR))
    with pytest.raises(ExposureError, match="both web.tls_cert and web.tls_key"):
        role_secrets(_web(token=PILOT, tls_cert=cert[0]))
    s = role_secrets(_web(host="0.0.0.0", token=PILOT, supervisor_token=SUPERVISOR, tls_cert=cert[0],
                          tls_key=cert[1]))
    assert (s.pilot, s.supervisor, s.tls) == (PILOT, SUPERVISOR, True)
    # on this machine only, the same secret for both is still refused: it is the hole itself
    with pytest.raises(ExposureError, match="secret of their own"):
        role_secrets(_web(token=PILOT, supervisor_token=PILOT))


def test_an_unusable_certificate_is_a_clear_error_and_binds_nothing(tmp_path, cert):
    bad = tmp_path / "bad.pem"
    bad.write_text("-----BEGIN CERTIFICATE-----\nnot a certificate\n-----END CERTIFICATE-----\n")
    with pytest.raises(TlsError, match="unusable"):
        start_views(_web(token=PILOT, tls_cert=str(bad), tls_key=cert[1]), lambda _i: None)
    with pytest.raises(TlsError, match="does not exist"):
        start_views(_web(token=PILOT, tls_cert=str(tmp_path / "missing.pem"), tls_key=cert[1]), lambda _i: None)


def test_the_station_refuses_an_exposed_view_in_clear(capsys):
    from gcs.stages.web import web_stage
    from gcs.station import Station

    station = Station(load_config(None, ["web.host=0.0.0.0", "web.port=0", f"web.token={PILOT}",
                                         f"web.supervisor_token={SUPERVISOR}"]))
    station.add_stage("web", web_stage)
    asyncio.run(station.run(20))  # returns at once: the stage stopped the station
    assert station.ctx.web is None
    assert "in clear" in capsys.readouterr().err


# ------------------------------------------------------------------ at the wire

@pytest.fixture
def views():
    intents, lines = [], []
    pilot, supervisor = start_views(_web(token=PILOT, supervisor_token=SUPERVISOR), intents.append, lines.append)
    yield pilot, supervisor, intents, lines
    pilot.stop()
    supervisor.stop()


def test_the_supervisor_secret_opens_no_pilot_page_and_sends_nothing(views):
    pilot_view, supervisor_view, intents, lines = views
    boss = RawViserClient(supervisor_view.port)       # the supervisor, with their own secret
    forger = RawViserClient(pilot_view.port)          # ... trying it at the pilot's page
    pilot = RawViserClient(pilot_view.port)
    try:
        _log_in(boss, SUPERVISOR)
        boss.wait_for_label("Select person")          # positive control: the secret opens their page
        _log_in(forger, SUPERVISOR)
        forger.pump(1.0)
        assert "Land" not in forger.labels() and "Select person" not in forger.labels()
        assert not pilot_view.pages, "the supervisor's secret opened a pilot page"
        # The pilot's secret works at the pilot page, and a forged Land from it goes through ...
        _log_in(pilot, PILOT)
        pilot.click(pilot.wait_for_label("Land"))
        assert _wait(lambda: [i.name for i in intents] == ["land"]), intents
        intents.clear()
        # ... while the supervisor's session and the refused pilot-page session click and set every
        # id they ever saw, the pilot's included: nothing is sent.
        pilot.pump(0.3)
        for c in (boss, forger):
            for uid in pilot.uuids() | c.uuids():
                c.click(uid)
                c.set_value(uid, "v1")
        for c in (boss, forger, pilot):
            c.pump(1.0)
        assert intents == []
        assert all(p.controls is None for p in supervisor_view.pages.values())
        assert any("REFUSED pilot page" in ln and "wrong token" in ln for ln in lines), lines
        assert any("holds control" in ln for ln in lines), lines
    finally:
        for c in (boss, forger, pilot):
            c.close()


def test_the_pilot_secret_does_not_open_the_supervisor_page(views):
    _pilot_view, supervisor_view, _intents, lines = views
    c = RawViserClient(supervisor_view.port)
    try:
        _log_in(c, PILOT)
        c.pump(1.0)
        assert "Select person" not in c.labels() and not supervisor_view.pages
        assert any("REFUSED supervisor page" in ln for ln in lines)
    finally:
        c.close()


def test_https_carries_the_page_and_the_websocket_and_plain_http_gets_nothing(cert):
    intents, lines = [], []
    pilot, supervisor = start_views(_web(token=PILOT, supervisor_token=SUPERVISOR, tls_cert=cert[0],
                                         tls_key=cert[1]), intents.append, lines.append)
    ctx = ssl.create_default_context(cafile=cert[0])
    try:
        assert pilot.url.startswith("https://") and supervisor.url.startswith("https://")
        conn = http.client.HTTPSConnection("127.0.0.1", pilot.port, context=ctx, timeout=10)
        conn.request("GET", "/")
        r = conn.getresponse()
        assert r.status == 200 and b"<html" in r.read().lower()
        conn.close()
        # plain HTTP to the same port: no page, no token prompt, nothing in clear
        with socket.create_connection(("127.0.0.1", pilot.port), timeout=5) as s:
            s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
            try:
                got = s.recv(4096)
            except (ConnectionResetError, TimeoutError):
                got = b""
        assert b"<html" not in got.lower() and b"200 OK" not in got
        # the viser protocol over wss: token, then a forged Land goes through (the pilot's secret)
        c = RawViserClient(pilot.port, ssl_context=ctx)
        try:
            _log_in(c, PILOT)
            c.click(c.wait_for_label("Land"))
            assert _wait(lambda: [i.name for i in intents] == ["land"]), intents
            # the browser's own address is what the pages list and the audit names, not the front's
            assert _wait(lambda: bool(pilot.presence.visitors()))
            v = next(v for v in pilot.presence.visitors() if v.role == "pilot")
            local = c.ws.socket.getsockname()
            assert v.address == f"{local[0]}:{local[1]}"
        finally:
            c.close()
    finally:
        pilot.stop()
        supervisor.stop()


# ------------------------------------------------------------------ into the mission, shown in review

def test_control_changes_and_refusals_are_recorded_and_shown_in_review(tmp_path):
    from gcs.recording.replay import Mission
    from gcs.stages import record as record_stage
    from gcs.stages.web import web_stage
    from gcs.station import Station

    cfg = load_config(None, ["web.port=0", "web.supervisor_port=0", f"web.token={PILOT}",
                             f"web.supervisor_token={SUPERVISOR}", f"record.dir={tmp_path}"])
    station = Station(cfg)
    record_stage.open_recorder(station)
    station.add_stage("record", record_stage.stage)
    station.add_stage("web", web_stage)

    def attack() -> None:
        try:
            assert _wait(lambda: station.ctx.web is not None, 30)
            web = station.ctx.web
            c = RawViserClient(web["pilot"].port)
            _log_in(c, SUPERVISOR)      # refused
            c.pump(0.5)
            _log_in(c, PILOT)           # holds control
            c.wait_for_label("Land")
            c.close()                   # control is free
            time.sleep(1.0)
        finally:
            station.stop()

    t = threading.Thread(target=attack, daemon=True)
    t.start()
    asyncio.run(station.run(60))
    t.join(5)
    rec = station.ctx.recorder
    rec.close()
    mission = Mission.open(rec.path, read_only=True)
    # Mission.events() is what the review page's event list and its jump buttons are built from
    texts = [e.text for e in mission.events() if e.kind == "event"]
    assert any("control: access: REFUSED pilot page" in x and "wrong token" in x for x in texts), texts
    assert any("holds control" in x for x in texts), texts
    assert any("control is free" in x for x in texts), texts
