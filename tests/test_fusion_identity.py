"""Identity fusion: each method through the one interface, the behaviours a pilot would notice."""
import json
import subprocess
import sys

import numpy as np
import pytest

from fusion.identity import METHODS, VideoObs, WatchObs, greedy_pairs, make_matcher
from fusion.identity_sim import SimSetting, event_dict, run_matcher, score, simulate


def test_registry_names_every_method_and_rejects_others_with_the_list():
    assert set(METHODS) == {"aerotag", "bystander", "calibrated", "calibrated-eager", "learned", "pairwise",
                            "paper-posture", "paper-trajectory", "sticky", "sticky-eager"}
    for name in METHODS:
        assert make_matcher(name).name == name
    with pytest.raises(ValueError, match="aerotag, bystander, calibrated, calibrated-eager, learned, pairwise, paper-posture, "
                                         "paper-trajectory"):
        make_matcher("nearest")


def test_greedy_pairs_takes_smallest_first_and_never_reuses():
    cost = np.array([[0.0, 4.0], [4.0, 0.0], [1.0, 1.0]])
    assert sorted(greedy_pairs(cost)) == [(0, 0), (1, 1)]
    assert greedy_pairs(np.array([[np.inf]])) == []


@pytest.mark.parametrize("method", ["aerotag", "paper-posture"])
def test_table_iv_example_pairs_the_right_people(method):
    """The first paper's Table IV: two people, two watches, four postures each."""
    m = make_matcher(method, delay_s=0.0)
    seq = {"a": ["stand", "stand", "jump", "stand"], "b": ["walk", "walk", "walk", "fall"]}
    # aerotag will not bet a profile on four samples of two people; twice the example it does
    n = 4 if method == "paper-posture" else 8
    seq = {k: (v * 2)[:n] for k, v in seq.items()}
    tags = {}
    for k in range(n):
        m.add_watch(WatchObs(float(k), "w1", seq["a"][k]))
        m.add_watch(WatchObs(float(k), "w2", seq["b"][k]))
        tags = m.add_video_step(float(k), [VideoObs(float(k), "v1", seq["a"][k]),
                                           VideoObs(float(k), "v2", seq["b"][k])])
    assert tags["v1"].watch_id == "w1" and tags["v2"].watch_id == "w2"


def test_paper_protocol_all_methods_near_perfect_without_noise():
    run = simulate(SimSetting(n_persons=5, noise=0.0, duration_s=120), seed=7)
    for method in ("aerotag", "paper-posture"):
        assert score(run, run_matcher(method, run.events)).mota > 0.95


def test_aerotag_leaves_a_person_without_watch_unknown_and_finds_the_others():
    s = SimSetting(n_persons=6, noise=0.1, duration_s=150, no_watch_frac=0.34, absent_watches=1)
    run = simulate(s, seed=11)
    tags = run_matcher("aerotag", run.events)
    late = [(t, tr, w) for t, tr, w, _ in tags if t > 60]
    bare = {p for p, w in run.person_watch.items() if w is None and p < s.n_persons}
    assert bare
    on_bare = [w for t, tr, w in late if run.truth_person[(t, tr)] in bare]
    assert sum(w is None for w in on_bare) / len(on_bare) > 0.9
    # the paper's method tags everyone it can: a person without a watch gets somebody's watch
    paper = [w for t, tr, w, _ in run_matcher("paper-posture", run.events)
             if t > 60 and run.truth_person[(t, tr)] in bare]
    assert sum(w is not None for w in paper) / len(paper) > 0.3
    assert score(run, tags).mota > 0.85


def test_tags_counted_tagged_only_leave_the_tentative_ones_without_a_watch():
    """`gcs eval fusion-pets --count tagged`: a tentative tag (the page's "name?") counts as no watch,
    a tagged one as its watch; the same run, the same confidences."""
    from fusion.identity import make_matcher
    from fusion.steps import feed

    run = simulate(SimSetting(n_persons=4, noise=0.2, duration_s=90), seed=3)
    states = [tags[o.track_id].state for step, tags in feed(make_matcher("aerotag"), run.events) for o in step.obs]
    shown = run_matcher("aerotag", run.events)
    tagged = run_matcher("aerotag", run.events, tagged_only=True)
    assert "tentative" in states and "tagged" in states  # both kinds occur in this run
    assert len(shown) == len(tagged) == len(states)
    for (t, tr, w, c), (t2, tr2, w2, c2), st in zip(shown, tagged, states):
        assert (t, tr, c) == (t2, tr2, c2)
        assert w2 == (w if st == "tagged" else None)
    assert sum(w is not None for _, _, w, _ in tagged) < sum(w is not None for _, _, w, _ in shown)


def test_aerotag_estimates_each_watch_clock_offset():
    s = SimSetting(n_persons=4, noise=0.0, duration_s=120, clock_offset_s=1.5, drift_ppm=0)
    run = simulate(s, seed=5)
    m = make_matcher("aerotag")
    step_t, step = None, []
    for e in run.events:
        if isinstance(e, WatchObs):
            m.add_watch(e)
            continue
        if e.t_s != step_t and step:
            m.add_video_step(step_t, step)
            step = []
        step_t = e.t_s
        step.append(e)
    m.add_video_step(step_t, step)
    for (t, track), person in run.truth_person.items():
        if t == step_t:
            wid = run.person_watch[person]
            # the watch samples at its own phase; the lag estimate lands within a sample period
            assert m.lag_estimate(track, wid) == pytest.approx(run.offsets_s[wid], abs=0.75)


def test_aerotag_carries_a_tag_across_an_occlusion_to_the_new_track_id():
    s = SimSetting(n_persons=4, noise=0.1, duration_s=200, occlusion_per_min=1.0, motion=True,
                   split_noise=True)
    run = simulate(s, seed=3)
    tags = run_matcher("aerotag", run.events)
    first_seen = {}
    for t, tr, w, _ in tags:
        first_seen.setdefault(tr, t)
    # tracks born after 60 s (re-entries): how many are right within their first 2 s
    young = [(t, tr, w) for t, tr, w, _ in tags if first_seen[tr] > 60 and t - first_seen[tr] <= 2]
    assert young
    ok = sum(w == run.person_watch[run.truth_person[(t, tr)]] for t, tr, w in young) / len(young)
    assert ok > 0.8


def test_aerotag_recovers_from_identity_swaps():
    s = SimSetting(n_persons=6, noise=0.2, duration_s=240, swap_prob=0.5, split_noise=True, motion=True)
    run = simulate(s, seed=2)
    assert run.n_swaps >= 2
    assert score(run, run_matcher("aerotag", run.events)).mota > 0.85
    assert score(run, run_matcher("paper-posture", run.events)).mota < score(run, run_matcher("aerotag", run.events)).mota


def test_tags_do_not_flicker_once_settled():
    run = simulate(SimSetting(n_persons=8, noise=0.2, duration_s=200), seed=9)
    by_track: dict[str, list] = {}
    for t, tr, w, _ in run_matcher("aerotag", run.events):
        by_track.setdefault(tr, []).append(w)
    changes = sum(sum(a != b for a, b in zip(ws[20:], ws[21:])) for ws in by_track.values())
    assert changes <= 2


def test_confidence_rises_with_evidence():
    run = simulate(SimSetting(n_persons=4, noise=0.1, duration_s=90), seed=4)
    tags = run_matcher("aerotag", run.events)
    early = [c for t, _, w, c in tags if w is not None and t < 10]
    late = [c for t, _, w, c in tags if w is not None and t > 60]
    assert np.mean(late) > np.mean(early) and np.mean(late) > 0.8


@pytest.mark.parametrize("method", list(METHODS))
def test_bad_observations_are_rejected_clearly_and_the_matcher_goes_on(method):
    m = make_matcher(method)
    m.add_watch(WatchObs(0.0, "w1", "stand"))
    with pytest.raises(ValueError, match="posture 'run'"):
        m.add_watch(WatchObs(0.5, "w1", "run"))
    with pytest.raises(ValueError, match="probs"):
        m.add_video_step(1.0, [VideoObs(1.0, "v1", "walk", (0.5, 0.5))])
    with pytest.raises(ValueError, match="probs"):
        m.add_video_step(1.0, [VideoObs(1.0, "v1", "stand", probs=(1.0, -1.0, 0.0, 0.0))])
    with pytest.raises(ValueError, match="twice"):
        m.add_video_step(1.0, [VideoObs(1.0, "v1", "walk"), VideoObs(1.0, "v1", "stand")])
    m.add_video_step(2.0, [VideoObs(2.0, "v1", "stand")])
    with pytest.raises(ValueError, match="time order"):
        m.add_video_step(1.5, [VideoObs(1.5, "v1", "stand")])
    assert set(m.add_video_step(3.0, [VideoObs(3.0, "v1", "walk")])) == {"v1"}
    assert m.add_video_step(6.0, []) == {}


@pytest.mark.parametrize("method", list(METHODS))
def test_every_method_runs_the_hard_setting_without_crashing(method):
    s = SimSetting(n_persons=5, noise=0.2, duration_s=60, split_noise=True, fragment_per_min=1,
                   swap_prob=0.3, occlusion_per_min=1, no_watch_frac=0.2, absent_watches=1,
                   clock_offset_s=1.5, drift_ppm=500, soft=True, motion=True)
    run = simulate(s, seed=1)
    tags = run_matcher(method, run.events)
    assert len(tags) == run.video_count
    assert all(w is None or w in run.person_watch.values() for _, _, w, _ in tags)


# ---------------------------------------------------------------- gcs fuse

def _write(path, events):
    path.write_text("".join(json.dumps(event_dict(e)) + "\n" for e in events))


def _gcs(*args):
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True,
                          timeout=300)


def test_gcs_fuse_writes_one_tag_per_video_line(tmp_path):
    run = simulate(SimSetting(n_persons=4, noise=0.1, duration_s=60, soft=True, motion=True), seed=8)
    obs, out = tmp_path / "obs.jsonl", tmp_path / "tags.jsonl"
    _write(obs, run.events)
    r = _gcs("fuse", str(obs), "-o", str(out), "--method", "aerotag")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(lines) == run.video_count
    assert set(lines[0]) >= {"t", "track", "watch"}
    late = [x for x in lines if x["t"] > 30]
    ok = sum(x["watch"] == run.person_watch[run.truth_person[(x["t"], x["track"])]] for x in late)
    assert ok / len(late) > 0.9
    # same answer as the library, line for line
    lib = run_matcher("aerotag", run.events)
    assert [x["watch"] for x in lines] == [w for _, _, w, _ in lib]


def test_gcs_fuse_names_the_bad_line(tmp_path):
    obs = tmp_path / "obs.jsonl"
    obs.write_text('{"t": 0, "src": "watch", "id": "w1", "posture": "walk"}\n'
                   '{"t": 0, "src": "video", "id": "v1", "posture": "sprint"}\n')
    r = _gcs("fuse", str(obs), "-o", str(tmp_path / "t.jsonl"))
    assert r.returncode == 1
    assert "line 2" in r.stderr and "sprint" in r.stderr
    assert not (tmp_path / "t.jsonl").exists()
    obs.write_text('{"t": 0, "src": "video", "id": "v1"\n')
    r = _gcs("fuse", str(obs), "-o", str(tmp_path / "t.jsonl"))
    assert r.returncode == 1 and "line 1: not JSON" in r.stderr
    obs.write_text('{"t": 5, "src": "video", "id": "v1", "posture": "walk"}\n'
                   '{"t": 4, "src": "video", "id": "v1", "posture": "walk"}\n')
    r = _gcs("fuse", str(obs), "-o", str(tmp_path / "t.jsonl"))
    assert r.returncode == 1 and "line 2" in r.stderr and "sort" in r.stderr
    r = _gcs("fuse", str(tmp_path / "missing.jsonl"), "-o", str(tmp_path / "t.jsonl"))
    assert r.returncode == 2 and "no such file" in r.stderr


def test_arrival_times_let_aerotag_follow_a_watch_clock_far_off():
    """A watch 40 s off: beyond the lag grid, found through when its samples arrive."""
    import dataclasses

    run = simulate(SimSetting(n_persons=4, noise=0.1, duration_s=120), seed=13)
    shifted = []
    for e in run.events:
        if isinstance(e, WatchObs):
            e = dataclasses.replace(e, t_s=e.t_s + 40.0, arrival_s=e.t_s + 0.05)
        shifted.append(e)
    with_arrival = score(run, run_matcher("aerotag", shifted)).mota
    blind = score(run, run_matcher("aerotag", [dataclasses.replace(e, arrival_s=None)
                                               if isinstance(e, WatchObs) else e for e in shifted])).mota
    assert with_arrival > 0.9 and blind < 0.5


def test_paper_trajectory_without_motion_fields_answers_unknown_whatever_the_order():
    run = simulate(SimSetting(n_persons=4, noise=0.1, duration_s=60, soft=True, motion=False), seed=8)
    watch_events = [e for e in run.events if isinstance(e, WatchObs)]
    assert watch_events and all(e.acc_lin_m_s2 is None and e.heading_deg is None for e in watch_events)
    # the same observations with the watches heard first in the opposite order
    first = {}
    for e in watch_events:
        first.setdefault(e.watch_id, e.t_s)
    late_first = sorted(first, key=first.get)[::-1]
    reordered = sorted(run.events, key=lambda e: (e.t_s, not isinstance(e, WatchObs),
                                                  late_first.index(e.watch_id) if isinstance(e, WatchObs) else 0))
    for events in (run.events, reordered):
        tags = run_matcher("paper-trajectory", events)
        assert tags and all(w is None for _, _, w, _ in tags), [t for t in tags if t[2]][:3]
    # with motion it still pairs people
    moving = simulate(SimSetting(n_persons=4, noise=0.1, duration_s=60, soft=True, motion=True), seed=8)
    assert any(w is not None for _, _, w, _ in run_matcher("paper-trajectory", moving.events))
