"""`calibrated`: aerotag with a posture likelihood that knows postures persist, learned online.

aerotag scores each step's posture agreement against the class frequencies, as if every step were a
fresh draw: two people standing side by side for a minute "agree" sixty times. Real people hold a
posture for tens of seconds, so a shared posture says little; what identifies a pair is that both
sides *change* together. This method compares two explanations of every (track, watch) pair with
hidden Markov chains over the true posture:

- H1 "the track wears the watch": one hidden posture chain, seen by both sides through their own
  confusion matrices;
- H0 "unrelated": two independent chains, one per side (the track's alone, the watch's alone).

The step's likelihood ratio is p(v_t, w_t | past, H1) / (p(v_t | v past) p(w_t | w past)), from
forward filters kept per pair and lag (H1), per track (H0 video) and per watch and lag (H0 watch). A
held posture is predicted by both hypotheses and adds ~0; a change on one side that the other does not
share costs, a shared change pays. Everything else (clock lag marginalised, identity switches,
bystanders as an explicit "nobody" story, the unknown column, continuity, heading) is aerotag's.

Learned online, not fixed:
- the posture transition matrix (how long people hold postures), from the tracks' own filters
  (expected transition counts, an online EM step) on top of a Dirichlet prior;
- each side's confusion matrix (label given true posture), from the pairs currently tagged with
  confidence, as expected counts (the H1 posterior over the true posture) on a Dirichlet prior.
"""
from __future__ import annotations

import numpy as np

from fusion.identity import VideoObs
from fusion.methods.aerotag import _NP, AeroTagMatcher
from fusion.types import POSTURES


def _dirichlet(diag: float, pseudo: float) -> np.ndarray:
    m = np.full((_NP, _NP), (1.0 - diag) / (_NP - 1))
    np.fill_diagonal(m, diag)
    return m * pseudo


class CalibratedMatcher(AeroTagMatcher):
    name = "calibrated"

    def __init__(self, *, stay_prior: float = 0.8, stay_pseudo: float = 20.0, correct_prior: float = 0.8,
                 confusion_pseudo: float = 30.0, learn: bool = True, learn_confusion: bool = True,
                 **kw) -> None:
        super().__init__(**kw)
        if not 0 < stay_prior < 1 or not 0 < correct_prior < 1:
            raise ValueError("stay_prior and correct_prior must be in (0, 1)")
        self.learn = bool(learn)
        self.learn_confusion = bool(learn_confusion)
        self._trans_n = _dirichlet(stay_prior, stay_pseudo)
        self._conf_n = [_dirichlet(correct_prior, confusion_pseudo) for _ in range(2)]  # video, watch
        self._refresh_model()
        nl = len(self.lags)
        self.F1 = np.zeros((0, 0, nl, _NP))  # H1 filter per (track row, watch, lag)
        self.Fv = np.zeros((0, _NP))  # H0 filter per track row
        self._started = np.zeros(0, bool)  # rows whose filter has seen a step (transition counts)
        self.Fw = np.zeros((0, nl, _NP))  # H0 filter per watch and lag

    # ------------------------------------------------------------ the model
    def _refresh_model(self) -> None:
        self.T = self._trans_n / self._trans_n.sum(axis=1, keepdims=True)
        self.Cv, self.Cw = (c / c.sum(axis=1, keepdims=True) for c in self._conf_n)
        # the chain's stationary distribution: where a filter with no past starts
        w, v = np.linalg.eig(self.T.T)
        s = np.abs(np.real(v[:, np.argmin(np.abs(w - 1.0))]))
        self.stationary = s / s.sum()

    def transition_matrix(self) -> np.ndarray:
        return self.T.copy()

    def confusion(self, side: str) -> np.ndarray:
        """Learned P(label | true posture), rows true, columns label, in POSTURES order."""
        return (self.Cv if side == "video" else self.Cw).copy()

    # ------------------------------------------------------------ storage
    def _on_new_watch(self, watch_id: str) -> None:
        super()._on_new_watch(watch_id)
        nl = len(self.lags)
        self.Fw = np.concatenate([self.Fw, np.broadcast_to(self.stationary, (1, nl, _NP))])
        # a track's past informs the posture of whoever wears a watch heard only from now on
        rows = self.F1.shape[0]
        col = np.broadcast_to(self.Fv[:, None, None, :] if rows else np.zeros((0, 1, nl, _NP)),
                              (rows, 1, nl, _NP))
        self.F1 = np.concatenate([self.F1, col], axis=1)

    def _grow(self) -> None:
        need = self.C.shape[0]
        have = self.F1.shape[0]
        if need > have:
            nw, nl = self.F1.shape[1], len(self.lags)
            self.F1 = np.concatenate([self.F1, np.zeros((need - have, nw, nl, _NP))])
            self.Fv = np.concatenate([self.Fv, np.zeros((need - have, _NP))])
            self._started = np.concatenate([self._started, np.zeros(need - have, bool)])

    def _ensure_row(self, o: VideoObs) -> int:
        fresh = o.track_id not in self._row
        r = super()._ensure_row(o)
        if fresh:
            self._grow()
            pred = self.tracks[o.track_id].predecessor
            pr = self._row.get(pred) if pred is not None else None
            if pr is not None:
                self.F1[r], self.Fv[r] = self.F1[pr], self.Fv[pr]
            else:
                self.Fv[r] = self.stationary
                self.F1[r] = self.Fw  # the watch's past informs the pair; the track brings none
        return r

    # ------------------------------------------------------------ emissions
    def _emissions(self, obs_vec: np.ndarray, conf: np.ndarray, pi: np.ndarray) -> np.ndarray:
        """(..., P) likelihood of what a side saw given each true posture; ones where it saw nothing.

        Soft posteriors count as virtual evidence: p(label | data) / prior(label), through the
        confusion matrix. Hard labels are one-hot, for which the prior is a constant that cancels.
        """
        o = np.nan_to_num(obs_vec[..., :_NP]) / pi
        e = o @ conf.T
        miss = np.isnan(obs_vec[..., 0])
        e[miss] = 1.0
        return e / np.maximum(e.max(axis=-1, keepdims=True), 1e-300)

    # ------------------------------------------------------------ evidence
    def _step_lr(self, step, rows, pv, pw, pi) -> np.ndarray:
        T = self.T
        ev = self._emissions(pv, self.Cv, pi)  # (a, P)
        ew = self._emissions(pw, self.Cw, pi)  # (W, L, P)
        nw, nl = pw.shape[:2]
        a = len(step)
        pred1 = (self.F1[rows].reshape(-1, _NP) @ T).reshape(a, nw, nl, _NP)
        joint = pred1 * ev[:, None, None, :]
        joint *= ew[None]
        num = joint.sum(axis=-1)  # (a, W, L)
        prev_v = self.Fv[rows]
        predv = prev_v @ T
        jv = predv * ev
        denv = jv.sum(axis=-1)
        predw = (self.Fw.reshape(-1, _NP) @ T).reshape(nw, nl, _NP)
        jw = predw * ew
        denw = jw.sum(axis=-1)
        self.F1[rows] = joint / np.maximum(num[..., None], 1e-300)
        self.Fv[rows] = jv / denv[:, None]
        self.Fw = jw / denw[..., None]
        if self.learn:
            self._learn(step, rows, prev_v, ev, pv, pw, pi, joint, num)
        lr = num / (denv[:, None, None] * denw[None])
        return np.clip(lr, 1e-12, 1e12)

    def _learn(self, step, rows, prev_v, ev, pv, pw, pi, joint, num) -> None:
        # transitions: expected counts xi(x, x') ~ f_prev(x) T(x, x') e(x') from each track's filter
        # (an online EM step on filtered, not smoothed, posteriors), for tracks with a past
        seen = ~np.isnan(pv[:, 0]) & self._started[rows]
        if seen.any():
            xi = prev_v[seen][:, :, None] * self.T[None] * ev[seen][:, None, :]
            xi /= xi.sum(axis=(1, 2), keepdims=True)
            self._trans_n += xi.sum(axis=0)
        self._started[rows] = True
        seen = ~np.isnan(pv[:, 0])
        if self.learn_confusion:
            # confusions: from the pairs tagged with confidence, the H1 posterior over the true posture
            for i, o in enumerate(step):
                tag = self.assigned.get(o.track_id)
                if tag is None or tag.watch_id is None or tag.state != "tagged" or not seen[i]:
                    continue
                w = self._w[tag.watch_id]
                lag = self._lag_map[rows[i], w]
                if np.isnan(pw[w, lag, 0]) or num[i, w, lag] <= 0:
                    continue
                g = joint[i, w, lag] / num[i, w, lag]
                for side, o_vec, C in ((0, pv[i, :_NP], self.Cv), (1, pw[w, lag, :_NP], self.Cw)):
                    # E-step: which label the side "really" output, given the true posture and what
                    # it said (a soft posterior spreads over labels: not every spread is an error)
                    r = (np.nan_to_num(o_vec) / pi)[None, :] * C
                    r /= np.maximum(r.sum(axis=1, keepdims=True), 1e-300)
                    self._conf_n[side] += g[:, None] * r
        self._refresh_model()

    def _provisional_lr(self, obs, rows, pw, lag, pi) -> np.ndarray:
        T = self.T
        pv = self._posture_matrix(obs)
        ev = self._emissions(pv, self.Cv, pi)  # (m, P)
        nw = pw.shape[0]
        cols = np.arange(nw)[None, :]
        pwl = pw[cols, lag]  # (m, W, P + 1) each pair at its lag
        ew = self._emissions(pwl, self.Cw, pi)
        f1 = self.F1[rows[:, None], cols, lag]  # (m, W, P)
        num = ((f1 @ T) * ev[:, None, :] * ew).sum(axis=-1)
        denv = ((self.Fv[rows] @ T) * ev).sum(axis=-1)
        denw = ((self.Fw[cols, lag] @ T) * ew).sum(axis=-1)
        return np.clip(num / (denv[:, None] * denw), 1e-12, 1e12)


__all__ = ["CalibratedMatcher", "POSTURES"]
