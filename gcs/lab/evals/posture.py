"""Posture evaluation: the paper's Tables II and III on our data, the committed models' per-class
precision/recall and confusion matrices, and the watch model's domain gap (sim <-> real HAPT).

Video (simulated skeletons from drone views; test people and views never seen in training):
  Table II   accuracy of PCA + MLP (3 x 100) for N = 20..70 frames x PCA 20..50
  Table III  kNN (k=5), SVM linear, SVM RBF, MLP (3 x 100), random forest (depth 30, 100 trees)
             at N = 40, PCA 50
  model      the committed posture_video.onnx on the test split, and by camera angle
  real       the same model on real MoveNet keypoints of PETS09-S2L1 (walk / stand from the
             ground truth's ground-plane speeds), on the people of the fold it never trained on
  real-cv    every PETS09 person held out once (one training per fold of people)
  demo       real MoveNet keypoints of the simulator's rendered people from the live demo's
             camera (5 m up, 30° down): accuracy and the label mix the station would emit
Watch:
  model      the committed posture_watch.onnx on HAPT subjects held out (stand, walk, fall = lie)
             and on simulated people held out (all four); what it says on HAPT's transitions
  gap        a model trained on simulated IMU only, tested on HAPT, and one trained on HAPT only,
             tested on the simulator (short trainings, same architecture)
Results go to fusion/models/posture_eval.json and are printed as tables.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import fusion.models
from fusion.types import POSTURES

FRAMES = (20, 30, 40, 50, 60, 70)
PCA_DIMS = (20, 25, 30, 35, 40, 45, 50)
DEFAULT_OUT = Path(fusion.models.__file__).resolve().parent / "posture_eval.json"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--only", nargs="*", choices=("table2", "table3", "video", "real", "real-cv", "demo", "watch", "gap"),
                   default=None, help="parts to run (default: all)")
    p.add_argument("--people", type=int, default=12, help="simulated training people for Tables II/III")
    p.add_argument("--test-people", type=int, default=8, help="simulated test people for Tables II/III")
    p.add_argument("--cv-people", type=int, default=48, help="simulated training people per real-cv fold")
    p.add_argument("--cv-epochs", type=int, default=30, help="epochs per real-cv fold")
    p.add_argument("--gap-epochs", type=int, default=5, help="epochs of the two domain-gap trainings")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--quick", action="store_true", help="fewer cells and people (a smoke run)")
    p.add_argument("--video-model", type=Path, default=None, help="video ONNX model (default: the committed one)")
    p.add_argument("-o", "--output", type=Path, default=DEFAULT_OUT, help="results JSON")


def _mlp(seed: int):
    from sklearn.neural_network import MLPClassifier

    return MLPClassifier(hidden_layer_sizes=(100, 100, 100), max_iter=200, early_stopping=True,
                         random_state=seed)


def _classifiers(seed: int) -> dict:
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.svm import SVC

    return {"kNN (k=5)": KNeighborsClassifier(n_neighbors=5),
            "SVM linear": SVC(kernel="linear"),
            "SVM RBF": SVC(kernel="rbf"),
            "MLP (3 x 100)": _mlp(seed),
            "Random forest (depth 30, 100 trees)": RandomForestClassifier(n_estimators=100, max_depth=30,
                                                                         random_state=seed, n_jobs=1)}


def _pca_fit(f_tr: np.ndarray, f_te: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    from sklearn.decomposition import PCA
    from sklearn.preprocessing import StandardScaler

    pca = PCA(n_components=k, svd_solver="randomized", random_state=seed).fit(f_tr)
    sc = StandardScaler().fit(pca.transform(f_tr))
    return sc.transform(pca.transform(f_tr)), sc.transform(pca.transform(f_te))


def table2(args, progress) -> dict:
    from fusion.video_posture import window_features
    from gcs.lab.posture_data import video_splits

    frames = (20, 40, 60) if args.quick else FRAMES
    dims = (20, 50) if args.quick else PCA_DIMS
    people = 4 if args.quick else args.people
    rows = {}
    for N in frames:
        tr, _, te = video_splits(seed=args.seed, n_frames=N, train_people=people, views=1,
                                 test_people=max(2, args.test_people // (2 if args.quick else 1)))
        f_tr, _ = window_features(tr.x)
        f_te, _ = window_features(te.x)
        row = rows[str(N)] = {}
        for k in dims:
            z_tr, z_te = _pca_fit(f_tr, f_te, k, args.seed)
            clf = _mlp(args.seed).fit(z_tr, tr.y)
            row[str(k)] = round(100 * float((clf.predict(z_te) == te.y).mean()), 2)
            progress(f"Table II N={N} PCA={k}: {row[str(k)]:.2f} %")
        row["windows"] = {"train": len(tr), "test": len(te)}
    return {"frames": list(frames), "pca": list(dims), "accuracy_pct": rows}


def table3(args, progress) -> dict:
    from fusion.video_posture import window_features
    from gcs.lab.posture_data import video_splits
    from gcs.lab.training._common import metrics

    people = 4 if args.quick else args.people
    tr, _, te = video_splits(seed=args.seed, n_frames=40, train_people=people, views=1,
                             test_people=max(2, args.test_people // (2 if args.quick else 1)))
    f_tr, _ = window_features(tr.x)
    f_te, _ = window_features(te.x)
    z_tr, z_te = _pca_fit(f_tr, f_te, 50, args.seed)
    out = {}
    for name, clf in _classifiers(args.seed).items():
        t0 = time.perf_counter()
        clf.fit(z_tr, tr.y)
        pred = clf.predict(z_te)
        m = metrics(te.y, pred)
        out[name] = {"accuracy_pct": round(100 * m["accuracy"], 2), "fit_s": round(time.perf_counter() - t0, 1),
                     "per_class": m["per_class"]}
        progress(f"Table III {name}: {out[name]['accuracy_pct']:.2f} %")
    out["windows"] = {"train": len(tr), "test": len(te)}
    return out


def video_model(args, progress) -> dict:
    from fusion.video_posture import DEFAULT_MODEL, VideoPostureModel
    from gcs.lab.posture_data import video_splits
    from gcs.lab.training._common import metrics

    m = VideoPostureModel(args.video_model or DEFAULT_MODEL, threads=args.threads)
    out = {"model": m.model.metadata}
    _, _, te = video_splits(seed=args.seed, n_frames=m.n_frames, rate_hz=m.rate_hz, train_people=1, views=1,
                            test_people=4 if args.quick else 12)
    p, usable = m.predict_proba(te.x)
    out["heldout_sim"] = metrics(te.y, p.argmax(1))
    labels, _ = m.classify(te.x)
    out["heldout_sim"]["unknown_fraction"] = round(float(np.mean([x == "unknown" for x in labels])), 4)
    progress(f"video model on held-out simulated people and views: {100 * out['heldout_sim']['accuracy']:.2f} %")
    bands = {"low: 20-35 deg, 3-8 m": {"pitch_range": (20, 35), "altitude_range": (3, 8)},
             **{f"{lo}-{hi} deg": {"pitch_range": (lo, hi)} for lo, hi in ((30, 50), (50, 70), (70, 90))}}
    for name, kw in bands.items():
        _, _, te_b = video_splits(seed=args.seed, n_frames=m.n_frames, rate_hz=m.rate_hz, train_people=1, views=1,
                                  test_people=2 if args.quick else 6, low_views=0.0, **kw)
        pb, _ = m.predict_proba(te_b.x)
        acc = float((pb.argmax(1) == te_b.y).mean())
        out.setdefault("by_camera_angle", {})[name] = round(acc, 4)
        progress(f"  camera {name}: {100 * acc:.2f} %")
    return out


def watch_model(args, progress) -> dict:
    from fusion.watch_posture import WatchPostureModel
    from gcs.lab.posture_data import DataUnavailable, hapt_other, hapt_watch_windows, watch_splits
    from gcs.lab.training._common import metrics

    m = WatchPostureModel(threads=args.threads)
    _, _, te = watch_splits("both", seed=args.seed, tiny=args.quick)
    out = {}
    for part in te.parts():
        p = m.predict_proba(part.x[..., :3], part.x[..., 3:])
        out[f"heldout_{part.name}"] = metrics(part.y, p.argmax(1))
        progress(f"watch model on held-out {part.name}: {100 * out[f'heldout_{part.name}']['accuracy']:.2f} %")
    try:
        other = hapt_other(hapt_watch_windows())
        labels, _ = m.classify(other.x[..., :3], other.x[..., 3:])
        out["hapt_transitions"] = {"windows": len(other),
                                   "said": {c: labels.count(c) for c in POSTURES + ("unknown",)}}
    except DataUnavailable:
        pass
    return out


def domain_gap(args, progress) -> dict:
    from gcs.lab.posture_data import watch_splits
    from gcs.lab.training._common import metrics, limit_threads
    from gcs.lab.training.watch import fit, predict

    limit_threads(args.threads)
    out = {}
    for train_on in ("sim", "hapt"):
        tr, va, te = watch_splits(train_on, seed=args.seed, tiny=args.quick)
        model, curves = fit(tr, va, epochs=2 if args.quick else args.gap_epochs, lr=1e-3, batch=64,
                            seed=args.seed, quiet=True)
        res = {}
        for part in te.parts():
            res[part.name] = metrics(part.y, predict(model, part.x).argmax(1))
            progress(f"watch trained on {train_on}, tested on {part.name}: {100 * res[part.name]['accuracy']:.2f} %")
        out[f"train_{train_on}"] = {"test": res, "train_windows": len(tr), "val_acc": curves.val_acc}
    return out


def real_keypoints(args, progress) -> dict:
    """The video model on real MoveNet keypoints of real people (PETS09-S2L1, ground-truth boxes):
    windows labelled walk (ground speed > 0.6 m/s) or stand (< 0.2 m/s) from the ground truth's
    ground-plane positions; in between is left out. No jumps or falls happen in PETS. The figure is
    on the people of the held-out fold (gcs.lab.posture_data.PETS_TEST_FOLD; the committed model trains on
    the others' keypoints); "all_people" includes the training people and is not a held-out figure."""
    from fusion.video_posture import DEFAULT_MODEL, VideoPostureModel
    from gcs.lab.posture_data import PETS_FOLDS, PETS_TEST_FOLD, pets_video_windows
    from gcs.lab.training._common import metrics

    m = VideoPostureModel(args.video_model or DEFAULT_MODEL, threads=args.threads)
    out: dict = {"source": "PETS09-S2L1 (vtest.avi) ground-truth boxes, MoveNet Lightning, 7 fps -> 15 Hz",
                 "heldout_fold": PETS_TEST_FOLD}
    for name, folds in (("heldout_people", [PETS_TEST_FOLD]), ("all_people", list(range(PETS_FOLDS)))):
        w = pets_video_windows(folds=folds, n_frames=m.n_frames, rate_hz=m.rate_hz, threads=args.threads)
        p, _ = m.predict_proba(w.x)
        r = out[name] = metrics(w.y, p.argmax(1))
        said, _ = m.classify(w.x)
        r["unknown_fraction"] = round(float(np.mean([x == "unknown" for x in said])), 4)
        r["people"] = sorted(set(w.group.tolist()))
        r["balanced_accuracy"] = round(float(np.mean([v["recall"] for v in r["per_class"].values()
                                                      if v["recall"] is not None])), 4)
        progress(f"video model on real PETS09 keypoints, {name}: {100 * r['accuracy']:.2f} % "
                 f"({r['n']} windows of {len(r['people'])} people; mean class recall "
                 f"{100 * r['balanced_accuracy']:.2f} %; unknown {100 * r['unknown_fraction']:.1f} %)")
    return out


def real_cross_validation(args, progress) -> dict:
    """Every PETS09 person held out once: for each fold, a video model trained as `gcs train video`
    does (simulated people + the other folds' real keypoints) and tested on that fold's people; the
    pooled figure covers all 19 people, none of them seen by the model that classified them."""
    import tempfile

    from gcs.lab.posture_data import PETS_FOLDS, video_splits
    from gcs.lab.training._common import limit_threads, metrics
    from gcs.lab.training._common import export_onnx
    from gcs.lab.training.video import evaluate, fit

    limit_threads(args.threads)
    people, epochs = (4, 3) if args.quick else (args.cv_people, args.cv_epochs)
    out: dict = {"people": people, "epochs": epochs, "folds": {}}
    ys, ps = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for fold in range(PETS_FOLDS):
            tr, va, te = video_splits(seed=args.seed, train_people=people, real_test_fold=fold)
            model, _, k, example = fit(tr, va, pca=50, epochs=epochs, lr=1e-3, batch=128, seed=args.seed,
                                       quiet=True)
            path = Path(tmp) / f"fold{fold}.onnx"
            export_onnx(model, example, path, input_name="features",
                        metadata={"frames": "40", "rate_hz": "15", "min_score": "0.2", "pca": str(k)})
            res = evaluate(path, te, threads=args.threads)
            out["folds"][str(fold)] = {"pets": res["pets"], "sim": res["sim"]["accuracy"]}
            cm = np.array(res["pets"]["confusion"]["rows_truth"])
            for t in range(len(POSTURES)):
                for q in range(len(POSTURES)):
                    ys += [t] * int(cm[t, q])
                    ps += [q] * int(cm[t, q])
            progress(f"PETS09 fold {fold} held out: {100 * res['pets']['accuracy']:.2f} % on {res['pets']['n']} "
                     f"windows (held-out sim {100 * res['sim']['accuracy']:.2f} %)")
    out["pooled"] = metrics(np.array(ys), np.array(ps))
    out["pooled"]["balanced_accuracy"] = round(float(np.mean(
        [v["recall"] for v in out["pooled"]["per_class"].values() if v["recall"] is not None])), 4)
    progress(f"PETS09, every person held out once: {100 * out['pooled']['accuracy']:.2f} % on "
             f"{out['pooled']['n']} windows (mean class recall {100 * out['pooled']['balanced_accuracy']:.2f} %)")
    return out


RENDER_FPS = 10.0


def rendered_keypoints(scenario: str, threads: int, *, start_s: float = 1.0, seconds: float = 150.0,
                       fps: float = RENDER_FPS, cache: bool = True) -> dict:
    """MoveNet Lightning keypoints of the simulator's *rendered* people (the CNN the live demo runs,
    on the truth boxes of people at least half visible and not cut by the border), seen from the
    scenario's own drone camera, with each person's true posture per frame; cached (`cache`)."""
    from drivers.datasets import cache_dir

    path = cache_dir("posture") / f"render_{scenario}_{start_s:g}+{seconds:g}s_{fps:g}fps_movenet_lightning.npz"
    if cache and path.is_file():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World
    from fusion.pose import PoseEstimator

    world = World(load_scenario(scenario))
    pose = PoseEstimator("lightning", threads=threads)
    frames, ids, postures, kps, pitch, alt = [], [], [], [], [], []
    for i, t in enumerate(np.arange(start_s, start_s + seconds, 1.0 / fps)):
        img, truth = world.render(t_s=float(t))
        state = {s.person_id: s for s in world.states(float(t))}
        people = [p for p in truth.people if not p.truncated and p.visible_fraction >= 0.5]
        if not people:
            continue
        for p, k in zip(people, pose.estimate(img, [p.box_xyxy for p in people])):
            frames.append(i)
            ids.append(p.person_id)
            postures.append(state[p.person_id].posture)
            kps.append(k)
            pitch.append(truth.camera.pitch_deg)
            alt.append(truth.camera.up_m)
    out = {"frame": np.array(frames, np.int32), "id": np.array(ids), "posture": np.array(postures),
           "keypoints": np.array(kps, np.float32).reshape(-1, 17, 3), "pitch_deg": np.array(pitch),
           "up_m": np.array(alt), "fps": np.array(fps), "start_s": np.array(start_s)}
    if cache:
        np.savez_compressed(path, **out)
    return out


def rendered_windows(d: dict, n_frames: int, rate_hz: float, *, hop_s: float = 0.5):
    """Each rendered person's windows (one every `hop_s`, as the station emits): keypoints resampled
    to the model's rate, the label of pure windows (>= 90 % of frames one posture; -1 otherwise) and
    the frame index each window ends on."""
    from fusion.video_posture import resample_frames
    from gcs.lab.posture_data import window_labels

    fps = float(d["fps"])
    n_in = int(np.ceil((n_frames - 1) / rate_hz * fps)) + 1
    hop = max(1, int(round(hop_s * fps)))
    wins, labels, ends = [], [], []
    for pid in np.unique(d["id"]):
        rows = np.flatnonzero(d["id"] == pid)
        rows = rows[np.argsort(d["frame"][rows])]
        fr = d["frame"][rows]
        idx = np.array([POSTURES.index(p) if p in POSTURES else -1 for p in d["posture"][rows]])
        starts = np.array([s for s in range(0, len(rows) - n_in + 1, hop) if fr[s + n_in - 1] - fr[s] == n_in - 1],
                          int)
        if not len(starts):
            continue
        labels.append(window_labels(idx, starts, n_in))
        wins.append(np.stack([d["keypoints"][rows[s:s + n_in]] for s in starts]))
        ends.append(fr[starts + n_in - 1])
    if not wins:
        return np.zeros((0, n_frames, 17, 3), np.float32), np.zeros(0, int), np.zeros(0, int)
    return (resample_frames(np.concatenate(wins), fps, rate_hz, n_frames), np.concatenate(labels),
            np.concatenate(ends))


def rendered_cameras(scenario: str, d: dict, ends: np.ndarray) -> list:
    """The scenario camera's pose at each window's last frame (what the station's frames carry)."""
    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World

    world = World(load_scenario(scenario))
    start = float(d["start_s"]) if "start_s" in d else 1.0
    return [world.camera_pose(start + float(e) / float(d["fps"])) for e in ends]


def demo_view(args, progress) -> dict:
    """The video model on the real pose CNN's keypoints of the simulator's rendered people, seen from
    the live demo's camera (5 m up, 30° down): the label mix the station would emit (every 0.5 s,
    all windows) against the truth's mix, and the accuracy on pure windows."""
    from fusion.video_posture import DEFAULT_MODEL, VideoPostureModel
    from gcs.lab.training._common import metrics

    m = VideoPostureModel(args.video_model or DEFAULT_MODEL, threads=args.threads)
    d = rendered_keypoints("demo", args.threads, seconds=150.0)  # ~3 CPU-min once, then cached
    kp, y, ends = rendered_windows(d, m.n_frames, m.rate_hz)
    said_image, p = m.classify(kp)
    said = m.classify(kp, cameras=rendered_cameras("demo", d, ends))[0]
    out = metrics(y[y >= 0], p[y >= 0].argmax(1))
    out["label_mix"] = {c: round(said.count(c) / max(1, len(said)), 4) for c in POSTURES + ("unknown",)}
    out["label_mix_without_camera_check"] = {c: round(said_image.count(c) / max(1, len(said_image)), 4)
                                             for c in POSTURES + ("unknown",)}
    pure = [(POSTURES[t], s) for t, s in zip(y, said) if t >= 0]
    out["said_with_camera_check"] = {c: {s: sum(1 for t, x in pure if t == c and x == s)
                                         for s in POSTURES + ("unknown",)} for c in POSTURES}
    out["truth_mix"] = {c: round(float(np.mean(y == i)), 4) for i, c in enumerate(POSTURES)}
    out["truth_mix"]["mixed"] = round(float(np.mean(y < 0)), 4)
    out["windows_all"] = len(y)
    for step in (2, 4):  # the live station's perception often runs at a few frames per second only
        keep = d["frame"] % step == 0
        ds = {k: (v[keep] if v.ndim and len(v) == len(keep) else v) for k, v in d.items()}
        ds["frame"], ds["fps"] = ds["frame"] // step, np.array(float(d["fps"]) / step)
        kp_s, y_s, _ = rendered_windows(ds, m.n_frames, m.rate_hz)
        said_s, p_s = m.classify(kp_s)
        out.setdefault("by_camera_fps", {})[f"{float(ds['fps']):g}"] = {
            "accuracy": round(float(np.mean(p_s[y_s >= 0].argmax(1) == y_s[y_s >= 0])), 4),
            "fall_said": round(said_s.count("fall") / max(1, len(said_s)), 4)}
    out["source"] = ("gcs demo scenario rendered (drone 5 m up, camera 30 deg down), MoveNet Lightning on "
                     f"truth boxes at {float(d['fps']):g} fps -> {m.rate_hz:g} Hz")
    progress(f"video model on rendered demo views (real MoveNet): {100 * out['accuracy']:.2f} % on "
             f"{out['n']} pure windows; says {out['label_mix']} (truth {out['truth_mix']}); "
             f"at lower camera rates: {out['by_camera_fps']}")
    return out


PARTS = {"table2": table2, "table3": table3, "video": video_model, "real": real_keypoints, "real-cv": real_cross_validation,
         "demo": demo_view,
         "watch": watch_model, "gap": domain_gap}


def _print_tables(res: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    if "table2" in res:
        t2 = res["table2"]
        t = Table(title="Table II — accuracy (%) by frames N x PCA dimension (held-out people and views)")
        t.add_column("N \\ PCA")
        for k in t2["pca"]:
            t.add_column(str(k), justify="right")
        for N in t2["frames"]:
            row = t2["accuracy_pct"][str(N)]
            t.add_row(str(N), *[f"{row[str(k)]:.2f}" for k in t2["pca"]])
        con.print(t)
    if "table3" in res:
        t = Table(title="Table III — classifiers at N = 40, PCA 50")
        t.add_column("method"), t.add_column("accuracy %", justify="right")
        for name, r in res["table3"].items():
            if name != "windows":
                t.add_row(name, f"{r['accuracy_pct']:.2f}")
        con.print(t)
    for side in ("video", "real", "real-cv", "demo", "watch"):
        items = res.get(side, {})
        if "confusion" in items:
            items = {{"real": "pets09", "demo": "rendered demo views"}.get(side, side): items}
        elif side == "real-cv":
            items = {"pooled over folds": items.get("pooled", {})}
        for name, m in items.items():
            if not isinstance(m, dict) or "confusion" not in m:
                continue
            t = Table(title=f"{side} model, {name}: accuracy {100 * m['accuracy']:.2f} % on {m['n']} windows")
            t.add_column("truth \\ said")
            for c in POSTURES:
                t.add_column(c, justify="right")
            t.add_column("precision", justify="right"), t.add_column("recall", justify="right")
            for c, row in zip(POSTURES, m["confusion"]["rows_truth"]):
                pc = m["per_class"].get(c)
                if not pc or not pc["support"]:
                    continue
                t.add_row(c, *map(str, row), f"{pc['precision']:.3f}", f"{pc['recall']:.3f}")
            con.print(t)


def run(args: argparse.Namespace) -> int:
    from gcs.lab.posture_data import DataUnavailable

    parts = args.only or list(PARTS)
    res: dict = {}
    if args.output.is_file():
        try:
            res = json.loads(args.output.read_text())
        except json.JSONDecodeError:
            res = {}
    t0 = time.perf_counter()
    for name in parts:
        try:
            res[name] = PARTS[name](args, lambda s: print(s, flush=True))
        except (DataUnavailable, FileNotFoundError) as e:
            print(f"gcs eval posture: {name} skipped: {e}", file=sys.stderr)
    res["meta"] = {"seed": args.seed, "quick": args.quick, "seconds": round(time.perf_counter() - t0, 1),
                   "people": args.people, "test_people": args.test_people}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(res, indent=1, default=str) + "\n")
    _print_tables(res)
    print(f"results -> {args.output}")
    return 0
