"""The `learned` matcher (per-pair compass offset, exclusion) and the PETS identity eval's pure parts."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.identity import VideoObs, WatchObs, make_matcher


def _walkers(m, seconds: float, *, compass_off_deg: tuple[float, float], rate_hz: float = 2.0, seed: int = 0):
    """Track v0 weaves (its heading swings ±50° every 20 s), v1 walks straight east, 10 m apart.

    Watch w0 is worn by v0's person, w1 by v1's; each compass reads the wearer's direction of travel
    plus a constant (a watch on a wrist points anywhere) and 10° of noise. Everyone walks throughout,
    so postures and stop/start say nothing: only the compass can tell them apart.
    """
    rng = np.random.default_rng(seed)
    pos = [np.array([0.0, 0.0]), np.array([0.0, 10.0])]
    tags = []
    for k in range(int(seconds * rate_hz)):
        t = k / rate_hz
        heads = [50.0 * math.sin(2 * math.pi * t / 20.0), 90.0]
        for i, h in enumerate(heads):
            pos[i] = pos[i] + 1.2 / rate_hz * np.array([math.sin(math.radians(h)), math.cos(math.radians(h))])
            hd = (h + compass_off_deg[i] + rng.normal(0, 10.0)) % 360
            m.add_watch(WatchObs(t, f"w{i}", "walk", acc_lin_m_s2=1.5, heading_deg=hd))
        obs = [VideoObs(t, f"v{i}", "walk", en_m=(float(pos[i][0]), float(pos[i][1]))) for i in range(2)]
        tags.append(m.add_video_step(t, obs))
    return tags


def test_a_wrist_compass_pointing_elsewhere_is_learned_per_pair():
    off = (120.0, -70.0)  # v0's watch reads roughly where v1 walks: trusted, it points at the wrong track
    tags = _walkers(make_matcher("learned"), 90.0, compass_off_deg=off)
    late = tags[len(tags) // 2:]
    right = sum(tg["v0"].watch_id == "w0" and tg["v1"].watch_id == "w1" for tg in late)
    assert right / len(late) >= 0.9
    trusted = _walkers(make_matcher("pairwise"), 90.0, compass_off_deg=off)
    assert sum(tg["v0"].watch_id == "w0" for tg in trusted[len(tags) // 2:]) / len(late) < 0.5


def test_a_chest_compass_still_counts():
    tags = _walkers(make_matcher("learned"), 90.0, compass_off_deg=(0.0, 0.0), seed=1)
    late = tags[len(tags) // 2:]
    assert sum(tg["v0"].watch_id == "w0" and tg["v1"].watch_id == "w1" for tg in late) / len(late) >= 0.9


def test_learned_refuses_a_bad_motion_terms_file(tmp_path):
    bad = tmp_path / "terms.json"
    bad.write_text('{"span_s": 2.0, "moving_m_s": 0.4, "tables": [{"name": "gait", "v_edges": [], '
                   '"w_edges": [], "log_lr": [[0.0]]}]}')
    with pytest.raises(ValueError, match="unknown motion term 'gait'"):
        make_matcher("learned", motion_terms=str(bad))


def test_offline_rerun_gives_each_track_the_tag_it_ended_with():
    from gcs.lab.evals.pets_id import offline

    live = [(0.0, "v1", None, 0.1), (0.5, "v2", "w9", 0.4), (1.0, "v1", "w3", 0.7), (1.5, "v1", "w3", 0.9),
            (2.0, "v2", None, 0.2)]
    assert offline(live) == [(0.0, "v1", "w3", 0.9), (0.5, "v2", None, 0.2), (1.0, "v1", "w3", 0.9),
                             (1.5, "v1", "w3", 0.9), (2.0, "v2", None, 0.2)]


def test_autocorrelation_time_of_an_ar1_ratio_matches_theory():
    from gcs.lab.evals.pets_id import autocorr_time

    rng = np.random.default_rng(4)
    rho, n = 0.6, 4000
    x = np.zeros(n)
    for k in range(1, n):
        x[k] = rho * x[k - 1] + rng.normal()
    t = np.arange(n, dtype=float)  # one sample a second along one (track, watch) pair
    keys = (np.full(n, "v1"), np.full(n, "w1"), t)
    tau = autocorr_time(x, keys)
    assert tau == pytest.approx((1 + rho) / (1 - rho), rel=0.2)
    # independent draws: one second each
    assert autocorr_time(rng.normal(size=n), keys) == pytest.approx(1.0, abs=0.15)


def test_without_a_compass_prior_the_tags_do_not_depend_on_where_the_watch_points():
    chest = _walkers(make_matcher("learned"), 40.0, compass_off_deg=(0.0, 0.0))
    wrist = _walkers(make_matcher("learned"), 40.0, compass_off_deg=(120.0, -70.0))
    assert [{k: t.watch_id for k, t in tg.items()} for tg in chest] == \
        [{k: t.watch_id for k, t in tg.items()} for tg in wrist]


def test_a_compass_prior_tags_a_chest_compass_sooner():
    def first_right(m):
        tags = _walkers(m, 40.0, compass_off_deg=(0.0, 0.0))
        return next(i for i, tg in enumerate(tags) if tg["v0"].watch_id == "w0" and tg["v1"].watch_id == "w1")

    assert first_right(make_matcher("learned", heading_prior_steps=3)) < first_right(make_matcher("learned"))
    with pytest.raises(ValueError, match="heading_prior_steps"):
        make_matcher("learned", heading_prior_steps=-1)
    with pytest.raises(ValueError, match="posture_weight"):
        make_matcher("learned", posture_weight=0)


def test_a_newcomer_is_tagged_sooner_when_the_other_watches_are_claimed():
    """19 people tagged for two minutes, then the 20th enters: only one watch is still free for them."""
    from test_fusion_pairwise import _people

    from fusion.types import POSTURES

    n, steps, late = 20, 140, 120
    _, video, watch = _people(3, n, steps, noise=0.1)

    def first_right(exclusion: bool) -> int | None:
        m = make_matcher("learned", exclusion=exclusion, tag_threshold_nats=0.0)
        for k in range(steps):
            for i in range(n):
                m.add_watch(WatchObs(float(k), f"w{i}", POSTURES[watch[i][k]]))
            obs = [VideoObs(float(k), f"v{i}", POSTURES[video[i][k]]) for i in range(n) if i < n - 1 or k >= late]
            tags = m.add_video_step(float(k), obs)
            if k >= late and tags[f"v{n - 1}"].watch_id == f"w{n - 1}":
                return k - late
        return None

    with_exclusion, without = first_right(True), first_right(False)
    assert with_exclusion is not None and without is not None
    assert with_exclusion < without


def test_pets_id_refuses_to_measure_on_the_seeds_it_learns_on(capsys, tmp_path):
    import argparse

    from drivers.datasets import PETS_GT
    from gcs.lab.evals import pets_id

    p = argparse.ArgumentParser()
    pets_id.add_arguments(p)
    assert pets_id.run(p.parse_args(["--tracks", str(PETS_GT), "--train-seeds", "1,9"])) == 2
    assert "held out" in capsys.readouterr().out
    assert pets_id.run(p.parse_args(["--tracks", str(PETS_GT), "--choose-seeds", "4"])) == 2
    assert pets_id.run(p.parse_args(["--tracks", str(PETS_GT), "--methods", "nearest"])) == 2
    assert "unknown method" in capsys.readouterr().out
    assert pets_id.run(p.parse_args(["--tracks", str(PETS_GT) + ".missing"])) == 1
    assert "no tracks" in capsys.readouterr().out
    (tmp_path / "bad.txt").write_text("frame id\n1 2\n")
    assert pets_id.run(p.parse_args(["--tracks", str(tmp_path / "bad.txt")])) == 2
    assert "not a MOTChallenge file" in capsys.readouterr().out
    (tmp_path / "short.txt").write_text("1,2,3\n")
    assert pets_id.run(p.parse_args(["--tracks", str(tmp_path / "short.txt")])) == 2
    assert "3 columns" in capsys.readouterr().out
    assert pets_id.run(p.parse_args(["--scenario", "no-such-scenario"])) == 2
    assert "no-such-scenario.toml" in capsys.readouterr().out
    assert pets_id.run(p.parse_args(["--scenario", "demo"])) == 2
    assert "not a replay scenario" in capsys.readouterr().out


def test_weights_fitted_on_pets_people_are_positive_and_discounted_for_persistence():
    import tomllib

    from drivers.datasets import PETS_GT
    from drivers.sim.scenario import SCENARIO_DIR
    from gcs.lab.evals.motion_terms import learn, pair_features
    from gcs.lab.evals.pets_id import WEIGHTED, fit_weights

    sc = tomllib.loads((SCENARIO_DIR / "pets09.toml").read_text())
    gt = np.loadtxt(PETS_GT, delimiter=",", ndmin=2)
    tracks = gt[gt[:, 6] != 0].copy()
    people = set(int(i) for i in tracks[:, 1])
    # the posture pairs line up: a track's walk/stand agrees with its own watch's far more than with others'
    f = pair_features(sc, gt, tracks, 1, people, 2.0, 0.4)
    (v0, w0), (v1, w1) = f["posture"]
    assert np.nanmean(v0 == w0) > 0.8 > np.nanmean(v1 == w1) + 0.1
    terms = learn(sc, gt, tracks, [1], people)
    weights, info = fit_weights(sc, gt, tracks, [1], people, terms)
    assert set(weights) == set(WEIGHTED)
    for k in ("turn", "posture"):
        beta, tau = info[k]
        assert beta > 0 and tau > 1.0 and weights[k] == pytest.approx(beta / tau)
