"""Train the watch posture model: Bi-LSTM (200) + MLP (100) on 6 s IMU windows at 20 Hz, to ONNX.

Data: UCI HAPT (real; stand and walk, subjects held out) and the simulator's IMU synthesis (stand,
walk, jump, fall; people held out). Seeded; writes the ONNX model (float and int8), its training
config, evaluation results and learning curves next to it.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fusion.types import POSTURES
from fusion.watch_posture import FEATURES, WINDOW_SAMPLES, gravity_frame_features
from gcs.lab.training import _common as C

HIDDEN = 200
MLP = 100


def build_model(mean: np.ndarray, std: np.ndarray):
    import torch

    class WatchNet(torch.nn.Module):
        """(n, 120, 6) raw acc m/s² + gyro rad/s -> gravity-frame features (n, 120, 4) -> (n, 4)
        probabilities (logits on request)."""

        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.tensor(std, dtype=torch.float32))
            self.lstm = torch.nn.LSTM(len(FEATURES), HIDDEN, batch_first=True, bidirectional=True)
            self.head = torch.nn.Sequential(torch.nn.Linear(2 * HIDDEN, MLP), torch.nn.ReLU(),
                                            torch.nn.Dropout(0.2), torch.nn.Linear(MLP, len(POSTURES)))

        @staticmethod
        def features(x):
            """fusion.watch_posture.gravity_frame_features, in torch ops that export to ONNX."""
            acc, gyro = x[..., :3], x[..., 3:]
            g = acc.mean(dim=1, keepdim=True)
            u = g / torch.sqrt((g * g).sum(-1, keepdim=True) + 1e-6)
            a_v = (acc * u).sum(-1, keepdim=True)
            w_v = (gyro * u).sum(-1, keepdim=True)
            a_h = torch.sqrt(torch.clamp((acc * acc).sum(-1, keepdim=True) - a_v * a_v, min=0.0) + 1e-6)
            w_h = torch.sqrt(torch.clamp((gyro * gyro).sum(-1, keepdim=True) - w_v * w_v, min=0.0) + 1e-6)
            return torch.cat([a_v, a_h, w_v, w_h], -1)

        def forward(self, x, logits: bool = False):
            x = (self.features(x) - self.mean) / self.std
            _, (h, _) = self.lstm(x)
            z = self.head(torch.cat([h[0], h[1]], dim=1))
            return z if logits else torch.softmax(z, dim=1)

    return WatchNet()


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) rotations drawn uniformly over SO(3) (unit quaternions from a 4-D normal)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def augment(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation of the sensor frame (a watch on a wrist points anywhere: HAPT's
    waist phone and the simulated wrist must not teach an orientation), small gain and bias errors
    and noise. The gravity-frame features make a fixed rotation irrelevant; the rotation keeps the
    bias and noise, which live in the watch frame, honest."""
    n = len(x)
    R = random_rotations(n, rng)
    acc = np.einsum("nij,ntj->nti", R, x[..., :3]) * rng.uniform(0.95, 1.05, (n, 1, 1))
    gyro = np.einsum("nij,ntj->nti", R, x[..., 3:])
    acc += rng.normal(0, 0.05, acc.shape) + rng.normal(0, 0.1, (n, 1, 3))
    gyro += rng.normal(0, 0.01, gyro.shape)
    return np.concatenate([acc, gyro], 2).astype(np.float32)


def fit(tr, va, *, epochs: int, lr: float, batch: int, seed: int, quiet: bool = False):
    """A WatchNet trained on split `tr` (validated on `va`): (model, curves)."""
    C.seed_everything(seed)
    f = gravity_frame_features(tr.x).reshape(-1, len(FEATURES))
    mean = f.mean(0)
    std = f.std(0) + 1e-3
    model = build_model(mean, std)
    curves = C.train_loop(model, tr.x, tr.y, va.x, va.y, epochs=epochs, lr=lr, batch=batch, seed=seed,
                          desc="train watch", augment=augment, quiet=quiet)
    return model, curves


def predict(model, x: np.ndarray) -> np.ndarray:
    """Probabilities (n, 4) of a torch WatchNet on windows (n, 120, 6)."""
    import torch

    model.eval()
    with torch.no_grad():
        return np.concatenate([model(torch.from_numpy(np.ascontiguousarray(x[i:i + 1024], np.float32))).numpy()
                               for i in range(0, len(x), 1024)]) if len(x) else np.zeros((0, 4), np.float32)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", choices=("hapt", "sim", "both"), default="both",
                   help="training data: real HAPT, simulated IMU, or both (default)")
    C.add_loop_arguments(p, epochs=8, lr=1e-3, batch=64, stem="posture_watch",
                         lr_help="Adam learning rate (the paper's 1e-4 needs ~10x the epochs)")


def run(args: argparse.Namespace) -> int:
    from gcs.lab.posture_data import watch_splits

    splits = C.start(args, "gcs train watch", lambda: watch_splits(args.data, seed=args.seed, tiny=args.tiny))
    if splits is None:
        return 2
    tr, va, te = splits
    epochs = 3 if args.tiny and args.epochs == 8 else args.epochs
    x_tr, y_tr = tr.x, tr.y
    print(f"watch posture: {len(tr)} train / {len(va)} validation / {len(te)} test windows "
          f"({args.data}); classes {dict(zip(POSTURES, np.bincount(y_tr, minlength=4).tolist()))}")
    model, curves = fit(tr, va, epochs=epochs, lr=args.lr, batch=args.batch, seed=args.seed, quiet=args.quiet)
    out: Path = args.out
    stem = "posture_watch_tiny" if args.tiny else "posture_watch"
    meta = {"rate_hz": "20", "window_samples": str(WINDOW_SAMPLES), "input": "acc m/s2 xyz, gyro rad/s xyz",
            "features": ",".join(FEATURES)}
    fp32 = out / f"{stem}_fp32.onnx"
    C.export_onnx(model, x_tr[:2], fp32, input_name="imu", metadata=meta)
    C.quantize(fp32, out / f"{stem}.onnx")
    curves.plot(out / f"{stem}_curves.png", f"watch posture (Bi-LSTM {HIDDEN} + MLP {MLP})")

    from fusion.watch_posture import WatchPostureModel

    results = {}
    for name in ("fp32", "int8"):
        m = WatchPostureModel(fp32 if name == "fp32" else out / f"{stem}.onnx", threads=args.threads)
        results[name] = {split.name: C.metrics(split.y, m.predict_proba(split.x[..., :3], split.x[..., 3:]).argmax(1))
                         for split in te.parts()}
    config = {"model": "posture_watch", "created": C.timestamp(), "data": args.data, "seed": args.seed,
              "epochs": epochs, "lr": args.lr, "batch": args.batch, "tiny": args.tiny, "optimizer": "Adam",
              "labels": "lying counts as stand (still); fall is fusion.wrist_fall's impact signature",
              "architecture": f"gravity-frame features {len(FEATURES)} -> BiLSTM({HIDDEN}) -> Linear({MLP}) "
                              "ReLU Dropout(0.2) -> Linear(4)",
              "window": "6 s at 20 Hz = 120 x 6", "splits": {"train": tr.describe(), "validation": va.describe(),
                                                             "test": te.describe()},
              "curves": {"train_loss": curves.train_loss, "val_loss": curves.val_loss, "val_acc": curves.val_acc}}
    C.write_json(out / f"{stem}.json", {"config": config, "test": results})
    for name, parts in results["int8"].items():
        print(f"test {name}: accuracy {parts['accuracy']:.4f} on {parts['n']} windows")
    if not args.tiny:
        fp32.unlink()  # the runtime model is the int8 one; keep the repo small
    return 0
