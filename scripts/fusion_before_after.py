"""The fusion matchers of this checkout against those of an earlier commit, in one process: same outputs
bit for bit, and the cost of one update side by side.

    python scripts/fusion_before_after.py --ref ad2bc07 [--methods aerotag,pairwise,bystander]
        [--steps 100] [--soft] [--skip-identity]

The commit's `fusion` package is copied (git archive) under another name, so both run on the same
inputs in the same process. Identity: every tag (watch, confidence, state) and the final evidence,
"nobody" evidence, lag posteriors and lag cells, on simulator streams and a random stress stream.
Cost: `gcs bench fusion`'s 100 tracks x 100 watches after 60 s of history, each step timed on both
matchers (which goes first alternates), CPU (process_time) and wall. On a shared machine the
absolute times carry the load; the per-step ratio is what carries over. Exits 1 on any difference.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import io
import os
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
REF_PKG = "fusion_ref"


def load_ref(ref: str, into: Path) -> None:
    """The commit's fusion package as `fusion_ref` under `into`."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "fusion"], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
        tf.extractall(into, filter="data")
    (into / "fusion").rename(into / REF_PKG)
    for p in (into / REF_PKG).rglob("*.py"):
        text = re.sub(r"\b(from|import) fusion\b", rf"\1 {REF_PKG}", p.read_text())
        p.write_text(re.sub(r'"fusion\.methods\.', f'"{REF_PKG}.methods.', text))
    sys.path.insert(0, str(into))


def _convert(events, ident):
    return [(ident.VideoObs if type(e).__name__ == "VideoObs" else ident.WatchObs)(
        **{f.name: getattr(e, f.name) for f in dataclasses.fields(e)}) for e in events]


def stress(seed: int, nt: int = 100, nw: int = 100, steps: int = 60):
    """Soft, hard and unknown postures, ids ending and starting, late and missing watch samples,
    missing positions, uneven steps, clock offsets."""
    from fusion.identity import VideoObs, WatchObs
    from fusion.types import POSTURE_LABELS, POSTURES

    rng = np.random.default_rng(seed)
    ev, t, alive, nxt = [], 0.0, list(range(nt)), nt
    off = rng.uniform(-2, 2, nw)
    for k in range(steps):
        t += float(rng.choice([0.5, 1.0, 1.0, 1.3]))
        for w in range(nw):
            if rng.random() < 0.1:
                continue
            probs = tuple(rng.dirichlet(np.ones(len(POSTURES)))) if rng.random() < 0.5 else ()
            ev.append(WatchObs(t + off[w] + rng.normal(0, 0.2), f"w{w}",
                               POSTURE_LABELS[int(rng.integers(len(POSTURE_LABELS)))], probs,
                               acc_lin_m_s2=float(rng.exponential(0.6)) if rng.random() < 0.8 else None,
                               heading_deg=float(rng.uniform(0, 360)) if rng.random() < 0.8 else None,
                               arrival_s=t + rng.uniform(0, 0.3) if rng.random() < 0.9 else None))
        for _ in range(int(rng.integers(0, 4))):
            alive.pop(int(rng.integers(len(alive))))
            alive.append(nxt)
            nxt += 1
        for i in alive:
            if rng.random() < 0.05:
                continue
            probs = tuple(rng.dirichlet(np.ones(len(POSTURES)))) if rng.random() < 0.6 else ()
            en = None if rng.random() < 0.1 else (float(i % 10 * 2.5 + rng.normal(0, 0.3)),
                                                   float(i // 10 * 2.5 + k * 0.8 * (i % 3)))
            ev.append(VideoObs(t, f"v{i}", POSTURE_LABELS[int(rng.integers(len(POSTURE_LABELS)))], probs, en))
    return ev


def same_outputs(method: str, events) -> bool:
    runs = []
    for pkg in (REF_PKG, "fusion"):
        ident, steps = importlib.import_module(pkg + ".identity"), importlib.import_module(pkg + ".steps")
        m = ident.make_matcher(method)
        tags = [(s.t_s, tid, tg.watch_id, tg.confidence, tg.state)
                for s, tt in steps.feed(m, _convert(events, ident)) for tid, tg in tt.items()]
        runs.append((m, tags))
    (m0, t0), (m1, t1) = runs
    return t0 == t1 and all(np.array_equal(getattr(m0, a), getattr(m1, a), equal_nan=True)
                            for a in ("C", "N", "A", "_lag_map") if hasattr(m0, a))


def paired_cost(method: str, steps: int, soft: bool, nt: int = 100, nw: int = 100, history: int = 60):
    """Per-step CPU and wall seconds of (ref, this) on the same inputs."""
    mods = [(importlib.import_module(p + ".identity"), importlib.import_module(p + ".types").POSTURES)
            for p in (REF_PKG, "fusion")]
    ms = [ident.make_matcher(method) for ident, _ in mods]
    rng = np.random.default_rng(0)
    cpu, wall = ([], []), ([], [])
    for k in range(history + steps):
        t = float(k)
        probs = rng.dirichlet(np.ones(4) * 2, size=nt + nw) if soft else None
        wobs = [(f"w{w}", int(rng.integers(4)), float(rng.uniform(0, 360))) for w in range(nw)]
        vobs = [(f"v{i}", int(rng.integers(4)), (float(i * 3 + rng.normal(0, 0.3)), float(k * 1.2)))
                for i in range(nt)]
        batches = []
        for j, (ident, postures) in enumerate(mods):
            for n, (wid, p, h) in enumerate(wobs):
                ms[j].add_watch(ident.WatchObs(t + 0.3, wid, postures[p], tuple(probs[nt + n]) if soft else (),
                                               heading_deg=h))
            batches.append([ident.VideoObs(t, vid, postures[p], tuple(probs[n]) if soft else (), en_m=en)
                            for n, (vid, p, en) in enumerate(vobs)])
        for j in ((0, 1) if k % 2 == 0 else (1, 0)):
            c0, w0 = time.process_time(), time.perf_counter()
            ms[j].add_video_step(t, batches[j])
            if k >= history:
                cpu[j].append(time.process_time() - c0)
                wall[j].append(time.perf_counter() - w0)
    return cpu, wall


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ref", required=True, help="the earlier commit (any git revision)")
    p.add_argument("--methods", default="aerotag,pairwise,bystander")
    p.add_argument("--steps", type=int, default=100, help="timed steps per method")
    p.add_argument("--soft", action="store_true", help="soft posture posteriors (as the live station) for the cost")
    p.add_argument("--skip-identity", action="store_true")
    args = p.parse_args()
    methods = args.methods.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        load_ref(args.ref, Path(tmp))
        ok = True
        if not args.skip_identity:
            from fusion.identity_sim import SimSetting, simulate
            from gcs.lab.evals.fusion import hard_settings

            hard = {s.name: s for s in hard_settings()}
            streams = [("Table VII 10 p 20 % seed 100", simulate(SimSetting(n_persons=10, noise=0.2), 100).events),
                       ("hard 10 p 30 % seed 100", simulate(hard["hard 10p 30%"], 100).events),
                       ("random stress 100 x 100", stress(0))]
            for method in methods:
                for name, events in streams:
                    same = same_outputs(method, events)
                    ok &= same
                    print(f"{method:10s} {name:30s} {'identical' if same else 'DIFFERENT'}", flush=True)
        print(f"cost of one update, 100 tracks x 100 watches, {'soft' if args.soft else 'hard'} postures, "
              f"{args.steps} paired steps; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        for method in methods:
            cpu, wall = paired_cost(method, args.steps, args.soft)
            ratio = statistics.median(b / a for a, b in zip(*cpu))
            print(f"  {method:10s} CPU median {statistics.median(cpu[0]) * 1e3:.2f} ms at {args.ref}, "
                  f"{statistics.median(cpu[1]) * 1e3:.2f} ms here (per-step ratio {ratio:.3f}); wall "
                  f"{statistics.median(wall[0]) * 1e3:.2f} / {statistics.median(wall[1]) * 1e3:.2f} ms", flush=True)
        print(f"load average {os.getloadavg()[0]:.1f} at the end")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
