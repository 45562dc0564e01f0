"""Motion evidence a wrist IMU and a ground track both carry, as likelihood ratios learned from data.

A watch does not know where it points (a wrist sits at any angle), but three things survive that:

- `moving`: walking or still. Track: ground speed over the last `span_s`. Watch: linear-acceleration
  energy (`WatchObs.acc_lin_m_s2`), what step cadence and arm swing put into the accelerometer.
- `turn`: the wearer's turn rate. Track: the change of its direction of travel between the two last
  spans, per second. Watch: the gyro's rate about gravity (`imu_yaw_rate`), which is the body's turn
  rate plus arm swing, whatever the watch's orientation and compass error.
- `onset`: starts and stops. Track: speed now minus speed one span earlier. Watch: the same
  difference of acceleration energy.
- `heading`: the watch's compass against the track's direction of travel (their wrapped difference):
  what a chest-worn device gives; on a wrist the difference is anything, and a table learned there
  says so by staying near 0 nats. Given, it replaces aerotag's von Mises guess.

Each term is a table of log p(v, w | one person) / p(v, w | two people) over binned (track, watch)
feature pairs (`fit_table`), counted on tracks paired with their own person's watch and with other
people's watches at the same moments — so "a bystander moving the same way" is what the denominator
already holds. A table is tempered by its `weight` (the features persist over seconds: successive
steps are not independent proof). Cells with few counts fall back towards 0 nats (add-`alpha`
smoothing) and every cell is bounded by `cap_nats`.

`MotionEvidence` is the matcher's side: the watch samples it needs, stored like the posture samples,
and the (tracks x watches) log ratio of one step at each pair's clock lag. Pure: numpy only.
"""
from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TERMS = ("moving", "turn", "onset", "heading")
# bin edges (interior), chosen once from the quantities' physical ranges, not from any fold
EDGES: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "moving": ((0.15, 0.3, 0.5, 0.8, 1.2, 1.8), (0.3, 0.6, 1.0, 1.4, 1.8, 2.4)),
    "turn": ((-60.0, -30.0, -15.0, -6.0, 6.0, 15.0, 30.0, 60.0), (-60.0, -30.0, -15.0, -6.0, 6.0, 15.0, 30.0, 60.0)),
    "onset": ((-0.6, -0.3, -0.1, 0.1, 0.3, 0.6), (-0.9, -0.4, -0.15, 0.15, 0.4, 0.9)),
    "heading": ((-150.0, -100.0, -60.0, -35.0, -20.0, -10.0, 10.0, 20.0, 35.0, 60.0, 100.0, 150.0), ()),
}


def heading_diff(watch_deg, track_deg):
    """Compass minus direction of travel, wrapped to [-180, 180): the `heading` term's feature."""
    return (np.asarray(watch_deg, float) - np.asarray(track_deg, float) + 180.0) % 360.0 - 180.0


def imu_yaw_rate(acc_m_s2: np.ndarray, gyro_rad_s: np.ndarray) -> float:
    """Turn rate about gravity of one IMU batch, deg/s, clockwise seen from above (like a heading).

    Gravity is the batch's mean specific force (as `fusion.motion.imu_motion`); the gyro's component
    along it is the yaw rate whatever way the watch sits on the wrist.
    """
    acc = np.asarray(acc_m_s2, dtype=np.float64).reshape(-1, 3)
    gyro = np.asarray(gyro_rad_s, dtype=np.float64).reshape(-1, 3)
    if len(acc) == 0 or len(gyro) == 0 or not (np.isfinite(acc).all() and np.isfinite(gyro).all()):
        raise ValueError("imu_yaw_rate needs non-empty, finite (n, 3) accelerometer and gyro batches")
    up = acc.mean(axis=0)
    g = np.linalg.norm(up)
    if g < 1e-6:
        raise ValueError("imu_yaw_rate: no gravity in the accelerometer batch (free fall?)")
    # right-handed about "up" is counter-clockwise seen from above: minus for a clockwise rate
    return -math.degrees(float(gyro.mean(axis=0) @ (up / g)))


def yaw_offsets_s(span_s: float) -> np.ndarray:
    """Where a watch's yaw-rate samples are averaged (s from the step): over the span the track's turn spans.

    The track's turn compares the directions of travel of [t - 2 span, t - span] and [t - span, t],
    i.e. the turn made between their midpoints; the watch's mean yaw rate there (0.5-s samples) is
    the same quantity.
    """
    return -span_s + np.arange(-0.5 * span_s + 0.25, 0.5 * span_s, 0.5)


def _first(x):
    return x[0]


def track_motion(history: list[tuple[float, float, float]], t_s: float, span_s: float,
                 moving_m_s: float) -> tuple[float, float, float, float]:
    """(speed m/s, turn rate deg/s, speed change m/s, direction deg) of a ground track at t, from its
    (t, e, n) history.

    Speed over [t - span, t]; the turn is the change of direction of travel from [t - 2 span, t - span]
    to [t - span, t] over one span (NaN unless both spans move faster than `moving_m_s`); the speed
    change compares the same two spans; the direction of travel is the last span's (NaN unless it
    moves). NaN where the history does not reach.
    """
    i = bisect.bisect_right(history, t_s + 1e-9, key=_first) - 1
    if i < 1 or abs(history[i][0] - t_s) > 0.6:
        return math.nan, math.nan, math.nan, math.nan
    j = bisect.bisect_left(history, t_s - span_s - 1e-9, key=_first)
    k = bisect.bisect_left(history, t_s - 2 * span_s - 1e-9, key=_first)
    nan = math.nan

    def vel(a: int, b: int) -> tuple[float, float]:
        dt = history[b][0] - history[a][0]
        if b <= a or dt < 0.5 * span_s:
            return nan, nan
        de, dn = history[b][1] - history[a][1], history[b][2] - history[a][2]
        return math.hypot(de, dn) / dt, math.degrees(math.atan2(de, dn))

    speed, head = vel(j, i)
    speed0, head0 = vel(k, j)
    turn = nan
    if speed > moving_m_s and speed0 > moving_m_s:
        turn = ((head - head0 + 180.0) % 360.0 - 180.0) / span_s
    return speed, turn, speed - speed0, head if speed > moving_m_s else nan


@dataclass(frozen=True, eq=False)
class LRTable:
    """log p(v, w | same person) / p(v, w | two people) on a grid of bins; 0 outside what it saw."""

    name: str
    v_edges: tuple[float, ...]
    w_edges: tuple[float, ...]
    log_lr: np.ndarray  # (len(v_edges) + 1, len(w_edges) + 1)
    weight: float = 1.0
    n_same: int = 0
    n_diff: int = 0

    def __call__(self, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Tempered log ratios of feature pairs (broadcast); 0 where either side is NaN."""
        v, w = np.broadcast_arrays(np.asarray(v, float), np.asarray(w, float))
        cell = self.log_lr[np.searchsorted(self.v_edges, np.nan_to_num(v)),
                           np.searchsorted(self.w_edges, np.nan_to_num(w))]
        return np.where(np.isfinite(v) & np.isfinite(w), self.weight * cell, 0.0)

    def to_json(self) -> dict:
        return {"name": self.name, "v_edges": list(self.v_edges), "w_edges": list(self.w_edges),
                "log_lr": np.round(self.log_lr, 4).tolist(), "weight": self.weight,
                "n_same": self.n_same, "n_diff": self.n_diff}

    @classmethod
    def from_json(cls, d: dict) -> "LRTable":
        t = np.asarray(d["log_lr"], float)
        if t.shape != (len(d["v_edges"]) + 1, len(d["w_edges"]) + 1) or not np.isfinite(t).all():
            raise ValueError(f"motion term {d.get('name')!r}: log_lr must be finite, one more row/column than edges")
        return cls(d["name"], tuple(d["v_edges"]), tuple(d["w_edges"]), t, float(d.get("weight", 1.0)),
                   int(d.get("n_same", 0)), int(d.get("n_diff", 0)))


def fit_table(name: str, same: tuple[np.ndarray, np.ndarray], diff: tuple[np.ndarray, np.ndarray], *,
              edges: tuple[tuple[float, ...], tuple[float, ...]] | None = None, alpha: float = 2.0,
              cap_nats: float = 2.5, weight: float = 1.0) -> LRTable:
    """Learn a term's table from (track feature, watch feature) pairs of one person and of two."""
    ve, we = edges if edges is not None else EDGES[name]
    shape = (len(ve) + 1, len(we) + 1)

    def hist(v, w):
        v, w = np.asarray(v, float), np.asarray(w, float)
        ok = np.isfinite(v) & np.isfinite(w)
        h = np.zeros(shape)
        np.add.at(h, (np.searchsorted(ve, v[ok]), np.searchsorted(we, w[ok])), 1.0)
        return h

    hs, hd = hist(*same), hist(*diff)
    if hs.sum() == 0 or hd.sum() == 0:
        raise ValueError(f"motion term {name!r}: no usable pairs to learn from")
    # the same prior mass in every cell on both sides: a rare cell's ratio tends to 1, not to noise
    ps = (hs + alpha) / (hs.sum() + alpha * hs.size)
    pd = (hd + alpha) / (hd.sum() + alpha * hd.size)
    t = np.clip(np.log(ps / pd), -cap_nats, cap_nats)
    return LRTable(name, tuple(ve), tuple(we), t, float(weight), int(hs.sum()), int(hd.sum()))


@dataclass(frozen=True, eq=False)
class MotionTerms:
    """The learned tables a matcher uses, and the track features' span and moving threshold."""

    tables: tuple[LRTable, ...]
    span_s: float = 1.0
    moving_m_s: float = 0.4

    def __post_init__(self) -> None:
        for t in self.tables:
            if t.name not in TERMS:
                raise ValueError(f"unknown motion term {t.name!r} (valid: {', '.join(TERMS)})")
        if not self.span_s > 0:
            raise ValueError("span_s must be > 0")

    def only(self, names: set[str] | list[str], weight: float | None = None) -> "MotionTerms":
        """The same terms restricted to `names` (and, given, all at one weight)."""
        keep = tuple(t if weight is None else LRTable(t.name, t.v_edges, t.w_edges, t.log_lr, weight,
                                                       t.n_same, t.n_diff)
                     for t in self.tables if t.name in names)
        return MotionTerms(keep, self.span_s, self.moving_m_s)

    def table(self, name: str) -> LRTable | None:
        return next((t for t in self.tables if t.name == name), None)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps({"span_s": self.span_s, "moving_m_s": self.moving_m_s,
                                          "tables": [t.to_json() for t in self.tables]}, indent=1))

    @classmethod
    def load(cls, path: str | Path) -> "MotionTerms":
        d = json.loads(Path(path).read_text())
        return cls(tuple(LRTable.from_json(t) for t in d["tables"]), float(d["span_s"]), float(d["moving_m_s"]))


class MotionEvidence:
    """A matcher's motion terms: the watches' energy and yaw-rate samples, and one step's log ratios.

    The host matcher (aerotag's family) gives its watch store (for the clock offsets and horizon),
    its lag grid and tolerance, and its tracks' ground histories.
    """

    def __init__(self, terms: MotionTerms, store_cls) -> None:
        self.terms = terms
        self._acc, self._yaw = store_cls(), store_cls()

    def add_watch(self) -> None:
        self._acc.add_watch()
        self._yaw.add_watch()

    def add(self, w: int, obs) -> None:
        if obs.acc_lin_m_s2 is not None:
            self._acc.add(w, obs.t_s, None, obs.acc_lin_m_s2)
        if obs.yaw_rate_deg_s is not None:
            if not math.isfinite(obs.yaw_rate_deg_s):
                raise ValueError(f"watch {obs.watch_id}: yaw_rate_deg_s must be finite")
            self._yaw.add(w, obs.t_s, None, obs.yaw_rate_deg_s)

    def log_lr(self, t_s: float, histories: list, lags: np.ndarray, lag_cells: np.ndarray, store,
               tol_s: float) -> np.ndarray:
        """(a, W) summed tempered log ratios of the step's tracks against every watch at its lag cell."""
        a, nw = lag_cells.shape
        out = np.zeros((a, nw))
        if not self.terms.tables or nw == 0:
            return out
        sp = self.terms.span_s
        feats = np.array([track_motion(h, t_s, sp, self.terms.moving_m_s) for h in histories]).reshape(a, 4)
        for s in (self._acc, self._yaw):
            s.offset[:len(store.offset)] = store.offset
            s.horizon = store.horizon
        cols = np.arange(nw)[None, :]

        def at(s, dt):  # (a, W): each watch's sample at t + dt + the pair's lag
            return s.lookup(t_s + dt + lags, tol_s)[..., -1][cols, lag_cells]

        need = {t.name for t in self.terms.tables}
        if "moving" in need or "onset" in need:
            acc_now = at(self._acc, -0.5 * sp)
        for t in self.terms.tables:
            if t.name == "moving":
                out += t(feats[:, :1], acc_now)
            elif t.name == "turn":
                yaw = np.stack([at(self._yaw, d) for d in yaw_offsets_s(sp)])
                seen = np.isfinite(yaw).sum(axis=0)
                mean = np.where(seen > 0, np.nansum(yaw, axis=0) / np.maximum(seen, 1), np.nan)
                out += t(feats[:, 1:2], mean)
            elif t.name == "onset":
                out += t(feats[:, 2:3], acc_now - at(self._acc, -1.5 * sp))
            else:
                out += t(heading_diff(at(store, -0.5 * sp), feats[:, 3:4]), 0.0)
        return out
