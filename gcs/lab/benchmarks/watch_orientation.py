"""The watch on a wrist: still windows at any orientation, held-out HAPT, and what a fall needs.

Goals (issue 18):
  still    still windows at uniformly random watch orientations read "stand" >= 99 % (and never
           "fall"): an ideal still watch (gravity + each watch's noise and bias), the held-out HAPT
           subjects' still windows (stand, sit, lie) and the held-out simulated people's (standing,
           lying after a fall), each turned by a uniformly random rotation;
  hapt     held-out HAPT subjects (5, 10, ..., 30; the split of `gcs train watch`) >= 95 %, walk
           vs still (lying counts as still: gcs.lab.posture_data.still_not_lying), as recorded and
           turned at random;
  falls    a watch-only "fall" (what raises the critical alert) needs the impact signature: falls of
           the held-out simulated people streamed through the station's per-watch classifier
           (windows every 0.5 s) are found, and the real HAPT recordings of all 30 subjects (no
           falls in them; lying down on purpose, sitting, stairs) read "fall" never.
The model is tuned on HAPT training subjects and simulated people 0-15 only; the fall gate's
thresholds (fusion.wrist_fall.FallParams) come from the physics of a fall, not from these data.
"""
from __future__ import annotations

import argparse
import json

import numpy as np

GOALS = {"still_stand": 0.99, "hapt_accuracy": 0.95}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="", help="watch ONNX model (default: the committed one)")
    p.add_argument("--ideal", type=int, default=2000, help="ideal still windows at random orientations")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="fewer windows and people (CI)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--strict", action="store_true", help="exit 1 when a goal is missed")


def ideal_still(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`n` still 6 s windows at 20 Hz: gravity along a uniformly random direction of the watch
    frame, white noise 0.01-0.08 m/s² and 0.002-0.01 rad/s, bias up to 0.15 m/s² and 0.01 rad/s."""
    from fusion.watch_posture import WINDOW_SAMPLES

    u = rng.normal(size=(n, 1, 3))
    u /= np.linalg.norm(u, axis=2, keepdims=True)
    acc = 9.80665 * u + rng.uniform(-0.15, 0.15, (n, 1, 3)) \
        + rng.normal(size=(n, WINDOW_SAMPLES, 3)) * rng.uniform(0.01, 0.08, (n, 1, 1))
    gyro = rng.uniform(-0.01, 0.01, (n, 1, 3)) \
        + rng.normal(size=(n, WINDOW_SAMPLES, 3)) * rng.uniform(0.002, 0.01, (n, 1, 1))
    return acc.astype(np.float32), gyro.astype(np.float32)


def rotated(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    from gcs.lab.training.watch import random_rotations

    R = random_rotations(len(x), rng)
    return np.concatenate([np.einsum("nij,ntj->nti", R, x[..., :3]),
                           np.einsum("nij,ntj->nti", R, x[..., 3:])], 2).astype(np.float32)


def _said(labels: list[str]) -> dict:
    from fusion.types import POSTURES

    return {c: labels.count(c) for c in POSTURES + ("unknown",) if labels.count(c)}


def stream_windows(acc: np.ndarray, gyro: np.ndarray, hop: int = 10):
    """Windows (k, 120, 3) ending every `hop` samples of a 20 Hz stream, and their end indices."""
    from fusion.watch_posture import WINDOW_SAMPLES

    ends = np.arange(WINDOW_SAMPLES, len(acc) + 1, hop)
    idx = ends[:, None] - WINDOW_SAMPLES + np.arange(WINDOW_SAMPLES)[None, :]
    return acc[idx], gyro[idx], ends - 1


def run(args: argparse.Namespace) -> int:
    from fusion.types import POSTURES
    from fusion.watch_posture import DEFAULT_MODEL, WatchPostureModel
    from gcs.lab.hapt import load_recordings
    from gcs.lab.posture_data import (HAPT_TEST_SUBJECTS, SIM_TEST_PEOPLE, DataUnavailable, _hapt_split,
                                      hapt_watch_windows, sim_watch_stream, sim_watch_windows)

    rng = np.random.default_rng(args.seed)
    model = WatchPostureModel(args.model or DEFAULT_MODEL, threads=args.threads)
    stand = POSTURES.index("stand")
    out: dict = {"model": str(args.model or DEFAULT_MODEL)}
    say = (lambda *a: None) if args.json else print

    def judge(name: str, acc, gyro, truth: np.ndarray | None = None) -> dict:
        labels, _ = model.classify(acc, gyro)
        net = model.predict_proba(acc, gyro).argmax(1)  # the network alone, before the fall gate
        r = {"windows": len(labels), "said": _said(labels),
             "network_said": _said([POSTURES[i] for i in net])}
        if truth is None:
            r["stand"] = round(labels.count("stand") / max(1, len(labels)), 4)
            r["fall"] = labels.count("fall")
            r["network_stand"] = round(float((net == stand).mean()), 4)
            say(f"{name}: {len(labels)} still windows, stand {100 * r['stand']:.2f} %, fall {r['fall']} "
                f"({r['said']}; the network alone: stand {100 * r['network_stand']:.2f} %)")
        else:
            pred = np.array([POSTURES.index(x) if x in POSTURES else -1 for x in labels])
            r["accuracy"] = round(float((pred == truth).mean()), 4)
            say(f"{name}: {len(labels)} windows, accuracy {100 * r['accuracy']:.2f} % ({r['said']})")
        out[name] = r
        return r

    # ---- still windows at uniformly random orientations
    n_ideal = 300 if args.quick else args.ideal
    judge("still_ideal_random", *ideal_still(n_ideal, rng))
    w = hapt_watch_windows(hop_s=2.0)
    te = _hapt_split(w, HAPT_TEST_SUBJECTS, "test")
    if args.quick:
        te = te.subsample(400, rng)
    still = te.y == stand
    xr = rotated(te.x[still], rng)
    judge("still_hapt_heldout_random", xr[..., :3], xr[..., 3:])
    # windows still throughout (label_tail_s=None): a window ending in the lying after a fall holds the
    # impact, and reading it "fall" is right
    sim = sim_watch_windows(SIM_TEST_PEOPLE if not args.quick else range(20, 22), seed=args.seed,
                            seconds_per_posture=20.0 if args.quick else 60.0, label_tail_s=None)
    xs = rotated(sim.x[sim.y == stand], rng)
    judge("still_sim_heldout_random", xs[..., :3], xs[..., 3:])
    parts = [out[k] for k in ("still_ideal_random", "still_hapt_heldout_random", "still_sim_heldout_random")]
    out["still_stand"] = round(sum(p["stand"] * p["windows"] for p in parts) / sum(p["windows"] for p in parts), 4)
    out["still_fall"] = sum(p["fall"] for p in parts)

    # ---- held-out HAPT, walk vs still
    judge("hapt_heldout", te.x[..., :3], te.x[..., 3:], te.y)
    xt = rotated(te.x, rng)
    judge("hapt_heldout_random", xt[..., :3], xt[..., 3:], te.y)
    out["hapt_accuracy"] = min(out["hapt_heldout"]["accuracy"], out["hapt_heldout_random"]["accuracy"])

    # ---- falls: held-out simulated people streamed as the station does (one window per 0.5 s)
    found, falls, false_windows, windows = 0, 0, 0, 0
    for person in (SIM_TEST_PEOPLE if not args.quick else range(20, 22)):
        try:
            acc, gyro, posture, activity = sim_watch_stream(person, seed=args.seed,
                                                            seconds_per_posture=20.0 if args.quick else 60.0)
        except DataUnavailable:
            break
        a, g, end = stream_windows(acc, gyro)
        labels, _ = model.classify(a, g, subjects=[f"p{person}"] * len(end), t_end_s=(end / 20.0).tolist())
        said_fall = np.array([x == "fall" for x in labels])
        down = np.isin(activity, ["fall", "lie", "getup"])  # getup: the latch ends when motion resumes
        onsets = np.flatnonzero((activity == "fall") & ~np.r_[False, activity[:-1] == "fall"])
        for o in onsets:
            stop = o + np.argmax(~down[o:]) if (~down[o:]).any() else len(activity)
            falls += 1
            found += bool(said_fall[(end >= o) & (end < stop)].any())
        windows += len(end)
        false_windows += int((said_fall & ~down[end]).sum())
    out["sim_falls"] = {"falls": falls, "found": found, "fall_read_while_up_windows": false_windows,
                        "windows": windows}
    say(f"held-out simulated falls: {found} of {falls} found; 'fall' read while up in {false_windows} "
        f"of {windows} windows")

    # ---- real recordings without falls: all of HAPT streamed through the gate
    recs = load_recordings()
    if args.quick:
        recs = [r for r in recs if r.subject in HAPT_TEST_SUBJECTS][:4]
    from fusion.watch_posture import WINDOW_RATE_HZ, resample

    fall_windows, total, hours, alerts = 0, 0, 0.0, 0
    for r in recs:
        acc = resample(r.acc_m_s2, r.rate_hz, WINDOW_RATE_HZ)
        gyro = resample(r.gyro_rad_s, r.rate_hz, WINDOW_RATE_HZ)
        n = min(len(acc), len(gyro))
        a, g, end = stream_windows(acc[:n], gyro[:n])
        probs = np.full((len(end), len(POSTURES)), 0.25, np.float32)
        gated = model.falls.apply(a, g, probs, subjects=[f"hapt{r.subject}.{r.experiment}"] * len(end),
                                  t_end_s=(end / WINDOW_RATE_HZ).tolist())
        fallen = gated[:, POSTURES.index("fall")] > 0.25
        fall_windows += int(fallen.sum())
        alerts += int((fallen & ~np.r_[False, fallen[:-1]]).sum())
        total += len(end)
        hours += n / WINDOW_RATE_HZ / 3600.0
    out["hapt_all_streams"] = {"recordings": len(recs), "hours": round(hours, 2), "windows": total,
                               "fall_windows": fall_windows, "fall_episodes": alerts}
    say(f"HAPT recordings ({len(recs)}, {hours:.2f} h, no falls in them): 'fall' in {fall_windows} of {total} "
        f"windows, {alerts} fall episodes")

    missed = [k for k, goal in GOALS.items() if out[k] < goal]
    if out["still_fall"]:
        missed.append("still_fall")
    if out["hapt_all_streams"]["fall_episodes"]:
        missed.append("hapt_false_falls")
    if falls and found < falls:
        missed.append("sim_falls")
    out["goals"] = GOALS
    out["missed"] = missed
    if args.json:
        print(json.dumps(out))
    else:
        print(f"still at random orientations: stand {100 * out['still_stand']:.2f} % (goal >= 99 %), fall "
              f"{out['still_fall']}; held-out HAPT {100 * out['hapt_accuracy']:.2f} % (goal >= 95 %); "
              f"{'goals met' if not missed else 'missed: ' + ', '.join(missed)}")
    return 1 if (args.strict and missed) else 0
