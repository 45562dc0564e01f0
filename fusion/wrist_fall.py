"""A fall as a wrist accelerometer sees one: an impact, then lying still at a new tilt.

The watch posture network says how the wrist moves (still, walking, jumping); it cannot say whether
its wearer lies on the ground, because a wrist at rest reads the same on a table, on a lap and on
the floor. A fall has a signature in time instead, the one wrist fall detectors look for:

  impact   the specific force's magnitude reaches `impact_m_s2` (the ground stopping the body;
           a free fall before it is common but not required: a topple has little);
  still    from `settle_s` after the peak the wrist lies still (|a| varies by less than
           `still_acc_std_m_s2`, the gyro reads less than `still_gyro_rad_s`) for `still_s`;
  tilt     the gravity direction in that stillness differs from the one before the fall (the
           mean over `pre_s` ending `pre_gap_s` before the peak) by at least `tilt_deg`: landing
           from a jump or slapping a table and then standing still leaves the arm as it was.

`FallGate` applies it to the network's output. Without the signature a "fall" probability is a
still wrist's (moved to "stand"); once the signature is seen for a subject the fall is latched
and, while the wrist stays still, what was "stand" reads "fall" (lying after the fall); the first
window that moves again releases it. Streaming use (`subjects`, `t_end_s`) follows an impact across
the station's overlapping windows; without subjects each window is judged alone.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusion.types import POSTURES

G = 9.80665
STAND, FALL = POSTURES.index("stand"), POSTURES.index("fall")


@dataclass(frozen=True)
class FallParams:
    impact_m_s2: float = 2.5 * G
    settle_s: float = 1.0
    still_s: float = 2.0
    still_acc_std_m_s2: float = 0.6
    still_gyro_rad_s: float = 0.5
    tilt_deg: float = 40.0
    pre_s: float = 1.5
    pre_gap_s: float = 0.8
    refractory_s: float = 1.0  # peaks closer than this are one impact (bounces, the arm's own landing)


def is_still(acc: np.ndarray, gyro: np.ndarray, p: FallParams = FallParams()) -> bool:
    """Whether samples (T, 3) of acc and gyro are a wrist at rest."""
    if len(acc) < 2:
        return False
    mag = np.linalg.norm(acc, axis=1)
    return bool(mag.std() < p.still_acc_std_m_s2 and np.linalg.norm(gyro, axis=1).mean() < p.still_gyro_rad_s)


def _direction(acc: np.ndarray) -> np.ndarray | None:
    g = acc.mean(axis=0)
    n = float(np.linalg.norm(g))
    return g / n if n > 0.3 * G else None  # a free-falling span has no gravity direction


def _tilt_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


@dataclass
class _Impact:
    t_s: float
    before: np.ndarray | None  # gravity direction before the fall


@dataclass
class _Subject:
    impact: _Impact | None = None
    fallen: bool = False
    last_peak_s: float = -np.inf


@dataclass
class FallGate:
    rate_hz: float = 20.0
    params: FallParams = FallParams()
    subjects: dict[str, _Subject] = field(default_factory=dict)

    def forget(self, subject: str) -> None:
        self.subjects.pop(subject, None)

    def fallen(self, subject: str) -> bool:
        s = self.subjects.get(subject)
        return bool(s is not None and s.fallen)

    # ------------------------------------------------------------ signature in one window
    def _newest_peak(self, mag: np.ndarray, t: np.ndarray, after_s: float) -> int | None:
        hits = np.flatnonzero((mag >= self.params.impact_m_s2) & (t > after_s))
        if not len(hits):
            return None
        # the highest sample of the newest cluster of hits
        cluster = hits[t[hits] >= t[hits[-1]] - self.params.refractory_s]
        return int(cluster[np.argmax(mag[cluster])])

    def _observe(self, s: _Subject, acc: np.ndarray, gyro: np.ndarray, t: np.ndarray) -> None:
        """Update subject state `s` with one window (T, 3) at sample times `t`."""
        p = self.params
        mag = np.linalg.norm(acc, axis=1)
        i = self._newest_peak(mag, t, s.last_peak_s + p.refractory_s)
        if i is not None:
            s.last_peak_s = float(t[i])
            pre = (t >= t[i] - p.pre_gap_s - p.pre_s) & (t < t[i] - p.pre_gap_s)
            before = _direction(acc[pre]) if pre.sum() >= 0.5 * p.pre_s * self.rate_hz else None
            s.impact = _Impact(float(t[i]), before)
        if s.fallen:
            recent = t > t[-1] - 1.0
            if not is_still(acc[recent], gyro[recent], p):
                s.fallen = False  # moving again: up, or at least not lying still
        imp = s.impact
        if imp is None:
            return
        after = t >= imp.t_s + p.settle_s
        if after.sum() < max(2, int(0.5 * self.rate_hz)):
            return  # too soon to judge
        if not is_still(acc[after], gyro[after], p):
            s.impact = None  # moved after the impact: a landing, a clap, a bump
            return
        if t[-1] - imp.t_s - p.settle_s < p.still_s - 0.5 / self.rate_hz:
            return  # still so far; not long enough yet
        now = _direction(acc[after])
        s.impact = None
        if imp.before is None or now is None:
            return
        if _tilt_deg(imp.before, now) >= p.tilt_deg:
            s.fallen = True

    # ------------------------------------------------------------ the network's output, gated
    def apply(self, acc: np.ndarray, gyro: np.ndarray, probs: np.ndarray, *,
              subjects: list[str] | None = None, t_end_s: list[float] | None = None,
              usable: np.ndarray | None = None) -> np.ndarray:
        """Windows (n, T, 3) at `rate_hz` and the network's probabilities (n, 4) -> gated
        probabilities. With `subjects` (and their windows' newest-sample times `t_end_s`) the state
        carries over between calls; without, each window is judged alone. Unusable windows change
        no state."""
        acc = np.asarray(acc, np.float64)
        gyro = np.asarray(gyro, np.float64)
        probs = np.array(probs, np.float64, copy=True)
        n, T = acc.shape[:2]
        rel = (np.arange(T) - (T - 1)) / self.rate_hz
        for k in range(n):
            if usable is not None and not usable[k]:
                continue
            if not (np.isfinite(acc[k]).all() and np.isfinite(gyro[k]).all()):
                continue
            if subjects is None:
                s = _Subject()
                t = rel
            else:
                s = self.subjects.setdefault(subjects[k], _Subject())
                t = rel + (float(t_end_s[k]) if t_end_s is not None else 0.0)
            self._observe(s, acc[k], gyro[k], t)
            if s.fallen:
                probs[k, FALL] += probs[k, STAND]
                probs[k, STAND] = 0.0
            else:
                probs[k, STAND] += probs[k, FALL]
                probs[k, FALL] = 0.0
        return probs.astype(np.float32)
