"""Simulated perception: what a detector + pose model + tracker would report, straight from truth.

So the fusion can run on a 30-person crowd (or a thousand frames in a test) without the CNN stack,
this turns a frame's ground truth (drivers.sim.world.FrameTruth) into fusion.types.TrackSnapshot
the way the real stack errs:
- detections: missed more often when small, occluded or cut by the border; box jitter that is
  correlated from frame to frame; keypoint noise proportional to the person's size, low scores and
  more noise on occluded joints;
- false positives: ghosts that appear at random places, persist a few frames (so some become
  tracks, as with a real tracker) and vanish;
- tracking: a track is confirmed after `min_hits` detections and dropped after `max_age` missed
  frames (a person who comes back gets a new id); two people whose boxes overlap may swap ids
  (once per crossing, with `switch_prob`); a track occasionally fragments into a new id.
Each call is deterministic for the seed and the sequence of frames. `last_assignment` maps every
reported track to the person it really is (None for a ghost), for scoring the fusion.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.sim.camera import PersonTruth, pixel_to_ground
from fusion.detect import box_iou as iou  # (the name tests and callers know)
from fusion.types import Detection, TrackSnapshot


@dataclass
class _Track:
    track_id: str
    subject: str  # person id, or "ghost:<n>"
    hits: int = 0
    streak: int = 0
    confirmed: bool = False
    age: int = 0
    since: int = 0
    box: tuple[float, float, float, float] = (0, 0, 0, 0)
    score: float = 0.0
    keypoints: np.ndarray | None = None


@dataclass
class _Ghost:
    n: int
    box: np.ndarray
    life: int


class SimPerception:
    def __init__(self, *, seed: int = 0, p_detect: float = 0.96, min_box_px: float = 14.0,
                 min_visible: float = 0.2, box_noise: float = 0.03, keypoint_noise: float = 0.02,
                 false_positives_per_frame: float = 0.08, ghost_frames: float = 4.0, min_hits: int = 3,
                 max_age: int = 20, switch_prob: float = 0.35, fragment_prob: float = 0.0005,
                 width_px: int = 1280, height_px: int = 720):
        for name, v in (("p_detect", p_detect), ("switch_prob", switch_prob), ("fragment_prob", fragment_prob),
                        ("min_visible", min_visible)):
            if not 0 <= v <= 1:
                raise ValueError(f"{name} must be within 0..1, got {v}")
        if min_hits < 1 or max_age < 0:
            raise ValueError("min_hits must be >= 1 and max_age >= 0")
        self.rng = np.random.default_rng([seed, 23])
        self.p_detect, self.min_box_px, self.min_visible = p_detect, min_box_px, min_visible
        self.box_noise, self.keypoint_noise = box_noise, keypoint_noise
        self.fp_rate, self.ghost_frames = false_positives_per_frame, ghost_frames
        self.min_hits, self.max_age = min_hits, max_age
        self.switch_prob, self.fragment_prob = switch_prob, fragment_prob
        self.size = (width_px, height_px)
        self._tracks: dict[str, _Track] = {}  # by subject
        self._next_id = 1
        self._next_ghost = 1
        self._ghosts: list[_Ghost] = []
        self._jitter: dict[str, np.ndarray] = {}
        self._overlapping: set[frozenset] = set()
        self.frame = 0
        self.last_assignment: dict[str, str | None] = {}
        self.id_switches = 0

    # ---------------------------------------------------------------- detection
    def _p_detect(self, t: PersonTruth) -> float:
        h = t.box_xyxy[3] - t.box_xyxy[1]
        size = np.clip((h - self.min_box_px) / self.min_box_px, 0, 1)
        vis = np.clip((t.visible_fraction - self.min_visible) / 0.4, 0, 1)
        trunc = 0.8 if t.truncated else 1.0
        return float(self.p_detect * size * vis * trunc)

    def _noisy(self, t: PersonTruth) -> tuple[tuple[float, float, float, float], np.ndarray, float]:
        x0, y0, x1, y1 = t.box_xyxy
        w, h = x1 - x0, y1 - y0
        j = self._jitter.get(t.person_id, np.zeros(4))
        j = 0.7 * j + np.sqrt(1 - 0.49) * self.rng.standard_normal(4)  # AR(1): jitter persists a little
        self._jitter[t.person_id] = j
        cx, cy = (x0 + x1) / 2 + j[0] * self.box_noise * w, (y0 + y1) / 2 + j[1] * self.box_noise * h
        w2, h2 = w * np.exp(j[2] * self.box_noise), h * np.exp(j[3] * self.box_noise)
        W, H = self.size
        box = (float(np.clip(cx - w2 / 2, 0, W)), float(np.clip(cy - h2 / 2, 0, H)),
               float(np.clip(cx + w2 / 2, 0, W)), float(np.clip(cy + h2 / 2, 0, H)))
        kp = t.keypoints.astype(np.float32).copy()
        vis = kp[:, 2]
        sig = self.keypoint_noise * h * np.where(vis == 2, 1.0, 3.0)
        kp[:, :2] += (self.rng.standard_normal((17, 2)) * sig[:, None]).astype(np.float32)
        kp[:, 2] = np.where(vis == 2, self.rng.uniform(0.55, 0.95, 17),
                            np.where(vis == 1, self.rng.uniform(0.05, 0.4, 17), 0.0)).astype(np.float32)
        score = float(np.clip(0.55 + 0.4 * t.visible_fraction + 0.05 * self.rng.standard_normal(), 0.3, 0.99))
        return box, kp, score

    def _ghost_detections(self) -> list[tuple[str, tuple, np.ndarray, float]]:
        W, H = self.size
        for _ in range(self.rng.poisson(self.fp_rate)):
            h = float(self.rng.uniform(25, 160))
            w = h * float(self.rng.uniform(0.3, 0.5))
            x, y = float(self.rng.uniform(0, W - w)), float(self.rng.uniform(0, H - h))
            life = int(self.rng.geometric(1 / max(self.ghost_frames, 1.0)))
            self._ghosts.append(_Ghost(self._next_ghost, np.array([x, y, x + w, y + h]), life))
            self._next_ghost += 1
        out = []
        for g in self._ghosts:
            b = g.box + self.rng.standard_normal(4) * 2.0
            kp = np.zeros((17, 3), np.float32)
            kp[:, 0] = self.rng.uniform(b[0], b[2], 17)
            kp[:, 1] = self.rng.uniform(b[1], b[3], 17)
            kp[:, 2] = self.rng.uniform(0.05, 0.5, 17)
            out.append((f"ghost:{g.n}", tuple(float(v) for v in b), kp, float(self.rng.uniform(0.3, 0.6))))
            g.life -= 1
        self._ghosts = [g for g in self._ghosts if g.life > 0]
        return out

    def _detect(self, people: list[PersonTruth]) -> list[tuple[str, tuple, np.ndarray, float]]:
        out = []
        for t in people:
            if self.rng.random() < self._p_detect(t):
                box, kp, score = self._noisy(t)
                out.append((t.person_id, box, kp, score))
        return out + self._ghost_detections()

    def detect(self, truth) -> list[Detection]:
        """Detections with keypoints for one frame (no tracking), e.g. to feed the real tracker."""
        self.frame += 1
        return [Detection(box, score, kp) for _, box, kp, score in self._detect(truth.people)]

    # ---------------------------------------------------------------- tracking
    def _new_id(self) -> str:
        tid = f"s{self._next_id}"
        self._next_id += 1
        return tid

    def update(self, truth) -> list[TrackSnapshot]:
        """Tracks after one frame (FrameTruth from World.render/World.truth), like a tracker's output."""
        self.frame += 1
        dets = self._detect(truth.people)
        seen = {s for s, *_ in dets}
        for s, box, kp, score in dets:
            tr = self._tracks.get(s)
            if tr is None or tr.since > self.max_age:
                tr = _Track(self._new_id(), s)
                self._tracks[s] = tr
            elif self.rng.random() < self.fragment_prob:
                tr = _Track(self._new_id(), s)
                self._tracks[s] = tr
                self.id_switches += 1
            tr.hits += 1
            tr.streak += 1
            tr.confirmed = tr.confirmed or tr.streak >= self.min_hits
            tr.since = 0
            tr.box, tr.keypoints, tr.score = box, kp, score
        for s, tr in self._tracks.items():
            tr.age += 1
            if s not in seen:
                tr.since += 1
                tr.streak = 0
        # crossings: once per overlap episode, the two tracks may swap who they follow
        # in a fixed order: each overlapping pair draws from the rng, so a set's order (which varies
        # with the process's string hashing) would make the same seed give other switches
        people = sorted(s for s in seen if not s.startswith("ghost:"))
        now = set()
        for i, a in enumerate(people):
            for b in people[i + 1:]:
                ta, tb = self._tracks[a], self._tracks[b]
                if iou(ta.box, tb.box) > 0.25:
                    pair = frozenset((a, b))
                    now.add(pair)
                    if pair not in self._overlapping and self.rng.random() < self.switch_prob:
                        ta.track_id, tb.track_id = tb.track_id, ta.track_id
                        self.id_switches += 2
        self._overlapping = now
        # forget tracks of subjects gone for good, and ghosts' tracks
        for s in [s for s, tr in self._tracks.items() if tr.since > self.max_age + 1]:
            del self._tracks[s]
            self._jitter.pop(s, None)
        out, assign = [], {}
        cam = truth.camera
        for s, tr in self._tracks.items():
            if tr.since != 0 or not tr.confirmed:
                continue
            foot = np.array([(tr.box[0] + tr.box[2]) / 2, tr.box[3]])
            g = pixel_to_ground(cam, foot, cam.intrinsics) if cam is not None and cam.intrinsics is not None else None
            ground = (float(g[0]), float(g[1])) if g is not None and np.isfinite(g).all() else None
            out.append(TrackSnapshot(tr.track_id, tr.box, tr.score, tr.age, tr.hits, 0, tr.keypoints, ground))
            assign[tr.track_id] = None if s.startswith("ghost:") else s
        self.last_assignment = assign
        out.sort(key=lambda t: int(t.track_id[1:]))
        return out


__all__ = ["SimPerception", "iou"]
