"""HTTPS for the web view: a TLS front in the station process, so no secret crosses a network in clear.

viser serves plain HTTP/WebSocket only. With a certificate (`web.tls_cert`, `web.tls_key`), viser binds
an ephemeral port on 127.0.0.1 and this front listens on `web.host:web.port`, terminates TLS and pipes
each connection's bytes to viser unchanged (HTTP, then the WebSocket upgrade). Browsers see
`https://` and `wss://`; nothing beyond this machine ever reaches the plain port.

The front remembers which loopback port carries which browser, so the pages still list and audit the
browser's own address (`peer_of`), not 127.0.0.1.
"""
from __future__ import annotations

import asyncio
import logging
import ssl
import threading
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("ui.tls")


class TlsError(ValueError):
    """The certificate or key cannot be used (missing, unreadable, not a matching PEM pair)."""


@dataclass(frozen=True, slots=True)
class TlsFiles:
    cert: str
    key: str

    def context(self) -> ssl.SSLContext:
        for what, p in (("certificate", self.cert), ("private key", self.key)):
            if not Path(p).is_file():
                raise TlsError(f"web TLS {what} {p!r} does not exist")
        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        try:
            ctx.load_cert_chain(self.cert, self.key)
        except (ssl.SSLError, OSError) as e:
            raise TlsError(f"web TLS certificate {self.cert!r} / key {self.key!r} unusable: {e}") from e
        return ctx


class TlsFront:
    """TLS listener on (host, port) that forwards every connection to 127.0.0.1:backend_port."""

    def __init__(self, files: TlsFiles, host: str, port: int, backend_port: int) -> None:
        self.ctx = files.context()  # fails before anything binds
        self.host, self.requested_port, self.backend_port = host, port, backend_port
        self.port = 0
        self._peers: dict[int, str] = {}  # loopback source port towards viser -> browser address
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._server: asyncio.base_events.Server | None = None
        self._thread = threading.Thread(target=self._loop.run_forever, name="web-tls", daemon=True)

    def start(self) -> "TlsFront":
        self._thread.start()
        fut = asyncio.run_coroutine_threadsafe(self._listen(), self._loop)
        fut.result(timeout=10)
        return self

    async def _listen(self) -> None:
        self._server = await asyncio.start_server(self._handle, self.host, self.requested_port, ssl=self.ctx,
                                                  ssl_handshake_timeout=10)
        self.port = self._server.sockets[0].getsockname()[1]

    def stop(self) -> None:
        async def close() -> None:
            if self._server is not None:
                self._server.close()
            for t in [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]:
                t.cancel()

        if self._loop.is_running():
            asyncio.run_coroutine_threadsafe(close(), self._loop).result(timeout=5)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)

    def peer_of(self, backend_source_port: int) -> str | None:
        with self._lock:
            return self._peers.get(backend_source_port)

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername") or ("?", 0)
        try:
            breader, bwriter = await asyncio.open_connection("127.0.0.1", self.backend_port)
        except OSError as e:
            log.warning("TLS front: viser not reachable on 127.0.0.1:%d: %s", self.backend_port, e)
            writer.close()
            return
        local = bwriter.get_extra_info("sockname")[1]
        with self._lock:
            self._peers[local] = f"{peer[0]}:{peer[1]}"
        try:
            await asyncio.gather(_pipe(reader, bwriter), _pipe(breader, writer))
        finally:
            with self._lock:
                self._peers.pop(local, None)


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while data := await reader.read(65536):
            writer.write(data)
            await writer.drain()
    except (ConnectionError, ssl.SSLError, OSError):
        pass  # the other side went away: close both
    finally:
        try:
            if writer.can_write_eof() and not writer.is_closing():
                writer.write_eof()
        except (OSError, RuntimeError, ssl.SSLError):
            pass
        writer.close()

