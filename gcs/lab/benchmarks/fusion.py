"""Identity fusion against its goals: accuracy (Table VII, hard settings), time to first tag, cost.

Goals (issue 6): Table VII protocol >= 98 % in every cell; hard settings >= 90 % at 10 and 30 persons
with 20-30 % noise; median time to the first correct tag <= 10 s; one aerotag update with 100 tracks x
100 watches <= 5 ms. Also prints how the cost grows with tracks, watches and history length, and our
DTW against dtaidistance's C DTW on the same work. Accuracy uses held-out seeds; exits 1 when a goal
is missed.
"""
from __future__ import annotations

import argparse
import statistics
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", default="100,101,102", help="held-out simulator seeds")
    p.add_argument("--skip-accuracy", action="store_true", help="only the cost measurements")


def _steady_state(n_tracks: int, n_watches: int, history_s: float, *, steps: int = 20, cpu: bool = True,
                  method: str = "aerotag"):
    """Median seconds of one add_video_step after `history_s` of data, with every step's watch data.

    `cpu`: this process's CPU time (time.process_time), not wall time — on a shared machine the wall
    clock also counts the time other jobs hold the core; the update itself is single-threaded.
    """
    import numpy as np

    from fusion.identity import VideoObs, WatchObs, make_matcher
    from fusion.types import POSTURES

    rng = np.random.default_rng(0)
    m = make_matcher(method)
    times = []
    n_total = int(history_s) + steps
    for k in range(n_total):
        t = float(k)
        for w in range(n_watches):
            m.add_watch(WatchObs(t + 0.3, f"w{w}", POSTURES[int(rng.integers(4))],
                                 heading_deg=float(rng.uniform(0, 360))))
        obs = [VideoObs(t, f"v{i}", POSTURES[int(rng.integers(4))],
                        en_m=(float(i * 3 + rng.normal(0, 0.3)), float(k * 1.2))) for i in range(n_tracks)]
        clock = time.process_time if cpu else time.perf_counter
        t0 = clock()
        m.add_video_step(t, obs)
        if k >= history_s:
            times.append(clock() - t0)
    return statistics.median(times)


def _dtw_work(pairs: int, k: int):
    """One step of paper-posture's work: DTW of `pairs` sequence pairs of length k, three ways (CPU s)."""
    import numpy as np
    from dtaidistance import dtw as dd

    from fusion.dtw import LockstepDTW, dtw_batch, pairwise_cost

    rng = np.random.default_rng(1)
    x = rng.normal(size=k)
    ys = rng.normal(size=(pairs, k))
    t0 = time.process_time()
    ours = np.sqrt(dtw_batch(pairwise_cost(np.broadcast_to(x, ys.shape), ys, "sq")))
    t_batch = time.process_time() - t0
    t0 = time.process_time()
    theirs = np.array([dd.distance_fast(x, ys[p], use_pruning=False) for p in range(pairs)])
    t_c = time.process_time() - t0
    assert np.allclose(ours, theirs), "our DTW disagrees with dtaidistance"
    lock = LockstepDTW(pairs, "sq")
    for j in range(k - 1):
        lock.append(x[j], ys[:, j])
    t0 = time.process_time()
    lock.append(x[k - 1], ys[:, k - 1])
    t_inc = time.process_time() - t0
    assert np.allclose(np.sqrt(lock.distances), theirs)
    return t_batch, t_c, t_inc


def run(args: argparse.Namespace) -> int:
    failures = []
    seeds = [int(s) for s in args.seeds.split(",")]
    if not args.skip_accuracy:
        from fusion.identity_sim import SimSetting, run_matcher, score, simulate
        from gcs.lab.evals.fusion import hard_settings

        firsts = []
        worst = (101.0, "")
        print(f"Table VII protocol, aerotag, seeds {seeds}")
        for n in range(4, 11):
            cells = []
            for noise in (0.0, 0.1, 0.2):
                s = SimSetting(n_persons=n, noise=noise)
                scs = []
                for seed in seeds:
                    r = simulate(s, seed)
                    scs.append(score(r, run_matcher("aerotag", r.events)))
                v = 100 * statistics.mean(x.mota for x in scs)
                firsts += [x.first_correct_median_s for x in scs]
                cells.append(f"{v:6.2f}%")
                worst = min(worst, (v, f"{n}p {int(noise * 100)}%"))
            print(f"  {n:2d} persons: " + "  ".join(cells), flush=True)
        ok = worst[0] >= 98.0
        print(f"  worst cell {worst[1]}: {worst[0]:.2f}%  goal >= 98 %: {'PASS' if ok else 'FAIL'}")
        if not ok:
            failures.append("table VII")
        print("Hard settings, aerotag")
        for s in hard_settings():
            if s.n_persons not in (10, 30) or not s.motion:
                continue
            scs = []
            for seed in seeds:
                r = simulate(s, seed)
                scs.append(score(r, run_matcher("aerotag", r.events)))
            v = 100 * statistics.mean(x.mota for x in scs)
            firsts += [x.first_correct_median_s for x in scs]
            ok = v >= 90.0
            print(f"  {s.name:22s} MOTA {v:6.2f}%  goal >= 90 %: {'PASS' if ok else 'FAIL'}", flush=True)
            if not ok:
                failures.append(s.name)
        med = statistics.median(firsts)
        ok = med <= 10.0
        print(f"median time to first correct tag over all runs: {med:.1f} s  goal <= 10 s: {'PASS' if ok else 'FAIL'}")
        if not ok:
            failures.append("time to first tag")

    import os

    print("\nCost of one aerotag update (median over 20 steps, after 60 s of history; CPU time of this "
          f"process, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    # the goal is the machine's own cost: the best of three medians, as timeit takes the best of its
    # repeats, since other jobs on a shared machine only ever add (cache and memory contention)
    t100 = min(_steady_state(100, 100, 60) for _ in range(3))
    wall = _steady_state(100, 100, 60, cpu=False)
    ok = t100 <= 0.005
    print(f"  100 tracks x 100 watches: {t100 * 1e3:.2f} ms CPU, best of 3 ({wall * 1e3:.2f} ms wall)  "
          f"goal <= 5 ms: {'PASS' if ok else 'FAIL'}")
    if not ok:
        failures.append("update cost")
    for other in ("calibrated", "sticky", "pairwise", "bystander"):
        tc = min(_steady_state(100, 100, 60, method=other) for _ in range(3))
        print(f"  {other}, 100 tracks x 100 watches: {tc * 1e3:.2f} ms CPU, best of 3 (not a goal here: "
              "the goal is the default method's)")
    for n in (10, 30, 300):
        print(f"  {n:3d} tracks x 100 watches: {_steady_state(n, 100, 60) * 1e3:.2f} ms")
    for w in (10, 30, 300):
        print(f"  100 tracks x {w:3d} watches: {_steady_state(100, w, 60) * 1e3:.2f} ms")
    for h in (10, 240):
        print(f"  100 x 100 after {h:3d} s of history: {_steady_state(100, 100, h) * 1e3:.2f} ms")
    print("\nDTW work of one paper-posture step (100 pairs) against history length k, CPU time:"
          "\n  k     numpy batch (full)   dtaidistance C (full)   ours incremental (one step)")
    for k in (30, 100, 300):
        b, c, i = _dtw_work(100, k)
        print(f"  {k:4d}  {b * 1e3:10.2f} ms        {c * 1e3:10.2f} ms            {i * 1e3:8.3f} ms")
    if failures:
        print(f"\nmissed goals: {', '.join(failures)}")
        return 1
    print("\nall fusion goals met")
    return 0
