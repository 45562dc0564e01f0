"""The real person detector on the simulator's rendered frames: recall and precision per scenario.

Renders frames of each scenario, runs fusion.detect.PersonDetector (SSDLite, tiled) and matches its
boxes to the truth boxes of people who are at least half visible, not cut by the border and at least
--min-px tall (IoU > 0.4). Says how far the rendered world is from footage the CNN stack can use, and
which camera angles and sizes it fails on.
"""
from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", action="append", default=None,
                   help="scenario (repeatable; default: demo, paper-case1, paper-case3, crowd)")
    p.add_argument("--frames", type=int, default=8, help="frames per scenario, spread over its first minute")
    p.add_argument("--tiles", default="3x2", help="detector tiles, COLSxROWS (default 3x2, the station's)")
    p.add_argument("--min-px", type=float, default=40.0, help="smallest person counted, px tall")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World
    from fusion.detect import DetectorConfig, PersonDetector, iou_matrix

    try:
        cols, rows = (int(x) for x in args.tiles.lower().split("x"))
    except ValueError:
        print(f"--tiles must be COLSxROWS, e.g. 4x3, got {args.tiles!r}")
        return 2
    det = PersonDetector(config=DetectorConfig(tiles=(cols, rows)))
    out = {}
    for name in args.scenario or ["demo", "paper-case1", "paper-case3", "crowd"]:
        world = World(load_scenario(name))
        hit = total = false = found = 0
        for t in np.linspace(3.0, min(60.0, world.duration_s - 1), args.frames):
            img, truth = world.render(t_s=float(t))
            gt = [p.box_xyxy for p in truth.people if p.visible_fraction >= 0.5 and not p.truncated
                  and p.box_xyxy[3] - p.box_xyxy[1] >= args.min_px]
            allgt = [p.box_xyxy for p in truth.people]
            boxes = [d.box_xyxy for d in det.detect(img)]
            total += len(gt)
            found += len(boxes)
            if gt and boxes:
                hit += int((iou_matrix(np.array(gt), np.array(boxes)).max(1) > 0.4).sum())
            if boxes:
                m = iou_matrix(np.array(boxes), np.array(allgt)).max(1) if allgt else np.zeros(len(boxes))
                false += int((m <= 0.4).sum())
        out[name] = {"people": total, "found": hit, "recall": round(hit / total, 3) if total else None,
                     "detections": found, "false": false,
                     "precision": round(1 - false / found, 3) if found else None}
    if args.json:
        print(json.dumps({"tiles": [cols, rows], "min_px": args.min_px, "results": out}))
    else:
        print(f"SSDLite ({cols}x{rows} tiles) on rendered frames, people >= {args.min_px:g} px, half visible")
        for name, r in out.items():
            rec = "n/a" if r["recall"] is None else f"{100 * r['recall']:.0f} %"
            pre = "n/a" if r["precision"] is None else f"{100 * r['precision']:.0f} %"
            print(f"  {name:12s} recall {r['found']:3d}/{r['people']:<3d} ({rec:>5s})  precision {pre:>5s} "
                  f"({r['false']} false of {r['detections']})")
    return 0
