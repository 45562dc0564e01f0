"""The online identity-fusion engine: posture estimates in (the one stream, fusion.posture_engine),
tags out.

- a watch estimate goes to the matcher at once, in the watch's clock, with the motion features and
  the station-clock time it carries (which lets a matcher centre its clock-lag search on the watch's
  coarse offset);
- the video estimates of one emission make one step (fusion.steps), fused at the emission's step time
  (the newest frame on the station clock, the clock the watches' arrival times are on), each with its
  track's ground position;
- a video estimate whose track has no frame newer than its last estimate's is left out: the posture
  engine keeps a track that lost its person for `track_timeout_s`, re-emitting its last window, which
  adds no evidence and would keep the track "present" next to the new track that took over its person
  (so the successor could not inherit its evidence and tag);
- `tags` keeps the latest tag of every track; tags of tracks not seen for `tag_ttl_s` are dropped.

The live fusion stage (`feed`, batch by batch) and a mission's re-run (gcs/recording/replay.py:
`push`, estimate by estimate, then `flush`) put the same estimates through the same steps: a step
closes when the next emission's first video estimate comes, or when the batch (whole emissions) ends,
which is the same place. So a re-run with the live settings reproduces the live tags.
"""
from __future__ import annotations

import logging

from fusion.identity import VideoObs, WatchObs, check_posture, make_matcher
from fusion.steps import Step, StepGrouper
from fusion.types import PostureEstimate, Tag

log = logging.getLogger("fusion.identity_engine")


def step_key(est: PostureEstimate) -> tuple[int, float]:
    """The video step an estimate belongs to: its emission, or (estimates from elsewhere, emission 0)
    its time; and the step's time."""
    return est.emission, est.t_step_s if est.t_step_s is not None else est.t_s


class FusionEngine:
    def __init__(self, method: str = "aerotag", *, tag_ttl_s: float = 5.0, **options) -> None:
        self.matcher = make_matcher(method, **options)
        self.method = method
        self.tag_ttl_s = float(tag_ttl_s)
        self.tags: dict[str, Tag] = {}
        self._steps = StepGrouper()
        self._frame_t: dict[str, float] = {}  # track -> the newest frame time its estimates had
        self._frame_t_cap = 4096
        self.errors = 0  # estimates and steps refused (bad posture or probabilities)

    @classmethod
    def from_settings(cls, settings: dict | None, **options) -> "FusionEngine":
        """From the configuration's `fusion` section (method, tag_ttl_s): the live settings."""
        fs = settings if isinstance(settings, dict) else {}
        return cls(fs.get("method", "aerotag"), tag_ttl_s=float(fs.get("tag_ttl_s", 5.0)), **options)

    def add_posture(self, est: PostureEstimate) -> list[Tag]:
        """Feed one estimate; returns the tags of a video step completed by it (else []). ValueError
        for a bad posture or probabilities, before it can spoil a step."""
        check_posture(est.posture, est.probs)
        if est.src == "watch":
            self.matcher.add_watch(WatchObs(est.t_s, est.subject_id, est.posture, est.probs,
                                            est.acc_lin_m_s2, est.heading_deg, est.arrival_s,
                                            yaw_rate_deg_s=est.yaw_rate_deg_s))
            return []
        key = step_key(est)
        t = key[1]
        last = self._steps.last_key
        if last is not None and key < last:
            return []  # older than a step already fused: the matcher is causal, so drop it
        if not self._fresh(est):
            return []
        try:
            done = self._steps.add(VideoObs(t, est.subject_id, est.posture, est.probs, est.en_m), key)
        except ValueError:
            return []  # the same track twice in one emission: the first one counts
        return self._fuse(done)

    def _fresh(self, est: PostureEstimate) -> bool:
        """Whether a video estimate comes from a frame newer than its track's last estimate's."""
        last = self._frame_t.get(est.subject_id)
        if last is not None and est.t_s <= last:
            return False
        self._frame_t[est.subject_id] = est.t_s
        if len(self._frame_t) > self._frame_t_cap:  # forget tracks gone for a minute
            self._frame_t = {k: v for k, v in self._frame_t.items() if v >= est.t_s - 60.0}
            self._frame_t_cap = max(4096, 2 * len(self._frame_t))  # no rescan on every estimate
        return True

    def flush(self) -> list[Tag]:
        """Fuse the open video step (the emission is complete) and return its tags."""
        return self._fuse(self._steps.flush())

    def push(self, est: PostureEstimate) -> list[Tag]:
        """`add_posture`, with a bad estimate counted in `errors` and dropped: the others go on."""
        try:
            return self.add_posture(est)
        except ValueError as e:
            self.errors += 1
            log.warning("fusion: dropped %s estimate for %s: %s", est.src, est.subject_id, e)
            return []

    def feed(self, estimates) -> list[list[Tag]]:
        """A batch of estimates as the stage receives them (whole emissions), then the open step: the
        tags of each step fused, in order."""
        out = [tags for est in estimates if (tags := self.push(est))]
        tags = self.flush()
        return out + [tags] if tags else out

    def _fuse(self, step: Step | None) -> list[Tag]:
        if step is None:
            return []
        try:
            tags = list(self.matcher.add_video_step(step.t_s, step.obs).values())
        except ValueError as e:  # one bad step must not stop the matcher
            self.errors += 1
            log.warning("fusion: dropped a video step: %s", e)
            return []
        for tag in tags:
            self.tags[tag.track_id] = tag
        for tid in [k for k, v in self.tags.items() if v.t_s < step.t_s - self.tag_ttl_s]:
            del self.tags[tid]
        return tags
