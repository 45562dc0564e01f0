"""SORT (Bewley et al. 2016): a Kalman filter per person and Hungarian matching on IoU.

`SortTracker.update(detections, ego_motion=None)` once per frame, in frame order:
  1. move every track by the camera's motion since the last frame (if given), then predict;
  2. match predicted boxes to detections by IoU (Hungarian), rejecting pairs below `iou_threshold`
     and (`match_max_app` > 0) pairs whose colour descriptors (`Detection.embedding`) differ by more
     than `match_max_app` from the mean of the track's last 10: where two people meet, their boxes
     overlap and IoU alone hands one's id to the other, while their clothes still tell them apart;
  2b. (ByteTrack's second round, when `high_score` > `min_score`) detections scoring below
     `high_score` take no part in step 2; they may only extend confirmed tracks left unmatched, at
     IoU >= `low_iou_threshold`, and never start a track — weak detections of a person already
     tracked (partly occluded, blurred) keep the track alive without adding false tracks;
  3. update matched tracks, age the others, start a tentative track for every unmatched detection
     — unless (`recover_max_app` > 0) it re-finds a lost confirmed track: within
     `recover_r0 + recover_r1 * frames_lost` box heights of where the track was last seen or is
     predicted, with a colour descriptor (`Detection.embedding`, fusion.tracklets.colour_descriptor)
     closer than `recover_max_app` to the mean of the track's last 10 — the online counterpart of
     the offline stitching (people the IoU gate loses at ~7 fps keep their id);
  3b. (`adopt_on_confirm`) a track confirmed in this frame that starts where a lost confirmed
     track's person would be (step 3's gates, on the new track's first box and the mean of its
     descriptors) is merged into the lost track, which keeps its id: the new id is never reported;
  3c. (`reid_max_app` > 0, with adoption) a track confirmed in this frame that no lost track
     explains may be a person who came back after their track was deleted (out of view, or missed
     by the detector for longer than `max_age`): the confirmed tracks deleted in the last
     `reid_max_frames` frames are kept as a gallery of (id, mean colour descriptor); the new track
     takes the id of the entry whose descriptor is closest to the mean of its own, when that is
     closer than `reid_max_app`, closer by `reid_margin` than any other entry (entries within
     `reid_same_app` of each other are one person: the newest of their ids) and than every track
     alive now (a colour someone in view also wears proves nothing). Its new id is never reported;
     the identity the station built for the old id carries on;
  4. report confirmed tracks that were seen in this frame (or at most `report_lost` frames ago, at
     their predicted box), with the Kalman estimate or (`report_box="detection"`) the matched
     detection's own box — optionally (`report_size` = N > 1) re-sized to the median width and
     height of the track's last N detection boxes about the detection's centre: a walker's box
     width jitters with the arm swing and stride while the person's size does not, and the jitter
     alone turns good detections into misses at IoU 0.5.
Each instance owns its ids, numbered from 1.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from fusion.detect import iou_matrix
from fusion.kalman import BoxKalman
from fusion.track import Track, TrackParams
from fusion.types import Detection, TrackSnapshot

INF_COST = 1e5


def linear_assignment(cost: np.ndarray, max_cost: float
                      ) -> tuple[list[tuple[int, int]], list[int], list[int]]:
    """Hungarian matching; pairs costing more than `max_cost` are left unmatched.

    Returns (matches as (row, col), unmatched rows, unmatched cols).
    """
    n, m = cost.shape
    if n == 0 or m == 0:
        return [], list(range(n)), list(range(m))
    c = np.where(np.isfinite(cost), cost, INF_COST)
    c = np.minimum(c, max_cost + 1e-5)
    rows, cols = linear_sum_assignment(c)
    matches = [(int(r), int(k)) for r, k in zip(rows, cols) if c[r, k] <= max_cost]
    mr = {r for r, _ in matches}
    mc = {k for _, k in matches}
    return matches, [r for r in range(n) if r not in mr], [k for k in range(m) if k not in mc]


@dataclass(frozen=True, slots=True)
class SortParams:
    iou_threshold: float = 0.3
    n_init: int = 3
    max_age: int = 30
    report_lost: int = 0  # also report confirmed tracks unseen for up to this many frames
    # the box a track seen this frame is reported with: "kalman" (the filter's updated estimate,
    # SORT's) or "detection" (the matched detection's own box, as the offline recorder keeps)
    report_box: str = "kalman"
    report_size: int = 0  # with "detection": > 1 = median size of the last N detection boxes
    min_score: float = 0.0  # detections below this are ignored
    high_score: float = 0.0  # detections below this only extend existing tracks (step 2b)
    low_iou_threshold: float = 0.5
    recover_max_app: float = 0.0  # > 0: re-find lost tracks by position + colour (step 3)
    recover_r0: float = 0.5
    recover_r1: float = 0.1
    match_max_app: float = 0.0  # > 0: colour gate on the IoU rounds (steps 2 and 2b)
    adopt_on_confirm: bool = False  # with recover_max_app > 0: step 3b
    reid_max_app: float = 0.0  # > 0 (with adopt_on_confirm): step 3c's gallery of deleted tracks
    reid_max_frames: int = 600
    reid_margin: float = 0.05
    reid_same_app: float = 0.05  # gallery entries this alike are one person (step 3c)


class SortTracker:
    name = "sort"

    def __init__(self, params: SortParams | None = None, *, id_prefix: str = "", **overrides) -> None:
        self.params = replace(params or self.default_params(), **overrides)
        if self.params.report_box not in ("kalman", "detection"):
            raise ValueError(f"report_box must be 'kalman' or 'detection', got {self.params.report_box!r}")
        if self.params.report_size < 0:
            raise ValueError(f"report_size must be >= 0 frames, got {self.params.report_size}")
        self.kf = BoxKalman()
        self.tracks: list[Track] = []
        self.frame_index = 0
        self.id_prefix = id_prefix
        self._next_id = 1
        self._gallery: list[tuple[int, np.ndarray, int]] = []  # (id, mean descriptor, last frame)

    @classmethod
    def default_params(cls) -> SortParams:
        return SortParams()

    @property
    def track_params(self) -> TrackParams:
        return TrackParams(n_init=self.params.n_init, max_age=self.params.max_age)

    # ------------------------------------------------------------------ the per-frame step
    def update(self, detections: Sequence[Detection], *, ego_motion: np.ndarray | None = None
               ) -> list[TrackSnapshot]:
        self.frame_index += 1
        p = self.params
        dets = [d for d in detections if d.score >= max(p.min_score, p.high_score)]
        weak = [d for d in detections if p.min_score <= d.score < p.high_score]
        for t in self.tracks:
            if ego_motion is not None:
                t.apply_ego_motion(ego_motion)
            t.predict(self.kf)
        matches, unmatched_tracks, unmatched_dets = self.associate(dets)
        tentative = {id(t) for t in self.tracks if not t.is_confirmed}
        for ti, di in matches:
            d = dets[di]
            self.tracks[ti].update(self.kf, np.array(d.box_xyxy), d.score, self.frame_index,
                                   d.embedding)
        if weak and unmatched_tracks:
            unmatched_tracks = self._extend_with_weak(unmatched_tracks, weak)
        for ti in unmatched_tracks:
            self.tracks[ti].mark_missed()
        if p.adopt_on_confirm:
            for t in [t for t in self.tracks if id(t) in tentative and t.is_confirmed]:
                self._adopt(t)
        for di in unmatched_dets:
            self._start(dets[di])
        if p.reid_max_app > 0:
            self._remember_deleted()
        self.tracks = [t for t in self.tracks if not t.is_deleted]
        return self.snapshots()

    def _remember_deleted(self) -> None:
        """Step 3c's gallery: confirmed tracks that died of age (not adopted ones), the oldest forgotten."""
        p = self.params
        for t in self.tracks:
            if t.is_deleted and t.hits >= p.n_init and t.time_since_update > p.max_age:
                m = t.appearance(last=None)
                if m is not None:
                    self._gallery.append((t.track_id, m, t.frame_index))
        self._gallery = [g for g in self._gallery if self.frame_index - g[2] <= p.reid_max_frames]

    def _reidentify(self, new: Track, emb: np.ndarray) -> bool:
        """Step 3c: give `new` the id of the deleted track its colours single out; True if it did.
        Entries that look alike (within `reid_same_app` of each other) are taken for one person, who
        gets the newest of their ids; any other entry, or a live track, within `reid_margin` of the
        best is a rival and nobody is chosen."""
        p = self.params
        first_frame = new.boxes[0][0]
        cands = sorted((1.0 - float(m @ emb), k) for k, (_, m, last) in enumerate(self._gallery)
                       if m.shape == emb.shape and last < first_frame)
        if not cands or cands[0][0] > p.reid_max_app:
            return False
        best, k = cands[0]
        mb = self._gallery[k][1]
        same = [j for d, j in cands if d <= p.reid_max_app and 1.0 - float(self._gallery[j][1] @ mb) <= p.reid_same_app]
        rivals = [d for d, j in cands if j not in same]
        for t in self.tracks:
            m = None if t is new or t.is_deleted or not t.is_confirmed else t.appearance(last=None)
            if m is not None and m.shape == emb.shape:
                rivals.append(1.0 - float(m @ emb))
        if rivals and min(rivals) < best + p.reid_margin:
            return False
        k = max(same, key=lambda j: self._gallery[j][2])
        new.track_id = self._gallery.pop(k)[0]
        return True

    def associate(self, dets: Sequence[Detection]
                  ) -> tuple[list[tuple[int, int]], list[int], list[int]]:
        boxes = np.array([d.box_xyxy for d in dets]).reshape(-1, 4)
        pred = np.array([t.box_xyxy for t in self.tracks]).reshape(-1, 4)
        cost = self._colour_gated(list(range(len(self.tracks))), dets, 1.0 - iou_matrix(pred, boxes))
        return linear_assignment(cost, 1.0 - self.params.iou_threshold)

    def _colour_gated(self, track_idx: list[int], dets: Sequence[Detection], cost: np.ndarray) -> np.ndarray:
        """`cost` (tracks x detections) with the pairs the colour gate rejects set to INF_COST.
        A track or detection without a descriptor is not gated."""
        gate = self.params.match_max_app
        if gate <= 0 or cost.size == 0:
            return cost
        embs = [None if d.embedding is None else np.asarray(d.embedding, float) for d in dets]
        cost = cost.copy()
        for r, ti in enumerate(track_idx):
            m = self.tracks[ti].appearance()
            if m is None:
                continue
            for c, e in enumerate(embs):
                if e is not None and e.shape == m.shape and 1.0 - float(m @ e) > gate:
                    cost[r, c] = INF_COST
        return cost

    def _extend_with_weak(self, track_idx: list[int], weak: Sequence[Detection]) -> list[int]:
        """Step 2b: weak detections extend confirmed tracks; returns the tracks still unmatched."""
        cand = [i for i in track_idx if self.tracks[i].is_confirmed]
        if not cand:
            return track_idx
        pred = np.array([self.tracks[i].box_xyxy for i in cand])
        boxes = np.array([d.box_xyxy for d in weak])
        cost = self._colour_gated(cand, weak, 1.0 - iou_matrix(pred, boxes))
        m, _, _ = linear_assignment(cost, 1.0 - self.params.low_iou_threshold)
        for r, c in m:
            d = weak[c]
            self.tracks[cand[r]].update(self.kf, np.array(d.box_xyxy), d.score, self.frame_index,
                                        None)  # a weak crop would pollute the appearance gallery
        done = {cand[r] for r, _ in m}
        return [i for i in track_idx if i not in done]

    def _recover(self, d: Detection) -> bool:
        """Step 3's re-finding of a lost confirmed track; True when `d` extended one."""
        if self.params.recover_max_app <= 0 or d.embedding is None:
            return False
        bx = np.asarray(d.box_xyxy, float)
        lost = self._lost_track_for(bx, np.asarray(d.embedding, float), self.frame_index)
        if lost is None:
            return False
        lost.update(self.kf, bx, d.score, self.frame_index, np.asarray(d.embedding, float))
        return True

    def _adopt(self, new: Track) -> None:
        """Step 3b: a track confirmed this frame that a lost confirmed track's person explains
        (the rules of `_recover`, on the new track's first box and the mean of its descriptors)
        is that person: the lost track takes over its state and observations and keeps its id, and
        the new id is never reported. `_recover` judges one detection's colours; a person half
        hidden as they reappear can fail it and still pass on the mean of n_init detections."""
        emb = new.appearance(last=None)
        if self.params.recover_max_app <= 0 or emb is None or not new.boxes:
            return
        first_frame, first_box = new.boxes[0]
        lost = self._lost_track_for(np.asarray(first_box, float), emb, first_frame,
                                    exclude=new, started=first_frame)
        if lost is None:
            if self.params.reid_max_app > 0:
                self._reidentify(new, emb)
            return
        lost.mean, lost.cov, lost.score = new.mean, new.cov, new.score
        lost.hits += new.hits
        lost.time_since_update = 0
        lost.frame_index = new.frame_index
        lost.boxes.extend(new.boxes)
        lost.features.extend(new.features)
        lost.skeletons.extend(new.skeletons)
        new.state = "deleted"

    def _lost_track_for(self, bx: np.ndarray, emb: np.ndarray, at_frame: int, *,
                        exclude: Track | None = None, started: int | None = None) -> Track | None:
        """The lost confirmed track whose person a box seen at `at_frame` with descriptor `emb`
        most likely is (position and colour within the recovery gates), or None. With `started`,
        only tracks last seen before that frame (never one that was seen alongside the box)."""
        p = self.params
        foot = np.array([(bx[0] + bx[2]) / 2, bx[3]])
        best: tuple[float, Track] | None = None
        for t in self.tracks:
            if t is exclude or not t.is_confirmed or t.time_since_update < 1 \
                    or t.frame_index == self.frame_index or not t.features or not t.boxes:
                continue
            if started is not None and t.frame_index >= started:
                continue
            m = t.appearance()
            if m is None or m.shape != emb.shape:
                continue
            last = np.asarray(t.boxes[-1][1], float)
            pred = t.box_xyxy
            h = max(((last[3] - last[1]) + (bx[3] - bx[1])) / 2, 1.0)
            err = min(np.linalg.norm(foot - [(last[0] + last[2]) / 2, last[3]]),
                      np.linalg.norm(foot - [(pred[0] + pred[2]) / 2, pred[3]])) / h
            limit = p.recover_r0 + p.recover_r1 * (at_frame - t.frame_index)
            if err > limit:
                continue
            app = 1.0 - float(m @ emb)
            if app > p.recover_max_app:
                continue
            cost = app / p.recover_max_app + 0.5 * err / limit
            if best is None or cost < best[0]:
                best = (cost, t)
        return None if best is None else best[1]

    def _start(self, d: Detection) -> None:
        if self._recover(d):
            return
        mean, cov = self.kf.initiate(np.array(d.box_xyxy, float))
        t = Track(self._next_id, mean, cov, d.score, self.track_params, frame_index=self.frame_index)
        t.boxes.append((self.frame_index, tuple(d.box_xyxy)))
        if d.embedding is not None:
            t.features.append(d.embedding)
        self._next_id += 1
        self.tracks.append(t)

    # ------------------------------------------------------------------ what others read
    def snapshots(self) -> list[TrackSnapshot]:
        out = []
        for t in self.tracks:
            if not t.is_confirmed or t.time_since_update > self.params.report_lost:
                continue
            s = t.snapshot(self.id_prefix)
            if self.params.report_box == "detection" and t.time_since_update == 0 and t.boxes \
                    and t.boxes[-1][0] == self.frame_index:
                s = replace(s, box_xyxy=self._reported_box(t))
            out.append(s)
        return out

    def _reported_box(self, t: Track) -> tuple[float, float, float, float]:
        """The box of a track seen this frame, under report_box="detection" (and report_size)."""
        x1, y1, x2, y2 = (float(v) for v in t.boxes[-1][1])
        n = self.params.report_size
        if n <= 1:
            return x1, y1, x2, y2
        recent = np.array([b for _, b in list(t.boxes)[-n:]], float)
        w = float(np.median(recent[:, 2] - recent[:, 0]))
        h = float(np.median(recent[:, 3] - recent[:, 1]))
        cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
        return cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2

    def track(self, track_id: str) -> Track:
        """The live track behind a snapshot's id (for its skeletons and boxes)."""
        for t in self.tracks:
            if f"{self.id_prefix}{t.track_id}" == track_id:
                return t
        raise KeyError(f"no live track {track_id!r}")

    def attach_pose(self, track_id: str, keypoints: np.ndarray) -> None:
        self.track(track_id).add_skeleton(keypoints)
