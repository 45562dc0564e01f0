"""DeepSORT (Wojke et al. 2017): SORT plus appearance, a matching cascade and motion gating.

Association, per frame:
  1. Matching cascade over confirmed tracks, most recently seen first (time since update 1, 2, …):
     cost = lambda * (Mahalanobis / gate) + (1 - lambda) * cosine distance to the track's
     gallery of appearance features (the nearest of its last `budget` features); a pair whose
     Mahalanobis distance exceeds the chi-square 95 % gate, or whose cosine distance exceeds
     `max_cosine`, cannot match.
  2. IoU matching (as SORT) for what is left: tentative tracks and tracks missed for one frame.
Detections must carry `embedding` (L2-normalised); one without is matched on motion and IoU only.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fusion.detect import iou_matrix
from fusion.kalman import CHI2_95
from fusion.sort import INF_COST, SortParams, SortTracker, linear_assignment
from fusion.track import Track, TrackParams
from fusion.types import Detection


@dataclass(frozen=True, slots=True)
class DeepSortParams(SortParams):
    max_cosine: float = 0.2  # cosine distance above which appearance forbids a match (frames 1-397)
    lam: float = 0.3  # weight of the (gate-normalised) motion term in the cascade cost
    budget: int = 100  # features kept per track
    gate_position_only: bool = False


class DeepSortTracker(SortTracker):
    name = "deepsort"

    @classmethod
    def default_params(cls) -> DeepSortParams:
        return DeepSortParams()

    @property
    def track_params(self) -> TrackParams:
        p = self.params
        return TrackParams(n_init=p.n_init, max_age=p.max_age, features=p.budget)

    def _recover(self, d: Detection) -> bool:
        # The matching cascade already re-finds lost tracks by appearance (its own features, not
        # SORT's colour descriptors), so SORT's recovery step is off here, and so are its colour
        # gate and adoption, which read the same descriptors.
        return False

    def _adopt(self, new: Track) -> None:
        return None

    def _colour_gated(self, track_idx: list[int], dets: Sequence[Detection], cost: np.ndarray
                      ) -> np.ndarray:
        return cost

    def associate(self, dets: Sequence[Detection]
                  ) -> tuple[list[tuple[int, int]], list[int], list[int]]:
        p = self.params
        confirmed = [i for i, t in enumerate(self.tracks) if t.is_confirmed]
        unmatched_dets = list(range(len(dets)))
        matches: list[tuple[int, int]] = []
        feats = self._det_features(dets)
        boxes = np.array([d.box_xyxy for d in dets], float).reshape(-1, 4)

        # 1. cascade: tracks seen more recently choose first
        for level in range(1, p.max_age + 2):
            if not unmatched_dets:
                break
            level_tracks = [i for i in confirmed if self.tracks[i].time_since_update == level]
            if not level_tracks:
                continue
            cost = self._appearance_motion_cost(level_tracks, unmatched_dets, boxes, feats)
            m, _, _ = linear_assignment(cost, max_cost=1.0)
            matches += [(level_tracks[r], unmatched_dets[c]) for r, c in m]
            taken = {unmatched_dets[c] for _, c in m}
            unmatched_dets = [d for d in unmatched_dets if d not in taken]

        # 2. IoU for tentative tracks and those missed just once
        matched_tracks = {t for t, _ in matches}
        iou_tracks = [i for i, t in enumerate(self.tracks) if i not in matched_tracks
                      and (not t.is_confirmed or t.time_since_update == 1)]
        if iou_tracks and unmatched_dets:
            pred = np.array([self.tracks[i].box_xyxy for i in iou_tracks])
            cost = 1.0 - iou_matrix(pred, boxes[unmatched_dets])
            m, _, _ = linear_assignment(cost, 1.0 - p.iou_threshold)
            matches += [(iou_tracks[r], unmatched_dets[c]) for r, c in m]
            taken = {unmatched_dets[c] for _, c in m}
            unmatched_dets = [d for d in unmatched_dets if d not in taken]

        matched_tracks = {t for t, _ in matches}
        unmatched_tracks = [i for i in range(len(self.tracks)) if i not in matched_tracks]
        return matches, unmatched_tracks, unmatched_dets

    @staticmethod
    def _det_features(dets: Sequence[Detection]) -> np.ndarray | None:
        if not dets or any(d.embedding is None for d in dets):
            return None
        f = np.stack([np.asarray(d.embedding, np.float32).ravel() for d in dets])
        return f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-9)

    def _appearance_motion_cost(self, track_idx: list[int], det_idx: list[int],
                                boxes: np.ndarray, feats: np.ndarray | None) -> np.ndarray:
        """Costs in [0, 1] for allowed pairs, INF for forbidden ones (max_cost = 1)."""
        p = self.params
        gate = CHI2_95[2 if p.gate_position_only else 4]
        cost = np.zeros((len(track_idx), len(det_idx)))
        for r, ti in enumerate(track_idx):
            t = self.tracks[ti]
            maha = self.kf.gating_distance(t.mean, t.cov, boxes[det_idx],
                                           only_position=p.gate_position_only)
            if feats is not None and t.features:
                gallery = np.stack(t.features)
                cos = 1.0 - np.max(feats[det_idx] @ gallery.T, axis=1)
                app_ok = cos <= p.max_cosine
                app = cos / p.max_cosine
            else:  # no appearance: motion alone decides
                app_ok = np.ones(len(det_idx), bool)
                app = maha / gate
            c = p.lam * (maha / gate) + (1 - p.lam) * app
            c[(maha > gate) | ~app_ok] = INF_COST
            cost[r] = np.minimum(c, INF_COST)
        return cost
