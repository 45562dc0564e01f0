"""Fixed-lag output of a causal tracker: each frame reported `lag` frames late, knowing what came next.

A causal tracker cannot report a person in the `n_init` - 1 frames before it confirms them, nor
through a gap it does not yet know will close; the offline post-processing (fusion/tracklets.py)
can, but only once the video has ended. Held back by a few frames (at ~7 fps, 3 frames = 0.43 s),
the output can do most of the same, causally:

- frame f is released when frame f + `lag` has been tracked;
- a track confirmed by then is reported at f if its detection was seen at f — including the
  frames before its confirmation;
- a gap of up to `max_gap` frames that closed by f + `lag` (the tracker's own re-finding or an IoU
  match after a miss) is bridged by linear interpolation between the two observations around f;
- a track not (yet) re-seen is reported at the tracker's predicted box for at most `report_lost`
  frames after its last observation, as the live output does;
- every box has its detection's centre and the median width and height of the track's
  observations within `size_window` frames around f that have been seen (at most `lag` after):
  the detector's box width jitters with a walker's stride, the person's size does not;
- (`chain_max_gap` > 0) a track newly confirmed that starts where a track that ended lately would
  be (position, colour, time: fusion.tracklets' stitching rules on what has been seen so far) is
  reported under the ended track's id from then on — the online counterpart of offline stitching.

`FixedLagOutput.observe(frame_no, tracker, snapshots)` after each tracker update returns the
frames released ([(frame_no, [TrackSnapshot])], normally one); `flush()` at the end of a video
returns the rest. Pure: numpy only; the tracker is read, never changed.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from fusion.types import TrackSnapshot


@dataclass(frozen=True, slots=True)
class FixedLagParams:
    lag: int = 3  # frames each output frame is held back
    max_gap: int = 10  # longest gap (frames) bridged once the track is seen again within the lag
    report_lost: int = 1  # frames a track not yet re-seen is still reported at its predicted box
    size_window: int = 11  # frames around f whose detection boxes give the reported size (median)
    chain_max_gap: int = 0  # > 0: re-link a newly confirmed track to one that ended <= this ago
    chain_max_app: float = 0.12  # colour distance (1 - cosine) above which two tracks differ
    chain_r0: float = 0.5  # position error allowed at gap 0, in box heights
    chain_r1: float = 0.05  # ... growing per frame of gap

    def __post_init__(self) -> None:
        for name in ("lag", "max_gap", "report_lost", "chain_max_gap"):
            if getattr(self, name) < 0:
                raise ValueError(f"fixed lag: {name} must be >= 0, got {getattr(self, name)}")
        if self.size_window < 1:
            raise ValueError(f"fixed lag: size_window must be >= 1 frame, got {self.size_window}")


def lag_frames(lag_s: float, fps: float) -> int:
    """The whole frames a lag of `lag_s` seconds holds at `fps` (what fits, never more)."""
    if not (np.isfinite(lag_s) and lag_s >= 0):
        raise ValueError(f"fixed lag must be >= 0 s, got {lag_s}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"frame rate must be > 0, got {fps}")
    return int(np.floor(lag_s * fps + 1e-9))


@dataclass
class _Seen:
    """What the output knows of one tracker track."""
    out_id: str
    first: int
    confirmed: bool = False
    dets: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)  # frame -> (xyxy, score)
    preds: dict[int, np.ndarray] = field(default_factory=dict)  # frame -> predicted xyxy (unseen)
    snaps: dict[int, TrackSnapshot] = field(default_factory=dict)  # frame -> live snapshot
    feats: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (frame, colour descriptor)
    last_snap: TrackSnapshot | None = None
    feat_ref: object = None

    @property
    def last(self) -> int:
        return max(self.dets) if self.dets else self.first


def _foot(b: np.ndarray) -> np.ndarray:
    return np.array([(b[0] + b[2]) / 2, b[3]])


def _unit_mean(fs: Sequence[np.ndarray]) -> np.ndarray | None:
    if not fs:
        return None
    m = np.mean(fs, axis=0)
    return m / max(float(np.linalg.norm(m)), 1e-9)


class FixedLagOutput:
    def __init__(self, params: FixedLagParams | None = None, *, id_prefix: str = "", **overrides
                 ) -> None:
        self.params = replace(params or FixedLagParams(), **overrides)
        self.id_prefix = id_prefix
        self._seen: dict[int, _Seen] = {}
        self._frames: list[int] = []  # frame numbers observed, not yet released
        self._now: int | None = None
        self.chained = 0  # tracks re-linked to an earlier id (chain_max_gap)

    # ------------------------------------------------------------------ input
    def observe(self, frame_no: int, tracker, snapshots: Sequence[TrackSnapshot] = ()
                ) -> list[tuple[int, list[TrackSnapshot]]]:
        """After the tracker's update for `frame_no` (increasing): record, then release what is due.
        `snapshots` = the live output of that frame (their keypoints are carried over)."""
        if self._now is not None and frame_no <= self._now:
            raise ValueError(f"fixed lag: frame {frame_no} after frame {self._now}")
        self._now = frame_no
        self._frames.append(frame_no)
        live = {s.track_id: s for s in snapshots}
        for t in tracker.tracks:
            s = self._seen.get(t.track_id)
            if s is None:
                s = self._seen[t.track_id] = _Seen(f"{self.id_prefix}{t.track_id}", frame_no)
            if t.time_since_update == 0 and t.boxes:
                box = np.asarray(t.boxes[-1][1], float)
                s.dets[frame_no] = (box, float(t.score))
                # a weak detection's update adds no feature: only a new one is this frame's
                if t.features and t.features[-1] is not s.feat_ref:
                    s.feat_ref = t.features[-1]
                    s.feats.append((frame_no, np.asarray(t.features[-1], float)))
                    del s.feats[:-20]
            elif t.is_confirmed:
                s.preds[frame_no] = np.asarray(t.box_xyxy, float)
            snap = live.get(f"{tracker.id_prefix}{t.track_id}")
            if snap is not None:
                s.snaps[frame_no] = snap
                s.last_snap = snap
            if t.is_confirmed and not s.confirmed:
                s.confirmed = True
                if self.params.chain_max_gap > 0:
                    self._chain(t.track_id, s)
        return self._release(frame_no - self.params.lag)

    def flush(self) -> list[tuple[int, list[TrackSnapshot]]]:
        """Every frame not yet released (the end of a video: nothing more will come)."""
        return self._release(self._now if self._now is not None else -1)

    # ------------------------------------------------------------------ chaining
    def _chain(self, tid: int, new: _Seen) -> None:
        p = self.params
        fb = _unit_mean([f for _, f in new.feats[:10]])
        if fb is None or not new.dets:
            return
        b0 = min(new.dets)
        start = new.dets[b0][0]
        taken = {s.out_id for i, s in self._seen.items() if i != tid and self._alive(s, b0)}
        best = None
        for i, old in self._seen.items():
            if i == tid or not old.confirmed or not old.dets or old.out_id in taken:
                continue
            end_f = old.last
            gap = b0 - end_f
            if gap < 1 or gap > p.chain_max_gap:
                continue
            end = old.dets[end_f][0]
            h = max(((end[3] - end[1]) + (start[3] - start[1])) / 2, 1.0)
            fr = sorted(old.dets)[-8:]
            v = (_foot(old.dets[fr[-1]][0]) - _foot(old.dets[fr[0]][0])) / max(fr[-1] - fr[0], 1)
            err = min(np.linalg.norm(_foot(end) + v * gap - _foot(start)),
                      np.linalg.norm(_foot(end) - _foot(start))) / h
            limit = p.chain_r0 + p.chain_r1 * gap
            if err > limit:
                continue
            fa = _unit_mean([f for _, f in old.feats[-10:]])
            if fa is None:
                continue
            app = 1.0 - float(fa @ fb)
            if app > p.chain_max_app:
                continue
            cost = app / p.chain_max_app + 0.5 * err / limit
            if best is None or cost < best[0]:
                best = (cost, old)
        if best is not None:
            new.out_id = best[1].out_id
            self.chained += 1

    def _alive(self, s: _Seen, frame: int) -> bool:
        """Whether the track under `s` is (still) seen at or after `frame`: its id is in use."""
        return s.confirmed and bool(s.dets) and s.last >= frame

    # ------------------------------------------------------------------ output
    def _release(self, upto: int) -> list[tuple[int, list[TrackSnapshot]]]:
        out = []
        while self._frames and self._frames[0] <= upto:
            f = self._frames.pop(0)
            out.append((f, self._frame(f)))
        self._prune()
        return out

    def _frame(self, f: int) -> list[TrackSnapshot]:
        rows: dict[str, TrackSnapshot] = {}
        for s in self._seen.values():
            if not s.confirmed or f < s.first:
                continue
            snap = self._at(s, f)
            if snap is None:
                continue
            prev = rows.get(s.out_id)  # two tracker tracks under one chained id: the one seen wins
            if prev is None or (prev.time_since_update > 0 and snap.time_since_update == 0):
                rows[s.out_id] = snap
        return list(rows.values())

    def _at(self, s: _Seen, f: int) -> TrackSnapshot | None:
        p = self.params
        base = s.snaps.get(f) or s.last_snap
        if f in s.dets:
            box, score = s.dets[f]
            return self._snap(s, base, self._sized(s, f, box), score, 0,
                              s.snaps[f].keypoints if f in s.snaps else None)
        before = [g for g in s.dets if g < f]
        if not before:
            return None
        f0 = max(before)
        after = [g for g in s.dets if g > f]
        if after:
            f1 = min(after)
            if f1 - f0 - 1 > p.max_gap:
                return None
            a = (f - f0) / (f1 - f0)
            b0 = self._sized(s, f0, s.dets[f0][0])
            b1 = self._sized(s, f1, s.dets[f1][0])
            score = min(s.dets[f0][1], s.dets[f1][1])
            return self._snap(s, base, (1 - a) * b0 + a * b1, score, f - f0, None)
        if f - f0 <= p.report_lost and f in s.preds:
            return self._snap(s, base, s.preds[f], s.dets[f0][1], f - f0, None)
        return None

    def _sized(self, s: _Seen, f: int, box: np.ndarray) -> np.ndarray:
        half = self.params.size_window // 2
        near = [s.dets[g][0] for g in range(f - half, f + half + 1) if g in s.dets]
        if len(near) <= 1:
            return box
        b = np.array(near)
        w, h = float(np.median(b[:, 2] - b[:, 0])), float(np.median(b[:, 3] - b[:, 1]))
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])

    def _snap(self, s: _Seen, base: TrackSnapshot | None, box: np.ndarray, score: float,
              since: int, keypoints: np.ndarray | None) -> TrackSnapshot:
        box_t = tuple(float(v) for v in box)
        if base is None:
            return TrackSnapshot(track_id=s.out_id, box_xyxy=box_t, score=float(score), age_frames=0,
                                 hits=0, time_since_update=since, keypoints=keypoints)
        return replace(base, track_id=s.out_id, box_xyxy=box_t, score=float(score),
                       time_since_update=since, keypoints=keypoints, ground_en_m=None)

    def _prune(self) -> None:
        if self._now is None:
            return
        p = self.params
        keep = (self._frames[0] if self._frames else self._now + 1) - p.max_gap - p.size_window - 2
        horizon = self._now - max(p.chain_max_gap, p.max_gap + p.lag) - 2
        for i in [i for i, s in self._seen.items() if (s.last if s.dets else s.first) < horizon]:
            del self._seen[i]
        for s in self._seen.values():
            tail = set(sorted(s.dets)[-8:])  # what chaining reads of a track that ended
            for d in (s.dets, s.preds, s.snaps):
                for g in [g for g in d if g < keep and g not in tail]:
                    del d[g]
