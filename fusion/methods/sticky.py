"""`sticky`: calibrated's two hidden-Markov explanations, with classifier errors that come in runs.

`calibrated` compares H1 "one true-posture chain seen by both sides" against H0 "two independent
chains" and assumes each side's label errs afresh every step. A posture classifier that is wrong
tends to stay wrong for a few windows (one confusing stretch of motion spans several): under H1 a
5-s run of a wrong label on one side costs five steps of disagreement, while H0 explains it as a
short posture of that side's own. So here each side also carries a hidden error state:

- ok: the label follows the true posture through the side's confusion matrix;
- stuck: the classifier repeats one label whatever the truth (the label it had when it got stuck,
  drawn from the label frequencies).

ok -> stuck with probability s per step; a stuck run passes through K phases (`stuck_phases`), each
held with probability 1 - h (mean run K / h steps): an Erlang run length, so a run of a few steps is
cheap and a minute of disagreement is not (with one phase, geometric runs, a watchless person and an
out-of-view wearer could disagree for a minute at a fraction of a nat a second). A label emitted on
getting stuck has probability pi(l); staying stuck, the same label as the step before. The emission
depends on the error state's transition, so each side's step is a matrix M[e, e'](x') of transition
times emission. The chains per pair and lag (H1) run over (e_video, e_watch, true posture), per track
and per watch and lag (H0) over (e, true posture). A run of wrong labels is then one entry into
"stuck" (paid once, under either hypothesis) and a few cheap steps of staying.

Learned online, from the pairs whose tag is sure (under H1 the two sides tell a stuck run from a real
posture: only a shared change is one), as expected counts on Dirichlet priors: the posture transition
matrix, each side's error-state chain (s and h: how often and how long a classifier is stuck) and
each side's confusion while ok. Nothing is fixed to the simulator's settings; the priors are weak
(docs/fusion.md). The unknown gate is calibrated's ("a tag must be likelier than every other
explanation together"), with one more explanation: a watch may be worn by nobody in view. Everything
else (clock lag marginalised, switch recursion, continuity, heading) is calibrated's and aerotag's.
"""
from __future__ import annotations

import numpy as np

from fusion.identity import VideoObs
from fusion.methods.aerotag import _NP, _room_for_row
from fusion.methods.calibrated import CalibratedMatcher


def _chain(start: float, advance: float, phases: int) -> np.ndarray:
    """Error-state chain over (ok, stuck phase 1..K): ok -> stuck 1 with `start`; each phase held
    with 1 - `advance`, then the next phase (after the last, ok again)."""
    e = np.zeros((phases + 1, phases + 1))
    e[0, 0], e[0, 1] = 1.0 - start, start
    for k in range(1, phases + 1):
        e[k, k] = 1.0 - advance
        e[k, k + 1 if k < phases else 0] = advance
    return e


class StickyMatcher(CalibratedMatcher):
    name = "sticky"

    def __init__(self, *, stuck_prior: float = 0.05, unstick_prior: float = 0.3, stuck_pseudo: float = 20.0,
                 correct_prior: float = 0.9, robust: float = 0.1, learn_stuck: bool = True,
                 out_of_view_floor: float = 0.05, sinkhorn_iters: int = 5, stuck_phases: int = 2,
                 learn_posterior: float = 0.9, **kw) -> None:
        if not 0 < stuck_prior < 1 or not 0 < unstick_prior < 1:
            raise ValueError("stuck_prior and unstick_prior must be in (0, 1)")
        if stuck_pseudo <= 0:
            raise ValueError("stuck_pseudo must be > 0")
        if stuck_phases < 1:
            raise ValueError("stuck_phases must be >= 1")
        self.phases = int(stuck_phases)
        # Beta counts per side (video, watch): [ok stays, ok gets stuck], [a phase holds, it advances]
        adv = min(0.95, unstick_prior * self.phases)  # the same mean run, 1 / unstick_prior steps
        self._err_n = [np.array([[1.0 - stuck_prior, stuck_prior], [1.0 - adv, adv]]) * stuck_pseudo
                       for _ in range(2)]
        self.learn_stuck = bool(learn_stuck)
        if not 0 < learn_posterior < 1:
            raise ValueError("learn_posterior must be in (0, 1)")
        self.learn_posterior = float(learn_posterior)
        self._sure: dict[str, float] = {}  # each track's posterior of the tag it holds
        self._last_post = None
        if not 0 < out_of_view_floor < 0.95 or sinkhorn_iters < 0:
            raise ValueError("out_of_view_floor must be in (0, 0.95) and sinkhorn_iters >= 0")
        self.out_of_view_floor, self.sinkhorn_iters = float(out_of_view_floor), int(sinkhorn_iters)
        self._prev_pv = np.full((0, _NP), np.nan)
        self._t_query = 0.0
        super().__init__(correct_prior=correct_prior, robust=robust, **kw)
        nl = len(self.lags)
        ne = self.phases + 1
        # H1: (watch, lag, track row, e_video, e_watch, x); watch and lag first, so that the watch's
        # step is one batched product per (watch, lag) over every track
        self.F1 = np.zeros((0, nl, 0, ne, ne, _NP))
        self.Fv = np.zeros((0, ne, _NP))  # H0 video: (track row, e, x)
        self.Fw = np.zeros((0, nl, ne, _NP))  # H0 watch: (watch, lag, e, x)

    # ------------------------------------------------------------ the model
    def _refresh_model(self) -> None:
        super()._refresh_model()
        chains, stats = [], []
        for n in self._err_n:
            start, adv = n[0, 1] / n[0].sum(), n[1, 1] / n[1].sum()
            chains.append(_chain(start, adv, self.phases))
            st = np.r_[1.0, np.full(self.phases, start / adv)]  # time in each state: ok 1, a phase s / h
            stats.append(st / st.sum())
        self.Ev, self.Ew = chains
        sv, sw = stats
        self.stat_v = sv[:, None] * self.stationary[None, :]  # (E, P)
        self.stat_w = sw[:, None] * self.stationary[None, :]
        self._sw = sw

    def stuck_chain(self, side: str) -> np.ndarray:
        """Learned error-state chain, rows and columns ok, stuck phase 1..K."""
        return (self.Ev if side == "video" else self.Ew).copy()

    def mean_run_steps(self, side: str) -> float:
        """Learned mean length of a run of errors (steps)."""
        return float(self.phases / (self.Ev if side == "video" else self.Ew)[1, 2 if self.phases > 1 else 0])

    # ------------------------------------------------------------ storage
    def _on_new_watch(self, watch_id: str) -> None:
        # CalibratedMatcher._on_new_watch assumes its own shapes: grow ours here instead
        super(CalibratedMatcher, self)._on_new_watch(watch_id)
        nl = len(self.lags)
        ne = self.phases + 1
        self.Fw = np.concatenate([self.Fw, np.broadcast_to(self.stat_w, (1, nl, ne, _NP))])
        rows = self.F1.shape[2]
        col = self.Fv[None, None, :, :, None, :] * self._sw[None, None, None, None, :, None]
        col = np.broadcast_to(col, (1, nl, rows, ne, ne, _NP))
        self.F1 = np.concatenate([self.F1, col], axis=0)

    def _new_row(self, track_id: str) -> int:
        r = super()._new_row(track_id)
        self._prev_pv = _room_for_row(self._prev_pv, r)
        return r

    def _grow(self) -> None:
        need = self.C.shape[0]
        have = self.F1.shape[2]
        if need > have:
            nw, nl, ne = self.F1.shape[0], len(self.lags), self.phases + 1
            self.F1 = np.concatenate([self.F1, np.zeros((nw, nl, need - have, ne, ne, _NP))], axis=2)
            self.Fv = np.concatenate([self.Fv, np.zeros((need - have, ne, _NP))])
            self._started = np.concatenate([self._started, np.zeros(need - have, bool)])

    def _ensure_row(self, o: VideoObs) -> int:
        fresh = o.track_id not in self._row
        r = super(CalibratedMatcher, self)._ensure_row(o)
        if fresh:
            self._grow()
            pred = self.tracks[o.track_id].predecessor
            pr = self._row.get(pred) if pred is not None else None
            if pr is not None:
                self.F1[:, :, r], self.Fv[r] = self.F1[:, :, pr], self.Fv[pr]
                self._prev_pv[r] = self._prev_pv[pr]
            else:
                self.Fv[r] = self.stat_v
                sv = self.stat_v.sum(axis=1)
                # the watch's past informs the pair; the track brings none
                self.F1[:, :, r] = sv[None, None, :, None, None] * self.Fw[:, :, None, :, :]
        return r

    # ------------------------------------------------------------ emissions
    def _watch_vectors(self, t_s: float) -> np.ndarray:
        self._t_query = t_s  # the step whose watch labels these are: the step before is one back
        return super()._watch_vectors(t_s)

    def _step_matrices(self, obs: np.ndarray, prev: np.ndarray, conf: np.ndarray, chain: np.ndarray,
                       pi: np.ndarray) -> np.ndarray:
        """(..., E, E, P): M[e, e'](x') = P(e -> e') p(label | e -> e', x'), in one scale (virtual
        evidence over pi: a hard label l weighs 1 / pi(l)); the chain alone where a side said nothing."""
        o = np.nan_to_num(obs[..., :_NP]) / pi
        e_ok = o @ conf.T  # (..., P)
        miss = np.isnan(obs[..., 0])
        e_ok[miss] = 1.0
        # getting stuck: on a label drawn from pi, so sum_l o(l) / pi(l) pi(l) = 1; staying stuck: the
        # same label as the step before (unknown before: drawn from pi again)
        same = (o * np.nan_to_num(prev[..., :_NP], nan=0.0)).sum(axis=-1)
        same[np.isnan(prev[..., 0]) | miss] = 1.0
        ne = chain.shape[0]
        m = np.empty(obs.shape[:-1] + (ne, ne, _NP))
        m[..., :, 0, :] = chain[:, 0, None] * e_ok[..., None, :]
        m[..., 0, 1:, :] = chain[0, 1:, None]
        m[..., 1:, 1:, :] = chain[1:, 1:, None] * same[..., None, None, None]
        scale = np.maximum(m.max(axis=(-3, -2, -1), keepdims=True), 1e-300)  # cancels in the ratio
        return m / scale

    @staticmethod
    def _through(g: np.ndarray, m: np.ndarray, axis: int) -> np.ndarray:
        """A side's step matrices m (..., E, E', P) applied along the error axis of the predicted
        state g: axis -3 the video side of (..., Ev, Ew, P), -2 the watch side of (..., Ev, Ew, P) or
        the one side of (..., E, P)."""
        out = None
        for e in range(m.shape[-3]):
            if axis == -3:
                t = g[..., e:e + 1, :, :] * m[..., e, :, None, :]
            elif g.ndim == m.ndim:
                t = g[..., :, e:e + 1, :] * m[..., None, e, :, :]
            else:
                t = g[..., e:e + 1, :] * m[..., e, :, :]
            out = t if out is None else out + t
        return out

    def _watch_step(self, mw: np.ndarray) -> np.ndarray:
        """(..., Ew P, Ew P): the posture chain's step, then the watch's step matrices, as one matrix
        over (e_watch, x) per watch and lag."""
        ne = mw.shape[-2]
        g = self.T[None, :, None, :] * mw[..., :, None, :, :]
        # g[..., ew, x, ew', x'] = T(x, x') Mw[ew, ew'](x')
        return g.reshape(*mw.shape[:-3], ne * _NP, ne * _NP)

    def _watch_then_video(self, f: np.ndarray, gw: np.ndarray, mv: np.ndarray) -> np.ndarray:
        """f (W, L, a, Ev, Ew, P) one step on: gw (W, L, Ew P, Ew P) per watch and lag, then the video
        side's step matrices mv (a, Ev, Ev', P)."""
        nw, nl, a, ne = f.shape[:4]
        g = f.reshape(nw, nl, a * ne, ne * _NP) @ gw  # one batched product per (watch, lag)
        return self._video_step(g.reshape(f.shape), mv)

    def _video_step(self, g: np.ndarray, mv: np.ndarray) -> np.ndarray:
        """g (..., a, Ev, Ew, P) through mv (a, Ev, Ev', P): an error state either holds or moves one
        on (ok -> stuck 1 -> ... -> stuck K -> ok), so each new state has two sources."""
        ne = mv.shape[1]
        src = np.r_[ne - 1, np.arange(ne - 1)]  # the state before e' in the cycle
        keep = mv[:, np.arange(ne), np.arange(ne)]  # (a, Ev', P)
        move = mv[:, src, np.arange(ne)]
        return g * keep[:, :, None, :] + g[..., src, :, :] * move[:, :, None, :]

    # ------------------------------------------------------------ evidence
    def _step_lr(self, step, rows, pv, pw, pi) -> np.ndarray:
        T = self.T
        pw_prev = self._store.lookup(self._t_query - self.evidence_step_s + self.lags, self.watch_tolerance_s)
        mv = self._step_matrices(pv, self._prev_pv[rows], self.Cv, self.Ev, pi)  # (a, E, E, P)
        mw = self._step_matrices(pw, pw_prev, self.Cw, self.Ew, pi)  # (W, L, E, E, P)
        sel = self._as_index(rows)
        prev1 = self.F1[:, :, sel]  # (W, L, a, Ev, Ew, P)
        h = self._watch_then_video(prev1, self._watch_step(mw), mv)
        num = h.sum(axis=(-3, -2, -1))  # (W, L, a)
        prev_v = self.Fv[rows]
        gv = prev_v @ T  # (a, 2, P)
        hv = self._through(gv, mv, -2)  # (a, E, P)
        denv = hv.sum(axis=(-2, -1))
        gw = self.Fw @ T
        hw = self._through(gw, mw, -2)
        denw = hw.sum(axis=(-2, -1))
        if self.learn:  # before the filters move on: it reads their previous state
            self._learn_sticky(step, rows, pv, pw, pw_prev, prev1, mv, mw, pi)
        h /= np.maximum(num[..., None, None, None], 1e-300)
        self.F1[:, :, sel] = h
        num = num.transpose(2, 0, 1)  # (a, W, L)
        self.Fv[rows] = hv / np.maximum(denv[:, None, None], 1e-300)
        self.Fw = hw / np.maximum(denw[..., None, None], 1e-300)
        seen = ~np.isnan(pv[:, 0])
        self._prev_pv[rows[seen]] = pv[seen]
        lr = num / np.maximum(denv[:, None, None] * denw[None], 1e-300)
        return self._robust(lr)

    def _provisional_lr(self, obs, rows, pw, lag, pi) -> np.ndarray:
        T = self.T
        pv = self._posture_matrix(obs)
        nw = pw.shape[0]
        cols = np.arange(nw)[None, :]
        pw_prev = self._store.lookup(self._t_query - self.evidence_step_s + self.lags, self.watch_tolerance_s)
        mv = self._step_matrices(pv, self._prev_pv[rows], self.Cv, self.Ev, pi)  # (m, E, E, P)
        mw = self._step_matrices(pw[cols, lag], pw_prev[cols, lag], self.Cw, self.Ew, pi)  # (m, W, E, E, P)
        f = self.F1[cols, lag, rows[:, None]]  # (m, W, Ev, Ew, P)
        ne = self.phases + 1
        g = f.reshape(*f.shape[:2], ne, ne * _NP) @ self._watch_step(mw)
        h = self._video_step(g.reshape(f.shape).transpose(1, 0, 2, 3, 4), mv).transpose(1, 0, 2, 3, 4)
        num = h.sum(axis=(-3, -2, -1))
        gv = self.Fv[rows] @ T
        denv = self._through(gv, mv, -2).sum(axis=(-2, -1))
        gw = self.Fw[cols, lag] @ T  # (m, W, E, P)
        denw = self._through(gw, mw, -2).sum(axis=(-2, -1))
        return self._robust(num / np.maximum(denv[:, None] * denw, 1e-300))

    def _learn_sticky(self, step, rows, pv, pw, pw_prev, prev1, mv, mw, pi) -> None:
        """Expected counts (an online EM step on filtered posteriors) from the pairs whose tag has a
        posterior of at least `learn_posterior`: posture transitions, each side's error-state
        transitions, each side's confusion while ok. A wrong pair learnt from teaches that errors run
        long, which makes wrong pairs cheaper still: only the sure ones teach."""
        idx, ws, lags = [], [], []
        for i, o in enumerate(step):
            tag = self.assigned.get(o.track_id)
            if (tag is None or tag.watch_id is None or np.isnan(pv[i, 0])
                    or self._sure.get(o.track_id, 0.0) < self.learn_posterior):
                continue
            w = self._w[tag.watch_id]
            lag = self._lag_map[rows[i], w]
            if np.isnan(pw[w, lag, 0]):
                continue
            idx.append(i)
            ws.append(w)
            lags.append(lag)
        if not idx:
            self._refresh_model()
            return
        i, w, lag = np.array(idx), np.array(ws), np.array(lags)
        f = prev1[w, lag, i]  # (n, ev, ew, x)
        # xi[n, ev, ew, x, ev', ew', x'] = f T(x, x') Mv[ev, ev'](x') Mw[ew, ew'](x')
        xi = np.einsum("nabx,xy,nacy,nbdy->nabxcdy", f, self.T, mv[i], mw[w, lag], optimize=True)
        z = xi.sum(axis=(1, 2, 3, 4, 5, 6), keepdims=True)
        ok = (z > 0).ravel()
        if not ok.any():
            self._refresh_model()
            return
        xi = xi[ok] / z[ok]
        self._trans_n += xi.sum(axis=(0, 1, 2, 4, 5))
        if self.learn_stuck:
            for side, e in ((0, xi.sum(axis=(0, 2, 3, 5, 6))), (1, xi.sum(axis=(0, 1, 3, 4, 6)))):
                hold = np.trace(e[1:, 1:])
                self._err_n[side] += np.array([[e[0, 0], e[0, 1]], [hold, e[1:].sum() - hold]])
        if self.learn_confusion:
            post = xi.sum(axis=(1, 2, 3))  # (n, ev', ew', x')
            for side, o_vec, C, g in ((0, pv[i][ok], self.Cv, post[:, 0].sum(axis=1)),
                                      (1, pw[w, lag][ok], self.Cw, post[:, :, 0].sum(axis=1))):
                # the label a side "really" output given the true posture while ok (a soft posterior
                # spreads over labels: not every spread is an error)
                r = (np.nan_to_num(o_vec[:, :_NP]) / pi)[:, None, :] * C[None]
                r /= np.maximum(r.sum(axis=2, keepdims=True), 1e-300)
                self._conf_n[side] += (g[:, :, None] * r).sum(axis=0)
        self._refresh_model()

    # ------------------------------------------------------------ assignment
    def _tag_posteriors(self, ev: np.ndarray, p0: float) -> np.ndarray:
        """(a, n + 1): each step track's posterior of wearing each watch heard, last column none.

        Both sides have a "nobody" explanation: a track may wear none of the watches heard (odds
        p0 / (1 - p0) against one of the n), and a watch may be worn by nobody in view (odds q / (1 - q)
        against one of the a tracks). q is what the step implies, not a setting: of n watches heard, the
        a tracks wear about a (1 - p0), so the share out of view is 1 - a (1 - p0) / n. Sinkhorn
        scaling of that table (each track's row and each watch's column a distribution) approximates
        the matching's marginals: a watch whose wearer is out of view is not free for the taking.
        """
        a, n = ev.shape
        q = float(np.clip(1.0 - a * (1.0 - p0) / n, self.out_of_view_floor, 0.95))
        logk = np.empty((a + 1, n + 1))
        logk[:a, :n] = ev - ev.max()
        logk[:a, n] = np.log(n * p0 / (1.0 - p0)) - ev.max()
        logk[a, :n] = np.log(a * q / (1.0 - q)) - ev.max()
        logk[a, n] = -np.inf
        for _ in range(self.sinkhorn_iters):
            logk[:a] -= np.logaddexp.reduce(logk[:a], axis=1, keepdims=True)
            logk[:, :n] -= np.logaddexp.reduce(logk[:, :n], axis=0, keepdims=True)
        logk[:a] -= np.logaddexp.reduce(logk[:a], axis=1, keepdims=True)
        self._last_post = np.exp(logk[:a])
        return self._last_post

    def _assign(self, t_s, step, rows, extra) -> None:
        self._last_post = None
        super()._assign(t_s, step, rows, extra)
        post = self._last_post
        if post is None:
            return
        col_of = {self._w[w]: j for j, w in enumerate(self.present_watches(t_s))}
        for i, o in enumerate(step):
            tag = self.assigned.get(o.track_id)
            j = col_of.get(self._w[tag.watch_id]) if tag is not None and tag.watch_id is not None else None
            self._sure[o.track_id] = 0.0 if j is None else float(post[i, j])


class EagerStickyMatcher(StickyMatcher):
    """`sticky-eager`: the same evidence, tagging the Hungarian's choice without the posterior gate,
    for missions where everyone in view is known to wear a watch (the Table VII protocol)."""

    name = "sticky-eager"

    def __init__(self, *, tag_posterior: float = 1e-6, hold_posterior: float = 1e-6, **kw) -> None:
        super().__init__(tag_posterior=tag_posterior, hold_posterior=hold_posterior, **kw)
