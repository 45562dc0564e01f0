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
from fusion.types import Tag


def _dirichlet(diag: float, pseudo: float) -> np.ndarray:
    m = np.full((_NP, _NP), (1.0 - diag) / (_NP - 1))
    np.fill_diagonal(m, diag)
    return m * pseudo


class CalibratedMatcher(AeroTagMatcher):
    name = "calibrated"

    def __init__(self, *, stay_prior: float = 0.8, stay_pseudo: float = 20.0, correct_prior: float = 0.8,
                 confusion_pseudo: float = 30.0, learn: bool = True, learn_confusion: bool = True,
                 tag_posterior: float = 0.5, hold_posterior: float = 0.3, no_watch_pseudo: float = 5.0,
                 learn_no_watch: bool = True, robust: float = 0.4, **kw) -> None:
        super().__init__(**kw)
        if not 0 < hold_posterior <= tag_posterior < 1:
            raise ValueError("need 0 < hold_posterior <= tag_posterior < 1")
        if not 0 <= robust < 1:
            raise ValueError("robust must be in [0, 1)")
        self.robust = float(robust)
        self.tag_posterior, self.hold_posterior = float(tag_posterior), float(hold_posterior)
        self.learn_no_watch = bool(learn_no_watch)
        p0 = self.no_watch_prior if self.no_watch_prior is not None else 0.15
        self._nw_n = np.array([p0, 1.0 - p0]) * no_watch_pseudo  # Beta counts: no watch, a watch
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
        return self._robust(lr)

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

    # ------------------------------------------------------------ assignment
    @staticmethod
    def _softmax(x: np.ndarray) -> np.ndarray:
        e = np.exp(x - x.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def no_watch_probability(self) -> float:
        """The learned prior that a track wears none of the watches heard."""
        return float(self._nw_n[0] / self._nw_n.sum())

    def _tag_posteriors(self, ev: np.ndarray, p0: float) -> np.ndarray:
        """(a, n + 1): each step track's posterior of wearing each watch heard, last column none."""
        # posterior over "wears watch w" (prior (1 - p0) / n each) and "wears none we hear" (p0):
        # a tag must be likelier than every other explanation together, not merely the best one
        base = np.concatenate([ev + np.log((1.0 - p0) / ev.shape[1]), np.full((len(ev), 1), np.log(p0))], 1)
        post = self._softmax(base)
        # a watch another track of this step holds is not free: one round of exclusivity (each
        # track's prior for w times the chance that no other track wears w)
        taken = post[:, :-1].sum(axis=0, keepdims=True) - post[:, :-1]
        base[:, :-1] += np.log(np.clip(1.0 - taken, 1e-6, 1.0))
        return self._softmax(base)

    def _assign(self, t_s, step, rows, extra) -> None:
        held = {o.track_id: self.assigned.get(o.track_id) for o in step}
        super()._assign(t_s, step, rows, extra)
        present = [self._w[w] for w in self.present_watches(t_s)]
        if not present:
            return
        cols = np.array(present)
        ev = self.C[np.ix_(rows, cols)] + extra[:, cols] - self.N[rows][:, None]
        post = self._tag_posteriors(ev, self.no_watch_probability())
        col_of = {int(c): j for j, c in enumerate(cols)}
        for i, o in enumerate(step):
            tag = self.assigned.get(o.track_id)
            if tag is None or tag.watch_id is None:
                continue
            p = float(post[i, col_of[self._w[tag.watch_id]]])
            before = held.get(o.track_id)
            need = self.hold_posterior if before is not None and before.watch_id == tag.watch_id else self.tag_posterior
            if p < need:
                self.assigned[o.track_id] = Tag(t_s, o.track_id, None, float(post[i, -1]), "unknown")
        if self.learn_no_watch:
            # EM for the prior: each established track adds its posterior of wearing none we hear
            old = np.array([self.tracks[o.track_id].last_t - self.tracks[o.track_id].first_t >= 10.0
                            for o in step])
            if old.any():
                r = post[old, -1]
                w = 0.02  # per track and step: the prior moves over minutes, not steps
                self._nw_n *= 1.0 - w * old.sum() / max(self._nw_n.sum(), 1.0)
                self._nw_n += w * np.array([r.sum(), (1.0 - r).sum()])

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
        return self._robust(num / (denv[:, None] * denw))

    def _robust(self, lr: np.ndarray) -> np.ndarray:
        # classifier errors come in runs (one confusing stretch of motion spans several windows) and a
        # run looks like a short posture to one side: with probability `robust` a step's labels say
        # nothing about the pair, so no run of errors can veto the right pair by itself
        return np.clip((1.0 - self.robust) * lr + self.robust, 1e-12, 1e12)




class EagerCalibratedMatcher(CalibratedMatcher):
    """`calibrated-eager`: the same evidence, tagging the Hungarian's choice without the posterior gate.

    For missions where everyone in view is known to wear a watch (the paper's Table VII protocol):
    an early guess is then worth more than *unknown*. Elsewhere it tags bystanders (docs/fusion.md).
    """

    name = "calibrated-eager"

    def __init__(self, *, tag_posterior: float = 1e-6, hold_posterior: float = 1e-6, **kw) -> None:
        super().__init__(tag_posterior=tag_posterior, hold_posterior=hold_posterior, **kw)
