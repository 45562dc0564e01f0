"""The `bystander` matcher: a held posture counts once, and a tag must beat the best chance match."""
from __future__ import annotations

import math

import numpy as np
import pytest
from test_fusion_pairwise import _feed, _people

from fusion.identity import VideoObs, WatchObs, make_matcher
from fusion.identity_family import persistent_postures
from fusion.types import POSTURES


def test_bad_options_are_refused_with_their_name():
    for kw, name in ((dict(repeat_weight=0.0), "repeat_weight"), (dict(null_alpha=1.0), "null_alpha"),
                     (dict(null_min=1), "null_min")):
        with pytest.raises(ValueError, match=name):
            make_matcher("bystander", **kw)


def _walk_of_many(seed: int, n_watches: int, steps: int):
    """A watchless track and n unrelated watches, everyone holding postures 10-30 s, 15 % errors."""
    _, video, watch = _people(seed, n_watches + 1, steps)
    m = make_matcher("bystander")
    given = 0
    for k in range(steps):
        t = float(k)
        for i in range(1, n_watches + 1):
            m.add_watch(WatchObs(t, f"w{i}", POSTURES[watch[i][k]]))
        given += m.add_video_step(t, [VideoObs(t, "v0", POSTURES[video[0][k]])])["v0"].watch_id is not None
    return given / steps


def test_a_person_without_a_watch_among_forty_watches_is_not_given_one_by_chance():
    # the best of 40 unrelated evidence walks reaches far more than one walk does: pairwise, whose
    # threshold grows only with log 40, gave this track a watch 98 % of the time; bystander's null is
    # the median of that best (null_alpha 0.5), so about half the time at most
    assert _walk_of_many(20, 40, 150) <= 0.6


def test_a_watch_out_of_view_claims_nobody_and_the_wearers_keep_theirs():
    steps = 240
    _, video, watch = _people(11, 6, steps)
    # persons 0-3 wear w0-w3; person 4 is in view without a watch; w5's wearer is never in view
    m = make_matcher("bystander")
    tags = []
    for k in range(steps):
        t = float(k)
        for i in (0, 1, 2, 3, 5):
            m.add_watch(WatchObs(t, f"w{i}", POSTURES[watch[i][k]]))
        tags.append(m.add_video_step(t, [VideoObs(t, f"v{i}", POSTURES[video[i][k]]) for i in range(5)]))
    claimed_w5 = sum(any(tg[f"v{i}"].watch_id == "w5" for i in range(5)) for tg in tags)
    assert claimed_w5 / steps <= 0.1  # pairwise: 15 % (0.05 of it by v4)
    assert sum(tg["v4"].watch_id is not None for tg in tags) / steps <= 0.1
    assert all(tags[-1][f"v{i}"].watch_id == f"w{i}" for i in range(4))


def test_a_posture_held_for_a_minute_is_not_a_minute_of_proof():
    # one person stands for 60 s, their watch says so every second; four others change posture
    rng = np.random.default_rng(4)
    others = [persistent_postures(rng, 60, 1.0, (5, 15), (1, 3)) for _ in range(4)]
    ev = {}
    for meth in ("bystander", "pairwise"):
        m = make_matcher(meth)
        for k in range(60):
            t = float(k)
            m.add_watch(WatchObs(t, "w0", "stand"))
            for i, lab in enumerate(others, 1):
                m.add_watch(WatchObs(t, f"w{i}", POSTURES[lab[k]]))
            m.add_video_step(t, [VideoObs(t, "v0", "stand")] +
                             [VideoObs(t, f"v{i}", POSTURES[lab[k]]) for i, lab in enumerate(others, 1)])
        ev[meth] = m.evidence("v0", "w0")
    assert 0 < ev["bystander"] < 0.5 * ev["pairwise"], ev


def test_the_true_pairs_win_with_long_postures():
    steps = 240
    _, video, watch = _people(3, 6, steps)
    tags = _feed(make_matcher("bystander"), video, watch, steps, wearers=range(6))
    late = tags[150:]
    right = sum(tg[f"v{i}"].watch_id == f"w{i}" for tg in late for i in range(6))
    assert right / (6 * len(late)) >= 0.9


def test_the_score_counts_the_watchless_people_given_a_watch():
    from fusion.identity_sim import SimSetting, score, simulate

    run = simulate(SimSetting(n_persons=4, no_watch_frac=0.5, duration_s=30.0), 1)
    video = [e for e in run.events if isinstance(e, VideoObs)]
    some_watch = next(w for w in run.person_watch.values() if w is not None)
    assert score(run, [(o.t_s, o.track_id, None, 0.0) for o in video]).watchless_given == 0.0
    assert score(run, [(o.t_s, o.track_id, some_watch, 1.0) for o in video]).watchless_given == 1.0
    everyone_wears = simulate(SimSetting(n_persons=3, duration_s=10.0), 1)
    tags = [(o.t_s, o.track_id, None, 0.0) for o in everyone_wears.events if isinstance(o, VideoObs)]
    assert math.isnan(score(everyone_wears, tags).watchless_given)
