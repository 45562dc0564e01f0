"""The station's tracker re-run on a recorded simulated mission's detections, scored by its truth.

`gcs eval mission-tracks MISSION_DIR [--params JSON]...` reads what the live detector found in each
processed frame (the "detections" the mission recorded), the frames themselves (for the colour
descriptors the tracker compares) and the world's truth (people's boxes per frame), runs SORT with
the station's `TRACKER_DEFAULTS` under each `--params` override, and reports per setting: track ids
per person, why each id ended (gcs/stages/sim_truth.TruthScore, as `gcs bench demo` does), purity
(the share of a track's matched frames that were its own person's) and recall (visible person-frames
covered by a track seen in that frame). The detector and the frame rate are the recorded run's, so
tracker settings compare on the same input: a record of `gcs demo --record DIR` at one load is data
to tune on, another run (another world, another load) data to check on.
"""
from __future__ import annotations

import argparse
import json
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", metavar="MISSION_DIR", help="a recorded mission with truth (gcs demo --record)")
    p.add_argument("--params", action="append", default=None, metavar="JSON",
                   help='tracker settings over the station\'s, e.g. \'{"match_max_app": 0}\' (repeatable; '
                        "default: the station's own)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def load(mission_dir: str):
    """(processed frame seqs, detections per seq with colour descriptors, truth messages per seq)."""
    from fusion.tracklets import colour_descriptor
    from fusion.types import Detection
    from gcs.recording.replay import Mission

    with Mission.open(mission_dir, read_only=True) as m:
        con = m.con
        dets: dict[int, list[Detection]] = {}
        for seq, *b, score in con.execute("SELECT frame_seq, x1, y1, x2, y2, score FROM detections"):
            dets.setdefault(int(seq), []).append(Detection(tuple(float(v) for v in b), float(score)))
        seqs = sorted({int(r[0]) for r in con.execute("SELECT DISTINCT frame_seq FROM tracks")} | set(dets))
        truth: dict[int, dict] = {}
        for seq, t, pid, wid, *b, vis in con.execute(
                "SELECT frame_seq, t_capture_s, person_id, watch_id, x1, y1, x2, y2, visible FROM truth_people"):
            msg = truth.setdefault(int(seq), {"seq": int(seq), "t_capture_s": float(t), "people": []})
            msg["people"].append({"person_id": pid, "watch_id": wid,
                                  "box_xyxy": None if b[0] is None else [float(v) for v in b],
                                  "visible_fraction": 1.0 if vis is None else float(vis)})
        if not truth:
            raise ValueError(f"{mission_dir}: the mission has no truth (record a simulated run: gcs demo --record)")
        if not dets:
            raise ValueError(f"{mission_dir}: the mission recorded no detections (real perception off?)")
        for seq, ds in dets.items():
            frame = m.frame_by_seq(seq)
            if frame is not None:
                dets[seq] = [Detection(d.box_xyxy, d.score, embedding=colour_descriptor(frame.image, d.box_xyxy))
                             for d in ds]
    return seqs, dets, truth


def score(seqs, dets, truth, params: dict) -> dict:
    from collections import Counter

    from fusion.trackers import make_tracker
    from gcs.perception import TRACKER_DEFAULTS
    from gcs.stages.sim_truth import MIN_VISIBLE, TruthScore, match_tracks

    tracker = make_tracker("sort", **{**TRACKER_DEFAULTS, **params})
    s = TruthScore()
    visible = covered = 0
    owner: dict[str, Counter] = {}
    for seq in seqs:
        msg = truth.get(seq)
        snaps = tracker.update(dets.get(seq, []))
        if msg is None:
            continue
        s.add_truth(msg, msg["t_capture_s"])
        s.add_tracks(seq, snaps)
        people = [p for p in msg["people"] if p["box_xyxy"] is not None and p["visible_fraction"] >= MIN_VISIBLE]
        visible += len(people)
        for tid, p in match_tracks(snaps, people).items():
            covered += 1
            owner.setdefault(tid, Counter())[p["person_id"]] += 1
    out = s.summary()
    own = sum(c.most_common(1)[0][1] for c in owner.values())
    return {"params": params, "ids_per_person": out["ids_per_person"], "ends": out["ends"],
            "tracks": len(owner), "purity": round(own / max(covered, 1), 3),
            "recall": round(covered / max(visible, 1), 3), "frames": len(seqs), "lives": s.track_lives()}


def run(args: argparse.Namespace) -> int:
    from gcs.recording.recorder import RecorderError

    try:
        specs = [json.loads(p) for p in (args.params or ["{}"])]
        if not all(isinstance(p, dict) for p in specs):
            raise ValueError("--params takes a JSON object, e.g. '{\"match_max_app\": 0}'")
        seqs, dets, truth = load(args.mission)
        results = [score(seqs, dets, truth, p) for p in specs]
    except (ValueError, TypeError, RecorderError) as e:  # bad JSON, an unknown tracker setting, no
        print(f"gcs eval mission-tracks: {e}", file=sys.stderr)  # mission, a mission without truth
        return 2
    if args.json:
        print(json.dumps({"mission": args.mission, "runs": results}))
        return 0
    print(f"gcs eval mission-tracks: {args.mission}, {results[0]['frames']} processed frames")
    for r in results:
        ids = " ".join(f"{p} {n}" for p, n in r["ids_per_person"].items()) or "-"
        ends = ", ".join(f"{k} {n}" for k, n in sorted(r["ends"].items())) or "-"
        print(f"{json.dumps(r['params']) or '{}'}: tracks {r['tracks']}, ids per person {ids}; ended: {ends}; "
              f"purity {r['purity']:.1%}, recall {r['recall']:.1%}")
    return 0
