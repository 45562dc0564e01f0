"""Watch posture: 6 s windows of wrist IMU at 20 Hz (120 x 6: accelerometer and gyroscope) classified
by a Bi-LSTM (200 units) + MLP (100) into stand / walk / jump / fall (first paper, §III-B).

The ONNX model takes `imu` float32 (n, 120, 6) — acc x, y, z in m/s² (specific force, gravity
included, watch frame) then gyro x, y, z in rad/s — and returns `probs` (n, 4) in POSTURES order;
the input scaling is inside the model. Watches sample at their own rate: `resample` brings any
rate to 20 Hz with a polyphase anti-aliasing filter.

A watch sits on a wrist at any orientation, so the network never sees the watch's axes: the graph
first turns each window into `gravity_frame_features` (along and across the window's mean gravity
direction), which are the same for any fixed rotation of the watch. Whether the wearer *fell* is not
the network's to say (a wrist at rest looks the same on a table and on the floor): `classify` hands
that to fusion.wrist_fall (an impact, then lying still at a new tilt).
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from fusion.posture import MODELS_DIR, OnnxClassifier, PostureInputError, decide
from fusion.wrist_fall import FallGate

WINDOW_RATE_HZ = 20.0
WINDOW_S = 6.0
WINDOW_SAMPLES = 120
DEFAULT_MODEL = MODELS_DIR / "posture_watch.onnx"
FEATURES = ("acc_along_g", "acc_across_g", "gyro_along_g", "gyro_across_g")


def gravity_frame_features(x: np.ndarray) -> np.ndarray:
    """(n, T, 6) acc + gyro in the watch frame -> (n, T, 4): acc and gyro along the window's mean
    specific-force direction (gravity, for a window that is not free-falling) and the length of
    what lies across it. Unchanged by any rotation of the watch that is fixed over the window; the
    ONNX graph computes the same (gcs/lab/training/watch.py)."""
    x = np.asarray(x, np.float64)
    acc, gyro = x[..., :3], x[..., 3:]
    g = acc.mean(axis=1, keepdims=True)
    u = g / np.sqrt((g * g).sum(-1, keepdims=True) + 1e-6)
    a_v = (acc * u).sum(-1, keepdims=True)
    w_v = (gyro * u).sum(-1, keepdims=True)
    a_h = np.sqrt(np.maximum((acc * acc).sum(-1, keepdims=True) - a_v ** 2, 0.0) + 1e-6)
    w_h = np.sqrt(np.maximum((gyro * gyro).sum(-1, keepdims=True) - w_v ** 2, 0.0) + 1e-6)
    return np.concatenate([a_v, a_h, w_v, w_h], -1).astype(np.float32)


def resample(x: np.ndarray, rate_in_hz: float, rate_out_hz: float = WINDOW_RATE_HZ) -> np.ndarray:
    """Resample samples along axis 0 from `rate_in_hz` to `rate_out_hz` (anti-aliased polyphase)."""
    x = np.asarray(x, dtype=np.float64)
    if not (np.isfinite(rate_in_hz) and rate_in_hz > 0):
        raise PostureInputError(f"sample rate must be a positive number, got {rate_in_hz!r}")
    ratio = Fraction(rate_out_hz / rate_in_hz).limit_denominator(1000)
    if ratio == 1:
        return x.astype(np.float32)
    from scipy.signal import resample_poly

    # pad by reflection so the filter's edge transient does not reach the kept samples
    return resample_poly(x, ratio.numerator, ratio.denominator, axis=0, padtype="line").astype(np.float32)


def stack_imu(acc_m_s2: np.ndarray, gyro_rad_s: np.ndarray) -> np.ndarray:
    """Check (n, 120, 3) acc and gyro windows and stack them into the model input (n, 120, 6)."""
    acc = np.asarray(acc_m_s2)
    gyro = np.asarray(gyro_rad_s)
    if acc.ndim != 3 or acc.shape[1:] != (WINDOW_SAMPLES, 3):
        raise PostureInputError(f"acc must be (n, {WINDOW_SAMPLES}, 3) at 20 Hz, got {acc.shape}")
    if gyro.shape != acc.shape:
        raise PostureInputError(f"gyro shape {gyro.shape} differs from acc shape {acc.shape}")
    x = np.concatenate([acc, gyro], axis=2).astype(np.float32)
    return x


def windows_at_20hz(acc_m_s2: np.ndarray, gyro_rad_s: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Windows (n, T, 3) at `rate_hz` covering 6 s -> (n, 120, 3) at 20 Hz (acc, gyro)."""
    acc = np.asarray(acc_m_s2, np.float32)
    gyro = np.asarray(gyro_rad_s, np.float32)
    if acc.ndim != 3 or acc.shape[2] != 3 or gyro.shape != acc.shape:
        raise PostureInputError(f"acc and gyro must both be (n, T, 3), got {acc.shape} and {gyro.shape}")
    need = int(round(WINDOW_S * rate_hz))
    if acc.shape[1] < need - 1:
        raise PostureInputError(f"windows hold {acc.shape[1]} samples at {rate_hz} Hz, "
                                f"less than the {WINDOW_S:g} s ({need} samples) the model needs")
    if rate_hz == WINDOW_RATE_HZ:
        return acc[:, -WINDOW_SAMPLES:], gyro[:, -WINDOW_SAMPLES:]
    a = np.moveaxis(resample(np.moveaxis(acc, 1, 0), rate_hz), 0, 1)
    g = np.moveaxis(resample(np.moveaxis(gyro, 1, 0), rate_hz), 0, 1)
    if a.shape[1] < WINDOW_SAMPLES:  # one sample short after rounding: repeat the first
        pad = WINDOW_SAMPLES - a.shape[1]
        a = np.concatenate([np.repeat(a[:, :1], pad, 1), a], 1)
        g = np.concatenate([np.repeat(g[:, :1], pad, 1), g], 1)
    return a[:, -WINDOW_SAMPLES:], g[:, -WINDOW_SAMPLES:]


class WatchPostureModel:
    """Batched watch posture classification on onnxruntime, falls by their impact signature
    (fusion.wrist_fall.FallGate, which keeps per-watch state when `classify` is given subjects)."""

    def __init__(self, path: str | Path = DEFAULT_MODEL, *, threads: int | None = None,
                 min_confidence: float = 0.6) -> None:
        self.model = OnnxClassifier(path, threads=threads)
        self.min_confidence = min_confidence
        self.falls = FallGate(rate_hz=WINDOW_RATE_HZ)

    def forget(self, subject: str) -> None:
        """Drop what the fall gate remembers of `subject` (a watch gone offline or restarted)."""
        self.falls.forget(subject)

    def predict_proba(self, acc_m_s2: np.ndarray, gyro_rad_s: np.ndarray) -> np.ndarray:
        """(n, 120, 3) acc and gyro at 20 Hz -> (n, 4) probabilities in POSTURES order."""
        x = stack_imu(acc_m_s2, gyro_rad_s)
        finite = np.isfinite(x).all(axis=(1, 2))
        x[~finite] = 0.0
        p = self.model(x)
        p[~finite] = 1.0 / p.shape[1]  # an unusable window says nothing
        return p

    def classify(self, acc_m_s2: np.ndarray, gyro_rad_s: np.ndarray, usable: np.ndarray | None = None, *,
                 subjects: list[str] | None = None, t_end_s: list[float] | None = None) -> tuple[list[str], np.ndarray]:
        """Labels (unknown below min_confidence or where not usable) and probabilities, "fall" only
        with the impact signature. With `subjects` (and each window's newest-sample time `t_end_s`,
        in order of time per subject) an impact is followed across calls and a fall stays latched
        while the wearer lies still; without, each window is judged alone."""
        p = self.predict_proba(acc_m_s2, gyro_rad_s)
        p = self.falls.apply(acc_m_s2, gyro_rad_s, p, subjects=subjects, t_end_s=t_end_s, usable=usable)
        return decide(p, usable=usable, min_confidence=self.min_confidence), p
