"""`gcs bench demo`: the whole demo end to end, for both perception modes.

Runs `gcs demo --headless --duration D` (the real command, in this process) once with
`--perception real` (ONNX detector + tracker + MoveNet on the rendered frames) and once with
`--perception sim` (the simulated perception from the world's truth), and reports for each:

  video fps       frames the station decoded per second (ZenohVideoSource's link rate)
  perception fps  frames perception processed per second (newest frame wins; the rest are skipped)
  tracks          distinct track ids, and how many were matched to a person of the world's truth
  tag accuracy    correct / tagged over the run and per 10 s window (a "tagged" tag whose watch is the
                  one the person under the track wears; scored by gcs/stages/sim_truth.py)
  first correct   seconds from the first truth frame to the first correct tag, and per person from
                  their first sight (in view, at least half visible) to their first correct tag
  ids per person  distinct track ids each person was matched to, and why each id ended (running,
                  left view, lost while in view, ended): where fragmentation comes from
  ground m        the people's ground positions (their truth boxes' foot points through the frame's
                  camera pose) against the world's: median / p95 (gcs/stages/sim_truth.py)
  CPU             process CPU seconds per wall second (cores used), and the load average
  postures        estimates the posture stage emitted (JSON `posture_emitted`)

What the fuser is fed is the station's own chain in both modes: the tracks' skeletons (MoveNet on
the rendered frames, or the simulated perception's) and the watches' simulated IMU over Zenoh go
through the posture stage (fusion.posture_engine with the committed posture models); the fusion
stage reads only its emissions (bus "posture"). No true posture reaches it.

Everything (world rendering + H.264, Zenoh, the station) runs in one process, as the demo does, so
the CPU figure is the demo's whole cost. On a shared machine wall rates mean little: compare CPU.
"""
from __future__ import annotations

import argparse
import json
import os
import threading
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=90.0, help="seconds per run (default 90)")
    p.add_argument("--mode", action="append", choices=("real", "sim"), default=None,
                   help="perception mode (repeatable; default: real and sim)")
    p.add_argument("--pose", action="append", choices=("derived", "true"), default=None,
                   help="camera pose of the frames (repeatable; default: derived, the station's own from "
                        "MAVLink; true: the world's, as a baseline)")
    p.add_argument("--scenario", default="demo")
    p.add_argument("--size", default="640x360", help="camera resolution (gcs demo --size)")
    p.add_argument("--window", type=float, default=10.0, help="accuracy window, seconds (default 10)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="also write the JSON to this file")


def _one(cfg_args: list[str], mode: str, args: argparse.Namespace, pose: str = "derived") -> dict:
    import gcs.bootstrap
    from gcs import cli

    real = gcs.bootstrap.bootstrap
    box: dict = {}

    def capture(*a, **k):
        st = real(*a, **k)
        box["station"] = st
        return st

    samples: list[dict] = []
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(1.0):
            st = box.get("station")
            if st is None:
                continue
            s = st.state.stats
            samples.append({"t": time.monotonic(), "video_fps": s.get("video", {}).get("fps", 0.0),
                            "perception_frames": s.get("perception", {}).get("frames", 0)})

    gcs.bootstrap.bootstrap = capture
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    w0, c0 = time.monotonic(), time.process_time()
    try:
        rc = cli.main(cfg_args + ["demo", "--headless", "--duration", str(args.duration), "--scenario",
                                  args.scenario, "--perception", mode, "--size", args.size,
                                  "--camera-pose", pose])
    finally:
        gcs.bootstrap.bootstrap = real
        stop.set()
        th.join(timeout=5)
    wall, cpu = time.monotonic() - w0, time.process_time() - c0
    st = box.get("station")
    stats = st.state.stats if st is not None else {}
    score = st.ctx.truth_score if st is not None else None
    truth = stats.get("truth", {})
    video = [x["video_fps"] for x in samples if x["video_fps"]]
    windows = []
    if score is not None and score.timeline:
        end = max(t for t, _, _ in score.timeline)
        k = 0.0
        while k <= end:
            c = sum(ci for t, ci, _ in score.timeline if k <= t < k + args.window)
            n = sum(ni for t, _, ni in score.timeline if k <= t < k + args.window)
            windows.append({"t0_s": k, "correct": c, "tagged": n, "accuracy": (c / n) if n else None})
            k += args.window
    perc = stats.get("perception", {})
    ground = truth.get("ground", {})
    return {"mode": mode, "pose": pose, "rc": rc,
            "ground_error_m": ground.get("error_m"), "ground_pose_error_m": ground.get("pose_error_m"),
            "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
            "cores_used": round(cpu / max(wall, 1e-9), 2), "load_avg_1m": round(os.getloadavg()[0], 2),
            "video_fps_median": round(sorted(video)[len(video) // 2], 2) if video else 0.0,
            "perception_fps": round(float(perc.get("fps", 0.0)), 2), "perception_frames": perc.get("frames", 0),
            "perception_latency_s": round(float(perc.get("latency_s", 0.0)), 3),
            # what the fuser was fed: the station's PostureEngine emissions, nothing else
            "posture_emitted": stats.get("posture", {}).get("emitted", 0),
            "tracks": truth.get("tracks", 0), "tracks_matched": truth.get("tracks_matched", 0),
            "tags_tagged": truth.get("tags_tagged", 0), "tags_correct": truth.get("tags_correct", 0),
            "tags_wrong": truth.get("tags_wrong", 0), "accuracy": truth.get("accuracy"),
            "correct_pairs": len(truth.get("correct_pairs", [])), "wrong_pairs": len(truth.get("wrong_pairs", [])),
            "first_correct_tag_s": truth.get("first_correct_tag_s"),
            "first_correct_after_seen_s": truth.get("first_correct_after_seen_s", {}),
            "ids_per_person": truth.get("ids_per_person", {}), "track_ends": truth.get("ends", {}),
            "track_lives": score.track_lives() if score is not None else [],
            "accuracy_windows": windows}


def run(args: argparse.Namespace) -> int:
    import logging

    logging.getLogger().setLevel(logging.WARNING)
    # the top-level `gcs --set KEY=VALUE` settings go on to each demo run
    cfg_args = [x for kv in (getattr(args, "set", None) or []) for x in ("--set", kv)]
    modes = args.mode or ["real", "sim"]
    results = [_one(cfg_args, m, args, pose) for m in modes for pose in (args.pose or ["derived"])]
    doc = {"bench": "demo", "duration_s": args.duration, "scenario": args.scenario, "size": args.size,
           "cpus": os.cpu_count(), "runs": results}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(doc, f, indent=1)
    if args.json:
        print(json.dumps(doc))
        return 0 if all(r["rc"] == 0 for r in results) else 1
    print(f"gcs bench demo: {args.scenario}, {args.duration:g} s per run, camera {args.size}, {os.cpu_count()} CPUs")
    hdr = (f"{'mode':<5} {'pose':<7} {'video fps':>9} {'perc fps':>8} {'tracks':>7} {'matched':>7} {'tags ok/all':>11} "
           f"{'acc':>5} {'pairs ok/bad':>12} {'1st ok s':>8} {'cores':>5} {'load':>5} {'ground m med/p95':>16}")
    print(hdr)
    for r in results:
        acc = "-" if r["accuracy"] is None else f"{r['accuracy']:.0%}"
        first = "never" if r["first_correct_tag_s"] is None else f"{r['first_correct_tag_s']:.1f}"
        g = r["ground_error_m"] or {}
        gtxt = f"{g['median']:.2f}/{g['p95']:.2f}" if g.get("n") else "-"
        print(f"{r['mode']:<5} {r['pose']:<7} {r['video_fps_median']:>9.1f} {r['perception_fps']:>8.1f} {r['tracks']:>7} "
              f"{r['tracks_matched']:>7} {str(r['tags_correct']) + '/' + str(r['tags_tagged']):>11} {acc:>5} "
              f"{str(r['correct_pairs']) + '/' + str(r['wrong_pairs']):>12} {first:>8} {r['cores_used']:>5.2f} "
              f"{r['load_avg_1m']:>5.1f} {gtxt:>16}")
        line = " ".join("-" if w["accuracy"] is None else f"{w['accuracy']:.0%}" for w in r["accuracy_windows"])
        print(f"      accuracy per {args.window:g} s: {line or 'no tags'}; "
              f"{r['posture_emitted']} posture estimates fused")
        ids = " ".join(f"{p} {n}" for p, n in r["ids_per_person"].items()) or "-"
        ends = ", ".join(f"{k} {n}" for k, n in sorted(r["track_ends"].items())) or "-"
        firsts = " ".join(f"{p} {v:.1f}" for p, v in r["first_correct_after_seen_s"].items()) or "none"
        print(f"      ids per person: {ids}; ids ended: {ends}; 1st correct s after sight: {firsts}")
    return 0 if all(r["rc"] == 0 for r in results) else 1
