"""Kalman filter, association and track lifecycle of SORT and DeepSORT on synthetic boxes."""
import dataclasses

import numpy as np
import pytest

from fusion.detect import iou_matrix, nms, tile_grid
from fusion.kalman import BoxKalman, warp_state, xyah_to_xyxy, xyxy_to_xyah
from fusion.sort import linear_assignment
from fusion.trackers import TRACKERS, make_tracker
from fusion.types import Detection


def box(cx, cy, w=30.0, h=80.0):
    return (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)


def det(cx, cy, emb=None, **kw):
    return Detection(box(cx, cy, **kw), 0.9, embedding=None if emb is None else np.asarray(emb, float))


def test_kalman_learns_constant_velocity_and_predicts_ahead():
    kf = BoxKalman()
    mean, cov = kf.initiate(np.array(box(100, 200)))
    for k in range(1, 20):
        mean, cov = kf.predict(mean, cov)
        mean, cov = kf.update(mean, cov, np.array(box(100 + 4 * k, 200 - 1 * k)))
    assert mean[4] == pytest.approx(4.0, abs=0.3)
    assert mean[5] == pytest.approx(-1.0, abs=0.3)
    for _ in range(5):  # five frames unseen: the prediction keeps walking
        mean, cov = kf.predict(mean, cov)
    pred = xyah_to_xyxy(mean[:4])
    assert iou_matrix(pred, np.array(box(100 + 4 * 24, 200 - 24)))[0, 0] > 0.8
    # the gate admits the true next box and rejects one far away
    d = kf.gating_distance(mean, cov, np.array([box(100 + 4 * 25, 200 - 25), box(600, 50)]))
    assert d[0] < 9.49 < d[1]


def test_box_conversions_round_trip():
    b = np.array([[10.0, 20.0, 40.0, 100.0], [0.0, 0.0, 5.0, 7.0]])
    assert np.allclose(xyah_to_xyxy(xyxy_to_xyah(b)), b)


def test_ego_motion_moves_the_state_with_the_camera():
    kf = BoxKalman()
    mean, cov = kf.initiate(np.array(box(100, 100)))
    mean[4] = 2.0
    shifted, _ = warp_state(mean, cov, np.array([[1, 0, 50], [0, 1, -20]], float))
    assert shifted[:2] == pytest.approx([150, 80])
    assert shifted[3] == pytest.approx(mean[3])
    zoomed, zcov = warp_state(mean, cov, np.diag([2.0, 2.0, 1.0]))  # a homography: zoom x2
    assert zoomed[:2] == pytest.approx([200, 200])
    assert zoomed[3] == pytest.approx(2 * mean[3])
    assert zoomed[4] == pytest.approx(4.0)
    assert zcov[0, 0] == pytest.approx(4 * cov[0, 0])
    with pytest.raises(ValueError, match="2x3 or 3x3"):
        warp_state(mean, cov, np.eye(2))


def test_linear_assignment_leaves_costly_pairs_unmatched():
    cost = np.array([[0.1, 0.9], [0.8, 0.95], [0.2, 0.05]])
    matches, ur, uc = linear_assignment(cost, max_cost=0.5)
    assert sorted(matches) == [(0, 0), (2, 1)]
    assert ur == [1] and uc == []
    assert linear_assignment(np.zeros((0, 3)), 0.5) == ([], [], [0, 1, 2])


@pytest.mark.parametrize("size, grid", [((768, 576), (3, 2)), ((640, 360), (4, 2)), ((1280, 720), (4, 2)),
                                        ((640, 480), (3, 2)), ((720, 1280), (1, 2))])
def test_the_station_s_detector_cuts_any_frame_into_near_square_tiles(size, grid):
    from fusion.detect import PersonDetector
    from gcs.perception import LIVE_DETECTOR

    det = PersonDetector(config=LIVE_DETECTOR)
    assert det.grid(*size) == grid
    views = det.views(*size)
    assert len(views) == grid[0] * grid[1]
    for x1, y1, x2, y2 in views:
        assert 0.7 < (x2 - x1) / (y2 - y1) < 1.45
    assert max(v[2] for v in views) == size[0] and max(v[3] for v in views) == size[1]
    fixed = PersonDetector(config=dataclasses.replace(LIVE_DETECTOR, square_tiles=False))
    assert fixed.grid(*size) == LIVE_DETECTOR.tiles  # a grid asked for is the grid used


def test_nms_removes_duplicates_and_tile_fragments():
    boxes = np.array([box(100, 100), box(102, 101), box(300, 100), (85, 60, 115, 95)])
    scores = np.array([0.9, 0.8, 0.7, 0.95])  # the last is the top half of the first
    assert sorted(nms(boxes, scores, iou_threshold=0.5)) == [0, 2, 3]
    assert sorted(nms(boxes, scores, iou_threshold=0.5, ios_threshold=0.8)) == [2, 3]


def test_tiles_cover_the_frame_with_overlap():
    tiles = tile_grid(768, 576, 3, 2, 0.25)
    assert len(tiles) == 6
    assert min(t[0] for t in tiles) == 0 and max(t[2] for t in tiles) == 768
    assert min(t[1] for t in tiles) == 0 and max(t[3] for t in tiles) == 576
    assert tiles[1][0] < tiles[0][2]  # neighbours overlap
    with pytest.raises(ValueError):
        tile_grid(768, 576, 0, 2, 0.25)


@pytest.mark.parametrize("name", sorted(TRACKERS))
def test_lifecycle_tentative_confirmed_lost_deleted(name):
    tr = make_tracker(name, n_init=3, max_age=5)
    seen = []
    for k in range(10):
        snaps = tr.update([det(100 + 3 * k, 200), det(400 - 3 * k, 200)])
        seen.append(sorted(s.track_id for s in snaps))
    assert seen[0] == [] and seen[1] == []  # tentative: not reported
    assert all(s == ["1", "2"] for s in seen[2:])  # confirmed after 3 hits, ids kept
    for _ in range(3):  # the first person leaves for 3 frames (within max_age)
        snaps = tr.update([det(400 - 3 * 13, 200)])
    assert [s.track_id for s in snaps] == ["2"]
    assert len(tr.tracks) == 2  # person 1 is kept, lost, not reported
    for k in range(13, 22):  # both visible again: person 1 resumes its id
        snaps = tr.update([det(100 + 3 * k, 200), det(400 - 3 * k, 200)])
    assert sorted(s.track_id for s in snaps) == ["1", "2"]
    for _ in range(7):  # person 1 gone longer than max_age: deleted
        tr.update([det(400 - 3 * 22, 200)])
    assert [t.track_id for t in tr.tracks] == [2]
    for _ in range(3):  # a newcomer gets a fresh id
        snaps = tr.update([det(400 - 3 * 22, 200), det(100, 400)])
    assert sorted(s.track_id for s in snaps) == ["2", "3"]


def test_each_tracker_instance_owns_its_ids():
    a, b = make_tracker("sort", n_init=1), make_tracker("sort", n_init=1)
    for _ in range(3):
        a.update([det(50, 50), det(200, 50)])
    assert [s.track_id for s in b.update([det(300, 300)])] == ["1"]
    assert make_tracker("sort", id_prefix="v", n_init=1).update([det(1, 1)])[0].track_id == "v1"


def test_unknown_tracker_name_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid names: sort, deepsort"):
        make_tracker("bytetrack")
    with pytest.raises(TypeError):
        make_tracker("sort", no_such_param=1)


def test_ego_motion_keeps_ids_through_a_sudden_camera_pan():
    """The drone yaws: every person jumps 60 px left in one frame."""
    def run(use_ego):
        tr = make_tracker("sort", n_init=2)
        ids = set()
        for k in range(12):
            shift = -60.0 if k >= 6 else 0.0
            dets = [det(200 + 2 * k + shift, 200, w=30), det(500 + shift, 300, w=30)]
            ego = np.array([[1, 0, -60.0], [0, 1, 0]]) if use_ego and k == 6 else None
            ids |= {s.track_id for s in tr.update(dets, ego_motion=ego)}
        return ids

    assert run(True) == {"1", "2"}
    assert len(run(False)) > 2  # without the camera's motion the same people get new ids


def test_deepsort_uses_appearance_to_recover_a_person_after_occlusion():
    """Two people walk together; A is hidden for 8 frames and reappears next to B's spot."""
    red, blue = np.eye(8)[0], np.eye(8)[1]
    tr = make_tracker("deepsort", n_init=2, max_age=20)
    for k in range(8):
        tr.update([det(100 + 5 * k, 200, red), det(300, 200, blue)])
    for k in range(8, 16):  # A hidden; B still
        tr.update([det(300, 200, blue)])
    # A reappears where its motion predicts, B stays: both keep their ids
    snaps = tr.update([det(100 + 5 * 16, 200, red), det(300, 200, blue)])
    snaps = tr.update([det(100 + 5 * 17, 200, red), det(300, 200, blue)])
    by_pos = {round(s.box_xyxy[0]): s.track_id for s in snaps}
    assert sorted(by_pos.values()) == ["1", "2"]
    assert by_pos[min(by_pos)] == "1"
    # a blue-looking stranger at A's predicted spot is not taken for A
    tr2 = make_tracker("deepsort", n_init=2, max_age=20)
    for k in range(8):
        tr2.update([det(100 + 5 * k, 200, red)])
    for k in range(8, 12):
        tr2.update([])
    ids = set()
    for k in range(12, 16):
        ids |= {s.track_id for s in tr2.update([det(100 + 5 * k, 200, blue)])}
    assert "1" not in ids


def test_tracks_keep_skeleton_history_for_posture():
    tr = make_tracker("sort", n_init=1)
    for k in range(5):
        snaps = tr.update([det(100 + k, 100)])
        kp = np.full((17, 3), float(k), np.float32)
        tr.attach_pose(snaps[0].track_id, kp)
    t = tr.track("1")
    assert [f for f, _ in t.skeletons] == [1, 2, 3, 4, 5]
    assert t.skeletons[-1][1][0, 0] == 4.0
    assert tr.snapshots()[0].keypoints is not None
    with pytest.raises(KeyError):
        tr.track("99")


def test_cli_tracker_choices_are_the_registry():
    from gcs.commands.track import TRACKER_NAMES

    assert sorted(TRACKER_NAMES) == sorted(TRACKERS)


def test_tfjs_graph_patch_adds_the_attributes_tf2onnx_needs(tmp_path):
    import json

    from gcs.commands.models import patch_tfjs_graph

    graph = {"modelTopology": {"node": [
        {"name": "c", "op": "_FusedConv2D", "attr": {"num_args": {"i": "2"}}},
        {"name": "d", "op": "FusedDepthwiseConv2dNative", "attr": {"num_args": {"i": "1"}}},
        {"name": "k", "op": "TopKV2", "attr": {}},
        {"name": "x", "op": "Relu"}]}}
    f = tmp_path / "model.json"
    f.write_text(json.dumps(graph))
    patch_tfjs_graph(f)
    nodes = {n["name"]: n for n in json.loads(f.read_text())["modelTopology"]["node"]}
    assert nodes["c"]["attr"]["TArgs"] == {"list": {"type": ["DT_FLOAT", "DT_FLOAT"]}}
    assert nodes["d"]["attr"]["TArgs"] == {"list": {"type": ["DT_FLOAT"]}}
    assert nodes["k"]["attr"]["index_type"] == {"type": "DT_INT32"}
    assert "TArgs" not in nodes["x"].get("attr", {})


RED, GREEN = np.eye(8)[0], np.eye(8)[3]  # two people's colour descriptors (unit vectors)


@pytest.mark.parametrize("gate", [0.0, 0.2])
def test_a_differently_dressed_person_stepping_into_a_track_does_not_take_its_id(gate):
    """Two people meet: the tracked one (red) is hidden behind the other (green), who stands where
    red was predicted. IoU alone hands red's id to green; the colour gate keeps it red's."""
    tr = make_tracker("sort", n_init=2, max_age=10, recover_max_app=0.12, match_max_app=gate)
    for k in range(5):
        tr.update([det(100 + 4 * k, 200, RED), det(300, 200, GREEN)])
    for k in range(5, 8):  # red hidden; green walks into red's predicted place
        snaps = tr.update([det(100 + 4 * k, 200, GREEN)])
    shown = {s.track_id for s in snaps}
    if gate == 0.0:
        assert "1" in shown  # the baseline the gate fixes: red's id now on green
    else:
        assert "1" not in shown
        for k in range(8, 11):  # red steps out again: re-found by position and colour
            snaps = tr.update([det(100 + 4 * k + 40, 200, RED), det(100 + 4 * k, 200, GREEN)])
        red = [s for s in snaps if abs((s.box_xyxy[0] + s.box_xyxy[2]) / 2 - (100 + 4 * 10 + 40)) < 5]
        assert [s.track_id for s in red] == ["1"]


def test_the_colour_gate_ignores_tracks_and_detections_without_descriptors():
    tr = make_tracker("sort", n_init=2, match_max_app=0.2)
    for k in range(4):
        snaps = tr.update([det(100 + 4 * k, 200)])  # no descriptors at all: plain IoU matching
    assert [s.track_id for s in snaps] == ["1"]
    snaps = tr.update([det(116, 200, GREEN)])  # the first descriptor a track meets is not gated
    assert [s.track_id for s in snaps] == ["1"]


@pytest.mark.parametrize("adopt", [False, True])
def test_a_person_half_hidden_as_they_reappear_keeps_their_id_once_their_new_track_confirms(adopt):
    """Lost for 3 frames, the person comes back where the IoU gate no longer reaches, their first
    box's colours mixed with the occluder's (too far for re-finding on that one box); the next boxes
    are their own colours. With adoption the track that confirms is recognised as the lost one."""
    mixed = (RED + 0.6 * GREEN) / np.linalg.norm(RED + 0.6 * GREEN)
    tr = make_tracker("sort", n_init=3, max_age=10, recover_max_app=0.12, adopt_on_confirm=adopt)
    for k in range(5):
        tr.update([det(100 + 4 * k, 200, RED)])
    for _ in range(3):
        tr.update([])
    ids = set()
    for k, emb in zip(range(8, 12), (mixed, RED, RED, RED)):
        ids |= {s.track_id for s in tr.update([det(100 + 4 * k + 40, 200, emb)])}
    assert ids == ({"1"} if adopt else {"2"})
    assert len(tr.tracks) == (1 if adopt else 2)


BLUE = np.eye(8)[5]
RED2 = (RED + 0.426 * np.eye(8)[7]) / np.linalg.norm(RED + 0.426 * np.eye(8)[7])  # 0.08 from RED


def _away_and_back(tr, back_emb, *, away=10, others=(), gone=()):
    """Red walks for 5 frames and leaves for `away` frames (its track dies of age), while the
    `others` (colours) stand still and the `gone` (colours) are seen for 3 frames and leave; then
    someone wearing `back_emb` enters on the far side. Returns the ids reported for the newcomer."""
    for k in range(5):
        tr.update([det(100 + 4 * k, 200, RED)] + [det(300 + 60 * i, 200, c) for i, c in enumerate(others)]
                  + ([det(600 + 60 * i, 300, c) for i, c in enumerate(gone)] if k < 3 else []))
    for _ in range(away):
        tr.update([det(300 + 60 * i, 200, c) for i, c in enumerate(others)])
    ids = set()
    for k in range(4):
        snaps = tr.update([det(700 - 4 * k, 100, back_emb)] + [det(300 + 60 * i, 200, c) for i, c in enumerate(others)])
        ids |= {s.track_id for s in snaps if s.box_xyxy[1] < 150}
    return ids


def _reid_tracker(**kw):
    return make_tracker("sort", n_init=2, max_age=3, recover_max_app=0.12, adopt_on_confirm=True, **kw)


@pytest.mark.parametrize("reid", [0.0, 0.1])
def test_a_person_back_in_view_after_their_track_died_gets_their_old_id_back(reid):
    tr = _reid_tracker(reid_max_app=reid, reid_margin=0.1)
    ids = _away_and_back(tr, RED, others=(GREEN,))
    assert ids == ({"1"} if reid else {"3"})  # green is 2: with re-identification red is 1 again


def test_a_stranger_coming_in_gets_a_new_id_and_an_old_id_is_not_given_twice():
    tr = _reid_tracker(reid_max_app=0.1, reid_margin=0.1)
    assert _away_and_back(tr, BLUE, others=(GREEN,)) == {"3"}
    tr = _reid_tracker(reid_max_app=0.1, reid_margin=0.1)
    _away_and_back(tr, RED)  # red is 1 again
    for _ in range(5):  # the new-found red leaves again, and red turns up twice (a duplicate)
        tr.update([])
    ids = [s.track_id for k in range(3) for s in tr.update([det(200, 100, RED), det(500, 100, RED)])]
    assert sorted(set(ids)) == ["3", "4"]  # two reds at once: neither is singled out


def test_colours_that_someone_else_wears_give_no_old_id():
    # a look-alike in view now, or a look-alike who left too: the colours do not single red out
    assert _away_and_back(_reid_tracker(reid_max_app=0.1, reid_margin=0.1), RED, others=(RED,)) == {"3"}
    assert _away_and_back(_reid_tracker(reid_max_app=0.1, reid_margin=0.1), RED, gone=(RED2,)) == {"3"}
    # the same look-alike with a wider tolerance for one person's colours: taken for red's, the newest id
    assert _away_and_back(_reid_tracker(reid_max_app=0.1, reid_margin=0.1, reid_same_app=0.1), RED,
                          gone=(RED2,)) == {"1"}


def test_the_gallery_forgets_after_reid_max_frames():
    assert _away_and_back(_reid_tracker(reid_max_app=0.1, reid_margin=0.1, reid_max_frames=20), RED, away=10) == {"1"}
    assert _away_and_back(_reid_tracker(reid_max_app=0.1, reid_margin=0.1, reid_max_frames=20), RED, away=30) == {"2"}
