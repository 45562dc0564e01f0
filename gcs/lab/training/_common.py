"""What `gcs train video` and `gcs train watch` share: seeding, the epoch loop with rich progress
bars, learning-curve plots, metrics, ONNX export with metadata."""
from __future__ import annotations

import json
import logging
import random
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import fusion.models
from fusion.types import POSTURES

MODELS = Path(fusion.models.__file__).resolve().parent


def add_loop_arguments(p, *, epochs: int, lr: float, batch: int, stem: str, lr_help: str | None = None) -> None:
    """The options every `gcs train` model shares: the optimiser loop, seed, threads, CI size, output."""
    p.add_argument("--epochs", type=int, default=epochs)
    p.add_argument("--lr", type=float, default=lr, help=lr_help or "Adam learning rate")
    p.add_argument("--batch", type=int, default=batch)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (1: on shared cores more threads spin and slow down)")
    p.add_argument("--tiny", action="store_true", help="a few hundred windows, a few epochs (CI)")
    p.add_argument("--out", type=Path, default=MODELS, help=f"folder for {stem}.* (default fusion/models)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def start(args, command: str, load_splits: Callable[[], tuple]) -> tuple | None:
    """Threads and seeds set, then the (train, validation, test) splits; None (after saying why on
    stderr) when the data is not available."""
    from gcs.lab.posture_data import DataUnavailable

    limit_threads(args.threads)
    seed_everything(args.seed)
    try:
        return load_splits()
    except DataUnavailable as e:
        print(f"{command}: {e}", file=sys.stderr)
        return None


def seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def limit_threads(threads: int) -> None:
    import torch

    torch.set_num_threads(max(1, threads))


def metrics(y_true: np.ndarray, y_pred: np.ndarray, classes: tuple[str, ...] = POSTURES) -> dict:
    """Accuracy, per-class precision/recall/support and the confusion matrix (rows = truth)."""
    k = len(classes)
    y_true = np.asarray(y_true, int)
    y_pred = np.asarray(y_pred, int)
    cm = np.zeros((k, k), int)
    np.add.at(cm, (y_true, y_pred), 1)
    per = {}
    for i, c in enumerate(classes):
        tp = cm[i, i]
        support = int(cm[i].sum())
        if support == 0 and cm[:, i].sum() == 0:
            continue
        per[c] = {"precision": round(float(tp / cm[:, i].sum()), 4) if cm[:, i].sum() else 0.0,
                  "recall": round(float(tp / support), 4) if support else None, "support": support}
    present = [i for i in range(k) if cm[i].sum() > 0]
    return {"accuracy": round(float(np.trace(cm) / max(1, cm.sum())), 4), "n": int(cm.sum()),
            "per_class": per, "confusion": {"classes": list(classes), "rows_truth": cm.tolist()},
            "classes_present": [classes[i] for i in present]}


@dataclass
class Curves:
    epoch: list[int] = field(default_factory=list)
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    val_acc: list[float] = field(default_factory=list)

    def plot(self, path: Path, title: str) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
        ax[0].plot(self.epoch, self.train_loss, label="train")
        ax[0].plot(self.epoch, self.val_loss, label="validation")
        ax[0].set_xlabel("epoch"), ax[0].set_ylabel("cross-entropy"), ax[0].legend()
        ax[1].plot(self.epoch, self.val_acc, color="C2")
        ax[1].set_xlabel("epoch"), ax[1].set_ylabel("validation accuracy"), ax[1].set_ylim(0, 1.01)
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(path, dpi=80)
        plt.close(fig)


def train_loop(model, x_tr: np.ndarray, y_tr: np.ndarray, x_va: np.ndarray, y_va: np.ndarray, *,
               epochs: int, lr: float, batch: int, seed: int, desc: str,
               augment: Callable[[np.ndarray, np.random.Generator], np.ndarray] | None = None,
               weight_decay: float = 0.0, quiet: bool = False) -> Curves:
    """Adam on cross-entropy (class-balanced weights); returns per-epoch curves. The model's forward
    returns logits when called with `logits=True`."""
    import torch
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    rng = np.random.default_rng(seed)
    counts = np.bincount(y_tr, minlength=len(POSTURES)).astype(np.float64)
    w = np.where(counts > 0, counts.sum() / np.maximum(counts, 1) / max(1, (counts > 0).sum()), 0.0)
    loss_fn = torch.nn.CrossEntropyLoss(weight=torch.tensor(w, dtype=torch.float32))
    opt = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=weight_decay)
    curves = Curves()
    xv = torch.from_numpy(np.ascontiguousarray(x_va, np.float32))
    yv = torch.from_numpy(np.asarray(y_va, np.int64))
    steps = (len(x_tr) + batch - 1) // batch
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[info]}"), TimeRemainingColumn(), disable=quiet) as prog:
        task = prog.add_task(desc, total=epochs * steps, info="")
        for ep in range(1, epochs + 1):
            model.train()
            order = rng.permutation(len(x_tr))
            total, seen = 0.0, 0
            for s in range(steps):
                idx = order[s * batch:(s + 1) * batch]
                xb = x_tr[idx]
                if augment is not None:
                    xb = augment(xb, rng)
                xb = torch.from_numpy(np.ascontiguousarray(xb, np.float32))
                yb = torch.from_numpy(np.asarray(y_tr[idx], np.int64))
                opt.zero_grad()
                loss = loss_fn(model(xb, logits=True), yb)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
                seen += len(idx)
                prog.advance(task)
            model.eval()
            with torch.no_grad():
                logits = torch.cat([model(xv[i:i + 1024], logits=True) for i in range(0, len(xv), 1024)])
                vl = float(loss_fn(logits, yv)) if len(xv) else float("nan")
                va = float((logits.argmax(1) == yv).float().mean()) if len(xv) else float("nan")
            curves.epoch.append(ep)
            curves.train_loss.append(total / max(1, seen))
            curves.val_loss.append(vl)
            curves.val_acc.append(va)
            info = f"epoch {ep} loss {total / max(1, seen):.3f} val {vl:.3f} acc {va:.3f}"
            prog.update(task, info=info)
            if not quiet and not prog.console.is_terminal:
                print(f"{desc}: {info}", flush=True)  # a log file gets one line per epoch
    return curves


def export_onnx(model, example: np.ndarray, path: Path, *, input_name: str, metadata: dict[str, str]) -> None:
    """Export `model` (probabilities out) with a dynamic batch axis and our metadata."""
    import onnx
    import torch

    class Probs(torch.nn.Module):  # the exported graph: probabilities, no Python flags traced
        def __init__(self, inner) -> None:
            super().__init__()
            self.inner = inner

        def forward(self, x):
            return torch.softmax(self.inner(x, logits=True), dim=1)

    model.eval()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.onnx")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # LSTM batch-size advice: our h0/c0 are zeros, batch is dynamic
        torch.onnx.export(Probs(model), (torch.from_numpy(example),), str(tmp), input_names=[input_name],
                          output_names=["probs"], dynamic_axes={input_name: {0: "n"}, "probs": {0: "n"}},
                          opset_version=17, dynamo=False)
    m = onnx.load(str(tmp))
    for k, v in {"classes": ",".join(POSTURES), **metadata}.items():
        e = m.metadata_props.add()
        e.key, e.value = k, str(v)
    onnx.save(m, str(path))
    tmp.unlink()


def quantize(src: Path, dst: Path) -> None:
    """Dynamic int8 quantisation of the weights (LSTM and MatMul); metadata kept."""
    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # the quantiser logs every tensor and its advice on the root logger
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            quantize_dynamic(str(src), str(dst), weight_type=QuantType.QInt8)
    finally:
        root.setLevel(level)
    a, b = onnx.load(str(src)), onnx.load(str(dst))
    if not b.metadata_props:
        for p in a.metadata_props:
            e = b.metadata_props.add()
            e.key, e.value = p.key, p.value
        onnx.save(b, str(dst))


def write_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1, sort_keys=False) + "\n")


def timestamp() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
