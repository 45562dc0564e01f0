"""`gcs track VIDEO -o TRACKS.txt [--tracker sort|deepsort]`: MOTChallenge tracks from a video.

The whole perception stack as the station runs it (tiled SSDLite detector, tracker, MoveNet pose
unless --pose none). Output rows: frame (from 1), id, left, top, width, height, conf, -1, -1, -1.
By default (ARCHITECTURE.md's contract) the file holds exactly what the station's causal live path
reports, with the station's detector settings (test-time flip of the unsure tiles). `--offline`
adds what only a whole file allows: the post-processing of fusion/tracklets.py (tracklet
stitching, interpolation of short gaps). `--lag N` is causal with N frames of delay
(fusion/fixed_lag.py). `--flip-views 0` mirrors every tile.
"""
from __future__ import annotations

import argparse
import sys
import time


# The names of fusion.trackers.TRACKERS, spelled out so `gcs --help` need not import scipy
# (a test keeps the two in step).
TRACKER_NAMES = ("deepsort", "sort")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", metavar="VIDEO", help="a video file (any format FFmpeg reads) or stream URL")
    p.add_argument("-o", "--output", required=True, metavar="TRACKS.txt", help="MOTChallenge output file")
    p.add_argument("--tracker", default=None, choices=TRACKER_NAMES,
                   help="tracker (default: the tracker.name setting, sort)")
    p.add_argument("--pose", default="lightning", choices=["lightning", "thunder", "none"],
                   help="MoveNet variant run on every reported track (default lightning)")
    p.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N frames")
    p.add_argument("--threads", type=int, default=2, help="worker threads (default 2 = both cores)")
    p.add_argument("--score", type=float, default=None, help="detector score threshold")
    p.add_argument("--tiles", default=None, metavar="CxR", help="detector tile grid, e.g. 3x2")
    p.add_argument("--flip", action=argparse.BooleanOptionalAction, default=None,
                   help="detector test-time flip, mirrored passes fused by WBF (default: the "
                        "perception.detector.flip setting, on)")
    p.add_argument("--flip-views", type=int, default=None, metavar="N",
                   help="with --flip: mirror at most N tiles per frame, those with the most boxes "
                        "scoring below 0.6; 0 = every tile (default: the station's "
                        "perception.detector.flip_views, 2)")
    p.add_argument("--offline", action="store_true",
                   help="not causal: after the station's path, stitch tracklets and interpolate "
                        "gaps over the whole file (higher MOTA on PETS09; not what the station "
                        "reports live)")
    p.add_argument("--lag", type=int, default=None, metavar="N",
                   help="fixed-lag output: write each frame N frames late (3 = 0.43 s at 7 fps), "
                        "with the frames before a track's confirmation and the gaps that closed "
                        "within the lag (causal, fusion/fixed_lag.py; default: off, the live path)")
    p.add_argument("--online", action="store_true", help=argparse.SUPPRESS)  # the default; kept
    p.add_argument("--no-stitch", action="store_true", help="offline: interpolate gaps only")
    p.add_argument("--max-gap", type=int, default=10, metavar="N",
                   help="offline: fill gaps of up to N frames inside a track (default 10)")
    p.add_argument("--detections", default=None, metavar="DET.txt",
                   help="use these MOTChallenge detections instead of the detector (public-detection "
                        "protocol); --score then filters on their column 7")


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from drivers.video import VideoError, open_source
    from fusion.models import ModelError
    from gcs.progress import bar
    from gcs.perception import (FIXED_LAG, Perception, PerceptionConfig, load_mot_detections,
                                mot_lines, track_video, track_video_fixed_lag, track_video_offline,
                                fixed_lag_tracker)

    cfg = PerceptionConfig.from_settings(args.cfg)
    det = cfg.detector
    if args.score is not None:
        det = dataclasses.replace(det, score_threshold=args.score)
    if args.tiles:
        try:
            c, r = (int(v) for v in args.tiles.lower().split("x"))
        except ValueError:
            print(f"gcs track: --tiles expects CxR like 3x2, got {args.tiles!r}", file=sys.stderr)
            return 2
        det = dataclasses.replace(det, tiles=(c, r), square_tiles=False)
    if args.max_gap < 0:
        print(f"gcs track: --max-gap must be >= 0, got {args.max_gap}", file=sys.stderr)
        return 2
    if args.flip_views is not None and args.flip_views < 0:
        print(f"gcs track: --flip-views must be >= 0, got {args.flip_views}", file=sys.stderr)
        return 2
    if args.lag is not None and args.lag < 0:
        print(f"gcs track: --lag must be >= 0 frames, got {args.lag}", file=sys.stderr)
        return 2
    if args.lag is not None and args.offline:
        print("gcs track: --lag and --offline exclude each other", file=sys.stderr)
        return 2
    if args.offline and args.online:
        print("gcs track: --offline and --online exclude each other", file=sys.stderr)
        return 2
    flip_views = args.flip_views if args.flip_views is not None else det.flip_views
    det = dataclasses.replace(det, flip=det.flip if args.flip is None else args.flip,
                              flip_views=flip_views)
    cfg = dataclasses.replace(cfg, tracker=args.tracker or cfg.tracker, detector=det,
                              pose=None if args.pose == "none" else args.pose, threads=args.threads)
    if args.lag is not None:
        cfg = dataclasses.replace(cfg, tracker_params={**cfg.tracker_params, **fixed_lag_tracker(args.lag)})
    try:
        public = None
        if args.detections:
            public = load_mot_detections(args.detections,
                                         min_score=args.score if args.score is not None else -1e9)
        source = open_source(args.video)
        perception = Perception(cfg)
    except (VideoError, ModelError, ValueError) as e:
        print(f"gcs track: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    n = 0
    ids: set[str] = set()
    total = getattr(source, "frame_count", 0) or None
    if total and args.max_frames:
        total = min(total, args.max_frames)
    try:
        with open(args.output, "w") as out, perception, bar(f"tracking {source.name}", total) as advance:
            if not args.offline:
                frames = track_video(source.frames(), perception, max_frames=args.max_frames,
                                     detections=public) if args.lag is None else \
                    track_video_fixed_lag(source.frames(), perception, max_frames=args.max_frames,
                                          detections=public,
                                          lag=dataclasses.replace(FIXED_LAG, lag=args.lag))
                for frame_no, snaps in frames:
                    n += 1
                    advance()
                    ids.update(s.track_id for s in snaps)
                    for line in mot_lines(frame_no, snaps):
                        out.write(line + "\n")
            else:
                def seen(_frame_no, _snaps):
                    nonlocal n
                    n += 1
                    advance()

                rows = track_video_offline(source.frames(), perception, max_frames=args.max_frames,
                                           detections=public, stitch=not args.no_stitch,
                                           max_gap=args.max_gap, on_frame=seen)
                ids.update(r.split(",", 2)[1] for r in rows)
                out.write("".join(r + "\n" for r in rows))
    except VideoError as e:
        print(f"gcs track: {e}", file=sys.stderr)
        return 2
    finally:
        source.close()
    dt = time.perf_counter() - t0
    print(f"{n} frames, {len(ids)} track ids, {n / max(dt, 1e-9):.1f} frames/s in {dt:.0f} s, "
          f"{source.stats.corrupt} corrupt frames skipped -> {args.output}")
    return 0
