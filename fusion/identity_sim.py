"""The data-fusion simulator (first paper, §IV-C, Table VII) and the harder settings beyond it.

The paper states only: 5 minutes, 4 to 10 persons, 4 postures (stand, walk, jump, fall), and noise as
"the mismatch percentage in the sequences of video and sensor data". What it leaves open is filled in
here and documented in docs/fusion.md:
- one posture label per person per second on each side (the paper's posture stages emit windows);
- each person holds a posture for a whole number of seconds drawn uniformly from 1..5, then changes to
  one of the other three, uniformly (so people often share a posture, the paper's "same actions");
- noise p: each watch label is replaced, with probability p, by a different posture drawn uniformly
  (so video and watch sequences mismatch at rate p); every person wears a watch, everyone is in view
  from start to end, one track id per person, clocks in sync.
Harder settings add, each optional: noise split across both sides, tracker fragmentations (new id),
identity swaps between the two closest people, occlusion gaps that end with a new id, people without
a watch, watches whose wearer never enters the view, watch clock offsets and drift, soft posture
probabilities, and ground positions / watch motion features for the trajectory cues.

Everything is seeded and pure: `simulate(setting, seed)` returns the observation stream (in the
order a station would see it: sorted by each line's own clock) and the ground truth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from fusion.identity import VideoObs, WatchObs, make_matcher
from fusion.identity_family import persistent_postures, run_errors
from fusion.steps import feed
from fusion.types import POSTURES

WALK = POSTURES.index("walk")


@dataclass(frozen=True)
class SimSetting:
    name: str = "paper"
    n_persons: int = 4
    noise: float = 0.0
    duration_s: float = 300.0
    step_s: float = 1.0
    dwell_s: tuple[int, int] = (1, 5)
    short_dwell_s: tuple[float, float] | None = None  # set: dwell_s is stand/walk's, this jump/fall's
    error_run_s: float = 0.0  # > step_s: posture errors come in runs of this mean length
    split_noise: bool = False  # noise on both sides (p/2 each) instead of the watch side only
    no_watch_frac: float = 0.0
    absent_watches: int = 0
    fragment_per_min: float = 0.0  # per person: the tracker restarts the id
    swap_prob: float = 0.0  # per step, per pair of visible people closer than swap_radius_m: ids swap
    swap_radius_m: float = 1.0
    occlusion_per_min: float = 0.0  # per person: out of view for occlusion_s, then a new id
    occlusion_s: tuple[float, float] = (2.0, 8.0)
    clock_offset_s: float = 0.0  # each watch's offset ~ U(-x, x)
    drift_ppm: float = 0.0  # each watch's rate error ~ U(-x, x) parts per million
    soft: bool = False
    motion: bool = False
    area_m: float | None = None  # side of the square ground; None: 90 m^2 per person (constant density)
    position_noise_m: float = 0.3

    def with_(self, **kw) -> "SimSetting":
        return replace(self, **kw)


@dataclass
class SimRun:
    setting: SimSetting
    seed: int
    events: list[VideoObs | WatchObs]
    truth_person: dict[tuple[float, str], int]  # (t, track) -> person
    person_watch: dict[int, str | None]
    video_count: int = 0
    offsets_s: dict[str, float] = field(default_factory=dict)
    n_swaps: int = 0
    n_tracks: int = 0


def _postures(rng, n_steps: int, dwell: tuple[int, int]) -> np.ndarray:
    out = np.empty(n_steps, int)
    k, cur = 0, int(rng.integers(len(POSTURES)))
    while k < n_steps:
        d = int(rng.integers(dwell[0], dwell[1] + 1))
        out[k:k + d] = cur
        k += d
        cur = int((cur + rng.integers(1, len(POSTURES))) % len(POSTURES))
    return out


def _corrupt(rng, labels: np.ndarray, p: float, run_steps: float = 1.0) -> np.ndarray:
    if run_steps > 1.0:
        return run_errors(rng, labels, p, run_steps)
    flip = rng.random(len(labels)) < p
    out = labels.copy()
    out[flip] = (labels[flip] + rng.integers(1, len(POSTURES), flip.sum())) % len(POSTURES)
    return out


def _probs(rng, observed: int, true: int) -> tuple[float, ...]:
    """A classifier's posterior: peaked on what it saw, the true class often runner-up when wrong."""
    logits = rng.normal(0.0, 0.7, len(POSTURES))
    logits[observed] += 2.5
    if observed != true:
        logits[true] += 1.0
    e = np.exp(logits - logits.max())
    return tuple(float(x) for x in e / e.sum())


def _walk(rng, post: np.ndarray, area: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Ground positions (n, 2) and body headings (n,) in degrees from a posture sequence."""
    n = len(post)
    pos = np.empty((n, 2))
    head = np.empty(n)
    p = rng.uniform(0, area, 2)
    h = rng.uniform(0, 360)
    speed = rng.normal(1.3, 0.15)
    for k in range(n):
        if post[k] == WALK:
            h = (h + rng.normal(0, 25) * dt) % 360
            step = speed * dt * np.array([math.sin(math.radians(h)), math.cos(math.radians(h))])
            nxt = p + step
            if not (0 <= nxt[0] <= area and 0 <= nxt[1] <= area):
                h = (h + 180 + rng.normal(0, 30)) % 360
                nxt = np.clip(p, 0, area)
            p = nxt
        pos[k], head[k] = p, h
    return pos, head


def _acc_lin(rng, posture: int) -> float:
    mean, sd = {"stand": (0.15, 0.1), "walk": (1.5, 0.4), "jump": (6.0, 1.5), "fall": (4.0, 2.0)}[
        POSTURES[posture]]
    return float(abs(rng.normal(mean, sd)))


def simulate(s: SimSetting, seed: int) -> SimRun:
    rng = np.random.default_rng(seed)
    n_steps = int(round(s.duration_s / s.step_s))
    n_people = s.n_persons + s.absent_watches  # the absent ones are never in view
    true = np.stack([_postures(rng, n_steps, s.dwell_s) if s.short_dwell_s is None else
                     persistent_postures(rng, n_steps, s.step_s, s.dwell_s, s.short_dwell_s)
                     for _ in range(n_people)])
    area = s.area_m if s.area_m is not None else math.sqrt(90.0 * s.n_persons)
    walks = [_walk(rng, true[i], area, s.step_s) for i in range(n_people)]
    n_without = int(round(s.no_watch_frac * s.n_persons))
    wearers = list(rng.permutation(s.n_persons)[n_without:]) + list(range(s.n_persons, n_people))
    ids = [f"w{k:02d}" for k in rng.permutation(len(wearers))]
    person_watch: dict[int, str | None] = {i: None for i in range(n_people)}
    for person, wid in zip(wearers, ids):
        person_watch[int(person)] = wid
    p_video = s.noise / 2 if s.split_noise else 0.0
    p_watch = s.noise / 2 if s.split_noise else s.noise
    video_lab = np.stack([_corrupt(rng, true[i], p_video, s.error_run_s / s.step_s) for i in range(n_people)])
    events: list[tuple[float, int, object]] = []
    truth: dict[tuple[float, str], int] = {}

    # ---- video: track ids, fragmentations, swaps, occlusions
    next_id = [0]

    def new_id() -> str:
        next_id[0] += 1
        return f"v{next_id[0]}"

    cur = [new_id() for _ in range(s.n_persons)]
    n_swaps = [0]
    hidden_until = np.full(s.n_persons, -1)
    per_step = s.step_s / 60.0
    for k in range(n_steps):
        t = round(k * s.step_s, 6)
        for i in range(s.n_persons):
            if hidden_until[i] >= k:
                continue
            if hidden_until[i] == k - 1 and k > 0 and hidden_until[i] >= 0:
                cur[i] = new_id()  # re-entry after an occlusion
                hidden_until[i] = -1
            if rng.random() < s.occlusion_per_min * per_step:
                hidden_until[i] = k + int(math.ceil(rng.uniform(*s.occlusion_s) / s.step_s)) - 1
                continue
            if rng.random() < s.fragment_per_min * per_step:
                cur[i] = new_id()
        if s.swap_prob:
            vis = [i for i in range(s.n_persons) if hidden_until[i] < k]
            if len(vis) >= 2:
                pos = np.array([walks[i][0][k] for i in vis])
                d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
                close = np.argwhere(np.triu(d < s.swap_radius_m, 1))
                swapped: set[int] = set()
                for a, b in close[rng.permutation(len(close))]:
                    if a in swapped or b in swapped or rng.random() >= s.swap_prob:
                        continue
                    swapped |= {int(a), int(b)}
                    cur[vis[a]], cur[vis[b]] = cur[vis[b]], cur[vis[a]]
                    n_swaps[0] += 1
        for i in range(s.n_persons):
            if hidden_until[i] >= k:
                continue
            lab = int(video_lab[i, k])
            en = None
            if s.motion:
                en = tuple(float(x) for x in walks[i][0][k] + rng.normal(0, s.position_noise_m, 2))
            o = VideoObs(t, cur[i], POSTURES[lab], _probs(rng, lab, int(true[i, k])) if s.soft else (), en)
            events.append((t, 1, o))
            truth[(t, cur[i])] = i

    # ---- watches: own clock, own phase, own noise
    offsets: dict[str, float] = {}
    for person, wid in person_watch.items():
        if wid is None:
            continue
        off = float(rng.uniform(-s.clock_offset_s, s.clock_offset_s)) if s.clock_offset_s else 0.0
        drift = float(rng.uniform(-s.drift_ppm, s.drift_ppm)) * 1e-6 if s.drift_ppm else 0.0
        phase = float(rng.uniform(0, s.step_s)) if s.clock_offset_s or s.drift_ppm else 0.0
        offsets[wid] = off
        tw = np.arange(n_steps) * s.step_s + phase + off
        ts = (tw - off) / (1 + drift)  # the station time each watch sample describes
        idx = np.clip(np.floor(ts / s.step_s + 1e-9).astype(int), 0, n_steps - 1)
        lab = _corrupt(rng, true[person, idx], p_watch, s.error_run_s / s.step_s)
        for j in range(n_steps):
            kw = {}
            if s.motion:
                kk = idx[j]
                kw = dict(acc_lin_m_s2=_acc_lin(rng, int(true[person, kk])),
                          heading_deg=float((walks[person][1][kk] + rng.normal(0, 10)) % 360))
            o = WatchObs(round(float(tw[j]), 6), wid, POSTURES[int(lab[j])],
                         _probs(rng, int(lab[j]), int(true[person, idx[j]])) if s.soft else (), **kw)
            events.append((o.t_s, 0, o))
    events.sort(key=lambda e: (e[0], e[1]))
    run = SimRun(s, seed, [e[2] for e in events], truth, person_watch, offsets_s=offsets,
                 n_swaps=n_swaps[0], n_tracks=next_id[0])
    run.video_count = len(truth)
    return run


# ---------------------------------------------------------------- running and scoring

def run_matcher(method: str, events: list, *, tagged_only: bool = False,
                **options) -> list[tuple[float, str, str | None, float]]:
    """Feed an observation stream to a matcher; one (t, track, watch, confidence) per video obs.
    The watch is the tag's, tentative ones included (the page shows them with a "?"); with
    `tagged_only` a tentative tag counts as no watch, as `gcs bench demo` counts tags."""
    return [(step.t_s, o.track_id,
             tags[o.track_id].watch_id if not tagged_only or tags[o.track_id].state == "tagged" else None,
             tags[o.track_id].confidence)
            for step, tags in feed(make_matcher(method, **options), events) for o in step.obs]


@dataclass
class Score:
    mota: float  # the paper's: correct identifications / all, over every video observation
    idf1: float
    person_recall_median: float
    person_recall_min: float
    first_correct_median_s: float  # per person with a watch, from first sight; inf if never
    first_correct_max_s: float
    n_obs: int
    curve_t: np.ndarray  # cumulative MOTA at each second (Fig. 10)
    curve_mota: np.ndarray
    watchless_given: float = float("nan")  # share of the watchless people's observations given a watch


def score(run: SimRun, tags: list[tuple[float, str, str | None, float]]) -> Score:
    correct = tp = fp = fn = 0
    per_person: dict[int, list[int]] = {}
    first_seen: dict[int, float] = {}
    first_ok: dict[int, float] = {}
    times, oks = [], []
    n_watchless = given = 0
    for t, track, watch, _ in tags:
        person = run.truth_person[(t, track)]
        want = run.person_watch[person]
        ok = watch == want
        if want is None:
            n_watchless += 1
            given += watch is not None
        correct += ok
        if want is not None:
            tp += ok
            fn += not ok
            first_seen.setdefault(person, t)
            if ok:
                first_ok.setdefault(person, t)
        if watch is not None and not ok:
            fp += 1
        per_person.setdefault(person, [0, 0])
        per_person[person][0] += ok
        per_person[person][1] += 1
        times.append(t)
        oks.append(ok)
    n = len(tags)
    recalls = [a / b for a, b in per_person.values()]
    delays = [first_ok.get(p, math.inf) - t0 for p, t0 in first_seen.items()]
    times_a = np.asarray(times)
    oks_a = np.asarray(oks, float)
    grid = np.arange(1.0, run.setting.duration_s + 1e-9, 1.0)
    upto = np.searchsorted(times_a, grid, side="right")
    cum = np.cumsum(oks_a)
    curve = np.where(upto > 0, cum[np.maximum(upto - 1, 0)] / np.maximum(upto, 1), np.nan)
    return Score(mota=correct / n if n else float("nan"),
                 idf1=2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 1.0,
                 person_recall_median=float(np.median(recalls)) if recalls else float("nan"),
                 person_recall_min=float(np.min(recalls)) if recalls else float("nan"),
                 first_correct_median_s=float(np.median(delays)) if delays else float("nan"),
                 first_correct_max_s=float(np.max(delays)) if delays else float("nan"),
                 n_obs=n, curve_t=grid, curve_mota=curve,
                 watchless_given=given / n_watchless if n_watchless else float("nan"))


def event_dict(o: VideoObs | WatchObs) -> dict:
    """One observation as a `gcs fuse` input line (see docs/fusion.md)."""
    d: dict = {"t": o.t_s, "src": "video" if isinstance(o, VideoObs) else "watch",
               "id": o.track_id if isinstance(o, VideoObs) else o.watch_id, "posture": o.posture}
    if o.probs:
        d["probs"] = {k: round(v, 4) for k, v in zip(POSTURES, o.probs)}
    if isinstance(o, VideoObs) and o.en_m is not None:
        d["en"] = [round(o.en_m[0], 3), round(o.en_m[1], 3)]
    if isinstance(o, WatchObs):
        if o.acc_lin_m_s2 is not None:
            d["acc_lin"] = round(o.acc_lin_m_s2, 3)
        if o.heading_deg is not None:
            d["heading"] = round(o.heading_deg, 2)
    return d
