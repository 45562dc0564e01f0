"""Motion terms learned on PETS09-S2L1 persons, measured on the others (`gcs eval motion-terms`).

The people of the ground truth are split into folds. For each fold: the tables of fusion/motion_terms.py
are counted on the other folds' people (their tracks against their own and each other's synthesised
watches, on the training synthesis seeds), one common temper weight is chosen on those same people
and seeds, and then everything is measured on this fold's people with the evaluation seeds (watch
noise, clocks and who wears a watch all drawn anew). Each person is measured exactly once, by tables
that never saw them. Reported: each term on its own (how well one step's ratio separates a track's
own watch from the others: AUC, mean nats), then `pairwise` with each term alone and all together
against every method, MOTA over all video observations as `gcs eval fusion-pets` counts it (a track
that follows nobody is scored from the first fold's run: no table ever saw it), and the share of a
watchless person's observations given a watch.
"""
from __future__ import annotations

import argparse

from gcs.lab.evals.fusion_pets import add_input_arguments

BASELINES = "pairwise,aerotag,calibrated,paper-posture,paper-trajectory"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_input_arguments(p)
    p.add_argument("--train-seeds", default="1,2,3", help="watch synthesis seeds the tables are counted on")
    p.add_argument("--seeds", default="9,10,11", help="watch synthesis seeds measured on (held out)")
    p.add_argument("--folds", type=int, default=2)
    p.add_argument("--weights", default="0.1,0.25,0.5", help="temper weights tried on the training people")
    p.add_argument("--methods", default=BASELINES, help="methods run beside pairwise + motion terms")
    p.add_argument("--variants", default="moving,turn,onset,heading,all",
                   help="pairwise + which terms, each a column: names joined by '+', 'all', and 'nocompass' "
                        "(the compass ignored: a heading table at weight 0 replaces aerotag's); "
                        "METHOD:TERMS for another method with those terms, e.g. aerotag:moving+turn")
    p.add_argument("--weight-seeds", default=None, help="of the training seeds, those the weight is chosen on (default all)")
    p.add_argument("--span-s", type=float, default=2.0, help="the track features' span")
    p.add_argument("--save", default=None, help="write the tables learned on ALL people here (JSON)")


def _nearest(t, v, q, tol=0.3):
    import numpy as np

    if len(t) == 0:
        return np.full(len(q), np.nan)
    i = np.clip(np.searchsorted(t, q), 1, len(t) - 1) if len(t) > 1 else np.zeros(len(q), int)
    if len(t) > 1:
        i = np.where(np.abs(t[i - 1] - q) < np.abs(t[i] - q), i - 1, i)
    out = v[i].astype(float)
    out[np.abs(t[i] - q) > tol] = np.nan
    return out


def pair_features(sc: dict, gt, tracks, seed: int, people: set[int], span_s: float, moving_m_s: float,
                  keys: dict | None = None):
    """Per term, ((v, w) of a track and its own person's watch, (v, w) of a track and another's).

    Tracks of `people` only, watches worn by `people` only, both sides at the same station time
    (the calibration knows the clocks; the matcher has to find them). With `keys` (a dict), it gets
    per side (0 own, 1 other) the (track id, watch id, station time) of every pair, in the same order.
    Beside the terms, "posture": the (video, watch) posture indices (POSTURES order) of the same pairs.
    """
    import numpy as np

    from fusion.identity import VideoObs, WatchObs
    from fusion.motion_terms import TERMS, heading_diff, track_motion, yaw_offsets_s
    from gcs.lab.evals.fusion_pets import build_stream

    samples: dict = {}
    events, truth, person_watch = build_stream(sc, gt, tracks, seed, samples=samples)
    hist: dict[str, list] = {}
    from fusion.types import POSTURES

    T, F, P, TR, PV = [], [], [], [], []
    wpost: dict[str, list[int]] = {}  # per watch, its labels in the order of its samples
    for o in events:
        if isinstance(o, WatchObs):
            wpost.setdefault(o.watch_id, []).append(POSTURES.index(o.posture))
        if not isinstance(o, VideoObs) or o.en_m is None:
            continue
        h = hist.setdefault(o.track_id, [])
        h.append((o.t_s, o.en_m[0], o.en_m[1]))
        p = truth.get((o.t_s, o.track_id))
        if p in people:
            T.append(o.t_s)
            F.append(track_motion(h, o.t_s, span_s, moving_m_s))
            P.append(p)
            TR.append(o.track_id)
            PV.append(POSTURES.index(o.posture))
    T, F, P, TR, PV = np.array(T), np.array(F).reshape(-1, 4), np.array(P), np.array(TR), np.array(PV, float)
    if keys is not None:
        keys.update({0: ([], [], []), 1: ([], [], [])})
    out = {k: ([[], []], [[], []]) for k in (*TERMS, "posture")}
    for q, wid in person_watch.items():
        if wid is None or q not in people:
            continue
        s = {k: np.asarray(v, float) for k, v in samples[wid].items()}
        acc_now = _nearest(s["t"], s["acc"], T - 0.5 * span_s)
        yaw = np.array([_nearest(s["t"], s["yaw"], T + d) for d in yaw_offsets_s(span_s)])
        seen = np.isfinite(yaw).sum(axis=0)
        yaw = np.where(seen > 0, np.nansum(yaw, axis=0) / np.maximum(seen, 1), np.nan)
        w = {"moving": acc_now, "turn": yaw,
             "onset": acc_now - _nearest(s["t"], s["acc"], T - 1.5 * span_s),
             "heading": np.zeros(len(T)),
             "posture": _nearest(s["t"], np.asarray(wpost[wid], float), T)}
        # the compass's nearest sample, its difference with the track's direction as the track feature
        dh = heading_diff(_nearest(s["t"], s["head"], T - 0.5 * span_s), F[:, 3])
        same = P == q
        if keys is not None:
            for side, m in ((0, same), (1, ~same)):
                keys[side][0].append(TR[m])
                keys[side][1].append(np.full(int(m.sum()), wid))
                keys[side][2].append(T[m])
        for k, col in zip((*TERMS, "posture"), range(5)):
            v = dh if k == "heading" else PV if k == "posture" else F[:, col]
            for side, m in ((0, same), (1, ~same)):
                out[k][side][0].append(v[m])
                out[k][side][1].append(w[k][m])
    if keys is not None:
        for side in (0, 1):
            keys[side] = tuple(np.concatenate(x) if x else np.zeros(0) for x in keys[side])
    return {k: tuple(tuple(np.concatenate(x) if x else np.zeros(0) for x in side) for side in v)
            for k, v in out.items()}


def learn(sc, gt, tracks, seeds, people, *, span_s=2.0, moving_m_s=0.4):
    """MotionTerms counted on `people` over the synthesis `seeds` (weight 1; choose it after)."""
    import numpy as np

    from fusion.motion_terms import TERMS, MotionTerms, fit_table

    acc = {k: ([[], []], [[], []]) for k in TERMS}
    for seed in seeds:
        f = pair_features(sc, gt, tracks, seed, people, span_s, moving_m_s)
        for k in TERMS:
            for side in (0, 1):
                for c in (0, 1):
                    acc[k][side][c].append(f[k][side][c])
    tables = []
    for k in TERMS:
        same = tuple(np.concatenate(acc[k][0][c]) for c in (0, 1))
        diff = tuple(np.concatenate(acc[k][1][c]) for c in (0, 1))
        tables.append(fit_table(k, same, diff))
    return MotionTerms(tuple(tables), span_s, moving_m_s)


def separation(table, same, diff) -> tuple[float, float, float, int]:
    """(AUC of one step's ratio, own watch against others; mean nats own; mean nats others; pairs used)."""
    import numpy as np
    from scipy.stats import mannwhitneyu

    a = table(*same)[np.isfinite(same[0]) & np.isfinite(same[1])] / table.weight
    b = table(*diff)[np.isfinite(diff[0]) & np.isfinite(diff[1])] / table.weight
    if len(a) == 0 or len(b) == 0:
        return float("nan"), float("nan"), float("nan"), 0
    auc = mannwhitneyu(a, b).statistic / (len(a) * len(b))
    return float(auc), float(a.mean()), float(b.mean()), len(a) + len(b)


def score(tags, truth, person_watch, people, false_tracks: bool = False) -> tuple[int, int, int, int]:
    """(right, observations, watchless observations given a watch, watchless observations) over `people`
    (and, with `false_tracks`, the tracks that follow nobody: right when *unknown*)."""
    ok = n = bare_given = bare = 0
    for t, tr, w, _ in tags:
        p = truth[(t, tr)]
        if p is None and false_tracks:
            n += 1
            ok += w is None
            continue
        if p not in people:
            continue
        want = person_watch.get(p)
        n += 1
        ok += w == want
        if want is None:
            bare += 1
            bare_given += w is not None
    return ok, n, bare_given, bare


def _variant(terms, keep: set[str]):
    from fusion.motion_terms import MotionTerms

    chosen = terms.only(keep - {"nocompass"})
    if "nocompass" in keep and chosen.table("heading") is None:
        chosen = MotionTerms(chosen.tables + terms.only({"heading"}, 0.0).tables, terms.span_s, terms.moving_m_s)
    return chosen


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from gcs.lab.evals import unknown_method
    from fusion.identity_sim import run_matcher
    from fusion.motion_terms import TERMS
    from gcs.lab.evals.fusion_pets import InputError, build_stream, load_inputs

    try:
        sc, gt, tracks, tracks_path = load_inputs("gcs eval motion-terms", args)
    except InputError as e:
        print(e)
        return e.rc
    methods = [m for m in args.methods.split(",") if m]
    if unknown_method("gcs eval motion-terms", methods):
        return 2
    if args.folds < 2:
        print("gcs eval motion-terms: --folds must be >= 2")
        return 2
    train_seeds = [int(s) for s in args.train_seeds.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    if set(train_seeds) & set(seeds):
        print("gcs eval motion-terms: --train-seeds and --seeds must differ (held-out synthesis)")
        return 2
    weights = [float(w) for w in args.weights.split(",")]
    weight_seeds = [int(s) for s in args.weight_seeds.split(",")] if args.weight_seeds else train_seeds
    variants = []  # (column, base method, terms kept): "moving+turn" is pairwise's, "aerotag:turn" aerotag's
    for v in (v for v in args.variants.split(",") if v):
        base, _, v = v.rpartition(":")
        base = base or "pairwise"
        variants.append((f"{base}+{v}", base, set(TERMS) if v == "all" else set(v.split("+"))))
    if unknown_method("gcs eval motion-terms", [b for _, b, _ in variants]):
        return 2
    names = {k for _, _, keep in variants for k in keep}
    if not set(weight_seeds) <= set(train_seeds) or not names <= set(TERMS) | {"all", "nocompass"}:
        print(f"gcs eval motion-terms: --weight-seeds must be training seeds; --variants from {', '.join(TERMS)}, "
              "all, nocompass")
        return 2
    people = sorted({int(i) for i in gt[gt[:, 6] != 0][:, 1]})
    folds = [set(people[f::args.folds]) for f in range(args.folds)]
    print(f"PETS09-S2L1, tracks {tracks_path.name}: {len(people)} people in {args.folds} folds, "
          f"tables counted on seeds {train_seeds}, measured on seeds {seeds}")
    learned = []
    for f, test in enumerate(folds):
        train = set(people) - test
        terms = learn(sc, gt, tracks, train_seeds, train, span_s=args.span_s)
        best = None
        for wgt in weights:  # chosen on the training people and seeds only
            ok = n = 0
            for seed in weight_seeds:
                events, truth, pw = build_stream(sc, gt, tracks, seed)
                o, k, _, _ = score(run_matcher("pairwise", events, motion_terms=terms.only(TERMS, wgt)),
                                   truth, pw, train)
                ok, n = ok + o, n + k
            print(f"  fold {f}: weight {wgt:.2f} on its training people {100 * ok / max(n, 1):.2f} %", flush=True)
            if best is None or ok / max(n, 1) > best[0]:
                best = (ok / max(n, 1), wgt)
        learned.append((test, terms.only(TERMS, best[1])))
        print(f"  fold {f}: {len(test)} people held out, weight {best[1]:.2f}", flush=True)

    print("\nEach term alone, one step's ratio (held-out people, evaluation seeds):")
    print(f"{'term':>8s} {'AUC':>6s} {'own nats':>9s} {'other nats':>11s} {'pairs':>8s}")
    for k in TERMS:
        aucs, mo, md, npairs = [], [], [], 0
        for test, terms in learned:
            for seed in seeds:
                feats = pair_features(sc, gt, tracks, seed, test, terms.span_s, terms.moving_m_s)
                auc, a, b, n = separation(terms.table(k), *feats[k])
                if n:
                    aucs.append(auc * n), mo.append(a * n), md.append(b * n)
                    npairs += n
        print(f"{k:>8s} {sum(aucs) / max(npairs, 1):6.3f} {sum(mo) / max(npairs, 1):9.3f} "
              f"{sum(md) / max(npairs, 1):11.3f} {npairs:8d}", flush=True)

    # terms together: the summed ratio, a term a pair lacks (standing: no turn, no direction) adding 0
    from scipy.stats import mannwhitneyu

    combos = {"moving+turn": ("moving", "turn"), "moving+turn+onset": ("moving", "turn", "onset"), "all": TERMS}
    tot = {c: ([], []) for c in combos}
    for test, terms in learned:
        for seed in seeds:
            feats = pair_features(sc, gt, tracks, seed, test, terms.span_s, terms.moving_m_s)
            for c, ks in combos.items():
                for side in (0, 1):
                    tot[c][side].append(sum(terms.table(k)(*feats[k][side]) / terms.table(k).weight for k in ks))
    for c in combos:
        a, b = np.concatenate(tot[c][0]), np.concatenate(tot[c][1])
        print(f"{c:>8s} {mannwhitneyu(a, b).statistic / (len(a) * len(b)):6.3f} {a.mean():9.3f} {b.mean():11.3f} "
              f"{len(a) + len(b):8d}", flush=True)

    cols = methods + [v[0] for v in variants]
    print("\nMOTA % over all video observations, as `gcs eval fusion-pets` (watchless people given a watch, % of theirs):")
    print(f"{'seed':>4s} " + " ".join(f"{c:>20s}" for c in cols))
    total = {c: [0, 0, 0, 0] for c in cols}
    for seed in seeds:
        events, truth, pw = build_stream(sc, gt, tracks, seed)
        row = {}
        for m in methods:
            row[m] = score(run_matcher(m, events), truth, pw, set(people), True)
        for name, base, keep in variants:
            parts = [score(run_matcher(base, events, motion_terms=_variant(terms, keep)), truth, pw, test,
                           f == 0) for f, (test, terms) in enumerate(learned)]
            row[name] = tuple(sum(x) for x in zip(*parts))
        cells = []
        for c in cols:
            total[c] = [a + b for a, b in zip(total[c], row[c])]
            ok, n, bg, b = row[c]
            cells.append(f"{100 * ok / max(n, 1):7.2f} ({100 * bg / max(b, 1):4.1f} %)".rjust(20))
        print(f"{seed:4d} " + " ".join(cells), flush=True)
    cells = []
    for c in cols:
        ok, n, bg, b = total[c]
        cells.append(f"{100 * ok / max(n, 1):7.2f} ({100 * bg / max(b, 1):4.1f} %)".rjust(20))
    print(f"{'all':>4s} " + " ".join(cells))
    if args.save:
        terms = learn(sc, gt, tracks, train_seeds, set(people), span_s=args.span_s)
        w = sorted(t.weight for _, t in learned for t in t.tables)
        terms.only(TERMS, w[len(w) // 2]).save(args.save)
        print(f"tables learned on all {len(people)} people (seeds {train_seeds}) -> {args.save}: "
              "no figure above comes from them")
    return 0
