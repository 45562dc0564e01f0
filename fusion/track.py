"""One tracked person: Kalman state, lifecycle counters, and what the posture stage reads.

Lifecycle (DeepSORT's): a track is born *tentative*, becomes *confirmed* after `n_init` consecutive
hits, and is *deleted* when a tentative track misses once or a confirmed one misses more than
`max_age` frames. Each track keeps its recent skeletons, boxes and appearance features.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from fusion.kalman import BoxKalman, warp_state, xyah_to_xyxy
from fusion.types import TrackSnapshot

TrackState = Literal["tentative", "confirmed", "deleted"]


@dataclass(frozen=True, slots=True)
class TrackParams:
    n_init: int = 3  # consecutive hits to confirm
    max_age: int = 30  # frames a confirmed track may go unseen
    history: int = 64  # skeletons / boxes kept per track (posture windows read these)
    features: int = 100  # appearance gallery size (DeepSORT's nn_budget)


@dataclass(eq=False)
class Track:
    track_id: int
    mean: np.ndarray
    cov: np.ndarray
    score: float
    params: TrackParams
    state: TrackState = "tentative"
    hits: int = 1
    age: int = 1
    time_since_update: int = 0
    frame_index: int = 0  # the tracker frame of the last update
    features: deque = field(default_factory=deque)
    skeletons: deque = field(default_factory=deque)  # (frame_index, (17, 3) keypoints)
    boxes: deque = field(default_factory=deque)  # (frame_index, xyxy)

    def __post_init__(self) -> None:
        p = self.params
        self.features = deque(self.features, maxlen=p.features)
        self.skeletons = deque(self.skeletons, maxlen=p.history)
        self.boxes = deque(self.boxes, maxlen=p.history)
        if p.n_init <= 1:
            self.state = "confirmed"

    @property
    def box_xyxy(self) -> np.ndarray:
        return xyah_to_xyxy(self.mean[:4])

    @property
    def is_confirmed(self) -> bool:
        return self.state == "confirmed"

    @property
    def is_deleted(self) -> bool:
        return self.state == "deleted"

    def predict(self, kf: BoxKalman) -> None:
        self.mean, self.cov = kf.predict(self.mean, self.cov)
        self.age += 1
        self.time_since_update += 1

    def apply_ego_motion(self, transform: np.ndarray) -> None:
        self.mean, self.cov = warp_state(self.mean, self.cov, transform)

    def update(self, kf: BoxKalman, box_xyxy: np.ndarray, score: float, frame_index: int,
               feature: np.ndarray | None = None) -> None:
        self.mean, self.cov = kf.update(self.mean, self.cov, np.asarray(box_xyxy, float))
        self.score = score
        self.hits += 1
        self.time_since_update = 0
        self.frame_index = frame_index
        self.boxes.append((frame_index, tuple(float(v) for v in box_xyxy)))
        if feature is not None:
            self.features.append(feature)
        if self.state == "tentative" and self.hits >= self.params.n_init:
            self.state = "confirmed"

    def appearance(self, last: int | None = 10) -> np.ndarray | None:
        """The unit mean of the track's `last` colour descriptors (all with None), or None when it
        has none or they differ in length: what the tracker compares a detection's descriptor with."""
        feats = list(self.features)[-last:] if last else list(self.features)
        if not feats or any(np.shape(f) != np.shape(feats[0]) for f in feats):
            return None
        m = np.mean(np.asarray(feats, float), axis=0)
        return m / max(float(np.linalg.norm(m)), 1e-9)

    def mark_missed(self) -> None:
        if self.state == "tentative" or self.time_since_update > self.params.max_age:
            self.state = "deleted"

    def add_skeleton(self, keypoints: np.ndarray) -> None:
        self.skeletons.append((self.frame_index, np.asarray(keypoints, np.float32)))

    def snapshot(self, prefix: str = "") -> TrackSnapshot:
        kp = self.skeletons[-1][1] if self.skeletons and self.skeletons[-1][0] == self.frame_index \
            else None
        return TrackSnapshot(
            track_id=f"{prefix}{self.track_id}",
            box_xyxy=tuple(float(v) for v in self.box_xyxy),
            score=float(self.score),
            age_frames=self.age,
            hits=self.hits,
            time_since_update=self.time_since_update,
            keypoints=kp,
        )
