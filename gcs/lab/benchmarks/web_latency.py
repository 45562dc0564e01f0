"""Frame-to-browser latency of the web view: capture to painted in headless chromium (median, p95).

The demo's station (simulated vehicle over MAVSDK, alerts, both web views) with the simulated world's
camera as its video: each frame is rendered from the scenario's drone viewpoint at --fps, run through
the simulated perception (so the page gets real overlays: boxes, skeletons, labels), and put on the
bus and in the station's state. "Capture" is the wall-clock instant before the frame is rendered;
"painted" is when the page has shown it (the frame probe in gcs/lab/benchmarks/_browser.py reads each
JPEG's frame number from its COM segment). Also reported: painted frames per second, and how many
frames the station produced; and, counting every frame captured after the page showed its panels, the
first seconds (start-up: the map, the scene and the textures arrive then) and the p95 over the whole
run. Goals: median <= 200 ms, p95 <= 250 ms, start-up included.

    gcs bench web-latency [--seconds 20] [--fps 15] [--pages 1] [--scenario demo] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import asyncio
import copy
import json
import time

import numpy as np

from gcs.lab.benchmarks._station import StationThread


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=20.0, help="measuring time after the page streams")
    p.add_argument("--fps", type=float, default=15.0, help="camera frame rate")
    p.add_argument("--pages", type=int, default=1, choices=(1, 2),
                   help="1: the pilot's page; 2: pilot and supervisor at once (latency on the pilot's)")
    p.add_argument("--scenario", default="demo", help="simulation scenario for the camera's view")
    p.add_argument("--viewport", default="1280x800", help="browser window WxH")
    p.add_argument("--no-vehicle", action="store_true", help="leave out the simulated vehicle and MAVSDK")
    p.add_argument("--startup-seconds", type=float, default=10.0,
                   help="also report the first seconds after the page shows its first frame")
    p.add_argument("--out", default=None, help="write the figures as JSON here")


async def _world_feed(station, *, scenario: str, fps: float, captured: dict[int, float]) -> None:
    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World
    from fusion.types import Frame

    world = World(load_scenario(scenario), loop=True)
    perception = world.perception()
    period = 1.0 / fps
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    seq = 0
    while not station.stopping:
        seq += 1
        captured[seq] = time.time()
        world.advance(period)
        image, truth = await asyncio.to_thread(world.render)
        tracks = perception.update(truth)
        frame = Frame(seq, world.t_s, station.clock.now(), image, truth.camera)
        station.state.frame, station.state.tracks = frame, tracks
        station.bus.publish("frame", frame)
        station.bus.publish("tracks", (frame, tracks))
        next_t = max(next_t + period, loop.time())  # a late frame is not made up for with a burst
        await asyncio.sleep(max(0.0, next_t - loop.time()))


def _startup(recs: list, captured: dict[int, float], t_first: float, seconds: float) -> dict:
    """The first `seconds` after the page showed its panels: every frame the station made in that
    window, painted or not (a frame the page never showed is a stall the pilot saw)."""
    painted = [r for r in recs if r[2] is not None and r[0] in captured]
    window = [seq for seq, t in captured.items() if t_first <= t < t_first + seconds]
    got = {r[0]: r for r in painted if t_first <= captured[r[0]] < t_first + seconds}
    lat = [got[q][2] - captured[q] * 1000.0 for q in window if q in got]
    paints = [t_first * 1000.0] + sorted(r[2] for r in got.values())
    gaps = np.diff(paints) if len(paints) > 1 else np.array([float("nan")])
    return {"produced": len(window), "painted": len(got), "median_ms": round(_percentile(lat, 50), 1),
            "p95_ms": round(_percentile(lat, 95), 1), "longest_gap_ms": round(float(np.max(gaps)), 1)}


def _percentile(x: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(x, float), q)) if x else float("nan")


def run(args: argparse.Namespace) -> int:
    from gcs.lab.benchmarks import _browser as B
    from gcs.bootstrap import bootstrap

    if not B.chromium_available():
        print("web-latency: needs Debian chromium at /usr/bin/chromium (make sysdeps)")
        return 2
    cfg = copy.deepcopy(args.cfg)
    cfg["web"]["port"] = 0
    cfg["web"]["supervisor_port"] = 0
    captured: dict[int, float] = {}
    sim = None
    if not args.no_vehicle:
        from drivers.sim.vehicle import SimVehicle

        sim = SimVehicle("udpin://127.0.0.1:0").start()
        cfg["vehicle"]["connect"] = f"udpout://127.0.0.1:{sim.port}"

    async def feed(station):
        await _world_feed(station, scenario=args.scenario, fps=args.fps, captured=captured)

    def build():
        if sim is not None:
            return bootstrap(cfg, sim=sim, web=True, extra_stages=[("world_feed", feed)])
        from gcs.stages.alerts import alerts_stage
        from gcs.stages.web import web_stage
        from gcs.station import Station

        station = Station(cfg)
        station.add_stage("alerts", alerts_stage)
        station.add_stage("web", web_stage)
        station.add_stage("world_feed", feed)
        return station

    try:
        with StationThread(build, run_s=args.seconds + 300) as st:
            if not st.wait(lambda s: s.ctx.web is not None):
                print(f"web-latency: the station did not start its web view{f' ({st.error!r})' if st.error else ''}")
                return 1
            return _measure(args, st.station, captured, sim is not None)
    finally:
        if sim is not None:
            sim.stop()


def _measure(args: argparse.Namespace, station, captured: dict[int, float], vehicle: bool) -> int:
    from gcs.lab.benchmarks import _browser as B

    views = station.ctx.web
    encoded: dict[int, float] = {}
    views["pilot"].encoder.on_encoded = lambda seq, t: encoded.setdefault(seq, t)
    w, h = (int(v) for v in args.viewport.split("x"))
    with B.browser(viewport=(w, h)) as ctx:
        page = B.open_page(ctx, views["pilot"].url)
        t_ready = time.time()  # the page shows its panels: from here on every frame counts
        if args.pages == 2:
            B.open_page(ctx, views["supervisor"].url)
        B.wait_streaming(page, min_fps=3)
        n0 = len(B.frames(page))
        s0 = station.state.frame.seq
        t0 = time.time()
        page.wait_for_timeout(args.seconds * 1000)
        elapsed = time.time() - t0
        everything = B.frames(page)
        recs = everything[n0:]
        produced = station.state.frame.seq - s0
    lat = [r[2] - captured[r[0]] * 1000.0 for r in recs if r[2] is not None and r[0] in captured]
    made = [r[1] - captured[r[0]] * 1000.0 for r in recs if r[0] in captured]
    enc = [(encoded[r[0]] - captured[r[0]]) * 1000.0 for r in recs if r[0] in captured and r[0] in encoded]
    start = _startup(everything, captured, t_ready, args.startup_seconds)
    every = [r[2] - captured[r[0]] * 1000.0 for r in everything
             if r[2] is not None and captured.get(r[0], 0.0) >= t_ready]
    result = {
        "frames_painted": len(lat), "seconds": round(elapsed, 2),
        "painted_fps": round(len(recs) / elapsed, 2), "station_fps": round(produced / elapsed, 2),
        "latency_median_ms": round(_percentile(lat, 50), 1), "latency_p95_ms": round(_percentile(lat, 95), 1),
        "to_blob_median_ms": round(_percentile(made, 50), 1),
        "to_encoded_median_ms": round(_percentile(enc, 50), 1),
        "pages": args.pages, "viewport": args.viewport, "fps": args.fps, "vehicle": vehicle,
        "goal_median_ms": 200.0,
        "startup": start,
        "after_open_p95_ms": round(_percentile(every, 95), 1),
        "after_open_painted": len(every),
        "goal_p95_ms": 250.0,
        "painted_by": {path: sum(1 for r in everything if r[2] is not None and r[3] == path)
                       for path in ("worker", "img")},
    }
    result["meets_goal"] = bool(result["latency_median_ms"] <= 200.0)
    print(f"web latency (capture -> painted in chromium), {result['frames_painted']} frames "
          f"over {result['seconds']} s")
    print(f"  median {result['latency_median_ms']} ms   p95 {result['latency_p95_ms']} ms")
    print(f"  medians from capture: JPEG ready {result['to_encoded_median_ms']} ms, in the page "
          f"{result['to_blob_median_ms']} ms, painted {result['latency_median_ms']} ms")
    print(f"  painted {result['painted_fps']} fps of {result['station_fps']} fps produced; "
          f"goal median <= 200 ms: {'met' if result['meets_goal'] else 'NOT met'}")
    print(f"  the first {args.startup_seconds:g} s after the page opened: {start['painted']} of "
          f"{start['produced']} frames painted, median {start['median_ms']} ms, p95 {start['p95_ms']} ms, "
          f"longest gap {start['longest_gap_ms']} ms")
    print(f"  p95 over every frame captured after the page opened: {result['after_open_p95_ms']} ms "
          f"(goal <= 250 ms)")
    print(f"  painted by the video worker {result['painted_by']['worker']}, by viser's image "
          f"{result['painted_by']['img']} (ui/video_link.py)")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
    return 0
