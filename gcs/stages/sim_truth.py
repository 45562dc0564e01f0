"""Simulation-only stages: the world's ground truth, to score the station end to end, and the
simulated perception (`gcs demo --perception sim`).

truth_stage
    Subscribes the world's per-frame truth (`aerotag/sim/<drone_id>/truth`, drivers/sim/zenoh_world.py)
    on the station's Zenoh session and publishes each on bus "truth" (a dict: seq, t_capture_s,
    people [{person_id, watch_id, box_xyxy, ground_en_m, visible_fraction}]). It matches every
    processed frame's tracks (bus "tracks") to the people in that same frame (by sequence number,
    box IoU >= 0.3, greedy), so each track is known to be a person, and scores the matcher's tags
    (bus "tags") against the watch that person wears. `station.state.stats["truth"]` holds the score
    (see `TruthScore.summary()`), `station.ctx.truth_score` the TruthScore itself. Per track it keeps
    a life (first and last frame matched, who it was, how purely) and per person the ids they were
    given, and why each id ended (`TruthScore.track_lives()`): where ids fragment, that says whether
    the person was out of view, still in view but lost, or handed to somebody else.

sim_perception_stage
    Instead of the CNN stack: bus "frame" (newest wins) -> drivers.sim.perception.SimPerception on
    the in-process world's truth for that frame's camera pose and capture time -> bus "tracks",
    exactly as gcs/stages/perception.py publishes them. It needs the world in this process
    (`station.ctx.sim_world`, a ZenohWorld, as `gcs demo` puts it there); it is never used
    unless asked for (`gcs demo --perception sim`), for crowds the real stack cannot run at speed.
"""
from __future__ import annotations

import asyncio
import bisect
import dataclasses
import json
import logging
import threading
import time
from collections import Counter, OrderedDict

import numpy as np

from fusion.detect import box_iou
from gcs.perception import with_ground_positions

log = logging.getLogger("gcs.stages.sim_truth")

MIN_IOU = 0.3
MIN_VISIBLE = 0.5  # a person is "in view" when at least this share of their box is seen
KEEP_FRAMES = 600  # truth messages kept for matching (40 s at 15 fps)


def match_tracks(tracks, people: list[dict], min_iou: float = MIN_IOU) -> dict[str, dict]:
    """Track id -> truth person (dict) for the tracks updated in this frame, greedy by IoU."""
    pairs = []
    for tr in tracks:
        if tr.time_since_update != 0:
            continue
        for j, p in enumerate(people):
            v = box_iou(tr.box_xyxy, p["box_xyxy"])
            if v >= min_iou:
                pairs.append((v, tr.track_id, j))
    out, used = {}, set()
    for v, tid, j in sorted(pairs, reverse=True):
        if tid in out or j in used:
            continue
        out[tid] = people[j]
        used.add(j)
    return out


class TruthScore:
    """Who each track really is, and how the tags compare (no asyncio: testable, replayable)."""

    def __init__(self) -> None:
        self.truth: OrderedDict[int, dict] = OrderedDict()
        self.person_of: dict[str, dict] = {}  # track id -> latest truth person
        self.t0: float | None = None  # station time of the first truth message
        self.frames_truth = 0
        self.frames_tracked = 0  # processed frames whose truth was known
        self.frames_unmatched = 0  # processed frames without truth (not yet arrived or lost)
        self.people_seen: set[str] = set()
        self.tracks_seen: set[str] = set()
        self.tracks_matched: set[str] = set()
        self.tag_events = 0  # "tagged" tags published
        self.tag_correct = 0
        self.tag_wrong = 0  # tagged with another watch than the person's (or a person without a watch)
        self.tag_unscored = 0  # tagged tracks not matched to a person (yet)
        self.correct_pairs: set[tuple[str, str]] = set()  # (track, watch) tagged correctly at least once
        self.wrong_pairs: set[tuple[str, str]] = set()
        self.first_correct_s: float | None = None
        self.timeline: list[tuple[float, int, int]] = []  # (t since start, correct, tagged) per tags message
        self.watchers_in_view: set[str] = set()  # watch ids of people ever matched to a track
        # ground positions of the people in view through the frame's (derived) pose: against where the
        # same foot pixel lands through the true pose (the pose's error alone), and against the world's
        # position of the person (adding the foot-point model's error)
        self.pose_ground_errors_m: list[float] = []
        self.ground_errors_m: list[float] = []
        self.frames_without_pose = 0
        # per track: [first t, last t, Counter(person -> frames)]; per person: the times of the
        # processed frames they were in view (visible >= MIN_VISIBLE), and when first seen
        self._life: dict[str, list] = {}
        self._in_view: dict[str, list[float]] = {}
        self.person_first_seen_s: dict[str, float] = {}  # station time, s since t0
        self.person_first_correct_s: dict[str, float] = {}  # s after the person's first sight
        self._last_t: float | None = None
        self._times: list[float] = []  # capture times of the processed frames whose truth was known

    def add_truth(self, msg: dict, now_s: float) -> None:
        if self.t0 is None:
            self.t0 = now_s
        self.frames_truth += 1
        self.truth[int(msg["seq"])] = msg
        while len(self.truth) > KEEP_FRAMES:
            self.truth.popitem(last=False)
        for p in msg.get("people", ()):
            self.people_seen.add(p["person_id"])
            if p.get("box_xyxy") is not None and p.get("visible_fraction", 1.0) >= MIN_VISIBLE:
                self.person_first_seen_s.setdefault(p["person_id"], now_s - self.t0)

    def add_geometry(self, msg: dict, camera) -> None:
        """Score the frame's camera pose (None: the station had none) on the truth's people."""
        from fusion.ground import foot_point, pixel_to_ground

        people = [p for p in msg.get("people", ()) if p.get("visible_fraction", 1.0) >= 0.5]
        true = camera_from_truth(msg.get("camera"))
        if not people or true is None:
            return
        if camera is None or camera.intrinsics is None:
            self.frames_without_pose += 1
            return
        feet = np.array([foot_point(p["box_xyxy"]) for p in people])
        derived = pixel_to_ground(camera, feet)
        through_true = pixel_to_ground(true, feet)
        where = np.array([p["ground_en_m"] for p in people], float)
        for d, t, w in zip(derived, through_true, where):
            if np.isfinite(d).all() and np.isfinite(t).all():
                self.pose_ground_errors_m.append(float(np.hypot(*(d - t))))
                self.ground_errors_m.append(float(np.hypot(*(d - w))))
        del self.pose_ground_errors_m[:-20000], self.ground_errors_m[:-20000]

    def add_tracks(self, seq: int, tracks, camera=None) -> None:
        self.tracks_seen.update(t.track_id for t in tracks)
        msg = self.truth.get(int(seq))
        if msg is None:
            self.frames_unmatched += 1
            return
        self.frames_tracked += 1
        self.add_geometry(msg, camera)
        t = float(msg.get("t_capture_s", seq))
        self._last_t = t if self._last_t is None else max(self._last_t, t)
        bisect.insort(self._times, t)
        for p in msg.get("people", ()):
            if p.get("box_xyxy") is not None and p.get("visible_fraction", 1.0) >= MIN_VISIBLE:
                bisect.insort(self._in_view.setdefault(p["person_id"], []), t)
        for tid, person in match_tracks(tracks, msg.get("people", [])).items():
            life = self._life.setdefault(tid, [t, t, Counter()])
            life[1] = t
            life[2][person["person_id"]] += 1
            self.person_of[tid] = person
            self.tracks_matched.add(tid)
            if person.get("watch_id"):
                self.watchers_in_view.add(person["watch_id"])

    def add_tags(self, tags, now_s: float) -> None:
        correct = tagged = 0
        for tag in tags:
            if tag.state != "tagged" or tag.watch_id is None:
                continue
            tagged += 1
            self.tag_events += 1
            person = self.person_of.get(tag.track_id)
            if person is None:
                self.tag_unscored += 1
            elif person.get("watch_id") == tag.watch_id:
                correct += 1
                self.tag_correct += 1
                self.correct_pairs.add((tag.track_id, tag.watch_id))
                since_t0 = now_s - (self.t0 if self.t0 is not None else now_s)
                if self.first_correct_s is None:
                    self.first_correct_s = since_t0
                pid = person["person_id"]
                if pid not in self.person_first_correct_s and pid in self.person_first_seen_s:
                    self.person_first_correct_s[pid] = since_t0 - self.person_first_seen_s[pid]
            else:
                self.tag_wrong += 1
                self.wrong_pairs.add((tag.track_id, tag.watch_id))
        if tagged:
            self.timeline.append((now_s - (self.t0 if self.t0 is not None else now_s), correct, tagged))

    def track_lives(self) -> list[dict]:
        """Every track matched to a person: its span (capture s), frames, its person (the one it
        covered most), purity (that person's share of its frames), and why it ended:
          "running"   its person's latest id, matched within the last 2 s;
          "left view" its person was out of view (or under half visible) for most of the time
                      until their next id, or never came back;
          "lost"      its person stayed in view and was given a new id (a detection gap or a
                      failed association the tracker did not bridge);
          "ended"     its person stayed in view and got no other id (untracked since);
        and `parallel_ids`, the person's other ids that began while this one still had matches."""
        by_person: dict[str, list[tuple[float, str]]] = {}
        rows = []
        for tid, (a, z, c) in self._life.items():
            pid, n = c.most_common(1)[0]
            by_person.setdefault(pid, []).append((a, tid))
            rows.append({"track": tid, "person": pid, "first_s": a, "last_s": z,
                         "frames": sum(c.values()), "purity": round(n / sum(c.values()), 3)})
        for r in rows:
            nxt = [a for a, tid in by_person[r["person"]] if a > r["last_s"]]
            seen = self._in_view.get(r["person"], [])
            end = min(nxt) if nxt else (self._last_t or r["last_s"])
            frames = bisect.bisect_left(self._times, end) - bisect.bisect_right(self._times, r["last_s"])
            lo, hi = bisect.bisect_right(seen, r["last_s"]), bisect.bisect_left(seen, end)
            in_view = (hi - lo) / frames if frames > 0 else 1.0
            if not nxt and self._last_t is not None and self._last_t - r["last_s"] <= 2.0:
                why = "running"
            elif in_view < 0.5:
                why = "left view"
            else:
                why = "lost" if nxt else "ended"
            # the person's ids that began while this one still had matches: new tracks the
            # tracker started instead of extending this one (a missed association, not a loss)
            parallel = sum(1 for a, tid in by_person[r["person"]]
                           if tid != r["track"] and r["first_s"] < a <= r["last_s"])
            r.update(end=why, next_after_s=round(min(nxt) - r["last_s"], 2) if nxt else None,
                     parallel_ids=parallel)
        return sorted(rows, key=lambda r: (r["person"], r["first_s"]))

    def summary(self) -> dict:
        scored = self.tag_correct + self.tag_wrong
        lives = self.track_lives()
        return {"frames_truth": self.frames_truth, "frames_tracked": self.frames_tracked,
                "frames_unmatched": self.frames_unmatched, "people_seen": len(self.people_seen),
                "tracks": len(self.tracks_seen), "tracks_matched": len(self.tracks_matched),
                "tags_tagged": self.tag_events, "tags_correct": self.tag_correct, "tags_wrong": self.tag_wrong,
                "tags_unscored": self.tag_unscored,
                "accuracy": (self.tag_correct / scored) if scored else None,
                "correct_pairs": sorted(self.correct_pairs), "wrong_pairs": sorted(self.wrong_pairs),
                "watches_in_view": sorted(self.watchers_in_view),
                "first_correct_tag_s": self.first_correct_s,
                "ids_per_person": {p: len({r["track"] for r in lives if r["person"] == p})
                                   for p in sorted({r["person"] for r in lives})},
                "ends": dict(Counter(r["end"] for r in lives)),
                "first_correct_after_seen_s": dict(sorted(self.person_first_correct_s.items())),
                "ground": {"pose_error_m": error_summary(self.pose_ground_errors_m),
                           "error_m": error_summary(self.ground_errors_m),
                           "frames_without_pose": self.frames_without_pose}}


def error_summary(errors: list[float]) -> dict:
    if not errors:
        return {"n": 0, "median": None, "p95": None}
    e = np.asarray(errors)
    return {"n": int(e.size), "median": round(float(np.median(e)), 3), "p95": round(float(np.percentile(e, 95)), 3)}


def camera_from_truth(d: dict | None):
    """The true CameraPose in a truth message (None for truth without one)."""
    from fusion.types import CameraIntrinsics, CameraPose

    if not d or "intrinsics" not in d:
        return None
    k = d["intrinsics"]
    return CameraPose(0.0, d["east_m"], d["north_m"], d["up_m"], d["yaw_deg"], d["pitch_deg"], d["roll_deg"],
                      CameraIntrinsics(k["width_px"], k["height_px"], k["fx_px"], k["fy_px"], k["cx_px"], k["cy_px"]))


async def truth_stage(station) -> None:
    from gcs.stages._zenoh import acquire_session, release_session

    drone_id = station.cfg.get("zenoh", {}).get("drone_id", "drone1")
    score = TruthScore()
    station.ctx.truth_score = score
    tracks = station.bus.subscribe("tracks")
    tags = station.bus.subscribe("tags")
    inbox: list[dict] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:  # Zenoh's thread
        try:
            msg = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            return
        with lock:
            inbox.append(msg)

    session = acquire_session(station)
    sub = session.declare_subscriber(f"aerotag/sim/{drone_id}/truth", on_sample)
    try:
        while not station.stopping:
            await asyncio.sleep(0.1)
            now = station.clock.now()
            with lock:
                got, inbox[:] = list(inbox), []
            for msg in got:
                score.add_truth(msg, now)
                station.bus.publish("truth", msg)
            for frame, snaps in tracks.drain():
                score.add_tracks(frame.seq, snaps, frame.camera)
            for batch in tags.drain():
                score.add_tags(batch, now)
            station.state.stats["truth"] = score.summary()
    finally:
        station.state.stats["truth"] = score.summary()
        sub.undeclare()
        tracks.close()
        tags.close()
        release_session(station)


async def sim_perception_stage(station) -> None:
    world = station.ctx.sim_world
    if world is None:
        raise RuntimeError("--perception sim needs the simulated world in this process (gcs demo)")
    from drivers.sim.perception import SimPerception

    perception = SimPerception(seed=int(station.cfg.get("perception", {}).get("sim_seed", 0) or 0))
    sub = station.bus.subscribe("frame", policy="latest")
    stats = station.state.stats.setdefault("perception", {})
    stats["mode"] = "sim"
    frames, t_start = 0, time.monotonic()
    try:
        while not station.stopping:
            frame = await sub.get()
            t0 = time.monotonic()
            t_world = frame.t_capture_s - world.world_t0
            camera = world.true_camera(frame.seq) or frame.camera  # the world's truth is seen by its true camera
            if camera is None:
                continue
            truth = await asyncio.to_thread(world.world.truth, camera, t_world)
            # the simulated detections are the truth's; their ground positions are the station's own,
            # from the frame's derived pose, as the real stack's are
            tracks = with_ground_positions([dataclasses.replace(t, ground_en_m=None)
                                            for t in perception.update(truth)], frame.camera)
            frames += 1
            stats.update(frames=frames, dropped=sub.dropped, tracks=len(tracks), latency_s=time.monotonic() - t0,
                         fps=frames / max(time.monotonic() - t_start, 1e-9))
            station.state.tracks = tracks
            station.bus.publish("tracks", (frame, tracks))
    finally:
        sub.close()
