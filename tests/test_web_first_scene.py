"""A page gets its 3D scene, and one render request, before any panel; its panels come once the
browser has drawn the scene, and also from a browser that never draws one (a hidden tab).

Without a GPU the browser's first 3D frame compiles every shader in software and holds the page's
main thread for seconds: drawn before the panels, it no longer freezes the video as it starts. The
browser here is a websocket client speaking viser's own wire protocol, so the order of what the
server sends is seen exactly; what chromium makes of it is `gcs bench web-latency`'s figure.
"""
from __future__ import annotations

import asyncio

import cv2
import msgspec
import numpy as np
import pytest
import viser
import websockets
import zstandard

from ui.web import Page, WebView

PANEL_TYPES = {"GuiPanelMessage", "GuiHtmlMessage", "GuiDropdownMessage", "GuiButtonMessage", "GuiImageMessage"}


def _decode(raw: bytes) -> list[dict]:
    """One server window: [8 B inner size][8 B compressed size][zstd msgpack][binary buffers]."""
    inner_n = int.from_bytes(raw[:8], "little")
    comp_n = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + comp_n], max_output_size=inner_n)
    return msgspec.msgpack.decode(inner)["messages"]


def _camera() -> bytes:
    return msgspec.msgpack.encode({
        "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (0.0, -45.0, 40.0),
        "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 800, "image_width": 1280,
        "look_at": (0.0, 0.0, 0.0), "up_direction": (0.0, 0.0, 1.0)})


async def _page_messages(url: str, *, answer_render: bool, limit_s: float = 60.0) -> list[dict]:
    """Every message the page gets until its "Select person" panel, answering the render request
    with a drawn frame when asked to (as a browser that draws the scene does)."""
    got: list[dict] = []
    async with websockets.connect(url.replace("http://", "ws://"), max_size=None,
                                  subprotocols=[f"viser-v{viser.__version__}"]) as ws:
        await ws.send(_camera())  # viser counts a client as connected from its first camera message
        async with asyncio.timeout(limit_s):
            while True:
                for m in _decode(await ws.recv()):
                    got.append(m)
                    if m["type"] == "GetRenderRequestMessage" and answer_render:
                        ok, jpeg = cv2.imencode(".jpg", np.zeros((m["height"], m["width"], 3), np.uint8))
                        await ws.send(msgspec.msgpack.encode({"type": "GetRenderResponseMessage",
                                                              "payload": jpeg.tobytes(),
                                                              "render_uuid": m["render_uuid"]}))
                    if m["type"] == "GuiDropdownMessage" and m["props"]["label"] == "Select person":
                        return got


@pytest.fixture
def view():
    v = WebView(role="pilot", host="127.0.0.1", port=0).start()
    try:
        yield v
    finally:
        v.stop()


def _first(types: list[str], wanted) -> int:
    return next(i for i, t in enumerate(types) if t in wanted)


def test_scene_and_render_request_come_before_any_panel_and_the_drawn_page_gets_its_panels(view, monkeypatch):
    # longer than the test waits: only the answered render lets the panels through in time
    monkeypatch.setattr(Page, "FIRST_SCENE_TIMEOUT_S", 300.0)
    msgs = asyncio.run(_page_messages(view.url, answer_render=True))
    types = [m["type"] for m in msgs]
    request = types.index("GetRenderRequestMessage")
    assert request < _first(types, PANEL_TYPES), types
    assert types.index("GridMessage") < request
    ground = [i for i, m in enumerate(msgs) if m["type"] == "ImageMessage" and m.get("name") == "/map/ground"]
    assert ground and ground[0] < request, "the textured ground's shader is compiled with the rest"


def test_a_page_that_never_draws_still_gets_its_panels(view, monkeypatch):
    monkeypatch.setattr(Page, "FIRST_SCENE_TIMEOUT_S", 0.5)
    msgs = asyncio.run(_page_messages(view.url, answer_render=False))
    types = [m["type"] for m in msgs]
    assert "GetRenderRequestMessage" in types
    assert types.index("GetRenderRequestMessage") < _first(types, PANEL_TYPES)
