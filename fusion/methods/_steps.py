"""What every matcher shares: watch buffers, the track table, settled and pending video steps.

A video step is settled (its evidence computed) once the video clock is `delay_s` past it, so a
watch sample up to `delay_s` ahead of the video in its own clock has arrived by then; tags for the
newest steps come from the last settled assignment (and, for a brand-new track, from the track it
succeeds, when the method keeps continuity).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from fusion.identity import VideoObs, WatchObs, WatchSeries, check_posture
from fusion.types import Tag


@dataclass
class TrackInfo:
    track_id: str
    first_t: float
    last_t: float
    last_en: tuple[float, float] | None = None
    predecessor: str | None = None
    settled_steps: int = 0
    en_history: list[tuple[float, float, float]] = field(default_factory=list)  # (t, e, n)


class StepMatcher:
    name = "base"

    def __init__(self, *, delay_s: float = 2.0, watch_tolerance_s: float = 0.75,
                 watch_timeout_s: float = 10.0) -> None:
        if delay_s < 0 or watch_tolerance_s <= 0:
            raise ValueError("delay_s must be >= 0 and watch_tolerance_s > 0")
        self.delay_s = float(delay_s)
        self.watch_tolerance_s = float(watch_tolerance_s)
        self.watch_timeout_s = float(watch_timeout_s)
        self.watches: dict[str, WatchSeries] = {}
        self.tracks: dict[str, TrackInfo] = {}
        self._pending: list[tuple[float, list[VideoObs]]] = []
        self._video_t = -math.inf
        self.assigned: dict[str, Tag] = {}  # settled tag per track

    # ------------------------------------------------------------ input
    def add_watch(self, obs: WatchObs) -> None:
        check_posture(obs.posture, obs.probs)
        if not math.isfinite(obs.t_s):
            raise ValueError(f"watch {obs.watch_id}: time must be finite")
        s = self.watches.get(obs.watch_id)
        if s is None:
            s = self.watches[obs.watch_id] = WatchSeries(obs.watch_id)
            self._on_new_watch(obs.watch_id)
        s.add(obs)

    def add_video_step(self, t_s: float, obs: list[VideoObs]) -> dict[str, Tag]:
        if not math.isfinite(t_s):
            raise ValueError("video step time must be finite")
        if t_s < self._video_t:
            raise ValueError(f"video steps must come in time order ({t_s} after {self._video_t})")
        seen = set()
        for o in obs:
            check_posture(o.posture, o.probs)
            if o.track_id in seen:
                raise ValueError(f"track {o.track_id} appears twice in the step at t={t_s}")
            seen.add(o.track_id)
        new = [o for o in obs if o.track_id not in self.tracks]
        for o in obs:
            info = self.tracks.get(o.track_id)
            if info is None:
                info = self.tracks[o.track_id] = TrackInfo(o.track_id, t_s, t_s)
            info.last_t = t_s
            if o.en_m is not None:
                info.last_en = (float(o.en_m[0]), float(o.en_m[1]))
                info.en_history.append((t_s, info.last_en[0], info.last_en[1]))
        if new:
            self._on_new_tracks(t_s, new, seen)
        self._video_t = t_s
        if self._pending and self._pending[-1][0] == t_s:
            self._pending[-1][1].extend(obs)
        else:
            self._pending.append((t_s, list(obs)))
        while self._pending and self._pending[0][0] <= t_s - self.delay_s:
            t, step = self._pending.pop(0)
            self._settle(t, step)
        self._refresh(t_s, obs)
        return {o.track_id: self._current_tag(o.track_id, t_s) for o in obs}

    # ------------------------------------------------------------ helpers for methods
    def present_watches(self, t_s: float) -> list[str]:
        """Watches heard from within `watch_timeout_s` of t (in their own clock's rough terms)."""
        return [w for w, s in self.watches.items() if s.last_t() >= t_s - self.watch_timeout_s - 3.0]

    def _current_tag(self, track_id: str, t_s: float) -> Tag:
        tag = self.assigned.get(track_id)
        if tag is not None and tag.t_s == t_s and tag.track_id == track_id:  # settled or refreshed at this step
            return tag
        tid: str | None = track_id
        hops = 0
        while tid is not None and hops < 50:
            tag = self.assigned.get(tid)
            if tag is not None:
                return Tag(t_s, track_id, tag.watch_id, tag.confidence, tag.state)
            tid = self.tracks[tid].predecessor if tid in self.tracks else None
            hops += 1
        return Tag(t_s, track_id, None, 0.0, "unknown")

    # ------------------------------------------------------------ for subclasses
    def _on_new_watch(self, watch_id: str) -> None:
        pass

    def _on_new_tracks(self, t_s: float, new: list[VideoObs], seen: set[str]) -> None:
        pass

    def _settle(self, t_s: float, step: list[VideoObs]) -> None:
        raise NotImplementedError

    def _refresh(self, t_s: float, step: list[VideoObs]) -> None:
        """Update `assigned` for the tracks of the newest step (default: the settled tags stand)."""
