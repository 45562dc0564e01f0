"""Video steps: the one way video observations are grouped before a matcher fuses them.

A step is the run of consecutive video observations sharing a key: the posture engine's emission
number live and in a mission's re-run, the time `t_s` for `gcs fuse` files and the simulators. Watch
observations go to the matcher as they come. Every feeder (the live fusion engine, `gcs fuse`, the
identity simulator's `run_matcher`, the review's re-run) goes through `feed` or `StepGrouper`, so
the same observations in the same order give the same tags.
"""
from __future__ import annotations

from collections.abc import Callable, Hashable, Iterable, Iterator
from dataclasses import dataclass, field

from fusion.identity import Matcher, VideoObs, WatchObs
from fusion.types import Tag


@dataclass
class Step:
    t_s: float  # the step's time: its first observation's
    key: Hashable
    obs: list[VideoObs] = field(default_factory=list)


class StepGrouper:
    def __init__(self) -> None:
        self._step: Step | None = None
        self.last_key: Hashable | None = None

    def add(self, obs: VideoObs, key: Hashable | None = None) -> Step | None:
        """Add one observation; returns the step it closed (the previous key's), if any. ValueError
        when its track is already in the open step."""
        key = obs.t_s if key is None else key
        done = self.flush() if self._step is not None and key != self._step.key else None
        if self._step is None:
            self._step = Step(obs.t_s, key)
        elif any(o.track_id == obs.track_id for o in self._step.obs):
            raise ValueError(f"track {obs.track_id} appears twice in the step at t={self._step.t_s}")
        self._step.obs.append(obs)
        self.last_key = key
        return done

    def flush(self) -> Step | None:
        """Close the open step (at the end of the input, or once an emission is known to be complete)."""
        step, self._step = self._step, None
        return step


def feed(matcher: Matcher, events: Iterable[VideoObs | WatchObs],
         key: Callable[[VideoObs], Hashable] | None = None) -> Iterator[tuple[Step, dict[str, Tag]]]:
    """Push the events in order into the matcher; yields each step with its tags as it is fused."""
    grouper = StepGrouper()
    for e in events:
        if isinstance(e, WatchObs):
            matcher.add_watch(e)
            continue
        step = grouper.add(e, key(e) if key else None)
        if step is not None:
            yield step, matcher.add_video_step(step.t_s, step.obs)
    step = grouper.flush()
    if step is not None:
        yield step, matcher.add_video_step(step.t_s, step.obs)


def in_hindsight(steps: list[list[Tag]]) -> list[list[Tag]]:
    """The tags a reviewer reads after the flight: every tag of a track carries the watch, confidence
    and state the track ended with (its last tag), over the track's whole length; times unchanged.
    Causal tags say what the station knew then; these say what the whole track showed."""
    import dataclasses

    final: dict[str, Tag] = {}
    for tags in steps:
        for tg in tags:
            final[tg.track_id] = tg
    return [[dataclasses.replace(tg, watch_id=final[tg.track_id].watch_id,
                                 confidence=final[tg.track_id].confidence, state=final[tg.track_id].state)
             for tg in tags] for tags in steps]
