"""A page gets its 3D scene, and one render request, before any panel; its panels come once the
browser has drawn the scene, and also from a browser that never draws one (a hidden tab).

Without a GPU the browser's first 3D frame compiles every shader in software and holds the page's
main thread for seconds: drawn before the panels, it no longer freezes the video as it starts. The
browser here is a client speaking viser's own wire protocol (tests/test_security_web.py's
RawViserClient), so the order of what the server sends is seen exactly; what chromium makes of it
is `gcs bench web-latency`'s figure.
"""
from __future__ import annotations

import pytest

from test_security_web import RawViserClient
from ui.web import Page, WebView

PANEL_TYPES = {"GuiPanelMessage", "GuiHtmlMessage", "GuiDropdownMessage", "GuiButtonMessage", "GuiImageMessage"}


@pytest.fixture
def view():
    v = WebView(role="pilot", host="127.0.0.1", port=0).start()
    try:
        yield v
    finally:
        v.stop()


def _types_until_panels(client: RawViserClient) -> list[str]:
    client.wait_for_label("Select person", timeout_s=60.0)
    return [m["type"] for m in client.messages]


def _first(types: list[str], wanted) -> int:
    return next(i for i, t in enumerate(types) if t in wanted)


def test_scene_and_render_request_come_before_any_panel_and_the_drawn_page_gets_its_panels(view, monkeypatch):
    # longer than the test waits: only the answered render lets the panels through in time
    monkeypatch.setattr(Page, "FIRST_SCENE_TIMEOUT_S", 300.0)
    c = RawViserClient(view.port)
    try:
        types = _types_until_panels(c)
        request = types.index("GetRenderRequestMessage")
        assert request < _first(types, PANEL_TYPES), types
        assert types.index("GridMessage") < request
        ground = [i for i, m in enumerate(c.messages) if m["type"] == "ImageMessage" and m.get("name") == "/map/ground"]
        assert ground and ground[0] < request, "the textured ground's shader is compiled with the rest"
    finally:
        c.close()


def test_a_page_that_never_draws_still_gets_its_panels(view, monkeypatch):
    monkeypatch.setattr(Page, "FIRST_SCENE_TIMEOUT_S", 0.5)
    c = RawViserClient(view.port, draws=False)
    try:
        types = _types_until_panels(c)
        assert types.index("GetRenderRequestMessage") < _first(types, PANEL_TYPES)
    finally:
        c.close()
