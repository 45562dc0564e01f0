"""`sticky`: classifier errors that come in runs count about once, and the watchless stay unknown."""
from __future__ import annotations

import pytest

from fusion.identity import VideoObs, WatchObs, make_matcher
from fusion.identity_family import FAMILY
from fusion.identity_sim import SimSetting, run_matcher, simulate


def _evidence_loss(method: str, run_len: int) -> float:
    """Evidence of the right pair lost to a run of `run_len` wrong video labels ("jump" while both
    sides saw "stand"), against the same stream without the run; the model held at its priors."""
    def final(video_labels):
        m = make_matcher(method, learn=False)
        for t in range(60):
            m.add_watch(WatchObs(float(t), "w1", "stand"))
            # a second person, unrelated, so "unknown" and the assignment have something to weigh
            m.add_watch(WatchObs(float(t), "w2", "walk" if (t // 15) % 2 else "stand"))
        for t in range(50):
            m.add_video_step(float(t), [VideoObs(float(t), "v1", video_labels[t])])
        return m.evidence("v1", "w1")

    clean = ["stand"] * 50
    stuck = clean[:20] + ["jump"] * run_len + clean[20 + run_len:]
    return final(clean) - final(stuck)


def test_a_long_run_of_wrong_labels_costs_less_per_step_than_independent_errors():
    # a stuck classifier: once a run is under way, each further step of it is mostly explained by
    # "still stuck", so the pair loses less per step than under per-step errors (calibrated)
    s5, s8 = _evidence_loss("sticky", 5), _evidence_loss("sticky", 8)
    c5, c8 = _evidence_loss("calibrated", 5), _evidence_loss("calibrated", 8)
    assert 0 < s5 < s8 < c8, (s5, s8, c8)
    assert s8 - s5 < 0.7 * (c8 - c5), (s5, s8, c5, c8)


def test_it_learns_which_side_gets_stuck_and_for_how_long():
    # watch labels wrong 20 % of the time in runs of 3 s on average, video labels right
    run = simulate(SimSetting(n_persons=6, noise=0.2, **FAMILY["dwell 10-30 s, error runs 3 s"]), 7)
    m = make_matcher("sticky")
    from fusion.steps import feed

    for _ in feed(m, run.events):
        pass
    ev, ew = m.stuck_chain("video"), m.stuck_chain("watch")
    assert ew[0, 1] > 2 * ev[0, 1], (ev, ew)  # the watch gets stuck, the video hardly
    assert 2.0 <= m.mean_run_steps("watch") <= 6.0, m.mean_run_steps("watch")


def test_wearers_are_found_and_the_watchless_stay_unknown():
    # a third of the people wear no watch, two watches are worn out of view, clocks off by up to
    # 1.5 s, watch errors in runs of 3 s (a tuning statistic and seed: this guards what was tuned)
    s = SimSetting(n_persons=6, noise=0.2, **FAMILY["dwell 10-30 s, error runs 3 s"]).with_(
        no_watch_frac=1 / 3, absent_watches=2, clock_offset_s=1.5, drift_ppm=200.0)
    run = simulate(s, 0)
    tags = run_matcher("sticky", run.events)
    late = [(t, tr, w) for t, tr, w, _ in tags if t >= 180]
    right = sum(w == run.person_watch[run.truth_person[(t, tr)]] for t, tr, w in late)
    assert right / len(late) >= 0.9
    watchless = [w for t, tr, w, _ in tags if run.person_watch[run.truth_person[(t, tr)]] is None]
    assert watchless
    assert sum(w is not None for w in watchless) / len(watchless) <= 0.05


def test_with_postures_held_a_minute_the_wearers_are_still_found():
    # 20-60 s postures (held-out statistic, the calibrated test's seed 123): the wearers by the last
    # two minutes. (The watchless there are given a watch 30 % of their time: docs/fusion.md.)
    s = SimSetting(n_persons=6, noise=0.2, **FAMILY["dwell 20-60 s"]).with_(
        no_watch_frac=1 / 3, absent_watches=2, clock_offset_s=1.5, drift_ppm=200.0)
    run = simulate(s, 123)
    tags = run_matcher("sticky", run.events)
    late = [(t, tr, w) for t, tr, w, _ in tags
            if t >= 180 and run.person_watch[run.truth_person[(t, tr)]] is not None]
    right = sum(w == run.person_watch[run.truth_person[(t, tr)]] for t, tr, w in late)
    assert late and right / len(late) >= 0.9


@pytest.mark.parametrize("bad", [dict(stuck_phases=0), dict(stuck_prior=0.0), dict(unstick_prior=1.0),
                                 dict(stuck_pseudo=0.0), dict(sinkhorn_iters=-1), dict(out_of_view_floor=1.0),
                                 dict(learn_posterior=1.0)])
def test_bad_options_are_refused_by_name(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        make_matcher("sticky", **bad)
