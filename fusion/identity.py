"""Identity fusion: which watch does each video track wear, or none.

Every method is an online, causal `Matcher` selected by name (`make_matcher("aerotag")`); they all take
the same observations and give the same tags:

    m = make_matcher("aerotag")
    m.add_watch(WatchObs(t_s=11.6, watch_id="w07", posture="walk"))      # watch clock
    tags = m.add_video_step(12.0, [VideoObs(12.0, "v3", "walk")])       # station clock
    tags["v3"].watch_id  # "w07" or None

A video step is every track seen in one frame (or one posture period); the returned tags use only
data up to that step. Watch observations may arrive in any order relative to the video but carry the
watch's own clock, which the methods must not trust.
"""
from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from fusion.types import POSTURE_LABELS, POSTURES, Tag

# name -> "module:Class"; imported on demand so one method's dependencies never load another's.
METHODS: dict[str, str] = {
    "aerotag": "fusion.methods.aerotag:AeroTagMatcher",
    "bystander": "fusion.methods.bystander:BystanderMatcher",
    "calibrated": "fusion.methods.calibrated:CalibratedMatcher",
    "calibrated-eager": "fusion.methods.calibrated:EagerCalibratedMatcher",
    "learned": "fusion.methods.learned:LearnedMatcher",
    "pairwise": "fusion.methods.pairwise:PairwiseMatcher",
    "paper-posture": "fusion.methods.paper_posture:PaperPostureMatcher",
    "paper-trajectory": "fusion.methods.paper_trajectory:PaperTrajectoryMatcher",
    "sticky": "fusion.methods.sticky:StickyMatcher",
    "sticky-eager": "fusion.methods.sticky:EagerStickyMatcher",
}
DEFAULT_METHOD = "aerotag"


@dataclass(frozen=True, slots=True)
class VideoObs:
    """One video track at one step (station clock). `en_m` = ground position, local ENU metres."""

    t_s: float
    track_id: str
    posture: str = "unknown"
    probs: tuple[float, ...] = ()  # in POSTURES order, or empty
    en_m: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class WatchObs:
    """One watch sample (watch clock): a posture and/or motion features from its IMU.

    `acc_lin_m_s2`: magnitude of linear acceleration (gravity removed), averaged over the sample's
    period; `heading_deg`: magnetometer heading, clockwise from north; `yaw_rate_deg_s`: the gyro's
    rate about gravity (`fusion.motion_terms.imu_yaw_rate`), positive clockwise seen from above like
    the heading, averaged over the sample's period: the wearer's turn rate, whatever the watch's axis. `arrival_s`, when known, lets
    a matcher estimate a coarse clock offset (watch clock minus arrival) before any posture agrees.
    """

    t_s: float
    watch_id: str
    posture: str = "unknown"
    probs: tuple[float, ...] = ()
    acc_lin_m_s2: float | None = None
    heading_deg: float | None = None
    arrival_s: float | None = None  # when the station received it (station clock), if known
    yaw_rate_deg_s: float | None = None


class Matcher(Protocol):
    name: str

    def add_watch(self, obs: WatchObs) -> None: ...

    def add_video_step(self, t_s: float, obs: list[VideoObs]) -> dict[str, Tag]: ...


def make_matcher(name: str = DEFAULT_METHOD, **options) -> Matcher:
    """The matcher registered under `name`; ValueError naming the valid ones otherwise."""
    if name not in METHODS:
        raise ValueError(f"unknown fusion method '{name}' (valid: {', '.join(METHODS)})")
    module, cls = METHODS[name].split(":")
    return getattr(importlib.import_module(module), cls)(**options)


def check_posture(posture: str, probs: tuple[float, ...] | list | None) -> tuple[float, ...]:
    """Validate one observation's posture and probabilities; returns probs as a tuple (maybe empty)."""
    if posture not in POSTURE_LABELS:
        raise ValueError(f"posture '{posture}' is not one of {', '.join(POSTURE_LABELS)}")
    if not probs:
        return ()
    p = tuple(float(x) for x in probs)
    if len(p) != len(POSTURES) or any(not math.isfinite(x) or x < 0 for x in p) or sum(p) <= 0:
        raise ValueError(f"probs must be {len(POSTURES)} non-negative numbers ({', '.join(POSTURES)})")
    return p


def posture_vector(posture: str, probs: tuple[float, ...]) -> np.ndarray | None:
    """Probabilities over POSTURES (None for no evidence: unknown posture without probs)."""
    if probs:
        v = np.asarray(probs, dtype=np.float64)
        return v / v.sum()
    if posture in POSTURES:
        v = np.zeros(len(POSTURES))
        v[POSTURES.index(posture)] = 1.0
        return v
    return None


@dataclass
class WatchSeries:
    """The samples of one watch, kept sorted by watch time."""

    watch_id: str
    t: list[float] = field(default_factory=list)
    obs: list[WatchObs] = field(default_factory=list)

    def add(self, o: WatchObs) -> None:
        if not self.t or o.t_s >= self.t[-1]:
            self.t.append(o.t_s)
            self.obs.append(o)
        else:  # late arrival: keep the order
            i = int(np.searchsorted(self.t, o.t_s, side="right"))
            self.t.insert(i, o.t_s)
            self.obs.insert(i, o)

    def nearest_index(self, t_s: float, tolerance_s: float) -> int | None:
        """Index of the sample nearest t within the tolerance, or None."""
        if not self.t:
            return None
        i = int(np.searchsorted(self.t, t_s))
        best, best_d = None, tolerance_s
        for j in (i - 1, i):
            if 0 <= j < len(self.t) and abs(self.t[j] - t_s) <= best_d:
                best, best_d = j, abs(self.t[j] - t_s)
        return best

    def nearest(self, t_s: float, tolerance_s: float) -> WatchObs | None:
        i = self.nearest_index(t_s, tolerance_s)
        return None if i is None else self.obs[i]

    def last_t(self) -> float:
        return self.t[-1] if self.t else -math.inf


def greedy_pairs(cost: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (row, col) by repeatedly taking the smallest remaining cost (both papers' pairing).

    Ties go to the lower index; NaN/inf costs are never paired.
    """
    cost = np.asarray(cost, dtype=np.float64)
    if cost.size == 0:
        return []
    order = np.argsort(cost, axis=None, kind="stable")
    used_r: set[int] = set()
    used_c: set[int] = set()
    pairs = []
    n_max = min(cost.shape)
    for flat in order:
        r, c = divmod(int(flat), cost.shape[1])
        if not np.isfinite(cost[r, c]):
            break
        if r in used_r or c in used_c:
            continue
        pairs.append((r, c))
        used_r.add(r)
        used_c.add(c)
        if len(pairs) == n_max:
            break
    return pairs
