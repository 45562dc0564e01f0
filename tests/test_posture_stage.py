"""The posture stage's engine, fed simulated frames and watch batches the way the bus delivers them:
a person walks; the video and the watch say so after a full window; camera swings, IMU gaps and
vanished tracks read unknown; the async stage publishes on the bus every 0.5 s."""
import asyncio

import numpy as np
import pytest

from fusion.types import CameraPose, Frame, TrackSnapshot, WatchStatus


@pytest.fixture(scope="module")
def engine_factory():
    from gcs.stages.posture import load_engine

    return lambda: load_engine({})


@pytest.fixture(scope="module")
def walker():
    """12 s of one person walking, its skeleton seen from a hovering drone at 15 Hz, and its watch."""
    from drivers.sim import human as H
    from drivers.sim.imu import Impairments, watch_imu
    from gcs.lab.posture_data import View, movenet_like, project_window

    motion = H.simulate_person([H.walk((20.0, 0.0), (20.0, 15.0))], height_m=1.75, seed=3, until_s=14.0)
    video = motion.resampled(15.0)
    rng = np.random.default_rng(0)
    view = View(altitude_m=12.0, pitch_deg=50.0, azimuth_deg=200.0, offset_px=(0.0, 0.0), hfov_deg=70.0)
    px = project_window(video.joints_m, view, rng)
    kp = movenet_like(px, rng, noise=0.01, miss=0.03)
    stream = watch_imu(motion, "left", Impairments(rate_hz=50.0), watch_id="w1", seed=1)
    batches = [b for _, b in stream.batches(seed=1)]
    return video.t_s, kp, batches


def _frame(i, t, yaw=0.0):
    cam = CameraPose(t_s=t, east_m=0, north_m=0, up_m=12, yaw_deg=yaw, pitch_deg=-50)
    return Frame(seq=i, t_capture_s=float(t), arrival_s=float(t), image=np.zeros((1, 1, 3), np.uint8), camera=cam)


def _snap(kp):
    return TrackSnapshot("v1", (0, 0, 1, 1), 0.9, 10, 10, 0, keypoints=kp)


def _feed(engine, walker, t_end, *, yaw_rate=0.0, drop_imu=()):
    t_v, kp, batches = walker
    out = []
    next_emit = 0.5
    bi = 0
    for i, t in enumerate(t_v):
        if t > t_end:
            break
        engine.add_tracks(_frame(i, t, yaw=yaw_rate * t), [_snap(kp[i])])
        while bi < len(batches) and batches[bi].t_watch_s + batches[bi].n / 50.0 <= t:
            b = batches[bi]
            if not any(lo <= b.t_watch_s < hi for lo, hi in drop_imu):
                engine.add_imu(b)
            bi += 1
        if t >= next_emit:
            out.append((t, engine.estimate()))
            next_emit += 0.5
    return out


def _said(out, src, t_from=0.0):
    return [e.posture for t, es in out if t >= t_from for e in es if e.src == src]


def test_a_walking_person_reads_walk_on_both_sides_once_the_windows_are_full(engine_factory, walker):
    out = _feed(engine_factory(), walker, 12.0)
    early_video = _said(out, "video")[:4]  # < 2.6 s of skeletons
    early_watch = [e for t, es in out if t < 5.5 for e in es if e.src == "watch"]
    assert early_video == ["unknown"] * 4
    assert all(e.posture == "unknown" and e.probs == () for e in early_watch)
    late_video, late_watch = _said(out, "video", 7.5), _said(out, "watch", 8.0)
    assert late_video.count("walk") >= 0.8 * len(late_video) and late_video
    assert late_watch.count("walk") >= 0.8 * len(late_watch) and late_watch
    e = [e for _, es in out for e in es if e.src == "watch"][-1]
    assert len(e.probs) == 4 and abs(sum(e.probs) - 1) < 1e-2 and e.subject_id == "w1"


def test_a_swinging_camera_makes_the_video_posture_unknown(engine_factory, walker):
    out = _feed(engine_factory(), walker, 9.0, yaw_rate=90.0)
    assert set(_said(out, "video", 4.0)) == {"unknown"}
    assert "walk" in _said(out, "watch", 7.0)  # the watch is not affected


def test_a_gap_in_the_watch_stream_reads_unknown_until_it_leaves_the_window(engine_factory, walker):
    out = _feed(engine_factory(), walker, 12.0, drop_imu=[(6.5, 8.0)])
    during = [e.posture for t, es in out if 8.5 <= t <= 12.0 for e in es if e.src == "watch"]
    assert set(during) == {"unknown"}


def test_tracks_that_vanish_and_watches_that_go_offline_are_forgotten(engine_factory, walker):
    engine = engine_factory()
    _feed(engine, walker, 6.0)
    assert "v1" in engine.tracks and "w1" in engine.watches
    engine.add_tracks(_frame(999, 8.0), [])  # 2 s later, no v1
    engine.forget_watch("w1")
    assert engine.estimate() == []


def test_the_stage_publishes_postures_on_the_bus(walker):
    from gcs.clock import ManualClock
    from gcs.stages.posture import posture_stage
    from gcs.station import Station

    t_v, kp, batches = walker

    async def scenario():
        station = Station({"fusion": {"posture_period_s": 0.5}}, clock=ManualClock())
        sub = station.bus.subscribe("posture")
        task = asyncio.create_task(posture_stage(station))
        await asyncio.sleep(0.5)  # the engine loads its models in a thread
        for _ in range(200):
            if "posture" in station.state.stats:
                break
            await asyncio.sleep(0.05)
        for i, t in enumerate(t_v[t_v <= 4.0]):
            station.bus.publish("tracks", (_frame(i, t), [_snap(kp[i])]))
        for b in batches[:20]:
            station.bus.publish("imu", b)
        station.bus.publish("watch_status", WatchStatus("w9", False, 0.0))
        got = []
        for _ in range(6):
            station.clock.advance(0.5)
            for _ in range(100):
                await asyncio.sleep(0.01)
                got += sub.drain()
                if got:
                    break
        station.stop()
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return got, station.state.stats["posture"]

    got, stats = asyncio.run(scenario())
    assert {e.src for e in got} == {"video", "watch"}
    assert {e.subject_id for e in got} == {"v1", "w1"}
    assert stats["emitted"] >= 2


def test_the_posture_config_section_reaches_the_engine_and_a_missing_model_says_so(tmp_path):
    from gcs.config import load_config
    from gcs.stages.posture import load_engine

    cfg = load_config(overrides=["posture.min_confidence=0.9", "posture.max_camera_rate_deg_s=12"])
    eng = load_engine(cfg)
    assert eng.video.min_confidence == 0.9 and eng.watch.min_confidence == 0.9
    assert eng.max_camera_rate_deg_s == 12.0
    with pytest.raises(FileNotFoundError, match="posture model not found"):
        load_engine(load_config(overrides=[f"posture.video_model={tmp_path / 'none.onnx'}"]))
