"""Twins of the phone sensor apps `gcs watch-bridge` reads, speaking their public APIs over real HTTP.

- `PhyphoxServer`: phyphox's remote-access REST interface (phyphox wiki, "Remote-interface
  communication"): `/get` with `buffer=since|timebuffer` selections, `/time` START events, `/control`.
- `sensor_logger_messages` + `push`: what Sensor Logger's HTTP Push POSTs (awesome-sensor-logger,
  PUSHING.md): `{"messageId", "sessionId", "deviceId", "payload": [{"name", "time" (Unix ns), "values"}]}`.

They serve given sensor series (a recording such as HAPT, or a synthetic signal), so a test or an
evaluation knows exactly what the phone measured. Loopback only.
"""
from __future__ import annotations

import json
import math
import threading
import time
import urllib.error
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlparse

import numpy as np

# (experiment time s (n,), values (n, 3)) of one sensor
Series = tuple[np.ndarray, np.ndarray]
BUFFERS = {"acc": ("accX", "accY", "accZ", "acc_time"), "gyro": ("gyrX", "gyrY", "gyrZ", "gyr_time")}


class PhyphoxServer:
    """A phone running phyphox with remote access on, measuring `acc` (with g) and `gyro`.

    `live`: readings appear as experiment time passes after `/control?cmd=start` (or at once with
    `started=True`); otherwise the whole experiment is there from the start, as after a finished run.
    `faults`: raw bodies answered to the next `/get` requests instead of the data (bad-input tests).
    """

    def __init__(self, acc: Series, gyro: Series, *, system_t0_s: float = 1765630000.0, live: bool = True,
                 started: bool = False, session: str = "a1b2c3") -> None:
        self.series = {"acc": acc, "gyro": gyro}
        self.system_t0_s = float(system_t0_s)
        self.live = live
        self.session = session
        self.faults: list[bytes] = []
        self.requests: list[str] = []
        self._created = time.monotonic()
        self._run_from: float | None = None  # monotonic time the current run began; None = paused
        self._ran_s = 0.0  # experiment time accumulated by earlier runs (pauses do not count)
        self.events: list[dict] = []  # /time: START and PAUSE with experiment and system time
        # play/pause and the server's answers run on different threads; an answer must not see a
        # pause half made (the run's time counted twice), as the real app's one UI thread never does
        self._lock = threading.RLock()
        if started or not live:
            self.control("start")
        twin = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (http.server's name)
                u = urlparse(self.path)
                twin.requests.append(u.path)
                if u.path == "/control":
                    ok = twin.control(parse_qs(u.query).get("cmd", [""])[0])
                    self._send(json.dumps({"result": ok}).encode())
                elif u.path == "/time":
                    with twin._lock:
                        events = list(twin.events)
                    self._send(json.dumps(events).encode())
                elif u.path == "/get":
                    body = twin.faults.pop(0) if twin.faults else json.dumps(
                        twin.get(parse_qs(u.query, keep_blank_values=True))).encode()
                    self._send(body)
                else:
                    self.send_error(404)

            def _send(self, body: bytes) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        threading.Thread(target=self.server.serve_forever, name="phyphox-twin", daemon=True).start()
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"

    def control(self, cmd: str) -> bool:
        """start / stop (phyphox's pause) / clear, as the app's play and pause buttons do."""
        with self._lock:
            if cmd == "start" and self._run_from is None:
                self.events.append({"event": "START", "experimentTime": self.experiment_time(),
                                    "systemTime": self.system_time()})
                self._run_from = time.monotonic()
            elif cmd == "stop" and self._run_from is not None:
                self._ran_s += time.monotonic() - self._run_from
                self._run_from = None
                self.events.append({"event": "PAUSE", "experimentTime": self.experiment_time(),
                                    "systemTime": self.system_time()})
        return cmd in ("start", "stop", "clear")

    def system_time(self) -> float:
        """The phone's clock (Unix s): `system_t0_s` when this twin was made."""
        return self.system_t0_s + (time.monotonic() - self._created)

    def experiment_time(self) -> float:
        with self._lock:
            if not self.live and self.events:
                return math.inf
            running = 0.0 if self._run_from is None else time.monotonic() - self._run_from
            return self._ran_s + running

    def get(self, query: dict[str, list[str]]) -> dict:
        now = self.experiment_time()
        columns: dict[str, np.ndarray] = {}
        times: dict[str, np.ndarray] = {}
        for ch, (x, y, z, t) in BUFFERS.items():
            ts, v = self.series[ch]
            m = ts <= now
            for name, col in ((x, v[m, 0]), (y, v[m, 1]), (z, v[m, 2]), (t, ts[m])):
                columns[name], times[name] = col, ts[m]
        out = {}
        for name, (sel, *_) in query.items():
            if name not in columns:
                continue  # phyphox leaves out buffers the experiment does not have
            values = columns[name]
            if sel in ("", "full"):
                keep = np.ones(len(values), bool)
            else:
                since, _, ref = sel.partition("|")
                keep = (times[ref] if ref in times else times[name]) > float(since)
            out[name] = {"size": 0, "updateMode": "partial", "buffer": values[keep].tolist()}
        return {"buffer": out, "status": {"session": self.session, "measuring": self._run_from is not None,
                                          "timedRun": False, "countDown": 0}}

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def sensor_logger_messages(acc: Series, gyro: Series, *, t0_unix_s: float, period_s: float = 0.2,
                           acc_name: str = "totalacceleration") -> list[dict]:
    """The pushes Sensor Logger makes every `period_s` for these series (times relative to
    `t0_unix_s`), with a location entry in each, as the app sends whatever sensors are on."""
    end = max(float(acc[0][-1]), float(gyro[0][-1]))
    msgs = []
    for k in range(int(end // period_s) + 1):
        lo = k * period_s
        payload: list[dict] = []
        for name, (ts, v), extra in ((acc_name, acc, {}), ("gyroscope", gyro, {"accuracy": 3})):
            m = np.floor(ts / period_s + 1e-9).astype(int) == k  # each reading in exactly one push
            payload += [{"name": name, "time": int(round((t0_unix_s + t) * 1e9)),
                         "values": {"x": float(a[0]), "y": float(a[1]), "z": float(a[2])}, **extra}
                        for t, a in zip(ts[m], v[m])]
        payload.append({"name": "location", "time": int(round((t0_unix_s + lo) * 1e9)),
                        "values": {"latitude": 47.3977, "longitude": 8.5456}})
        msgs.append({"messageId": k, "sessionId": "session-1", "deviceId": "device-1", "payload": payload})
    return msgs


def push(url: str, body: bytes | dict, *, timeout_s: float = 5.0) -> int:
    """POST one push as the app does; returns the HTTP status the endpoint answered."""
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method="POST", headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as r:
            return int(r.status)
    except urllib.error.HTTPError as e:
        return int(e.code)
