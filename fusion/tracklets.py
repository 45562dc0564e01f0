"""Offline post-processing of a finished tracking run: tracklet stitching and gap interpolation.

What ByteTrack / StrongSORT do for their benchmark files, and what `gcs track` and `gcs bench
tracking` do by default (`--online` turns it off); the station's live path stays causal and never
uses this module.

1. `TrackRecorder.observe(frame_no, tracker, image)` after each tracker update records every track
   that was updated in that frame — with the *detection's* box (not the Kalman estimate) and a
   colour descriptor of it — including the first `n_init` frames before the track was confirmed.
   `tracklets()` keeps the tracks that were ever confirmed.
2. `stitch(tracklets)` joins a tracklet that ended to one that started later (AFLink-like rules,
   StrongSORT): the gap is 1..`max_gap` frames, the later one starts where the earlier one's
   motion (or the later one's motion run backwards) puts it, within `r0 + r1 * gap` box heights,
   and their colour descriptors (last / first `k` observations) are closer than `max_app`. Among
   the admissible pairs the cheapest one-to-one set is taken (Hungarian), repeatedly, so chains
   form. Two tracklets that overlap in time are never joined (two people).
3. `smooth_sizes(tracklets, window)` gives every box the median width and height of the `window`
   observations around it, about its own centre (the detector's width jitters with a walker's
   arm swing and stride; a person's size does not).
4. `interpolate(tracklets, max_gap)` fills gaps of up to `max_gap` frames inside each tracklet
   linearly (the people walk; at ~7 fps a gap of 10 frames is ~1.4 s).

Pure: no files, clocks or sockets; cv2 only for the colour conversion of a crop.
Defaults chosen on PETS09-S2L1 frames 1-397 (docs/perception.md).
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

HIST_BINS = (12, 4, 4)  # hue x saturation jointly, value separately, per body half


def colour_descriptor(image_bgr: np.ndarray, box_xyxy: Sequence[float]) -> np.ndarray | None:
    """An L2-normalised colour descriptor of a person's box: HSV histograms of the upper body
    (12-50 % of the height) and the lower body (50-90 %), central 60 % of the width (less
    background), square-rooted (Hellinger) so a dot product compares them. None for an empty box."""
    import cv2

    h, w = image_bgr.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    bw, bh = x2 - x1, y2 - y1
    if not (np.isfinite([x1, y1, x2, y2]).all() and bw > 0 and bh > 0):
        return None
    xa, xb = int(max(0, x1 + 0.2 * bw)), int(min(w, x2 - 0.2 * bw))
    hb, sb, vb = HIST_BINS
    parts = []
    for fa, fb in ((0.12, 0.5), (0.5, 0.9)):
        ya, yb = int(max(0, y1 + fa * bh)), int(min(h, y1 + fb * bh))
        crop = image_bgr[ya:yb, xa:xb]
        if crop.size == 0:
            return None
        hsv = cv2.cvtColor(np.ascontiguousarray(crop), cv2.COLOR_BGR2HSV)
        hs = cv2.calcHist([hsv], [0, 1], None, [hb, sb], [0, 180, 0, 256]).ravel()
        v = cv2.calcHist([hsv], [2], None, [vb], [0, 256]).ravel()
        parts += [hs / max(hs.sum(), 1.0), v / max(v.sum(), 1.0)]
    f = np.sqrt(np.concatenate(parts))
    return (f / max(float(np.linalg.norm(f)), 1e-9)).astype(np.float32)


@dataclass
class Tracklet:
    """One track's observations in frame order: frames (n,), boxes (n, 4) xyxy, scores (n,),
    descriptors (one per observation or None)."""
    track_id: int
    frames: list[int] = field(default_factory=list)
    boxes: list[tuple[float, float, float, float]] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    descriptors: list[np.ndarray | None] = field(default_factory=list)

    def add(self, frame: int, box: Sequence[float], score: float,
            descriptor: np.ndarray | None = None) -> None:
        if self.frames and frame <= self.frames[-1]:
            raise ValueError(f"tracklet {self.track_id}: frame {frame} after {self.frames[-1]}")
        self.frames.append(int(frame))
        self.boxes.append(tuple(float(v) for v in box))
        self.scores.append(float(score))
        self.descriptors.append(descriptor)

    @property
    def start(self) -> int:
        return self.frames[0]

    @property
    def end(self) -> int:
        return self.frames[-1]

    def mean_descriptor(self, which: str, k: int) -> np.ndarray | None:
        ds = self.descriptors[:k] if which == "head" else self.descriptors[-k:]
        ds = [d for d in ds if d is not None]
        if not ds:
            return None
        m = np.mean(ds, axis=0)
        return m / max(float(np.linalg.norm(m)), 1e-9)


class TrackRecorder:
    """Collects every track update of a run (see the module docstring, step 1)."""

    def __init__(self, *, descriptors: bool = True) -> None:
        self.descriptors = descriptors
        self._tracks: dict[int, Tracklet] = {}
        self._confirmed: set[int] = set()

    def observe(self, frame_no: int, tracker, image_bgr: np.ndarray | None = None) -> None:
        """After `tracker.update(...)` for video frame `frame_no` (a SortTracker or subclass)."""
        for t in tracker.tracks:
            if t.is_confirmed:
                self._confirmed.add(t.track_id)
            if t.time_since_update != 0 or not t.boxes:
                continue
            box = t.boxes[-1][1]  # the detection this frame's update used
            desc = colour_descriptor(image_bgr, box) if self.descriptors and image_bgr is not None \
                else None
            tl = self._tracks.setdefault(t.track_id, Tracklet(t.track_id))
            if not tl.frames or tl.frames[-1] < frame_no:
                tl.add(frame_no, box, t.score, desc)

    def tracklets(self) -> list[Tracklet]:
        """The tracks that were ever confirmed (a tentative one that died was noise)."""
        return [t for i, t in sorted(self._tracks.items()) if i in self._confirmed]


def _foot(box: Sequence[float]) -> np.ndarray:
    return np.array([(box[0] + box[2]) / 2, box[3]])


def _velocity(frames: Sequence[int], boxes: Sequence[Sequence[float]], at_end: bool, k: int = 8
              ) -> np.ndarray:
    """Foot-point velocity (px/frame) over the last (or first) k observations."""
    n = len(frames)
    if n < 2:
        return np.zeros(2)
    a, b = (max(0, n - k), n - 1) if at_end else (0, min(n - 1, k))
    return (_foot(boxes[b]) - _foot(boxes[a])) / max(frames[b] - frames[a], 1)


@dataclass(frozen=True, slots=True)
class StitchParams:
    max_gap: int = 40  # frames between the end of one tracklet and the start of the next (~6 s)
    max_app: float = 0.12  # colour descriptor distance (1 - cosine) above which two differ
    r0: float = 0.5  # position error allowed at gap 0, in box heights
    r1: float = 0.05  # ... growing by this per frame of gap
    k: int = 10  # observations averaged into a tracklet's head / tail descriptor
    w_dist: float = 0.5  # weight of the position term against the colour term in the cost
    rounds: int = 5


def _pair_cost(a: Tracklet, b: Tracklet, p: StitchParams) -> float:
    gap = b.start - a.end
    if gap < 1 or gap > p.max_gap:
        return np.inf
    ha = a.boxes[-1][3] - a.boxes[-1][1]
    hb = b.boxes[0][3] - b.boxes[0][1]
    h = max((ha + hb) / 2, 1.0)
    end, start = _foot(a.boxes[-1]), _foot(b.boxes[0])
    fwd = end + _velocity(a.frames, a.boxes, True) * gap
    back = start - _velocity(b.frames, b.boxes, False) * gap
    err = min(np.linalg.norm(fwd - start), np.linalg.norm(back - end), np.linalg.norm(start - end)) / h
    limit = p.r0 + p.r1 * gap
    if err > limit:
        return np.inf
    fa, fb = a.mean_descriptor("tail", p.k), b.mean_descriptor("head", p.k)
    if fa is None or fb is None:
        return np.inf
    app = 1.0 - float(fa @ fb)
    if app > p.max_app:
        return np.inf
    return app / p.max_app + p.w_dist * err / limit


def _join(a: Tracklet, b: Tracklet) -> Tracklet:
    out = Tracklet(a.track_id)
    for t in (a, b):
        for f, box, s, d in zip(t.frames, t.boxes, t.scores, t.descriptors):
            out.add(f, box, s, d)
    return out


def stitch(tracklets: Iterable[Tracklet], params: StitchParams | None = None) -> list[Tracklet]:
    """Join tracklets of one person across gaps (module docstring, step 2). The joined tracklet
    keeps the earlier one's id. Returns the tracklets sorted by id."""
    p = params or StitchParams()
    tl = {t.track_id: t for t in tracklets if t.frames}
    for _ in range(p.rounds):
        ids = sorted(tl)
        cost = np.array([[_pair_cost(tl[a], tl[b], p) if a != b else np.inf for b in ids] for a in ids]
                        ).reshape(len(ids), len(ids))
        if not np.isfinite(cost).any():
            break
        rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e6))
        pairs = sorted(((cost[r, c], ids[r], ids[c]) for r, c in zip(rows, cols) if np.isfinite(cost[r, c])))
        used: set[int] = set()
        for _, a, b in pairs:
            if a in used or b in used:  # a chain a->b->c is finished in the next round
                continue
            used |= {a, b}
            tl[a] = _join(tl[a], tl.pop(b))
    return [tl[i] for i in sorted(tl)]


def interpolate(tracklets: Iterable[Tracklet], max_gap: int = 10) -> list[Tracklet]:
    """Fill gaps of up to `max_gap` missing frames inside each tracklet by linear interpolation
    of the boxes (score = the smaller of the two ends; no descriptor)."""
    if max_gap < 0:
        raise ValueError(f"max_gap must be >= 0, got {max_gap}")
    out = []
    for t in tracklets:
        n = Tracklet(t.track_id)
        for i, (f, box, s, d) in enumerate(zip(t.frames, t.boxes, t.scores, t.descriptors)):
            if i:
                f0, b0, s0 = t.frames[i - 1], np.array(t.boxes[i - 1]), t.scores[i - 1]
                if 1 < f - f0 <= max_gap + 1:
                    for g in range(f0 + 1, f):
                        a = (g - f0) / (f - f0)
                        n.add(g, (1 - a) * b0 + a * np.array(box), min(s0, s))
            n.add(f, box, s, d)
        out.append(n)
    return out


def smooth_sizes(tracklets: Iterable[Tracklet], window: int = 11) -> list[Tracklet]:
    """Each box re-sized to the median width and height of the `window` observations centred on
    it (fewer at a tracklet's ends), keeping its centre; frames, scores, descriptors unchanged."""
    if window < 1:
        raise ValueError(f"window must be >= 1 observations, got {window}")
    out = []
    for t in tracklets:
        n = Tracklet(t.track_id)
        b = np.array(t.boxes, float).reshape(-1, 4)
        w, h = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
        for i, (f, s, d) in enumerate(zip(t.frames, t.scores, t.descriptors)):
            lo, hi = max(0, i - window // 2), i + window // 2 + 1
            mw, mh = float(np.median(w[lo:hi])), float(np.median(h[lo:hi]))
            cx, cy = (b[i, 0] + b[i, 2]) / 2, (b[i, 1] + b[i, 3]) / 2
            n.add(f, (cx - mw / 2, cy - mh / 2, cx + mw / 2, cy + mh / 2), s, d)
        out.append(n)
    return out


def postprocess(tracklets: Iterable[Tracklet], *, stitch_params: StitchParams | None = None,
                max_gap: int = 10, do_stitch: bool = True, size_window: int = 11) -> list[Tracklet]:
    """Smooth box sizes over `size_window` observations (1 = off), stitch (unless `do_stitch` is
    False), then interpolate gaps up to `max_gap` frames."""
    tl = smooth_sizes(tracklets, size_window)
    if do_stitch:
        tl = stitch(tl, stitch_params)
    return interpolate(tl, max_gap)


def mot_rows(tracklets: Iterable[Tracklet]) -> list[str]:
    """MOTChallenge rows (frame, id, left, top, width, height, conf, -1, -1, -1), frame-sorted."""
    rows = []
    for t in tracklets:
        for f, (x1, y1, x2, y2), s in zip(t.frames, t.boxes, t.scores):
            rows.append((f, t.track_id, f"{f},{t.track_id},{x1:.2f},{y1:.2f},{x2 - x1:.2f},"
                                        f"{y2 - y1:.2f},{s:.3f},-1,-1,-1"))
    return [r for _, _, r in sorted(rows)]
