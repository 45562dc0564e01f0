"""Simulation-only stages: the world's ground truth, to score the station end to end, and the
simulated perception (`gcs demo --perception sim`).

truth_stage
    Subscribes the world's per-frame truth (`aerotag/sim/<drone_id>/truth`, drivers/sim/zenoh_world.py)
    on the station's Zenoh session and publishes each on bus "truth" (a dict: seq, t_capture_s,
    people [{person_id, watch_id, box_xyxy, ground_en_m, visible_fraction}]). It matches every
    processed frame's tracks (bus "tracks") to the people in that same frame (by sequence number,
    box IoU >= 0.3, greedy), so each track is known to be a person, and scores the matcher's tags
    (bus "tags") against the watch that person wears. `station.state.stats["truth"]` holds the score
    (see `TruthScore.summary()`), `station.ctx.truth_score` the TruthScore itself.

sim_perception_stage
    Instead of the CNN stack: bus "frame" (newest wins) -> drivers.sim.perception.SimPerception on
    the in-process world's truth for that frame's camera pose and capture time -> bus "tracks",
    exactly as gcs/stages/perception.py publishes them. It needs the world in this process
    (`station.ctx.sim_world`, a ZenohWorld, as `gcs demo` puts it there); it is never used
    unless asked for (`gcs demo --perception sim`), for crowds the real stack cannot run at speed.
"""
from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import threading
import time
from collections import OrderedDict

import numpy as np

from fusion.detect import box_iou
from gcs.perception import with_ground_positions

log = logging.getLogger("gcs.stages.sim_truth")

MIN_IOU = 0.3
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

    def add_truth(self, msg: dict, now_s: float) -> None:
        if self.t0 is None:
            self.t0 = now_s
        self.frames_truth += 1
        self.truth[int(msg["seq"])] = msg
        while len(self.truth) > KEEP_FRAMES:
            self.truth.popitem(last=False)
        for p in msg.get("people", ()):
            self.people_seen.add(p["person_id"])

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
        for tid, person in match_tracks(tracks, msg.get("people", [])).items():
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
                if self.first_correct_s is None:
                    self.first_correct_s = now_s - (self.t0 if self.t0 is not None else now_s)
            else:
                self.tag_wrong += 1
                self.wrong_pairs.add((tag.track_id, tag.watch_id))
        if tagged:
            self.timeline.append((now_s - (self.t0 if self.t0 is not None else now_s), correct, tagged))

    def summary(self) -> dict:
        scored = self.tag_correct + self.tag_wrong
        return {"frames_truth": self.frames_truth, "frames_tracked": self.frames_tracked,
                "frames_unmatched": self.frames_unmatched, "people_seen": len(self.people_seen),
                "tracks": len(self.tracks_seen), "tracks_matched": len(self.tracks_matched),
                "tags_tagged": self.tag_events, "tags_correct": self.tag_correct, "tags_wrong": self.tag_wrong,
                "tags_unscored": self.tag_unscored,
                "accuracy": (self.tag_correct / scored) if scored else None,
                "correct_pairs": sorted(self.correct_pairs), "wrong_pairs": sorted(self.wrong_pairs),
                "watches_in_view": sorted(self.watchers_in_view),
                "first_correct_tag_s": self.first_correct_s,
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
