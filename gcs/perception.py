"""The video perception stack as the station runs it: detector -> tracker -> pose, on both cores.

`Perception.process(image, ego_motion=None) -> list[TrackSnapshot]` for one frame, in frame order.
Inside, the detector's tiles and the pose crops are spread over a pool of `threads` workers (the
onnxruntime sessions release the GIL and are safe to call from several threads), DeepSORT's
appearance features are computed for the detections, and every reported track gets its skeleton
(COCO-17, frame pixels) attached — to its snapshot and to the live track's history, where the
posture stage reads it (`perception.tracker.track(id).skeletons`).

Used by `gcs track`, `gcs bench tracking` and the station stage gcs/stages/perception.py.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusion.detect import DetectorConfig, PersonDetector
from fusion.fixed_lag import FixedLagParams
from fusion.trackers import TRACKERS, make_tracker, needs_appearance
from fusion.types import CameraPose, Detection, TrackSnapshot


# The station's tracker settings over SortParams' textbook defaults; chosen on PETS09-S2L1 frames
# 1-397; the colour gate, adoption and the recovery radius at gap 0 (one box height: at ~1-3 fps a
# walker moves most of one between frames) also on a recorded run of the demo world (docs/perception.md);
# the gallery of deleted tracks (fusion/sort.py step 3c) on a recorded demo run and PETS09-S2L1, where it
# must not fire among look-alikes (docs/perception.md, "Ids in the demo").
TRACKER_DEFAULTS: dict[str, Any] = {"high_score": 0.3, "iou_threshold": 0.2, "low_iou_threshold": 0.3,
                                    "recover_max_app": 0.12, "recover_r0": 1.0, "report_box": "detection",
                                    "report_lost": 1, "report_size": 7, "match_max_app": 0.2,
                                    "adopt_on_confirm": True, "reid_max_app": 0.1, "reid_margin": 0.1}


# The station's live detector: the flip pass (WBF) on at most the 2 tiles with the most boxes
# scoring below 0.6, and tiles no box reached into re-checked every other frame: close to the full
# flip's accuracy for a fraction of its network runs (docs/perception.md has the figures, chosen on
# PETS09-S2L1 frames 1-397); square tiles (3x2 on PETS's 4:3 frames as before, 4x2 on the demo's 16:9),
# chosen on a recorded demo run.
LIVE_DETECTOR = DetectorConfig(flip=True, flip_views=2, empty_view_stride=2, square_tiles=True)


# The fixed-lag output's settings (fusion/fixed_lag.py): 3 frames = 0.43 s at PETS09's 7 fps;
# chosen on PETS09-S2L1 frames 1-397 (docs/perception.md).
FIXED_LAG = FixedLagParams(lag=3, report_lost=0)
# ... and the tracker under it: a track confirmed one frame later costs nothing once the frames
# before confirmation are reported anyway, and drops more of the short false tracks
FIXED_LAG_TRACKER: dict[str, Any] = {"n_init": 4}


def fixed_lag_tracker(lag: int) -> dict[str, Any]:
    """FIXED_LAG_TRACKER for a lag of `lag` frames: a later confirmation only where the lag
    still reaches back to the track's first frame (n_init - 1 <= lag), else TRACKER_DEFAULTS'."""
    return dict(FIXED_LAG_TRACKER) if lag >= FIXED_LAG_TRACKER["n_init"] - 1 else {}


@dataclass(frozen=True)
class PerceptionConfig:
    tracker: str = "sort"
    # detections scoring 0.15-0.3 only extend existing tracks (ByteTrack's second round, at IoU
    # >= 0.3); the first round accepts IoU >= 0.2 (people move far between frames at ~7 fps)
    tracker_params: dict[str, Any] = field(default_factory=lambda: dict(TRACKER_DEFAULTS))
    detector: DetectorConfig = LIVE_DETECTOR
    pose: str | None = "lightning"  # "lightning", "thunder" or None (no skeletons)
    threads: int = 2
    id_prefix: str = ""

    @staticmethod
    def from_settings(cfg: dict) -> "PerceptionConfig":
        """From the station configuration: `tracker.name` and the optional `perception` table."""
        p = dict(cfg.get("perception", {}))
        det_fields = {f.name for f in dataclasses.fields(DetectorConfig)}
        det = {k: (tuple(v) if isinstance(v, list) else v) for k, v in p.pop("detector", {}).items()}
        bad = set(det) - det_fields
        if bad:
            raise ValueError(f"perception.detector: unknown setting(s) {sorted(bad)}; "
                             f"known: {', '.join(sorted(det_fields))}")
        pose = p.get("pose", "lightning")
        return PerceptionConfig(
            tracker=cfg.get("tracker", {}).get("name", "sort"),
            tracker_params={**TRACKER_DEFAULTS, **p.get("tracker_params", {})},
            detector=dataclasses.replace(LIVE_DETECTOR, **det),
            pose=None if pose in ("", "none", None) else pose,
            threads=int(p.get("threads", 2)),
            id_prefix=str(p.get("id_prefix", "")),
        )


class Perception:
    def __init__(self, config: PerceptionConfig | None = None) -> None:
        from fusion.embed import AppearanceEmbedder
        from fusion.pose import PoseEstimator

        self.config = c = config or PerceptionConfig()
        if c.tracker not in TRACKERS:
            raise ValueError(f"unknown tracker '{c.tracker}'; valid names: {', '.join(TRACKERS)}")
        self.detector = PersonDetector(config=c.detector)
        self.embedder = AppearanceEmbedder(threads=c.threads) if needs_appearance(c.tracker) else None
        self.pose = PoseEstimator(c.pose) if c.pose else None
        self.tracker = make_tracker(c.tracker, id_prefix=c.id_prefix, **c.tracker_params)
        # SORT's lost-track recovery and colour gate compare colour descriptors carried in Detection.embedding
        self.colour = self.embedder is None and (getattr(self.tracker.params, "recover_max_app", 0) > 0
                                                 or getattr(self.tracker.params, "match_max_app", 0) > 0)
        self._pool = ThreadPoolExecutor(max(1, c.threads), thread_name_prefix="perception")
        self.frames = 0
        self.detections = 0
        self.view_runs = 0  # detector network runs (first pass and mirrored)
        self._views: list | None = None  # the views of the last frame, and for each view
        self._idle: list[int] = []  # frames each view was skipped while idle (-1: busy, runs next frame)

    def close(self) -> None:
        self._pool.shutdown(wait=True)

    def __enter__(self) -> "Perception":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _split(self, items: list) -> list[list]:
        n = max(1, min(self.config.threads, len(items)))
        return [items[i::n] for i in range(n)]

    def detect(self, image: np.ndarray) -> list[Detection]:
        h, w = image.shape[:2]
        views = self.detector.views(w, h)
        c = self.detector.config
        if views != self._views:  # first frame, or the stream changed size
            self._views, self._idle = views, [-1] * len(views)
        stride = max(1, c.empty_view_stride)
        run = [i for i, k in enumerate(self._idle) if k < 0 or k + 1 >= stride]

        def spread(jobs):  # [(view, flip)] over the pool -> raw (boxes, scores) per job, in order
            idx = self._split(list(range(len(jobs))))
            out: list = [None] * len(jobs)
            runs = self._pool.map(
                lambda ii: [self.detector.detect_views(image, [jobs[i][0]], flip=jobs[i][1]) for i in ii],
                idx)
            for ii, res in zip(idx, runs):
                for i, r in zip(ii, res):
                    out[i] = r
            return out

        def cat(got):
            return (np.concatenate([b.reshape(-1, 4) for b, _ in got]),
                    np.concatenate([s.reshape(-1) for _, s in got]))

        def record(first):  # the first pass's raw results of the views run -> one per view
            none = (np.zeros((0, 4)), np.zeros(0))
            out = [none] * len(views)
            for i, r in zip(run, first):
                out[i] = r
            # a view is busy when any box found (by any view) reaches into it: a person straddling
            # two tiles keeps both running, so the one box that holds them whole is never missing
            found = np.concatenate([b.reshape(-1, 4) for b, _ in first]) if first else np.zeros((0, 4))
            for i, (x1, y1, x2, y2) in enumerate(views):
                busy = bool(np.any((found[:, 0] < x2) & (found[:, 2] > x1) & (found[:, 1] < y2)
                                   & (found[:, 3] > y1)))
                self._idle[i] = -1 if busy else (0 if i in run else self._idle[i] + 1)
            self.view_runs += len(run)
            return out

        def mirrored(vs):
            self.view_runs += len(vs)
            return cat(spread([(v, True) for v in vs]))

        if c.flip and c.flip_views <= 0:  # every view mirrored: both passes in one round
            sel = [views[i] for i in run]
            got = spread([(v, False) for v in sel] + [(v, True) for v in sel])
            self.view_runs += len(sel)
            per_view = record(got[:len(sel)])
            return self.detector.merge_views(image, views, per_view,
                                             lambda _vs: cat(got[len(sel):]) if sel else
                                             (np.zeros((0, 4)), np.zeros(0)))
        per_view = record(spread([(views[i], False) for i in run]))
        return self.detector.merge_views(image, views, per_view, mirrored)

    def process(self, image: np.ndarray, *, ego_motion: np.ndarray | None = None,
                detections: list[Detection] | None = None) -> list[TrackSnapshot]:
        """One frame. `detections` replaces the detector (MOTChallenge's public-detection protocol)."""
        return self.track_frame(image, self.detect_frame(image, detections), ego_motion=ego_motion)

    def detect_frame(self, image: np.ndarray, detections: list[Detection] | None = None
                     ) -> list[Detection]:
        """Stage 1 (needs no tracker state, so it may run ahead): detections with appearance."""
        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 \
                or image.dtype != np.uint8:
            raise ValueError("perception expects a BGR uint8 image (H, W, 3), got "
                             f"{getattr(image, 'shape', type(image))}")
        dets = self.detect(image) if detections is None else list(detections)
        if self.embedder is not None and dets:
            feats = self.embedder.embed(image, [d.box_xyxy for d in dets])
            dets = [dataclasses.replace(d, embedding=f) for d, f in zip(dets, feats)]
        elif self.colour and dets:
            from fusion.tracklets import colour_descriptor

            dets = [dataclasses.replace(d, embedding=colour_descriptor(image, d.box_xyxy)) for d in dets]
        return dets

    def track_frame(self, image: np.ndarray, dets: list[Detection], *,
                    ego_motion: np.ndarray | None = None) -> list[TrackSnapshot]:
        """Stage 2, in frame order: tracker update, then pose on every reported track."""
        snaps = self.tracker.update(dets, ego_motion=ego_motion)
        self.frames += 1
        self.detections += len(dets)
        if self.pose is None or not snaps:
            return snaps
        return self._attach_pose(image, snaps)

    def _attach_pose(self, image: np.ndarray, all_snaps: list[TrackSnapshot]) -> list[TrackSnapshot]:
        # pose only where the person was seen this frame (a track reported through a short gap is
        # at its predicted box, where the crop may show someone else or the occluder)
        lost = [s for s in all_snaps if s.time_since_update > 0]
        snaps = [s for s in all_snaps if s.time_since_update == 0]
        if not snaps:
            return all_snaps
        crops, windows = self.pose.crops(image, [s.box_xyxy for s in snaps])
        idx = self._split(list(range(len(snaps))))
        parts = self._pool.map(
            lambda ii: (ii, self.pose.run_crops([crops[i] for i in ii], [windows[i] for i in ii])), idx)
        kps = np.zeros((len(snaps), 17, 3), np.float32)
        for ii, k in parts:
            kps[ii] = k
        out = []
        for s, k in zip(snaps, kps):
            self.tracker.attach_pose(s.track_id, k)
            out.append(dataclasses.replace(s, keypoints=k))
        return out + [dataclasses.replace(s, keypoints=None) for s in lost]


def track_video(source: Iterator, perception: Perception, *, max_frames: int | None = None,
                detections: dict[int, list[Detection]] | None = None,
                on_tracked: Callable[[Any, list[TrackSnapshot]], None] | None = None
                ) -> Iterator[tuple[int, list[TrackSnapshot]]]:
    """(frame number, snapshots) for each Frame of an iterator (a VideoSource's `frames()`).

    Pipelined: frame k+1's detection runs in a worker while frame k is tracked and posed, so both
    cores stay busy through the serial parts. The frame number is the source's `seq` (a file's
    decoder frame number from 1), so frames a source skipped as corrupt leave a gap instead of
    shifting every later frame. `on_tracked(frame, snapshots)` is called right after each frame's
    tracker update (e.g. `fusion.tracklets.TrackRecorder.observe` for the offline post-processing).
    """
    ahead = ThreadPoolExecutor(1, thread_name_prefix="perception-ahead")
    pending = None
    try:
        for n, frame in enumerate(source, start=1):
            if max_frames is not None and n > max_frames:
                break
            given = None if detections is None else detections.get(frame.seq, [])
            fut = ahead.submit(perception.detect_frame, frame.image, given)
            if pending is not None:
                yield pending[0].seq, _tracked(perception, *pending, on_tracked)
            pending = (frame, fut)
        if pending is not None:
            yield pending[0].seq, _tracked(perception, *pending, on_tracked)
    finally:
        ahead.shutdown(wait=True, cancel_futures=True)


def _tracked(perception: Perception, frame, fut, on_tracked) -> list[TrackSnapshot]:
    snaps = perception.track_frame(frame.image, fut.result())
    if on_tracked is not None:
        on_tracked(frame, snaps)
    return snaps


def track_video_offline(source: Iterator, perception: Perception, *, max_frames: int | None = None,
                        detections: dict[int, list[Detection]] | None = None,
                        stitch: bool = True, max_gap: int = 10,
                        on_frame: Callable[[int, list[TrackSnapshot]], None] | None = None
                        ) -> list[str]:
    """The whole video through `track_video`, then the offline post-processing of
    fusion.tracklets (stitching unless `stitch` is False, interpolation of gaps up to `max_gap`
    frames); returns the MOTChallenge rows. `on_frame(frame_no, snapshots)` sees the online
    output as it goes. Not causal: for files (gcs track, gcs bench tracking), not the station."""
    from fusion.tracklets import TrackRecorder, mot_rows, postprocess

    rec = TrackRecorder()
    for frame_no, snaps in track_video(
            source, perception, max_frames=max_frames, detections=detections,
            on_tracked=lambda frame, _s: rec.observe(frame.seq, perception.tracker, frame.image)):
        if on_frame is not None:
            on_frame(frame_no, snaps)
    return mot_rows(postprocess(rec.tracklets(), max_gap=max_gap, do_stitch=stitch))


def track_video_fixed_lag(source: Iterator, perception: Perception, *, lag: Any = None,
                          max_frames: int | None = None,
                          detections: dict[int, list[Detection]] | None = None
                          ) -> Iterator[tuple[int, list[TrackSnapshot]]]:
    """`track_video` through fusion.fixed_lag: each frame's tracks `lag.lag` frames late, with the
    frames before confirmation and the gaps that closed since (causal; FIXED_LAG by default)."""
    from fusion.fixed_lag import FixedLagOutput

    out = FixedLagOutput(lag if lag is not None else FIXED_LAG, id_prefix=perception.tracker.id_prefix)
    ready: list[tuple[int, list[TrackSnapshot]]] = []
    for _frame_no, _snaps in track_video(
            source, perception, max_frames=max_frames, detections=detections,
            on_tracked=lambda fr, snaps: ready.extend(out.observe(fr.seq, perception.tracker, snaps))):
        yield from ready
        ready.clear()
    yield from out.flush()


def ego_motion_from_poses(prev: CameraPose | None, cur: CameraPose | None) -> np.ndarray | None:
    """The image motion of the ground between two camera poses: 3x3 H, pixel_cur ~ H @ pixel_prev.

    Exact for points on the ground (people's feet), a close approximation for their box centres
    while the drone is well above them. None when either pose (or its intrinsics) is unknown.
    """
    from fusion.ground import ground_homography

    if prev is None or cur is None or (prev.intrinsics is None or cur.intrinsics is None):
        return None
    try:
        h = ground_homography(cur) @ np.linalg.inv(ground_homography(prev))
    except (np.linalg.LinAlgError, ValueError):
        return None
    if not np.all(np.isfinite(h)) or abs(h[2, 2]) < 1e-12:
        return None
    return h / h[2, 2]


def with_ground_positions(snaps: list[TrackSnapshot], camera: CameraPose | None
                          ) -> list[TrackSnapshot]:
    """Each track's foot point (bottom centre of its box) projected onto the ground, local ENU m."""
    from fusion.ground import foot_point, pixel_to_ground

    if camera is None or camera.intrinsics is None or not snaps:
        return snaps
    en = pixel_to_ground(camera, np.array([foot_point(s.box_xyxy) for s in snaps]))
    return [dataclasses.replace(s, ground_en_m=(float(e), float(n))) if np.isfinite([e, n]).all()
            else s for s, (e, n) in zip(snaps, en)]


def load_mot_detections(path, *, min_score: float = -np.inf) -> dict[int, list[Detection]]:
    """A MOTChallenge det.txt (frame, -1, left, top, width, height, score, ...) by frame number."""
    from pathlib import Path

    p = Path(path)
    if not p.exists():
        raise ValueError(f"detections file not found: {p}")
    try:
        rows = np.loadtxt(p, delimiter=",", ndmin=2)
    except ValueError as e:
        raise ValueError(f"{p}: not a MOTChallenge detections file ({e})") from None
    if rows.size and rows.shape[1] < 7:
        raise ValueError(f"{p}: MOTChallenge detections need 7 columns, found {rows.shape[1]}")
    out: dict[int, list[Detection]] = {}
    for r in rows:
        if r[6] >= min_score and r[4] > 0 and r[5] > 0:
            out.setdefault(int(r[0]), []).append(
                Detection((float(r[2]), float(r[3]), float(r[2] + r[4]), float(r[3] + r[5])), float(r[6])))
    return out


def mot_lines(frame_no: int, snaps: list[TrackSnapshot]) -> list[str]:
    """MOTChallenge rows: frame, id, left, top, width, height, conf, -1, -1, -1."""
    rows = []
    for s in snaps:
        x1, y1, x2, y2 = s.box_xyxy
        tid = int("".join(ch for ch in s.track_id if ch.isdigit()) or 0)
        rows.append(f"{frame_no},{tid},{x1:.2f},{y1:.2f},{x2 - x1:.2f},{y2 - y1:.2f},"
                    f"{s.score:.3f},-1,-1,-1")
    return rows
