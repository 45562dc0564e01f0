"""A station on its own event loop in a thread, for the benchmarks that drive it from outside (a browser).

    with StationThread(lambda: bootstrap(cfg, sim=sim, web=True), run_s=3600) as st:
        if not st.wait(lambda s: s.ctx.web is not None):
            ...  # it did not come up: st.error says why when it raised
        url = st.station.ctx.web["pilot"].url
"""
from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from drivers.sim.vehicle import SimVehicle
    from gcs.station import Station


class StationThread:
    """Builds the station with `build()` on the thread's own loop (stages may look for the running
    loop while they are wired) and runs it for at most `run_s`; leaving the `with` stops it."""

    def __init__(self, build: Callable[[], "Station"], *, run_s: float) -> None:
        self._build, self._run_s = build, run_s
        self.station: Station | None = None
        self.error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=self._main, name="station", daemon=True)

    def _main(self) -> None:
        async def go() -> None:
            self._loop = asyncio.get_running_loop()
            self.station = self._build()
            await self.station.run(self._run_s)

        try:
            asyncio.run(go())
        except BaseException as e:  # noqa: BLE001  the benchmark reports it
            self.error = e

    def wait(self, ready: Callable[["Station"], bool], *, timeout_s: float = 60.0) -> bool:
        """Until `ready(station)`; False when the station stopped or `timeout_s` passed first."""
        deadline = time.monotonic() + timeout_s
        while self.station is None or not ready(self.station):
            if time.monotonic() > deadline or not self._thread.is_alive():
                return False
            time.sleep(0.1)
        return True

    def __enter__(self) -> "StationThread":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        loop, station = self._loop, self.station
        if loop is not None and station is not None:
            try:
                loop.call_soon_threadsafe(station.stop)
            except RuntimeError:  # the loop has closed: the station stopped by itself
                pass
        self._thread.join(timeout=60)


def run_with_sim_vehicle(name: str, cfg: dict, body: Callable[[StationThread, "SimVehicle"], int], *,
                         prepare: Callable[["SimVehicle"], None] | None = None) -> int:
    """The browser benchmarks' set-up: the simulated vehicle over MAVSDK/UDP, the station with its web
    views on free ports, `body(st, sim)` once the station is connected; the exit code is body's (2
    without chromium, 1 when the station did not come up). `prepare(sim)` runs before the station."""
    import copy

    from drivers.sim.vehicle import SimVehicle
    from gcs.bootstrap import bootstrap
    from gcs.lab.benchmarks import _browser as B

    if not B.chromium_available():
        print(f"{name}: needs Debian chromium at /usr/bin/chromium (make sysdeps)")
        return 2
    cfg = copy.deepcopy(cfg)
    cfg["web"]["port"] = cfg["web"]["supervisor_port"] = 0
    sim = SimVehicle("udpin://127.0.0.1:0").start()
    cfg["vehicle"]["connect"] = f"udpout://127.0.0.1:{sim.port}"
    try:
        if prepare is not None:
            prepare(sim)
        with StationThread(lambda: bootstrap(cfg, sim=sim, web=True), run_s=3600) as st:
            if not st.wait(lambda s: s.ctx.web is not None and s.state.vehicle.connected):
                print(f"{name}: the station did not start{f' ({st.error!r})' if st.error else ''}")
                return 1
            return body(st, sim)
    finally:
        sim.stop()
