"""Drone link: connect time, command round trip, telemetry rate, link-loss detection and reconnect
(MAVSDK driver against the in-process simulated vehicle over UDP loopback)."""
from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--commands", type=int, default=20, help="arm/disarm round trips to time")
    p.add_argument("--losses", type=int, default=6, help="link losses to provoke")
    p.add_argument("--idle", type=float, default=15.0, metavar="S",
                   help="seconds of an idle link over which MAVSDK's requests to the vehicle are counted, "
                        "with and without the driver's camera-poll filter (0: skip)")


def run(args: argparse.Namespace) -> int:
    import asyncio

    return asyncio.run(_bench(args))


async def _idle_requests(seconds: float, *, camera_poll_filter: bool) -> tuple[float, float]:
    """Commands MAVSDK sends an idle vehicle per second once discovery is over (7 s after connect):
    (all, camera-status requests to the autopilot and the gimbal, which are no cameras)."""
    import asyncio

    from drivers.mavsdk_vehicle import _CAMERA_STATUS_CMDS, _CAMERA_STATUS_MSGS, MavsdkVehicle
    from drivers.sim.vehicle import SimVehicle

    sim = SimVehicle("udpin://127.0.0.1:0").start()
    link = MavsdkVehicle(f"udpout://127.0.0.1:{sim.port}", camera_poll_filter=camera_poll_filter)
    try:
        await link.connect(10.0)
        await asyncio.sleep(7.0)
        n0 = len(sim.commands_seen)
        await asyncio.sleep(seconds)
        seen = list(sim.commands_seen)[n0:]
    finally:
        await link.close()
        sim.stop()
    polls = [c for c in seen if c[1] in (1, 154) and (c[0] in _CAMERA_STATUS_CMDS or (
        c[0] == 512 and c[2] == c[2] and int(c[2]) in _CAMERA_STATUS_MSGS))]
    return len(seen) / seconds, len(polls) / seconds


def _pct(xs: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(np.array(xs), q)) if xs else float("nan")


async def _bench(args: argparse.Namespace) -> int:
    import asyncio
    import random
    import time

    from drivers.mavsdk_vehicle import MavsdkVehicle
    from drivers.sim.vehicle import SimVehicle

    sim = SimVehicle("udpin://127.0.0.1:0").start()
    link = MavsdkVehicle(f"udpout://127.0.0.1:{sim.port}")
    try:
        t0 = time.monotonic()
        await link.connect(10.0)
        t_connect = time.monotonic() - t0
        while link.state.gps_fix != "FIX_3D" or link.state.home is None:
            await asyncio.sleep(0.02)
        t_ready = time.monotonic() - t0
        rtt = []
        for _ in range(args.commands):
            t = time.monotonic()
            await link.arm()
            rtt.append(time.monotonic() - t)
            t = time.monotonic()
            await link.disarm()
            rtt.append(time.monotonic() - t)
        # telemetry: distinct position updates seen through MAVSDK in 3 s
        seen, last, t_end = 0, None, time.monotonic() + 3.0
        while time.monotonic() < t_end:
            p = link._s.get("position")
            if p is not last:
                seen, last = seen + 1, p
            await asyncio.sleep(0.005)
        detect, reconnect = [], []
        rng = random.Random(0)
        for _ in range(args.losses):
            await asyncio.sleep(rng.uniform(0.0, 1.0))  # fall silent at any phase of the 1 Hz heartbeat
            sim.silence(4.0)
            t = time.monotonic()
            while link.connected:
                await asyncio.sleep(0.01)
            detect.append(time.monotonic() - t)
            while not link.connected:
                await asyncio.sleep(0.01)
            reconnect.append(time.monotonic() - t - 4.0)
            await asyncio.sleep(1.0)
        sim.drop_acks("arm")
        t = time.monotonic()
        try:
            await link.arm()
        except Exception as e:  # the bounded failure is the point
            err = type(e).__name__
        t_unacked = time.monotonic() - t
    finally:
        await link.close()
        sim.stop()
    print(f"connect (first autopilot)       {t_connect:6.2f} s")
    print(f"ready (GPS fix + home)          {t_ready:6.2f} s")
    print(f"command round trip (arm/disarm) p50 {_pct(rtt, 50) * 1000:6.1f} ms  p99 {_pct(rtt, 99) * 1000:6.1f} ms"
          f"  (n={len(rtt)})")
    print(f"position updates through MAVSDK {seen / 3.0:6.1f} /s")
    print(f"link loss detected after silence  mean {sum(detect) / len(detect):5.2f} s  max {max(detect):5.2f} s"
          f"  (n={len(detect)}, bound 3 s)")
    print(f"reconnected after heartbeats return  mean {sum(reconnect) / len(reconnect):5.2f} s  max {max(reconnect):5.2f} s")
    print(f"unacknowledged command fails after  {t_unacked:5.2f} s ({err})")
    if args.idle > 0:
        for on in (False, True):
            total, polls = await _idle_requests(args.idle, camera_poll_filter=on)
            print(f"idle link, camera-poll filter {'on ' if on else 'off'}: {total:5.2f} requests/s to the vehicle, "
                  f"{polls:5.2f}/s of them camera status to the autopilot and gimbal")
    return 0
