"""Identity on PETS09-S2L1, every method side by side, live and offline, held out (`gcs eval pets-id`).

The 19 ground-truth people are split into folds (alternate ids), as `gcs eval motion-terms` does. For
each fold, on the OTHER folds' people and the training synthesis seeds only:
- the motion tables (moving, turn, onset) are counted (`motion_terms.learn`);
- each term's weight is fitted: a logistic regression of "own watch" against "another's" on the
  step's table ratios (terms measured together, so their overlap is shared out), then each
  coefficient divided by the term's integrated autocorrelation time tau along the same (track,
  watch) pair (1 + 2 sum_k rho(k s)) — a span of T seconds of its ratios is worth T / tau
  independent ones;
- the posture ratio's weight the same way (its ratio as `pairwise` scores hard labels);
- one overall scale, the *unknown* floor and the compass prior (`heading_prior_steps`) of `learned`
  are chosen by its MOTA on those people.
Then every method is measured on the fold's own people with the evaluation seeds (watch noise,
clocks and who wears a watch drawn anew); a track that follows nobody is scored from the first
fold's run. The baselines (no learned part) run once per seed over everybody.

Two figures per method, never mixed: live (causal, each observation tagged with what was known
then) and offline (the review's re-run: a track carries, over its whole length, the tag it ended with).
"""
from __future__ import annotations

import argparse

from gcs.lab.evals.fusion_pets import add_input_arguments
import itertools

BASELINES = "aerotag,pairwise,bystander,calibrated,paper-posture,paper-trajectory"
LEARNED_TERMS = ("moving", "turn", "onset")
WEIGHTED = (*LEARNED_TERMS, "posture")  # the terms a weight is fitted for


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_input_arguments(p)
    p.add_argument("--train-seeds", default="1,2,3", help="synthesis seeds the tables and weights are learned on")
    p.add_argument("--choose-seeds", default="1", help="of the training seeds, those the scale and floor are chosen on")
    p.add_argument("--seeds", default="9,10,11", help="synthesis seeds measured on (held out)")
    p.add_argument("--folds", type=int, default=2)
    p.add_argument("--scales", default="0.25,0.5", help="overall scales of the fitted weights tried")
    p.add_argument("--floors", default="1,2", help="`learned`'s unknown floors (nats) tried")
    p.add_argument("--heading-priors", default="0,3",
                   help="`learned`'s heading_prior_steps tried (virtual steps at compass offset 0)")
    p.add_argument("--methods", default=BASELINES, help="baselines run beside `learned`")


def offline(tags):
    """The review's hindsight re-run (`gcs missions rerun --hindsight`, fusion.steps.in_hindsight) on
    this eval's flat tags: every observation of a track gets the tag the track ended with."""
    last = {}
    for t, tr, w, c in tags:
        last[tr] = (w, c)
    return [(t, tr, *last[tr]) for t, tr, _, _ in tags]


def _lagged_pairs(x, keys, lag_s: float):
    """(x(t), x(t + lag)) along the same (track, watch) pair, pooled over pairs."""
    import numpy as np

    tr, w, t = keys
    order = np.lexsort((t, w, tr))
    x, tr, w, t = x[order], tr[order], w[order], t[order]
    cut = np.flatnonzero((tr[1:] != tr[:-1]) | (w[1:] != w[:-1])) + 1
    a, b = [], []
    for lo, hi in zip(np.r_[0, cut], np.r_[cut, len(x)]):
        ts = t[lo:hi]
        j = np.searchsorted(ts, ts + lag_s - 1e-6)
        ok = j < len(ts)
        ok[ok] &= np.abs(ts[j[ok]] - ts[ok] - lag_s) < 0.2
        a.append(x[lo:hi][ok])
        b.append(x[lo:hi][j[ok]])
    return np.concatenate(a), np.concatenate(b)


def autocorr_time(x, keys, max_lag_s: int = 20) -> float:
    """Integrated autocorrelation time of a per-step ratio along its pairs, in seconds (>= 1).

    1 + 2 sum_k rho(k s), summed while rho stays positive: the sum of a second's ratios over a long
    span is worth span / tau independent ones.
    """
    import numpy as np

    tau = 1.0
    for k in range(1, max_lag_s + 1):
        a, b = _lagged_pairs(x, keys, float(k))
        if len(a) < 10 or a.std() == 0 or b.std() == 0:
            break
        rho = float(np.corrcoef(a, b)[0, 1])
        if rho <= 0.05:
            break
        tau += 2 * rho
    return tau


def _posture_log_lr(counts, error: float = 0.2):
    """(P, P) log ratio of hard (video, watch) labels, one person against two, as `pairwise` scores them."""
    import numpy as np

    from fusion.methods.pairwise import _confusion

    pi = counts / counts.sum()
    c = _confusion(error)  # rows: true posture, columns: label
    joint = np.einsum("x,xv,xw->vw", pi, c, c)
    marg = pi @ c
    return np.log(joint / np.outer(marg, marg))


def fit_weights(sc, gt, tracks, seeds, people, terms) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    """Per term: its weight (logistic coefficient / autocorrelation time), and (coefficient, tau)."""
    import numpy as np
    from sklearn.linear_model import LogisticRegression

    from fusion.types import POSTURES
    from gcs.lab.evals.motion_terms import pair_features

    X, y, K = [], [], {0: [], 1: []}
    cols = {k: ([], []) for k in WEIGHTED}
    feats = []
    for seed in seeds:
        keys: dict = {}
        f = pair_features(sc, gt, tracks, seed, people, terms.span_s, terms.moving_m_s, keys=keys)
        feats.append((f, keys))
    # the posture ratio as `learned` computes it for hard labels, under the labels' pooled frequencies
    lab = np.concatenate([f["posture"][side][c] for f, _ in feats for side in (0, 1) for c in (0, 1)])
    lab = lab[np.isfinite(lab)].astype(int)
    posture_table = _posture_log_lr(np.bincount(lab, minlength=len(POSTURES)) + 1.0)
    for f, keys in feats:
        for side in (0, 1):
            K[side].append(keys[side])
            for k in LEARNED_TERMS:
                cols[k][side].append(terms.table(k)(*f[k][side]) / terms.table(k).weight)
            v, w = f["posture"][side]
            ok = np.isfinite(v) & np.isfinite(w)
            cols["posture"][side].append(np.where(ok, posture_table[np.nan_to_num(v).astype(int),
                                                                    np.nan_to_num(w).astype(int)], 0.0))
    for side in (0, 1):
        X.append(np.stack([np.concatenate(cols[k][side]) for k in WEIGHTED], axis=1))
        y.append(np.full(len(X[-1]), 1 - side))
    X, y = np.concatenate(X), np.concatenate(y)
    # the two classes at their own rates; C large: the tables are already smoothed
    beta = LogisticRegression(C=100.0, max_iter=500).fit(X, y).coef_[0]
    keys = tuple(np.concatenate([np.concatenate([k[i] for k in K[side]]) for side in (0, 1)]) for i in range(3))
    out, info = {}, {}
    for j, k in enumerate(WEIGHTED):
        tau = autocorr_time(X[:, j], keys)
        out[k] = max(0.0, float(beta[j])) / tau
        info[k] = (float(beta[j]), tau)
    return out, info


def learned_options(terms, weights: dict[str, float], scale: float, floor: float, prior: float = 0.0) -> dict:
    """`learned`'s options: each table and the posture ratio at its fitted weight times `scale`."""
    from fusion.motion_terms import LRTable, MotionTerms

    tables = MotionTerms(tuple(LRTable(t.name, t.v_edges, t.w_edges, t.log_lr, scale * weights[t.name], t.n_same,
                                     t.n_diff) for t in terms.tables if t.name in weights),
                       terms.span_s, terms.moving_m_s)
    return {"motion_terms": tables, "tag_threshold_nats": floor, "heading_prior_steps": prior,
            "posture_weight": max(scale * weights["posture"], 1e-3)}


def _pct(x) -> str:
    ok, n, bg, b = x
    return f"{100 * ok / max(n, 1):6.2f} ({100 * bg / max(b, 1):4.1f})"


def run(args: argparse.Namespace) -> int:
    from gcs.lab.evals import unknown_method
    from fusion.identity_sim import run_matcher
    from gcs.lab.evals.fusion_pets import InputError, build_stream, load_inputs
    from gcs.lab.evals.motion_terms import learn, score

    try:
        sc, gt, tracks, tracks_path = load_inputs("gcs eval pets-id", args)
    except InputError as e:
        print(e)
        return e.rc
    methods = [m for m in args.methods.split(",") if m]
    if unknown_method("gcs eval pets-id", methods):
        return 2
    train_seeds = [int(s) for s in args.train_seeds.split(",")]
    choose_seeds = [int(s) for s in args.choose_seeds.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    if set(train_seeds) & set(seeds) or not set(choose_seeds) <= set(train_seeds) or args.folds < 2:
        print("gcs eval pets-id: --seeds must be held out from --train-seeds, --choose-seeds among them, --folds >= 2")
        return 2
    scales = [float(s) for s in args.scales.split(",")]
    floors = [float(s) for s in args.floors.split(",")]
    priors = [float(s) for s in args.heading_priors.split(",")]
    people = sorted({int(i) for i in gt[gt[:, 6] != 0][:, 1]})
    folds = [set(people[f::args.folds]) for f in range(args.folds)]
    print(f"PETS09-S2L1, tracks {tracks_path.name}, compass offset U(±{sc['watches'].get('compass_offset_deg', 0)}°): "
          f"{len(people)} people in {args.folds} folds; learned on seeds {train_seeds} (scale and floor chosen on "
          f"{choose_seeds}), measured on seeds {seeds}", flush=True)
    streams = {s: build_stream(sc, gt, tracks, s) for s in sorted(set(choose_seeds) | set(seeds))}
    learned = []
    for f, test in enumerate(folds):
        train = set(people) - test
        terms = learn(sc, gt, tracks, train_seeds, train)
        weights, info = fit_weights(sc, gt, tracks, train_seeds, train, terms)
        print(f"  fold {f}: " + ", ".join(f"{k} beta {b:.2f} tau {r:.1f} s -> w {weights[k]:.3f}"
                                          for k, (b, r) in info.items()), flush=True)
        best = None
        for scale, floor, prior in itertools.product(scales, floors, priors):
            tot = [0, 0]
            for s in choose_seeds:
                events, truth, pw = streams[s]
                ok, n, _, _ = score(run_matcher("learned", events, **learned_options(terms, weights, scale, floor, prior)),
                                    truth, pw, train)
                tot = [tot[0] + ok, tot[1] + n]
            r = tot[0] / max(tot[1], 1)
            print(f"  fold {f}: scale {scale:g} floor {floor:g} heading prior {prior:g}: {100 * r:.2f} % on its "
                  "training people", flush=True)
            if best is None or r > best[0]:
                best = (r, scale, floor, prior)
        print(f"  fold {f}: {len(test)} people held out; scale {best[1]:g}, floor {best[2]:g}, heading prior "
              f"{best[3]:g}", flush=True)
        learned.append((test, learned_options(terms, weights, *best[1:])))

    cols = methods + ["learned"]
    total = {(c, mode): [0, 0, 0, 0] for c in cols for mode in ("live", "offline")}
    print("\nMOTA % over all video observations (watchless people given a watch, % of theirs); live | offline")
    print(f"{'seed':>4s} " + " ".join(f"{c:>31s}" for c in cols))
    for s in seeds:
        events, truth, pw = streams[s]
        cells = []
        for c in cols:
            row = {}
            if c == "learned":
                parts = {"live": [], "offline": []}
                for f, (test, opts) in enumerate(learned):
                    tags = run_matcher("learned", events, **opts)
                    parts["live"].append(score(tags, truth, pw, test, f == 0))
                    parts["offline"].append(score(offline(tags), truth, pw, test, f == 0))
                row = {m: tuple(sum(x) for x in zip(*p)) for m, p in parts.items()}
            else:
                tags = run_matcher(c, events)
                row = {"live": score(tags, truth, pw, set(people), True),
                       "offline": score(offline(tags), truth, pw, set(people), True)}
            for mode in ("live", "offline"):
                total[(c, mode)] = [a + b for a, b in zip(total[(c, mode)], row[mode])]
            cells.append(f"{_pct(row['live'])} | {_pct(row['offline'])}".rjust(31))
        print(f"{s:4d} " + " ".join(cells), flush=True)
    print(f"{'all':>4s} " + " ".join(f"{_pct(total[(c, 'live')])} | {_pct(total[(c, 'offline')])}".rjust(31)
                                     for c in cols))
    return 0
