"""Identity fusion end to end on the simulated world: every method, every scenario (or the ones named).

The world (drivers.sim.world) moves the people and the drone and produces each watch's real IMU
stream (its clock offset, drift, noise, losses); the simulated perception (drivers.sim.perception)
turns each frame into tracks the way a detector + tracker err (misses, ghosts, fragmentations,
swaps at crossings) with ground positions from the camera pose. Watch motion features come from the
IMU batches through fusion.motion; the tags are scored against which person each track really
follows (a ghost's right answer is *unknown*).

Postures: the posture models (fusion/models/posture_*.onnx) are used when they exist; otherwise each
side's posture is the person's true posture replaced, with probability --posture-error, by another
(say so in the output), because a posture classifier's errors are what the fusion must survive.
"""
from __future__ import annotations

import argparse
import math
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenarios", default="", help="comma-separated scenario names (default: all)")
    p.add_argument("--methods", default="aerotag,paper-posture,paper-trajectory")
    p.add_argument("--fps", type=float, default=10.0, help="perception frame rate")
    p.add_argument("--period", type=float, default=0.5, help="posture emission period, seconds")
    p.add_argument("--posture-error", type=float, default=0.15,
                   help="posture error rate per side when no posture models are installed")
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--max-s", type=float, default=None, help="only the first S seconds of each scenario")


def scenario_stream(name: str, *, fps: float, period: float, posture_error: float, seed: int,
                    max_s: float | None = None):
    """(events for run_matcher, truth: (t, track) -> person or None, person -> watch or None)."""
    import numpy as np

    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World
    from fusion.identity import VideoObs, WatchObs
    from fusion.motion import imu_motion
    from fusion.types import POSTURES

    rng = np.random.default_rng(seed)
    world = World(load_scenario(name))
    perception = world.perception()
    dur = world.duration_s if max_s is None else min(world.duration_s, max_s)

    def noisy(label: str) -> str:
        if label not in POSTURES:
            return "unknown"
        if rng.random() < posture_error:
            return POSTURES[(POSTURES.index(label) + int(rng.integers(1, len(POSTURES)))) % len(POSTURES)]
        return label

    events: list[tuple[float, int, object]] = []
    truth: dict[tuple[float, str], str | None] = {}
    every = max(1, int(round(period * fps)))
    frame_times = np.arange(0.0, dur, 1.0 / fps)
    gt = world.ground_truth(frame_times)
    pid_index = {pid: i for i, pid in enumerate(gt)}
    person_watch = {pid: d["watch_id"] for pid, d in gt.items()}
    for k, t in enumerate(frame_times):
        snaps = perception.update(world.truth(t_s=float(t)))
        if k % every:
            continue
        assign = perception.last_assignment
        for s in snaps:
            person = assign.get(s.track_id)
            label = gt[person]["posture"][k] if person in pid_index else "stand"
            o = VideoObs(round(float(t), 4), s.track_id, noisy(str(label)),
                         en_m=tuple(map(float, s.ground_en_m)) if s.ground_en_m is not None else None)
            events.append((o.t_s, 1, o))
            truth[(o.t_s, s.track_id)] = person
    for w in world.watches:
        wearer = world.wearer(w.watch_id)
        stream = world.imu(w.watch_id)
        for send_t, b in world.imu_batches(w.watch_id):
            if b.n == 0:
                continue
            lin, heading = imu_motion(b.acc_m_s2, b.mag_ut)
            t_mid_world = send_t - 0.5 * b.n / b.rate_hz  # ~ the batch's middle (latency is small)
            kk = int(np.clip(round(t_mid_world * fps), 0, len(frame_times) - 1))
            label = noisy(str(gt[wearer]["posture"][kk]))
            tw = b.t_watch_s + 0.5 * (b.n - 1) / b.rate_hz
            o = WatchObs(round(float(tw), 4), w.watch_id, label, acc_lin_m_s2=lin, heading_deg=heading,
                         arrival_s=float(send_t))
            events.append((send_t, 0, o))  # in arrival order, as a station receives them
        del stream
    events.sort(key=lambda e: (e[0], e[1]))
    return [e[2] for e in events], truth, person_watch, perception.id_switches


def run(args: argparse.Namespace) -> int:
    from drivers.sim.scenario import SCENARIO_DIR
    from fusion.identity import METHODS
    from fusion.identity_sim import run_matcher

    import tomllib

    names = [s for s in args.scenarios.split(",") if s] or sorted(
        p.stem for p in SCENARIO_DIR.glob("*.toml")
        if tomllib.loads(p.read_text()).get("kind") != "replay")  # replays have their own eval
    methods = [m for m in args.methods.split(",") if m]
    for m in methods:
        if m not in METHODS:
            print(f"gcs eval fusion-e2e: unknown method '{m}' (valid: {', '.join(METHODS)})")
            return 2
    from fusion.posture import MODELS_DIR

    have_models = (MODELS_DIR / "posture_video.onnx").is_file() and (MODELS_DIR / "posture_watch.onnx").is_file()
    print("postures: " + ("the posture models are installed but this eval does not run them yet; "
                          if have_models else "no posture models installed; ")
          + f"true postures with {args.posture_error:.0%} errors per side")
    print(f"{'scenario':14s} {'tracks':>6s} {'switches':>8s} " + " ".join(f"{m:>17s}" for m in methods))
    for name in names:
        t0 = time.perf_counter()
        try:
            events, truth, person_watch, switches = scenario_stream(
                name, fps=args.fps, period=args.period, posture_error=args.posture_error, seed=args.seed,
                max_s=args.max_s)
        except Exception as e:  # a scenario another area broke must not hide the others
            print(f"{name:14s} could not run: {type(e).__name__}: {e}")
            continue
        cells = []
        n_tracks = len({tr for _, tr in truth})
        for m in methods:
            tags = run_matcher(m, events)
            ok = sum(w == (person_watch.get(truth[(t, tr)]) if truth[(t, tr)] is not None else None)
                     for t, tr, w, _ in tags)
            cells.append(f"{100 * ok / max(len(tags), 1):16.2f}%")
        print(f"{name:14s} {n_tracks:6d} {switches:8d} " + " ".join(cells)
              + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0
