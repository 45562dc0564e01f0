"""Tracking on real video: PETS09-S2L1 (vtest.avi) with SORT and DeepSORT, detector and pose included.

For each configuration (`--configs`, default `sort+flip2 sort+flip deepsort+flip sort`: tracker, and
whether the detector runs its test-time flip on every tile or, `+flipN`, on at most N unsure tiles as
the station does live) the whole stack runs as the station runs it (tiled SSDLite,
tracker, MoveNet on every reported track, both cores) over the 795 frames, dropping boxes under
40 px (see --min-height). Each run gives three rows: "online", the causal per-frame output the
station sees, "fixed-lag", the causal output held back 3 frames (0.43 s, fusion/fixed_lag.py) and "offline", the same run after fusion/tracklets.py's stitching and gap
interpolation (what `gcs track --offline` writes; plain `gcs track` writes the online rows). MOTA, IDF1, HOTA and ID switches come from TrackEval
(gcs eval track) — on the whole sequence and separately on its two halves, because the detector and
tracker settings were chosen on the first half (frames 1-397) and the second (398-795) is the
held-out check. Speed is frames/s of wall time over the sequence and its ratio to the video's 7 fps
(PETS S2L1 was recorded at ~7 fps; the AVI container says 10), and "cpu fps" = frames per CPU
second x 2, what two otherwise idle cores would give (the wall figure depends on whoever else is
using the machine). The
reference row runs our SORT on MOTChallenge's public ACF detections.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

# Published per-sequence results of SORT / DeepSORT on PETS09-S2L1 were not found in the sources
# reachable here (the SORT and DeepSORT papers report MOT15 / MOT16 test-set aggregates only), so
# the reference row is computed: our SORT on MOTChallenge's own public ACF detections (det.txt),
# which is the MOT15 "public detections" protocol those papers' trackers were compared under.
# ACF scores: below 10 ignored, 10-50 only extend tracks (chosen on frames 1-397 like the rest)
PUBLIC_DET_MIN_SCORE = 10.0
PUBLIC_DET_HIGH_SCORE = 50.0
# issue 16: live (online or fixed-lag <= 0.5 s) MOTA >= 85 and IDF1 >= 80 at >= 10 fps
GOALS = {"MOTA": 85.0, "IDF1": 80.0, "fps": 10.0}
VIDEO_FPS = 7.0
TRAIN = (1, 397)
TEST = (398, 795)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--configs", nargs="*", default=["sort+flip2+lag", "sort+flip2", "sort+flip",
                                                    "deepsort+flip", "sort"],
                   help="runs: TRACKER, TRACKER+flip (detector test-time flip on every tile) or "
                        "TRACKER+flipN (flip on at most N unsure tiles; sort+flip2 is the station's "
                        "live default), each optionally +lag (the tracker of the fixed-lag output, "
                        "gcs.perception.FIXED_LAG_TRACKER); default sort+flip2+lag sort+flip2 "
                        "sort+flip deepsort+flip sort")
    p.add_argument("--pose", default="lightning", choices=["lightning", "thunder", "none"])
    p.add_argument("--max-frames", type=int, default=None, help="only the first N frames (smoke run)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--min-height", type=float, default=40.0, metavar="PX",
                   help="drop detections shorter than this (default 40: PETS's annotated people are "
                        ">= 50 px; smaller boxes are mostly real but unannotated people on the far "
                        "lawn, which count as false positives)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="keep the MOT files and a JSON of the results here (default artifacts/bench-tracking)")


def _parse_config(text: str) -> tuple[str, bool, int]:
    """TRACKER, TRACKER+flip (every tile mirrored) or TRACKER+flipN (selective flip: at most N
    tiles mirrored, DetectorConfig.flip_views) -> (tracker, flip, flip_views)."""
    from gcs.commands.track import TRACKER_NAMES

    name, _, opt = text.partition("+")
    k = opt[4:]
    if name not in TRACKER_NAMES or not (opt == "" or (opt.startswith("flip") and (k == "" or (
            k.isdigit() and int(k) > 0)))):
        raise ValueError(f"--configs: {text!r} is not TRACKER, TRACKER+flip or TRACKER+flipN "
                         f"(trackers: {', '.join(TRACKER_NAMES)})")
    return name, opt != "", int(k or 0)


def _detector_label(flip: bool, flip_views: int, empty_view_stride: int = 1) -> str:
    reuse = f", empty tiles re-checked every {empty_view_stride} frames" if empty_view_stride > 1 else ""
    if not flip:
        return f"SSDLite 3x2 tiles{reuse}"
    if flip_views:
        return f"SSDLite 3x2 tiles + flip of <= {flip_views} unsure tiles (WBF){reuse}"
    return f"SSDLite 3x2 tiles + flip (WBF){reuse}"


def _run_one(tracker: str, flip: bool, flip_views: int, args: argparse.Namespace, video: Path, out: Path,
             out_offline: Path, out_lag: Path, lag_tracker: bool = False) -> dict:
    import dataclasses

    from drivers.video import open_source
    from fusion.fixed_lag import FixedLagOutput
    from fusion.tracklets import TrackRecorder, mot_rows, postprocess
    from gcs.config import load_config
    from gcs.perception import (FIXED_LAG, FIXED_LAG_TRACKER, Perception, PerceptionConfig, mot_lines,
                                track_video)

    cfg = PerceptionConfig.from_settings(getattr(args, "cfg", None) or load_config())
    det = dataclasses.replace(cfg.detector, min_height_px=args.min_height, flip=flip,
                              flip_views=flip_views)
    cfg = dataclasses.replace(cfg, tracker=tracker, pose=None if args.pose == "none" else args.pose,
                              threads=args.threads, detector=det)
    if lag_tracker:
        cfg = dataclasses.replace(cfg, tracker_params={**cfg.tracker_params, **FIXED_LAG_TRACKER})
    src = open_source(video)
    n = 0
    rec = TrackRecorder()
    lagged = FixedLagOutput(FIXED_LAG)

    def observe(fr, snaps):
        rec.observe(fr.seq, perception.tracker, fr.image)
        for g, ss in lagged.observe(fr.seq, perception.tracker, snaps):
            f_lag.write("".join(line + "\n" for line in mot_lines(g, ss)))

    with Perception(cfg) as perception, open(out, "w") as f, open(out_lag, "w") as f_lag:
        t0, t_cpu0 = time.perf_counter(), time.process_time()
        for frame_no, snaps in track_video(src.frames(), perception, max_frames=args.max_frames,
                                           on_tracked=observe):
            n += 1
            f.write("".join(line + "\n" for line in mot_lines(frame_no, snaps)))
        wall, cpu = time.perf_counter() - t0, time.process_time() - t_cpu0
        for g, ss in lagged.flush():
            f_lag.write("".join(line + "\n" for line in mot_lines(g, ss)))
    src.close()
    out_offline.write_text("".join(r + "\n" for r in mot_rows(postprocess(rec.tracklets()))))
    return {"frames": n, "wall_s": wall, "fps": n / wall, "cpu_s": cpu,
            "load_avg": os.getloadavg()[0], "empty_view_stride": det.empty_view_stride,
            "runs_per_frame": perception.view_runs / max(n, 1)}


def _public_reference(video: Path, out: Path) -> None:
    """SORT on MOTChallenge's public ACF detections (no detector, no pose)."""
    from drivers.video import open_source
    from drivers.datasets import PETS_DET
    from gcs.perception import (Perception, PerceptionConfig, load_mot_detections, mot_lines,
                                track_video)

    dets = load_mot_detections(PETS_DET, min_score=PUBLIC_DET_MIN_SCORE)
    src = open_source(video)
    with Perception(PerceptionConfig(tracker="sort", pose=None,
                                     tracker_params={"high_score": PUBLIC_DET_HIGH_SCORE})) as perception, \
            open(out, "w") as f:
        for frame_no, snaps in track_video(src.frames(), perception, detections=dets):
            f.write("".join(line + "\n" for line in mot_lines(frame_no, snaps)))
    src.close()


def run(args: argparse.Namespace) -> int:
    from drivers.datasets import PETS_GT, vtest_avi
    from gcs.lab.evals.track import evaluate

    try:
        configs = [(*_parse_config(c.removesuffix("+lag")), c.endswith("+lag")) for c in args.configs]
    except ValueError as e:
        print(f"gcs bench tracking: {e}")
        return 2
    video = vtest_avi()
    out_dir = Path(args.out or "artifacts/bench-tracking")
    out_dir.mkdir(parents=True, exist_ok=True)
    print(f"PETS09-S2L1 768x576, {os.cpu_count()} CPU cores, load average "
          f"{os.getloadavg()[0]:.1f} at start; pose={args.pose}, min box height {args.min_height} px", flush=True)
    rows = []
    for tracker, flip, flip_views, lag_tracker in configs:
        tag = f"{tracker}{'+flip' if flip else ''}{flip_views or ''}{'+lag' if lag_tracker else ''}"
        mot, mot_off, mot_lag = (out_dir / f"{tag}{s}.txt" for s in ("", "-offline", "-fixed-lag"))
        speed = _run_one(tracker, flip, flip_views, args, video, mot, mot_off, mot_lag, lag_tracker)
        last = speed["frames"]
        for output, path in (("online", mot), ("fixed-lag", mot_lag), ("offline", mot_off)):
            whole = evaluate(PETS_GT, path, (1, last))
            halves = {}
            if last >= TEST[1]:
                halves = {"train": evaluate(PETS_GT, path, TRAIN), "test": evaluate(PETS_GT, path, TEST)}
            rows.append({"tracker": tracker + ("+lag" if lag_tracker else ""), "flip": flip,
                         "flip_views": flip_views, "output": output, **speed, "all": whole,
                         **halves})
        print(f"{tag}: {speed['frames']} frames in {speed['wall_s']:.1f} s "
              f"({speed['fps']:.1f} fps, cpu {speed['cpu_s']:.0f} s, "
              f"{speed['runs_per_frame']:.2f} detector runs per frame, load average "
              f"{speed['load_avg']:.1f} at the end)", flush=True)

    print("\n| tracker | detector | output | frames | MOTA | IDF1 | HOTA | IDsw "
          "| MOTA/IDF1 1-397 (tuned) | MOTA/IDF1 398-795 (held out) | fps | x real time | cpu fps |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        a = r["all"]
        tr = f"{r['train']['MOTA']:.1f} / {r['train']['IDF1']:.1f}" if "train" in r else "-"
        te = f"{r['test']['MOTA']:.1f} / {r['test']['IDF1']:.1f}" if "test" in r else "-"
        detector = _detector_label(r["flip"], r["flip_views"], r["empty_view_stride"])
        print(f"| {r['tracker']} + MoveNet-{args.pose} (ours) | {detector} | {r['output']} "
              f"| {r['frames']} | {a['MOTA']:.1f} | {a['IDF1']:.1f} | {a['HOTA']:.1f} | {a['IDSW']} "
              f"| {tr} | {te} | {r['fps']:.1f} | {r['fps'] / VIDEO_FPS:.2f} "
              f"| {2 * r['frames'] / r['cpu_s']:.1f} |")
    if not args.max_frames:
        ref = out_dir / "sort-public-acf.txt"
        _public_reference(video, ref)
        a, tr, te = (evaluate(PETS_GT, ref, fr) for fr in (None, TRAIN, TEST))
        print(f"| SORT (ours) on MOT15 public ACF detections | ACF "
              f"(MOTChallenge det.txt) | online | 795 | {a['MOTA']:.1f} | {a['IDF1']:.1f} | {a['HOTA']:.1f} "
              f"| {a['IDSW']} | {tr['MOTA']:.1f} / {tr['IDF1']:.1f} | {te['MOTA']:.1f} / {te['IDF1']:.1f} "
              "| - | - | - |")
        rows.append({"tracker": "sort-public-acf", "output": "online", "all": a, "train": tr,
                     "test": te})
    print("published per-sequence SORT/DeepSORT figures for PETS09-S2L1: none found in the sources "
          "reachable here (the papers give MOT15/MOT16 test aggregates); the ACF row is the reference")
    print(f"\ngoals: MOTA >= {GOALS['MOTA']:.0f}, IDF1 >= {GOALS['IDF1']:.0f}, >= {GOALS['fps']:.0f} fps "
          "with pose on 2 cores")
    for r in rows:
        if "fps" not in r:  # the reference row has no speed of ours
            continue
        a = r["all"]
        met = [f"MOTA {'met' if a['MOTA'] >= GOALS['MOTA'] else 'missed'}",
               f"IDF1 {'met' if a['IDF1'] >= GOALS['IDF1'] else 'missed'}",
               f"wall fps {'met' if r['fps'] >= GOALS['fps'] else 'missed'}",
               f"cpu fps {'met' if 2 * r['frames'] / r['cpu_s'] >= GOALS['fps'] else 'missed'}"]
        print(f"  {r['tracker']}{'+flip' if r['flip'] else ''}{r['flip_views'] or ''} {r['output']}: {', '.join(met)}; recall {a['recall']:.1f} precision "
              f"{a['precision']:.1f} FP {a['FP']} FN {a['FN']}")
    (out_dir / "results.json").write_text(json.dumps(rows, indent=1))
    return 0
