"""The `pairwise` matcher: per-pair log-likelihood ratios summed over time, a Hungarian per step."""
from __future__ import annotations

import numpy as np
import pytest

from fusion.identity import VideoObs, WatchObs, make_matcher
from fusion.identity_family import persistent_postures, run_errors
from fusion.types import POSTURES


def _people(seed: int, n: int, steps: int, noise: float = 0.15) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """True postures held 10-30 s (jumps/falls 1-3 s) and each side's labels with errors in runs."""
    rng = np.random.default_rng(seed)
    true = np.stack([persistent_postures(rng, steps, 1.0, (10, 30), (1, 3)) for _ in range(n)])
    video = [run_errors(rng, t, noise, 2.0) for t in true]
    watch = [run_errors(rng, t, noise, 2.0) for t in true]
    return true, video, watch


def _feed(m, video, watch, steps, *, wearers, offset_s=0.0, silent_after=None, positions=None):
    """Track "v{i}" shows person i; watch "w{i}" is worn by person i for i in wearers (clock + offset)."""
    tags = []
    for k in range(steps):
        t = float(k)
        for i in wearers:
            if silent_after is None or t < silent_after:
                m.add_watch(WatchObs(t + offset_s, f"w{i}", POSTURES[watch[i][k]]))
        obs = [VideoObs(t, f"v{i}", POSTURES[video[i][k]],
                        en_m=None if positions is None else positions(i, t)) for i in range(len(video))]
        tags.append(m.add_video_step(t, obs))
    return tags


def test_the_true_pairs_win_after_enough_evidence_with_long_postures():
    steps = 240
    _, video, watch = _people(3, 6, steps)
    tags = _feed(make_matcher("pairwise"), video, watch, steps, wearers=range(6))
    late = tags[150:]
    right = sum(tg[f"v{i}"].watch_id == f"w{i}" for tg in late for i in range(6))
    assert right / (6 * len(late)) >= 0.95
    assert tags[-1]["v0"].state in ("tagged", "tentative") and tags[-1]["v0"].confidence > 0.5


def test_a_bystander_stays_unknown_and_the_wearers_keep_their_watches():
    steps = 240
    _, video, watch = _people(5, 5, steps)
    # person 4 wears no watch; watch w4 is never heard
    tags = _feed(make_matcher("pairwise"), video, watch, steps, wearers=range(4))
    given = sum(tg["v4"].watch_id is not None for tg in tags)
    assert given / steps <= 0.05
    assert all(tags[-1][f"v{i}"].watch_id == f"w{i}" for i in range(4))


def test_a_watch_clock_off_by_a_second_is_found():
    steps = 200
    _, video, watch = _people(8, 4, steps)
    m = make_matcher("pairwise")
    tags = _feed(m, video, watch, steps, wearers=range(4), offset_s=1.0)
    assert all(tags[-1][f"v{i}"].watch_id == f"w{i}" for i in range(4))
    assert m.lag_estimate("v0", "w0") == pytest.approx(1.0, abs=0.35)


def test_a_silent_watch_claims_nobody():
    steps = 220
    _, video, watch = _people(11, 4, steps)
    tags = _feed(make_matcher("pairwise"), video, watch, steps, wearers=range(4), silent_after=150.0)
    assert tags[140]["v0"].watch_id == "w0"
    assert all(tg[f"v{i}"].watch_id is None for tg in tags[-30:] for i in range(4))


def test_walking_heading_separates_two_people_with_the_same_postures():
    # two people walk side by side, always with the same posture; only their directions differ
    m = make_matcher("pairwise")
    tags = {}
    for k in range(60):
        t = float(k)
        for i, hd in ((0, 90.0), (1, 0.0)):
            m.add_watch(WatchObs(t, f"w{i}", "walk", heading_deg=hd, acc_lin_m_s2=1.5))
        obs = [VideoObs(t, "v0", "walk", en_m=(1.2 * t, 0.0)), VideoObs(t, "v1", "walk", en_m=(50.0, 1.2 * t))]
        tags = m.add_video_step(t, obs)
    assert tags["v0"].watch_id == "w0" and tags["v1"].watch_id == "w1"


def test_bad_options_and_motion_are_refused_and_the_matcher_goes_on():
    # the checks every method shares are in test_fusion_identity; these are pairwise's own
    with pytest.raises(ValueError, match="video_error"):
        make_matcher("pairwise", video_error=0.9)
    with pytest.raises(ValueError, match="memory_s"):
        make_matcher("pairwise", memory_s=0.0)
    m = make_matcher("pairwise")
    m.add_watch(WatchObs(0.0, "w1", "stand"))
    with pytest.raises(ValueError, match="acc_lin"):
        m.add_watch(WatchObs(0.5, "w1", "stand", acc_lin_m_s2=float("nan")))
    m.add_video_step(2.0, [VideoObs(2.0, "v1", "stand")])
    tags = m.add_video_step(3.0, [VideoObs(3.0, "v1", "walk")])
    assert set(tags) == {"v1"}
