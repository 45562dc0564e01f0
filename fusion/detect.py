"""Person detection: SSDLite-MobileNetV2 on onnxruntime, over overlapping tiles, merged by NMS.

The detector sees 300x300 pixels; a whole 768x576 frame shrinks a 60 px person to 31 px, below what
it finds reliably (~40 px). So the frame is cut into a grid of overlapping tiles, each resized to the
network's input, plus optionally the whole frame for people too tall for one tile. Boxes from all
views are merged by NMS; a box cut by an inner tile edge loses to the whole box from the neighbour
tile (suppression by intersection over the smaller box).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusion.types import Detection

INPUT_PX = 300


def box_iou(a, b) -> float:
    """IoU of two xyxy boxes (plain floats: cheaper than iou_matrix for one pair); 0 without area."""
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / u if u > 0 else 0.0


def xywh_to_xyxy(boxes: np.ndarray) -> np.ndarray:
    """(n, 4) left, top, width, height (MOTChallenge's layout) -> (n, 4) x0, y0, x1, y1."""
    b = np.asarray(boxes, float).reshape(-1, 4)
    return np.concatenate([b[:, :2], b[:, :2] + b[:, 2:]], axis=1)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in a (n, 4) with every box in b (m, 4), xyxy."""
    a = np.asarray(a, float).reshape(-1, 4)
    b = np.asarray(b, float).reshape(-1, 4)
    ix1 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy1 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix2 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix2 - ix1, 0, None) * np.clip(iy2 - iy1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def nms(boxes: np.ndarray, scores: np.ndarray, *, iou_threshold: float = 0.5,
        ios_threshold: float = 1.0) -> np.ndarray:
    """Greedy NMS; returns kept indices by falling score.

    `ios_threshold` < 1 also drops a box whose intersection with a kept box covers that fraction of
    the smaller of the two (a fragment of a person cut by a tile edge).
    """
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    order = np.argsort(-np.asarray(scores, float), kind="stable")
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    keep: list[int] = []
    while order.size:
        i = order[0]
        keep.append(int(i))
        rest = order[1:]
        ix1 = np.maximum(boxes[i, 0], boxes[rest, 0])
        iy1 = np.maximum(boxes[i, 1], boxes[rest, 1])
        ix2 = np.minimum(boxes[i, 2], boxes[rest, 2])
        iy2 = np.minimum(boxes[i, 3], boxes[rest, 3])
        inter = np.clip(ix2 - ix1, 0, None) * np.clip(iy2 - iy1, 0, None)
        iou = inter / np.maximum(areas[i] + areas[rest] - inter, 1e-9)
        ios = inter / np.maximum(np.minimum(areas[i], areas[rest]), 1e-9)
        order = rest[(iou <= iou_threshold) & (ios <= ios_threshold)]
    return np.array(keep, dtype=int)


def weighted_box_fusion(passes: Sequence[tuple[np.ndarray, np.ndarray]], *, iou_threshold: float = 0.55
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Fuse boxes from several passes over one image (WBF): returns (boxes (n, 4), scores (n,)).

    Boxes are taken by falling score; one that overlaps a cluster's fused box by more than
    `iou_threshold` joins it (the fused box is the score-weighted mean of its members), otherwise it
    starts a cluster. A cluster's score is the sum of its members' scores over the number of passes,
    capped at their mean when one pass put several boxes in it.
    """
    n_pass = max(1, len(passes))
    if not passes:
        return np.zeros((0, 4)), np.zeros(0)
    boxes = np.concatenate([np.asarray(b, float).reshape(-1, 4) for b, _ in passes])
    scores = np.concatenate([np.asarray(s, float).reshape(-1) for _, s in passes])
    members: list[list[int]] = []
    fused = np.zeros((0, 4))
    for i in np.argsort(-scores, kind="stable"):
        if len(fused):
            iou = iou_matrix(boxes[i:i + 1], fused)[0]
            j = int(np.argmax(iou))
            if iou[j] > iou_threshold:
                members[j].append(int(i))
                w = scores[members[j]]
                fused[j] = (boxes[members[j]] * w[:, None]).sum(0) / w.sum()
                continue
        members.append([int(i)])
        fused = np.vstack([fused, boxes[i]])
    out = np.array([scores[m].sum() / n_pass if len(m) <= n_pass else scores[m].mean()
                    for m in members])
    return fused.reshape(-1, 4), out.reshape(-1)


def tile_grid(width_px: int, height_px: int, cols: int, rows: int, overlap: float
              ) -> list[tuple[int, int, int, int]]:
    """Overlapping tiles (x1, y1, x2, y2) covering the frame; `overlap` is a fraction of a tile."""
    if cols < 1 or rows < 1 or not 0 <= overlap < 1:
        raise ValueError(f"tiles need cols, rows >= 1 and 0 <= overlap < 1, got {cols}x{rows}, {overlap}")
    tw = width_px / (cols - (cols - 1) * overlap)
    th = height_px / (rows - (rows - 1) * overlap)
    out = []
    for r in range(rows):
        for c in range(cols):
            x1 = round(c * tw * (1 - overlap))
            y1 = round(r * th * (1 - overlap))
            out.append((x1, y1, min(width_px, round(x1 + tw)), min(height_px, round(y1 + th))))
    return out


@dataclass(frozen=True, slots=True)
class DetectorConfig:
    # Chosen on PETS09-S2L1 frames 1-397 (docs/perception.md): 3x2 tiles put a 768x576 frame's
    # people at ~1:1 on the network's input; the whole-frame view added more false boxes around
    # groups than it found tall people, so it is off unless people fill much of the frame.
    score_threshold: float = 0.15  # the tracker treats 0.15-0.3 as weak (ByteTrack's second round)
    tiles: tuple[int, int] = (3, 2)  # columns, rows; (1, 1) = whole frame only
    # the columns chosen for the rows so that tiles come out closest to square (a 4:3 frame 3x2, a
    # 16:9 one 4x2): the network's input is square, and a stretched tile squeezes a person's width
    square_tiles: bool = False
    overlap: float = 0.25
    whole_frame: bool = False  # also run once on the whole frame (tall people)
    nms_iou: float = 0.5
    nms_ios: float = 0.8
    min_height_px: float = 20.0
    max_aspect: float = 1.2  # width / height above which a box is not a standing/walking person
    flip: bool = False  # also run every view mirrored and fuse the passes (WBF): better, 2x the cost
    fuse_iou: float = 0.55  # WBF's clustering IoU (flip only)
    # selective flip (flip only): 0 = mirror every view; k > 0 = mirror at most k views, those with
    # the most first-pass boxes scoring below `flip_below` (where the detector is unsure), none when
    # no view has such a box; boxes outside the mirrored views keep their first-pass score
    flip_views: int = 0
    flip_below: float = 0.6
    # reuse across frames (a video's frames in order, gcs.perception.Perception): a view that no box
    # found in the last frame (by any view) reaches into runs only every `empty_view_stride`-th
    # frame (1 = every view every frame); once a box reaches into it, it runs every frame again
    empty_view_stride: int = 1


class PersonDetector:
    """`detect(image_bgr) -> list[Detection]` in the image's pixels."""

    def __init__(self, model: str | Path = "ssdlite_person", config: DetectorConfig | None = None,
                 *, threads: int = 1) -> None:
        from fusion.models import load_session

        self.config = config or DetectorConfig()
        self._session = load_session(model, threads=threads)
        self._input = self._session.get_inputs()[0].name
        self._outputs = ["detection_scores:0", "detection_boxes:0"]

    def grid(self, width_px: int, height_px: int) -> tuple[int, int]:
        """(columns, rows) of the tiles for a frame of this size."""
        c = self.config
        cols, rows = c.tiles
        if c.square_tiles and c.tiles != (1, 1):
            th = height_px / (rows - (rows - 1) * c.overlap)
            cols = min(range(1, 9), key=lambda k: abs(math.log(width_px / (k - (k - 1) * c.overlap) / th)))
        return cols, rows

    def views(self, width_px: int, height_px: int) -> list[tuple[int, int, int, int]]:
        c = self.config
        grid = self.grid(width_px, height_px)
        v = tile_grid(width_px, height_px, *grid, c.overlap) if grid != (1, 1) else []
        if c.whole_frame or not v:
            v.append((0, 0, width_px, height_px))
        return v

    def detect_views(self, image_bgr: np.ndarray, views: Sequence[tuple[int, int, int, int]],
                     *, flip: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Raw boxes (n, 4) and scores from the given views, in frame pixels, before NMS.

        `flip` runs each view mirrored left-right (boxes are mapped back to the unmirrored frame).
        """
        import cv2

        all_boxes, all_scores = [], []
        for x1, y1, x2, y2 in views:
            crop = image_bgr[y1:y2, x1:x2]
            if flip:
                crop = crop[:, ::-1]
            inp = cv2.resize(crop, (INPUT_PX, INPUT_PX), interpolation=cv2.INTER_LINEAR)
            inp = np.ascontiguousarray(inp[:, :, ::-1])[None]
            scores, boxes = self._session.run(self._outputs, {self._input: inp})
            keep = scores[0] >= self.config.score_threshold
            b = boxes[0][keep]  # normalised (ymin, xmin, ymax, xmax)
            if flip:
                b = np.stack([b[:, 0], 1.0 - b[:, 3], b[:, 2], 1.0 - b[:, 1]], -1)
            w, h = x2 - x1, y2 - y1
            all_boxes.append(np.stack([x1 + b[:, 1] * w, y1 + b[:, 0] * h,
                                       x1 + b[:, 3] * w, y1 + b[:, 2] * h], -1))
            all_scores.append(scores[0][keep])
        if not all_boxes:
            return np.zeros((0, 4)), np.zeros(0)
        return np.concatenate(all_boxes), np.concatenate(all_scores)

    def _nms_pass(self, boxes: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        boxes = np.asarray(boxes, float).reshape(-1, 4)
        scores = np.asarray(scores, float).reshape(-1)
        w = boxes[:, 2] - boxes[:, 0]
        h = boxes[:, 3] - boxes[:, 1]
        ok = (h >= c.min_height_px) & (w <= c.max_aspect * h)
        boxes, scores = boxes[ok], scores[ok]
        keep = nms(boxes, scores, iou_threshold=c.nms_iou, ios_threshold=c.nms_ios)
        return boxes[keep], scores[keep]

    def flip_selection(self, view_scores: Sequence[np.ndarray]) -> list[int]:
        """Which views the mirrored pass runs on, given each view's first-pass raw scores."""
        c = self.config
        if not c.flip:
            return []
        if c.flip_views <= 0:
            return list(range(len(view_scores)))
        unsure = [int(np.count_nonzero(np.asarray(s) < c.flip_below)) for s in view_scores]
        order = sorted((i for i, n in enumerate(unsure) if n > 0), key=lambda i: (-unsure[i], i))
        return sorted(order[:c.flip_views])

    def merge(self, boxes: np.ndarray, scores: np.ndarray,
              flipped: tuple[np.ndarray, np.ndarray] | None = None,
              flipped_views: Sequence[tuple[int, int, int, int]] | None = None) -> list[Detection]:
        """Size filter and NMS of one pass's raw boxes; with `flipped` (the mirrored pass's raw
        boxes and scores) both passes are NMS-merged, fused by WBF, and fused boxes scoring below
        the threshold dropped. `flipped_views` (when the mirrored pass covered only these views):
        first-pass boxes centred outside all of them are kept as they are, not fused."""
        c = self.config
        boxes, scores = self._nms_pass(boxes, scores)
        if flipped is not None:
            inside = np.ones(len(boxes), bool)
            if flipped_views is not None:
                cx, cy = (boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2
                inside[:] = False
                for x1, y1, x2, y2 in flipped_views:
                    inside |= (cx >= x1) & (cx < x2) & (cy >= y1) & (cy < y2)
            fb, fs = weighted_box_fusion([(boxes[inside], scores[inside]), self._nms_pass(*flipped)],
                                         iou_threshold=c.fuse_iou)
            boxes = np.concatenate([fb.reshape(-1, 4), boxes[~inside]])
            scores = np.concatenate([fs.reshape(-1), scores[~inside]])
            keep = nms(boxes, scores, iou_threshold=c.nms_iou, ios_threshold=c.nms_ios)
            keep = keep[scores[keep] >= c.score_threshold]
            boxes, scores = boxes[keep], scores[keep]
        return [Detection(tuple(float(v) for v in b), float(s)) for b, s in zip(boxes, scores)]

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        if not isinstance(image_bgr, np.ndarray) or image_bgr.ndim != 3 or image_bgr.shape[2] != 3 \
                or image_bgr.dtype != np.uint8:
            raise ValueError("detect() expects a BGR uint8 image of shape (H, W, 3), got "
                             f"{getattr(image_bgr, 'shape', type(image_bgr))} "
                             f"{getattr(image_bgr, 'dtype', '')}")
        h, w = image_bgr.shape[:2]
        views = self.views(w, h)
        per_view = [self.detect_views(image_bgr, [v]) for v in views]
        return self.merge_views(image_bgr, views, per_view,
                                lambda vs: self.detect_views(image_bgr, vs, flip=True))

    def merge_views(self, image_bgr: np.ndarray, views: Sequence[tuple[int, int, int, int]],
                    per_view: Sequence[tuple[np.ndarray, np.ndarray]], run_flipped) -> list[Detection]:
        """The first pass's per-view raw results -> detections: picks the views to mirror
        (`flip_selection`), runs them through `run_flipped(views) -> (boxes, scores)`, merges."""
        boxes = np.concatenate([b.reshape(-1, 4) for b, _ in per_view]) if per_view else np.zeros((0, 4))
        scores = np.concatenate([s.reshape(-1) for _, s in per_view]) if per_view else np.zeros(0)
        sel = self.flip_selection([s for _, s in per_view])
        if not sel:
            return self.merge(boxes, scores)
        fviews = [views[i] for i in sel]
        partial = None if len(sel) == len(views) else fviews
        return self.merge(boxes, scores, run_flipped(fviews), partial)
