"""The Station: one asyncio loop, one clock, one bus, one state; stages plug in as tasks.

A stage is an async function `stage(station) -> None` (each area keeps its stages in gcs/stages/<area>.py) that reads from bus subscriptions and publishes
to bus topics (and may update `station.state`). Stages are wired in one place (gcs/bootstrap.py),
never import each other, and a stage that raises is logged and restarted with backoff so one broken
part cannot stop the loop (MAVProxy's module loader, typed).

Bus topics (payload type):
  vehicle        VehicleState                      telemetry from the drone link
  frame          Frame                  (latest)   decoded video frames, newest wins
  tracks         (Frame, list[TrackSnapshot])      perception output for one frame
  imu            ImuBatch                          watch IMU batches (a lagging consumer gets them merged
                                                   per watch, never dropped short of a memory bound: gcs/bus.py)
  watch_status   WatchStatus                       liveliness changes
  profile        WatchProfile                      profiles (consent respected upstream)
  posture        PostureEstimate                   video and watch postures
  tags           list[Tag]                         the matcher's current tags
  alert          Alert                             alerts for the pilot (publish with id=0; the alerts stage numbers them)
  alert_ack      Alert                             an alert as acknowledged (acknowledged_s/_by set)
  intent         Intent                            what the pilot asked for (from ui/)
  detections     (Frame, list[Detection])          the detector's output for a frame (gcs/stages/perception.py; recorded)
  truth          dict                              simulation only: one frame's people {seq, t_capture_s, people:
                                                   [{person_id, watch_id, box_xyxy, ground_en_m, visible_fraction}]}
                                                   (gcs/stages/sim_truth.py); recorded for accuracy against truth
"""
from __future__ import annotations

import asyncio
import faulthandler
import logging
import signal
import sys
import threading
import time
from collections.abc import Awaitable, Callable

from fusion.types import Alert, Intent, StationState  # noqa: F401  (re-exported)
from gcs.bus import Bus
from gcs.clock import StationClock
from gcs.config import DEFAULTS
from gcs.context import StationContext

log = logging.getLogger("gcs.station")

Stage = Callable[["Station"], Awaitable[None]]


class Station:
    def __init__(self, cfg: dict, *, clock: StationClock | None = None) -> None:
        self.cfg = cfg
        self.clock = clock or StationClock()
        self.bus = Bus()
        self.state = StationState()
        self._stages: list[tuple[str, Stage, bool]] = []
        self._stop = asyncio.Event()
        self.ctx = StationContext()  # what stages share besides the bus and state (gcs/context.py)
        self._late: list[asyncio.Task] = []
        self.bus.on_drop(self._bus_dropped)  # nothing is dropped silently: the pilot gets an alert

    def _bus_dropped(self, topic: str, items: int, units: int) -> None:
        what = f"{items} {topic} items" + (f" ({units} samples)" if units != items else "")
        self.bus.publish("alert", Alert(self.clock.now(), "data_dropped",
                                        f"station overloaded: {what} dropped so far", topic, severity="critical"))

    def add_stage(self, name: str, stage: Stage, *, restart: bool = True) -> None:
        self._stages.append((name, stage, restart))

    def has_stage(self, name: str) -> bool:
        return any(n == name for n, *_ in self._stages)

    def start_stage(self, name: str, stage: Stage, *, restart: bool = True) -> None:
        """A stage that a running stage found was needed (the video path once the camera named its
        stream): supervised like the others from now on, stopped with them."""
        self._late.append(asyncio.create_task(self._supervise(name, stage, restart), name=name))

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    async def _supervise(self, name: str, stage: Stage, restart: bool) -> None:
        backoff = 0.5
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                await stage(self)
                return
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("stage %s failed", name)
                if not restart:
                    return
            if time.monotonic() - t0 > 10:
                backoff = 0.5
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, 10.0)

    async def run(self, duration_s: float | None = None) -> None:
        grace_s = self.cfg.get("station", {}).get("shutdown_grace_s",
                                                 DEFAULTS["station"]["shutdown_grace_s"])
        disarm = _arm_shutdown_watchdog(float(grace_s))
        disarm_term = _stop_on_sigterm(self, float(grace_s))
        tasks = [asyncio.create_task(self._supervise(n, s, r), name=n) for n, s, r in self._stages]
        try:
            if duration_s is None:
                await self._stop.wait()
            else:
                try:
                    await asyncio.wait_for(self._stop.wait(), duration_s)
                except asyncio.TimeoutError:
                    pass
        finally:
            self._stop.set()
            tasks += self._late
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            disarm()
            disarm_term()


def _arm_shutdown_watchdog(grace_s: float) -> Callable[[], None]:
    """Ctrl-C must give the pilot the terminal back even when a part hangs on the way out (a library
    thread that never returns keeps the interpreter from exiting): after `grace_s` (the setting
    station.shutdown_grace_s) the process prints every thread's stack to stderr and exits with
    status 1; committed recording rows survive (crash-safe).

    Chain onto the SIGINT handler in force (asyncio.run's, which cancels the main task): on Ctrl-C
    also arm faulthandler's C-level timer, which fires even if Python threads are stuck. Only from
    the main thread; `grace_s` <= 0 turns it off. Returns what puts the previous handler back (the
    timer, once armed, stays: the hang may come after the loop, at interpreter exit)."""
    if grace_s <= 0 or threading.current_thread() is not threading.main_thread():
        return lambda: None
    prev = signal.getsignal(signal.SIGINT)
    if not callable(prev):
        return lambda: None

    def on_sigint(signum, frame):
        _start_countdown(grace_s)
        prev(signum, frame)

    signal.signal(signal.SIGINT, on_sigint)

    def disarm() -> None:
        if signal.getsignal(signal.SIGINT) is on_sigint:
            signal.signal(signal.SIGINT, prev)

    return disarm


_countdown_started = threading.Event()


def _start_countdown(grace_s: float) -> None:
    if not _countdown_started.is_set():  # the first signal starts it; a second one does not restart it
        _countdown_started.set()
        print(f"stopping (if this takes over {grace_s:.0f} s, the process prints its threads and "
              "exits)", file=sys.stderr, flush=True)
        faulthandler.dump_traceback_later(grace_s, exit=True)


def _stop_on_sigterm(station: Station, grace_s: float) -> Callable[[], None]:
    """Service managers stop a program with SIGTERM: the same orderly stop as Ctrl-C (stages
    cancelled, so the recorder and the vehicle link close in their `finally`; the watchdog armed),
    after which the command ends as it would at the end of its run. Through the loop rather than
    SIGINT's handler, so it holds also where SIGINT is ignored (a background job)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    loop = asyncio.get_running_loop()

    def on_sigterm() -> None:
        log.warning("SIGTERM: stopping the station")
        if grace_s > 0:
            _start_countdown(grace_s)
        station.stop()

    try:
        loop.add_signal_handler(signal.SIGTERM, on_sigterm)
    except (NotImplementedError, RuntimeError, ValueError):  # no signals on this loop/platform
        return lambda: None
    return lambda: loop.remove_signal_handler(signal.SIGTERM)
