"""The online posture engine: tracks and IMU batches in, one emission of PostureEstimates out.

Each `estimate()` classifies, in one onnxruntime batch per side, the latest window of every live track
(N frames of skeleton resampled to the video model's rate) and of every watch (6 s of IMU resampled to
20 Hz), and returns one PostureEstimate per subject with the probabilities (POSTURES order):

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

Each estimate also carries what identity fusion needs (fusion.identity_engine), so that it reads this
one stream: a video estimate its track's ground position (TrackSnapshot.ground_en_m, nearest within
0.5 s) and the emission's step time on the station clock (the newest frame's capture time plus the
median of the last 41 frames' arrival minus capture time: a frame's capture time is the drone's
clock, which need not be the station's); a watch estimate the motion features of its IMU batch
nearest in time (linear acceleration and compass heading, fusion.motion, within 1 s) and its
station-clock time (watch clock minus arrival, median of the last 41 batches).

No clock, thread or socket here: the station's posture stage calls it on its period, a re-run calls it
on recorded data.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from fusion.motion import imu_motion
from fusion.motion_terms import imu_yaw_rate
from fusion.posture import UNKNOWN, PostureSmoother
from fusion.types import CameraPose, Frame, ImuBatch, PostureEstimate, TrackSnapshot
from fusion.watch_posture import WINDOW_SAMPLES, resample

GROUND_TOLERANCE_S = 0.5  # a track's ground position counts for an estimate this close in time
MOTION_TOLERANCE_S = 1.0  # a watch's motion features likewise
CLOCK_SAMPLES = 41  # frames (batches) in the median that maps video (watch) time to the station clock


def _median(xs) -> float:
    return sorted(xs)[len(xs) // 2]


_MISSING = np.zeros((17, 3), np.float32)  # a track frame without keypoints: every joint missing


@dataclass
class _TrackBuf:
    t: deque  # capture times
    kp: deque  # (17, 3) arrays
    last_seen: float = 0.0
    ground: deque = field(default_factory=lambda: deque(maxlen=64))  # (t, (east_m, north_m))


@dataclass
class _WatchBuf:
    rate_hz: float
    t: deque  # watch-clock time of each batch's first sample
    acc: deque  # (n, 3) arrays
    gyro: deque
    motion: deque = field(default_factory=lambda: deque(maxlen=64))  # (t mid-batch, acc_lin, heading)


class PostureEngine:
    """The buffers per track and per watch, and the classification of their latest windows."""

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
        self._last_frame_t: float | None = None
        self.camera_pose: CameraPose | None = None  # the newest frame's, for the ground-frame check
        self._video_clock: deque[float] = deque(maxlen=CLOCK_SAMPLES)  # arrival - capture time of frames
        self._watch_clock: dict[str, deque[float]] = {}  # watch -> (watch time - arrival) of its batches
        self._last_step: tuple[float, float] | None = None  # (frame time, step time) of the last emission
        self.emissions = 0
        self.imu_errors = 0  # batches whose motion features could not be computed

    # -------------------------------------------------------------- input
    def add_tracks(self, frame: Frame, tracks: list[TrackSnapshot]) -> None:
        t = float(frame.t_capture_s)
        self._last_frame_t = t
        arrival = getattr(frame, "arrival_s", None)
        if arrival is not None and arrival > 0:
            self._video_clock.append(float(arrival) - t)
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
            if tr.ground_en_m is not None:
                buf.ground.append((t, tuple(map(float, tr.ground_en_m))))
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
        try:
            lin, heading = imu_motion(batch.acc_m_s2, batch.mag_ut)
            try:
                yaw = imu_yaw_rate(batch.acc_m_s2, batch.gyro_rad_s)
            except ValueError:  # no gravity to turn about (a free fall), or a bad gyro: no turn rate
                yaw = None
            buf.motion.append((batch.t_watch_s + 0.5 * (batch.n - 1) / batch.rate_hz, lin, heading, yaw))
        except ValueError:
            self.imu_errors += 1
        if batch.arrival_s > 0:  # watch clock minus station clock, less the link latency
            t_end = batch.t_watch_s + (batch.n - 1) / batch.rate_hz
            self._watch_clock.setdefault(batch.watch_id, deque(maxlen=CLOCK_SAMPLES)).append(t_end - batch.arrival_s)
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

    # -------------------------------------------------------------- what fusion needs
    @staticmethod
    def _nearest(buf, t_s: float, tol_s: float):
        if not buf:
            return None
        best = min(buf, key=lambda x: abs(x[0] - t_s))
        return best if abs(best[0] - t_s) <= tol_s else None

    def _step_time(self) -> float | None:
        """The emission's newest frame on the station clock, strictly after the last emission's unless
        it is the same frame again."""
        t = self._last_frame_t
        if t is None or not self._video_clock:
            return t
        if self._last_step is not None and t == self._last_step[0]:
            return self._last_step[1]
        t_st = t + _median(self._video_clock)
        if self._last_step is not None and t_st <= self._last_step[1]:
            t_st = self._last_step[1] + 1e-6  # the median moved back a hair: keep steps in order
        self._last_step = (t, t_st)
        return t_st

    def _video(self, tid: str, t: float, posture: str, probs: tuple = (), *, step_t: float | None) -> PostureEstimate:
        g = self._nearest(self.tracks[tid].ground, t, GROUND_TOLERANCE_S)
        return PostureEstimate(t, "video", tid, posture, probs, en_m=g[1] if g else None, t_step_s=step_t,
                               emission=self.emissions)

    def _watch(self, wid: str, t: float, posture: str, probs: tuple = ()) -> PostureEstimate:
        m = self._nearest(self.watches[wid].motion, t, MOTION_TOLERANCE_S)
        clock = self._watch_clock.get(wid)
        return PostureEstimate(t, "watch", wid, posture, probs, acc_lin_m_s2=m[1] if m else None,
                               heading_deg=m[2] if m else None, arrival_s=t - _median(clock) if clock else None,
                               emission=self.emissions, yaw_rate_deg_s=m[3] if m else None)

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
        """Classify every subject's latest window (one batch per side) -> one emission of PostureEstimates,
        video first."""
        self.emissions += 1
        out: list[PostureEstimate] = []
        ids, ts, wins, stable, short = self.video_windows()
        step_t = self._step_time() if ids or short else None
        if ids:
            # one pose for all windows: they end at (about) the newest frame; a hovering camera
            # barely moves over a window and a turning one makes the window unknown anyway
            labels, probs = self.video.classify(wins, camera_stable=stable, cameras=[self.camera_pose] * len(ids))
            for tid, t, lab, p in zip(ids, ts, labels, probs):
                out.append(self._video(tid, t, self.smoother.update("v:" + tid, lab),
                                       tuple(round(float(v), 4) for v in p), step_t=step_t))
        for tid in short:
            out.append(self._video(tid, self.tracks[tid].last_seen, UNKNOWN, step_t=step_t))
        if self.watch is not None:
            ids, ts, acc, gyro, usable, short = self.watch_windows()
            if ids:
                labels, probs = self.watch.classify(acc, gyro, usable=usable, subjects=ids, t_end_s=ts)
                for wid, t, lab, p in zip(ids, ts, labels, probs):
                    out.append(self._watch(wid, t, self.smoother.update("w:" + wid, lab),
                                           tuple(round(float(v), 4) for v in p)))
            for wid in short:
                b = self.watches[wid]
                out.append(self._watch(wid, b.t[-1] + len(b.acc[-1]) / b.rate_hz, UNKNOWN))
        return out
