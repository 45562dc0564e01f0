"""The truth score behind the demo's summary line: tracks matched to the world's people by IoU in the
same frame, tags scored against the watch that person wears (gcs/stages/sim_truth.py)."""
from fusion.types import Tag, TrackSnapshot
from gcs.stages.sim_truth import TruthScore, match_tracks


def track(tid, box, since=0):
    return TrackSnapshot(tid, box, 0.9, 10, 10, since)


def truth(seq, *people):
    return {"seq": seq, "t_capture_s": seq / 15, "people": [
        {"person_id": p, "watch_id": w, "box_xyxy": list(b), "ground_en_m": [0, 0], "visible_fraction": 1.0}
        for p, w, b in people]}


def test_tracks_match_the_person_whose_box_overlaps_most_and_stale_tracks_do_not():
    people = truth(1, ("p1", "w01", (0, 0, 10, 30)), ("p2", None, (12, 0, 22, 30)))["people"]
    m = match_tracks([track("a", (11, 1, 21, 31)), track("b", (1, 0, 11, 30)), track("c", (0, 0, 10, 30), since=2),
                      track("d", (100, 100, 110, 130))], people)
    assert {k: v["person_id"] for k, v in m.items()} == {"a": "p2", "b": "p1"}


def test_tags_are_scored_against_the_watch_of_the_person_under_the_track():
    s = TruthScore()
    s.add_truth(truth(5, ("p1", "w01", (0, 0, 10, 30)), ("p2", "w02", (50, 0, 60, 30))), now_s=100.0)
    s.add_tracks(5, [track("1", (0, 0, 10, 30)), track("2", (50, 0, 60, 30))])
    s.add_tracks(6, [track("3", (0, 0, 10, 30))])  # a frame whose truth never came: not guessed
    s.add_tags([Tag(1.0, "1", "w01", 0.9, "tagged"), Tag(1.0, "2", "w01", 0.9, "tagged"),
                Tag(1.0, "3", "w01", 0.9, "tagged"), Tag(1.0, "2", "w02", 0.5, "tentative"),
                Tag(1.0, "1", None, 0.2, "unknown")], now_s=112.5)
    out = s.summary()
    assert (out["tags_correct"], out["tags_wrong"], out["tags_unscored"], out["tags_tagged"]) == (1, 1, 1, 3)
    assert out["accuracy"] == 0.5
    assert out["correct_pairs"] == [("1", "w01")] and out["wrong_pairs"] == [("2", "w01")]
    assert out["first_correct_tag_s"] == 12.5
    assert out["frames_tracked"] == 1 and out["frames_unmatched"] == 1
    assert out["tracks"] == 3 and out["tracks_matched"] == 2


def test_a_person_without_a_watch_tagged_with_one_is_wrong_and_nothing_tagged_means_no_accuracy():
    s = TruthScore()
    assert s.summary()["accuracy"] is None and s.summary()["first_correct_tag_s"] is None
    s.add_truth(truth(1, ("p4", None, (0, 0, 10, 30))), now_s=0.0)
    s.add_tracks(1, [track("9", (0, 0, 10, 30))])
    s.add_tags([Tag(1.0, "9", "w03", 0.95, "tagged")], now_s=1.0)
    assert s.summary()["tags_wrong"] == 1 and s.summary()["accuracy"] == 0.0


def test_each_persons_ids_and_why_each_ended_are_reported():
    """p1 keeps one id; p2's first id is lost while p2 stays in view and a second one takes over;
    p3's id ends when p3 walks out of view, and a new one starts when they come back."""
    s = TruthScore()
    p1, p2, p3 = ("p1", "w01", (0, 0, 10, 30)), ("p2", "w02", (50, 0, 60, 30)), ("p3", None, (100, 0, 110, 30))
    for seq in range(1, 61):
        people = [p1, p2] + ([p3] if seq <= 20 or seq > 40 else [])
        s.add_truth(truth(seq, *people), now_s=seq / 15)
        tracks = [track("1", p1[2]), track("2" if seq <= 30 else "5", p2[2])]
        if seq <= 20:
            tracks.append(track("3", p3[2]))
        elif seq > 40:
            tracks.append(track("7", p3[2]))
        s.add_tracks(seq, tracks)
        if seq == 45:
            s.add_tags([Tag(1.0, "1", "w01", 0.9, "tagged"), Tag(1.0, "5", "w02", 0.9, "tagged")], now_s=seq / 15)
    out = s.summary()
    assert out["ids_per_person"] == {"p1": 1, "p2": 2, "p3": 2}
    ends = {r["track"]: r["end"] for r in s.track_lives()}
    assert ends == {"1": "running", "2": "lost", "5": "running", "3": "left view", "7": "running"}
    assert out["ends"] == {"running": 3, "lost": 1, "left view": 1}
    assert all(r["parallel_ids"] == 0 for r in s.track_lives())
    # first correct tag, counted from when each person was first in view (frame 1, t = 1/15 s)
    assert out["first_correct_after_seen_s"] == {"p1": 44 / 15, "p2": 44 / 15}
