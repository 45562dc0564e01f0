"""fusion-pets' posture chain: the station's pose and posture models on PETS09 tracks and on
simulated wrist IMU along a trajectory, fed to the fuser in build_stream's event format."""
import tomllib

import numpy as np
import pytest

from drivers.datasets import PETS_GT, vtest_avi
from drivers.sim.scenario import SCENARIO_DIR
from fusion.identity import VideoObs, WatchObs
from gcs.lab.evals import _pets_postures as pets_postures
from gcs.lab.evals.fusion_pets import build_stream

FRAMES = 40  # 5.7 s at 7 fps: two full video windows of the posture model (2.6 s each)


@pytest.fixture(scope="module")
def gt():
    return np.loadtxt(PETS_GT, delimiter=",", ndmin=2)


@pytest.fixture(scope="module")
def walkers(gt):
    """The ground-truth boxes of two people walking through the first FRAMES frames."""
    rows = gt[(gt[:, 0] <= FRAMES) & (gt[:, 6] != 0)]
    ids = [p for p in np.unique(rows[:, 1]) if (rows[:, 1] == p).sum() == FRAMES][:2]
    assert len(ids) == 2
    return rows[np.isin(rows[:, 1], ids)]


@pytest.fixture(scope="module")
def keypoints(walkers, tmp_path_factory):
    cache = tmp_path_factory.mktemp("pose")
    kp, info = pets_postures.track_keypoints(vtest_avi(), walkers, max_frames=FRAMES, cache=cache)
    return kp, info, cache


def test_pose_runs_on_each_track_box_and_is_cached_by_its_inputs(walkers, keypoints):
    kp, info, cache = keypoints
    assert not info["cached"] and info["crops"] == len(walkers)
    boxes = pets_postures._boxes_xyxy(walkers)
    sure = kp[..., 2] > 0.3
    assert sure.mean() > 0.5  # MoveNet sees a body in most joints of real people
    inside = ((kp[..., 0] >= boxes[:, None, 0] - 10) & (kp[..., 0] <= boxes[:, None, 2] + 10)
              & (kp[..., 1] >= boxes[:, None, 1] - 10) & (kp[..., 1] <= boxes[:, None, 3] + 10))
    assert inside[sure].mean() > 0.95  # joints of each crop's own person, in frame pixels
    again, info2 = pets_postures.track_keypoints(vtest_avi(), walkers, max_frames=FRAMES, cache=cache)
    assert info2["cached"] and np.array_equal(again, kp)
    moved = walkers.copy()
    moved[:, 2] += 3.0  # other boxes: another cache entry, not the old skeletons
    assert pets_postures.pose_cache_key(vtest_avi(), moved, "lightning", FRAMES) != \
        pets_postures.pose_cache_key(vtest_avi(), walkers, "lightning", FRAMES)


def test_a_missing_video_is_a_clear_error(walkers, tmp_path):
    with pytest.raises(OSError):
        pets_postures.track_keypoints(tmp_path / "nope.avi", walkers, cache=tmp_path)


def test_video_postures_come_from_the_posture_engine_once_a_window_is_full(walkers, keypoints):
    kp, _, _ = keypoints
    post = pets_postures.video_postures(walkers, kp, 7.0)
    assert len(post) == len(walkers)
    early = [lab for (f, _), (lab, _) in post.items() if f <= 15]  # < 2.6 s of skeletons so far
    assert set(early) == {"unknown"}
    late = [(lab, p) for (f, _), (lab, p) in post.items() if f >= 30]
    assert sum(lab == "walk" for lab, _ in late) > 0.8 * len(late)  # these people walk
    assert all(len(p) == 4 for lab, p in late if lab != "unknown")


def test_a_simulated_wrist_along_a_trajectory_walks_then_stands():
    t = np.arange(0, 24, 1 / 7)
    e = np.where(t < 12, 1.3 * t, 1.3 * 12)  # 12 s walking east, then 12 s standing
    traj = {5: (t, np.stack([e, np.zeros_like(t)], axis=1))}
    out = pets_postures.watch_postures(traj, walk_m_s=0.5, seed=1)
    ts, labels, probs = out[5]
    assert labels[0] == "unknown"  # the 6-s window is not full yet
    lab = lambda a, b: [x for tt, x in zip(ts, labels) if a <= tt <= b]  # noqa: E731
    assert lab(8, 12).count("walk") >= 0.7 * len(lab(8, 12))
    assert lab(20, 24).count("stand") >= 0.7 * len(lab(20, 24))
    assert pets_postures.at(ts, labels, probs, -1.0) == ("unknown", ())


def test_build_stream_takes_the_model_postures_and_leaves_the_rest_alone(gt, walkers, keypoints):
    sc = tomllib.loads((SCENARIO_DIR / "pets09.toml").read_text())
    kp, _, _ = keypoints
    vpost = pets_postures.video_postures(walkers, kp, 7.0)
    ts = np.arange(0.0, 200.0, 0.5)
    wpost = {int(p): (ts, ["jump"] * len(ts), [(0.0, 0.0, 1.0, 0.0)] * len(ts)) for p in np.unique(gt[:, 1])}
    base, truth0, pw0 = build_stream(sc, gt, walkers, seed=9)
    chain, truth, pw = build_stream(sc, gt, walkers, seed=9, video_postures=vpost, watch_postures=wpost)
    assert truth == truth0 and pw == pw0 and len(chain) == len(base)
    for a, b in zip(base, chain):
        assert type(a) is type(b) and a.t_s == b.t_s
        if isinstance(b, VideoObs):
            assert (b.posture, b.probs) == vpost[(round(b.t_s * 7) + 1, b.track_id)]
            assert b.en_m == a.en_m
        else:
            assert isinstance(b, WatchObs) and b.posture == "jump" and b.probs == (0.0, 0.0, 1.0, 0.0)
            assert (b.acc_lin_m_s2, b.heading_deg, b.yaw_rate_deg_s) == (a.acc_lin_m_s2, a.heading_deg,
                                                                         a.yaw_rate_deg_s)


def test_the_eval_names_its_posture_sources_and_refuses_others(capsys):
    import argparse

    from gcs.lab.evals import fusion_pets

    p = argparse.ArgumentParser()
    fusion_pets.add_arguments(p)
    a = p.parse_args([])
    assert (a.video_postures, a.watch_postures, a.video_model) == ("models", "models", "held-out")
    with pytest.raises(SystemExit):
        p.parse_args(["--video-postures", "truth"])
    assert "invalid choice: 'truth'" in capsys.readouterr().err
