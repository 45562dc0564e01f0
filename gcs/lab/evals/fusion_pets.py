"""Identity fusion on real video: PETS09-S2L1 through the perception stack, watches from its ground truth.

missions/scenarios/pets09.toml says how. The tracks are `gcs track`'s (detector + tracker, computed
once into the cache, or --tracks FILE); their foot points go to the ground through a homography fitted
to the ground truth's own pixel/metre pairs (the PETS calibration is not shipped; this plays the role
of the paper's ground markers). Watches are synthesised per ground-truth person from the real ground
trajectory: compass heading = direction of travel + noise, linear acceleration by gait, gyro yaw
rate = the smoothed trajectory's turn rate plus arm-swing noise and a gyro bias (its own random
stream, so the other fields do not change with it), each on its own offset and drifting clock; a
fraction of people wear none, and a few watches belong to nobody in view. A track's right answer is the watch of
the ground-truth person it overlaps (IoU >= 0.5, one-to-one per frame), *unknown* for a person without
a watch and for a false track.

Postures (gcs/lab/evals/_pets_postures.py): by default what the station would see — the video side
MoveNet on each track's crops through the station's PostureEngine and video posture model (each
person's labels from a model trained without them, `--video-model`), the watch side the watch
posture model on simulated wrist IMU along each person's trajectory. `--video-postures speed`:
walk/stand from the track's ground speed; `--watch-postures speed`: walk/stand by speed with the
scenario's `posture_error`.
"""
from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tomllib
from pathlib import Path

from gcs.lab.evals import add_count_argument, tag_shares


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="pets09", help="scenario name under missions/scenarios/")
    p.add_argument("--tracks", default=None, help="MOTChallenge tracks of vtest.avi (default: run gcs track once, cached)")
    p.add_argument("--methods", default="sticky,bystander,aerotag,pairwise,paper-posture,paper-trajectory")
    p.add_argument("--seeds", default="9,10,11", help="watch synthesis seeds")
    p.add_argument("--video-postures", choices=("models", "speed"), default="models",
                   help="models: MoveNet + the video posture model on each track's crops, through the "
                        "station's PostureEngine (skeletons cached once); speed: walk/stand by ground speed")
    p.add_argument("--video-model", choices=("held-out", "committed"), default="held-out",
                   help="with --video-postures models: held-out: each person's labels from a video posture "
                        "model trained without them (the committed one for fold 0, two more trained once "
                        "and cached); committed: the station's model for everyone (it trained on 12 of "
                        "the 19 people)")
    p.add_argument("--watch-postures", choices=("models", "speed"), default="models",
                   help="models: the watch posture model on simulated wrist IMU along each trajectory; "
                        "speed: walk/stand by speed with the scenario's posture_error")
    p.add_argument("--compass-offset-deg", type=float, default=None,
                   help="each watch's compass off the direction of travel by U(-x, x) (180: a wrist)")
    add_count_argument(p)


def own_tracks_path(sc: dict) -> Path:
    """Where the station's own tracks of the PETS video are cached: named by the tracker, its live
    settings, the detector's and the tracker's code, so a changed tracker never reads stale tracks."""
    import hashlib
    import json

    from drivers.datasets import cache_dir
    from gcs.perception import LIVE_DETECTOR, TRACKER_DEFAULTS

    h = hashlib.sha256(json.dumps([sc["video"]["tracker"], TRACKER_DEFAULTS, repr(LIVE_DETECTOR)],
                                  sort_keys=True, default=str).encode())
    root = Path(__file__).resolve().parents[3]
    for src in ("fusion/sort.py", "gcs/perception.py"):
        h.update((root / src).read_bytes())
    return cache_dir("pets09") / f"tracks_{sc['video']['tracker']}_{h.hexdigest()[:12]}.txt"


class InputError(Exception):
    """A PETS eval's input is missing or wrong: the message to print and the exit code."""

    def __init__(self, message: str, rc: int):
        super().__init__(message)
        self.rc = rc


def load_scenario(command: str, name: str, compass_offset_deg: float | None) -> dict:
    """The replay scenario `name` under missions/scenarios/, its compass offset overridden when given."""
    from drivers.sim.scenario import SCENARIO_DIR

    path = SCENARIO_DIR / f"{name}.toml"
    try:
        sc = tomllib.loads(path.read_text())
    except (FileNotFoundError, tomllib.TOMLDecodeError) as e:
        raise InputError(f"{command}: {path}: {e}", 2) from None
    if sc.get("kind") != "replay":
        raise InputError(f"{command}: {path} is not a replay scenario (kind = \"replay\")", 2)
    if compass_offset_deg is not None:
        sc["watches"]["compass_offset_deg"] = compass_offset_deg
    return sc


def add_input_arguments(p: argparse.ArgumentParser) -> None:
    """The options `load_inputs` reads."""
    p.add_argument("--scenario", default="pets09")
    p.add_argument("--tracks", default=None,
                   help="MOTChallenge tracks of vtest.avi (default: the cache `gcs eval fusion-pets` fills)")
    p.add_argument("--compass-offset-deg", type=float, default=None,
                   help="each watch's compass off the direction of travel by U(-x, x) (180: a wrist)")


def load_inputs(command: str, args: argparse.Namespace):
    """(scenario, ground truth, tracks, tracks' path) for an eval that fuses already-made tracks:
    `--tracks FILE` or the station's own cached ones, which `gcs eval fusion-pets` makes."""
    from drivers.datasets import BENCHMARKS

    sc = load_scenario(command, args.scenario, args.compass_offset_deg)
    tracks_path = Path(args.tracks) if args.tracks else own_tracks_path(sc)
    if not tracks_path.is_file():
        raise InputError(f"{command}: no tracks at {tracks_path} (run `gcs eval fusion-pets` once, or give --tracks)", 1)
    return sc, _load_mot(BENCHMARKS / sc["video"]["gt"]), load_tracks(command, tracks_path), tracks_path


def load_tracks(command: str, path: Path):
    """A MOTChallenge tracks file as rows, or InputError saying why it is not one."""
    try:
        tracks = _load_mot(path)
    except ValueError as e:
        raise InputError(f"{command}: {path} is not a MOTChallenge file (frame,id,x,y,w,h,...): {e}", 2) from None
    if tracks.shape[1] < 6:
        raise InputError(f"{command}: {path} has {tracks.shape[1]} columns, a MOTChallenge file at least 6", 2)
    return tracks


def _load_mot(path: Path):
    import numpy as np

    rows = np.loadtxt(path, delimiter=",", ndmin=2)
    return rows


def _iou(a, b):
    """IoU of xywh boxes (MOTChallenge rows' columns 3-6)."""
    from fusion.detect import iou_matrix, xywh_to_xyxy

    return iou_matrix(xywh_to_xyxy(a), xywh_to_xyxy(b))


def frame_match(tracks_f, gt_f) -> dict[int, int]:
    """One frame's rows of tracks -> the gt person each follows (IoU >= 0.5, one-to-one)."""
    from scipy.optimize import linear_sum_assignment

    if not len(gt_f) or not len(tracks_f):
        return {}
    iou = _iou(tracks_f[:, 2:6], gt_f[:, 2:6])
    ri, ci = linear_sum_assignment(-iou)
    return {int(r): int(gt_f[c, 1]) for r, c in zip(ri, ci) if iou[r, c] >= 0.5}


def _turn_rate(t, e, n, walk_m_s: float):
    """The walker's turn rate (deg/s, clockwise) along a trajectory: 0 where it stands."""
    import numpy as np
    from scipy.ndimage import gaussian_filter1d

    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    # the annotations jitter by a few centimetres a frame; a body turns smoothly over ~1 s
    es, ns = (gaussian_filter1d(x, 0.5 / dt, mode="nearest") for x in (e, n))
    ve, vn = np.gradient(es, t), np.gradient(ns, t)
    head = np.unwrap(np.arctan2(ve, vn))
    rate = np.degrees(np.gradient(head, t))
    rate[np.hypot(ve, vn) < walk_m_s] = 0.0
    return rate


def _trajectories(sc: dict, gt) -> dict:
    """person -> (t s from frame 1, ground east/north m) of the ground truth's evaluated rows."""
    import numpy as np

    fps = float(sc["video"]["fps"])
    gt = gt[gt[:, 6] != 0]
    out = {}
    for p in sorted({int(i) for i in gt[:, 1]}):
        r = gt[gt[:, 1] == p]
        r = r[np.argsort(r[:, 0])]
        out[p] = ((r[:, 0] - 1) / fps, r[:, 7:9])
    return out


def _true_posture(traj, t_s: float, span_s: float) -> str | None:
    """walk/stand by the ground truth's speed over the `span_s` before t_s, as the posture
    training labels PETS windows (gcs.lab.posture_data); None in between or out of the track."""
    import numpy as np

    from gcs.lab.posture_data import PETS_STAND_M_S, PETS_WALK_M_S

    t, en = traj
    if t_s - span_s < t[0] - 1e-9 or t_s > t[-1] + 1e-9:
        return None
    a = np.array([np.interp(t_s - span_s, t, en[:, k]) for k in (0, 1)])
    b = np.array([np.interp(t_s, t, en[:, k]) for k in (0, 1)])
    v = float(np.hypot(*(b - a))) / span_s
    return "walk" if v > PETS_WALK_M_S else "stand" if v < PETS_STAND_M_S else None


def _print_posture_agreement(sc: dict, gt, events, truth, wpost, *, all_held_out: bool) -> None:
    """Each side's labels against walk/stand from the ground truth's speed, the video side by
    the posture training's folds of people (fold 0 never seen by the committed video model;
    `all_held_out`: every person's labels came from a model that never saw them)."""
    import numpy as np

    from fusion.identity import VideoObs
    from gcs.lab.posture_data import PETS_TEST_FOLD, pets_fold

    trajs = _trajectories(sc, gt)
    ids = np.array(sorted(trajs))
    fold = dict(zip(ids.tolist(), pets_fold(ids, ids).tolist()))

    def line(name, pairs):
        n = len(pairs)
        known = [(lab, tr) for lab, tr in pairs if lab != "unknown"]
        ok = sum(lab == tr for lab, tr in known)
        walk = [lab for lab, tr in known if tr == "walk"]
        stand = [lab for lab, tr in known if tr == "stand"]
        rec = lambda xs, c: f"{100 * sum(x == c for x in xs) / len(xs):5.1f}" if xs else "    -"  # noqa: E731
        print(f"  {name:32s} {n:6d} {100 * (n - len(known)) / max(n, 1):8.1f}% "
              f"{100 * ok / max(len(known), 1):9.1f}%  walk R {rec(walk, 'walk')}  stand R {rec(stand, 'stand')}")

    print("posture labels vs walk/stand by the ground truth's speed (ambiguous speeds left out):")
    print(f"  {'':32s} {'labels':>6s} {'unknown':>9s} {'right':>10s}")
    if any(isinstance(e, VideoObs) for e in events):
        span = 2.6  # the video model's window (40 frames at 15 Hz)
        held, seen = [], []
        for e in events:
            if not isinstance(e, VideoObs) or truth.get((e.t_s, e.track_id)) is None:
                continue
            p = truth[(e.t_s, e.track_id)]
            tr = _true_posture(trajs[p], e.t_s, span)
            if tr is not None:
                (held if fold[p] == PETS_TEST_FOLD else seen).append((e.posture, tr))
        line("video, fold-0 people (held out)", held)
        line("video, folds 1-2 " + ("(held out)" if all_held_out else "(in training)"), seen)
    if wpost:
        pairs = []
        for p, (ts, labs, _) in wpost.items():
            for t, lab in zip(ts, labs):
                tr = _true_posture(trajs[p], float(t), 6.0)
                if tr is not None:
                    pairs.append((lab, tr))
        line("watch (simulated wrist IMU)", pairs)


def build_stream(sc: dict, gt, tracks, seed: int, samples: dict | None = None, *,
                 video_postures: dict | None = None, watch_postures: dict | None = None):
    """Events for run_matcher, truth (t, track) -> gt person or None, person -> watch or None.

    With `samples` (a dict), each watch's samples are also put there as station-time arrays
    (watch id -> {"t", "acc", "yaw", "head"}): what a calibration pairs with the tracks.
    `video_postures` ((frame, track) -> (label, probs), _pets_postures.video_postures) replaces the
    video posture by ground speed; `watch_postures` (person -> emissions,
    _pets_postures.watch_postures) replaces the watch's label by speed with random errors. Either
    way the random draws stay the same, so the other fields do not change with the source.
    """
    import cv2
    import numpy as np
    from fusion.ground import apply_homography
    from fusion.identity import VideoObs, WatchObs
    from fusion.types import POSTURES
    from gcs.lab.evals import _pets_postures as pets_postures

    fps = float(sc["video"]["fps"])
    ws, vp = sc["watches"], sc["video_posture"]
    rng = np.random.default_rng(seed)
    rng_yaw = np.random.default_rng([seed, 1])
    gt = gt[gt[:, 6] != 0]
    foot = np.stack([gt[:, 2] + gt[:, 4] / 2, gt[:, 3] + gt[:, 5]], axis=1)
    h, _ = cv2.findHomography(foot, gt[:, 7:9], cv2.RANSAC, 0.5)
    # --- watches from the ground-truth trajectories
    people = sorted({int(i) for i in gt[:, 1]})
    wearers = [p for p in people if rng.random() < ws["wear_fraction"]]
    person_watch = {p: None for p in people}
    events: list[tuple[float, int, object]] = []

    def synth(watch_id: str, person: int, traj_t, traj_en, t_shift: float):
        emitted = watch_postures.get(person) if watch_postures is not None else None
        off = rng.uniform(-ws["clock_offset_s"], ws["clock_offset_s"])
        drift = rng.uniform(-ws["drift_ppm"], ws["drift_ppm"]) * 1e-6
        t_grid = np.arange(traj_t[0], traj_t[-1], 1.0 / ws["rate_hz"]) + rng.uniform(0, 1.0 / ws["rate_hz"])
        e = np.interp(t_grid, traj_t, traj_en[:, 0])
        n = np.interp(t_grid, traj_t, traj_en[:, 1])
        turn = np.interp(t_grid, traj_t, _turn_rate(traj_t, traj_en[:, 0], traj_en[:, 1], vp["walk_m_s"]))
        bias = rng_yaw.uniform(-1, 1) * ws.get("yaw_bias_deg_s", 0.0)
        # a wrist watch's axis points anywhere: its compass is the direction of travel plus a constant
        compass_off = rng_yaw.uniform(-1, 1) * ws.get("compass_offset_deg", 0.0)
        keep = samples.setdefault(watch_id, {"t": [], "acc": [], "yaw": [], "head": []}) if samples is not None else None
        heading = 0.0
        for k, t in enumerate(t_grid):
            j = max(0, k - int(ws["rate_hz"]))
            de, dn = e[k] - e[j], n[k] - n[j]
            dt = max(t - t_grid[j], 1e-6)
            speed = math.hypot(de, dn) / dt
            walking = speed > vp["walk_m_s"]
            if walking:
                heading = math.degrees(math.atan2(de, dn))
            label = "walk" if walking else "stand"
            if rng.random() < ws["posture_error"]:
                label = POSTURES[(POSTURES.index(label) + int(rng.integers(1, 4))) % 4]
            probs: tuple = ()
            if watch_postures is not None:
                label, probs = pets_postures.at(*emitted, t) if emitted else ("unknown", ())
            acc = abs(rng.normal(1.5, 0.4)) if walking else abs(rng.normal(0.15, 0.1))
            hd = (heading + rng.normal(0, ws["heading_noise_deg"]) + compass_off) % 360
            t_station = t + t_shift
            yaw = float(turn[k] + bias + rng_yaw.normal(0, ws.get("yaw_noise_deg_s", 0.0) if walking
                                                        else ws.get("yaw_still_noise_deg_s", 0.0)))
            events.append((t_station, 0, WatchObs(round(t_station * (1 + drift) + off, 4), watch_id, label,
                                                  probs, acc_lin_m_s2=float(acc), heading_deg=float(hd),
                                                  yaw_rate_deg_s=yaw)))
            if keep is not None:
                keep["t"].append(t_station)
                keep["acc"].append(float(acc))
                keep["yaw"].append(yaw)
                keep["head"].append(float(hd))

    trajs = _trajectories(sc, gt)
    for k, p in enumerate(wearers):
        person_watch[p] = f"w{k:02d}"
        synth(f"w{k:02d}", p, *trajs[p], 0.0)
    others = [p for p in people if len(trajs[p][0]) > 20]
    for k in range(int(ws["absent"])):  # someone's real walk, replayed at another time: nobody in view
        p = others[int(rng.integers(len(others)))]
        t, en = trajs[p]
        synth(f"x{k:02d}", p, t, en + rng.uniform(-30, 30, 2), float(rng.uniform(-40, 40)))
    # --- video: tracks, their ground positions and speed postures, and the person each follows
    truth: dict[tuple[float, str], int | None] = {}
    hist: dict[str, list[tuple[float, float, float]]] = {}
    for f in np.unique(tracks[:, 0]).astype(int):
        tr = tracks[tracks[:, 0] == f]
        g = gt[gt[:, 0] == f]
        match = frame_match(tr, g)
        t = round((f - 1) / fps, 4)
        feet = np.stack([tr[:, 2] + tr[:, 4] / 2, tr[:, 3] + tr[:, 5]], axis=1)
        en = apply_homography(h, feet)
        for i, row in enumerate(tr):
            tid = f"v{int(row[1])}"
            hh = hist.setdefault(tid, [])
            hh.append((t, float(en[i, 0]), float(en[i, 1])))
            old = [x for x in hh if x[0] >= t - vp["span_s"] - 1e-9]
            speed = (math.hypot(old[-1][1] - old[0][1], old[-1][2] - old[0][2]) / (old[-1][0] - old[0][0])
                     if len(old) > 1 and old[-1][0] > old[0][0] else 0.0)
            posture, probs = ("walk" if speed > vp["walk_m_s"] else "stand"), ()
            if video_postures is not None:
                posture, probs = video_postures.get((int(f), tid), ("unknown", ()))
            o = VideoObs(t, tid, posture, probs, en_m=(float(en[i, 0]), float(en[i, 1])) if np.isfinite(en[i]).all() else None)
            events.append((t, 1, o))
            truth[(t, tid)] = match.get(i)
    events.sort(key=lambda x: (x[0], x[1]))
    return [e[2] for e in events], truth, person_watch


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from gcs.lab.evals import unknown_method
    from fusion.identity_sim import run_matcher
    from drivers.datasets import BENCHMARKS, DataError, vtest_avi

    try:
        sc = load_scenario("gcs eval fusion-pets", args.scenario, args.compass_offset_deg)
    except InputError as e:
        print(e)
        return e.rc
    methods = [m for m in args.methods.split(",") if m]
    if unknown_method("gcs eval fusion-pets", methods):
        return 2
    gt = _load_mot(BENCHMARKS / sc["video"]["gt"])
    tracks_path = Path(args.tracks) if args.tracks else own_tracks_path(sc)
    if not tracks_path.is_file() or tracks_path.stat().st_size == 0:
        try:
            video = vtest_avi()
        except DataError as e:
            print(f"gcs eval fusion-pets: {e}")
            return 1
        print(f"running the perception stack on {video} (once; cached in {tracks_path}) ...", flush=True)
        r = subprocess.run([sys.executable, "-m", "gcs.cli", "track", str(video), "-o", str(tracks_path),
                            "--tracker", sc["video"]["tracker"], "--pose", "none"])
        if r.returncode != 0:
            print("gcs eval fusion-pets: gcs track failed")
            return 1
    try:
        tracks = load_tracks("gcs eval fusion-pets", tracks_path)
    except InputError as e:
        print(e)
        return e.rc
    print(f"PETS09-S2L1: {len(np.unique(gt[:, 1]))} people in the ground truth, "
          f"{len(np.unique(tracks[:, 1]))} track ids from {tracks_path.name}")
    vpost = None
    if args.video_postures == "models":
        from gcs.lab.evals import _pets_postures as pets_postures

        try:
            kp, info = pets_postures.track_keypoints(vtest_avi(), tracks)
        except DataError as e:
            print(f"gcs eval fusion-pets: {e}")
            return 1
        if not info["cached"]:
            print(f"  pose: {info['crops']} crops, {info['cpu_ms_per_crop']:.1f} CPU-ms per crop (one thread), "
                  f"{info['wall_s']:.0f} s with decoding")
        if args.video_model == "committed":
            vpost = pets_postures.video_postures(tracks, kp, float(sc["video"]["fps"]))
        else:
            models = pets_postures.held_out_video_models()
            vpost = pets_postures.held_out_video_postures(tracks, kp, float(sc["video"]["fps"]), gt, models)
    print(f"postures: video {args.video_postures}"
          + (f" ({args.video_model} video model)" if args.video_postures == "models" else "")
          + f", watch {args.watch_postures}; tags counted: {args.count}"
          + (" (a tentative tag is no watch)" if args.count == "tagged" else " (tentative ones as the watch they name)"))
    header = ["% of video observations right (in brackets: % of the watchless people's observations "
              "given a watch)", f"{'seed':>4s} {'watches':>7s} " + " ".join(f"{m:>17s}" for m in methods)]
    seeds = [int(s) for s in args.seeds.split(",")]
    for seed in seeds:
        wpost = None
        if args.watch_postures == "models":
            from gcs.lab.evals import _pets_postures as pets_postures

            wpost = pets_postures.watch_postures(_trajectories(sc, gt), walk_m_s=sc["video_posture"]["walk_m_s"],
                                                 seed=seed)
        events, truth, person_watch = build_stream(sc, gt, tracks, seed, video_postures=vpost,
                                                   watch_postures=wpost)
        if seed == seeds[0]:
            if vpost is not None or wpost is not None:
                _print_posture_agreement(sc, gt, events if vpost is not None else [], truth, wpost,
                                         all_held_out=args.video_model == "held-out")
            print("\n".join(header))
        cells = []
        for m in methods:
            tags = run_matcher(m, events, tagged_only=args.count == "tagged")
            # and people in view who wear no watch: the share of their observations given one anyway
            right, given = tag_shares(tags, lambda t, tr: truth[(t, tr)], person_watch)
            cells.append(f"{100 * right:8.2f}% ({100 * given:4.1f})")
        print(f"{seed:4d} {sum(w is not None for w in person_watch.values()):7d} " + " ".join(cells), flush=True)
    return 0
