"""The station's posture chain on PETS09-S2L1, for `gcs eval fusion-pets --video-postures models`.

Video: MoveNet (the station's pose model, fusion.pose) on every box of the tracks, one crop per
track and frame as gcs/perception.py does, cached once per video + tracks + pose model in the
cache folder (`pets09/pose_<hash>.npz`); the skeletons then go through the station's own
fusion.posture_engine.PostureEngine with the committed video posture model, one emission every
0.5 s as the posture stage makes them. A frame's label is that of the track's last emission at or
before the frame.

Watch: each ground-truth person's trajectory becomes a motion script for the human simulator
(drivers.sim.human: walk along the trajectory where it moves, stand where it does not), whose
left-wrist IMU (drivers.sim.imu, a decent watch's noise) goes through the same PostureEngine with
the committed watch posture model. That is the simulator's gait, not a real wrist: the labels carry
the model's errors on our simulated arm swing, which the watch model's training partly saw.
"""
from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path

import numpy as np

from fusion.models import model_path, sha256_file

PERIOD_S = 0.5  # the station's posture_period_s
CACHE_VERSION = "1"  # bump when what is cached (crops, order) changes


def _boxes_xyxy(rows: np.ndarray) -> np.ndarray:
    return np.stack([rows[:, 2], rows[:, 3], rows[:, 2] + rows[:, 4], rows[:, 3] + rows[:, 5]], axis=1)


def pose_cache_key(video: Path, tracks: np.ndarray, variant: str, max_frames: int | None) -> str:
    """A hash of everything the skeletons depend on: the video's bytes, the tracks' frames, ids and
    boxes, the pose model's bytes and its variant."""
    from fusion.pose import VARIANTS

    h = hashlib.sha256()
    for part in (CACHE_VERSION, sha256_file(video), sha256_file(model_path(VARIANTS[variant][0])), variant,
                 str(max_frames)):
        h.update(part.encode() + b"\0")
    h.update(np.ascontiguousarray(tracks[:, :6], np.float64).tobytes())
    return h.hexdigest()[:20]


def track_keypoints(video: Path, tracks: np.ndarray, *, variant: str = "lightning",
                    max_frames: int | None = None, cache: Path | None = None,
                    progress=print) -> tuple[np.ndarray, dict]:
    """(keypoints (len(tracks), 17, 3) in frame pixels, one per row of `tracks`; info).

    Rows are MOTChallenge (frame from 1, id, x, y, w, h, ...). Rows past `max_frames` get zeros
    (every joint missing). `info` says whether the cache answered and the pose model's cost."""
    from drivers.datasets import cache_dir
    from drivers.video import FileSource
    from fusion.pose import PoseEstimator

    key = pose_cache_key(video, tracks, variant, max_frames)
    path = (cache or cache_dir("pets09")) / f"pose_{variant}_{key}.npz"
    if path.is_file():
        with np.load(path) as z:
            kp = z["keypoints"]
        if kp.shape == (len(tracks), 17, 3):
            return kp, {"cached": True, "path": str(path)}
    pose = PoseEstimator(variant, threads=1)
    kp = np.zeros((len(tracks), 17, 3), np.float32)
    frames = tracks[:, 0].astype(int)
    crops, cpu = 0, 0.0
    progress(f"MoveNet {variant} on every track box of {video.name} (once; cached in {path}) ...")
    w0 = time.monotonic()
    src = FileSource(video)
    try:
        for n, frame in enumerate(src.frames(), start=1):
            if max_frames is not None and n > max_frames:
                break
            rows = np.flatnonzero(frames == n)
            if not len(rows):
                continue
            c0 = time.process_time()
            kp[rows] = pose.estimate(frame.image, [tuple(b) for b in _boxes_xyxy(tracks[rows])])
            cpu += time.process_time() - c0
            crops += len(rows)
    finally:
        src.close()
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, keypoints=kp)
    tmp.replace(path)  # another run may read the cache meanwhile: never a half-written file
    return kp, {"cached": False, "path": str(path), "crops": crops,
                "cpu_ms_per_crop": 1e3 * cpu / max(crops, 1), "wall_s": time.monotonic() - w0}


def video_postures(tracks: np.ndarray, keypoints: np.ndarray, fps: float, *, engine=None,
                   period_s: float = PERIOD_S) -> dict[tuple[int, str], tuple[str, tuple]]:
    """(frame, "v<id>") -> (label, probs) of the track's last PostureEngine emission at or before
    that frame ("unknown", () until its first full window)."""
    from fusion.types import Frame, TrackSnapshot
    from gcs.stages.posture import load_engine

    engine = engine or load_engine({"posture": {"threads": 1}})
    empty = np.zeros((1, 1, 3), np.uint8)
    frames = tracks[:, 0].astype(int)
    boxes = _boxes_xyxy(tracks)
    latest: dict[str, tuple[str, tuple]] = {}
    out: dict[tuple[int, str], tuple[str, tuple]] = {}
    next_emit = 0.0
    for f in np.unique(frames):
        t = (f - 1) / fps
        while next_emit < t - 1e-9:  # the emissions due before this frame arrived
            for e in engine.estimate():
                if e.src == "video":
                    latest[e.subject_id] = (e.posture, e.probs)
            next_emit += period_s
        rows = np.flatnonzero(frames == f)
        snaps = [TrackSnapshot(f"v{int(tracks[i, 1])}", tuple(map(float, boxes[i])), 1.0, 1, 1, 0,
                               keypoints=keypoints[i]) for i in rows]
        engine.add_tracks(Frame(int(f), t, t, empty, None), snaps)
        if abs(next_emit - t) <= 1e-9:
            for e in engine.estimate():
                if e.src == "video":
                    latest[e.subject_id] = (e.posture, e.probs)
            next_emit += period_s
        for s in snaps:
            out[(int(f), s.track_id)] = latest.get(s.track_id, ("unknown", ()))
    return out


def trajectory_motion(t_s: np.ndarray, en_m: np.ndarray, *, walk_m_s: float, seed: int):
    """A drivers.sim.human Motion that walks the trajectory where it moves faster than `walk_m_s`
    (over 1 s) and stands elsewhere, in step with `t_s` (world time)."""
    from scipy.ndimage import gaussian_filter1d

    from drivers.sim import human as H

    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1.0
    es, ns = (gaussian_filter1d(x, 0.5 / dt, mode="nearest") for x in (en_m[:, 0], en_m[:, 1]))
    k = max(1, int(round(1.0 / dt)))
    j = np.maximum(np.arange(len(t_s)) - k, 0)
    span = np.maximum(t_s - t_s[j], 1e-6)
    moving = np.hypot(es - es[j], ns - ns[j]) / span > walk_m_s
    moving[0] = False
    ramp = 0.7  # drivers.sim.human's walk eases in and out over this long
    script, now, i = [], float(t_s[0]), 0
    heading0 = 0.0
    while i < len(t_s) - 1:
        e = i
        while e + 1 < len(t_s) and moving[e + 1] == moving[i]:
            e += 1
        end = float(t_s[min(e + 1, len(t_s) - 1)])
        dur = end - now
        if moving[i] and dur > ramp + 0.3:
            idx = np.unique(np.r_[np.arange(i, e + 1, max(1, k // 2)), min(e + 1, len(t_s) - 1)])
            pts = np.stack([es[idx], ns[idx]], axis=1)
            length = float(np.sum(np.hypot(*np.diff(np.vstack([[es[i], ns[i]], pts]), axis=0).T)))
            if length > 0.2:
                if not script:
                    heading0 = math.degrees(math.atan2(pts[-1, 0] - es[i], pts[-1, 1] - ns[i]))
                script.append(H.walk(*map(tuple, pts), speed_m_s=length / (dur - ramp)))
                now = end
                i = e + 1
                continue
        if dur > 0:
            script.append(H.stand(dur))
            now = end
        i = e + 1
    return H.simulate_person(script or [H.stand(1.0)], start_en_m=(float(es[0]), float(ns[0])),
                             heading_deg=heading0, seed=seed, t0_s=float(t_s[0]), until_s=float(t_s[-1]))


def watch_postures(trajs: dict, *, walk_m_s: float, seed: int, engine=None, period_s: float = PERIOD_S
                   ) -> dict[int, tuple[np.ndarray, list[str], list[tuple]]]:
    """person -> (emission times, labels, probs): the watch posture model on the left-wrist IMU the
    human simulator makes for each trajectory (world time; no clock error: fusion-pets adds its own)."""
    from drivers.sim.imu import Impairments, watch_imu
    from gcs.stages.posture import load_engine

    engine = engine or load_engine({"posture": {"threads": 1}})
    engine.video = None
    imp = Impairments(rate_hz=50.0)
    batches = []
    for p, (t, en) in trajs.items():
        if len(t) < 2:
            continue
        m = trajectory_motion(t, en, walk_m_s=walk_m_s, seed=int(seed) * 1000 + int(p))
        stream = watch_imu(m, "left", imp, watch_id=str(p), seed=int(seed) * 1000 + int(p))
        batches += stream.batches(seed=int(p))
    batches.sort(key=lambda x: x[0])
    out: dict[int, tuple[list, list, list]] = {}
    if not batches:
        return {}
    t_emit, bi = 0.0, 0
    end = batches[-1][0] + period_s
    while t_emit <= end:
        while bi < len(batches) and batches[bi][0] <= t_emit:
            engine.add_imu(batches[bi][1])
            bi += 1
        for e in engine.estimate():
            if e.src == "watch":
                ts, labs, probs = out.setdefault(int(e.subject_id), ([], [], []))
                ts.append(t_emit)
                labs.append(e.posture)
                probs.append(e.probs)
        t_emit = round(t_emit + period_s, 9)
    return {p: (np.array(ts), labs, probs) for p, (ts, labs, probs) in out.items()}


def at(times: np.ndarray, labels: list, probs: list, t_s: float) -> tuple[str, tuple]:
    """The last emission at or before t_s ("unknown", () before the first)."""
    k = int(np.searchsorted(times, t_s + 1e-9, side="right")) - 1
    return (labels[k], probs[k]) if k >= 0 else ("unknown", ())


# ---------------------------------------------------------------- video models that never saw the person

def held_out_video_models(*, cache: Path | None = None, progress=print) -> dict[int, Path]:
    """fold -> a video posture model trained without that fold's PETS09 people.

    The committed model is fold 0's (`gcs train video` holds fold 0 out); folds 1 and 2 are
    trained once with the committed model's own training settings (posture_video.json) and cached,
    keyed by those settings and the training code."""
    import json

    from drivers.datasets import cache_dir
    from fusion.video_posture import DEFAULT_MODEL
    from gcs.lab.posture_data import PETS_FOLDS

    cfg = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())["config"]
    committed = int(cfg.get("real_test_fold", 0))
    root = Path(__file__).resolve().parents[3]
    h = hashlib.sha256(json.dumps({k: cfg[k] for k in ("seed", "frames", "rate_hz", "pca", "epochs", "lr", "batch",
                                                       "people", "views", "low_views")}, sort_keys=True).encode())
    for src in ("gcs/lab/training/video.py", "gcs/lab/posture_data.py", "fusion/video_posture.py"):
        h.update(sha256_file(root / src).encode())
    out = {committed: DEFAULT_MODEL}
    for fold in range(PETS_FOLDS):
        if fold == committed:
            continue
        path = (cache or cache_dir("pets09")) / f"posture_video_fold{fold}_{h.hexdigest()[:16]}.onnx"
        if not path.is_file():
            progress(f"training a video posture model without PETS09 fold {fold} (once; cached in {path}) ...")
            _train_fold(cfg, fold, path)
        out[fold] = path
    return out


def _train_fold(cfg: dict, fold: int, path: Path) -> None:
    from gcs.lab.posture_data import video_splits
    from gcs.lab.training._common import export_onnx, limit_threads
    from gcs.lab.training.video import fit

    limit_threads(1)
    tr, va, _ = video_splits(seed=int(cfg["seed"]), n_frames=int(cfg["frames"]), rate_hz=float(cfg["rate_hz"]),
                             train_people=int(cfg["people"]), views=int(cfg["views"]),
                             low_views=float(cfg["low_views"]), real_test_fold=fold)
    model, _, k, example = fit(tr, va, pca=int(cfg["pca"]), epochs=int(cfg["epochs"]), lr=float(cfg["lr"]),
                               batch=int(cfg["batch"]), seed=int(cfg["seed"]), quiet=True)
    tmp = path.with_suffix(".tmp.onnx")
    export_onnx(model, example, tmp, input_name="features",
                metadata={"frames": str(cfg["frames"]), "rate_hz": str(int(cfg["rate_hz"])), "min_score": "0.2",
                          "pca": str(k)})
    tmp.replace(path)


def held_out_video_postures(tracks: np.ndarray, keypoints: np.ndarray, fps: float, gt: np.ndarray,
                            models: dict[int, Path]) -> dict[tuple[int, str], tuple[str, tuple]]:
    """video_postures where each observation's label comes from the model whose training never saw
    the person the track follows there (the ground truth says who; a false track's from the
    committed model). Every model runs on every track, so a track's windows are the same for all."""
    from fusion.video_posture import DEFAULT_MODEL
    from gcs.lab.evals.fusion_pets import frame_match
    from gcs.lab.posture_data import pets_fold
    from gcs.stages.posture import load_engine

    per_fold = {f: video_postures(tracks, keypoints, fps,
                                  engine=load_engine({"posture": {"threads": 1, "video_model": str(p)}}))
                for f, p in models.items()}
    default = next(f for f, p in models.items() if p == DEFAULT_MODEL)
    gt = gt[gt[:, 6] != 0]
    ids = np.unique(gt[:, 1])
    fold = dict(zip(ids.astype(int).tolist(), pets_fold(ids, ids).tolist()))
    out = dict(per_fold[default])
    for f in np.unique(tracks[:, 0]).astype(int):
        tr = tracks[tracks[:, 0] == f]
        for i, person in frame_match(tr, gt[gt[:, 0] == f]).items():
            key = (f, f"v{int(tr[i, 1])}")
            out[key] = per_fold[fold[person]][key]
    return out
