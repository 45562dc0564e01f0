"""Tracking metrics of a MOTChallenge file against ground truth: MOTA, IDF1, ID switches, HOTA.

`gcs eval track --gt GT.txt TRACKS.txt`. The metrics are TrackEval's (CLEAR, Identity, HOTA classes,
the MOTChallenge benchmark's own code), fed the way its MOTChallenge loader feeds them: ground-truth
rows whose column 7 is 0 are "ignore" regions — a tracker box matched to one (IoU >= 0.5) is removed
before scoring, and the ignored box itself is neither a miss nor a match.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("tracks", metavar="TRACKS.txt", help="MOTChallenge tracker output")
    p.add_argument("--gt", required=True, metavar="GT.txt", help="MOTChallenge ground truth")
    p.add_argument("--frames", default=None, metavar="A-B", help="score only frames A..B (inclusive)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")


def load_mot(path: str | Path) -> np.ndarray:
    """Rows (frame, id, left, top, width, height, conf/flag, ...) as float (n, >=7)."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"MOT file not found: {p}")
    rows = []
    for i, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.replace(" ", "").split(",")
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise ValueError(f"{p}:{i}: not a MOTChallenge row: {line[:80]!r}") from None
        if len(vals) < 6:
            raise ValueError(f"{p}:{i}: a MOTChallenge row needs at least 6 columns, got {len(vals)}")
        rows.append((vals + [1.0] * 7)[:7])
    return np.array(rows, float).reshape(-1, 7)


def _ious(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of xywh boxes."""
    from fusion.detect import iou_matrix, xywh_to_xyxy

    return iou_matrix(xywh_to_xyxy(a), xywh_to_xyxy(b))


def sequence_data(gt: np.ndarray, ts: np.ndarray, frames: tuple[int, int] | None = None) -> dict:
    """TrackEval's per-sequence input, with MOTChallenge's ignore-region handling."""
    from scipy.optimize import linear_sum_assignment

    lo = int(min(gt[:, 0].min() if len(gt) else 1, ts[:, 0].min() if len(ts) else 1))
    hi = int(max(gt[:, 0].max() if len(gt) else 1, ts[:, 0].max() if len(ts) else 1))
    if frames:
        lo, hi = frames
    gt_map: dict[int, int] = {}
    ts_map: dict[int, int] = {}
    data: dict = {"gt_ids": [], "tracker_ids": [], "similarity_scores": []}
    n_gt = n_ts = 0
    for f in range(lo, hi + 1):
        g = gt[gt[:, 0] == f]
        t = ts[ts[:, 0] == f]
        keep_g = g[:, 6] != 0
        ign = g[~keep_g]
        g = g[keep_g]
        if len(ign) and len(t):
            sim = _ious(t[:, 2:6], ign[:, 2:6])
            r, c = linear_sum_assignment(-sim)
            drop = r[sim[r, c] >= 0.5 - np.finfo(float).eps]
            t = np.delete(t, drop, axis=0)
        gids = np.array([gt_map.setdefault(int(i), len(gt_map)) for i in g[:, 1]], int)
        tids = np.array([ts_map.setdefault(int(i), len(ts_map)) for i in t[:, 1]], int)
        data["gt_ids"].append(gids)
        data["tracker_ids"].append(tids)
        data["similarity_scores"].append(_ious(g[:, 2:6], t[:, 2:6]) if len(g) and len(t)
                                         else np.zeros((len(g), len(t))))
        n_gt += len(g)
        n_ts += len(t)
    data.update(num_timesteps=hi - lo + 1, num_gt_ids=len(gt_map), num_tracker_ids=len(ts_map),
                num_gt_dets=n_gt, num_tracker_dets=n_ts, seq="seq")
    return data


def evaluate(gt_path: str | Path, tracks_path: str | Path, frames: tuple[int, int] | None = None
             ) -> dict[str, float]:
    """MOTA, MOTP, IDF1, IDSW, HOTA (percent where a ratio), plus counts."""
    from gcs.lab.evals import _trackeval as trackeval

    data = sequence_data(load_mot(gt_path), load_mot(tracks_path), frames)
    clear = trackeval.metrics.CLEAR({"PRINT_CONFIG": False}).eval_sequence(data)
    ident = trackeval.metrics.Identity({"PRINT_CONFIG": False}).eval_sequence(data)
    hota = trackeval.metrics.HOTA({"PRINT_CONFIG": False}).eval_sequence(data)
    return {
        "MOTA": 100 * float(clear["MOTA"]), "MOTP": 100 * float(clear["MOTP"]),
        "IDF1": 100 * float(ident["IDF1"]), "IDSW": int(clear["IDSW"]),
        "HOTA": 100 * float(np.mean(hota["HOTA"])), "DetA": 100 * float(np.mean(hota["DetA"])),
        "AssA": 100 * float(np.mean(hota["AssA"])),
        "recall": 100 * float(clear["CLR_Re"]), "precision": 100 * float(clear["CLR_Pr"]),
        "FP": int(clear["CLR_FP"]), "FN": int(clear["CLR_FN"]), "MT": int(clear["MT"]),
        "ML": int(clear["ML"]), "Frag": int(clear["Frag"]),
        "gt_ids": data["num_gt_ids"], "tracker_ids": data["num_tracker_ids"],
    }


def parse_frames(text: str | None) -> tuple[int, int] | None:
    if not text:
        return None
    try:
        a, b = (int(v) for v in text.split("-"))
    except ValueError:
        raise ValueError(f"--frames expects A-B, got {text!r}") from None
    if a < 1 or b < a:
        raise ValueError(f"--frames needs 1 <= A <= B, got {text!r}")
    return a, b


def run(args: argparse.Namespace) -> int:
    try:
        m = evaluate(args.gt, args.tracks, parse_frames(args.frames))
    except ValueError as e:
        print(f"gcs eval track: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(m))
        return 0
    print(f"MOTA {m['MOTA']:.1f}  IDF1 {m['IDF1']:.1f}  HOTA {m['HOTA']:.1f}  IDsw {m['IDSW']}  "
          f"recall {m['recall']:.1f}  precision {m['precision']:.1f}  FP {m['FP']}  FN {m['FN']}  "
          f"MT {m['MT']}  ML {m['ML']}  (ids: gt {m['gt_ids']}, tracker {m['tracker_ids']})")
    return 0
