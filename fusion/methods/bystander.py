"""`bystander`: pairwise evidence that counts a held posture once, and a tag only past the null.

`pairwise` sums a per-pair log-likelihood ratio every step as if each step were a fresh draw. Two
failures follow, both measured on the family of statistics (docs/fusion.md):

- A posture held for a minute, or a classifier stuck on one wrong label for five seconds, is one
  event, not sixty or five independent ones. A person without a watch who stands beside an unrelated
  watch's wearer for a minute gathers a minute of "agreement"; a five-second error run costs the right
  pair five seconds of disagreement.
- The best of W unrelated watches is not an unrelated watch: among W independent evidence walks the
  largest grows with W, so a fixed threshold that holds for 4 watches tags strangers among 100.

Repeats. A step whose labels repeat the previous step's on both sides (the track's video posture and
the watch's posture at the same lag a step earlier) is, with probability 1 - g, a repeat that says
nothing new under either hypothesis: 1 - g = (1 - `repeat_weight`) (1 - c_video) (1 - c_watch), c
the total variation between a side's posture vector and the one a step before (1 where a side said
nothing then). The step's ratio becomes g * LR + (1 - g): a change on either side is full evidence;
a held posture or a stuck error is worth `repeat_weight` of a step.

The null. Every track is tested against "a bystander moving the same way": the evidence it has with
the W watches heard are, all but at most one, draws from the unrelated-watch distribution. Its robust
centre m (median) and spread s (1.4826 * MAD, at least `null_floor_nats`) over the track's row give
the score the best of W unrelated watches stays below with probability 1 - `null_alpha`:
m + s * z_W, z_W = Phi^-1((1 - alpha)^(1 / W)): z_4, z_30, z_100 = 1.0, 2.0, 2.5 at the default alpha 0.5
(the median of the best of W), 2.2, 2.9, 3.3 at alpha 0.05.
*Unknown* is worth the larger of that and pairwise's bystander prior. The same test runs down each
watch's column over the step's tracks: a pair whose evidence does not stand out among the tracks a
watch could be on is not offered, so a watch whose wearer is out of view claims nobody.
"""
from __future__ import annotations

import numpy as np
from scipy.special import ndtri

from fusion.methods.aerotag import _NP, _matmul, _room_for_row
from fusion.methods.pairwise import PairwiseMatcher

_MAD = 1.4826  # MAD to standard deviation for a normal distribution
_BARRED = -1e6  # evidence of a pair the column test bars: never chosen over unknown


class BystanderMatcher(PairwiseMatcher):
    name = "bystander"

    def __init__(self, *, repeat_weight: float = 0.25, null_alpha: float = 0.5, null_floor_nats: float = 1.0,
                 null_min: int = 3, column_null: bool = True, **kw) -> None:
        if not 0 < repeat_weight <= 1:
            raise ValueError("repeat_weight must be in (0, 1]")
        if not 0 < null_alpha < 1:
            raise ValueError("null_alpha must be in (0, 1)")
        if null_floor_nats < 0 or null_min < 2:
            raise ValueError("null_floor_nats must be >= 0 and null_min >= 2")
        super().__init__(**kw)
        self.repeat_weight = float(repeat_weight)
        self.null_alpha = float(null_alpha)
        self.null_floor = float(null_floor_nats)
        self.null_min = int(null_min)
        self.column_null = bool(column_null)
        self._prev_pv = np.full((0, _NP), np.nan)  # each track row's posture vector at its last settled step
        self._z: dict[int, float] = {}
        self._t_settle = 0.0

    # ------------------------------------------------------------ repeats
    def _new_row(self, track_id: str) -> int:
        r = super()._new_row(track_id)
        self._prev_pv = _room_for_row(self._prev_pv, r)
        return r

    def _settle(self, t_s, step) -> None:
        self._t_settle = t_s
        super()._settle(t_s, step)

    def _step_lr(self, step, rows, pv, pw, pi) -> np.ndarray:
        ev, ew = self._posture_factors(pv / pi, pw)
        if self.repeat_weight < 1.0:
            # a step repeats the last with probability r_a s_wl: r = (1 - repeat_weight)(1 - c_video),
            # s = 1 - c_watch, c = min(1, TV to the step before). Its ratio g LR + 1 - g, g = 1 - r s, is
            # LR - r s LR + r s: one product of the factors widened to [ev | -r ev | r] [ew | s ew | s]
            c_v = 0.5 * np.abs(pv - self._prev_pv[rows]).sum(axis=1)
            self._prev_pv[rows] = pv
            before = self._store.lookup(self._t_settle - self.evidence_step_s + self.lags, self.watch_tolerance_s)
            c_w = 0.5 * np.abs(pw[..., :_NP] - before[..., :_NP]).sum(axis=-1).ravel()
            r = (1.0 - self.repeat_weight) * (1.0 - np.minimum(np.nan_to_num(c_v, nan=1.0), 1.0))
            s = 1.0 - np.minimum(np.nan_to_num(c_w, nan=1.0), 1.0)
            ev = np.concatenate([ev, -r[:, None] * ev, r[:, None]], axis=1)
            ew = np.concatenate([ew, s[:, None] * ew, s[:, None]], axis=1)
        return _matmul(ev, ew.T).reshape(len(pv), *pw.shape[:2])

    # ------------------------------------------------------------ the null
    def _zmax(self, n: int) -> float:
        """The (1 - alpha) quantile of the largest of n standard normal draws."""
        z = self._z.get(n)
        if z is None:
            z = self._z[n] = float(ndtri((1.0 - self.null_alpha) ** (1.0 / n)))
        return z

    def _null(self, ev: np.ndarray, axis: int) -> np.ndarray:
        """Along `axis`, the score the best of the unrelated entries stays below (1 - alpha)."""
        n = ev.shape[axis]
        m = np.take(np.partition(ev, (n - 1) // 2, axis=axis), [(n - 1) // 2], axis=axis)
        s = _MAD * np.median(np.abs(ev - m), axis=axis, keepdims=True)
        np.maximum(s, self.null_floor, out=s)
        return m + s * self._zmax(n)

    def _options(self, rows, cols, ev):
        ev, unknown = super()._options(rows, cols, ev)
        n, nw = ev.shape
        if nw >= self.null_min:
            unknown = np.maximum(unknown, self._null(ev, 1)[:, 0])
        if self.column_null and n >= self.null_min:
            ev = np.where(ev > self._null(ev, 0), ev, _BARRED)
        return ev, unknown
