"""Station stage: bus "posture" (+ "tracks" for ground motion, "imu" for watch motion) -> bus "tags".

The matcher is the one configured (`fusion.method`, default aerotag), fed online and causally:
- watch postures go in as they come, in the watch's clock, each with the watch's motion features
  (linear acceleration and compass heading, fusion.motion) from its IMU batch nearest in time, and
  an arrival time from the watch's IMU batches (watch clock minus arrival, median of the last 41),
  which lets the matcher centre its clock-lag search on the watch's coarse offset;
- video postures of one emission (same capture time) make one video step, each with the track's
  ground position (TrackSnapshot.ground_en_m) nearest in time; the step's time is put on the
  station clock (capture time plus the median of the last 41 frames' arrival minus capture time),
  the clock the watches' arrival times are on — a frame's capture time is the drone's clock, which
  need not be the station's (the simulated drone stamps UTC, the station clock is monotonic);
- after each step the tags of that step's tracks are published on "tags" (list[Tag]) and kept in
  `station.state.tags`; tags of tracks not seen for `fusion.tag_ttl_s` (default 5 s) are dropped.

`FusionEngine` does the work without asyncio so it can be tested and replayed; `fusion_stage`
wires it to the bus.
"""
from __future__ import annotations

import asyncio
import dataclasses
import logging
from collections import deque

from fusion.identity import VideoObs, WatchObs, check_posture, make_matcher
from fusion.types import ImuBatch, PostureEstimate, Tag, TrackSnapshot

log = logging.getLogger("gcs.stages.fusion")


class FusionEngine:
    def __init__(self, method: str = "aerotag", *, tag_ttl_s: float = 5.0, **options) -> None:
        self.matcher = make_matcher(method, **options)
        self.method = method
        self.tag_ttl_s = float(tag_ttl_s)
        self.tags: dict[str, Tag] = {}
        self._ground: dict[str, deque] = {}  # track -> (t, (e, n))
        self._motion: dict[str, deque] = {}  # watch -> (t_watch, acc_lin, heading)
        self._clock: dict[str, deque] = {}  # watch -> recent (watch time - arrival time) of its IMU batches
        self._video_clock: deque = deque(maxlen=41)  # recent (arrival - capture time) of the frames
        self._last_station_t: tuple[float, float] | None = None  # (capture, station) of the last step
        self._step_t: float | None = None
        self._step: list[VideoObs] = []
        self.errors = 0

    # -------------------------------------------------------------- motion inputs
    def add_tracks(self, t_s: float, tracks: list[TrackSnapshot], arrival_s: float | None = None) -> None:
        """One frame's tracks at capture time t_s; arrival_s (station clock) maps video time to it."""
        if arrival_s is not None and arrival_s > 0:
            self._video_clock.append(float(arrival_s) - float(t_s))
        for tr in tracks:
            if tr.ground_en_m is not None and tr.time_since_update == 0:
                self._ground.setdefault(tr.track_id, deque(maxlen=64)).append((t_s, tr.ground_en_m))

    def add_imu(self, batch: ImuBatch) -> None:
        from fusion.motion import imu_motion

        if batch.n == 0:
            return
        try:
            lin, heading = imu_motion(batch.acc_m_s2, batch.mag_ut)
        except ValueError:
            self.errors += 1
            return
        t_mid = batch.t_watch_s + 0.5 * (batch.n - 1) / batch.rate_hz
        self._motion.setdefault(batch.watch_id, deque(maxlen=64)).append((t_mid, lin, heading))
        if batch.arrival_s > 0:  # watch clock minus station clock, less the link latency
            t_end = batch.t_watch_s + (batch.n - 1) / batch.rate_hz
            self._clock.setdefault(batch.watch_id, deque(maxlen=41)).append(t_end - batch.arrival_s)

    @staticmethod
    def _nearest(buf: deque | None, t_s: float, tol_s: float):
        if not buf:
            return None
        best = min(buf, key=lambda x: abs(x[0] - t_s))
        return best if abs(best[0] - t_s) <= tol_s else None

    # -------------------------------------------------------------- postures
    def add_posture(self, est: PostureEstimate) -> list[Tag]:
        """Feed one estimate; returns the tags of a video step completed by it (else [])."""
        check_posture(est.posture, est.probs)  # ValueError before it can spoil a step
        if est.src == "watch":
            m = self._nearest(self._motion.get(est.subject_id), est.t_s, 1.0)
            clock = self._clock.get(est.subject_id)
            arrival = est.t_s - sorted(clock)[len(clock) // 2] if clock else None
            self.matcher.add_watch(WatchObs(est.t_s, est.subject_id, est.posture, est.probs,
                                            m[1] if m else None, m[2] if m else None, arrival))
            return []
        out: list[Tag] = []
        if self._step_t is not None and est.t_s != self._step_t:
            out = self.flush()
        if est.t_s < (self._step_t if self._step_t is not None else est.t_s):
            return out  # an estimate older than a step already fused: causal, so drop it
        g = self._nearest(self._ground.get(est.subject_id), est.t_s, 0.5)
        self._step_t = est.t_s
        if any(o.track_id == est.subject_id for o in self._step):
            return out
        self._step.append(VideoObs(est.t_s, est.subject_id, est.posture, est.probs, g[1] if g else None))
        return out

    def flush(self) -> list[Tag]:
        """Fuse the pending video step (if any) and return its tags."""
        if not self._step:
            return []
        t, step = self._step_t, self._step
        self._step = []
        if self._video_clock:  # capture clock -> station clock (the watches' arrival times)
            if self._last_station_t is not None and t == self._last_station_t[0]:
                t_st = self._last_station_t[1]  # the same frame again (a later emission): the same step time
            else:
                t_st = t + sorted(self._video_clock)[len(self._video_clock) // 2]
                if self._last_station_t is not None and t_st <= self._last_station_t[1]:
                    t_st = self._last_station_t[1] + 1e-6  # the median moved back a hair: keep steps in order
            self._last_station_t = (t, t_st)
            t = t_st
            step = [dataclasses.replace(o, t_s=t) for o in step]
        tags = list(self.matcher.add_video_step(t, step).values())
        for tag in tags:
            self.tags[tag.track_id] = tag
        for tid in [k for k, v in self.tags.items() if v.t_s < t - self.tag_ttl_s]:
            del self.tags[tid]
            self._ground.pop(tid, None)
        return tags


async def fusion_stage(station) -> None:
    cfg = station.cfg.get("fusion", {})
    engine = FusionEngine(cfg.get("method", "aerotag"), tag_ttl_s=float(cfg.get("tag_ttl_s", 5.0)))
    station.resources["fusion"] = engine
    postures = station.bus.subscribe("posture")
    tracks = station.bus.subscribe("tracks")
    imu = station.bus.subscribe("imu")

    def publish(tags: list[Tag]) -> None:
        if tags:
            station.state.tags = dict(engine.tags)
            station.bus.publish("tags", tags)

    try:
        while not station.stopping:
            try:
                first = await asyncio.wait_for(postures.get(), timeout=0.25)
                batch = [first] + postures.drain()
            except asyncio.TimeoutError:
                batch = []
            for frame, snaps in tracks.drain():
                engine.add_tracks(float(frame.t_capture_s), snaps, getattr(frame, "arrival_s", None))
                cues = "postures and ground motion" if frame.camera is not None else "postures only (no camera geometry)"
                if station.state.stats.setdefault("fusion", {}).get("cues") != cues:
                    log.info("fusion: %s", cues)
                    station.state.stats["fusion"]["cues"] = cues
            for b in imu.drain():
                engine.add_imu(b)
            for est in batch:
                try:
                    publish(engine.add_posture(est))
                except ValueError as e:  # one bad estimate must not stop the matcher
                    engine.errors += 1
                    log.warning("fusion: dropped %s estimate for %s: %s", est.src, est.subject_id, e)
            # an emission is complete once the queue is empty: fuse it now rather than next period
            try:
                publish(engine.flush())
            except ValueError as e:
                engine.errors += 1
                log.warning("fusion: dropped a video step: %s", e)
    finally:
        postures.close()
        tracks.close()
        imu.close()
