"""Train the video posture model: skeleton-window features (eq. (1)) -> PCA -> MLP 3 x 100, to ONNX.

Data: the simulator's human motion model (drivers/sim/human.py) seen from random drone views
(altitude 6-35 m at 30-90° depression, and a third of them low: 3-8 m at 20-35°; image position,
slow hover drift) with MoveNet-like keypoint noise and misses, mixed with real MoveNet keypoints of
the PETS09-S2L1 people outside the held-out fold (walk / stand). People and views of the test split
are never seen in training. Seeded; writes the ONNX model, its training config, evaluation results
and learning curves next to it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from fusion.types import POSTURES
from gcs.lab.posture_data import LOW_VIEW_FRACTION, PETS_FOLDS, PETS_TEST_FOLD
from gcs.lab.training import _common as C

HIDDEN = (100, 100, 100)
VIDEO_RATE_HZ = 15.0


def build_model(mean: np.ndarray, components: np.ndarray, scale: np.ndarray):
    """PCA (fixed, from training features) + MLP; forward gives probabilities (logits on request)."""
    import torch

    class VideoNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32))
            self.register_buffer("components", torch.tensor(components.T, dtype=torch.float32))
            self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32))
            layers, width = [], components.shape[0]
            for h in HIDDEN:
                layers += [torch.nn.Linear(width, h), torch.nn.ReLU()]
                width = h
            layers.append(torch.nn.Linear(width, len(POSTURES)))
            self.mlp = torch.nn.Sequential(*layers)

        def forward(self, x, logits: bool = False):
            z = ((x - self.mean) @ self.components) / self.scale
            out = self.mlp(z)
            return out if logits else torch.softmax(out, dim=1)

    return VideoNet()


def fit_pca(x: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, the top-k principal axes (k, F) and the std of each projection."""
    from sklearn.decomposition import PCA

    pca = PCA(n_components=k, svd_solver="randomized", random_state=seed).fit(x)
    scale = np.sqrt(pca.explained_variance_) + 1e-6
    return pca.mean_.astype(np.float32), pca.components_.astype(np.float32), scale.astype(np.float32)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=40, help="window length N in frames (paper: 40)")
    p.add_argument("--pca", type=int, default=50, help="PCA dimension (paper: 50)")
    p.add_argument("--rate-hz", type=float, default=VIDEO_RATE_HZ, help="skeleton frame rate of the windows")
    p.add_argument("--people", type=int, default=48, help="simulated people for training")
    p.add_argument("--views", type=int, default=2, help="random drone views per training window")
    p.add_argument("--low-views", type=float, default=LOW_VIEW_FRACTION,
                   help="fraction of simulated views that are low and shallow (3-8 m, 20-35° down)")
    p.add_argument("--real-fold", type=int, default=PETS_TEST_FOLD,
                   help="PETS09 people fold held out for testing; the other folds' real keypoints train")
    p.add_argument("--no-real", action="store_true", help="simulated data only (the default with --tiny)")
    C.add_loop_arguments(p, epochs=30, lr=1e-3, batch=128, stem="posture_video")


def fit(tr, va, *, pca: int, epochs: int, lr: float, batch: int, seed: int, quiet: bool = False):
    """PCA fitted on the training features, then the MLP trained on them: (model, curves, k)."""
    from fusion.video_posture import window_features

    C.seed_everything(seed)
    f_tr, _ = window_features(tr.x)
    f_va, _ = window_features(va.x)
    k = min(pca, f_tr.shape[0] - 1, f_tr.shape[1])
    model = build_model(*fit_pca(f_tr, k, seed))
    curves = C.train_loop(model, f_tr, tr.y, f_va, va.y, epochs=epochs, lr=lr, batch=batch, seed=seed,
                          desc="train video", quiet=quiet, weight_decay=1e-5)
    return model, curves, k, f_tr[:2]


def evaluate(path: Path, te, *, threads: int) -> dict:
    """Metrics of the ONNX model at `path` on each part of split `te`."""
    from fusion.video_posture import VideoPostureModel

    m = VideoPostureModel(path, threads=threads)
    results = {}
    for split in te.parts():
        p, usable = m.predict_proba(split.x)
        results[split.name] = C.metrics(split.y, p.argmax(1))
        results[split.name]["unusable_fraction"] = round(float(1 - usable.mean()), 4)
    return results


def run(args: argparse.Namespace) -> int:
    from fusion.video_posture import feature_dim
    from gcs.lab.posture_data import video_splits

    if args.frames < 2 or args.pca < 1 or not 0 <= args.low_views <= 1 or not 0 <= args.real_fold < PETS_FOLDS:
        print(f"gcs train video: --frames must be >= 2, --pca >= 1, --low-views in [0, 1] and "
              f"--real-fold in 0..{PETS_FOLDS - 1}", file=sys.stderr)
        return 2
    real = not (args.no_real or args.tiny)
    splits = C.start(args, "gcs train video", lambda: video_splits(
        seed=args.seed, tiny=args.tiny, n_frames=args.frames, rate_hz=args.rate_hz, train_people=args.people,
        views=args.views, low_views=args.low_views, real_test_fold=args.real_fold if real else None))
    if splits is None:
        return 2
    tr, va, te = splits
    epochs = 15 if args.tiny and args.epochs == 30 else args.epochs  # a few hundred windows: cheap epochs
    print(f"video posture: {len(tr)} train / {len(va)} validation / {len(te)} test windows of "
          f"{args.frames} frames (F_D = {feature_dim(args.frames)}); "
          f"classes {dict(zip(POSTURES, np.bincount(tr.y, minlength=4).tolist()))}")
    model, curves, k, example = fit(tr, va, pca=args.pca, epochs=epochs, lr=args.lr, batch=args.batch,
                                    seed=args.seed, quiet=args.quiet)
    out: Path = args.out
    stem = "posture_video_tiny" if args.tiny else "posture_video"
    meta = {"frames": str(args.frames), "rate_hz": f"{args.rate_hz:g}", "min_score": "0.2",
            "pca": str(k), "input": "eq. (1) features of COCO-17 windows (fusion.video_posture)"}
    C.export_onnx(model, example, out / f"{stem}.onnx", input_name="features", metadata=meta)
    curves.plot(out / f"{stem}_curves.png", f"video posture (N={args.frames}, PCA {k}, MLP 3x100)")
    results = evaluate(out / f"{stem}.onnx", te, threads=args.threads)
    config = {"model": "posture_video", "created": C.timestamp(), "seed": args.seed, "frames": args.frames,
              "rate_hz": args.rate_hz, "pca": k, "epochs": epochs, "lr": args.lr, "batch": args.batch,
              "tiny": args.tiny, "optimizer": "Adam", "people": args.people, "views": args.views,
              "low_views": args.low_views, "real_test_fold": args.real_fold if real else None,
              "architecture": f"features F_D={feature_dim(args.frames)} -> PCA {k} (whitened) -> "
                              f"MLP {'x'.join(map(str, HIDDEN))} ReLU -> Linear(4)",
              "splits": {"train": tr.describe(), "validation": va.describe(), "test": te.describe()},
              "curves": {"train_loss": curves.train_loss, "val_loss": curves.val_loss, "val_acc": curves.val_acc}}
    C.write_json(out / f"{stem}.json", {"config": config, "test": results})
    for name, r in results.items():
        print(f"test {name}: accuracy {r['accuracy']:.4f} on {r['n']} windows")
    return 0
