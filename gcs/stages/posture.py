"""Station stage: bus "tracks" and "imu" -> sliding windows per track and per watch -> bus "posture".

Every `fusion.posture_period_s` (0.5 s) of station time, the stage classifies, in one onnxruntime
batch per side, the latest window of every live track (N frames of skeleton resampled to the video
model's rate) and of every watch (6 s of IMU resampled to 20 Hz), and publishes one
PostureEstimate per subject with the probabilities (POSTURES order):

  video  t_s = capture time of the track's newest frame (the video source's clock), subject = track id
  watch  t_s = watch-clock time of the newest sample in the window, subject = watch id

"unknown" (probs empty while a window is not full yet) when: the window is not full, the top
probability is below `min_confidence`, the skeletons are unusable (joints missing, no neck/hips),
the camera turned faster than `max_camera_rate_deg_s` during the window, the label contradicts the
body's uprightness in the ground frame under the newest frame's camera pose (a "fall" of a body
standing upright, a "stand"/"walk" of one far too short for where it stands: fusion.video_posture.
upright_evidence, for cameras at most 60° down with intrinsics), the IMU stream has gaps of
more than 10 % of the window, or the subject is switching posture (a new posture must be seen on two
emissions in a row — fusion.posture.PostureSmoother). A watch reads "fall" only after the impact
signature (fusion.wrist_fall: an impact, then lying still at a new tilt) and while it stays still.

`PostureEngine` holds the buffers and does the work without asyncio, so it can be tested and
replayed with any clock; `posture_stage` wires it to the bus.
"""
from __future__ import annotations

import asyncio
import logging
from collections import deque
from dataclasses import dataclass

import numpy as np

from fusion.posture import UNKNOWN, PostureSmoother
from fusion.types import CameraPose, Frame, ImuBatch, PostureEstimate, TrackSnapshot

log = logging.getLogger("gcs.stages.posture")

_MISSING = np.zeros((17, 3), np.float32)  # a track frame without keypoints: every joint missing


@dataclass
class _TrackBuf:
    t: deque  # capture times
    kp: deque  # (17, 3) arrays
    last_seen: float = 0.0


@dataclass
class _WatchBuf:
    rate_hz: float
    t: deque  # watch-clock time of each batch's first sample
    acc: deque  # (n, 3) arrays
    gyro: deque


class PostureEngine:
    def __init__(self, video_model=None, watch_model=None, *, max_camera_rate_deg_s: float = 30.0,
                 confirm: int = 2, track_timeout_s: float = 1.0) -> None:
        self.video = video_model
        self.watch = watch_model
        self.max_camera_rate_deg_s = max_camera_rate_deg_s
        self.track_timeout_s = track_timeout_s
        self.smoother = PostureSmoother(confirm=confirm)
        self.tracks: dict[str, _TrackBuf] = {}
        self.watches: dict[str, _WatchBuf] = {}
        self.camera: deque[tuple[float, float, float]] = deque(maxlen=256)  # (t, yaw, pitch)
        self.video_span_s = ((video_model.n_frames - 1) / video_model.rate_hz) if video_model else 2.6
        self.watch_span_s = 6.0
        self._last_frame_t = None
        self.camera_pose: CameraPose | None = None  # the newest frame's, for the ground-frame check

    # -------------------------------------------------------------- input
    def add_tracks(self, frame: Frame, tracks: list[TrackSnapshot]) -> None:
        t = float(frame.t_capture_s)
        self._last_frame_t = t
        cam: CameraPose | None = frame.camera
        if cam is not None:
            self.camera.append((t, cam.yaw_deg, cam.pitch_deg))
        self.camera_pose = cam
        keep = self.video_span_s + 1.0
        for tr in tracks:
            if tr.time_since_update > 0:
                continue  # a coasting track has no new skeleton for this frame
            buf = self.tracks.get(tr.track_id)
            if buf is None:
                buf = self.tracks[tr.track_id] = _TrackBuf(deque(), deque())
            kp = tr.keypoints if tr.keypoints is not None else _MISSING
            buf.t.append(t)
            buf.kp.append(np.asarray(kp, np.float32).reshape(17, 3))
            buf.last_seen = t
            while buf.t and buf.t[0] < t - keep:
                buf.t.popleft()
                buf.kp.popleft()
        for tid in [k for k, b in self.tracks.items() if t - b.last_seen > self.track_timeout_s]:
            del self.tracks[tid]
            self.smoother.forget("v:" + tid)

    def add_imu(self, batch: ImuBatch) -> None:
        if batch.n == 0 or not np.isfinite(batch.rate_hz) or batch.rate_hz <= 0:
            return
        buf = self.watches.get(batch.watch_id)
        if buf is None or abs(buf.rate_hz - batch.rate_hz) > 1e-6 or (buf.t and batch.t_watch_s < buf.t[-1] - 1.0):
            buf = self.watches[batch.watch_id] = _WatchBuf(batch.rate_hz, deque(), deque(), deque())
            self.smoother.forget("w:" + batch.watch_id)
            if self.watch is not None:
                self.watch.forget(batch.watch_id)
        if buf.t and batch.t_watch_s <= buf.t[-1]:
            return  # a duplicate or late batch (the link reorders before us; be safe)
        buf.t.append(float(batch.t_watch_s))
        buf.acc.append(np.asarray(batch.acc_m_s2, np.float32))
        buf.gyro.append(np.asarray(batch.gyro_rad_s, np.float32))
        end = batch.t_watch_s + batch.n / batch.rate_hz
        while buf.t and buf.t[0] < end - self.watch_span_s - 2.0:
            buf.t.popleft()
            buf.acc.popleft()
            buf.gyro.popleft()

    def forget_watch(self, watch_id: str) -> None:
        self.watches.pop(watch_id, None)
        self.smoother.forget("w:" + watch_id)
        if self.watch is not None:
            self.watch.forget(watch_id)

    # -------------------------------------------------------------- windows
    def _camera_stable(self, t0: float, t1: float) -> bool:
        pts = [(t, y, p) for t, y, p in self.camera if t0 - 0.1 <= t <= t1 + 0.1]
        if len(pts) < 2:
            return True
        a = np.array(pts)
        dt = np.diff(a[:, 0])
        ok = dt > 1e-6
        if not ok.any():
            return True
        dyaw = (np.diff(a[:, 1]) + 180.0) % 360.0 - 180.0
        rate = np.hypot(dyaw, np.diff(a[:, 2]))[ok] / dt[ok]
        return bool(rate.max() <= self.max_camera_rate_deg_s)

    def video_windows(self) -> tuple[list[str], list[float], np.ndarray, np.ndarray, list[str]]:
        """(ids with a full window, their t, keypoints (n, N, 17, 3), camera stable (n,), ids not full)."""
        ids, ts, wins, stable, short = [], [], [], [], []
        if self.video is None:
            return ids, ts, np.zeros((0, 1, 17, 3), np.float32), np.zeros(0, bool), list(self.tracks)
        N, rate = self.video.n_frames, self.video.rate_hz
        for tid, b in self.tracks.items():
            t = np.fromiter(b.t, float)
            if len(t) < 2 or t[-1] - t[0] < self.video_span_s - 0.5 / rate:
                short.append(tid)
                continue
            grid = t[-1] - self.video_span_s + np.arange(N) / rate
            kp = np.stack(b.kp)
            x = np.interp(grid, t, np.arange(len(t)))
            i0 = np.minimum(np.floor(x).astype(int), len(t) - 2)
            w = (x - i0)[:, None, None].astype(np.float32)
            win = kp[i0] + w * (kp[i0 + 1] - kp[i0])
            # between two frames a joint is only as sure as its less sure end (no half-score ghosts)
            both = np.minimum(kp[i0, :, 2], kp[i0 + 1, :, 2])
            win[..., 2] = np.where(w[..., 0] > 1e-6, both, kp[i0, :, 2])
            ids.append(tid)
            ts.append(float(t[-1]))
            wins.append(win)
            stable.append(self._camera_stable(grid[0], grid[-1]))
        arr = np.stack(wins) if wins else np.zeros((0, N, 17, 3), np.float32)
        return ids, ts, arr, np.array(stable, bool), short

    def watch_windows(self) -> tuple[list[str], list[float], np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """(ids, t, acc (n, 120, 3), gyro, usable (n,), ids not full) at 20 Hz."""
        from fusion.watch_posture import WINDOW_SAMPLES, resample

        ids, ts, accs, gyros, usable, short = [], [], [], [], [], []
        for wid, b in self.watches.items():
            if not b.t:
                continue
            r = b.rate_hz
            t_s = np.concatenate([t0 + np.arange(len(a)) / r for t0, a in zip(b.t, b.acc)])
            acc = np.concatenate(b.acc)
            gyro = np.concatenate(b.gyro)
            end = t_s[-1]
            if end - t_s[0] < self.watch_span_s - 1.0 / r:
                short.append(wid)
                continue
            # a uniform grid at the watch's rate over the last 6 s plus a margin for the resampler
            start = max(t_s[0], end - self.watch_span_s - 1.0)
            grid = np.arange(np.ceil((start - end) * r), 1) / r + end
            gaps = np.diff(t_s[t_s >= start - 1.0 / r])
            missing_s = float(np.sum(np.maximum(gaps - 1.5 / r, 0.0)))
            a = np.stack([np.interp(grid, t_s, acc[:, k]) for k in range(3)], 1)
            g = np.stack([np.interp(grid, t_s, gyro[:, k]) for k in range(3)], 1)
            a20, g20 = resample(a, r), resample(g, r)
            if len(a20) < WINDOW_SAMPLES:
                short.append(wid)
                continue
            ids.append(wid)
            ts.append(float(end))
            accs.append(a20[-WINDOW_SAMPLES:])
            gyros.append(g20[-WINDOW_SAMPLES:])
            usable.append(missing_s <= 0.1 * self.watch_span_s)
        shape = (0, WINDOW_SAMPLES, 3)
        return (ids, ts, np.stack(accs) if accs else np.zeros(shape, np.float32),
                np.stack(gyros) if gyros else np.zeros(shape, np.float32), np.array(usable, bool), short)

    # -------------------------------------------------------------- one emission
    def estimate(self) -> list[PostureEstimate]:
        """Classify every subject's latest window (one batch per side) -> PostureEstimates."""
        out: list[PostureEstimate] = []
        ids, ts, wins, stable, short = self.video_windows()
        if ids:
            # one pose for all windows: they end at (about) the newest frame; a hovering camera
            # barely moves over a window and a turning one makes the window unknown anyway
            labels, probs = self.video.classify(wins, camera_stable=stable, cameras=[self.camera_pose] * len(ids))
            for tid, t, lab, p in zip(ids, ts, labels, probs):
                out.append(PostureEstimate(t, "video", tid, self.smoother.update("v:" + tid, lab),
                                           tuple(round(float(v), 4) for v in p)))
        for tid in short:
            out.append(PostureEstimate(self.tracks[tid].last_seen, "video", tid, UNKNOWN))
        if self.watch is not None:
            ids, ts, acc, gyro, usable, short = self.watch_windows()
            if ids:
                labels, probs = self.watch.classify(acc, gyro, usable=usable, subjects=ids, t_end_s=ts)
                for wid, t, lab, p in zip(ids, ts, labels, probs):
                    out.append(PostureEstimate(t, "watch", wid, self.smoother.update("w:" + wid, lab),
                                               tuple(round(float(v), 4) for v in p)))
            for wid in short:
                b = self.watches[wid]
                out.append(PostureEstimate(b.t[-1] + len(b.acc[-1]) / b.rate_hz, "watch", wid, UNKNOWN))
        return out


def load_engine(cfg: dict) -> PostureEngine:
    """The engine with the committed models (paths overridable in cfg["posture"] when present)."""
    from fusion.video_posture import DEFAULT_MODEL as VIDEO, VideoPostureModel
    from fusion.watch_posture import DEFAULT_MODEL as WATCH, WatchPostureModel

    pc = cfg.get("posture", {}) if isinstance(cfg.get("posture"), dict) else {}
    conf = float(pc.get("min_confidence", 0.6))
    threads = pc.get("threads")
    return PostureEngine(VideoPostureModel(pc.get("video_model") or VIDEO, threads=threads, min_confidence=conf),
                         WatchPostureModel(pc.get("watch_model") or WATCH, threads=threads, min_confidence=conf),
                         max_camera_rate_deg_s=float(pc.get("max_camera_rate_deg_s", 30.0)))


async def posture_stage(station) -> None:
    """Wire a PostureEngine to the bus; station.state.stats["posture"] counts what it did."""
    engine = await asyncio.to_thread(load_engine, station.cfg)
    period = float(station.cfg.get("fusion", {}).get("posture_period_s", 0.5))
    tracks = station.bus.subscribe("tracks")
    imu = station.bus.subscribe("imu")
    status = station.bus.subscribe("watch_status")
    stats = station.state.stats.setdefault("posture", {"emitted": 0, "video": 0, "watch": 0, "latency_s": 0.0})
    try:
        next_t = station.clock.now() + period
        while not station.stopping:
            await asyncio.sleep(max(0.0, next_t - station.clock.now()))
            next_t += period
            if next_t < station.clock.now():  # fell behind (slow machine): skip, do not burst
                next_t = station.clock.now() + period
            for frame, snaps in tracks.drain():
                engine.add_tracks(frame, snaps)
            for batch in imu.drain():
                engine.add_imu(batch)
            for st in status.drain():
                if not st.online:
                    engine.forget_watch(st.watch_id)
            t0 = station.clock.now()
            estimates = await asyncio.to_thread(engine.estimate)
            for e in estimates:
                station.bus.publish("posture", e)
            stats["emitted"] += len(estimates)
            stats["video"] = sum(1 for e in estimates if e.src == "video")
            stats["watch"] = sum(1 for e in estimates if e.src == "watch")
            stats["latency_s"] = station.clock.now() - t0
    finally:
        tracks.close()
        imu.close()
        status.close()
