"""Data sets for the posture models: real HAPT windows and simulated IMU windows / skeleton sequences,
split by subject (never by random window) so that evaluation sees people the model never saw."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusion.types import POSTURES

# HAPT subjects held out: test every 5th, validate on three others, train on the remaining 21.
HAPT_TEST_SUBJECTS = (5, 10, 15, 20, 25, 30)
HAPT_VAL_SUBJECTS = (3, 13, 23)


class DataUnavailable(RuntimeError):
    pass


@dataclass
class Split:
    """Windows x (n, ...) with labels y (n,) index into POSTURES, made of named parts (hapt, sim)."""

    name: str
    x: np.ndarray
    y: np.ndarray
    group: np.ndarray  # subject / person id per window
    part: np.ndarray  # part name per window
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(len(self.y))

    def parts(self) -> list["Split"]:
        return [self.select(self.part == p, p) for p in dict.fromkeys(self.part.tolist())]

    def select(self, mask: np.ndarray, name: str | None = None) -> "Split":
        return Split(name or self.name, self.x[mask], self.y[mask], self.group[mask], self.part[mask])

    def describe(self) -> dict:
        d = {}
        for p in self.parts():
            d[p.name] = {"windows": len(p), "groups": sorted(set(p.group.tolist())),
                         "classes": dict(zip(POSTURES, np.bincount(p.y, minlength=len(POSTURES)).tolist()))}
        return d

    @staticmethod
    def concat(name: str, splits: list["Split"]) -> "Split":
        splits = [s for s in splits if len(s)]
        if not splits:
            raise DataUnavailable(f"{name}: no windows")
        return Split(name, np.concatenate([s.x for s in splits]), np.concatenate([s.y for s in splits]),
                     np.concatenate([s.group for s in splits]), np.concatenate([s.part for s in splits]))

    def subsample(self, n: int, rng: np.random.Generator) -> "Split":
        if len(self) <= n:
            return self
        idx = np.sort(rng.choice(len(self), n, replace=False))
        return Split(self.name, self.x[idx], self.y[idx], self.group[idx], self.part[idx])


# ---------------------------------------------------------------- watch

def hapt_watch_windows(*, hop_s: float = 1.0):
    from gcs.lab.hapt import load_recordings, windows

    return windows(load_recordings(), hop_s=hop_s)


def still_not_lying(y: np.ndarray) -> np.ndarray:
    """Watch labels: lying counts as still (`stand`). A wrist at rest cannot tell lying on a bed from
    a forearm on a table; lying *after a fall* is the impact detector's (fusion.wrist_fall)."""
    y = np.asarray(y, np.int64).copy()
    y[y == POSTURES.index("fall")] = POSTURES.index("stand")
    return y


def _hapt_split(w, subjects, name: str) -> Split:
    m = np.isin(w.subject, subjects) & (w.label >= 0)
    x = np.concatenate([w.acc_m_s2[m], w.gyro_rad_s[m]], 2)
    return Split(name, x, still_not_lying(w.label[m]), w.subject[m].astype(np.int64),
                 np.full(int(m.sum()), "hapt"))


def hapt_other(w) -> Split:
    """Lie and transition windows of the test subjects: what the model says on postures it lacks."""
    m = np.isin(w.subject, HAPT_TEST_SUBJECTS) & (w.label < 0)
    x = np.concatenate([w.acc_m_s2[m], w.gyro_rad_s[m]], 2)
    return Split("hapt_other", x, np.zeros(int(m.sum()), np.int64), w.subject[m].astype(np.int64),
                 np.full(int(m.sum()), "hapt_other"))


WATCH_LABEL_TAIL_S = 2.0  # a watch window's label: the posture of its last 2 s (None: pure windows only)


def sim_watch_windows(people: range, *, seed: int, seconds_per_posture: float = 60.0, hop_s: float = 1.0,
                      label_tail_s: float | None = WATCH_LABEL_TAIL_S) -> Split:
    """Simulated wrist IMU windows (6 s at 20 Hz) of stand / walk / jump and lying still after a fall
    (labelled stand: still_not_lying) from drivers/sim (sim_watch_stream).

    Each window is labelled by what the wearer does in its last `label_tail_s` (a window whose first
    seconds hold a jump and whose end is standing is *stand*): the station stamps a classification
    with its window's newest sample, and the video side says what the person does then. With
    `label_tail_s=None` only windows of one posture throughout are kept (a model trained on those
    said *jump* for 8 s around a series of three jumps in the demo: docs/posture.md)."""
    from fusion.watch_posture import WINDOW_RATE_HZ, WINDOW_SAMPLES

    xs, ys, gs = [], [], []
    for person in people:
        acc, gyro, posture, activity = sim_watch_stream(person, seed=seed, seconds_per_posture=seconds_per_posture)
        n = len(acc)
        idx = posture_index_per_sample(posture, WINDOW_RATE_HZ)
        # lying still is still (still_not_lying); the falling itself keeps its label, so a window
        # whose end holds the fall is mixed and left out: the network learns how the wrist moves,
        # the fall is fusion.wrist_fall's
        idx[activity == "lie"] = POSTURES.index("stand")
        starts = np.arange(0, n - WINDOW_SAMPLES + 1, max(1, int(round(hop_s * WINDOW_RATE_HZ))))
        tail = None if label_tail_s is None else int(round(label_tail_s * WINDOW_RATE_HZ))
        labels = window_labels(idx, starts, WINDOW_SAMPLES, tail=tail)
        for s0, lab in zip(starts, labels):
            if lab < 0:
                continue
            xs.append(np.concatenate([acc[s0:s0 + WINDOW_SAMPLES], gyro[s0:s0 + WINDOW_SAMPLES]], 1))
            ys.append(lab)
            gs.append(person)
    if not xs:
        raise DataUnavailable("no simulated IMU windows")
    return Split("sim", np.stack(xs).astype(np.float32), np.array(ys, np.int64), np.array(gs, np.int64),
                 np.full(len(ys), "sim"))


def sim_watch_stream(person: int, *, seed: int, seconds_per_posture: float = 60.0):
    """Simulated person `person`'s whole watch stream at 20 Hz: (acc (n, 3), gyro (n, 3), posture
    (n,) and activity (n,) names per sample). The watch is on a random wrist at its own rate (20,
    25, 50 or 100 Hz), noise and bias, resampled to 20 Hz."""
    try:
        from drivers.sim.imu import Impairments, watch_imu
    except ImportError as e:
        raise DataUnavailable(f"the simulator's IMU synthesis is not available ({e})") from None
    from fusion.watch_posture import WINDOW_RATE_HZ, resample

    r = np.random.default_rng([seed, person, 4])
    motion = simulate(person, seed, seconds_per_posture=seconds_per_posture)
    imp = Impairments(rate_hz=float(r.choice([20.0, 25.0, 50.0, 100.0])),
                      acc_noise_m_s2=float(r.uniform(0.01, 0.08)), gyro_noise_rad_s=float(r.uniform(0.002, 0.01)),
                      acc_bias_m_s2=float(r.uniform(0.0, 0.15)), gyro_bias_rad_s=float(r.uniform(0.0, 0.01)),
                      jitter_s=float(r.uniform(0.0, 0.003)))
    stream = watch_imu(motion, str(r.choice(["left", "right"])), imp, watch_id=f"p{person}",
                       seed=int(seed * 1000 + person))
    acc = resample(stream.acc_m_s2, stream.rate_hz, WINDOW_RATE_HZ)
    gyro = resample(stream.gyro_rad_s, stream.rate_hz, WINDOW_RATE_HZ)
    n = min(len(acc), len(gyro))
    t20 = stream.t_true_s[0] + np.arange(n) / WINDOW_RATE_HZ
    k = np.clip(np.round((t20 - motion.t0_s) * motion.rate_hz).astype(int), 0, motion.n - 1)
    return acc[:n], gyro[:n], motion.posture[k], motion.activity[k]


SIM_TRAIN_PEOPLE = range(0, 16)
SIM_VAL_PEOPLE = range(16, 20)
SIM_TEST_PEOPLE = range(20, 26)


def watch_splits(source: str, *, seed: int = 0, tiny: bool = False) -> tuple[Split, Split, Split]:
    """(train, validation, test) for `source` in hapt / sim / both. The test split always holds both
    parts that are available, so train-on-one / test-on-other is visible in the results."""
    rng = np.random.default_rng(seed)
    parts: dict[str, list[Split]] = {"train": [], "val": [], "test": []}
    w = hapt_watch_windows(hop_s=2.0)  # 6 s windows every 2 s: neighbours share 4 s already
    hapt = {"train": _hapt_split(w, [s for s in range(1, 31) if s not in HAPT_TEST_SUBJECTS + HAPT_VAL_SUBJECTS], "train"),
            "val": _hapt_split(w, HAPT_VAL_SUBJECTS, "val"), "test": _hapt_split(w, HAPT_TEST_SUBJECTS, "test")}
    try:
        secs = 20.0 if tiny else 60.0
        sim = {"train": sim_watch_windows(SIM_TRAIN_PEOPLE if not tiny else range(0, 4), seed=seed, seconds_per_posture=secs),
               "val": sim_watch_windows(SIM_VAL_PEOPLE if not tiny else range(16, 17), seed=seed, seconds_per_posture=secs),
               "test": sim_watch_windows(SIM_TEST_PEOPLE if not tiny else range(20, 22), seed=seed, seconds_per_posture=secs)}
    except DataUnavailable:
        if source != "hapt":
            raise
        sim = None
    for k in parts:
        if source in ("hapt", "both") or k == "test":
            parts[k].append(hapt[k])
        if sim is not None and (source in ("sim", "both") or k == "test"):
            parts[k].append(sim[k])
    out = [Split.concat(k, v) for k, v in parts.items()]
    if tiny:
        out = [out[0].subsample(400, rng), out[1].subsample(150, rng), out[2].subsample(300, rng)]
    return out[0], out[1], out[2]


# ---------------------------------------------------------------- simulated people

def person_body(person: int, seed: int):
    """A reproducible build and gait for simulated person `person`."""
    from drivers.sim.human import Body

    r = np.random.default_rng([seed, person, 1])
    return Body(height_m=float(r.uniform(1.5, 1.95)), speed_m_s=float(r.uniform(0.6, 1.6)),
                gait_hz=float(r.uniform(0.7, 1.1)), jump_speed_m_s=float(r.uniform(1.6, 2.6)),
                arm_swing=float(r.uniform(0.4, 1.0)))


def person_script(person: int, seed: int, *, seconds_per_posture: float):
    """A shuffled script with about `seconds_per_posture` of each of stand, walk, jump, fall(+lie)."""
    from drivers.sim import human as H

    r = np.random.default_rng([seed, person, 2])
    blocks: list[list] = []
    pos = np.zeros(2)
    budget = {"stand": seconds_per_posture, "walk": seconds_per_posture, "jump": seconds_per_posture,
              "fall": seconds_per_posture}
    while any(v > 0 for v in budget.values()):
        kind = r.choice([k for k, v in budget.items() if v > 0])
        if kind == "stand":
            d = float(r.uniform(4, 12))
            blocks.append([H.stand(d)])
        elif kind == "walk":
            pts = []
            d = 0.0
            for _ in range(int(r.integers(2, 5))):
                nxt = pos + r.uniform(-12, 12, 2)
                d += float(np.hypot(*(nxt - pos))) / 1.2
                pos = nxt
                pts.append((float(pos[0]), float(pos[1])))
            blocks.append([H.walk(*pts)])
        elif kind == "jump":
            c = int(r.integers(4, 10))
            d = 1.4 * c
            blocks.append([H.jump(c)])
        else:
            d = float(r.uniform(5, 12))
            blocks.append([H.fall(), H.lie(d), H.getup(), H.stand(float(r.uniform(1, 3)))])
            d += 1.5
        budget[kind] -= d
    script = [H.stand(float(r.uniform(2, 5)))]
    for b in blocks:
        script += b
    return script


def simulate(person: int, seed: int, *, seconds_per_posture: float, rate_hz: float = 100.0):
    from drivers.sim.human import simulate_person

    return simulate_person(person_script(person, seed, seconds_per_posture=seconds_per_posture),
                           body=person_body(person, seed), rate_hz=rate_hz, seed=int(seed * 1000 + person),
                           heading_deg=float(np.random.default_rng([seed, person, 3]).uniform(0, 360)))


def posture_index_per_sample(posture: np.ndarray, rate_hz: float) -> np.ndarray:
    """Posture labels (strings) -> indices (-1 for unknown), with the short stand phases inside a
    series of jumps (crouch, recovery) closed into the jump: a jumping person is jumping."""
    idx = np.array([POSTURES.index(p) if p in POSTURES else -1 for p in posture], np.int64)
    jump, stand = POSTURES.index("jump"), POSTURES.index("stand")
    gap = int(round(1.2 * rate_hz))
    where = np.flatnonzero(idx == jump)
    for a, b in zip(where[:-1], where[1:]):
        if 1 < b - a <= gap and (idx[a + 1:b] == stand).all():
            idx[a + 1:b] = jump
    # the crouch before the first jump and the recovery after the last belong to the jumping too
    pad = int(round(0.6 * rate_hz))
    near = np.convolve((idx == jump).astype(float), np.ones(2 * pad + 1), mode="same") > 0
    idx[near & (idx == stand)] = jump
    return idx


def window_labels(idx: np.ndarray, starts: np.ndarray, length: int, purity: float = 0.9,
                  tail: int | None = None) -> np.ndarray:
    """Label of each window [s, s+length): the posture of at least `purity` of its samples, else -1.
    With `tail`, of its last `tail` samples only: what the person is doing at the window's end (the
    time its classification is stamped with), whatever came before in the window."""
    k = len(POSTURES)
    onehot = np.zeros((len(idx) + 1, k), np.int64)
    onehot[1:][idx >= 0, idx[idx >= 0]] = 1
    cum = np.cumsum(onehot, 0)
    starts = np.asarray(starts)
    n = length if tail is None else min(int(tail), length)
    counts = cum[starts + length] - cum[starts + length - n]
    lab = counts.argmax(1)
    return np.where(counts.max(1) >= purity * n, lab, -1)


# ---------------------------------------------------------------- drone views of skeletons

@dataclass(frozen=True)
class View:
    altitude_m: float
    pitch_deg: float  # camera depression angle (90 = nadir)
    azimuth_deg: float  # from the person to the camera, clockwise from north
    offset_px: tuple[float, float]  # where in the image the person is, from the centre
    hfov_deg: float
    width_px: int = 1280
    height_px: int = 720
    jitter_deg: float = 0.05  # hover jitter of the camera (std of its slow pointing drift)


LOW_VIEW = {"pitch_range": (20.0, 35.0), "altitude_range": (3.0, 8.0)}  # the live demo's kind of view
LOW_VIEW_FRACTION = 0.35


def random_view(rng: np.random.Generator, *, pitch_range=(30.0, 90.0), altitude_range=(6.0, 35.0),
                low_views: float = 0.0) -> View:
    """A random drone view; with probability `low_views` a low, shallow one (3-8 m up, camera
    20-35° down: the live demo flies at 5 m, 30° down) instead of the given ranges."""
    if low_views > 0 and rng.random() < low_views:
        pitch_range, altitude_range = LOW_VIEW["pitch_range"], LOW_VIEW["altitude_range"]
    return View(altitude_m=float(rng.uniform(*altitude_range)), pitch_deg=float(rng.uniform(*pitch_range)),
                azimuth_deg=float(rng.uniform(0, 360)),
                offset_px=(float(rng.uniform(-350, 350)), float(rng.uniform(-200, 200))),
                hfov_deg=float(rng.uniform(55, 85)), jitter_deg=float(rng.uniform(0.0, 0.08)))


def hover_jitter(rng: np.random.Generator, n: int, std_deg: float, *, corr: float = 0.85) -> np.ndarray:
    """Camera pointing error (degrees) of n consecutive frames: a stabilised gimbal on a hovering
    drone drifts slowly (AR(1), frame-to-frame correlation `corr`) rather than shaking white from
    frame to frame; white jitter of the same size made standing people look like walking ones."""
    from scipy.signal import lfilter

    w = rng.normal(0, std_deg * np.sqrt(1 - corr ** 2), n)
    e0 = rng.normal(0, std_deg)
    return lfilter([1.0], [1.0, -corr], w, zi=np.array([corr * e0]))[0]


def project_window(joints_m: np.ndarray, view: View, rng: np.random.Generator) -> np.ndarray:
    """Joints (N, 17, 3) ENU metres seen from a hovering drone -> pixels (N, 17, 2).

    The camera hovers at the view's altitude and depression angle from the window's mean ground
    position; it is pointed so the person sits at `offset_px` from the image centre, with small
    per-frame jitter (hovering, gimbal)."""
    fx = (view.width_px / 2) / np.tan(np.radians(view.hfov_deg) / 2)
    centre = joints_m[:, :, :2].reshape(-1, 2).mean(0)
    pitch = np.radians(view.pitch_deg)
    ground = view.altitude_m / np.tan(pitch) if view.pitch_deg < 89.9 else 0.0
    az = np.radians(view.azimuth_deg)
    cam = np.array([centre[0] + ground * np.sin(az), centre[1] + ground * np.cos(az), view.altitude_m])
    # aim off the person by the pixel offset, plus per-frame jitter
    n = len(joints_m)
    yaw = az + np.pi + np.arctan2(-view.offset_px[0], fx) + np.radians(hover_jitter(rng, n, view.jitter_deg))
    pit = -pitch + np.arctan2(view.offset_px[1], fx) + np.radians(hover_jitter(rng, n, view.jitter_deg))
    f = np.stack([np.sin(yaw) * np.cos(pit), np.cos(yaw) * np.cos(pit), np.sin(pit)], -1)  # (N, 3)
    r = np.stack([np.cos(yaw), -np.sin(yaw), np.zeros(n)], -1)
    d = np.cross(f, r)
    p = joints_m - cam  # (N, 17, 3)
    z = np.einsum("nj,nkj->nk", f, p)
    z = np.maximum(z, 0.1)
    u = fx * np.einsum("nj,nkj->nk", r, p) / z + view.width_px / 2
    v = fx * np.einsum("nj,nkj->nk", d, p) / z + view.height_px / 2
    return np.stack([u, v], -1)


def movenet_like(px: np.ndarray, rng: np.random.Generator, *, noise: float, miss: float) -> np.ndarray:
    """Pixels (N, 17, 2) -> keypoints (N, 17, 3) with the errors of a single-person pose model run on
    a person crop: noise proportional to the person's size, joints missed (low score, position off),
    whole frames missed, occasional left/right swaps of the legs."""
    N = len(px)
    size = float(np.median(np.ptp(px, axis=1).max(-1))) + 1.0  # the person's extent in a frame
    kp = np.empty((N, 17, 3), np.float32)
    kp[..., :2] = px + rng.normal(0, noise * size, px.shape)
    score = rng.uniform(0.35, 0.95, (N, 17))
    p_miss = np.full(17, miss)
    p_miss[[9, 10, 15, 16]] *= 1.6  # wrists and ankles are missed most
    missed = rng.random((N, 17)) < p_miss
    missed |= (rng.random(N) < 0.02)[:, None]
    score[missed] = rng.uniform(0.0, 0.18, int(missed.sum()))
    kp[..., :2][missed] += rng.normal(0, 0.3 * size, (int(missed.sum()), 2))
    swap = np.flatnonzero(rng.random(N) < 0.01)
    legs_l, legs_r = [11, 13, 15], [12, 14, 16]
    kp[np.ix_(swap, legs_l + legs_r)] = kp[np.ix_(swap, legs_r + legs_l)]
    kp[..., 2] = score
    return kp


SOURCE_FPS = (7.0, 10.0, 15.0, 30.0)  # camera rates whose skeletons reach the model resampled to rate_hz


def sim_video_windows(people: range, *, seed: int, views_per_person: int, n_frames: int = 40,
                      rate_hz: float = 15.0, seconds_per_posture: float = 40.0, hop: int = 8,
                      view_seed: int = 0, pitch_range=(30.0, 90.0), altitude_range=(6.0, 35.0),
                      low_views: float = 0.0, source_fps: tuple[float, ...] = SOURCE_FPS) -> Split:
    """Skeleton windows (n, n_frames, 17, 3) of simulated people seen from random drone views.
    Every window is seen from `views_per_person` random views drawn from `view_seed` (so training
    and test views differ); labels are the windows' postures (pure windows only). Each view's camera
    runs at one of `source_fps`; its skeletons are resampled to `rate_hz` in time as the station and
    the CLI do, so the model sees the smoothing that upsampling a slow camera brings. A fraction
    `low_views` of the views are low and shallow (LOW_VIEW) whatever the ranges say.

    Keypoint noise is 0.4-2 % of the person's size per joint and frame, around the jitter of MoveNet
    Lightning on the real PETS09 people (`gcs eval posture --only real` measures it; docs/posture.md:
    more noise, or a camera that shakes from frame to frame, makes simulated people move more than
    real ones)."""
    try:
        from drivers.sim import human  # noqa: F401
    except ImportError as e:
        raise DataUnavailable(f"the simulator's human motion model is not available ({e})") from None
    from fusion.video_posture import resample_frames

    xs, ys, gs = [], [], []
    span_s = (n_frames - 1) / rate_hz
    for person in people:
        base = simulate(person, seed, seconds_per_posture=seconds_per_posture)
        for v in range(views_per_person):
            rng = np.random.default_rng([view_seed, seed, person, v])
            fps = float(rng.choice(source_fps))
            motion = base.resampled(fps)
            joints = motion.joints_m
            idx = posture_index_per_sample(motion.posture, fps)
            n_in = int(np.ceil(span_s * fps - 1e-9)) + 1
            starts = np.arange(0, len(idx) - n_in + 1, max(1, int(round(hop * fps / rate_hz))))
            labels = window_labels(idx, starts, n_in)
            for s, lab in zip(starts[labels >= 0], labels[labels >= 0]):
                view = random_view(rng, pitch_range=pitch_range, altitude_range=altitude_range, low_views=low_views)
                px = project_window(joints[s:s + n_in], view, rng)
                kp = movenet_like(px, rng, noise=float(rng.uniform(0.004, 0.02)), miss=float(rng.uniform(0.0, 0.12)))
                if n_in != n_frames or fps != rate_hz:
                    kp = resample_frames(kp[None], fps, rate_hz, n_frames)[0]
                xs.append(kp)
                ys.append(lab)
                gs.append(person)
    if not xs:
        raise DataUnavailable("no simulated video windows")
    return Split("sim_video", np.stack(xs).astype(np.float32), np.array(ys, np.int64), np.array(gs, np.int64),
                 np.full(len(ys), "sim"))


# ---------------------------------------------------------------- real keypoints: PETS09-S2L1

PETS_FPS = 7.0  # PETS09-S2L1 was filmed at 7 fps (the ground truth's walking speeds say so; the file claims 10)
PETS_FOLDS = 3  # people (gt ids) are split into folds by their rank: id rank % 3
PETS_TEST_FOLD = 0  # the committed model never sees these people
PETS_WALK_M_S, PETS_STAND_M_S = 0.6, 0.2
_COCO_MIRROR = np.array([0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15])


def pets_keypoints(threads: int = 1) -> dict:
    """MoveNet Lightning keypoints of every ground-truth box of PETS09-S2L1 (vtest.avi), cached."""
    from drivers.datasets import PETS_GT, cache_dir, vtest_avi

    cache = cache_dir("posture") / "pets09_s2l1_movenet_lightning.npz"
    if cache.is_file():
        with np.load(cache) as z:
            return {k: z[k] for k in z.files}
    from drivers.video import FileSource
    from fusion.pose import PoseEstimator

    gt = np.loadtxt(PETS_GT, delimiter=",")
    gt = gt[gt[:, 6] != 0]
    pose = PoseEstimator("lightning", threads=threads)
    kps = np.zeros((len(gt), 17, 3), np.float32)
    src = FileSource(vtest_avi())
    try:
        for i, frame in enumerate(src.frames(), start=1):
            rows = np.flatnonzero(gt[:, 0] == i)
            if len(rows):
                boxes = [(x, y, x + w, y + h) for x, y, w, h in gt[rows, 2:6]]
                kps[rows] = pose.estimate(frame.image, boxes)
    finally:
        src.close()
    out = {"frame": gt[:, 0].astype(np.int32), "id": gt[:, 1].astype(np.int32), "ground_m": gt[:, 7:9],
           "keypoints": kps}
    np.savez_compressed(cache, **out)
    return out


def pets_fold(ids: np.ndarray, all_ids: np.ndarray) -> np.ndarray:
    """The fold of each PETS person id: its rank among all ids, modulo PETS_FOLDS."""
    rank = {int(p): r for r, p in enumerate(np.unique(all_ids))}
    return np.array([rank[int(p)] % PETS_FOLDS for p in ids], np.int64)


def pets_video_windows(*, folds, n_frames: int = 40, rate_hz: float = 15.0, hop: int = 3,
                       threads: int = 1, name: str = "pets") -> Split:
    """Real skeleton windows of the PETS09-S2L1 people in `folds` (MoveNet on ground-truth boxes,
    7 fps resampled to `rate_hz`), labelled walk (ground speed > 0.6 m/s over the window) or stand
    (< 0.2 m/s) from the ground truth's ground-plane positions; in between is left out. No jumps or
    falls happen in PETS. `group` holds the person id (a fold never shares people with another)."""
    from fusion.video_posture import resample_frames

    try:
        d = pets_keypoints(threads)
    except (OSError, RuntimeError, ImportError) as e:
        raise DataUnavailable(f"PETS09 keypoints are not available ({e})") from None
    n_in = int(np.ceil((n_frames - 1) / rate_hz * PETS_FPS)) + 1
    fold = pets_fold(d["id"], d["id"])
    wins, labels, people = [], [], []
    for pid in np.unique(d["id"][np.isin(fold, list(folds))]):
        rows = np.flatnonzero(d["id"] == pid)
        rows = rows[np.argsort(d["frame"][rows])]
        fr = d["frame"][rows]
        for s in range(0, len(rows) - n_in + 1, hop):
            sl = rows[s:s + n_in]
            if fr[s + n_in - 1] - fr[s] != n_in - 1:
                continue  # not consecutive frames
            g = d["ground_m"][sl]
            speed = float(np.linalg.norm(g[-1] - g[0]) / ((n_in - 1) / PETS_FPS))
            if PETS_STAND_M_S <= speed <= PETS_WALK_M_S:
                continue
            wins.append(d["keypoints"][sl])
            labels.append(POSTURES.index("walk" if speed > PETS_WALK_M_S else "stand"))
            people.append(int(pid))
    if not wins:
        raise DataUnavailable(f"no PETS09 windows in folds {list(folds)}")
    kp = resample_frames(np.stack(wins), PETS_FPS, rate_hz, n_frames)
    return Split(name, kp.astype(np.float32), np.array(labels, np.int64), np.array(people, np.int64),
                 np.full(len(labels), name))


def mirrored(kp: np.ndarray) -> np.ndarray:
    """Keypoint windows (n, N, 17, 3) seen in a mirror: x negated, left and right joints swapped
    (the features do not depend on where the person is, so negating x is enough)."""
    out = kp[:, :, _COCO_MIRROR].copy()
    out[..., 0] *= -1
    return out


def video_splits(*, seed: int = 0, tiny: bool = False, n_frames: int = 40, rate_hz: float = 15.0,
                 train_people: int = 32, views: int = 2, test_people: int = 12,
                 pitch_range=(30.0, 90.0), altitude_range=(6.0, 35.0), low_views: float = LOW_VIEW_FRACTION,
                 real_test_fold: int | None = None, real_repeat: int = 4) -> tuple[Split, Split, Split]:
    """(train, validation, test) skeleton windows: disjoint people and independently drawn views.

    With `real_test_fold` set, the real PETS09 people of the other folds join the training split
    (each window `real_repeat` times, half of them mirrored) and those of that fold the test split
    (part "pets"); validation stays simulated so nothing of the test people steers training."""
    if tiny:
        train_people, views, test_people = 3, 1, 2
    secs = 15.0 if tiny else 40.0
    kw = dict(seed=seed, n_frames=n_frames, rate_hz=rate_hz, seconds_per_posture=secs, pitch_range=pitch_range,
              altitude_range=altitude_range, low_views=low_views)
    tr = sim_video_windows(range(100, 100 + train_people), views_per_person=views, view_seed=0, **kw)
    va = sim_video_windows(range(200, 200 + max(1, test_people // 2)), views_per_person=1, view_seed=1, **kw)
    te = sim_video_windows(range(300, 300 + test_people), views_per_person=1, view_seed=2, **kw)
    if real_test_fold is not None:
        rt = pets_video_windows(folds=[f for f in range(PETS_FOLDS) if f != real_test_fold], n_frames=n_frames,
                                rate_hz=rate_hz)
        reps = [rt if k % 2 == 0 else Split(rt.name, mirrored(rt.x), rt.y, rt.group, rt.part)
                for k in range(real_repeat)]
        tr = Split.concat(tr.name, [tr, *reps])
        te = Split.concat(te.name, [te, pets_video_windows(folds=[real_test_fold], n_frames=n_frames,
                                                           rate_hz=rate_hz)])
    return tr, va, te
