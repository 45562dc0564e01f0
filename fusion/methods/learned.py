"""`learned`: pairwise evidence with learned motion terms, a compass offset learned per pair, and exclusion.

`pairwise` with three changes, each aimed at a failure measured on PETS09-S2L1 (docs/fusion.md):

- Motion terms (`motion_terms`, fusion/motion_terms.py) each at its own weight, set where they are
  learned (`gcs eval pets-id`: a logistic fit of the per-step ratios of one person against two, then
  each weight discounted by the term's effective sample rate — a term whose ratio one second later is
  correlated rho with this one adds (1 - rho) / (1 + rho) of an independent proof per second).
- The compass. A wrist watch's axis points anywhere, so the compass is not compared with the direction
  of travel directly: each (track, watch) pair learns their constant difference online (the circular
  mean of its past walking steps, aerotag's `learn_heading_offset`) and scores a new step against it.
  A heading table in `motion_terms` would assume the offset it was counted with, so it is dropped.
- Exclusion. A watch that another track of the step holds with confidence >= `tagged_confidence`
  is not one this track can wear, so *unknown*'s bar counts only the watches still free:
  log(n_free p / (1 - p)). With most watches claimed, the last few tracks decide quickly; with none
  claimed the bar is pairwise's.
"""
from __future__ import annotations

import numpy as np

from fusion.methods.pairwise import PairwiseMatcher
from fusion.motion_terms import MotionTerms


class LearnedMatcher(PairwiseMatcher):
    name = "learned"

    def __init__(self, *, motion_terms=None, learn_heading_offset: bool = True, exclusion: bool = True,
                 **kw) -> None:
        if motion_terms is not None:
            terms = motion_terms if isinstance(motion_terms, MotionTerms) else MotionTerms.load(motion_terms)
            # a heading table was counted with the compass offsets of its training watches
            motion_terms = terms.only({t.name for t in terms.tables} - {"heading"})
        super().__init__(motion_terms=motion_terms, learn_heading_offset=learn_heading_offset, **kw)
        self.exclusion = bool(exclusion)
        self._track_at: list[str] = []  # row -> track id

    def _new_row(self, track_id: str) -> int:
        r = super()._new_row(track_id)
        self._track_at.append(track_id)
        return r

    def _options(self, rows, cols, ev):
        ev, unknown = super()._options(rows, cols, ev)
        if not self.exclusion or len(rows) < 2:
            return ev, unknown
        col_of = {int(c): j for j, c in enumerate(cols)}
        held = np.full(len(rows), -1)  # the column each of the step's tracks holds confidently
        for i, r in enumerate(rows):
            tag = self.assigned.get(self._track_at[int(r)])
            if tag is not None and tag.watch_id is not None and tag.confidence >= self.tagged_conf:
                held[i] = col_of.get(self._w[tag.watch_id], -1)
        claimed = held >= 0
        if not claimed.any():
            return ev, unknown
        # the watches the others hold confidently, less the one this track holds itself
        n_free = len(cols) - int(claimed.sum()) + claimed.astype(int)
        free_bar = np.array([self._unknown_nats(int(max(k, 1))) for k in n_free])
        return ev, np.minimum(unknown, free_bar)
