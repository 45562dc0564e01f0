"""`paper-trajectory`: the second paper's fusion (§3-4), as published.

Video features per step, from the track's last three ground positions x1, x2, x3 (§4.3):
  f1 acceleration  d(x3, x2) - d(x2, x1), per step squared -> m/s^2 (its magnitude: the watch's
     linear acceleration below is a magnitude, and the two must be comparable);
  f2 orientation   direction of x2 -> x3, degrees clockwise from north (unknown when not moving);
  f3 rotation      change of direction between x1 -> x2 and x2 -> x3 (unknown when either is still).
Watch features (§4.4): f1 linear acceleration with gravity removed (its magnitude), f2 heading from
the magnetometer, f3 heading change since the previous sample, set to 0 for a new device or when
smaller than `rotation_threshold_deg` ("to eliminate measurement errors"); the same threshold is
applied to the video rotation.
A step counts as moving when the track covered more than `min_move_m` (0.7 m at 1 step/s: above what
position noise of ~0.3 m fakes, below a walking step of ~1.3 m).
Each feature series pair is compared by DTW (angles by wrapped difference), normalised by the series
length and a per-feature scale (the paper's "normalisation factors ... derived from experiments";
here the features' typical magnitudes), the three summed (§4.5), and pairs taken greedily (eq. 3).
A (track, watch) pair with no step where some feature was known on both sides is never paired
(all its costs are the unknown cost: pairing it would follow the order the watches were heard in).
An unknown feature value costs half its scale (a zero cost would let DTW's warping path hide
every mismatch behind the unknowns; the paper does not say). No clock-offset estimate, no "no watch" decision, no continuity
across track ids: as published.
"""
from __future__ import annotations

import math

import numpy as np

from fusion.dtw import LockstepDTW
from fusion.identity import VideoObs, greedy_pairs
from fusion.methods._steps import StepMatcher
from fusion.types import Tag


def _wrapped(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((a - b + 180.0) % 360.0 - 180.0)


class PaperTrajectoryMatcher(StepMatcher):
    name = "paper-trajectory"

    def __init__(self, *, rotation_threshold_deg: float = 10.0, min_move_m: float = 0.7,
                 scales: tuple[float, float, float] = (1.0, 90.0, 45.0), **kw) -> None:
        super().__init__(**kw)
        self.rot_thr = float(rotation_threshold_deg)
        self.min_move = float(min_move_m)
        self.scales = tuple(float(x) for x in scales)
        # per track: the watch order its DTWs follow, the DTWs, and per watch the steps where some
        # feature was known on both sides (a pair without any is no evidence, however cheap)
        self._state: dict[str, tuple[list[str], list[LockstepDTW], np.ndarray]] = {}
        self._history: dict[str, list[tuple[float, tuple[float, float, float]]]] = {}

    # ------------------------------------------------------------ features
    def _video_features(self, track_id: str, t_s: float) -> tuple[float, float, float]:
        h = [x for x in self.tracks[track_id].en_history if x[0] <= t_s + 1e-9][-3:]
        if len(h) < 3:
            return (math.nan, math.nan, math.nan)
        (t1, *x1), (t2, *x2), (t3, *x3) = h
        dt = max((t3 - t1) / 2, 1e-6)
        d21 = math.dist(x2, x1)
        d32 = math.dist(x3, x2)
        acc = abs(d32 - d21) / dt ** 2
        heading = math.degrees(math.atan2(x3[0] - x2[0], x3[1] - x2[1])) % 360 if d32 > self.min_move else math.nan
        rot = 0.0  # standing still does not turn
        if d32 > self.min_move and d21 > self.min_move:
            prev = math.degrees(math.atan2(x2[0] - x1[0], x2[1] - x1[1]))
            rot = (heading - prev + 180.0) % 360.0 - 180.0
            rot = 0.0 if abs(rot) < self.rot_thr else rot
        return (acc, heading, rot)

    def _watch_features(self, watch_id: str, t_s: float) -> tuple[float, float, float]:
        s = self.watches[watch_id]
        i = s.nearest_index(t_s, self.watch_tolerance_s)
        if i is None:
            return (math.nan, math.nan, math.nan)
        o = s.obs[i]
        acc = o.acc_lin_m_s2 if o.acc_lin_m_s2 is not None else math.nan
        heading = o.heading_deg if o.heading_deg is not None else math.nan
        # 0 for a new device or a change below the threshold; unknown without a heading at all
        rot = 0.0 if o.heading_deg is not None else math.nan
        if i > 0 and s.obs[i - 1].heading_deg is not None and o.heading_deg is not None:
            d = (o.heading_deg - s.obs[i - 1].heading_deg + 180.0) % 360.0 - 180.0
            rot = d if abs(d) >= self.rot_thr else 0.0
        return (acc, heading, rot)

    # ------------------------------------------------------------ matching
    def _fresh(self, order: list[str]) -> list[LockstepDTW]:
        # an unknown value costs half a feature's scale: neutral, and no free ride for the warping path
        return [LockstepDTW(len(order), "abs", nan_cost=self.scales[0] / 2),
                LockstepDTW(len(order), _wrapped, nan_cost=self.scales[1] / 2),
                LockstepDTW(len(order), "abs", nan_cost=self.scales[2] / 2)]

    def _feed(self, dtws: list[LockstepDTW], evidence: np.ndarray, order: list[str], t_s: float,
              fv) -> np.ndarray:
        fw = np.array([self._watch_features(w, t_s) for w in order]).reshape(len(order), 3)
        evidence += (np.isfinite(fw) & np.isfinite(np.asarray(fv, float))).any(axis=1)
        total = np.zeros(len(order))
        for f in range(3):
            d = dtws[f].append(fv[f], fw[:, f])
            total += d / (dtws[f].k * self.scales[f])
        return total

    def _settle(self, t_s: float, step: list[VideoObs]) -> None:
        watch_ids = self.present_watches(t_s)
        for o in step:
            self.assigned[o.track_id] = Tag(t_s, o.track_id, None, 0.0, "unknown")
        if not watch_ids or not step:
            return
        order = sorted(self.watches)
        dist = np.full((len(step), len(watch_ids)), np.inf)
        for r, o in enumerate(step):
            fv = self._video_features(o.track_id, t_s)
            hist = self._history.setdefault(o.track_id, [])
            hist.append((t_s, fv))
            st = self._state.get(o.track_id)
            if st is None or st[0] != order:
                dtws, evidence = self._fresh(order), np.zeros(len(order), int)
                for t_h, fv_h in hist[:-1]:
                    self._feed(dtws, evidence, order, t_h, fv_h)
                st = self._state[o.track_id] = (order, dtws, evidence)
            total = self._feed(st[1], st[2], order, t_s, fv)
            col = {w: j for j, w in enumerate(order)}
            for c, w in enumerate(watch_ids):
                # without motion on both sides every pair costs the same: unknown, not first heard
                dist[r, c] = total[col[w]] if st[2][col[w]] > 0 else np.inf
        for r, c in greedy_pairs(dist):
            o = step[r]
            self.assigned[o.track_id] = Tag(t_s, o.track_id, watch_ids[c], float(math.exp(-dist[r, c])), "tagged")
