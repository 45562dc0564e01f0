"""`learned`: pairwise evidence with learned motion terms, a compass offset learned per pair, and exclusion.

`pairwise` with three changes, each aimed at a failure measured on PETS09-S2L1 (docs/fusion.md):

- Motion terms (`motion_terms`, fusion/motion_terms.py) each at its own weight, set where they are
  learned (`gcs eval pets-id`: a logistic fit of the per-step ratios of one person against two, then
  each coefficient divided by the term's autocorrelation time along a pair: a ratio that persists tau
  seconds adds one independent proof per tau seconds, not per second).
- The compass. A wrist watch's axis points anywhere, so the compass is not compared with the direction
  of travel directly: each (track, watch) pair learns their constant difference online (the circular
  mean of its past walking steps, aerotag's `learn_heading_offset`) and scores a new step against it.
  A heading table in `motion_terms` would assume the offset it was counted with, so it is dropped.
  With `heading_prior_steps` = k, a new pair starts as if it had walked k steps at offset 0 (a
  chest-like compass is used from the first step; a wrist's offset overrides it after a few steps);
  with 0 the method does not depend on the offsets at all.
- Postures (`posture_weight`): pairwise's ratio tempered, as the motion terms are, since a walk or
  a stand held through a crossing is one fact, not one per second.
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
                 posture_weight: float = 1.0, heading_prior_steps: float = 0.0, **kw) -> None:
        if not posture_weight > 0:
            raise ValueError("posture_weight must be > 0")
        if heading_prior_steps < 0:
            raise ValueError("heading_prior_steps must be >= 0")
        self.heading_prior_steps = float(heading_prior_steps)
        if motion_terms is not None:
            terms = motion_terms if isinstance(motion_terms, MotionTerms) else MotionTerms.load(motion_terms)
            # a heading table was counted with the compass offsets of its training watches
            motion_terms = terms.only({t.name for t in terms.tables} - {"heading"})
        super().__init__(motion_terms=motion_terms, learn_heading_offset=learn_heading_offset, **kw)
        self.exclusion = bool(exclusion)
        self.posture_weight = float(posture_weight)
        self._track_at: list[str] = []  # row -> track id

    def _new_row(self, track_id: str) -> int:
        r = super()._new_row(track_id)
        self._track_at.append(track_id)
        self._offset_prior(np.s_[r, :])
        return r

    def _on_new_watch(self, watch_id: str) -> None:
        super()._on_new_watch(watch_id)
        self._offset_prior(np.s_[:, -1])

    def _offset_prior(self, cells) -> None:
        # virtual walking steps at offset 0: a new pair trusts the compass that much until its own
        # steps say otherwise (0: the offset is anything, a pair's first steps say nothing)
        if self.heading_prior_steps:
            self._hz[0][cells] = self.heading_prior_steps
            self._hz[1][cells] = 0.0
            self._hz[2][cells] = self.heading_prior_steps

    def _posture_lr(self, pvn, pw):
        lr = super()._posture_lr(pvn, pw)
        # a posture is held for tens of seconds: its agreement one second later is mostly the same fact
        return lr if self.posture_weight == 1.0 else lr ** self.posture_weight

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
        if (held < 0).all():
            return ev, unknown
        # the distinct watches the step's other tracks hold confidently are not free for this one
        cols_held, count = np.unique(held[held >= 0], return_counts=True)
        only_mine = np.zeros(len(rows), bool)
        mine = held >= 0
        only_mine[mine] = count[np.searchsorted(cols_held, held[mine])] == 1
        n_free = len(cols) - len(cols_held) + only_mine
        free_bar = np.array([self._unknown_nats(int(max(k, 1))) for k in n_free])
        return ev, np.minimum(unknown, free_bar)
