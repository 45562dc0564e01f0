"""The video off the page's main thread: each page's JPEGs over a websocket of their own, drawn by a
Web Worker on an OffscreenCanvas (`video.js`, next to this file).

Why: without a GPU (software WebGL) every 3D frame holds the page's main thread while the compositor
reads it back, and viser's image (`gui.add_image`: bytes over viser's websocket, a blob URL, an
`<img>`) is set and decoded on that thread, so it waits for the 3D map. A worker's OffscreenCanvas is
shown by the compositor without the main thread.

How it reaches the page: the same way as the gamepad's sticks (`ui.gamepad.StickLink`, whose server
this reuses): one link per view, on the view's host and, behind HTTPS, with its certificate; a port
chosen by the system. Each open page gets a random key inside its own client-scoped HTML (sent only
once it has given the token, the supervisor's page included); its line's `<img onerror>` loads
`video.js` from the link, which starts the worker with `ws(s)://HOST:PORT/video?key=K`. A connection
without a live key is closed (1008) and gets no frame. The link sends each page the newest JPEG the
view encoded for it (the same bytes, frame number in the COM segment), dropping a frame that the
next one overtakes before it could be sent.

The fallback: the viser image stays in the page and is kept current until the worker says it has
drawn ("drawing"), and again whenever its connection ends; a browser without Worker or
OffscreenCanvas never connects and keeps the viser image.
"""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from ui.gamepad import StickLink

log = logging.getLogger("ui.video_link")

SCRIPT = Path(__file__).with_name("video.js")


class _Newest:
    """One page's newest frame not yet sent (lives on the link's loop)."""

    def __init__(self) -> None:
        self.data: bytes | None = None
        self.sent: bytes | None = None
        self.ready = asyncio.Event()

    def offer(self, data: bytes) -> None:
        if data is not self.sent:
            self.data = data
            self.ready.set()


class VideoLink(StickLink):
    """The websocket the pages' video workers read their frames from.

    `GET /video.js` serves the page script; `/video?key=K` is one page's frame channel, K given by
    `open()` and revoked by `close()`; `push(K, jpeg)` offers that page its newest frame."""

    SCRIPT = SCRIPT
    SOCKET_PATH = "/video"
    SCRIPT_PATH = "/video.js"
    BOOT_GLOBAL = "__aerotagVideo"

    def __init__(self, host: str, *, ssl_context=None, port: int = 0) -> None:
        super().__init__(host, ssl_context=ssl_context, port=port)
        self._newest: dict[str, _Newest] = {}

    def start(self) -> "VideoLink":
        try:
            super().start()
        except OSError as e:
            raise OSError(e.errno, f"the video link cannot listen on {self.host}:{self.requested_port}: "
                          f"{e.strerror or e}") from None
        log.info("video link on %s://%s:%d", self.scheme, self.host, self.port)
        return self

    def open(self, on_message: Callable[[dict], dict | None]) -> str:
        key = super().open(on_message)
        asyncio.run_coroutine_threadsafe(self._add(key), self._loop).result(timeout=5)
        return key

    async def _add(self, key: str) -> None:
        self._newest[key] = _Newest()

    def close(self, key: str) -> None:
        super().close(key)
        self._loop.call_soon_threadsafe(self._newest.pop, key, None)

    def push(self, key: str, data: bytes) -> None:
        """Offer the page with this key its newest frame (any thread; cheap when nobody reads it)."""
        if self._loop.is_running():
            self._loop.call_soon_threadsafe(self._offer, key, data)

    def _offer(self, key: str, data: bytes) -> None:
        slot = self._newest.get(key)
        if slot is not None:
            slot.offer(data)

    async def _serve(self, conn) -> None:
        key = parse_qs(urlsplit(conn.request.path).query).get("key", [""])[0]
        slot = self._newest.get(key) if key else None
        if slot is None:
            log.warning("video link: REFUSED a connection from %s: no open page has its key",
                        conn.remote_address[0] if conn.remote_address else "?")
            await conn.close(1008, "unknown or expired page key")
            return
        sender = asyncio.ensure_future(self._send(conn, slot))
        try:
            await super()._serve(conn)  # reads the page's words until the connection ends
        finally:
            sender.cancel()

    async def _send(self, conn, slot: _Newest) -> None:
        try:
            while True:
                await slot.ready.wait()
                slot.ready.clear()
                data, slot.data = slot.data, None
                if data is None:
                    continue
                slot.sent = data
                await conn.send(data)  # waits while the page reads slowly: newer frames replace older
        except asyncio.CancelledError:
            raise
        except Exception as e:  # a closed connection: the reader's end says so
            log.debug("video link: sending ended: %s", e)


class VideoLine:
    """One page's video line: where the worker's canvas goes (and what loads its script), and whether
    the worker is drawing (then the viser image is hidden and no longer sent)."""

    def __init__(self, gui, link: VideoLink) -> None:
        self.link = link
        self.drawing = False
        self.key = link.open(self._on_message)
        self.html = gui.add_html(f"<div data-aerotag='video-live' style='line-height:0'>{link.loader(self.key)}</div>")

    def push(self, data: bytes) -> None:
        self.link.push(self.key, data)

    def close(self) -> None:
        self.link.close(self.key)

    def _on_message(self, msg: dict) -> dict | None:
        kind = msg.get("t")
        if kind in ("drawing", "closed"):
            drawing = kind == "drawing"
            if drawing != self.drawing:
                self.drawing = drawing
                log.info("video link: a page's worker %s", "draws the video" if drawing else
                         "has gone: the viser image is the video again")
            return None
        return {"state": "error", "message": f"unknown video message {str(kind)[:40]!r} (known: drawing)"}
