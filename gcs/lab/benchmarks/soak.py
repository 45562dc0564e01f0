"""Soak: 1000 watches at 50 Hz and 50 tracked people at 10 fps through a real station for --minutes.

The watches run in their own process (gcs.lab.benchmarks.zenoh_ingest's publisher: one Zenoh publisher and
liveliness token per watch, batches of 5 samples at 10 Hz); the station is a real Station with the
watches stage (WatchLink -> bus "imu"), the station-link stage (people and alerts out to other stations)
and a tracker stand-in that updates 50 tracks with ground positions and tags 10 times a second; a
supervisor Floor on its own Zenoh session receives the station's people. All on loopback.

Reports: loss (batches sent by the watches minus batches that reached the station's bus, counted in
samples / batch size since the bus merges a lagging consumer's batches per watch), latency (each sent
batch's last sample's watch time -> taken off the bus: p50/p99/max), the bus's own figures for the
"imu" topic (deepest queue, bytes, batches merged, samples dropped at its memory bound, longest wait), memory (station process RSS after a warm-up,
first vs last, and the slope), event-loop lag (p99 of a 50 ms sleep's overshoot), people messages
received by the floor, CPU. The issue's figure is the 10-minute run: `gcs bench soak --minutes 10`.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import subprocess
import sys
import threading
import time

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=0.5, help="length of the load (default 0.5; the issue's run: 10)")
    p.add_argument("--watches", type=int, default=1000, help="simulated watches (default 1000)")
    p.add_argument("--rate", type=float, default=50.0, help="samples/s per watch (default 50)")
    p.add_argument("--batch-hz", type=float, default=10.0, help="batches/s per watch (default 10)")
    p.add_argument("--people", type=int, default=50, help="tracked people (default 50)")
    p.add_argument("--fps", type=float, default=10.0, help="tracker updates per second (default 10)")
    p.add_argument("--warmup", type=float, default=10.0, help="seconds before memory is measured (default 10)")
    p.add_argument("--stall", type=float, default=0.0, metavar="S",
                   help="block the station's event loop for S seconds every --stall-every seconds, as a machine "
                        "overloaded by other jobs does (default 0: no stall)")
    p.add_argument("--stall-every", type=float, default=10.0, metavar="S", help="period of --stall (default 10)")
    p.add_argument("--consumer-period", type=float, default=0.05, metavar="S",
                   help="how often the IMU consumer takes its queue (default 0.05; longer: a slow consumer)")
    p.add_argument("--json", metavar="FILE", help="also write the result here")


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def soak(minutes: float, watches: int, rate_hz: float, batch_hz: float, people: int, fps: float,
         warmup_s: float = 10.0, progress=print, stall_s: float = 0.0, stall_every_s: float = 10.0,
         consumer_period_s: float = 0.05) -> dict:
    from drivers.station_link import Floor
    from drivers.zenoh_session import free_tcp_endpoint, make_config, open_session
    from fusion.types import GeoPoint, ImuBatch, Tag, TrackSnapshot
    from gcs.stages.station_link import station_link_stage
    from gcs.stages.watches import watches_stage
    from gcs.station import Station

    duration_s = minutes * 60.0
    endpoint = free_tcp_endpoint()
    session = open_session(make_config(listen=[endpoint]))
    floor_session = open_session(make_config(connect=[endpoint]))
    floor = Floor(floor_session, stale_s=5.0, fetch_profiles=False).start()  # as the station
    people_msgs = {"n": 0, "max_people": 0}
    floor_sub = floor_session.declare_subscriber(
        "aerotag/station/*/people", lambda s: people_msgs.__setitem__("n", people_msgs["n"] + 1))
    st = Station({"station": {"id": "soak"}, "zenoh": {"fetch_profiles": False}, "stations": {"people_hz": 5}})
    st.ctx.zenoh = session
    from dataclasses import replace
    st.state.vehicle = replace(st.state.vehicle, home=GeoPoint(47.3977, 8.5456, 488.0))
    # Fixed-size histograms (0.5 ms bins up to 60 s), so that measuring adds no memory growth of its own.
    lat_hist = np.zeros(120_001, np.int64)
    lag: list[float] = []
    counts = {"imu": 0, "samples": 0, "dropped": 0, "drop_alerts": 0}
    spb = max(1, int(round(rate_hz / batch_hz)))  # samples in one batch the watches send
    measuring = threading.Event()

    async def imu_meter(station) -> None:
        sub = station.bus.subscribe("imu")
        alerts = station.bus.subscribe("alert")
        try:
            while not station.stopping:
                await asyncio.sleep(consumer_period_s)
                now = time.time()
                counts["drop_alerts"] += sum(1 for a in alerts.drain() if getattr(a, "kind", "") == "data_dropped")
                batch = [b for b in sub.drain() if isinstance(b, ImuBatch)]
                counts["dropped"] = sub.dropped  # the bus's own count of batches it could not queue
                if batch and measuring.is_set():
                    # A lagging consumer gets a watch's consecutive batches merged into one (gcs/bus.py):
                    # count samples, and time each of the watch's batches inside by its own last sample.
                    n = np.array([b.n for b in batch])
                    counts["samples"] += int(n.sum())
                    k = np.maximum(1, np.rint(n / spb).astype(np.int64))
                    ends = np.concatenate([b.t_watch_s + (np.arange(1, kk + 1) * (b.n / kk) - 1) / b.rate_hz
                                           for b, kk in zip(batch, k)])
                    ms = (now - ends) * 1000
                    np.add.at(lat_hist, np.clip((ms * 2).astype(np.int64), 0, len(lat_hist) - 1), 1)
                    counts["imu"] = counts["samples"] // spb
        finally:
            sub.close()
            alerts.close()

    async def tracker(station) -> None:
        """50 people walking circles, tracked at `fps`, half of them tagged (what fusion would leave)."""
        k = 0
        rng = np.random.default_rng(1)
        centres = rng.uniform(-30, 30, (people, 2))
        while not station.stopping:
            t0 = time.monotonic()
            await asyncio.sleep(1.0 / fps)
            if len(lag) < 100_000:
                lag.append(time.monotonic() - t0 - 1.0 / fps)
            k += 1
            th = k / fps * 0.3
            tracks = [TrackSnapshot(f"v{i}", (0.0, 0.0, 10.0, 30.0), 0.9, k, k, 0, None,
                                    (float(centres[i, 0] + 3 * math.cos(th + i)), float(centres[i, 1] + 3 * math.sin(th + i))))
                      for i in range(people)]
            now = station.clock.now()
            station.state.tracks = tracks
            station.state.tags = {f"v{i}": Tag(now, f"v{i}", f"b{i:04d}" if i % 2 == 0 else None, 0.8,
                                               "tagged" if i % 2 == 0 else "unknown") for i in range(people)}

    async def hog(station) -> None:
        """The event loop starved for stall_s every stall_every_s (what other jobs did to it at load 26-51)."""
        while not station.stopping:
            await asyncio.sleep(stall_every_s)
            if measuring.is_set():
                time.sleep(stall_s)

    st.add_stage("watches", watches_stage)
    st.add_stage("station_link", station_link_stage)
    if stall_s > 0:
        st.add_stage("hog", hog)
    st.add_stage("imu_meter", imu_meter)
    st.add_stage("tracker", tracker)
    loop_thread = threading.Thread(target=lambda: asyncio.run(st.run()), daemon=True)
    loop_thread.start()
    proc = subprocess.Popen([sys.executable, "-m", "gcs.lab.benchmarks.zenoh_ingest", "--role-publisher", endpoint,
                             str(watches), str(rate_hz), str(batch_hz), str(duration_s)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    mem: list[tuple[float, float]] = []
    try:
        assert proc.stdout.readline().strip() == "READY", "the watches' process did not start"
        end = time.monotonic() + 60
        while time.monotonic() < end:
            stats = st.state.stats.get("watches") or {}
            if stats.get("online", 0) >= watches and stats.get("subscribed", 0) >= watches:
                break
            time.sleep(0.1)
        time.sleep(1.0)
        online = (st.state.stats.get("watches") or {}).get("online", 0)
        measuring.set()
        cpu0, t0 = time.process_time(), time.monotonic()
        proc.stdin.write("go\n")
        proc.stdin.flush()
        next_mem, next_print = t0 + warmup_s, t0 + 10
        out: dict = {}

        def read_result():
            out["pub"] = json.loads(proc.stdout.readline())
        reader = threading.Thread(target=read_result, daemon=True)
        reader.start()
        while reader.is_alive():
            now = time.monotonic()
            if now >= next_mem:
                mem.append((now - t0, _rss_mb()))
                next_mem = now + 5.0
            if now >= next_print:
                progress(f"  {now - t0:6.0f} s  batches on the bus {counts['imu']}  rss {_rss_mb():.0f} MB  "
                         f"floor people msgs {people_msgs['n']}")
                next_print = now + 30.0
            people_msgs["max_people"] = max(people_msgs["max_people"], len(floor.people()))
            time.sleep(0.5)
        pub = out["pub"]
        t_sent = time.monotonic()
        last, stuck = -1, time.monotonic()
        while time.monotonic() - stuck < 3.0 and counts["imu"] < pub["sent"]:
            if counts["imu"] != last:
                last, stuck = counts["imu"], time.monotonic()
            time.sleep(0.1)
        drain_s = time.monotonic() - t_sent
        wall = time.monotonic() - t0
        bus_stats = {k: v for k, v in st.bus.stats().get("imu", {}).items()
                     if k in ("queued_max", "bytes_max", "coalesced", "dropped_units", "wait_max_s")}
        cpu = time.process_time() - cpu0
        proc.stdin.write("done\n")
        proc.stdin.flush()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        st.stop()
        loop_thread.join(timeout=10)
        floor_sub.undeclare()
        floor.close()
        floor_session.close()
        session.close()
    def pct(q: float) -> float:
        total = lat_hist.sum()
        if total == 0:
            return float("nan")
        return float(np.searchsorted(np.cumsum(lat_hist), q / 100 * total)) / 2

    lag_ms = np.array(lag) * 1000 if lag else np.array([np.nan])
    slope = 0.0
    if len(mem) >= 3:
        ts, ms = np.array(mem).T
        slope = float(np.polyfit(ts / 60.0, ms, 1)[0])
    return {
        "minutes": minutes, "watches": watches, "online": online, "rate_hz": rate_hz, "batch_hz": batch_hz,
        "people": people, "fps": fps, "stall_s": stall_s, "stall_every_s": stall_every_s,
        "consumer_period_s": consumer_period_s, "sent": pub["sent"], "delivered": counts["imu"],
        "lost": pub["sent"] - counts["imu"], "send_rate_msgs_s": round(pub["sent"] / pub["wall_s"]),
        "latency_p50_ms": pct(50), "latency_p99_ms": pct(99),
        "latency_max_ms": float(np.nonzero(lat_hist)[0].max()) / 2 if lat_hist.any() else None,
        "lost_samples": pub["sent"] * spb - counts["samples"],
        "bus_dropped": counts["dropped"], "bus": bus_stats, "data_dropped_alerts": counts["drop_alerts"],
        "handoff_max": (st.state.stats.get("watch_handoff") or {}).get("batches_max"),  # batches waiting at once
        "loop_lag_p99_ms": round(float(np.percentile(lag_ms, 99)), 1),
        "rss_first_mb": round(mem[0][1], 1) if mem else None, "rss_last_mb": round(mem[-1][1], 1) if mem else None,
        "rss_slope_mb_per_min": round(slope, 2), "floor_people_msgs": people_msgs["n"],
        "floor_people_max": people_msgs["max_people"], "drain_s": round(drain_s, 2),
        "station_cpu_core": round(cpu / wall, 3), "watches_cpu_core": round(pub["cpu_s"] / pub["wall_s"], 3),
        "errors": (st.state.stats.get("watches") or {}).get("errors"), "load_avg": round(os.getloadavg()[0], 1),
        "cores": os.cpu_count(),
    }


def run(args: argparse.Namespace) -> int:
    if args.minutes <= 0 or args.watches < 1 or args.people < 0 or args.fps <= 0:
        print("gcs bench soak: --minutes, --watches and --fps must be positive", file=sys.stderr)
        return 2
    if not (args.stall >= 0 and args.stall_every > 0 and args.consumer_period > 0):
        print("gcs bench soak: --stall must be >= 0, --stall-every and --consumer-period positive", file=sys.stderr)
        return 2
    print(f"soak: {args.watches} watches at {args.rate:g} Hz ({args.batch_hz:g} batches/s), {args.people} people "
          f"at {args.fps:g} fps, {args.minutes:g} min", flush=True)
    r = soak(args.minutes, args.watches, args.rate, args.batch_hz, args.people, args.fps, args.warmup,
             progress=lambda s: print(s, flush=True), stall_s=args.stall, stall_every_s=args.stall_every,
             consumer_period_s=args.consumer_period)
    for k, v in r.items():
        print(f"  {k:24} {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=1)
    return 0 if r["lost"] == 0 else 1
