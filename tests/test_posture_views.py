"""The video posture training data: simulated drone views (low demo-like ones included, a gimbal that
drifts rather than shakes), real PETS09 keypoints split by person, and the video model on a person
standing seen from the live demo's low, shallow view (not "fall")."""
import numpy as np
import pytest

from fusion.types import POSTURES
from gcs.cli import main


def test_low_views_are_low_and_shallow_and_the_rest_keep_their_ranges():
    from gcs.lab.posture_data import random_view

    rng = np.random.default_rng(0)
    low = [random_view(rng, low_views=1.0) for _ in range(200)]
    assert all(3.0 <= v.altitude_m <= 8.0 and 20.0 <= v.pitch_deg <= 35.0 for v in low)
    high = [random_view(rng, low_views=0.0) for _ in range(200)]
    assert all(6.0 <= v.altitude_m <= 35.0 and 30.0 <= v.pitch_deg <= 90.0 for v in high)
    mixed = [random_view(rng, low_views=0.35) for _ in range(400)]
    share = np.mean([v.pitch_deg < 30.0 or v.altitude_m < 6.0 for v in mixed])
    assert 0.2 < share < 0.45


def test_hover_jitter_drifts_slowly_instead_of_shaking_from_frame_to_frame():
    from gcs.lab.posture_data import hover_jitter

    rng = np.random.default_rng(1)
    e = np.stack([hover_jitter(rng, 60, 0.1) for _ in range(300)])
    assert 0.07 < e.std() < 0.13  # the asked-for size
    # white jitter of the same size would move sqrt(2) x its std between frames; a drift far less
    assert np.diff(e, axis=1).std() < 0.7 * e.std()
    assert np.all(hover_jitter(rng, 10, 0.0) == 0)


def test_mirrored_windows_swap_sides_and_mirror_twice_is_the_original():
    from gcs.lab.posture_data import mirrored

    rng = np.random.default_rng(2)
    kp = rng.uniform(0, 100, (3, 5, 17, 3)).astype(np.float32)
    m = mirrored(kp)
    assert np.allclose(m[:, :, 5, 0], -kp[:, :, 6, 0])  # left shoulder <- right shoulder, x negated
    assert np.allclose(m[:, :, 15, 1:], kp[:, :, 16, 1:])
    assert np.allclose(m[:, :, 0], kp[:, :, 0] * [-1, 1, 1])  # the nose stays, mirrored
    assert np.allclose(mirrored(m), kp)


def test_pets_people_are_split_into_folds_by_person():
    from gcs.lab.posture_data import PETS_FOLDS, pets_fold

    ids = np.array([1, 1, 2, 3, 5, 8, 8, 13, 21, 3])
    f = pets_fold(ids, ids)
    for p in np.unique(ids):
        assert len(set(f[ids == p])) == 1  # a person is never in two folds
    assert set(f.tolist()) == set(range(PETS_FOLDS))


def test_training_arguments_out_of_range_are_refused(tmp_path, capsys):
    assert main(["train", "video", "--low-views", "1.5", "--out", str(tmp_path)]) == 2
    assert main(["train", "video", "--real-fold", "7", "--out", str(tmp_path)]) == 2
    assert "--real-fold" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def _standing_from_the_demo_view(seed: int):
    """Skeleton windows of simulated people standing, seen 5 m up, camera 30° down, at 15 Hz."""
    from drivers.sim import human as H
    from gcs.lab.posture_data import View, movenet_like, project_window

    rng = np.random.default_rng(seed)
    wins = []
    for i, height in enumerate((1.6, 1.75, 1.9)):
        motion = H.simulate_person([H.stand(4.0)], height_m=height, seed=seed + i, until_s=4.0).resampled(15.0)
        for az in (0.0, 90.0, 200.0):
            view = View(altitude_m=5.0, pitch_deg=30.0, azimuth_deg=az, offset_px=(rng.uniform(-300, 300), 0.0),
                        hfov_deg=70.0, jitter_deg=0.03)
            px = project_window(motion.joints_m[:40], view, rng)
            wins.append(movenet_like(px, rng, noise=0.01, miss=0.03))
    return np.stack(wins)


def test_the_committed_video_model_does_not_read_people_standing_in_the_demo_view_as_fallen():
    from fusion.video_posture import VideoPostureModel

    m = VideoPostureModel(threads=1)
    labels, p = m.classify(_standing_from_the_demo_view(5))
    assert labels.count("fall") == 0
    assert labels.count("stand") >= 0.75 * len(labels)
    assert p[:, POSTURES.index("stand")].mean() > 0.7


@pytest.mark.slow
def test_real_pets_windows_of_one_fold_share_no_person_with_the_training_split():
    from gcs.lab.posture_data import DataUnavailable, PETS_TEST_FOLD, video_splits

    try:
        tr, _, te = video_splits(tiny=True, real_test_fold=PETS_TEST_FOLD, real_repeat=2)
    except DataUnavailable as e:
        pytest.skip(str(e))
    real_tr = tr.select(tr.part == "pets")
    real_te = te.select(te.part == "pets")
    assert len(real_tr) and len(real_te)
    assert not set(real_tr.group.tolist()) & set(real_te.group.tolist())
    assert set(real_te.y.tolist()) <= {POSTURES.index("stand"), POSTURES.index("walk")}
    assert real_tr.x.shape[1:] == (40, 17, 3)


@pytest.mark.slow
def test_real_pose_keypoints_of_the_rendered_demo_are_not_read_as_falls():
    """The pose CNN the live demo runs (MoveNet) on the simulator's rendered people, seen from the
    demo's drone (5 m up, camera 30° down): people who stand or walk are not said to have fallen.
    (The model before low views and measured keypoint noise said "fall" for a third of them.)"""
    from fusion.video_posture import VideoPostureModel
    from gcs.lab.evals.posture import rendered_cameras, rendered_keypoints, rendered_windows

    m = VideoPostureModel(threads=1)
    ys, said = [], []
    for start in (11.0, 61.0):
        d = rendered_keypoints("demo", 1, start_s=start, seconds=3.2, cache=False)
        kp, y, ends = rendered_windows(d, m.n_frames, m.rate_hz)
        labels, _ = m.classify(kp, cameras=rendered_cameras("demo", d, ends))  # as the station does
        ys += y.tolist()
        said += labels
    upright = [s for y, s in zip(ys, said) if y in (POSTURES.index("stand"), POSTURES.index("walk"))]
    assert len(upright) >= 4
    assert "fall" not in upright
    right = [s == POSTURES[y] for y, s in zip(ys, said) if y >= 0]
    assert np.mean(right) >= 0.75


def _demo_camera(pitch_deg=-30.0):
    from fusion.types import CameraIntrinsics, CameraPose

    return CameraPose(0.0, 0.0, -9.0, 5.0, 0.0, pitch_deg, 0.0, CameraIntrinsics.from_hfov(1280, 720, 70.0))


def _body(camera, ankle_en, neck_en, neck_up_m, n_frames=10):
    """Keypoint windows (1, n, 17, 3) of a body with its ankles at ankle_en on the ground and its neck
    at neck_en, neck_up_m up; only shoulders and ankles are seen."""
    from fusion.ground import ground_to_pixel

    kp = np.zeros((1, n_frames, 17, 3), np.float32)
    a = ground_to_pixel(camera, [ankle_en])[0]
    nk = ground_to_pixel(camera, [neck_en], ground_up_m=neck_up_m)[0]
    for j, px in ((5, nk + [-6, 0]), (6, nk + [6, 0]), (15, a + [-4, 0]), (16, a + [4, 0])):
        kp[0, :, j, :2] = px
        kp[0, :, j, 2] = 0.8
    return kp


def test_upright_evidence_tells_an_upright_body_from_one_lying_along_or_across_the_line_of_sight():
    from fusion.video_posture import UPRIGHT_MIN_RATIO, upright_evidence

    cam = _demo_camera()
    standing = _body(cam, (1.0, 2.0), (1.0, 2.0), 1.45)
    along = _body(cam, (1.0, 2.0), (1.0, 3.4), 0.2)  # lying, head away from the drone
    across = _body(cam, (1.0, 2.0), (2.4, 2.0), 0.2)  # lying, head to the east
    r, a = upright_evidence(np.concatenate([standing, along, across]), cam)
    assert 0.95 < r[0] < 1.1 and a[0] < 3
    assert r[1] < UPRIGHT_MIN_RATIO and a[1] < 25  # looks upright in the image, but far too short
    assert a[2] > 45
    # no evidence without intrinsics, from a steep camera, or where ankles are not seen
    assert np.isnan(upright_evidence(standing, _demo_camera(-80.0))[0]).all()
    import dataclasses

    assert np.isnan(upright_evidence(standing, dataclasses.replace(cam, intrinsics=None))[0]).all()
    blind = standing.copy()
    blind[..., 15:17, 2] = 0.0
    assert np.isnan(upright_evidence(blind, cam)[0]).all()


def test_fall_needs_a_body_that_is_not_upright_and_stand_one_that_is_not_far_too_short():
    from fusion.video_posture import agree_with_geometry

    ratio = np.array([1.0, 1.0, 0.5, 0.5, 1.0, np.nan, 0.5])
    angle = np.array([3.0, 3.0, 5.0, 5.0, 80.0, np.nan, 5.0])
    said = ["fall", "stand", "stand", "fall", "fall", "fall", "jump"]
    assert agree_with_geometry(said, ratio, angle) == ["unknown", "stand", "unknown", "fall", "fall", "fall", "jump"]


def test_the_model_given_camera_poses_checks_its_labels_and_refuses_a_wrong_count():
    from fusion.posture import PostureInputError
    from fusion.video_posture import VideoPostureModel

    m = VideoPostureModel(threads=1)
    w = _standing_from_the_demo_view(6)
    labels, _ = m.classify(w, cameras=[None] * len(w))
    assert labels == m.classify(w)[0]  # no pose, no change
    with pytest.raises(PostureInputError):
        m.classify(w, cameras=[None])
