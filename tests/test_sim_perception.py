"""Simulated perception errs the way a detector and tracker do, and says who each track really is."""
import numpy as np
import pytest

from drivers.sim.perception import SimPerception, iou
from drivers.sim.scenario import parse_scenario
from drivers.sim.world import World

CROSSING = '''name = "x"
duration_s = 40
seed = 2
[field]
size_m = [20, 20]
[drone]
north_m = -12
up_m = 8
gimbal_pitch_deg = -35
[[person]]
id = "a"
start = [-6, 0]
heading_deg = 90
script = ["walk 6,0", "stand 20"]
[[person]]
id = "b"
start = [6, 0.3]
heading_deg = 270
script = ["walk -6,0.3", "stand 20"]
'''


def _run(world, per, seconds, fps=15):
    frames = []
    for k in range(int(seconds * fps)):
        out = per.update(world.truth(t_s=k / fps))
        frames.append((out, dict(per.last_assignment)))
    return frames


@pytest.fixture(scope="module")
def crossing():
    return World(parse_scenario(CROSSING, "x.toml"))


def test_tracks_follow_people_and_ground_points_are_close(crossing):
    per = SimPerception(seed=1, false_positives_per_frame=0, switch_prob=0, fragment_prob=0, p_detect=1.0)
    frames = _run(crossing, per, 5)
    out, assign = frames[-1]
    assert sorted(assign.values()) == ["a", "b"]
    states = {s.person_id: s for s in crossing.states(t_s=(5 * 15 - 1) / 15)}
    for t in out:
        gx, gy = t.ground_en_m
        truth = states[assign[t.track_id]].ground_en_m
        assert np.hypot(gx - truth[0], gy - truth[1]) < 1.0
        assert t.keypoints.shape == (17, 3) and t.time_since_update == 0
    # a track is reported only once confirmed
    first = next(i for i, (o, _) in enumerate(frames) if o)
    assert first >= 2


@pytest.mark.parametrize("p, expect_swap", [(1.0, True), (0.0, False)])
def test_crossing_people_swap_ids_only_as_often_as_told(crossing, p, expect_swap):
    per = SimPerception(seed=3, false_positives_per_frame=0, switch_prob=p, fragment_prob=0, p_detect=1.0)
    frames = _run(crossing, per, 20)
    owner = {}
    swapped = False
    for _, assign in frames:
        for tid, pid in assign.items():
            if tid in owner and owner[tid] != pid:
                swapped = True
            owner[tid] = pid
    assert swapped == expect_swap


def test_false_positives_become_ghost_tracks_and_misses_drop_detections(crossing):
    per = SimPerception(seed=4, false_positives_per_frame=1.0, ghost_frames=6)
    frames = _run(crossing, per, 10)
    ghosts = sum(v is None for _, a in frames for v in a.values())
    assert ghosts > 10
    half = SimPerception(seed=5, p_detect=0.5, false_positives_per_frame=0)
    dets = [len(half.detect(crossing.truth(t_s=1.0))) for _ in range(200)]
    assert 0.3 < np.mean(dets) / 2 < 0.7  # about half of the two people each time


def test_a_person_who_leaves_and_returns_gets_a_new_track():
    text = CROSSING.replace('script = ["walk 6,0", "stand 20"]', 'script = ["walk -6,32", "walk -6,0", "stand 5"]')
    text = text.replace("duration_s = 40", "duration_s = 60")
    w = World(parse_scenario(text, "x.toml"))
    per = SimPerception(seed=6, false_positives_per_frame=0, fragment_prob=0, switch_prob=0, max_age=10)
    frames = _run(w, per, 60, fps=5)
    ids_of_a = {tid for _, a in frames for tid, pid in a.items() if pid == "a"}
    assert len(ids_of_a) >= 2


def test_perception_is_deterministic_and_checks_its_options(crossing):
    a = [[t.box_xyxy for t in o] for o, _ in _run(crossing, SimPerception(seed=7), 3)]
    b = [[t.box_xyxy for t in o] for o, _ in _run(crossing, SimPerception(seed=7), 3)]
    assert a == b
    with pytest.raises(ValueError, match="p_detect"):
        SimPerception(p_detect=1.5)
    assert iou((0, 0, 2, 2), (1, 1, 3, 3)) == pytest.approx(1 / 7)


def test_the_same_seed_gives_the_same_tracks_in_any_process():
    """The crowd's crossings draw from the perception's rng pair by pair; in a set's order (which
    follows the process's string hashing) the same world seed gave other id switches in another
    process, so `gcs eval fusion-e2e` moved by ±2 points from run to run."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = ("import numpy as np\n"
            "from drivers.sim.scenario import load_scenario\nfrom drivers.sim.world import World\n"
            "w = World(load_scenario('crowd')); p = w.perception(); out = []\n"
            "for t in np.arange(0.0, 12.0, 0.1):\n"
            "    t = round(float(t), 6); p.update(w.truth(camera=w.camera_pose(t), t_s=t))\n"
            "    out.append(sorted(p.last_assignment.items(), key=lambda kv: kv[0]))\n"
            "import hashlib; print(p.id_switches, hashlib.sha256(repr(out).encode()).hexdigest())\n")
    runs = {subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120,
                           env={**os.environ, "PYTHONPATH": str(root), "PYTHONHASHSEED": str(s)}).stdout.strip()
            for s in (1, 2, 3)}
    assert len(runs) == 1 and "" not in runs, runs
