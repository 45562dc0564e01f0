"""The whole perception stack on a real clip of PETS09-S2L1 (vtest.avi), models, CLI, bad input."""
import shutil
import subprocess
import sys

import numpy as np
import pytest

from fusion import models
from drivers.datasets import PETS_GT, vtest_avi

CLIP_FRAMES = 30


@pytest.fixture(scope="module")
def clip_frames():
    from drivers.video import open_source

    src = open_source(vtest_avi())
    frames = []
    for f in src.frames():
        frames.append(f)
        if len(frames) == CLIP_FRAMES:
            break
    src.close()
    return frames


def gt_ids(frame_no):
    gt = np.loadtxt(PETS_GT, delimiter=",")
    return gt[(gt[:, 0] == frame_no) & (gt[:, 6] == 1), 1]


def gt_boxes(frame_no):
    gt = np.loadtxt(PETS_GT, delimiter=",")
    g = gt[(gt[:, 0] == frame_no) & (gt[:, 6] == 1)]
    return np.c_[g[:, 2], g[:, 3], g[:, 2] + g[:, 4], g[:, 3] + g[:, 5]]


@pytest.mark.slow
@pytest.mark.parametrize("tracker", ["sort", "deepsort"])
def test_real_clip_people_found_tracked_with_plausible_skeletons(clip_frames, tracker):
    from fusion.detect import iou_matrix
    from gcs.perception import Perception, PerceptionConfig

    with Perception(PerceptionConfig(tracker=tracker, pose="lightning")) as perception:
        history = [perception.process(f.image) for f in clip_frames]
        some = perception.tracker.track(history[-1][0].track_id)
        live = {t.track_id: t for t in perception.tracker.tracks}
    last = history[-1]
    # people are found: most considered ground-truth people of frames 11-30 are covered by a track
    covered = total = 0
    for k in range(11, CLIP_FRAMES + 1):
        truth = gt_boxes(k)
        boxes = np.array([s.box_xyxy for s in history[k - 1]]).reshape(-1, 4)
        total += len(truth)
        if len(boxes):
            covered += int((iou_matrix(truth, boxes).max(axis=1) > 0.4).sum())
    assert covered / total > 0.6, (covered, total)
    # and tracked: at least three people keep one id, on them, through 2/3 of frames 10-30 (an
    # id counts in a frame only where its box is on the person it covers most; one that hops onto
    # someone else in a group counts for nobody there)
    from collections import Counter

    on: dict[str, Counter] = {}
    for k in range(10, CLIP_FRAMES + 1):
        truth, ids = gt_boxes(k), gt_ids(k)
        for s in history[k - 1]:
            iou = iou_matrix(np.array([s.box_xyxy]), truth)[0] if len(truth) else np.zeros(0)
            if iou.size and iou.max() > 0.4:
                on.setdefault(s.track_id, Counter())[int(ids[int(iou.argmax())])] += 1
    kept = {t: c.most_common(1)[0] for t, c in on.items()}
    assert sum(n >= 2 / 3 * len(history[9:]) for _, n in kept.values()) >= 3, kept
    total_ids = set().union(*({s.track_id for s in snaps} for snaps in history))
    assert len(total_ids) <= len(gt_boxes(CLIP_FRAMES)) + 5
    # plausible keypoints: in or near the box, head above hips above ankles for upright walkers
    upright = 0
    seen = [s for s in last if s.time_since_update == 0]
    # a track reported through a missed frame (report_lost) is at its predicted box: no pose there
    assert all(s.keypoints is None for s in last if s.time_since_update > 0)
    for s in seen:
        kp = s.keypoints
        assert kp.shape == (17, 3) and np.all((kp[:, 2] >= 0) & (kp[:, 2] <= 1))
        x1, y1, x2, y2 = s.box_xyxy
        h = y2 - y1
        confident = kp[:, 2] > 0.3
        inside = (kp[:, 0] > x1 - 0.3 * h) & (kp[:, 0] < x2 + 0.3 * h) & \
                 (kp[:, 1] > y1 - 0.3 * h) & (kp[:, 1] < y2 + 0.3 * h)
        assert inside[confident].mean() > 0.8
        nose_y, hip_y, ankle_y = kp[0, 1], kp[11:13, 1].mean(), kp[15:17, 1].mean()
        upright += int(nose_y < hip_y < ankle_y)
    assert len(seen) >= 3 and upright >= len(seen) - 1
    # the posture stage finds each reported track's skeleton history and crops
    assert len(some.skeletons) >= 5


def test_models_are_verified_by_sha256(tmp_path, monkeypatch):
    for name in models.MODELS:
        assert models.model_path(name).exists()
    bad = tmp_path / models.MODELS["movenet_lightning"].filename
    shutil.copy(models.model_path("movenet_lightning"), bad)
    with open(bad, "r+b") as f:
        f.seek(1000)
        f.write(b"\0" * 16)
    monkeypatch.setattr(models, "MODEL_DIR", tmp_path)
    with pytest.raises(models.ModelError, match="sha256 .* expected .*gcs models build movenet_lightning"):
        models.model_path("movenet_lightning")
    with pytest.raises(models.ModelError, match="missing"):
        models.model_path("ssdlite_person")
    with pytest.raises(models.ModelError, match="unknown model 'yolo'; known: ssdlite_person"):
        models.model_path("yolo")


def test_detector_and_pose_reject_bad_images():
    from fusion.detect import PersonDetector
    from fusion.pose import PoseEstimator, to_openpose18

    det = PersonDetector()
    with pytest.raises(ValueError, match="BGR uint8"):
        det.detect(np.zeros((100, 100), np.uint8))
    with pytest.raises(ValueError, match="BGR uint8"):
        det.detect(np.zeros((100, 100, 3), np.float32))
    # an empty scene: nothing strong enough to start a track (weak boxes only extend tracks)
    assert all(d.score < 0.3 for d in det.detect(np.zeros((300, 400, 3), np.uint8)))
    with pytest.raises(ValueError, match="unknown MoveNet variant 'heavy'"):
        PoseEstimator("heavy")
    pose = PoseEstimator("lightning")
    assert pose.estimate(np.zeros((100, 100, 3), np.uint8), []).shape == (0, 17, 3)
    # a box hanging off the frame is padded, not an error
    kp = pose.estimate(np.zeros((100, 100, 3), np.uint8), [(-50, -50, 40, 150)])
    assert kp.shape == (1, 17, 3) and np.isfinite(kp).all()
    with pytest.raises(ValueError, match="17, 3"):
        to_openpose18(np.zeros((18, 3)))


def test_openpose18_neck_is_mid_shoulder():
    from fusion.pose import OPENPOSE18, to_openpose18

    kp = np.zeros((17, 3), np.float32)
    kp[5] = (10, 20, 0.9)  # left shoulder
    kp[6] = (30, 24, 0.6)  # right shoulder
    kp[0] = (20, 5, 0.8)
    op = to_openpose18(kp)
    assert op.shape == (18, 3)
    assert op[OPENPOSE18.index("neck")] == pytest.approx([20, 22, 0.6])
    assert op[OPENPOSE18.index("left_shoulder")] == pytest.approx(kp[5])
    assert op[OPENPOSE18.index("right_shoulder")] == pytest.approx(kp[6])
    assert op[OPENPOSE18.index("nose")] == pytest.approx(kp[0])


def _gcs(*args):
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.slow
def test_gcs_track_writes_motchallenge_and_eval_scores_it(tmp_path):
    out = tmp_path / "tracks.txt"
    r = _gcs("track", str(vtest_avi()), "-o", str(out), "--max-frames", "15", "--pose", "none")
    assert r.returncode == 0, r.stderr
    rows = np.loadtxt(out, delimiter=",").reshape(-1, 10)
    assert rows[:, 0].min() >= 1 and rows[:, 0].max() <= 15 and len(rows) >= 15
    assert (rows[:, 4] > 0).all() and (rows[:, 5] > 0).all()
    r = _gcs("eval", "track", "--gt", str(PETS_GT), str(out), "--frames", "1-15", "--json")
    assert r.returncode == 0, r.stderr
    import json

    m = json.loads(r.stdout)
    assert m["MOTA"] > 30 and m["IDSW"] <= 5  # people found in 15 frames
    # --offline: the whole file first, then stitching and gap filling; it also reports the frames
    # before a track was confirmed, which the causal default cannot
    off = tmp_path / "offline.txt"
    r = _gcs("track", str(vtest_avi()), "-o", str(off), "--max-frames", "15", "--pose", "none", "--offline")
    assert r.returncode == 0, r.stderr
    rows_off = np.loadtxt(off, delimiter=",").reshape(-1, 10)
    assert rows_off[:, 0].max() <= 15 and len(rows_off) > len(rows)
    r = _gcs("track", "x.avi", "-o", str(off), "--offline", "--online")
    assert r.returncode == 2 and "exclude each other" in r.stderr
    r = _gcs("eval", "track", "--gt", str(PETS_GT), str(PETS_GT), "--json")
    assert json.loads(r.stdout)["MOTA"] == pytest.approx(100.0)


def test_cli_bad_input_is_a_clear_error(tmp_path):
    r = _gcs("track", str(tmp_path / "missing.avi"), "-o", str(tmp_path / "o.txt"))
    assert r.returncode == 2 and "video file not found" in r.stderr
    r = _gcs("track", "x.avi", "-o", "o.txt", "--tracker", "bytetrack")
    assert r.returncode == 2 and "invalid choice" in r.stderr
    junk = tmp_path / "junk.txt"
    junk.write_text("1,2,three\n")
    r = _gcs("eval", "track", "--gt", str(PETS_GT), str(junk))
    assert r.returncode == 2 and "not a MOTChallenge row" in r.stderr
    r = _gcs("eval", "track", "--gt", str(tmp_path / "gt.txt"), str(junk))
    assert r.returncode == 2 and "not found" in r.stderr


@pytest.mark.slow
def test_station_stage_turns_frames_into_tracks(clip_frames):
    """Frames published on the bus come back as ("tracks", (frame, snapshots)), newest frame first."""
    import asyncio

    from gcs.config import load_config
    from gcs.stages.perception import perception_stage
    from gcs.station import Station

    async def go():
        cfg = load_config(None, ["tracker.name=sort"])
        cfg["perception"] = {"pose": "none", "tracker_params": {"n_init": 1}}
        station = Station(cfg)
        out = station.bus.subscribe("tracks")
        raw = station.bus.subscribe("detections")
        station.add_stage("perception", perception_stage, restart=False)
        runner = asyncio.create_task(station.run())
        while station.ctx.perception is None:  # models loaded, subscribed
            await asyncio.sleep(0.05)
        results = []
        for f in clip_frames[:6]:
            station.bus.publish("frame", f)
            results.append(await asyncio.wait_for(out.get(), 60))
        detections = [raw.get_nowait() for _ in range(6)]
        station.stop()
        await runner
        return station, results, detections

    station, results, detections = asyncio.run(go())
    # the detector's output is published too (the recorder keeps it), one list per frame, with the
    # boxes the tracks came from
    assert [frame.seq for frame, _ in detections] == [1, 2, 3, 4, 5, 6]
    for (_, dets), (_, snaps) in zip(detections, results):
        seen = [t for t in snaps if t.time_since_update == 0]
        assert len(dets) >= len(seen) >= 1 and all(d.score >= 0.15 for d in dets)
    assert [frame.seq for frame, _ in results] == [1, 2, 3, 4, 5, 6]
    assert all(len(snaps) >= 2 for _, snaps in results[1:])
    assert station.state.tracks == results[-1][1]
    assert station.state.stats["perception"]["frames"] == 6
    assert station.ctx.perception is None  # released when the stage ends


def test_perception_settings_are_checked():
    from gcs.config import load_config
    from gcs.perception import Perception, PerceptionConfig

    cfg = load_config(None, ["tracker.name=deepsort"])
    cfg["perception"] = {"detector": {"tiles": [4, 3], "score_threshold": 0.5}, "pose": "none"}
    pc = PerceptionConfig.from_settings(cfg)
    assert pc.tracker == "deepsort" and pc.detector.tiles == (4, 3) and pc.pose is None
    cfg["perception"] = {"detector": {"tile": [4, 3]}}
    with pytest.raises(ValueError, match="unknown setting.*'tile'"):
        PerceptionConfig.from_settings(cfg)
    with pytest.raises(ValueError, match="valid names: sort, deepsort"):
        Perception(PerceptionConfig(tracker="kcf"))
    with Perception(PerceptionConfig(pose=None)) as p:
        with pytest.raises(ValueError, match="BGR uint8"):
            p.process(np.zeros((10, 10), np.uint8))


@pytest.mark.slow
def test_pipelined_video_tracking_equals_frame_by_frame(clip_frames):
    """Detection running one frame ahead must not change a single output row."""
    from gcs.perception import Perception, PerceptionConfig, mot_lines, track_video

    cfg = PerceptionConfig(tracker="deepsort", pose=None)
    with Perception(cfg) as p:
        sequential = [mot_lines(f.seq, p.process(f.image)) for f in clip_frames[:10]]
    with Perception(cfg) as p:
        pipelined = [mot_lines(n, snaps) for n, snaps in track_video(iter(clip_frames[:10]), p)]
    assert pipelined == sequential and sum(map(len, sequential)) > 10


def test_camera_motion_and_ground_positions_from_poses():
    from fusion.ground import ground_to_pixel
    from fusion.types import CameraIntrinsics, CameraPose, TrackSnapshot
    from gcs.perception import ego_motion_from_poses, with_ground_positions

    k = CameraIntrinsics.from_hfov(1280, 720, 70.0)
    a = CameraPose(0.0, 0.0, -20.0, 15.0, yaw_deg=0.0, pitch_deg=-45.0, intrinsics=k)
    b = CameraPose(0.1, 1.5, -19.0, 15.2, yaw_deg=4.0, pitch_deg=-44.0, intrinsics=k)
    h = ego_motion_from_poses(a, b)
    ground = np.array([[0.0, 0.0], [3.0, -2.0], [-4.0, 5.0]])
    pa, pb = ground_to_pixel(a, ground), ground_to_pixel(b, ground)
    moved = np.c_[pa, np.ones(3)] @ h.T
    assert np.allclose(moved[:, :2] / moved[:, 2:], pb, atol=1e-6)
    assert ego_motion_from_poses(None, b) is None
    snap = TrackSnapshot("1", (pa[1, 0] - 10, pa[1, 1] - 60, pa[1, 0] + 10, pa[1, 1]), 0.9, 5, 5, 0)
    (out,) = with_ground_positions([snap], a)
    assert out.ground_en_m == pytest.approx((3.0, -2.0), abs=1e-6)
    assert with_ground_positions([snap], None)[0].ground_en_m is None


def test_empty_views_are_rechecked_every_other_frame_and_people_keep_theirs(clip_frames):
    import dataclasses

    from gcs.perception import LIVE_DETECTOR, Perception, PerceptionConfig

    img = clip_frames[0].image
    blank = np.full_like(img, 90)
    left = blank.copy()
    left[:, :300] = img[:, :300]  # PETS's people on the left third only, an empty grey rest
    every = PerceptionConfig(pose=None, detector=dataclasses.replace(LIVE_DETECTOR, flip=False,
                                                                     empty_view_stride=1))
    reuse = dataclasses.replace(every, detector=dataclasses.replace(every.detector, empty_view_stride=2))
    with Perception(every) as a, Perception(reuse) as b:
        runs = []
        for _ in range(4):
            before = b.view_runs
            da, db = a.detect(left), b.detect(left)
            runs.append(b.view_runs - before)
            assert sorted(d.box_xyxy for d in db) == sorted(d.box_xyxy for d in da)  # nothing lost
        assert a.view_runs == 4 * 6
        # first frame: all six tiles; then the empty ones only every other frame
        busy = runs[1]  # the tiles that found someone
        assert runs == [6, busy, 6, busy] and 1 <= busy < 6, runs
        # an empty frame empties every tile; people walking in are found within two frames
        assert b.detect(blank) == [] and b.detect(img) == [] and len(b.detect(img)) == len(a.detect(img))
