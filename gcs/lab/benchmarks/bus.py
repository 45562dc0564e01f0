"""The station bus's cost on the IMU path: µs per batch published and taken, for consumers that keep up
and for consumers that stall (their batches merge per watch), with the queue's depth, bytes and merges.

`gcs bench bus` — 1000 watches × 5-sample batches at 50 Hz, 3 subscribers (posture, fusion, recorder
in the station); `--backlog` batches queued between drains in the stalled case (default 30 000 = 3 s).
"""
from __future__ import annotations

import argparse
import asyncio
import sys
import time

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--watches", type=int, default=1000, help="watches (default 1000)")
    p.add_argument("--subscribers", type=int, default=3, help="imu subscribers (default 3)")
    p.add_argument("--backlog", type=int, default=30_000, help="batches queued before a stalled consumer drains")
    p.add_argument("--repeat", type=int, default=5, help="best of this many runs (default 5)")


def measure(watches: int, subscribers: int, drain_every: int, total: int, repeat: int = 5) -> dict:
    from fusion.types import ImuBatch
    from gcs.bus import Bus

    acc = np.zeros((5, 3), np.float32)
    ticks = max(1, total // watches)
    batches = [ImuBatch(f"w{w:04d}", k, 100.0 + k * 0.1, 50.0, acc, acc, acc) for k in range(ticks)
               for w in range(watches)]

    async def once() -> dict:
        bus = Bus()
        subs = [bus.subscribe("imu") for _ in range(subscribers)]
        got = samples = 0
        t0 = time.perf_counter()
        for i in range(0, len(batches), drain_every):
            for b in batches[i:i + drain_every]:
                bus.publish("imu", b)
            for s in subs:
                items = s.drain()
                got += len(items)
                samples += sum(b.n for b in items)
        dt = time.perf_counter() - t0
        st = bus.stats()["imu"]
        return {"us_per_batch": dt / len(batches) * 1e6, "entries_taken": got // subscribers,
                "samples_lost": len(batches) * 5 * subscribers - samples, "queued_max": st["queued_max"],
                "bytes_max": st["bytes_max"], "coalesced": st["coalesced"] // subscribers, "dropped": st["dropped"]}

    runs = [asyncio.run(once()) for _ in range(repeat)]
    best = min(runs, key=lambda r: r["us_per_batch"])
    best["us_per_batch"] = round(best["us_per_batch"], 2)
    return {"batches": len(batches), **best}


def run(args: argparse.Namespace) -> int:
    if args.watches < 1 or args.subscribers < 1 or args.backlog < 1 or args.repeat < 1:
        print("gcs bench bus: --watches, --subscribers, --backlog and --repeat must be positive", file=sys.stderr)
        return 2
    print(f"bus: {args.watches} watches, {args.subscribers} imu subscribers, best of {args.repeat}")
    for label, every in (("keeping up (drained every 500 batches)", 500),
                         (f"stalled ({args.backlog} batches between drains)", args.backlog)):
        r = measure(args.watches, args.subscribers, every, max(args.backlog, 10 * args.watches), args.repeat)
        print(f"  {label}: " + "  ".join(f"{k} {v}" for k, v in r.items()), flush=True)
    return 0
