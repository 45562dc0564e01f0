"""Manual control from the browser's Gamepad API: the page reads `navigator.getGamepads()` at 25 Hz
and sends the sticks to the station, which turns them into `manual_control` intents (MANUAL_CONTROL
at the vehicle) for the pilot page in control.

How a script of ours runs in viser's page: viser renders `gui.add_html` content as innerHTML, where a
`<script>` element never runs but an inline event handler does. The pilot page's gamepad line carries
an `<img>` whose source cannot load; its `onerror` loads `gamepad.js` (next to this file) from the
stick link. viser's own websocket carries only viser's messages and its HTTP server only serves its
client build, so the sticks travel over a websocket of their own (`StickLink`): one per pilot view,
on the view's host (and, behind HTTPS, with the view's certificate), a port chosen by the system.

Who may drive: each open pilot page gets a random key (`secrets.token_urlsafe`) inside its own
client-scoped HTML, which viser sends only to that page and only once it has given the token; a
supervisor's page gets no gamepad line and no key. A connection without a live key is closed
(1008). Every stick message is decided by the view's control lease like any click
(`WebView.submit`): a pilot page without control is refused (told on the page; the refusal audited
and popped up at most every `REFUSAL_REPEAT_S`, not 25 times a second).

The dead-man rule, in the page: sticks centred and no button pressed, the gamepad gone, or the page
hidden -> one `stop` message, then silence (the station sends `manual_stop`: centred sticks, then
Hold). The station's manual lane holds too when the sticks stop coming for 0.5 s without a word
(a closed tab, a crashed browser, a lost network), and so does the link when a driving page's
websocket closes.
"""
from __future__ import annotations

import asyncio
import http
import json
import logging
import math
import secrets
import ssl
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import parse_qs, urlsplit

from fusion.types import Intent

if TYPE_CHECKING:
    from ui.web import Page, WebView

log = logging.getLogger("ui.gamepad")

SCRIPT = Path(__file__).with_name("gamepad.js")
REFUSAL_REPEAT_S = 5.0
HELP = ("Mode 2: left stick throttle and yaw, right stick pitch and roll; the first sticks switch to "
        "position control. Release the sticks or leave the page and the vehicle holds.")
MAX_MESSAGE_BYTES = 1024  # a stick message is ~80 bytes

OnMessage = Callable[[dict], "dict | None"]


class StickLink:
    """The websocket pilot pages send their sticks over (thread of its own, like ui.tls.TlsFront).

    `GET /gamepad.js` serves the page script; `/sticks?key=K` is one page's stick channel, K given by
    `open()` and revoked by `close()`."""

    SCRIPT = SCRIPT
    SOCKET_PATH = "/sticks"
    SCRIPT_PATH = "/gamepad.js"
    BOOT_GLOBAL = "__aerotagGamepad"  # where the loader leaves the script's settings, once per page

    def __init__(self, host: str, *, ssl_context: ssl.SSLContext | None = None, port: int = 0) -> None:
        self.host, self.requested_port, self.ssl_context = host, port, ssl_context
        self.port = 0
        self._handlers: dict[str, OnMessage] = {}
        self._conns: dict[str, set] = {}
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._server = None
        self._thread = threading.Thread(target=self._loop.run_forever, name="web-sticks", daemon=True)
        self._script = self.SCRIPT.read_bytes()

    @property
    def scheme(self) -> str:
        return "wss" if self.ssl_context is not None else "ws"

    def start(self) -> "StickLink":
        self._thread.start()
        try:
            asyncio.run_coroutine_threadsafe(self._listen(), self._loop).result(timeout=10)
        except OSError as e:
            self.stop()
            raise OSError(e.errno, f"the gamepad's stick link cannot listen on {self.host}:{self.requested_port} "
                          f"(web.gamepad_port): {e.strerror or e}") from None
        log.info("stick link on %s://%s:%d", self.scheme, self.host, self.port)
        return self

    async def _listen(self) -> None:
        from websockets.asyncio.server import serve

        self._server = await serve(self._serve, self.host, self.requested_port, ssl=self.ssl_context,
                                   process_request=self._http, max_size=MAX_MESSAGE_BYTES, compression=None)
        self.port = self._server.sockets[0].getsockname()[1]

    def stop(self) -> None:
        if not self._loop.is_running():
            return

        async def close() -> None:
            if self._server is not None:
                self._server.close()
                await self._server.wait_closed()

        try:
            asyncio.run_coroutine_threadsafe(close(), self._loop).result(timeout=5)
        except Exception:  # a connection that will not close must not hold the station's shutdown
            log.warning("stick link: closing took too long")
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)

    def open(self, on_message: OnMessage) -> str:
        """A new page's key; `on_message(msg)` is called for each message (in this link's thread) and
        with `{"t": "closed"}` when the page's connection ends; what it returns is sent back."""
        key = secrets.token_urlsafe(18)
        with self._lock:
            self._handlers[key] = on_message
        return key

    def close(self, key: str) -> None:
        """The page has gone: its key opens nothing any more and its connection is closed."""
        with self._lock:
            self._handlers.pop(key, None)
            conns = list(self._conns.pop(key, ()))
        for c in conns:
            asyncio.run_coroutine_threadsafe(c.close(1008, "page closed"), self._loop)

    def loader(self, key: str) -> str:
        """An `<img>` for a page's client-scoped HTML whose `onerror` loads this link's script (once per
        page) with the page's socket URL for `key`, on the host the browser reached the view by."""
        boot = {"url": f"{self.scheme}://HOST:{self.port}{self.SOCKET_PATH}?key={key}",
                "script": f"{'https' if self.ssl_context else 'http'}://HOST:{self.port}{self.SCRIPT_PATH}"}
        g = self.BOOT_GLOBAL
        js = (f"if(!window.{g}){{var h=location.hostname.indexOf(':')>=0?'['+location.hostname+']'"
              ":location.hostname,c=" + json.dumps(boot).replace('"', "'") + ";c.url=c.url.replace('HOST',h);"
              f"c.script=c.script.replace('HOST',h);window.{g}=c;var s=document.createElement"
              "('script');s.src=c.script;document.head.appendChild(s);}")
        return f"<img alt='' src='data:,' style='display:none' onerror=\"{js}\">"

    def _http(self, connection, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        path = urlsplit(request.path).path
        if request.headers.get("Upgrade", "").lower() == "websocket" and path == self.SOCKET_PATH:
            return None
        if path == self.SCRIPT_PATH:
            return Response(http.HTTPStatus.OK, "OK", Headers({
                "Content-Type": "application/javascript; charset=utf-8", "Cache-Control": "no-cache",
                "Content-Length": str(len(self._script))}), self._script)
        return Response(http.HTTPStatus.NOT_FOUND, "Not Found", Headers({"Content-Length": "0"}), b"")

    async def _serve(self, conn) -> None:
        key = parse_qs(urlsplit(conn.request.path).query).get("key", [""])[0]
        with self._lock:
            handler = self._handlers.get(key) if key else None
            if handler is not None:
                self._conns.setdefault(key, set()).add(conn)
        if handler is None:
            log.warning("stick link: REFUSED a connection from %s: no open pilot page has its key",
                        conn.remote_address[0] if conn.remote_address else "?")
            await conn.close(1008, "unknown or expired page key")
            return
        try:
            async for raw in conn:
                try:
                    msg = json.loads(raw)
                    if not isinstance(msg, dict):
                        raise ValueError("not a JSON object")
                except ValueError as e:
                    reply: dict | None = {"state": "error", "message": f"not a stick message: {e}"}
                else:
                    reply = handler(msg)
                if reply is not None:
                    await conn.send(json.dumps(reply))
        except Exception as e:  # a broken connection is the page's problem, never the link's
            log.info("stick link: connection ended: %s", e)
        finally:
            with self._lock:
                self._conns.get(key, set()).discard(conn)
            handler({"t": "closed"})


def _stick(msg: dict, name: str, lo: float, hi: float) -> float:
    v = msg.get(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise ValueError(f"{name} must be a number in {lo:g}..{hi:g}, not {v!r}")
    return float(v)


class GamepadLine:
    """One pilot page's gamepad: the status line (which loads the page script) and what its sticks do."""

    def __init__(self, view: "WebView", page: "Page", gui, link: StickLink) -> None:
        self.view, self.page, self.link = view, page, link
        self.origin = f"pilot@{page.address} (gamepad)"
        self.driving = False
        self.state = ""
        self._told_refusal_s = -math.inf
        self.key = link.open(self._on_message)
        self.html = gui.add_html(
            "<div data-aerotag='gamepad' data-state='loading' style='font-size:12px;padding:0 6px' "
            f"title='{HELP}'>"
            f"<span data-aerotag='gamepad-text'>Gamepad: starting</span>{link.loader(self.key)}</div>")

    def close(self) -> None:
        self.link.close(self.key)

    def _reply(self, state: str, message: str) -> dict | None:
        if (state, message) == self.state:
            return None
        self.state = (state, message)
        return {"state": state, "message": message}

    def _on_message(self, msg: dict) -> dict | None:
        kind = msg.get("t")
        if kind == "sticks":
            return self._sticks(msg)
        if kind in ("stop", "closed"):
            why = str(msg.get("why", "the page closed"))[:80]
            if self.driving:
                self.driving = False
                stop = Intent("manual_stop", {"why": why}, origin=self.origin)
                holder = self.view.control.holder
                if kind == "closed" and (holder is None or holder.client_id == self.page.client.client_id):
                    # the page that was flying has gone (and with it its place in the lease): its
                    # sticks were the last word, and a stop only holds, so it goes without a decision
                    self.view.emit(stop)
                else:
                    self.view.submit(self.page, stop)
            if kind == "closed":
                self.state = ""  # a new connection from this page is told its state afresh
                return None
            return self._reply("holding", f"{why}: holding")
        return self._reply("error", f"unknown stick message {str(kind)[:40]!r} (known: sticks, stop)")

    def _sticks(self, msg: dict) -> dict | None:
        try:
            args = {"x": _stick(msg, "x", -1, 1), "y": _stick(msg, "y", -1, 1), "z": _stick(msg, "z", 0, 1),
                    "r": _stick(msg, "r", -1, 1)}
        except ValueError as e:
            self.state = ""  # tell each bad message: a page that sends them is broken
            return self._reply("error", f"sticks refused: {e}")
        intent = Intent("manual_control", args, origin=self.origin)
        d = self.view.control.decide(self.page.client.client_id, intent.name)
        if not d.allowed:
            self.driving = False
            now = time.monotonic()
            if now - self._told_refusal_s >= REFUSAL_REPEAT_S:
                self._told_refusal_s = now
                self.view.submit(self.page, intent)  # refuses again, and audits it and tells the page
            return self._reply("refused", f"refused: {d.reason}")
        if self.view.submit(self.page, intent):
            self.driving = True
            return self._reply("flying", "flying by the sticks")
        return self._reply("refused", "refused")
