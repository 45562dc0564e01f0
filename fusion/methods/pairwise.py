"""`pairwise`: a plain per-pair log-likelihood ratio, summed over time, and a Hungarian per step.

For every (track, watch) pair the matcher sums, step by step, the log-likelihood ratio of "the track
wears the watch" (one person, seen by both sides) against "independent" (two people):

- Postures. Each side reports posterior probabilities over POSTURES (a hard label is one-hot) through
  its own confusion matrix C (rows: true posture, columns: label; `video_error`, `watch_error` spread
  evenly over the wrong labels). With class prior pi, the step's ratio is
      sum_x pi(x) e_v(x) e_w(x) / ((sum_x pi(x) e_v(x)) (sum_x pi(x) e_w(x))),  e = C (p / pi),
  the soft posterior counting as virtual evidence. A confusion on either side bounds the ratio, so one
  wrong label is a bounded cost, not a veto.
- Clock. The watch's clock lag is a hidden state on a grid, filtered per pair and marginalised (the
  lag model and the coarse per-watch offset from arrival times are aerotag's).
- Motion, where both sides have it: a walking track's direction of travel against the watch's compass
  (aerotag's von Mises ratio, tempered), and stop/start: the track moving or still on the ground
  against the watch's linear acceleration above or below `still_acc_m_s2`, as a 2 x 2 table with
  `motion_error` errors per side.

Identity switches: within `near_m` of another track, a track's pair may take over that track's
pair's evidence less `swap_nats` (the tracker swapped their ids). Elsewhere, unlike aerotag, nothing
caps how far a pair falls behind: a long shared posture adds the same to every
pair standing together and the right pair keeps the lead its disagreements earned. Evidence is carried
to a new track only when it continues one that vanished (the same linking as aerotag).

Assignment: one Hungarian problem per step over the step's tracks and the watches heard recently,
each track with its own *unknown* option worth max(`tag_threshold_nats`, log(n p / (1 - p))) (n watches
heard, p = `no_watch_prior`): the bystander hypothesis. A watch claims at most one track; a watch not
heard for `watch_timeout_s` is not offered, so it claims nobody.
"""
from __future__ import annotations

import math

import numpy as np

from fusion.identity import WatchObs
from fusion.methods.aerotag import _NP, AeroTagMatcher, _matmul, _WatchStore


def _confusion(error: float) -> np.ndarray:
    c = np.full((_NP, _NP), error / (_NP - 1))
    np.fill_diagonal(c, 1.0 - error)
    return c


class PairwiseMatcher(AeroTagMatcher):
    name = "pairwise"

    def __init__(self, *, video_error: float = 0.2, watch_error: float = 0.2, tag_threshold_nats: float = 2.0,
                 inherit_weight: float = 0.7, motion_error: float = 0.25, still_acc_m_s2: float = 0.5,
                 motion_weight: float = 0.3, moving_m_s: float = 0.4, swap_nats: float | None = 4.0,
                 far_switch_nats: float | None = None, memory_s: float | None = 90.0,
                 motion_terms=None, **kw) -> None:
        for name, v in (("video_error", video_error), ("watch_error", watch_error)):
            if not 0 < v < 1 - 1.0 / _NP:  # beyond, a label would say more about the wrong postures
                raise ValueError(f"{name} must be in (0, {1 - 1.0 / _NP:.2f})")
        if not 0 < motion_error < 0.5:
            raise ValueError("motion_error must be in (0, 0.5)")
        if still_acc_m_s2 <= 0 or motion_weight < 0:
            raise ValueError("still_acc_m_s2 must be > 0 and motion_weight >= 0")
        super().__init__(tag_threshold_nats=tag_threshold_nats, inherit_weight=inherit_weight,
                         moving_m_s=moving_m_s, motion_terms=motion_terms, **kw)
        self.Cv, self.Cw = _confusion(video_error), _confusion(watch_error)
        self.swap_nats = None if swap_nats is None else float(swap_nats)
        if memory_s is not None and memory_s <= 0:
            raise ValueError("memory_s must be > 0 (or None: never forget)")
        self.memory_s = None if memory_s is None else float(memory_s)
        self.far_switch_nats = None if far_switch_nats is None else float(far_switch_nats)
        self.still_acc = float(still_acc_m_s2)
        self.motion_weight = float(motion_weight)
        # stop/start: P(both sides say "moving" or "still" alike) under one person and under two
        self._motion_err = float(motion_error)
        self._acc = _WatchStore()  # the watches' linear acceleration, in the store's heading column
        # learned motion terms (`motion_terms`, kept by AeroTagMatcher) replace the stop/start table
        # above, whose error rate is a guess

    # ------------------------------------------------------------ input
    def _on_new_watch(self, watch_id: str) -> None:
        super()._on_new_watch(watch_id)
        self._acc.add_watch()

    def add_watch(self, obs: WatchObs) -> None:
        if obs.acc_lin_m_s2 is not None and not (math.isfinite(obs.acc_lin_m_s2) and obs.acc_lin_m_s2 >= 0):
            raise ValueError(f"watch {obs.watch_id}: acc_lin_m_s2 must be a finite number >= 0")
        super().add_watch(obs)
        if obs.acc_lin_m_s2 is not None:
            self._acc.add(self._w[obs.watch_id], obs.t_s, None, obs.acc_lin_m_s2)

    # ------------------------------------------------------------ evidence
    def _posture_lr(self, pvn: np.ndarray, pw: np.ndarray) -> np.ndarray:
        """(a, W, L) posture likelihood ratios; pvn (a, P) video posteriors over the prior pi."""
        ev, ew = self._posture_factors(pvn, pw)
        return _matmul(ev, ew.T).reshape(len(pvn), *pw.shape[:2])

    def _posture_factors(self, pvn: np.ndarray, pw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(a, P) and (W L, P) factors whose product is the posture likelihood ratio of every pair
        and lag; each video row sums to 1 (a side that saw nothing: the prior row, or a row of ones)."""
        pi = self._prior_sum / self._prior_sum.sum()
        nw, nl = pw.shape[:2]
        # both sides normalised first, so the ratio is one matrix product: sum_x [pi e_v / (pi . e_v)](x)
        # [e_w / (pi . e_w)](x); a side that saw nothing is a row that makes the ratio 1
        ev = np.nan_to_num(pvn) @ self.Cv.T  # (a, P): p(video says | true x), up to a constant
        ev *= pi
        ev /= np.maximum(ev.sum(axis=1, keepdims=True), 1e-300)
        miss_v = np.isnan(pvn[:, 0])
        ev[miss_v] = pi
        pwf = pw.reshape(nw * nl, _NP + 1)[:, :_NP]
        ew = (np.nan_to_num(pwf) / pi) @ self.Cw.T  # (W L, P)
        ew /= np.maximum(ew @ pi, 1e-300)[:, None]
        ew[np.isnan(pwf[:, 0])] = 1.0
        return ev, ew

    def _motion_log_lr(self, t_s: float, step, lag_cells: np.ndarray) -> np.ndarray:
        """(a, W) stop/start log-likelihood ratios, each pair at its lag cell (0 where a side cannot tell)."""
        a, nw = len(step), len(self._ids)
        if self.motion_weight == 0 or not any(self._acc.n):
            return np.zeros((a, nw))
        speed = np.array([self._speed(o.track_id, t_s) for o in step])
        if not np.isfinite(speed).any():
            return np.zeros((a, nw))
        self._acc.offset[:] = self._store.offset
        self._acc.horizon = self._store.horizon
        acc = self._acc.lookup(t_s + self.lags, self.watch_tolerance_s)[..., _NP]  # (W, L)
        acc_pair = acc[np.arange(nw)[None, :], lag_cells]  # (a, W)
        e = self._motion_err
        agree = math.log(((1 - e) ** 2 + e ** 2) / 0.5)  # against two independent sides split 50/50
        disagree = math.log((2 * e * (1 - e)) / 0.5)
        same = (acc_pair > self.still_acc) == (speed > self.moving_m_s)[:, None]
        out = np.where(same, agree, disagree)
        out[~np.isfinite(acc_pair) | ~np.isfinite(speed)[:, None]] = 0.0
        return self.motion_weight * out

    def _speed(self, track_id: str, t_s: float) -> float:
        h = self.tracks[track_id].en_history
        if len(h) < 2:
            return math.nan
        k = len(h) - 1
        while k > 0 and h[k][0] > t_s + 1e-9:
            k -= 1
        j = k
        while j > 0 and h[j - 1][0] >= t_s - self.heading_span_s - 1e-9:
            j -= 1
        if k == j or abs(h[k][0] - t_s) > 0.6:
            return math.nan
        dt = h[k][0] - h[j][0]
        return math.hypot(h[k][1] - h[j][1], h[k][2] - h[j][2]) / dt if dt > 0 else math.nan

    def _extra_log_lr(self, t_s, step, sel, w):
        if self._mterms is not None:
            return super()._extra_log_lr(t_s, step, sel, w)
        return w[:, None] * self._motion_log_lr(t_s, step, self._lag_map[sel])

    def _accumulate(self, step, sel, w, logz) -> None:
        prev = self.C[sel]
        if self.swap_nats is not None:
            # trackers swap ids where people meet: near another track, a track may since have taken
            # over that track's person, at a price; far from everyone, nothing caps a pair's deficit
            i, j = self._near_pairs(step)
            if len(i):
                # each track's best neighbour story (i comes sorted, so one reduction per track)
                rows, first = np.unique(i, return_index=True)
                took = np.maximum.reduceat(prev[j] - self.swap_nats, first, axis=0)
                prev = prev.copy()
                prev[rows] = np.maximum(prev[rows], took)
        if self.far_switch_nats is not None:
            # a swap unseen (no positions) or far: dear enough that a long shared posture cannot pay it
            best = prev.max(axis=1, initial=0.0)
            prev = np.maximum(prev, (best - self.far_switch_nats)[:, None])
        if self.memory_s is not None:
            # old evidence fades (time constant memory_s): a swap the tracker made unseen is undone
            # within minutes, while a shared posture still adds alike to every pair that shares it
            prev = prev * np.exp(-w * self.evidence_step_s / self.memory_s)[:, None]
        self.C[sel] = prev + logz

    def _unknown_nats(self, n_watches: int) -> float:
        p = self.no_watch_prior
        base = -math.inf if p is None else math.log(max(n_watches, 1) * p / (1.0 - p))
        return max(self.tag_nats, base)
