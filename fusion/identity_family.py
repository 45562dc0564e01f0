"""Posture statistics beyond the paper's: how long people hold postures, how classifiers err.

The paper's simulator draws every posture's dwell from 1..5 s and flips each label independently.
Real people stand or walk for tens of seconds and jump or fall for a second or two, and a posture
classifier that is wrong tends to stay wrong for a few windows (one confusing stretch of motion
overlaps several windows). Both matter for identity: evidence comes from *changes* that two sides
share, and a held posture or a run of errors is not a fresh proof every step.

`identity_sim.simulate` calls these when a `SimSetting` asks for them (`short_dwell_s`,
`error_run_s`); `FAMILY` names the statistics the evals sweep, split into the ones methods were tuned
on and the ones held out for reporting.
"""
from __future__ import annotations

import numpy as np

from fusion.types import POSTURES

_STAND, _WALK, _JUMP, _FALL = (POSTURES.index(p) for p in ("stand", "walk", "jump", "fall"))
_LONG = (_STAND, _WALK)


def persistent_postures(rng: np.random.Generator, n_steps: int, step_s: float,
                        long_dwell_s: tuple[float, float], short_dwell_s: tuple[float, float]) -> np.ndarray:
    """Posture index per step: stand/walk held U(long_dwell_s), jump/fall U(short_dwell_s).

    After a long posture the next is the other long one with probability 0.6, else a jump or a fall;
    after a jump or a fall the person stands or walks again (nobody jumps for a minute).
    """
    out = np.empty(n_steps, int)
    k = 0
    cur = int(rng.choice(_LONG))
    while k < n_steps:
        lo, hi = long_dwell_s if cur in _LONG else short_dwell_s
        d = max(1, int(round(rng.uniform(lo, hi) / step_s)))
        out[k:k + d] = cur
        k += d
        if cur in _LONG:
            other = _WALK if cur == _STAND else _STAND
            cur = other if rng.random() < 0.6 else int(rng.choice((_JUMP, _FALL)))
        else:
            cur = int(rng.choice(_LONG))
    return out


def run_errors(rng: np.random.Generator, labels: np.ndarray, p: float, run_steps: float) -> np.ndarray:
    """Labels with errors at rate p that come in runs of mean length `run_steps` (geometric).

    An on/off Markov chain with stationary rate p: an error run ends with probability 1/run_steps per
    step and starts with the probability that keeps the rate at p. Within a run the wrong label is
    one fixed other posture (a classifier stuck on a confusion), redrawn if the truth changes to it.
    """
    n = len(labels)
    out = labels.copy()
    if p <= 0 or n == 0:
        return out
    end = 1.0 / max(run_steps, 1.0)
    start = min(1.0, p * end / max(1e-9, 1.0 - p))
    err = rng.random() < p
    wrong = -1
    for k in range(n):
        if err:
            if wrong < 0 or wrong == labels[k]:
                wrong = int((labels[k] + rng.integers(1, len(POSTURES))) % len(POSTURES))
            out[k] = wrong
            if rng.random() < end:
                err, wrong = False, -1
        elif rng.random() < start:
            err = True
            wrong = int((labels[k] + rng.integers(1, len(POSTURES))) % len(POSTURES))
            out[k] = wrong
            if rng.random() < end:
                err, wrong = False, -1
    return out


# The family of statistics: name -> SimSetting fields. "tune" were used to choose settings, "report"
# never were; the evals print which is which.
FAMILY: dict[str, dict] = {
    "paper 1-5 s": dict(dwell_s=(1, 5)),
    "dwell 5-15 s": dict(dwell_s=(5, 15), short_dwell_s=(1, 3)),
    "dwell 10-30 s, error runs 3 s": dict(dwell_s=(10, 30), short_dwell_s=(1, 3), error_run_s=3.0),
    "dwell 20-60 s": dict(dwell_s=(20, 60), short_dwell_s=(1, 3)),
    "dwell 20-60 s, error runs 5 s": dict(dwell_s=(20, 60), short_dwell_s=(1, 4), error_run_s=5.0),
}
TUNE = ("paper 1-5 s", "dwell 10-30 s, error runs 3 s")
REPORT = tuple(k for k in FAMILY if k not in TUNE)
