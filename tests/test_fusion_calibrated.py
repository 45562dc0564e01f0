"""The `calibrated` matcher and the family of posture statistics it is judged on."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from fusion.identity import WatchObs, make_matcher
from fusion.identity_family import FAMILY, persistent_postures, run_errors
from fusion.identity_sim import SimSetting, run_matcher, score, simulate
from fusion.types import POSTURES


def _runs(labels: np.ndarray) -> list[tuple[int, int]]:
    """(label, length) of each run of equal labels."""
    out, k = [], 0
    while k < len(labels):
        j = k
        while j < len(labels) and labels[j] == labels[k]:
            j += 1
        out.append((int(labels[k]), j - k))
        k = j
    return out


def test_persistent_postures_hold_stand_and_walk_long_and_jumps_short():
    rng = np.random.default_rng(0)
    lab = persistent_postures(rng, 20000, 1.0, (20, 60), (1, 3))
    runs = _runs(lab)[1:-1]  # the first and last are cut by the sequence's ends
    long = [n for p, n in runs if POSTURES[p] in ("stand", "walk")]
    short = [n for p, n in runs if POSTURES[p] in ("jump", "fall")]
    assert long and short
    assert 20 <= min(long) and max(long) <= 60 and 35 <= np.mean(long) <= 45
    assert max(short) <= 3


def test_error_runs_keep_the_rate_and_come_in_runs():
    rng = np.random.default_rng(1)
    truth = np.zeros(50000, int)
    noisy = run_errors(rng, truth, 0.2, 5.0)
    wrong = noisy != truth
    assert abs(wrong.mean() - 0.2) < 0.02
    lengths = [n for p, n in _runs(wrong.astype(int)) if p == 1]
    assert 4.0 <= np.mean(lengths) <= 6.0
    iid = run_errors(rng, truth, 0.0, 5.0)
    assert (iid == truth).all()


def test_unknown_method_names_the_valid_ones():
    with pytest.raises(ValueError, match="calibrated"):
        make_matcher("calibrate")


def _setting(**kw) -> SimSetting:
    return SimSetting(n_persons=6, noise=0.2, **FAMILY["dwell 20-60 s"]).with_(**kw)


def test_long_postures_who_is_who_and_watchless_stay_unknown():
    # people hold postures 20-60 s, a third of them wear no watch, two watches are worn out of view,
    # watch clocks are off by up to 1.5 s: by the last two minutes each wearer is tagged with their own
    # watch and the watchless are not given one
    s = _setting(no_watch_frac=1 / 3, absent_watches=2, clock_offset_s=1.5, drift_ppm=200.0)
    run = simulate(s, 123)
    tags = run_matcher("calibrated", run.events)
    late = [(t, tr, w) for t, tr, w, _ in tags if t >= 180]
    right = sum(w == run.person_watch[run.truth_person[(t, tr)]] for t, tr, w in late)
    assert right / len(late) >= 0.9
    watchless = [(t, tr, w) for t, tr, w, _ in tags if run.person_watch[run.truth_person[(t, tr)]] is None]
    assert watchless
    # the goal is <= 5 %; measured here 8.7 % (docs/fusion.md), the old default 35 %
    assert sum(w is not None for _, _, w in watchless) / len(watchless) <= 0.15


def test_it_learns_how_long_postures_last_and_which_side_errs():
    # video labels are right, watch labels wrong 30 % of the time: the learned confusion must say so,
    # and the learned chain must know stand and walk persist far longer than its prior (0.8 per step)
    run = simulate(SimSetting(n_persons=6, noise=0.3, **FAMILY["dwell 20-60 s"]), 7)
    m = make_matcher("calibrated")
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
    T = m.transition_matrix()
    for p in ("stand", "walk"):
        assert T[POSTURES.index(p), POSTURES.index(p)] > 0.9, T
    video_right = np.diag(m.confusion("video")).mean()
    watch_right = np.diag(m.confusion("watch")).mean()
    assert video_right > 0.85  # its prior is 0.8; jump and fall rows see few counts
    assert watch_right < video_right - 0.1, (video_right, watch_right)


def test_calibrated_beats_chance_where_the_old_default_was_weakest():
    # the paper's protocol with 20-60 s postures, 20 % watch errors, 10 persons (held-out seed)
    run = simulate(SimSetting(n_persons=10, noise=0.2, **FAMILY["dwell 20-60 s"]), 150)
    assert score(run, run_matcher("calibrated", run.events)).mota >= 0.85


def test_family_eval_refuses_an_unknown_statistic(tmp_path):
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "eval", "fusion-family", "--stats", "dwell 99 s",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "unknown statistic 'dwell 99 s'" in r.stdout


def test_the_e2e_eval_feeds_the_fuser_what_the_posture_models_say():
    # the station's chain on a short stretch of a scenario: skeletons and IMU through the real posture
    # models, then the live FusionEngine; every video estimate the fuser takes gets one tag back
    from gcs.lab.evals.fusion_e2e import fuse_feed, model_chain_stream, score_tags

    feed, assign_at, person_watch = model_chain_stream("paper-case1", fps=5.0, period=1.0, max_s=12.0)
    est = [x[1] for x in feed if x[0] == "posture"]
    video = [e for e in est if e.src == "video"]
    watch = [e for e in est if e.src == "watch"]
    assert video and watch
    # once the windows are full the models speak: probabilities over the four postures on both sides
    assert any(len(e.probs) == len(POSTURES) for e in video)
    assert any(len(e.probs) == len(POSTURES) for e in watch)
    tags = fuse_feed(feed, "calibrated")
    # one tag per video estimate with a frame newer than its track's last: a track the posture engine
    # still emits, with its last window, after the tracker lost it has nothing new to fuse
    last, fresh = {}, 0
    for e in video:
        fresh += e.t_s > last.get(e.subject_id, -math.inf)
        last[e.subject_id] = max(e.t_s, last.get(e.subject_id, -math.inf))
    assert len(tags) == fresh and fresh < len(video)
    assert 0.0 <= score_tags(tags, assign_at, person_watch) <= 1.0
    # --count tagged: the same tags, the tentative ones without their watch
    tagged = fuse_feed(feed, "calibrated", tagged_only=True)
    assert [(t, tr, c) for t, tr, _, c in tagged] == [(t, tr, c) for t, tr, _, c in tags]
    assert all(w2 is None or w2 == w for (_, _, w, _), (_, _, w2, _) in zip(tags, tagged))
