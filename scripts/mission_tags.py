"""Re-fuse recorded simulated missions and score every tag against the world's truth.

    python scripts/mission_tags.py DIR [DIR ...] [--method aerotag] [--watch-model ONNX]
        [--options JSON] [--live]

Each DIR is what `gcs demo --record DIR` wrote (a mission folder, or a folder holding one). The mission
is copied (video left out) and re-run with `gcs.recording.replay.rerun_fusion` (the live settings, the
method, optionally the watch postures re-classified from the recorded IMU by another watch model), so
the recording itself is never changed. `--live` scores the tags the station published instead.

Scoring: a tag's track is matched to a person in the processed frame nearest the tag (within 0.6 s) by
box IoU >= 0.3 with a person at least 30 % visible; tags of tracks matched to nobody are left out.
Printed per mission: video observations right (a tagged tag with the person's watch, or no tag for a
person without one; tentative counts as no tag, as on the pilot's page it is a question), tagged tags
correct of all tagged, tentative tags naming the right watch, the watchless people's observations
given a watch (tagged), each person's first correct tag in seconds after they were first in view, and
the first time their right name was on the page at all (tagged, or tentative with its "?"), and the
reliability of the published confidence: per confidence bin, [right, shown] of the tags that showed a watch.
"""
from __future__ import annotations

import argparse
import collections
import json
import shutil
import sqlite3
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fusion.detect import box_iou  # noqa: E402 (after the path)

MIN_IOU = 0.3
MIN_VISIBLE = 0.3
NEAREST_S = 0.6
# confidence bins of the reliability table: the shown watch's tags by the confidence published
CONFIDENCE_BINS = (0.0, 0.2, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)


def mission_folder(path: Path) -> Path:
    if (path / "mission.db").is_file():
        return path
    found = sorted(p.parent for p in path.glob("*/mission.db"))
    if len(found) != 1:
        raise SystemExit(f"{path}: expected one mission folder (with mission.db), found {len(found)}")
    return found[0]


def truth_of_tracks(con: sqlite3.Connection):
    """(track -> (times, person or None per processed frame), person -> watch, person -> first seen)."""
    people = collections.defaultdict(list)
    for seq, pid, w, *box in con.execute(
            "SELECT frame_seq, person_id, watch_id, x1, y1, x2, y2 FROM truth_people WHERE visible >= ?", (MIN_VISIBLE,)):
        people[seq].append((pid, w, box))
    rows = collections.defaultdict(list)
    watch_of: dict[str, str | None] = {}
    for t, seq, tid, *box in con.execute("SELECT t_s, frame_seq, track_id, x1, y1, x2, y2 FROM tracks ORDER BY t_s"):
        best = max(((box_iou(box, pb), pid, w) for pid, w, pb in people.get(seq, [])), default=None)
        if best is not None and best[0] >= MIN_IOU:
            rows[tid].append((t, best[1]))
            watch_of[best[1]] = best[2]
        else:
            rows[tid].append((t, None))
    tracks = {tid: (np.array([r[0] for r in v]), [r[1] for r in v]) for tid, v in rows.items()}
    first = dict((pid, t) for t, pid in con.execute(
        "SELECT min(t_s), person_id FROM truth_people WHERE visible >= ? GROUP BY person_id", (MIN_VISIBLE,)))
    return tracks, watch_of, first


def score(con: sqlite3.Connection, label: str) -> dict:
    tracks, watch_of, first_seen = truth_of_tracks(con)
    n = right = tagged = tagged_ok = tentative = tentative_ok = bare = bare_given = 0
    first: dict[str, float] = {}
    named: dict[str, float] = {}  # first time the right name is on the page, tagged or with "?"
    shown = collections.Counter()
    shown_ok = collections.Counter()
    for t, tid, w, state, conf in con.execute(
            "SELECT g.t_s, g.track_id, g.watch_id, g.state, g.confidence FROM tags g JOIN tag_sets s "
            "ON s.id = g.set_id WHERE s.method = ? ORDER BY g.t_s", (label,)):
        if tid not in tracks:
            continue
        ts, who = tracks[tid]
        i = int(np.argmin(np.abs(ts - t)))
        person = who[i] if abs(ts[i] - t) <= NEAREST_S else None
        if person is None:
            continue
        want = watch_of[person]
        got = w if state == "tagged" else None
        if w is not None and conf is not None:
            b = min(int(np.searchsorted(CONFIDENCE_BINS, conf, side="right")) - 1, len(CONFIDENCE_BINS) - 2)
            shown[b] += 1
            shown_ok[b] += w == want
        if want is not None and w == want and state in ("tagged", "tentative") and person not in named:
            named[person] = round(t - first_seen[person], 1)
        n += 1
        right += got == want
        if state == "tentative":
            tentative += 1
            tentative_ok += w == want
        if want is None:
            bare += 1
            bare_given += got is not None
        if got is not None:
            tagged += 1
            tagged_ok += got == want
            if got == want and person not in first:
                first[person] = round(t - first_seen[person], 1)
    return {"observations": n, "right_pct": round(100 * right / max(n, 1), 1), "tagged_correct": tagged_ok,
            "tagged": tagged, "tentative_correct": tentative_ok, "tentative": tentative,
            "watchless_given_pct": round(100 * bare_given / max(bare, 1), 1),
            "first_correct_after_sight_s": dict(sorted(first.items())),
            "first_named_after_sight_s": dict(sorted(named.items())),
            "reliability": {f"{CONFIDENCE_BINS[b]:g}-{CONFIDENCE_BINS[b + 1]:g}": [shown_ok[b], shown[b]]
                            for b in sorted(shown)}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("missions", nargs="+", type=Path)
    p.add_argument("--method", default="aerotag")
    p.add_argument("--watch-model", default=None, help="re-classify the watch postures with this ONNX model first")
    p.add_argument("--options", default="{}", help="the method's options as JSON, e.g. '{\"heading_weight\": 0}'")
    p.add_argument("--live", action="store_true", help="score the tags the station published")
    args = p.parse_args(argv)
    from gcs.recording.replay import rerun_fusion

    options = json.loads(args.options)
    for path in args.missions:
        src = mission_folder(path)
        if args.live:
            with sqlite3.connect(f"file:{src / 'mission.db'}?mode=ro", uri=True) as con:
                print(json.dumps({"mission": str(path), "tags": "live", **score(con, "live")}))
            continue
        with tempfile.TemporaryDirectory() as tmp:
            dst = Path(tmp) / "m"
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.mp4", "video"))
            rerun_fusion(dst, args.method, watch_model=args.watch_model, name="rerun", **options)
            with sqlite3.connect(dst / "mission.db") as con:
                print(json.dumps({"mission": str(path), "method": args.method, "watch_model": args.watch_model,
                                  "options": options, **score(con, "rerun")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
