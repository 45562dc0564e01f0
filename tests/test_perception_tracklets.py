"""Offline post-processing (stitching, interpolation), test-time-flip fusion, on synthetic boxes."""
import numpy as np
import pytest

from fusion.detect import DetectorConfig, PersonDetector, weighted_box_fusion
from fusion.trackers import make_tracker
from fusion.tracklets import (StitchParams, Tracklet, TrackRecorder, colour_descriptor, interpolate,
                              mot_rows, postprocess, smooth_sizes, stitch)
from fusion.types import Detection

RED, BLUE = (30, 30, 200), (200, 60, 30)  # BGR shirts


def box(cx, cy, w=30.0, h=80.0):
    return (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)


def person_image(people, size=(300, 600)):
    """A grey frame with each (box, shirt, trousers) painted as two colour blocks."""
    img = np.full((*size, 3), 128, np.uint8)
    for (x1, y1, x2, y2), top, bottom in people:
        ym = int((y1 + y2) / 2)
        img[int(y1):ym, int(x1):int(x2)] = top
        img[ym:int(y2), int(x1):int(x2)] = bottom
    return img


def walker(tid, frames, x0, vx, shirt, trousers=(40, 40, 40), y=150.0):
    t = Tracklet(tid)
    for f in frames:
        b = box(x0 + vx * f, y)
        t.add(f, b, 0.9, colour_descriptor(person_image([(b, shirt, trousers)]), b))
    return t


def test_interpolation_fills_a_short_gap_and_leaves_a_long_one():
    t = Tracklet(1)
    t.add(1, (0, 0, 10, 20), 0.9)
    t.add(4, (30, 0, 40, 20), 0.6)  # two frames missing
    t.add(30, (60, 0, 70, 20), 0.9)  # 25 missing: more than max_gap
    (out,) = interpolate([t], max_gap=10)
    assert out.frames == [1, 2, 3, 4, 30]
    assert out.boxes[1] == pytest.approx((10, 0, 20, 20))
    assert out.boxes[2] == pytest.approx((20, 0, 30, 20))
    assert out.scores[1] == pytest.approx(0.6)
    with pytest.raises(ValueError, match="max_gap"):
        interpolate([t], max_gap=-1)


def test_size_smoothing_removes_width_jitter_and_keeps_the_walk():
    t = Tracklet(1)
    widths = [30, 30, 44, 30, 30, 30, 18, 30, 30]  # an arm swing, a narrow stride
    for f, w in enumerate(widths, start=1):
        t.add(f, box(100 + 5 * f, 150, w=w, h=80 + (f == 5) * 20), 0.9)
    (out,) = smooth_sizes([t], window=5)
    assert out.frames == t.frames and out.scores == t.scores
    for f, b in zip(out.frames, out.boxes):
        assert b == pytest.approx(box(100 + 5 * f, 150))  # every outlier gone, centres kept
    (same,) = smooth_sizes([t], window=1)
    assert same.boxes == t.boxes
    with pytest.raises(ValueError, match="window"):
        smooth_sizes([t], window=0)


def test_stitching_joins_one_person_across_a_gap():
    a = walker(1, range(1, 21), 50, 3.0, RED)
    b = walker(2, range(31, 51), 50, 3.0, RED)  # the same walk, after 10 unseen frames
    out = stitch([a, b])
    assert [t.track_id for t in out] == [1]
    assert out[0].frames == list(range(1, 21)) + list(range(31, 51))
    (filled,) = postprocess([a, b], max_gap=10)
    assert filled.frames == list(range(1, 51))


def test_stitching_does_not_join_two_people():
    a = walker(1, range(1, 21), 50, 3.0, RED)
    # same place and motion but another shirt: a different person
    other_shirt = walker(2, range(31, 51), 50, 3.0, BLUE)
    assert len(stitch([a, other_shirt])) == 2
    # same shirt but somewhere the first walker cannot have got to
    far = walker(3, range(31, 51), 450, -3.0, RED)
    assert len(stitch([a, far])) == 2
    # same shirt but overlapping in time: two people at once
    both = walker(4, range(15, 40), 50, 3.0, RED, y=230.0)
    assert len(stitch([a, both])) == 2
    # a gap longer than max_gap
    late = walker(5, range(80, 90), 50, 3.0, RED)
    assert len(stitch([a, late], StitchParams(max_gap=40))) == 2


def test_stitching_picks_the_right_successor_among_two():
    a = walker(1, range(1, 21), 50, 3.0, RED)
    c = walker(2, range(1, 21), 400, -3.0, BLUE)
    # both reappear after the gap; each must continue its own track
    a2 = walker(3, range(31, 51), 50, 3.0, RED)
    c2 = walker(4, range(31, 51), 400, -3.0, BLUE)
    out = {t.track_id: t for t in stitch([c2, a, a2, c])}
    assert sorted(out) == [1, 2]
    assert out[1].frames[-1] == 50 and out[2].frames[-1] == 50
    assert out[1].boxes[-1] == pytest.approx(box(50 + 3.0 * 50, 150))  # the red walker, rightwards
    assert out[2].boxes[-1] == pytest.approx(box(400 - 3.0 * 50, 150))


def test_recorder_keeps_confirmed_tracks_from_their_first_frame_with_detection_boxes():
    tracker = make_tracker("sort", n_init=3)
    rec = TrackRecorder()
    for f in range(1, 11):
        b = box(100 + 4 * f, 150)
        dets = [Detection(b, 0.9)]
        if f == 2:
            dets.append(Detection(box(500, 150), 0.9))  # one-frame noise: never confirmed
        tracker.update(dets)
        rec.observe(f, tracker, person_image([(b, RED, (40, 40, 40))]))
    (t,) = rec.tracklets()
    assert t.frames == list(range(1, 11))  # including the two tentative frames
    assert t.boxes[4] == pytest.approx(box(120, 150))  # the detection, not the Kalman box
    assert all(d is not None for d in t.descriptors)
    rows = mot_rows([t])
    assert rows[0].startswith("1,1,") and len(rows) == 10


def test_colour_descriptor_tells_shirts_apart_and_refuses_empty_boxes():
    b = box(100, 150)
    red = colour_descriptor(person_image([(b, RED, (40, 40, 40))]), b)
    red2 = colour_descriptor(person_image([(box(300, 150), RED, (40, 40, 40))]), box(300, 150))
    blue = colour_descriptor(person_image([(b, BLUE, (40, 40, 40))]), b)
    assert red @ red2 == pytest.approx(1.0, abs=1e-5)
    assert red @ blue < 0.9
    img = person_image([])
    assert colour_descriptor(img, (10, 10, 10, 50)) is None  # zero width
    assert colour_descriptor(img, (700, 10, 720, 50)) is None  # outside the image
    assert colour_descriptor(img, (np.nan, 10, 20, 50)) is None


def test_wbf_averages_agreeing_passes_and_halves_a_lone_box():
    a = (np.array([[0, 0, 10, 20], [100, 0, 110, 20]], float), np.array([0.8, 0.6]))
    b = (np.array([[2, 0, 12, 20]], float), np.array([0.8]))
    boxes, scores = weighted_box_fusion([a, b], iou_threshold=0.55)
    order = np.argsort(boxes[:, 0])
    assert boxes[order[0]] == pytest.approx([1, 0, 11, 20])
    assert scores[order[0]] == pytest.approx(0.8)
    assert scores[order[1]] == pytest.approx(0.3)  # seen in one pass of two
    e, s = weighted_box_fusion([])
    assert e.shape == (0, 4) and s.shape == (0,)


def test_flip_pass_maps_boxes_back_to_the_unmirrored_frame():
    """A person left of centre must come back left of centre from the mirrored pass."""
    from drivers.datasets import vtest_avi
    import cv2

    cap = cv2.VideoCapture(str(vtest_avi()))
    ok, img = cap.read()
    cap.release()
    assert ok
    det = PersonDetector(config=DetectorConfig())
    views = det.views(img.shape[1], img.shape[0])
    plain = det.merge(*det.detect_views(img, views))
    mirrored = det.merge(*det.detect_views(img, views, flip=True))
    assert plain and mirrored
    pb = np.array([d.box_xyxy for d in plain])
    from fusion.detect import iou_matrix

    best = iou_matrix(np.array([d.box_xyxy for d in mirrored]), pb).max(axis=1)
    assert np.median(best) > 0.6  # the same people in the same places
    fused = PersonDetector(config=DetectorConfig(flip=True)).detect(img)
    assert len(fused) >= len(plain) - 1


def _coloured_dets(boxes_colours, img_size=(300, 600)):
    img = person_image([(b, c, (40, 40, 40)) for b, c in boxes_colours], img_size)
    return [Detection(b, 0.9, embedding=colour_descriptor(img, b)) for b, _ in boxes_colours]


@pytest.mark.parametrize("colour, same_id", [(RED, True), (BLUE, False)])
def test_sort_recovery_refinds_a_lost_person_by_colour_and_not_a_stranger(colour, same_id):
    """A walker unseen for 6 frames turns up off the Kalman prediction (it stopped): with the same
    shirt the track continues; a different shirt there is someone else and gets a new id."""
    tracker = make_tracker("sort", iou_threshold=0.2, recover_max_app=0.12)
    plain = make_tracker("sort", iou_threshold=0.2)  # recovery off
    for f in range(1, 11):
        dets = _coloured_dets([(box(100 + 8 * f, 150), RED)])
        ids = {s.track_id for s in tracker.update(dets)}
        plain.update(dets)
    assert ids == {"1"}
    for _ in range(6):  # occluded
        tracker.update([])
        plain.update([])
    # reappears where it was last seen, not where it would have walked to
    back = _coloured_dets([(box(100 + 8 * 11, 150), colour)])
    for _ in range(3):
        out = tracker.update(back)
        out_plain = plain.update(back)
    assert [s.track_id for s in out] == (["1"] if same_id else ["2"])
    assert [s.track_id for s in out_plain] == ["2"]  # the IoU gate alone loses it


def test_deepsort_leaves_recovery_to_its_cascade():
    tracker = make_tracker("deepsort", recover_max_app=0.12)
    d = _coloured_dets([(box(100, 150), RED)])[0]
    assert tracker._recover(d) is False


def test_track_and_bench_options_are_checked(tmp_path):
    import subprocess
    import sys

    def gcs(*args):
        return subprocess.run([sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True,
                              timeout=300)

    r = gcs("track", "x.avi", "-o", str(tmp_path / "o.txt"), "--max-gap", "-1")
    assert r.returncode == 2 and "--max-gap must be >= 0" in r.stderr
    r = gcs("track", "x.avi", "-o", str(tmp_path / "o.txt"), "--flip-views", "-1")
    assert r.returncode == 2 and "--flip-views must be >= 0" in r.stderr
    for bad in ("sort+mirror", "sort+flip0", "sort+flipx"):
        r = gcs("bench", "tracking", "--configs", bad, "--out", str(tmp_path))
        assert r.returncode == 2 and "is not TRACKER, TRACKER+flip or TRACKER+flipN" in r.stdout, bad


def test_bench_configs_parse_selective_flip():
    from gcs.lab.benchmarks.tracking import _parse_config

    assert _parse_config("sort") == ("sort", False, 0)
    assert _parse_config("sort+flip") == ("sort", True, 0)
    assert _parse_config("deepsort+flip2") == ("deepsort", True, 2)


def _bare_detector(**cfg) -> PersonDetector:
    """The merge/selection logic without loading the network."""
    det = object.__new__(PersonDetector)
    det.config = DetectorConfig(**cfg)
    return det


def test_selective_flip_mirrors_only_the_most_unsure_views():
    det = _bare_detector(flip=True, flip_views=2, flip_below=0.6)
    scores = [np.array([0.9, 0.95]), np.array([0.2, 0.3, 0.5]), np.array([]), np.array([0.4]),
              np.array([0.55, 0.2, 0.9])]
    assert det.flip_selection(scores) == [1, 4]  # 3 and 2 unsure boxes; view 3 has only 1
    assert det.flip_selection([np.array([0.9]), np.array([0.7, 0.99])]) == []  # all sure: no flip
    assert _bare_detector(flip=True).flip_selection(scores) == [0, 1, 2, 3, 4]  # 0 = every view
    assert _bare_detector(flip=False, flip_views=2).flip_selection(scores) == []


def test_partial_flip_fuses_inside_the_mirrored_views_and_keeps_the_rest():
    """Mirrored pass over the left view only: a person there seen by both passes is fused; one
    seen there only by the first pass drops to half its score; a person in the right view (never
    mirrored) keeps their score instead of being halved for a pass that never looked."""
    det = _bare_detector(flip=True, flip_views=1, min_height_px=20)
    left_view, right_view = (0, 0, 300, 300), (300, 0, 600, 300)
    both, left_only, right = box(100, 150), box(220, 150), box(450, 150)
    first = (np.array([both, left_only, right]), np.array([0.8, 0.25, 0.25]))
    mirrored = (np.array([np.add(both, (4, 0, 4, 0))]), np.array([0.6]))
    out = {d.box_xyxy[0] // 100: d for d in det.merge(*first, mirrored, [left_view])}
    assert sorted(out) == [0, 4]  # left_only: 0.25 / 2 < 0.15, gone
    assert out[0].score == pytest.approx(0.7)
    assert out[0].box_xyxy[0] == pytest.approx(both[0] + 4 * 0.6 / 1.4)  # score-weighted mean
    assert out[4].score == pytest.approx(0.25) and out[4].box_xyxy == pytest.approx(right)
    # the mirrored pass over every view halves the unseen right person too
    full = det.merge(*first, mirrored)
    assert [round(d.score, 3) for d in full] == [0.7]


def test_sort_reports_the_detection_box_and_bridges_one_missed_frame():
    dets = [[Detection(box(100 + 10 * f, 150), 0.9)] for f in range(6)]
    kal = make_tracker("sort", iou_threshold=0.2)
    det = make_tracker("sort", iou_threshold=0.2, report_box="detection", report_lost=1)
    for d in dets:
        a, b = kal.update(d), det.update(d)
    assert b[0].box_xyxy == pytest.approx(dets[-1][0].box_xyxy)  # exactly the detection
    assert a[0].box_xyxy != pytest.approx(dets[-1][0].box_xyxy)  # the filter's estimate
    assert kal.update([]) == []
    gap = det.update([])  # one missed frame: still reported, at its predicted box
    assert [s.track_id for s in gap] == ["1"] and gap[0].time_since_update == 1
    assert gap[0].box_xyxy[0] > dets[-1][0].box_xyxy[0]  # moved on with the walker's velocity
    assert det.update([]) == []  # two missed frames: not reported
    with pytest.raises(ValueError, match="report_box"):
        make_tracker("sort", report_box="smoothed")


def test_sort_reports_the_median_size_of_recent_detections_about_this_detection():
    widths = [30, 30, 30, 30, 48, 30, 14]
    dets = [[Detection(box(100 + 10 * f, 150, w=w), 0.9)] for f, w in enumerate(widths)]
    raw = make_tracker("sort", iou_threshold=0.2, report_box="detection")
    med = make_tracker("sort", iou_threshold=0.2, report_box="detection", report_size=5)
    for f, d in enumerate(dets):
        a, b = raw.update(d), med.update(d)
        if f >= 2:
            assert b[0].box_xyxy == pytest.approx(box(100 + 10 * f, 150))  # the walker, steady
    assert a[0].box_xyxy == pytest.approx(dets[-1][0].box_xyxy)  # without: the jittering box
    with pytest.raises(ValueError, match="report_size"):
        make_tracker("sort", report_size=-1)
