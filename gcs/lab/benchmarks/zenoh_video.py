"""Zenoh drone video: 1280x720 at 15 and 30 fps from a publisher process to the station's ZenohVideoSource.

For JPEG and H.264 (libx264 ultrafast/zerolatency through PyAV): delivered fps, capture-to-decoded
latency p50/p95 (drone clock = this host's wall clock), bytes/s on the link, CPU of each side (a
share of one core). The pictures are the real PETS09-S2L1 video scaled to 1280x720. Goals (issue 10):
30 fps with p95 <= 50 ms on loopback, <= 3 Mbit/s with H.264.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--codecs", nargs="+", default=["jpeg", "h264"], choices=("jpeg", "h264"))
    p.add_argument("--fps", type=float, nargs="+", default=[15.0, 30.0])
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--duration", type=float, default=6.0, help="seconds per run (default 6)")
    p.add_argument("--source", default="vtest", choices=("vtest", "pattern"))
    p.add_argument("--bitrate", type=int, default=2_500_000, help="H.264 bits/s (default 2.5 M)")
    p.add_argument("--quality", type=int, default=80, help="JPEG quality (default 80)")
    p.add_argument("--json", metavar="FILE", help="also write the results here")


def _one_run(codec: str, fps: float, a: argparse.Namespace) -> dict:
    from drivers.zenoh_session import free_tcp_endpoint, make_config, open_session
    from drivers.zenoh_video import ZenohVideoSource

    endpoint = free_tcp_endpoint()
    session = open_session(make_config(listen=[endpoint]))
    source = ZenohVideoSource(session, "bench").start()
    read, stop = [], threading.Event()

    def consume() -> None:  # a station that keeps up: reads every frame it can
        while not stop.is_set():
            f = source.read(0.2)
            if f is not None:
                read.append(time.monotonic())

    reader = threading.Thread(target=consume, daemon=True)
    reader.start()
    proc = subprocess.Popen([sys.executable, "-m", "drivers.sim.video_feed", "--connect", endpoint, "--drone-id",
                             "bench", "--codec", codec, "--fps", str(fps), "--width", str(a.width), "--height",
                             str(a.height), "--source", a.source, "--duration", str(a.duration + 1.0),
                             "--bitrate", str(a.bitrate), "--quality", str(a.quality)],
                            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})
    try:
        line = proc.stdout.readline()
        if not line.startswith("READY"):
            raise RuntimeError(f"publisher failed to start: {line!r}")
        end = time.monotonic() + 30
        while source.link_stats["decoded"] == 0 and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.5)  # warm-up: the encoder's first GOP, the TCP window
        lat0, n0, rx0 = len(source.latencies_s()), len(read), source.link_stats
        cpu0, t0 = time.process_time(), time.monotonic()
        time.sleep(a.duration - 0.5)
        wall = time.monotonic() - t0
        cpu = time.process_time() - cpu0
        n1, rx1 = len(read), source.link_stats
        lat = np.array(source.latencies_s()[lat0:]) * 1000
        pub = {}
        for out in proc.stdout:
            if out.startswith("STATS "):
                pub = json.loads(out[6:])
        proc.wait(timeout=30)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
        reader.join(timeout=2)
        source.close()
        session.close()
    bytes_s = pub["bytes"] / pub["wall_s"] if pub else float("nan")
    return {"codec": codec, "fps_target": fps, "fps_delivered": round((n1 - n0) / wall, 1),
            "latency_p50_ms": round(float(np.percentile(lat, 50)), 1) if lat.size else None,
            "latency_p95_ms": round(float(np.percentile(lat, 95)), 1) if lat.size else None,
            "mbit_s": round(bytes_s * 8 / 1e6, 2), "kb_per_frame": round(pub["bytes"] / max(pub["frames"], 1) / 1000, 1),
            "lost": rx1["lost"] - rx0["lost"], "superseded": rx1["superseded"] - rx0["superseded"],
            "corrupt": rx1["corrupt"] - rx0["corrupt"],
            "station_cpu_core": round(cpu / wall, 3),
            "publisher_cpu_core": round(pub["cpu_s"] / pub["wall_s"], 3) if pub else None}


def run(args: argparse.Namespace) -> int:
    print(f"{args.width}x{args.height}, source {args.source}, {args.duration:.0f} s per run")
    print(f"{'codec':>5} {'fps':>4} {'got fps':>7} {'p50 ms':>7} {'p95 ms':>7} {'Mbit/s':>7} {'kB/frame':>8} "
          f"{'lost':>5} {'skipped':>7} {'station':>8} {'drone':>6}")
    results = []
    for codec in args.codecs:
        for fps in args.fps:
            r = _one_run(codec, fps, args)
            results.append(r)
            print(f"{codec:>5} {fps:>4.0f} {r['fps_delivered']:>7} {r['latency_p50_ms']!s:>7} {r['latency_p95_ms']!s:>7} "
                  f"{r['mbit_s']:>7} {r['kb_per_frame']:>8} {r['lost']:>5} {r['superseded']:>7} "
                  f"{r['station_cpu_core']:>8.0%} {r['publisher_cpu_core']:>6.0%}", flush=True)
    print("latency: capture (drone wall clock) to decoded on the station; skipped: frames superseded by a\n"
          "newer one before decoding (newest wins); station/drone: CPU as a share of one core")
    print(f"cores on this machine: {os.cpu_count()}; load average {os.getloadavg()[0]:.1f} (shared machine)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0
