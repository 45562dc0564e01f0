"""The PETS09 replay scenario: watches synthesised from real ground-truth trajectories."""
import tomllib

import numpy as np

from drivers.sim.scenario import SCENARIO_DIR
from fusion.identity_sim import run_matcher
from drivers.datasets import PETS_GT
from gcs.lab.evals.fusion_pets import build_stream


def test_pets09_with_a_perfect_tracker_tags_the_wearers():
    sc = tomllib.loads((SCENARIO_DIR / "pets09.toml").read_text())
    assert sc["kind"] == "replay"
    gt = np.loadtxt(PETS_GT, delimiter=",", ndmin=2)
    # the whole sequence (114 s): the first 57 s alone swing by +-5 points with small changes
    tracks = gt[gt[:, 6] != 0].copy()  # the ground truth as the tracker: every track follows one person
    events, truth, person_watch = build_stream(sc, gt, tracks, seed=9)
    assert sum(w is not None for w in person_watch.values()) >= 3
    tags = run_matcher("aerotag", events)
    ok = [w == person_watch.get(truth[(t, tr)]) for t, tr, w, _ in tags if t > 25]
    assert np.mean(ok) > 0.8
    # people without a watch stay unknown
    bare = [w for t, tr, w, _ in tags if t > 25 and person_watch.get(truth[(t, tr)]) is None]
    assert bare and np.mean([w is None for w in bare]) > 0.7


def test_fusion_pets_refuses_a_tracks_file_that_is_not_motchallenge_and_unknown_methods(tmp_path, capsys):
    import argparse

    from gcs.lab.evals import fusion_pets

    p = argparse.ArgumentParser()
    fusion_pets.add_arguments(p)
    (tmp_path / "bad.txt").write_text("frame id\n1 2\n")
    assert fusion_pets.run(p.parse_args(["--tracks", str(tmp_path / "bad.txt"), "--video-postures", "speed",
                                         "--watch-postures", "speed"])) == 2
    assert "not a MOTChallenge file" in capsys.readouterr().out
    assert fusion_pets.run(p.parse_args(["--tracks", str(PETS_GT), "--methods", "aerotag,nearest"])) == 2
    assert "unknown method 'nearest'" in capsys.readouterr().out
