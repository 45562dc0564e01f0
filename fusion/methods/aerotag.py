"""`aerotag`: the default matcher — online Bayesian evidence per (track, watch) pair.

For each pair the matcher keeps the log-likelihood ratio "this track wears this watch" against "they
are unrelated", accumulated step by step:

- Soft postures. With posture posteriors p_v (video) and p_w (watch) under the class prior pi, the
  likelihood ratio of one step is  LR = (1 - eps) * sum_s p_v(s) p_w(s) / pi(s) + eps : the two
  observe one posture except with probability eps (a misclassification on either side), which keeps
  one wrong label from vetoing a pair. Hard labels are one-hot posteriors.
- Clock offset and drift. Each pair carries a posterior over the watch's clock lag on a grid
  (`lags_s`); it is a hidden Markov chain (a lag moves one cell per step with probability
  `lag_step_prob`, which follows drift) filtered forward, and the pair's evidence is the log of the
  forward normaliser: the lag is marginalised, not guessed. `lag_estimate(track, watch)` reports it.
- Identity switches. A tracker may hand one person's id to another (people crossing). The pair's
  evidence follows a change-point recursion: "track a wears w now" either continued from the last
  step, or began at this step from the track's best story so far (or from "nobody") at a price of
  `switch_nats`. Trackers swap ids where people meet, and a swap hands a track its neighbour's
  person: so within `near_m` of another track b the price is `switch_near_nats` for the watch b's
  best story wears and `switch_near_other_nats` for any other (`swap_transfer`; without it,
  `switch_near_nats` for every watch), and a swap is followed within a few steps while a chance
  streak with some other watch (one whose wearer is out of view, say) is not.
- Motion. When a track walks (> `moving_m_s` over `heading_span_s`), its direction of travel on the
  ground is compared with the watch's compass heading (von Mises, `heading_sigma_deg`, with
  `heading_mismatch` outliers), tempered by `heading_weight` since a heading persists. With
  `learn_heading_offset` each pair learns the constant angle between the watch's axis and the
  walking direction (a wrist-worn watch) instead of assuming zero (chest-worn, as the second paper).
- Learned motion (`motion_terms`, off unless given): the tables of fusion/motion_terms.py (walking
  or still, turn rate, starts and stops, and a compass table that then replaces the von Mises term),
  each pair at its lag, added to the step's evidence.
- Causality. A step's evidence is settled `delay_s` after it (the watch samples at its lags have
  arrived by then); meanwhile the unsettled steps count provisionally at each pair's most probable
  lag, so tags are not `delay_s` late.
- Assignment. Every step solves one Hungarian problem (scipy) over the tracks of the step
  and the watches heard recently, with an explicit *unknown* column per track, so a person without
  a watch and a watch whose wearer is out of view stay unpaired. Unknown is worth, over the track's
  "nobody" evidence, log(n p / (1 - p)) nats with n watches heard and p = `no_watch_prior` the prior
  that a track wears none of them (each watch equally likely otherwise): with few watches a little
  evidence decides, with many a chance match is likelier and more is needed (`no_watch_prior=None`:
  a flat `tag_threshold_nats`). The pair a track already holds gets `hysteresis_nats` extra, so tags
  do not flicker; when every track's best option is strict and unshared, that is the assignment
  without a Hungarian solve.
- Continuity. A new track id that starts where and when another vanished (within `gap_s`, and within
  `gap_radius_m + max_speed_m_s * gap` when positions are known) inherits that track's evidence (times
  `inherit_weight`) and its tag.
- Rate. A step counts dt / `evidence_step_s` of full evidence (likelihoods tempered), so the proof
  per second does not depend on how often postures are emitted (windows overlap).
- Confidence: the tag's share of exp(evidence / `evidence_scale`) among the track's options, so
  correlated steps (a posture lasts seconds) are not counted as independent proof.
"""
from __future__ import annotations

import bisect
import math
import operator

import numpy as np
from scipy.optimize import linear_sum_assignment

from fusion.identity import VideoObs, WatchObs, posture_vector
from fusion.methods._steps import StepMatcher
from fusion.motion_terms import MotionEvidence, MotionTerms
from fusion.types import POSTURES, Tag

_NP = len(POSTURES)
_INDEX = {p: i for i, p in enumerate(POSTURES)}
_first = operator.itemgetter(0)
_GEMM_SERIAL = 262144  # OpenBLAS runs a product of M*N*K up to this on the calling thread alone


def _room_for_row(a: np.ndarray, row: int) -> np.ndarray:
    """`a` (one NaN-filled row per track row) with room for track row `row`, grown as `_new_row`
    grows the track table (by max(16, rows)): for a subclass's own per-row state."""
    if row < len(a):
        return a
    return np.concatenate([a, np.full((max(16, len(a)),) + a.shape[1:], np.nan)])


def _matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b (2-D) in row blocks small enough for OpenBLAS's single-threaded path.

    For these sizes its worker threads cost more than they save, the more so on a loaded machine
    (docs/fusion.md, "aerotag").
    """
    m, n = a.shape[0], b.shape[1]
    block = max(1, _GEMM_SERIAL // max(1, a.shape[1] * n))
    if m <= block:
        return a @ b
    out = np.empty((m, n), np.result_type(a, b))
    for i in range(0, m, block):
        np.matmul(a[i:i + block], b, out=out[i:i + block])
    return out


def _assignment(cost: np.ndarray, unknown_cost: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min-cost assignment of rows to columns of `cost` (n, W) or to their own *unknown* option
    (its cost a scalar, or one per row).

    Returns (rows, cols) as scipy's linear_sum_assignment on the (n, W + n) problem would, column
    W + i meaning row i's unknown. When every row's best option is strictly best and no two rows
    want the same watch, that is the unique optimum and no Hungarian solve is needed (the common
    steady state: each person's evidence points at one watch).
    """
    n, nw = cost.shape
    rows = np.arange(n)
    if nw:
        best = cost.argmin(axis=1)
        best_cost = cost[rows, best]
        if nw > 1:
            part = np.partition(cost, 1, axis=1)
            second = part[:, 1]
        else:
            second = np.full(n, np.inf)
        watch = best_cost < unknown_cost
        strict = np.where(watch, best_cost < second, unknown_cost < best_cost)
        chosen = best[watch]
        if strict.all() and len(np.unique(chosen)) == len(chosen):
            return rows, np.where(watch, best, nw + rows)
    big = 1e9
    full = np.full((n, nw + n), big)
    full[:, :nw] = cost
    full[rows, nw + rows] = unknown_cost
    return linear_sum_assignment(full)


class _WatchStore:
    """Every watch's recent samples (time, posture vector, heading) with one vectorised lookup.

    One row per watch, kept in time order; samples older than `horizon` (set by the matcher: nothing
    settles that far back) are dropped, so memory and cost do not grow with the mission. A lookup for
    all watches at the same query times first gathers the rows into one array sorted by watch, then
    time (a few passes over the table, no loop over watches), and answers with a single searchsorted.
    """

    _SPAN = 1e7  # key = watch index * _SPAN + time: keeps watches apart in one sorted array
    _ROOM = 32  # a watch's first room; full, it forgets what the horizon has passed, then grows

    def __init__(self) -> None:
        self.n: list[int] = []
        self.room: list[int] = []  # per watch: samples it may hold before it forgets and grows
        self.horizon = -math.inf
        self.offset: list[float] = []  # coarse clock offset per watch (watch minus station), seconds
        self._t = np.zeros((0, self._ROOM))  # (watches, width): times, each row sorted up to its n
        self._v = np.zeros((0, self._ROOM, _NP + 1))
        self._keys = np.zeros(0)
        self._vals = np.full((1, _NP + 1), np.nan)  # the samples in key order, then a row for "none"
        self._dirty = False

    def add_watch(self) -> int:
        w = len(self.n)
        if w == len(self._t):
            more = max(16, w)
            self._t = np.concatenate([self._t, np.zeros((more, self._t.shape[1]))])
            self._v = np.concatenate([self._v, np.zeros((more, *self._v.shape[1:]))])
        self.n.append(0)
        self.room.append(self._ROOM)
        self.offset.append(0.0)
        return w

    def add(self, w: int, t_s: float, vec: np.ndarray | None, heading_deg: float | None) -> None:
        row = np.full(_NP + 1, np.nan)
        if vec is not None:
            row[:_NP] = vec
        if heading_deg is not None and math.isfinite(heading_deg):
            row[_NP] = heading_deg
        n = self.n[w]
        if n == self.room[w]:
            keep = self._t[w, :n] >= self.horizon + self.offset[w]  # room by forgetting, then growing
            k = int(keep.sum())
            self._t[w, :k], self._v[w, :k] = self._t[w, :n][keep], self._v[w, :n][keep]
            n = k
            self.room[w] = max(self._ROOM, 2 * k)
            if self.room[w] > self._t.shape[1]:
                wider = max(self.room[w], 2 * self._t.shape[1]) - self._t.shape[1]
                self._t = np.concatenate([self._t, np.zeros((len(self._t), wider))], axis=1)
                self._v = np.concatenate([self._v, np.zeros((len(self._v), wider, _NP + 1))], axis=1)
        ts, vs = self._t[w], self._v[w]
        i = n
        if n and t_s < ts[n - 1]:  # late arrival: keep time order
            i = int(np.searchsorted(ts[:n], t_s, side="right"))
            ts[i + 1:n + 1] = ts[i:n].copy()
            vs[i + 1:n + 1] = vs[i:n].copy()
        ts[i], vs[i] = t_s, row
        self.n[w] = n + 1
        self._dirty = True

    def _build(self) -> None:
        nw = len(self.n)
        n = np.asarray(self.n, np.intp)
        width = int(n.max()) if nw else 0
        ts = self._t[:nw, :width]
        live = np.arange(width) < n[:, None]
        live &= ts >= (self.horizon + np.asarray(self.offset, float))[:, None]
        self._keys = (np.arange(nw)[:, None] * self._SPAN + ts)[live]
        self._vals = np.concatenate([self._v[:nw, :width][live], np.full((1, _NP + 1), np.nan)])  # last: none
        self._dirty = False

    def lookup(self, query_t: np.ndarray, tol_s: float) -> np.ndarray:
        """(W, L, P + 1): each watch's sample nearest each query time within tol, NaN where none."""
        nw = len(self.n)
        if self._dirty:
            self._build()
        n = len(self._keys)
        if n == 0 or nw == 0:
            return np.full((nw, len(query_t), _NP + 1), np.nan)
        off = np.asarray(self.offset)[:, None]
        q = (np.arange(nw)[:, None] * self._SPAN + query_t[None, :] + off).ravel()
        i = np.searchsorted(self._keys, q)
        lo = np.maximum(i - 1, 0)  # searchsorted gives 0..n
        hi = np.minimum(i, n - 1)
        d_lo, d_hi = np.abs(self._keys[lo] - q), np.abs(self._keys[hi] - q)
        later = d_hi < d_lo
        # a neighbour of another watch is _SPAN away; none within tol: the "none" row
        pick = np.where(np.where(later, d_hi, d_lo) <= tol_s, np.where(later, hi, lo), n)
        return self._vals[pick].reshape(nw, len(query_t), _NP + 1)


class AeroTagMatcher(StepMatcher):
    name = "aerotag"

    def __init__(self, *, delay_s: float = 2.0, watch_tolerance_s: float = 0.75,
                 lags_s: tuple[float, ...] | None = None, lag_step_prob: float = 0.02,
                 lag_prior_sigma_s: float = 1.5, mismatch: float = 0.2, switch_nats: float = 12.0,
                 switch_near_nats: float = 3.5, switch_near_other_nats: float = 8.0, near_m: float = 3.0,
                 tag_threshold_nats: float = 2.0,
                 hysteresis_nats: float = 1.0, evidence_scale: float = 3.0, gap_s: float = 12.0,
                 gap_radius_m: float = 2.0, max_speed_m_s: float = 2.5, inherit_weight: float = 0.7,
                 tagged_confidence: float = 0.8, heading_sigma_deg: float = 30.0,
                 heading_mismatch: float = 0.2, heading_span_s: float = 2.0,
                 moving_m_s: float = 0.6, heading_weight: float = 0.3, evidence_step_s: float = 1.0,
                 learn_heading_offset: bool = False, no_watch_prior: float | None = 0.15,
                 swap_transfer: bool = True, motion_terms=None, **kw) -> None:
        super().__init__(delay_s=delay_s, watch_tolerance_s=watch_tolerance_s, **kw)
        if not 0 < mismatch < 1:
            raise ValueError("mismatch must be in (0, 1)")
        self.lags = np.asarray(lags_s if lags_s is not None else np.arange(-3.0, 2.01, 0.5), float)
        self.q = float(lag_step_prob)
        prior = np.exp(-0.5 * (self.lags / lag_prior_sigma_s) ** 2)
        self._lag_prior = prior / prior.sum()
        self.eps = float(mismatch)
        self.switch_nats, self.switch_near_nats = float(switch_nats), float(switch_near_nats)
        self.switch_near_other_nats = float(switch_near_other_nats)
        self.near_m = float(near_m)
        self.tag_nats, self.hyst_nats = float(tag_threshold_nats), float(hysteresis_nats)
        if no_watch_prior is not None and not 0 < no_watch_prior < 1:
            raise ValueError("no_watch_prior must be in (0, 1)")
        self.no_watch_prior = no_watch_prior
        self.swap_transfer = bool(swap_transfer)
        self.scale = float(evidence_scale)
        self.gap_s, self.gap_radius_m, self.max_speed = float(gap_s), float(gap_radius_m), float(max_speed_m_s)
        self.inherit_weight = float(inherit_weight)
        self.tagged_conf = float(tagged_confidence)
        from scipy.special import i0e

        self._vm_kappa = 1.0 / math.radians(heading_sigma_deg) ** 2
        # von Mises density times 2 pi (the ratio to a uniform direction), scaled to avoid overflow
        self._vm_norm = math.exp(-self._vm_kappa) / float(i0e(self._vm_kappa))
        self.heading_mismatch = float(heading_mismatch)
        self.heading_weight = float(heading_weight)
        self.evidence_step_s = float(evidence_step_s)
        self.learn_heading_offset = bool(learn_heading_offset)
        self._last_settle: dict[str, float] = {}
        self.heading_span_s, self.moving_m_s = float(heading_span_s), float(moving_m_s)
        self._w: dict[str, int] = {}
        self._store = _WatchStore()
        self._arrival_d: dict[str, list[float]] = {}
        self._ids: list[str] = []  # watch index -> id
        self._vheading: dict[tuple[str, float], float] = {}  # (track, t) -> direction of travel
        self._row: dict[str, int] = {}
        self._rows_used = 0
        nl = len(self.lags)
        self.C = np.zeros((0, 0))  # evidence (tracks x watches), nats
        self.N = np.zeros(0)  # evidence that the track wears no watch we hear
        self._hz = [np.zeros((0, 0)) for _ in range(3)]  # per pair: sum cos, sum sin, count of heading diffs
        self.A = np.zeros((0, 0, nl))  # lag posterior per pair
        self._lag_map = np.zeros((0, 0), np.intp)  # most probable lag cell per pair (argmax of A)
        self._prior_arg = int(np.argmax(self._lag_prior))
        # one step of the lag chain as a matrix (reflecting at the grid's ends): pred = a @ T
        T = (1.0 - 2.0 * self.q) * np.eye(nl)
        T[np.arange(nl - 1), np.arange(1, nl)] += self.q
        T[np.arange(1, nl), np.arange(nl - 1)] += self.q
        T[0, 0] += self.q
        T[-1, -1] += self.q
        self._T = T
        self._ones = np.ones(nl)
        from scipy.special import i0e as _i0e

        self._i0e = _i0e
        self._prior_sum = np.ones(_NP)  # running posture counts (Laplace start) for pi
        self._succ_of: dict[str, str] = {}  # vanished track -> its successor
        # learned motion terms (fusion/motion_terms.py: walking or still, turn rate, starts and stops,
        # compass), given as MotionTerms or a saved file's path; a heading table replaces the compass
        # term above (it knows the offsets it was counted with)
        self._mterms = None if motion_terms is None else MotionEvidence(
            motion_terms if isinstance(motion_terms, MotionTerms) else MotionTerms.load(motion_terms), _WatchStore)
        if self._mterms is not None and self._mterms.terms.table("heading") is not None:
            self.heading_weight = 0.0

    # ------------------------------------------------------------ storage
    def _on_new_watch(self, watch_id: str) -> None:
        self._w[watch_id] = self._store.add_watch()
        self._ids.append(watch_id)
        nt = self.C.shape[0]
        self.C = np.concatenate([self.C, np.zeros((nt, 1))], axis=1)
        self._hz = [np.concatenate([h, np.zeros((nt, 1))], axis=1) for h in self._hz]
        self.A = np.concatenate([self.A, np.broadcast_to(self._lag_prior, (nt, 1, len(self.lags)))], axis=1)
        self._lag_map = np.concatenate([self._lag_map, np.full((nt, 1), self._prior_arg, np.intp)], axis=1)
        if self._mterms is not None:
            self._mterms.add_watch()

    def add_watch(self, obs: WatchObs) -> None:
        super().add_watch(obs)
        vec = posture_vector(obs.posture, obs.probs)
        w = self._w[obs.watch_id]
        self._store.add(w, obs.t_s, vec, obs.heading_deg)
        if obs.arrival_s is not None and math.isfinite(obs.arrival_s):
            # watch clock minus arrival: the offset less the (small, varying) latency; the median of
            # the recent ones centres the lag grid, which then only has to cover the latency and drift
            d = self._arrival_d.setdefault(obs.watch_id, [])
            d.append(obs.t_s - obs.arrival_s)
            del d[:-41]
            self._store.offset[w] = float(np.median(d))
        if vec is not None:
            self._prior_sum += vec
        if self._mterms is not None:
            self._mterms.add(w, obs)

    def _new_row(self, track_id: str) -> int:
        if self._rows_used == self.C.shape[0]:
            grow = max(16, self._rows_used)
            nw = self.C.shape[1]
            self.C = np.concatenate([self.C, np.zeros((grow, nw))])
            self._hz = [np.concatenate([h, np.zeros((grow, nw))]) for h in self._hz]
            self.N = np.concatenate([self.N, np.zeros(grow)])
            self.A = np.concatenate([self.A, np.broadcast_to(self._lag_prior, (grow, nw, len(self.lags)))])
            self._lag_map = np.concatenate([self._lag_map, np.full((grow, nw), self._prior_arg, np.intp)])
        r = self._rows_used
        self._rows_used += 1
        self._row[track_id] = r
        return r

    # ------------------------------------------------------------ continuity
    def _on_new_tracks(self, t_s: float, new: list[VideoObs], seen: set[str]) -> None:
        cands = [i for tid, i in self.tracks.items()
                 if tid not in seen and tid not in self._succ_of and t_s - self.gap_s <= i.last_t < t_s]
        if not cands:
            return
        pairs = []
        for o in new:
            for c in cands:
                gap = t_s - c.last_t
                if o.en_m is not None and c.last_en is not None:
                    dist = math.hypot(o.en_m[0] - c.last_en[0], o.en_m[1] - c.last_en[1])
                    if dist > self.gap_radius_m + self.max_speed * gap:
                        continue
                    score = dist / (self.gap_radius_m + self.max_speed * gap) + gap / self.gap_s
                else:
                    score = 1.0 + gap / self.gap_s
                pairs.append((score, o.track_id, c.track_id))
        used_new, used_old = set(), set()
        for _, n, c in sorted(pairs):
            if n in used_new or c in used_old:
                continue
            used_new.add(n)
            used_old.add(c)
            self.tracks[n].predecessor = c
            self._succ_of[c] = n

    # ------------------------------------------------------------ evidence
    def _ensure_row(self, o: VideoObs) -> int:
        r = self._row.get(o.track_id)
        if r is not None:
            return r
        r = self._new_row(o.track_id)
        pred = self.tracks[o.track_id].predecessor
        pr = self._row.get(pred) if pred is not None else None
        if pr is not None:
            self.C[r] = self.inherit_weight * self.C[pr]
            self.N[r] = self.inherit_weight * self.N[pr]
            for h in self._hz:
                h[r] = h[pr]
            self.A[r] = self.A[pr]
            self._lag_map[r] = self._lag_map[pr]
            if pred in self.assigned:
                old = self.assigned[pred]
                self.assigned[o.track_id] = Tag(old.t_s, o.track_id, old.watch_id, old.confidence, old.state)
        return r

    def _watch_vectors(self, t_s: float) -> np.ndarray:
        """(W, L, P + 1) watch posture vectors and heading at t + lag, NaN where the watch said nothing."""
        q = t_s + self.lags
        return self._store.lookup(q, self.watch_tolerance_s)

    @staticmethod
    def _posture_matrix(obs: list[VideoObs]) -> np.ndarray:
        """(a, P) posture probabilities of the observations, a NaN row where one says nothing."""
        out = np.zeros((len(obs), _NP))
        soft = []
        for i, o in enumerate(obs):
            if o.probs:
                out[i] = o.probs
                soft.append(i)
            else:
                k = _INDEX.get(o.posture)
                if k is None:
                    out[i] = np.nan
                else:
                    out[i, k] = 1.0
        if soft:
            out[soft] /= out[soft].sum(axis=1, keepdims=True)
        return out

    @staticmethod
    def _as_index(rows: np.ndarray) -> slice | np.ndarray:
        """Consecutive rows as a slice (numpy views, no copies of the pair arrays); others as they are."""
        if len(rows) and (len(rows) == 1 or bool(np.all(np.diff(rows) == 1))):
            return slice(int(rows[0]), int(rows[-1]) + 1)
        return rows

    def _settle(self, t_s: float, step: list[VideoObs]) -> None:
        if not step:
            return
        rows = np.array([self._ensure_row(o) for o in step])
        pv = self._posture_matrix(step)
        seen = ~np.isnan(pv[:, 0])
        if seen.any():
            self._prior_sum += pv[seen].sum(axis=0)
        if self._ids:
            self._update_evidence(t_s, step, rows, pv)

    def _refresh(self, t_s: float, step: list[VideoObs]) -> None:
        if not step:
            return
        # watch samples older than this can no longer be looked up (clocks may be off by the lags)
        self._store.horizon = t_s - self.delay_s - 2 * float(np.abs(self.lags).max()) - 10.0
        for o in step:
            if o.en_m is not None:
                self._vheading[(o.track_id, t_s)] = self._video_heading(o.track_id, t_s)
        if self._pending and len(self._vheading) > 4 * len(step) * (len(self._pending) + 2):
            oldest = self._pending[0][0]
            self._vheading = {k: v for k, v in self._vheading.items() if k[1] >= oldest}
        rows = np.array([self._ensure_row(o) for o in step])
        self._assign(t_s, step, rows, self._provisional(step, rows))

    def _posture_lr(self, pvn: np.ndarray, pw: np.ndarray) -> np.ndarray:
        """(a, W, L) posture likelihood ratios of every pair at every lag.

        pvn (a, P): video posteriors over the class prior (NaN rows: no video posture); pw (W, L, P + 1):
        the watch lookup. One matrix product for all pairs; a missing side gives ratio 1.
        """
        nw, nl = pw.shape[:2]
        # (1 - eps) p_v . p_w + eps as one product: p_v gets a column eps, p_w a column 1 (1 / eps
        # where the watch said nothing, its posture part 0: the ratio is then 1 whatever the video)
        pww = np.nan_to_num(pw.reshape(nw * nl, _NP + 1))
        miss_w = np.isnan(pw[..., 0]).ravel()
        pww[:, _NP] = 1.0
        pww[miss_w, _NP] = 1.0 / self.eps
        pva = np.empty((len(pvn), _NP + 1))
        np.multiply(np.nan_to_num(pvn), 1.0 - self.eps, out=pva[:, :_NP])
        pva[:, _NP] = self.eps
        lr = _matmul(pva, pww.T)  # (a, W * L)
        miss_v = np.isnan(pvn[:, 0])
        if miss_v.any():
            lr[miss_v] = 1.0
        return lr.reshape(len(pvn), nw, nl)

    def _step_lr(self, step: list[VideoObs], rows: np.ndarray, pv: np.ndarray, pw: np.ndarray,
                 pi: np.ndarray) -> np.ndarray:
        """(a, W, L) posture likelihood ratios of a settled step (a subclass may keep state)."""
        return self._posture_lr(pv / pi, pw)

    def _provisional_lr(self, obs: list[VideoObs], rows: np.ndarray, pw: np.ndarray, lag: np.ndarray,
                        pi: np.ndarray) -> np.ndarray:
        """(m, W) posture likelihood ratios of a step not yet settled, each pair at its lag cell."""
        full = self._posture_lr(self._posture_matrix(obs) / pi, pw)
        m, nw, nl = full.shape
        return full.reshape(-1)[(np.arange(m * nw) * nl).reshape(m, nw) + lag]

    def _heading_log_lr(self, hv: np.ndarray, hw: np.ndarray, rows_m: np.ndarray, *, learn: bool) -> np.ndarray:
        """(m, W) tempered motion log-likelihood ratios: a walking track's direction hv (m,) against
        each watch's compass hw (m, W) at the pair's lag; 0 where either is missing.

        With learn_heading_offset, the watch's axis need not point where its wearer walks (a wrist):
        what must hold for the right pair is a *constant* difference. Each pair learns that offset from
        its own past walking steps; a new difference is scored against it, sharpened by how consistent
        the past ones were (no past, no evidence). `learn`: a settled step, remember its differences.
        """
        d = np.radians(hv[:, None] - hw)  # (m, W)
        if self.learn_heading_offset:
            zr, zi, zn = self._hz[0][rows_m], self._hz[1][rows_m], self._hz[2][rows_m]
            mu = np.arctan2(zi, zr)
            rbar = np.where(zn > 0, np.hypot(zr, zi) / np.maximum(zn, 1e-9), 0.0)
            conf = np.clip((zn - 1.0) / 3.0, 0.0, 1.0) * rbar  # a few past steps before it counts
            kappa = self._vm_kappa * conf
            vm = np.exp(kappa * (np.cos(d - mu) - 1.0)) / self._i0e(kappa)  # von Mises x 2 pi, overflow-safe
            if learn:
                ok = np.isfinite(d)
                self._hz[0][rows_m] = np.where(ok, zr + np.cos(np.where(ok, d, 0.0)), zr)
                self._hz[1][rows_m] = np.where(ok, zi + np.sin(np.where(ok, d, 0.0)), zi)
                self._hz[2][rows_m] = zn + ok
        else:  # the compass axis points where the wearer walks (chest-worn, the second paper)
            vm = np.cos(d.astype(np.float32))  # single precision: twice as fast, ample for a ratio
            vm *= self._vm_kappa
            vm -= self._vm_kappa + math.log(float(self._i0e(self._vm_kappa)))
            np.exp(vm, out=vm)
        lr_h = vm
        lr_h *= 1.0 - self.heading_mismatch
        lr_h += self.heading_mismatch
        # a heading persists for seconds: temper, so one chance alignment is not counted each step
        out = np.log(lr_h, out=lr_h)
        out *= self.heading_weight
        out[~np.isfinite(out)] = 0.0
        return out

    def _moving(self, t_s: float, obs: list[VideoObs]) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the observations whose track walks at t, and its direction of travel there."""
        hv = np.array([self._vheading.get((o.track_id, t_s), math.nan) for o in obs])
        moving = np.flatnonzero(np.isfinite(hv))
        return moving, hv[moving]

    def _rows_of(self, track_ids: list[str]) -> np.ndarray:
        return np.array([self._row[t] for t in track_ids])

    def _video_heading(self, track_id: str, t_s: float) -> float:
        """Direction of travel (deg cw from north) over the last `heading_span_s`, NaN when slow."""
        h = self.tracks[track_id].en_history[-int(4 * self.heading_span_s + 8):]
        if len(h) < 2:
            return math.nan
        i = bisect.bisect_left(h, t_s + 1e-9, key=_first) - 1
        j = bisect.bisect_left(h, t_s - self.heading_span_s + 1e-9, key=_first) - 1
        if i < 0 or j < 0 or i == j or abs(h[i][0] - t_s) > 0.6:
            return math.nan
        dt = h[i][0] - h[j][0]
        de, dn = h[i][1] - h[j][1], h[i][2] - h[j][2]
        if dt <= 0 or math.hypot(de, dn) / dt < self.moving_m_s:
            return math.nan
        return math.degrees(math.atan2(de, dn))

    def _provisional(self, step: list[VideoObs], rows: np.ndarray) -> np.ndarray:
        """Evidence of the steps not yet settled, each pair at its most probable lag (data permitting)."""
        nw = self.C.shape[1]
        extra = np.zeros((len(step), nw))
        if not self._ids:
            return extra
        pos = {o.track_id: i for i, o in enumerate(step)}
        lag_map = self._lag_map[self._as_index(rows)]  # (a, W)
        pi = self._prior_sum / self._prior_sum.sum()
        cols = np.arange(nw)[None, :]
        # each track's previous step, for the weights: its last settled one, or a pending one since
        last, since = self._last_settle, {}
        for t_p, obs_p in self._pending:
            mine = [(pos[o.track_id], o) for o in obs_p if o.track_id in pos]
            if mine:
                idx = np.array([i for i, _ in mine])
                sub = [o for _, o in mine]
                lag = lag_map[idx]
                pw = self._watch_vectors(t_p)
                lr = self._provisional_lr(sub, rows[idx], pw, lag, pi)  # (m, W)
                moving, hv = self._moving(t_p, sub)
                if len(moving):
                    hw = pw[..., _NP][cols, lag[moving]]
                    log_h = self._heading_log_lr(hv, hw, rows[idx[moving]], learn=False)
                # the weight the step will get when settled: its time since the track's previous step
                dt = np.array([t_p - (since[o.track_id] if o.track_id in since else
                                      last.get(o.track_id, t_p - self.evidence_step_s)) for o in sub])
                w = np.clip(dt / self.evidence_step_s, 0.05, 1.0)
                log_lr = np.log(lr)
                if len(moving):
                    log_lr[self._as_index(moving)] += log_h
                log_lr *= w[:, None]
                extra[self._as_index(idx)] += log_lr
            for o in obs_p:
                since[o.track_id] = t_p
        return extra

    def _update_evidence(self, t_s, step, rows, pv) -> None:
        pi = self._prior_sum / self._prior_sum.sum()
        pw = self._watch_vectors(t_s)  # (W, L, P + 1)
        lr = self._step_lr(step, rows, pv, pw, pi)
        # Evidence per second, not per step: posture windows overlap, so estimates twice a second
        # (or every frame) are not twice the proof. Each step counts dt / evidence_step_s of one.
        dt = np.array([t_s - self._last_settle.get(o.track_id, t_s - self.evidence_step_s) for o in step])
        w = np.clip(dt / self.evidence_step_s, 0.05, 1.0)
        for o in step:
            self._last_settle[o.track_id] = t_s
        if (w < 1.0).any():
            lr **= w[:, None, None]
        sel = self._as_index(rows)
        a = self.A[sel]
        nl = a.shape[-1]
        post = _matmul(a.reshape(-1, nl), self._T)  # the lag's random walk, then the step
        post *= lr.reshape(-1, nl)
        z = post @ self._ones  # a product, not .sum(axis=-1): that pays per row of 11
        if isinstance(sel, slice):  # a is a view of A: normalise straight into it
            np.divide(post, z[:, None], out=a.reshape(-1, nl))
        else:
            post /= z[:, None]
            a = post.reshape(a.shape)
            self.A[sel] = a
        logz = np.log(z).reshape(a.shape[:2])
        # motion: the direction a walking track moves on the ground against the watch's compass.
        # Headings change over seconds, so one lag per pair does (its most probable one before this
        # step). Its ratio is the same at every lag: it scales the step's evidence, not the lag posterior.
        moving, hv = self._moving(t_s, step)
        if len(moving):
            hw = pw[..., _NP][np.arange(pw.shape[0])[None, :], self._lag_map[rows[moving]]]
            logz[self._as_index(moving)] += w[moving, None] * self._heading_log_lr(hv, hw, rows[moving], learn=True)
        logz += self._extra_log_lr(t_s, step, sel, w)
        self._lag_map[sel] = a.argmax(axis=-1)  # a: the step's rows of A, as they now are
        self._accumulate(step, sel, w, logz)

    def _extra_log_lr(self, t_s: float, step: list[VideoObs], sel, w: np.ndarray) -> np.ndarray | float:
        """Further evidence per (track, watch) for this step, at each pair's lag before it: the learned
        motion terms, when given (a method's hook)."""
        if self._mterms is None:
            return 0.0
        return w[:, None] * self._mterms.log_lr(t_s, [self.tracks[o.track_id].en_history for o in step],
                                                self.lags, self._lag_map[sel], self._store, self.watch_tolerance_s)

    def _accumulate(self, step: list[VideoObs], sel, w: np.ndarray, logz: np.ndarray) -> None:
        """Add the step's evidence `logz` (tracks x watches) to each pair's story."""
        # identity switch: "the track wears w now" either continues, or the tracker swapped ids
        # since the last step and the track's best story so far (or none) pays switch_nats.
        # "Nobody" (no watch, or a watch out of sight) is a story too, with likelihood ratio 1.
        # Trackers swap ids where people meet: the price is lower for a track near another one.
        near = self._near_pairs(step)
        near_any = np.zeros(len(step), bool)
        near_any[near[0]] = True
        price = np.where(near_any, self.switch_near_nats, self.switch_nats)
        prev, none = self.C[sel], self.N[sel]
        best = np.maximum(prev.max(axis=1, initial=-np.inf), none)
        if self.swap_transfer:
            # a swap hands a track the person its neighbour followed: a switch near another track is
            # cheap to the watch that neighbour's best story wears, dearer to any other (a tracker
            # there may still have confused someone further off), dearest far from everyone
            other = np.where(near_any, self.switch_near_other_nats, self.switch_nats)
            start = np.broadcast_to((best - other)[:, None], prev.shape).copy()
            i, j = near
            if len(i):
                wj = prev[j].argmax(axis=1) if prev.shape[1] else np.zeros(len(j), np.intp)
                keep = prev[j, wj] > none[j]
                start[i[keep], wj[keep]] = (best - self.switch_near_nats)[i[keep]]
        else:
            start = (best - price)[:, None]
        self.C[sel] = logz + np.maximum(prev, start)
        self.N[sel] = np.maximum(none, best - price)

    def _near_pairs(self, step: list[VideoObs]) -> tuple[np.ndarray, np.ndarray]:
        """(i, j) index arrays of the step's track pairs within `near_m` on the ground (i != j)."""
        en = np.array([o.en_m if o.en_m is not None else (np.nan, np.nan) for o in step], float)
        if len(step) < 2 or not np.isfinite(en).any():
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        d = np.hypot(en[:, None, 0] - en[None, :, 0], en[:, None, 1] - en[None, :, 1])
        np.fill_diagonal(d, np.inf)
        return np.nonzero(d < self.near_m)  # a NaN distance (no position) is never near

    def _unknown_nats(self, n_watches: int) -> float:
        """What *unknown* is worth against a watch, in nats over the track's "nobody" evidence.

        With a prior p that a track wears none of the n watches heard, and each watch equally likely
        otherwise, a watch beats unknown when its evidence exceeds log(n p / (1 - p)): the more watches,
        the likelier one matches a stranger by chance for a while.
        """
        p = self.no_watch_prior
        if p is None:
            return self.tag_nats
        return math.log(max(n_watches, 1) * p / (1.0 - p))

    def _options(self, rows: np.ndarray, cols: np.ndarray, ev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The step's options: evidence (n, W) of each track for each watch heard, and (n,) what
        *unknown* is worth for each track (a method may test each against its own null)."""
        return ev, np.full(len(rows), self._unknown_nats(len(cols)))

    def _assign(self, t_s, step, rows, extra) -> None:
        present = [self._w[w] for w in self.present_watches(t_s)]
        if not present:
            for o in step:
                self.assigned[o.track_id] = Tag(t_s, o.track_id, None, 0.0, "unknown")
            return
        cols = np.array(present)
        if len(present) == self.C.shape[1]:  # every watch (views where the rows allow)
            sel = self._as_index(rows)
            ev = self.C[sel] + extra - self.N[sel][:, None]
        else:
            ev = self.C[np.ix_(rows, cols)] + extra[:, cols] - self.N[rows][:, None]
        bonus = np.zeros_like(ev)
        col_of = {c: j for j, c in enumerate(present)}
        w_of = self._w
        for i, o in enumerate(step):
            held = self.assigned.get(o.track_id)
            if held is not None and held.watch_id is not None:
                j = col_of.get(w_of[held.watch_id])
                if j is not None:
                    bonus[i, j] = self.hyst_nats
        ev, tag_nats = self._options(rows, cols, ev)
        r_idx, c_idx = _assignment(-(ev + bonus), -tag_nats)
        # confidence: share of the chosen option among the track's options (unknown included)
        logits = np.concatenate([ev, tag_nats[:, None]], axis=1) / self.scale
        logits -= logits.max(axis=1, keepdims=True)
        share = np.exp(logits)
        share /= share.sum(axis=1, keepdims=True)
        nc = len(cols)
        conf = share[r_idx, np.minimum(c_idx, nc)].tolist()  # column nc: unknown's
        ids, tagged = self._ids, self.tagged_conf
        for i, c, cf in zip(r_idx.tolist(), c_idx.tolist(), conf):
            tid = step[i].track_id
            if c < nc:
                wid = ids[present[c]]
                self.assigned[tid] = Tag(t_s, tid, wid, cf, "tagged" if cf >= tagged else "tentative")
            else:
                self.assigned[tid] = Tag(t_s, tid, None, cf, "unknown")

    # ------------------------------------------------------------ inspection
    def lag_estimate(self, track_id: str, watch_id: str) -> float:
        """Posterior-mean clock lag (watch clock minus station clock, seconds) of one pair."""
        a = self.A[self._row[track_id], self._w[watch_id]]
        return float(a @ self.lags) + self._store.offset[self._w[watch_id]]

    def evidence(self, track_id: str, watch_id: str) -> float:
        return float(self.C[self._row[track_id], self._w[watch_id]])
