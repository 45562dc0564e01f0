"""Posture inference throughput: watch windows/s and video windows/s, batched, on onnxruntime (CPU).

Goals (issue 5): >= 2000 watch windows/s (6 s x 20 Hz x 6, Bi-LSTM 200, int8) and >= 5000 video
windows/s (N = 40 frames of COCO-17: features of eq. (1) + PCA + MLP) on the 2 CPU cores here. The
video figure includes the feature extraction in numpy; both include onnxruntime's batching.
It also reports windows per CPU-second of this process, which depends much less on what else runs.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

GOALS = {"watch": 2000.0, "video": 5000.0}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--threads", type=int, default=2, help="onnxruntime threads (default 2: the cores here)")
    p.add_argument("--batch", type=int, default=1024, help="windows per batch")
    p.add_argument("--seconds", type=float, default=3.0, help="measuring time per side")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--strict", action="store_true", help="exit 1 when a goal is missed")


def _rate(fn, n: int, seconds: float) -> tuple[float, float, float]:
    """(windows per wall second, wall seconds per call, windows per CPU second of this process)."""
    fn()  # warm up
    runs, t0, c0 = 0, time.perf_counter(), time.process_time()
    while True:
        fn()
        runs += 1
        dt = time.perf_counter() - t0
        if dt >= seconds and runs >= 2:
            return runs * n / dt, dt / runs, runs * n / max(time.process_time() - c0, 1e-9)


def run(args: argparse.Namespace) -> int:
    from fusion.video_posture import VideoPostureModel
    from fusion.watch_posture import WatchPostureModel

    rng = np.random.default_rng(0)
    B = args.batch
    watch = WatchPostureModel(threads=args.threads)
    acc = (rng.normal(0, 2, (B, 120, 3)) + [0, 0, 9.81]).astype(np.float32)
    gyro = rng.normal(0, 0.5, (B, 120, 3)).astype(np.float32)
    video = VideoPostureModel(threads=args.threads)
    N = video.n_frames
    base = rng.uniform(200, 600, (B, 1, 17, 2))
    kp = np.concatenate([base + rng.normal(0, 3, (B, N, 17, 2)), rng.uniform(0.1, 0.9, (B, N, 17, 1))], 3)
    kp = kp.astype(np.float32)
    res = {}
    for side, fn in (("watch", lambda: watch.classify(acc, gyro)), ("video", lambda: video.classify(kp))):
        rate, per_batch, per_cpu = _rate(fn, B, args.seconds)
        res[side] = {"windows_per_s": round(rate), "batch": B, "batch_ms": round(per_batch * 1e3, 2),
                     "windows_per_cpu_s": round(per_cpu), "goal": GOALS[side], "met": rate >= GOALS[side]}
    one_acc, one_gyro, one_kp = acc[:8], gyro[:8], kp[:8]
    for side, fn in (("watch", lambda: watch.classify(one_acc, one_gyro)), ("video", lambda: video.classify(one_kp))):
        _, per, _ = _rate(fn, 8, 0.5)
        res[side]["batch8_ms"] = round(per * 1e3, 2)
    res["threads"] = args.threads
    res["load_average_1min"] = round(os.getloadavg()[0], 2)
    if args.json:
        print(json.dumps(res))
    else:
        for side in ("watch", "video"):
            r = res[side]
            print(f"{side}: {r['windows_per_s']:>7} windows/s  (batch {B}: {r['batch_ms']} ms; batch 8: "
                  f"{r['batch8_ms']} ms; {r['windows_per_cpu_s']} windows per CPU-second; "
                  f"goal {r['goal']:.0f}: {'met' if r['met'] else 'MISSED'})")
        print(f"load average {res['load_average_1min']} on {os.cpu_count()} cores: wall-clock rates are only "
              "meaningful on an otherwise idle machine")
    missed = [s for s in ("watch", "video") if not res[s]["met"]]
    return 1 if args.strict and missed else 0
