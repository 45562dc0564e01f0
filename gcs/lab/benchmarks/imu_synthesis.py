"""Simulated watch IMU: synthesis cost per watch-second (offline streams and the live source).

Times, on one core: simulating people (motion tracks at 100 Hz), building a watch's wrist IMU
(forward kinematics + differentiation), synthesising a whole stream with impairments and cutting it
into packets, and the live SampleSource the Zenoh watch calls every batch. Reports microseconds
of CPU per watch-second and how many watches one core could feed in real time.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--people", type=int, default=20, help="simulated people (each wears a watch)")
    p.add_argument("--seconds", type=float, default=120.0, help="scenario length per person")
    p.add_argument("--rate", type=float, default=50.0, help="watch sample rate, Hz")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _cpu(fn):
    c0 = time.process_time()
    out = fn()
    return out, time.process_time() - c0


def run(args: argparse.Namespace) -> int:
    from drivers.sim import human as H
    from drivers.sim.imu import Impairments, ImuNoise, WristImu, watch_imu

    rng = np.random.default_rng(0)
    scripts = []
    for i in range(args.people):
        s, t = [H.stand(2)], 2.0
        while t < args.seconds:
            u = rng.random()
            if u < 0.5:
                s.append(H.walk(tuple(rng.uniform(-10, 10, 2))))
                t += 9
            elif u < 0.8:
                s.append(H.stand(4))
                t += 4
            elif u < 0.95:
                s.append(H.jump(3))
                t += 4
            else:
                s += [H.fall(), H.lie(3), H.getup()]
                t += 8
        scripts.append(s)
    imp = Impairments(rate_hz=args.rate, loss=0.02, loss_burst=3, clock_offset_s=1.5, clock_drift_ppm=30)
    motions, t_motion = _cpu(lambda: [H.simulate_person(s, seed=i, until_s=args.seconds) for i, s in enumerate(scripts)])
    wrists, t_wrist = _cpu(lambda: [WristImu(m, "left") for m in motions])
    streams, t_stream = _cpu(lambda: [watch_imu(m, "left", imp, seed=i, wrist_imu=w)
                                      for i, (m, w) in enumerate(zip(motions, wrists))])
    _, t_batch = _cpu(lambda: [s.batches(seed=1) for s in streams])
    # the live source: 10 batches a second of rate/10 samples, as drivers.sim.watch.stream asks
    n = max(1, int(round(args.rate / 10)))
    noise = ImuNoise(imp, 0)
    calls = int(args.seconds * 10)
    def live():
        for w in wrists:
            for c in range(calls):
                noise.apply(*w.read(c / 10 + np.arange(n) / args.rate, 1 / args.rate))
    _, t_live = _cpu(live)
    ws = args.people * args.seconds
    per = lambda t: t / ws * 1e6  # noqa: E731  microseconds per watch-second
    r = {"watch_seconds": ws, "rate_hz": args.rate,
         "motion_us_per_s": round(per(t_motion), 1), "wrist_imu_us_per_s": round(per(t_wrist), 1),
         "stream_us_per_s": round(per(t_stream), 1), "batches_us_per_s": round(per(t_batch), 1),
         "live_source_us_per_s": round(per(t_live), 1),
         "offline_total_us_per_s": round(per(t_motion + t_wrist + t_stream + t_batch), 1)}
    r["live_watches_per_core"] = int(1e6 / max(r["live_source_us_per_s"], 1e-3))
    if args.json:
        print(json.dumps(r))
    else:
        print(f"IMU synthesis, {args.people} watches x {args.seconds:g} s at {args.rate:g} Hz (CPU time, one core)")
        print(f"  people motion       {r['motion_us_per_s']:8.1f} us per watch-second")
        print(f"  wrist IMU (FK+diff) {r['wrist_imu_us_per_s']:8.1f} us")
        print(f"  stream+impairments  {r['stream_us_per_s']:8.1f} us")
        print(f"  packets             {r['batches_us_per_s']:8.1f} us")
        print(f"  offline total       {r['offline_total_us_per_s']:8.1f} us per watch-second "
              f"({1e6 / r['offline_total_us_per_s']:.0f}x real time per watch)")
        print(f"  live source         {r['live_source_us_per_s']:8.1f} us per watch-second "
              f"=> ~{r['live_watches_per_core']} watches fed in real time by one core")
    return 0
