"""The camera's motion from the pictures alone, and the video's latency from comparing it with telemetry.

`image_motion(prev, cur)`: the global motion of the background between two frames, a 3x3 homography
H with pixel_cur ~ H @ pixel_prev, from sparse optical flow (Shi-Tomasi corners, pyramidal
Lucas-Kanade) and a RANSAC homography; the people (their boxes) are masked out, since they move on
their own. For a drone well above the ground the background is nearly a plane, so H is the ground's
image motion, which is what the tracker needs to carry its tracks through a pan when there is no
camera pose at all.

`LatencyEstimator`: the same image motion, predicted from the telemetry's camera poses at the frames'
capture times minus a candidate latency, fits the measured one best at the true latency. Each pair of
frames with enough motion adds a cost curve over the candidate latencies; the estimate is the curve
sum's minimum, with a spread from its width. cv2 is imported lazily: image maths on arrays only.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from fusion.ground import apply_homography


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def image_motion(prev: np.ndarray, cur: np.ndarray, *, exclude_boxes: Sequence = (), max_corners: int = 400,
                 min_inliers: int = 25) -> np.ndarray | None:
    """H (3x3) with pixel_cur ~ H @ pixel_prev for the background, or None when the pictures do not
    fix it (too little texture, too few consistent points: a blank sky, a cut)."""
    import cv2

    a, b = _gray(prev), _gray(cur)
    if a.shape != b.shape:
        return None
    mask = np.full(a.shape, 255, np.uint8)
    for x0, y0, x1, y1 in exclude_boxes:
        mask[max(0, int(y0)):max(0, int(y1) + 1), max(0, int(x0)):max(0, int(x1) + 1)] = 0
    p0 = cv2.goodFeaturesToTrack(a, max_corners, 0.01, max(6, a.shape[1] // 60), mask=mask, blockSize=7)
    if p0 is None or len(p0) < min_inliers:
        return None
    p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, winSize=(21, 21), maxLevel=3)
    ok = st.ravel() == 1
    if ok.sum() < min_inliers:
        return None
    h, inl = cv2.findHomography(p0[ok], p1[ok], cv2.RANSAC, 2.0)
    if h is None or inl is None or int(inl.sum()) < min_inliers or inl.mean() < 0.5:
        return None
    return h / h[2, 2]


def _grid(width_px: int, height_px: int) -> np.ndarray:
    xs, ys = np.meshgrid(np.linspace(0.15, 0.85, 4) * width_px, np.linspace(0.2, 0.9, 4) * height_px)
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


@dataclass(frozen=True, slots=True)
class LatencyEstimate:
    latency_s: float
    spread_s: float  # the half-width of the cost minimum (where the cost is 10 % above it)
    pairs: int  # frame pairs with enough motion that it rests on


class LatencyEstimator:
    """`add(t_a, t_b, h_measured, width, height)` per frame pair, with t_* the frames' capture times on
    the station clock before the latency is taken off; `pose_at(t)` gives the telemetry's camera pose.
    `estimate()` once `min_pairs` pairs with at least `min_motion_px` of image motion were seen."""

    def __init__(self, pose_at: Callable, *, candidates_s: Sequence[float] = tuple(np.arange(0.0, 0.501, 0.01)),
                 min_motion_px: float = 4.0, min_pairs: int = 20) -> None:
        self.pose_at = pose_at
        self.candidates_s = np.asarray(candidates_s, float)
        self.cost = np.zeros(len(self.candidates_s))
        self.pairs = 0
        self.min_motion_px, self.min_pairs = min_motion_px, min_pairs

    def add(self, t_a: float, t_b: float, h_measured: np.ndarray, width_px: int, height_px: int) -> bool:
        """True when the pair counted (enough motion, poses at every candidate latency)."""
        from fusion.ground import ground_homography

        pts = _grid(width_px, height_px)
        seen = apply_homography(h_measured, pts)
        motion = float(np.median(np.linalg.norm(seen - pts, axis=1)))
        if not np.isfinite(motion) or motion < self.min_motion_px:
            return False
        cost = np.empty(len(self.candidates_s))
        for i, lat in enumerate(self.candidates_s):
            pa, pb = self.pose_at(t_a - lat), self.pose_at(t_b - lat)
            if pa is None or pb is None:
                return False
            try:
                h = ground_homography(pb) @ np.linalg.inv(ground_homography(pa))
            except np.linalg.LinAlgError:
                return False
            d = np.linalg.norm(apply_homography(h, pts) - seen, axis=1)
            cost[i] = float(np.nanmedian(d)) if np.isfinite(d).any() else np.inf
        if not np.isfinite(cost).all():
            return False
        self.cost += cost / motion  # each pair weighs the same, however fast the pan
        self.pairs += 1
        return True

    def estimate(self) -> LatencyEstimate | None:
        if self.pairs < self.min_pairs:
            return None
        c = self.cost / self.pairs
        i = int(np.argmin(c))
        lat = float(self.candidates_s[i])
        if 0 < i < len(c) - 1:  # a parabola through the minimum and its neighbours
            den = c[i - 1] - 2 * c[i] + c[i + 1]
            if den > 0:
                lat += float(0.5 * (c[i - 1] - c[i + 1]) / den) * float(self.candidates_s[1] - self.candidates_s[0])
        near = self.candidates_s[c <= c[i] * 1.1 + 1e-12]
        return LatencyEstimate(lat, float(near.max() - near.min()) / 2, self.pairs)
