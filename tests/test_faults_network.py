"""Faults on the links, each with the outcome a user would expect:
- the Zenoh router restarts: the watch shows offline while it is gone, and data flows again after, with
  no restart of the station or the watch;
- the drone link drops for 10 s: the loss is reported within its bound, commands fail at once while it
  is down, the link comes back by itself and the drone obeys again.
(Watch drop/rejoin and hangs, video publisher loss, SIGKILL and disk full are tested in
test_zenoh_watch.py, test_zenoh_video.py and test_record_mission.py; watch clock drift in
test_fusion_identity.py.)"""
from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.sim.watch import SimWatch
from drivers.zenoh_session import free_tcp_endpoint, open_session
from drivers.zenoh_watch import WatchLink
from fusion.types import ImuBatch
from conftest import wait_until


def _open_router(ep: str):
    for _ in range(50):  # the port may linger a moment after the old router closed
        try:
            return open_session(mode="router", listen=[ep])
        except Exception:
            time.sleep(0.2)
    raise AssertionError(f"could not reopen the router on {ep}")


@pytest.mark.slow
def test_zenoh_router_restart_watch_offline_then_data_flows_again():
    ep = free_tcp_endpoint()
    router = _open_router(ep)
    station_s = open_session(mode="client", connect=[ep], lease_s=2.0)
    watch_s = open_session(mode="client", connect=[ep], lease_s=2.0)
    link = WatchLink(station_s, fetch_profiles=False).start()
    got: list[ImuBatch] = []
    link.add_listener(lambda e: got.append(e) if isinstance(e, ImuBatch) else None)
    w = SimWatch(watch_s, "w01").start()
    acc = np.tile(np.array([0.0, 0.0, 9.81], np.float32), (5, 1))
    send = lambda: w.send(acc, np.zeros_like(acc))  # noqa: E731
    try:
        wait_until(lambda: bool(got), "data before the restart", tick=send)
        router.close()
        wait_until(lambda: not link.statuses["w01"].online, "the watch shown offline while the router is down",
              tick=link.poll)
        router = _open_router(ep)
        n = len(got)
        wait_until(lambda: len(got) > n + 5, "data flowing again after the router came back", timeout_s=60, tick=send)
        wait_until(lambda: link.statuses["w01"].online, "the watch online again", tick=link.poll)
    finally:
        w.close()
        link.close()
        watch_s.close()
        station_s.close()
        router.close()


@pytest.mark.slow
def test_drone_link_drop_of_10_s_is_reported_and_recovers():
    from drivers.vehicle import NotConnected
    from tests._vehicle_harness import Pair

    p = Pair()
    try:
        p.run(p.link.arm())
        p.run(p.link.takeoff(5.0), 30)
        wait_until(lambda: p.link.state.landed_state == "in_air" and p.link.state.relative_altitude_m > 3.0,
                   "hovering", timeout_s=30)
        p.sim.silence(10.0)
        t0 = time.monotonic()
        wait_until(lambda: not p.link.connected, "link loss reported", timeout_s=3.9)
        with pytest.raises(NotConnected):
            p.run(p.link.disarm(), timeout_s=2.0)
        time.sleep(max(0.0, 8.0 - (time.monotonic() - t0)))
        assert not p.link.connected, "the link came back while the radio was still silent"
        wait_until(lambda: p.link.connected, "link back after the 10 s drop", timeout_s=10.0)
        # The drone flew on meanwhile, and the station sees it again as it is: in the air, armed.
        wait_until(lambda: p.link.state.armed and p.link.state.landed_state == "in_air", "telemetry after the drop")
        assert p.sim.armed
        p.run(p.link.land(), 30)  # and it obeys again
        wait_until(lambda: p.link.state.landed_state == "on_ground", "landed after the drop", timeout_s=30)
    finally:
        p.close()
