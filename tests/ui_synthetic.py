"""Synthetic station states for the web-view tests: real types, moving people, a drone overhead."""
from __future__ import annotations

import math

import numpy as np

from fusion.types import (Alert, CameraIntrinsics, CameraPose, Frame, GeoPoint, PostureEstimate, StationState,
                          Tag, TrackSnapshot, VehicleState, WatchProfile, WatchStatus)

HOME = GeoPoint(47.3977, 8.5456, 488.0)
INTR = CameraIntrinsics.from_hfov(1280, 720, 70.0)


_BG: list[np.ndarray] = []


def _background() -> np.ndarray:
    if not _BG:
        img = np.zeros((720, 1280, 3), np.uint8)
        img[:] = (70, 110, 80)
        img[::40, :] = (90, 130, 100)
        img[:, ::40] = (90, 130, 100)
        _BG.append(img)
    return _BG[0]


def skeleton(cx: float, top: float, h: float) -> np.ndarray:
    """A standing COCO-17 skeleton in pixels, box height h."""
    rel = [(0, .05), (-.03, .03), (.03, .03), (-.06, .05), (.06, .05), (-.12, .2), (.12, .2), (-.16, .38),
           (.16, .38), (-.18, .52), (.18, .52), (-.08, .55), (.08, .55), (-.09, .77), (.09, .77), (-.1, .98),
           (.1, .98)]
    return np.array([[cx + dx * h, top + dy * h, 0.9] for dx, dy in rel], np.float32)


def people_state(t_s: float, seq: int, *, n_people: int = 4) -> StationState:
    """Four people: w01 Alice (tagged, consent), w02 (tagged, no consent), w03 Carol (tentative), v4 unknown."""
    img = _background().copy()
    tracks, tags, postures = [], {}, {}
    for i in range(n_people):
        tid = f"v{i + 1}"
        cx = 200 + 250 * i + 40 * math.sin(t_s + i)
        top, h = 260 + 20 * i, 220
        box = (cx - 45, top, cx + 45, top + h)
        img[int(top):int(top + h), int(cx - 30):int(cx + 30)] = (60 + 40 * i, 60, 200 - 30 * i)
        e, n = -12 + 8 * i + 2 * math.sin(t_s + i), 10 + math.cos(t_s + i)
        tracks.append(TrackSnapshot(tid, box, 0.9, 100 + seq, 100 + seq, 0, skeleton(cx, top, h), (e, n)))
        postures[tid] = PostureEstimate(t_s, "video", tid, "walk" if i % 2 == 0 else "stand",
                                        (0.1, 0.8, 0.05, 0.05) if i % 2 == 0 else (0.85, 0.1, 0.03, 0.02))
    tags["v1"] = Tag(t_s, "v1", "w01", 0.93, "tagged")
    tags["v2"] = Tag(t_s, "v2", "w02", 0.88, "tagged")
    tags["v3"] = Tag(t_s, "v3", "w03", 0.52, "tentative")
    tags["v4"] = Tag(t_s, "v4", None, 0.0, "unknown")
    watches = {w: WatchStatus(w, True, t_s, 80.0 - 10 * k) for k, w in enumerate(("w01", "w02", "w03", "w04"))}
    profiles = {"w01": WatchProfile("w01", True, "Alice Martin", 34, "guard"),
                "w02": WatchProfile("w02", False, "Bob Secret", 51, "visitor"),
                "w03": WatchProfile("w03", True, "Carol Diaz", 28, "medic"),
                "w04": WatchProfile("w04", True, "Dan Out", 45, "driver")}
    cam = CameraPose(t_s, 0.0, -20.0, 30.0, 0.0, -50.0, 0.0, INTR, HOME)
    frame = Frame(seq, t_s, t_s, img, cam)
    vehicle = VehicleState(arrival_s=t_s, connected=True, armed=True, flight_mode="HOLD", landed_state="in_air",
                           in_air=True, position=GeoPoint(47.3975, 8.5456, 518.0), relative_altitude_m=30.0,
                           yaw_deg=0.0, velocity_ned_m_s=(1.0, 0.5, 0.0), heading_deg=0.0,
                           battery_remaining_pct=76.0, battery_voltage_v=15.9, gps_fix="FIX_3D",
                           gps_satellites=14, home=HOME, mission_current=2, mission_total=5,
                           gimbal_pitch_deg=-50.0, gimbal_yaw_deg=0.0)
    st = StationState(vehicle=vehicle, frame=frame, tracks=tracks, watches=watches, profiles=profiles, tags=tags)
    st.stats["postures"] = postures
    return st


def fall_alert(t_s: float, aid: int = 1) -> Alert:
    return Alert(t_s, "fall", "Alice Martin (w01) fell at E 4.0 m N 10.0 m", "w01", (4.0, 10.0), aid, "critical")


# ------------------------------------------------------------------ a station running in a thread

class StationThread:
    """Run a gcs Station on its own asyncio loop in a thread (the browser test drives it from outside)."""

    def __init__(self, station, *, duration_s: float = 600.0) -> None:
        import asyncio
        import threading

        self.station = station
        self.loop = asyncio.new_event_loop()
        self.error: BaseException | None = None

        def main() -> None:
            asyncio.set_event_loop(self.loop)
            try:
                self.loop.run_until_complete(station.run(duration_s))
            except BaseException as e:  # surfaced by the fixture
                self.error = e
            finally:
                self.loop.close()

        self.thread = threading.Thread(target=main, name="station", daemon=True)

    def start(self, *, wait_for: str = "web", timeout_s: float = 60.0) -> "StationThread":
        import time

        self.thread.start()
        deadline = time.monotonic() + timeout_s
        while getattr(self.station.ctx, wait_for) is None:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"station did not provide {wait_for!r} in {timeout_s:.0f} s: {self.error!r}")
            time.sleep(0.05)
        return self

    def call(self, fn, *args):
        """Run fn(*args) on the station's loop thread and return its result."""
        import concurrent.futures

        fut: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            try:
                fut.set_result(fn(*args))
            except BaseException as e:
                fut.set_exception(e)

        self.loop.call_soon_threadsafe(run)
        return fut.result(timeout=10)

    def stop(self) -> None:
        if self.thread.is_alive():
            self.loop.call_soon_threadsafe(self.station.stop)
            self.thread.join(timeout=30)


async def synthetic_feed(station, *, fps: float = 15.0, captured=None) -> None:
    """A stage that plays people_state() at `fps`: frames, tracks, tags, watches, vehicle, postures.

    `captured`, when given, is a dict filled with seq -> wall-clock time of capture (latency probe).
    """
    import asyncio
    import time

    seq = 0
    period = 1.0 / fps
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    while not station.stopping:
        seq += 1
        t = station.clock.now()
        s = people_state(t, seq)
        if captured is not None:
            captured[seq] = time.time()
        st = station.state
        st.frame, st.tracks, st.tags = s.frame, s.tracks, s.tags
        st.watches, st.profiles = s.watches, s.profiles
        st.vehicle = s.vehicle
        for p in s.stats["postures"].values():
            station.bus.publish("posture", p)
        station.bus.publish("frame", s.frame)
        station.bus.publish("tracks", (s.frame, s.tracks))  # as perception does: the frame with its tracks
        next_t = max(next_t + period, loop.time())
        await asyncio.sleep(max(0.0, next_t - loop.time()))


def intent_log(log: list):
    """A stage that keeps every intent the web view publishes in `log`."""
    async def stage(station) -> None:
        async for intent in station.bus.subscribe("intent"):
            log.append(intent)
    return stage
