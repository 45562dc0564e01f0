"""Web view roles and tokens under attack, at the wire: a client that speaks viser's websocket protocol
itself (no browser, so nothing the page hides can stop it) tries the pilot's actions from the
supervisor's view and from a pilot connection that never gave the token. Only a pilot page that gave
the token gets an intent through — the positive control that proves the forged messages are well formed.
"""
from __future__ import annotations

import threading
import time

import msgspec
import pytest
import viser
import zstandard
from websockets.sync.client import connect

from ui.roles import Presence
from ui.web import WebView

TOKEN = "correct-horse-battery"


def _black_jpeg(width: int, height: int) -> bytes:
    import cv2
    import numpy as np

    return cv2.imencode(".jpg", np.zeros((height, width, 3), np.uint8))[1].tobytes()


class RawViserClient:
    """A hand-rolled viser client: decodes the server's windows, sends any message it likes, and answers
    a render request with a frame as a browser that draws its 3D scene does (unless `draws=False`)."""

    def __init__(self, port: int, *, ssl_context=None, draws: bool = True) -> None:
        self.draws = draws
        scheme = "wss" if ssl_context is not None else "ws"
        self.ws = connect(f"{scheme}://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                          open_timeout=10, ssl=ssl_context)
        self.messages: list[dict] = []
        # read all the time, as a browser does: a page waits for its first 3D frame before its panels
        self._reader = threading.Thread(target=self._read, name="raw-viser-client", daemon=True)
        self._reader.start()
        self.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -10.0, 10.0],
                   "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 720, "image_width": 1280,
                   "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]})

    def send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def _read(self) -> None:
        while True:
            try:
                raw = self.ws.recv()
            except Exception:  # closed
                return
            n, c = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
            inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + c], max_output_size=n)
            for m in msgspec.msgpack.decode(inner)["messages"]:
                self.messages.append(m)
                if m["type"] == "GetRenderRequestMessage" and self.draws:
                    try:
                        self.send({"type": "GetRenderResponseMessage", "payload": _black_jpeg(m["width"], m["height"]),
                                   "render_uuid": m["render_uuid"]})
                    except Exception:  # closed meanwhile
                        return

    def pump(self, seconds: float) -> None:
        """Let `seconds` of the server's messages arrive."""
        time.sleep(seconds)

    def wait_for_label(self, label: str, timeout_s: float = 15.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            uid = self.uuid_of(label)
            if uid:
                return uid
            self.pump(0.2)
        raise AssertionError(f"no GUI element labelled {label!r} arrived")

    def uuid_of(self, label: str) -> str | None:
        for m in self.messages:
            props = m.get("props") or {}
            if m.get("uuid") and isinstance(props, dict) and props.get("label") == label:
                return m["uuid"]
        return None

    def labels(self) -> set[str]:
        return {str((m.get("props") or {}).get("label")) for m in self.messages
                if isinstance(m.get("props"), dict) and m.get("uuid")}

    def uuids(self) -> set[str]:
        return {m["uuid"] for m in self.messages if isinstance(m.get("uuid"), str)}

    def click(self, uuid: str) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}})

    def set_value(self, uuid: str, value) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    def close(self) -> None:
        self.ws.close()


@pytest.fixture
def views():
    intents: list = []
    presence = Presence()
    pilot = WebView(role="pilot", port=0, token=TOKEN, emit=intents.append, presence=presence).start()
    supervisor = WebView(role="supervisor", port=0, emit=intents.append, presence=presence).start()
    yield pilot, supervisor, intents
    pilot.stop()
    supervisor.stop()


def _log_in(client: RawViserClient, token: str) -> None:
    text, enter = client.wait_for_label("Token"), client.wait_for_label("Enter")
    client.set_value(text, token)
    client.pump(0.3)
    client.click(enter)


def test_only_an_authorised_pilot_connection_can_act(views):
    pilot_view, supervisor_view, intents = views
    pilot = RawViserClient(pilot_view.port)
    intruder = RawViserClient(pilot_view.port)
    watcher = RawViserClient(supervisor_view.port)
    try:
        # The genuine pilot gives the token and lands the drone: the forged-message format works.
        _log_in(pilot, TOKEN)
        land = pilot.wait_for_label("Land")
        pilot.click(land)
        deadline = time.monotonic() + 10
        while not any(i.name == "land" for i in intents) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [i.name for i in intents] == ["land"], intents
        intents.clear()

        # No session: a pilot-view connection that never gave the token, replaying the pilot's button
        # ids and clicking everything it was sent.
        intruder.wait_for_label("Token")
        intruder.pump(0.5)
        assert "Land" not in intruder.labels() and "Take off" not in intruder.labels()
        pilot.pump(0.2)
        for uid in pilot.uuids() | intruder.uuids() - {intruder.uuid_of("Enter")}:
            intruder.click(uid)
        # Supervisor session: the same, from the read-only view.
        watcher.pump(1.0)
        assert "Land" not in watcher.labels()
        for uid in pilot.uuids() | watcher.uuids():
            watcher.click(uid)
            watcher.set_value(uid, "v1")
        for c in (intruder, watcher, pilot):
            c.pump(1.0)
        assert intents == [], f"intents from unauthorised sessions: {intents}"
        # ... and the supervisor view never grew controls.
        assert all(p.controls is None for p in supervisor_view.pages.values())
    finally:
        for c in (pilot, intruder, watcher):
            c.close()


def test_wrong_tokens_give_no_controls(views):
    pilot_view, _sup, intents = views
    c = RawViserClient(pilot_view.port)
    try:
        _log_in(c, "not-the-token")
        c.pump(1.0)
        assert "Land" not in c.labels()
        assert not pilot_view.pages, "a page opened for a wrong token"
        assert [v.authorised for v in pilot_view.presence.visitors() if v.role == "pilot"] == [False]
        assert intents == []
    finally:
        c.close()


def test_a_pilot_page_s_buttons_work_from_the_moment_they_arrive(views, monkeypatch):
    """The browser has a page's buttons before the page is fully built (CI once saw a Land clicked in
    that moment refused as "not an open pilot page"); here the building is held back a second after
    the controls exist, and a click then goes through, with control already this page's."""
    import ui.web

    built = ui.web.Page.__init__

    def slow_init(self, *a, **kw):
        built(self, *a, **kw)
        time.sleep(1.0)

    monkeypatch.setattr(ui.web.Page, "__init__", slow_init)
    pilot_view, _sup, intents = views
    c = RawViserClient(pilot_view.port)
    try:
        _log_in(c, TOKEN)
        c.click(c.wait_for_label("Hold"))  # not an emergency command: it needs control
        deadline = time.monotonic() + 10
        while not intents and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [i.name for i in intents] == ["hold"], intents
    finally:
        c.close()


def test_a_page_whose_browser_leaves_while_it_is_built_never_opens_nor_keeps_control(views, monkeypatch):
    import ui.web

    built = ui.web.Page.__init__
    made = []

    def slow_init(self, *a, **kw):
        built(self, *a, **kw)
        made.append(self)
        time.sleep(1.0)

    monkeypatch.setattr(ui.web.Page, "__init__", slow_init)
    pilot_view, _sup, intents = views
    c = RawViserClient(pilot_view.port)
    _log_in(c, TOKEN)
    c.wait_for_label("Hold")  # the page is being built ...
    c.close()  # ... and its browser goes
    deadline = time.monotonic() + 10
    while not (made and made[0].closed) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.2)  # the building has ended
    assert made and made[0].closed
    assert pilot_view.pages == {} and pilot_view.control.holder is None
    made[0].controls.send("hold")  # a late callback of the gone page
    assert intents == []
