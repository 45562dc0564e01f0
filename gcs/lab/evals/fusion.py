"""Identity fusion on the paper's data-fusion simulator (Table VII) and harder settings, every method.

Prints Table VII (4-10 persons x 0/10/20 % noise, MOTA %) for each method side by side, then the
harder settings (ID switches, occlusions, people without watches, absent watches, clock offsets and
drift, soft postures, 10/30/100 persons) with MOTA, IDF1, per-person recall and the time to the first
correct tag; writes the accuracy-vs-time plot (the paper's Fig. 10) and a JSON of every number.
Seeds default to held-out ones (the methods' settings were chosen on seeds 0-9).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

METHODS_ALL = ("aerotag", "pairwise", "paper-posture", "paper-trajectory")
HELD_OUT = (100, 101, 102)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", default=",".join(METHODS_ALL), help="comma-separated method names")
    p.add_argument("--seeds", default=",".join(map(str, HELD_OUT)),
                   help="comma-separated simulator seeds (default: held-out 100,101,102)")
    p.add_argument("--only", choices=["paper", "hard"], default=None, help="run one of the two tables")
    p.add_argument("--big", action="store_true", help="add the 100-person hard setting for the paper methods "
                   "too (slow: minutes each); aerotag always runs it")
    p.add_argument("--out", default="fusion-eval", help="folder for fusion_eval.json and fusion_fig10.png")


def hard_settings(big_paper: bool = False):
    from fusion.identity_sim import SimSetting

    base = SimSetting(name="hard", split_noise=True, fragment_per_min=0.5, swap_prob=0.3,
                      occlusion_per_min=0.5, occlusion_s=(2.0, 8.0), no_watch_frac=0.2,
                      clock_offset_s=1.5, drift_ppm=500.0, soft=True, motion=True)
    rows = []
    for n, p in ((10, 0.2), (10, 0.3), (30, 0.2), (30, 0.3), (100, 0.2)):
        rows.append(base.with_(name=f"hard {n}p {int(p * 100)}%", n_persons=n, noise=p,
                               absent_watches=max(1, n // 5)))
    for n in (10, 30):
        rows.append(base.with_(name=f"hard {n}p 20% postures only", n_persons=n, noise=0.2,
                               absent_watches=max(1, n // 5), motion=False))
    return rows


def _run(method, setting, seed, cache):
    from fusion.identity_sim import run_matcher, score, simulate

    key = (setting, seed)
    if key not in cache:
        cache[key] = simulate(setting, seed)
    run = cache[key]
    t0 = time.perf_counter()
    sc = score(run, run_matcher(method, run.events))
    return sc, time.perf_counter() - t0


def _mean(xs):
    xs = [x for x in xs if x is not None and not math.isnan(x)]
    return sum(xs) / len(xs) if xs else float("nan")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from gcs.lab.evals import unknown_method
    from fusion.identity_sim import SimSetting

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if unknown_method("gcs eval fusion", methods):
        return 2
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        print("gcs eval fusion: --seeds must be comma-separated integers")
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {"seeds": seeds, "paper": {}, "hard": {}}
    curves: dict = {}
    cache: dict = {}

    if args.only in (None, "paper"):
        print(f"Table VII protocol: MOTA % (mean of seeds {seeds}); 5 min, 4 postures, 1 label/s, "
              "noise = watch/video mismatch rate")
        pm = [m for m in methods if m != "paper-trajectory"]  # postures only: no trajectory to use
        head = "persons | " + " | ".join(f"{m:^23}" for m in pm)
        print(head + "\n        | " + " | ".join("   0%     10%     20%  " for _ in pm))
        for n in range(4, 11):
            cells = []
            for m in pm:
                vals = []
                for noise in (0.0, 0.1, 0.2):
                    s = SimSetting(name="paper", n_persons=n, noise=noise)
                    scs = [_run(m, s, seed, cache)[0] for seed in seeds]
                    v = _mean([x.mota for x in scs]) * 100
                    vals.append(v)
                    results["paper"].setdefault(m, {})[f"{n}p {int(noise * 100)}%"] = {
                        "mota": v, "first_correct_median_s": _mean([x.first_correct_median_s for x in scs])}
                    if noise == 0.2 and n in (4, 7, 10):
                        curves[(m, f"Table VII {n}p 20%")] = np.nanmean([x.curve_mota for x in scs], axis=0)
                cells.append(" ".join(f"{v:6.2f}%" for v in vals))
            print(f"{n:7d} | " + " | ".join(cells), flush=True)
        if "paper-trajectory" in methods:
            print("(paper-trajectory needs ground trajectories, which the Table VII protocol does not have)")
        cache.clear()

    if args.only in (None, "hard"):
        print("\nHarder settings (split noise, fragmentations 0.5/min/person, id swaps p=0.3 per step "
              "within 1 m, occlusions 0.5/min/person 2-8 s, 20% without watch, 20% absent watches, "
              "clock offsets U(+-1.5 s), drift U(+-500 ppm), soft postures, ground motion):")
        print(f"{'setting':30s} {'method':17s} {'MOTA':>7s} {'IDF1':>7s} {'rec.med':>7s} {'rec.min':>7s} "
              f"{'1st ok med':>10s} {'1st ok max':>10s} {'s/run':>6s}")
        for s in hard_settings():
            for m in methods:
                if s.n_persons >= 100 and m != "aerotag" and not args.big:
                    continue
                if m == "paper-trajectory" and not s.motion:
                    continue
                runs = [_run(m, s, seed, cache) for seed in seeds]
                scs = [r[0] for r in runs]
                row = {"mota": _mean([x.mota for x in scs]) * 100, "idf1": _mean([x.idf1 for x in scs]) * 100,
                       "recall_median": _mean([x.person_recall_median for x in scs]) * 100,
                       "recall_min": _mean([x.person_recall_min for x in scs]) * 100,
                       "first_correct_median_s": _mean([x.first_correct_median_s for x in scs]),
                       "first_correct_max_s": max(x.first_correct_max_s for x in scs),
                       "seconds_per_run": _mean([r[1] for r in runs])}
                results["hard"].setdefault(s.name, {})[m] = row
                if s.name in ("hard 10p 20%", "hard 30p 20%"):
                    curves[(m, s.name)] = np.nanmean([x.curve_mota for x in scs], axis=0)
                print(f"{s.name:30s} {m:17s} {row['mota']:6.2f}% {row['idf1']:6.2f}% {row['recall_median']:6.1f}% "
                      f"{row['recall_min']:6.1f}% {row['first_correct_median_s']:9.1f}s "
                      f"{row['first_correct_max_s']:9.1f}s {row['seconds_per_run']:6.2f}", flush=True)
            cache.clear()

    (out / "fusion_eval.json").write_text(json.dumps(results, indent=1))
    if curves:
        _plot(curves, out / "fusion_fig10.png")
        print(f"\nwrote {out / 'fusion_eval.json'} and {out / 'fusion_fig10.png'}")
    return 0


def _plot(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    styles = {"aerotag": "-", "paper-posture": "--", "paper-trajectory": ":"}
    for ax, kind in zip(axes, ("Table", "hard")):
        for (m, g), c in curves.items():
            if not g.startswith(kind):
                continue
            t = np.arange(1, len(c) + 1)
            ax.plot(t, 100 * c, styles.get(m, "-"), label=f"{m}, {g}")
        ax.set_xlabel("experiment time (s)")
        ax.set_title("Table VII protocol, 20% noise" if kind == "Table" else "harder settings, 20% noise")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    axes[0].set_ylabel("MOTA so far (%)")
    axes[0].set_ylim(0, 101)
    fig.suptitle("AeroTag identity fusion: accuracy against time (cf. the first paper's Fig. 10)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
