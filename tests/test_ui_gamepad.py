"""The gamepad's stick link at the wire (no browser): pages are hand-rolled viser clients, each reads
its stick key from the HTML it was sent, as the page script does; a websocket client sends what
ui/gamepad.js sends. Only the page in control drives; stop and a closed connection hold; a page
without control is refused and audited once, not per message; the supervisor, and a page that has
not given the token, never get a key. The same in chromium against the vehicle:
tests/test_browser_gamepad.py."""
from __future__ import annotations

import json
import logging
import re
import time

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from conftest import wait_until
from test_security_web import TOKEN, RawViserClient, _log_in
from ui.roles import ControlLease, Presence
from ui.web import WebView

KEY = re.compile(r"/sticks\?key=([A-Za-z0-9_-]+)")


@pytest.fixture
def views():
    intents: list = []
    presence, control = Presence(), ControlLease()
    pilot = WebView(role="pilot", port=0, emit=intents.append, presence=presence, control=control).start()
    supervisor = WebView(role="supervisor", port=0, emit=intents.append, presence=presence, control=control).start()
    yield pilot, supervisor, intents
    pilot.stop()
    supervisor.stop()


def key_of(client: RawViserClient, timeout_s: float = 15.0) -> str | None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for m in client.messages:
            props = m.get("props")
            found = KEY.search(str(props.get("content", ""))) if isinstance(props, dict) else None
            if found:
                return found.group(1)
        client.pump(0.2)
    return None


def sticks_link(view: WebView, key: str):
    return connect(f"ws://127.0.0.1:{view.sticks.port}/sticks?key={key}", open_timeout=10)


def reply(ws) -> dict:
    return json.loads(ws.recv(timeout=10))


STICKS = {"t": "sticks", "x": 0.5, "y": -0.25, "z": 0.75, "r": 0.0}


def test_the_page_in_control_drives_and_stop_or_a_closed_connection_holds(views, caplog):
    pilot_view, _, intents = views
    page = RawViserClient(pilot_view.port)
    try:
        key = key_of(page)
        assert key
        wait_until(lambda: pilot_view.control.holder is not None, "the first pilot page to hold control")
        with sticks_link(pilot_view, key) as ws:
            ws.send(json.dumps(STICKS))
            assert reply(ws) == {"state": "flying", "message": "flying by the sticks"}
            for _ in range(4):
                ws.send(json.dumps(STICKS))
            wait_until(lambda: len(intents) == 5, "five manual_control intents")
            assert {i.name for i in intents} == {"manual_control"}
            assert intents[0].args == {"x": 0.5, "y": -0.25, "z": 0.75, "r": 0.0}
            assert intents[0].origin.endswith("(gamepad)")
            ws.send(json.dumps({"t": "stop", "why": "sticks released"}))
            assert reply(ws) == {"state": "holding", "message": "sticks released: holding"}
            assert intents[-1].name == "manual_stop"
            ws.send(json.dumps(STICKS))
            assert reply(ws)["state"] == "flying"
        # the page's connection ended while its sticks were off centre: hold now, not in 0.5 s
        wait_until(lambda: intents[-1].name == "manual_stop", "manual_stop when the connection closed")
        with sticks_link(pilot_view, key) as ws, caplog.at_level(logging.WARNING, logger="ui.control"):
            ws.send(json.dumps(STICKS))
            assert reply(ws)["state"] == "flying"
            n = len(intents)
            page.close()  # the browser went away while flying
            wait_until(lambda: intents[-1].name == "manual_stop" and len(intents) > n, "manual_stop when the page left")
        assert not [r for r in caplog.records if "REFUSED" in r.getMessage()]
    finally:
        page.close()


def test_a_page_without_control_is_refused_and_audited_once(views, caplog):
    pilot_view, _, intents = views
    holder = RawViserClient(pilot_view.port)
    other = None
    try:
        assert key_of(holder)
        wait_until(lambda: pilot_view.control.holder is not None, "the first page to hold control")
        other = RawViserClient(pilot_view.port)
        key = key_of(other)
        wait_until(lambda: len(pilot_view.pages) == 2, "two pages")
        with caplog.at_level(logging.WARNING, logger="ui.control"), sticks_link(pilot_view, key) as ws:
            ws.send(json.dumps(STICKS))
            r = reply(ws)
            assert r["state"] == "refused" and "this page is not in control" in r["message"]
            for _ in range(25):  # a second of sticks
                ws.send(json.dumps(STICKS))
            ws.send(json.dumps({"t": "stop", "why": "sticks released"}))
            assert reply(ws)["state"] == "holding"
        assert intents == []
        assert len([r for r in caplog.records if "REFUSED manual_control" in r.getMessage()]) == 1
    finally:
        holder.close()
        if other is not None:
            other.close()


def test_supervisor_gets_no_key_and_a_foreign_key_opens_nothing(views):
    pilot_view, supervisor_view, intents = views
    watcher = RawViserClient(supervisor_view.port)
    try:
        watcher.wait_for_label("Select person")
        assert key_of(watcher, timeout_s=2.0) is None
        assert supervisor_view.sticks is None
        with sticks_link(pilot_view, "a-guessed-key") as ws:
            with pytest.raises(ConnectionClosed) as e:
                ws.recv(timeout=10)
            assert e.value.rcvd.code == 1008
        assert intents == []
    finally:
        watcher.close()


def test_a_page_gets_its_key_only_after_the_token():
    intents: list = []
    view = WebView(role="pilot", port=0, token=TOKEN, emit=intents.append).start()
    client = RawViserClient(view.port)
    try:
        client.wait_for_label("Token")
        assert key_of(client, timeout_s=2.0) is None
        _log_in(client, TOKEN)
        assert key_of(client)
    finally:
        client.close()
        view.stop()
