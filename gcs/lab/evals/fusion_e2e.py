"""Identity fusion end to end on the simulated world: every method, every scenario (or the ones named).

The world (drivers.sim.world) moves the people and the drone and produces each watch's real IMU
stream (its clock offset, drift, noise, losses); the simulated perception (drivers.sim.perception)
turns each frame into tracks the way a detector + tracker err (misses, ghosts, fragmentations,
swaps at crossings) with ground positions from the camera pose. Watch motion features come from the
IMU batches through fusion.motion; the tags are scored against which person each track really
follows (a ghost's right answer is *unknown*).

Postures (`--postures`): `models` (the default when fusion/models/posture_*.onnx exist) runs what the
station runs — the simulated perception's skeletons and the watches' simulated IMU batches through
fusion.posture_engine.PostureEngine (the real ONNX posture models, windows, smoother) and its
estimates through fusion.identity_engine.FusionEngine (the live feeder: ground positions, watch
motion, arrival times); `noisy` gives each side the person's true posture replaced, with probability
--posture-error, by another (no posture models: the fusion alone, to compare).
"""
from __future__ import annotations

import argparse
import time

from gcs.lab.evals import add_count_argument, tag_shares


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenarios", default="", help="comma-separated scenario names (default: all)")
    p.add_argument("--methods", default="aerotag,paper-posture,paper-trajectory")
    p.add_argument("--fps", type=float, default=10.0, help="perception frame rate")
    p.add_argument("--period", type=float, default=0.5, help="posture emission period, seconds")
    p.add_argument("--posture-error", type=float, default=0.15,
                   help="posture error rate per side when no posture models are installed")
    p.add_argument("--seed", type=int, default=100,
                   help="the posture errors' random stream (--postures noisy only: with the models the chain is "
                        "deterministic)")
    p.add_argument("--max-s", type=float, default=None, help="only the first S seconds of each scenario")
    add_count_argument(p)
    p.add_argument("--postures", choices=["models", "noisy"], default=None,
                   help="models: the posture models on skeletons and IMU (default when installed); "
                        "noisy: true postures with --posture-error errors")


def model_chain_stream(name: str, *, fps: float, period: float, max_s: float | None = None):
    """The station's own chain on one scenario, up to the fuser's input (method-independent).

    Frames at `fps` through the world's simulated perception (boxes, skeletons, ground positions);
    every `period` s the PostureEngine classifies each track's skeleton window and each watch's IMU
    window with the real models. Returns (feed, truth per frame time: track -> person, person ->
    watch), `feed` the fuser's inputs in arrival order: ("imu", batch), ("tracks", t, snapshots),
    ("posture", estimate). IMU batches arrive at their send time (world clock = station clock here).
    """
    import dataclasses

    import numpy as np

    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World
    from fusion.types import Frame
    from gcs.stages.posture import load_engine

    world = World(load_scenario(name))
    perception = world.perception()
    dur = world.duration_s if max_s is None else min(world.duration_s, max_s)
    posture = load_engine({"posture": {"threads": 1}})
    batches = sorted(((t, k, dataclasses.replace(b, arrival_s=float(t)))
                      for k, w in enumerate(world.watches)
                      for t, b in world.imu_batches(w.watch_id) if b.n), key=lambda x: (x[0], x[1]))
    person_watch = {pid: d["watch_id"] for pid, d in world.ground_truth(np.zeros(1)).items()}
    assign_at: dict[float, dict] = {}
    feed: list[tuple] = []
    bi = 0
    every = max(1, int(round(period * fps)))
    empty = np.zeros((1, 1, 3), np.uint8)
    for k, t in enumerate(np.arange(0.0, dur, 1.0 / fps)):
        t = round(float(t), 6)
        while bi < len(batches) and batches[bi][0] <= t:
            posture.add_imu(batches[bi][2])
            feed.append(("imu", batches[bi][2]))
            bi += 1
        cam = world.camera_pose(t)
        snaps = perception.update(world.truth(camera=cam, t_s=t))
        assign_at[t] = dict(perception.last_assignment)
        posture.add_tracks(Frame(k, t, t, empty, cam), snaps)
        feed.append(("tracks", t, snaps))
        if k % every:
            continue
        for e in sorted(posture.estimate(), key=lambda e: (e.src != "watch", e.t_s)):
            feed.append(("posture", e))
    return feed, assign_at, person_watch


def fuse_feed(feed, method: str, *, tagged_only: bool = False) -> list[tuple[float, str, str | None, float]]:
    """Replay a model_chain_stream feed through the live FusionEngine (its posture estimates carry the
    ground positions and watch motion): (t, track, watch, conf) per tag; with `tagged_only` a
    tentative tag's watch is None (as `gcs bench demo` counts)."""
    from fusion.identity_engine import FusionEngine

    def row(g):
        return g.t_s, g.track_id, g.watch_id if not tagged_only or g.state == "tagged" else None, g.confidence

    fuser = FusionEngine(method)
    tags = []
    for item in feed:
        if item[0] == "posture":
            tags += [row(g) for g in fuser.add_posture(item[1])]
    tags += [row(g) for g in fuser.flush()]
    return tags


def score_tags(tags, assign_at, person_watch) -> float:
    """Share of tags right: the watch of the person the track follows, None for a ghost or the watchless."""
    return tag_shares(tags, lambda t, tr: assign_at.get(round(t, 6), {}).get(tr), person_watch)[0]


def _cell(right: float, given: float) -> str:
    return f"{100 * right:8.2f}% ({100 * given:4.1f})"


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
    from gcs.lab.evals import unknown_method
    from fusion.identity_sim import run_matcher

    import tomllib

    names = [s for s in args.scenarios.split(",") if s] or sorted(
        p.stem for p in SCENARIO_DIR.glob("*.toml")
        if tomllib.loads(p.read_text()).get("kind") != "replay")  # replays have their own eval
    methods = [m for m in args.methods.split(",") if m]
    if unknown_method("gcs eval fusion-e2e", methods):
        return 2
    from fusion.posture import MODELS_DIR

    have_models = (MODELS_DIR / "posture_video.onnx").is_file() and (MODELS_DIR / "posture_watch.onnx").is_file()
    mode = args.postures or ("models" if have_models else "noisy")
    if mode == "models" and not have_models:
        print(f"gcs eval fusion-e2e: --postures models needs {MODELS_DIR}/posture_video.onnx and posture_watch.onnx")
        return 1
    print("postures: " + ("the posture models on the simulated skeletons and IMU, through the station's "
                          "PostureEngine and FusionEngine" if mode == "models" else
                          f"true postures with {args.posture_error:.0%} errors per side")
          + f"; tags counted: {args.count}; % of tags right (in brackets: % of the watchless people's tags "
            "naming a watch)")
    tagged_only = args.count == "tagged"
    if mode == "models":
        print(f"{'scenario':14s} {'tracks':>6s} " + " ".join(f"{m:>17s}" for m in methods))
        for name in names:
            t0 = time.perf_counter()
            try:
                feed, assign_at, person_watch = model_chain_stream(name, fps=args.fps, period=args.period,
                                                                   max_s=args.max_s)
            except Exception as e:  # a scenario another area broke must not hide the others
                print(f"{name:14s} could not run: {type(e).__name__}: {e}")
                continue
            n_tracks = len({tr for a in assign_at.values() for tr in a})
            cells = [_cell(*tag_shares(fuse_feed(feed, m, tagged_only=tagged_only),
                                    lambda t, tr: assign_at.get(round(t, 6), {}).get(tr), person_watch))
                     for m in methods]
            print(f"{name:14s} {n_tracks:6d} " + " ".join(cells) + f"   ({time.perf_counter() - t0:.0f} s)",
                  flush=True)
        return 0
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
            tags = run_matcher(m, events, tagged_only=tagged_only)
            cells.append(_cell(*tag_shares(tags, lambda t, tr: truth[(t, tr)], person_watch)))
        print(f"{name:14s} {n_tracks:6d} {switches:8d} " + " ".join(cells)
              + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0
