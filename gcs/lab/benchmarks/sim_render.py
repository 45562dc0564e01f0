"""Simulated drone camera: render cost per 1280x720 frame on one core (goal: >= 15 fps).

Renders a scenario's frames (ground, people, shadows, per-frame truth) with OpenCV limited to one
thread, and reports wall and CPU milliseconds per frame (p50, p95), the frame rate that implies,
and the cost of truth alone (no image) and of the simulated perception on top. CPU time is the
honest figure on a loaded machine; wall time is what a live feed gets.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

GOAL_FPS = 15.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", action="append", default=None,
                   help="scenario name (repeatable; default: demo and crowd)")
    p.add_argument("--frames", type=int, default=150, help="frames per scenario (at 15 fps of world time)")
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--strict", action="store_true", help="exit 1 when the goal is missed")


def _measure(fn, n: int) -> tuple[np.ndarray, np.ndarray]:
    wall, cpu = [], []
    for k in range(n):
        w0, c0 = time.perf_counter(), time.process_time()
        fn(k)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return np.array(wall) * 1e3, np.array(cpu) * 1e3


def run(args: argparse.Namespace) -> int:
    import cv2

    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World
    from fusion.types import CameraIntrinsics

    cv2.setNumThreads(1)
    k = CameraIntrinsics.from_hfov(args.width, args.height, 70.0)
    results, ok = {}, True
    for name in args.scenario or ["demo", "crowd"]:
        w0 = time.perf_counter()
        world = World(load_scenario(name), intrinsics=k)
        build_s = time.perf_counter() - w0
        world.render(t_s=0.0)  # texture, first chunks
        t0 = 5.0
        wall, cpu = _measure(lambda i: world.render(t_s=t0 + i / 15), args.frames)
        twall, tcpu = _measure(lambda i: world.truth(t_s=t0 + i / 15), args.frames)
        per = world.perception()
        truths = [world.truth(t_s=t0 + i / 15) for i in range(args.frames)]
        pwall, pcpu = _measure(lambda i: per.update(truths[i]), args.frames)
        fps = 1000.0 / float(np.median(cpu))
        ok &= fps >= GOAL_FPS
        results[name] = {
            "people": len(world.people), "build_s": round(build_s, 3),
            "render_cpu_ms_p50": round(float(np.median(cpu)), 2), "render_cpu_ms_p95": round(float(np.percentile(cpu, 95)), 2),
            "render_wall_ms_p50": round(float(np.median(wall)), 2), "render_wall_ms_p95": round(float(np.percentile(wall, 95)), 2),
            "fps_one_core": round(fps, 1), "truth_only_cpu_ms_p50": round(float(np.median(tcpu)), 2),
            "perception_cpu_ms_p50": round(float(np.median(pcpu)), 3),
        }
    if args.json:
        print(json.dumps({"goal_fps": GOAL_FPS, "size": [args.width, args.height], "results": results}))
    else:
        print(f"sim render {args.width}x{args.height}, one OpenCV thread, goal >= {GOAL_FPS:g} fps")
        for name, r in results.items():
            print(f"  {name:12s} {r['people']:3d} people  render cpu p50 {r['render_cpu_ms_p50']:6.1f} ms "
                  f"(p95 {r['render_cpu_ms_p95']:.1f})  wall p50 {r['render_wall_ms_p50']:6.1f} ms  "
                  f"=> {r['fps_one_core']:.0f} fps;  truth only {r['truth_only_cpu_ms_p50']:.1f} ms, "
                  f"perception {r['perception_cpu_ms_p50']:.2f} ms, world build {r['build_s']:.2f} s")
    return 1 if (args.strict and not ok) else 0
