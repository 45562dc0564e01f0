"""Identity fusion across a family of posture statistics (dwell times, error runs), every method.

`gcs eval fusion` uses the paper's statistics only (every posture held 1-5 s, independent errors), which
the methods were developed on. Here every statistic of fusion.identity_family.FAMILY is swept: the
Table VII protocol (n persons x 0/10/20 % noise, postures only) and the harder settings (fragments,
occlusions, swaps, people without a watch, absent watches, clock offsets, soft postures; postures only
and with motion) at 10 and 30 persons. Each statistic is marked `tune` (settings were chosen on it, on
seeds 0-5) or `report` (never looked at while tuning); seeds default to the held-out 100-102.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", default="sticky,bystander,pairwise,calibrated,aerotag,paper-posture,paper-trajectory",
                   help="comma-separated method names (aerotag: the default before the calibrated one)")
    p.add_argument("--seeds", default="100,101,102", help="simulator seeds (default: held-out)")
    p.add_argument("--persons", default="4,7,10", help="Table VII crowd sizes")
    p.add_argument("--stats", default="", help="'|'-separated statistic names (default: the whole family)")
    p.add_argument("--only", choices=["paper", "hard"], default=None)
    p.add_argument("--out", default="fusion-eval", help="folder for fusion_family.json")


def _scores(method: str, runs) -> tuple[float, float]:
    """Mean MOTA % over the runs, and the % of the watchless people's observations given a watch."""
    from fusion.identity_sim import run_matcher, score

    sc = [score(r, run_matcher(method, r.events)) for r in runs]
    given = [s.watchless_given for s in sc if not math.isnan(s.watchless_given)]
    return 100 * statistics.mean(s.mota for s in sc), 100 * statistics.mean(given) if given else math.nan


def _mota(method: str, runs) -> float:
    return _scores(method, runs)[0]


def bystanders(fields: dict):
    """Six persons, a third of them without a watch, two watches worn out of view, clocks off by up to
    1.5 s, postures only: who stays *unknown* (tests/test_fusion_calibrated.py runs its seed 123)."""
    from fusion.identity_sim import SimSetting

    return SimSetting(name="bystanders 6p 20% postures only", n_persons=6, noise=0.2, no_watch_frac=1 / 3,
                      absent_watches=2, clock_offset_s=1.5, drift_ppm=200.0).with_(**fields)


def run(args: argparse.Namespace) -> int:
    from gcs.lab.evals import unknown_method
    from fusion.identity_family import FAMILY, TUNE
    from fusion.identity_sim import SimSetting, simulate
    from gcs.lab.evals.fusion import hard_settings

    methods = [m for m in args.methods.split(",") if m]
    if unknown_method("gcs eval fusion-family", methods):
        return 2
    stats = [s for s in args.stats.split("|") if s] or list(FAMILY)
    bad = [s for s in stats if s not in FAMILY]
    if bad:
        print(f"gcs eval fusion-family: unknown statistic '{bad[0]}' (valid: {' | '.join(FAMILY)})")
        return 2
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s]
        persons = [int(s) for s in args.persons.split(",") if s]
    except ValueError:
        print("gcs eval fusion-family: --seeds and --persons are comma-separated integers")
        return 2
    results: dict = {"seeds": seeds, "paper": {}, "hard": {}, "watchless_given": {}}
    worst: dict = {}
    pm = [m for m in methods if m != "paper-trajectory"]
    for st in stats:
        role = "tune" if st in TUNE else "report"
        fields = FAMILY[st]
        if args.only in (None, "paper"):
            print(f"\n[{role}] {st}: Table VII protocol, MOTA % (seeds {seeds})")
            print("persons | " + " | ".join(f"{m:^23s}" for m in pm))
            for n in persons:
                cells = []
                for m in pm:
                    vals = []
                    for noise in (0.0, 0.1, 0.2):
                        runs = [simulate(SimSetting(n_persons=n, noise=noise, **fields), s) for s in seeds]
                        v = _mota(m, runs)
                        vals.append(v)
                        results["paper"].setdefault(st, {}).setdefault(m, {})[f"{n}p {int(noise * 100)}%"] = v
                        key = (role, "paper", m)
                        worst[key] = min(worst.get(key, (math.inf, "")), (v, f"{st}, {n}p {int(noise * 100)}%"))
                    cells.append(" ".join(f"{v:6.2f}%" for v in vals))
                print(f"{n:7d} | " + " | ".join(cells), flush=True)
        if args.only in (None, "hard"):
            print(f"\n[{role}] {st}: harder settings, MOTA % (watchless people given a watch, % of their "
                  f"observations; seeds {seeds})")
            settings = [s.with_(**fields) for s in hard_settings() if s.n_persons in (10, 30) and s.noise == 0.2]
            settings.append(bystanders(fields))
            for s in settings:
                runs = [simulate(s, seed) for seed in seeds]
                row = []
                for m in methods:
                    if m == "paper-trajectory" and not s.motion:
                        continue
                    v, given = _scores(m, runs)
                    row.append(f"{m} {v:6.2f}% ({given:4.1f})")
                    results["hard"].setdefault(st, {}).setdefault(m, {})[s.name] = v
                    results["watchless_given"].setdefault(st, {}).setdefault(m, {})[s.name] = given
                    key = (role, "hard", m)
                    worst[key] = min(worst.get(key, (math.inf, "")), (v, f"{st}, {s.name}"))
                print(f"  {s.name:28s} " + "  ".join(row), flush=True)
    print("\nworst cell per method (goal: Table VII >= 98 %, harder settings >= 90 %):")
    for (role, table, m), (v, where) in sorted(worst.items()):
        print(f"  [{role:6s}] {table:5s} {m:17s} {v:6.2f}%  ({where})")
    results["worst"] = {f"{r}/{t}/{m}": {"mota": v, "where": w} for (r, t, m), (v, w) in worst.items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fusion_family.json").write_text(json.dumps(results, indent=1))
    print(f"wrote {out / 'fusion_family.json'}")
    return 0
