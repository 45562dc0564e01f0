"""Learned motion terms: the wrist's yaw rate, the track's turn, the tables, and what they change in a tag."""
import json
import math

import numpy as np
import pytest

from fusion.identity import VideoObs, WatchObs, make_matcher
from fusion.motion_terms import LRTable, MotionTerms, fit_table, heading_diff, imu_yaw_rate, track_motion


def _rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_yaw_rate_is_the_turn_about_gravity_whatever_way_the_watch_sits():
    rng = np.random.default_rng(0)
    for _ in range(5):
        r = _rotation(rng)  # watch frame -> world (ENU, z up)
        up_world = np.array([0.0, 0.0, 9.81])
        turn = np.array([0.0, 0.0, -math.radians(30.0)])  # clockwise seen from above
        swing = rng.normal(0, 2.0, (50, 3))  # arm swing about horizontal axes averages out
        swing[:, 2] = 0.0
        acc = np.tile(r.T @ up_world, (50, 1)) + rng.normal(0, 0.3, (50, 3))
        gyro = (r.T @ (turn + swing - swing.mean(axis=0)).T).T
        assert imu_yaw_rate(acc, gyro) == pytest.approx(30.0, abs=1.0)


def test_yaw_rate_refuses_bad_batches():
    with pytest.raises(ValueError, match="non-empty, finite"):
        imu_yaw_rate(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="non-empty, finite"):
        imu_yaw_rate(np.full((4, 3), np.nan), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="no gravity"):
        imu_yaw_rate(np.zeros((4, 3)), np.zeros((4, 3)))


def _walk(rate_deg_s, speed=1.2, seconds=12.0, fps=7.0, stop_at=None):
    h, e, n, head = [], 0.0, 0.0, 0.0
    for k in range(int(seconds * fps)):
        t = k / fps
        v = 0.0 if stop_at is not None and t >= stop_at else speed
        head += rate_deg_s / fps
        e += v / fps * math.sin(math.radians(head))
        n += v / fps * math.cos(math.radians(head))
        h.append((t, e, n))
    return h


def test_track_motion_reads_speed_turn_and_stops_off_the_ground_track():
    t_end = _walk(0.0)[-1][0]
    speed, turn, dspeed, head = track_motion(_walk(0.0), t_end, 2.0, 0.4)
    assert speed == pytest.approx(1.2, rel=0.05) and turn == pytest.approx(0.0, abs=0.5)
    assert head == pytest.approx(0.0, abs=0.5)  # due north
    assert dspeed == pytest.approx(0.0, abs=0.05)
    _, turn, _, _ = track_motion(_walk(-20.0), t_end, 2.0, 0.4)  # a left turn, counter-clockwise
    assert turn == pytest.approx(-20.0, abs=2.0)
    speed, turn, dspeed, head = track_motion(_walk(0.0, stop_at=t_end - 1.5), t_end, 2.0, 0.4)
    assert speed < 0.6 and dspeed < -0.6 and math.isnan(turn) and math.isnan(head)  # stopping: no direction
    assert all(math.isnan(x) for x in track_motion(_walk(0.0)[:3], 0.3, 2.0, 0.4))  # too short a history
    assert all(math.isnan(x) for x in track_motion(_walk(0.0), t_end + 5.0, 2.0, 0.4))  # track not seen then


def test_heading_difference_wraps():
    assert heading_diff(350.0, 10.0) == pytest.approx(-20.0)
    assert heading_diff(10.0, 350.0) == pytest.approx(20.0)
    assert heading_diff(180.0, 0.0) == pytest.approx(-180.0)


def _turn_table(rng) -> LRTable:
    turn = rng.normal(0, 20, 4000)
    same = (turn + rng.normal(0, 6, 4000), turn + rng.normal(0, 6, 4000))
    diff = (turn + rng.normal(0, 6, 4000), rng.permutation(turn) + rng.normal(0, 6, 4000))
    return fit_table("turn", same, diff, weight=0.5)


def test_a_table_rewards_agreement_penalises_disagreement_and_ignores_missing_sides():
    t = _turn_table(np.random.default_rng(1))
    assert t(25.0, 25.0) > 0.5 and t(-25.0, -25.0) > 0.5
    assert t(25.0, -25.0) < -0.5
    assert float(t(np.nan, 10.0)) == 0.0 and float(t(10.0, np.nan)) == 0.0
    assert np.abs(t.log_lr).max() <= 2.5  # bounded: one odd step is a cost, not a veto
    back = LRTable.from_json(json.loads(json.dumps(t.to_json())))
    assert np.allclose(back.log_lr, t.log_lr, atol=1e-4) and back.weight == t.weight
    with pytest.raises(ValueError, match="no usable pairs"):
        fit_table("turn", (np.array([np.nan]), np.array([1.0])), (np.array([1.0]), np.array([1.0])))
    bad = t.to_json() | {"log_lr": [[0.0]]}
    with pytest.raises(ValueError, match="one more row"):
        LRTable.from_json(bad)
    with pytest.raises(ValueError, match="unknown motion term"):
        MotionTerms((LRTable("gait", (), (), np.zeros((1, 1))),))


def _stream(turns: dict[str, float], seconds=40.0, fps=7.0, rng=None):
    """Two people walking side by side in wavy lines out of phase; their watches: walk, energy, yaw rate."""
    rng = rng or np.random.default_rng(2)
    tracks = {}
    for i, (wid, amp) in enumerate(turns.items()):
        h, e, n, head = [], 3.0 * i, 0.0, 0.0
        rates = []
        for k in range(int(seconds * fps)):
            t = k / fps
            rate = amp * math.sin(2 * math.pi * t / 8.0)
            head += rate / fps
            e += 1.2 / fps * math.sin(math.radians(head))
            n += 1.2 / fps * math.cos(math.radians(head))
            h.append((t, e + rng.normal(0, 0.05), n + rng.normal(0, 0.05)))
            rates.append(rate)
        tracks[wid] = (h, np.array(rates))
    events = []
    for wid, (h, rates) in tracks.items():
        for k in range(0, len(h), 3):  # ~2 Hz watch samples, no compass
            t = h[k][0]
            events.append((t, 0, WatchObs(t, wid, "walk", acc_lin_m_s2=1.5,
                                          yaw_rate_deg_s=float(rates[k] + rng.normal(0, 5)))))
    for k in range(len(next(iter(tracks.values()))[0])):
        t = k / fps
        events.append((t, 1, [VideoObs(t, f"v{wid}", "walk", en_m=h[k][1:]) for wid, (h, _) in tracks.items()]))
    events.sort(key=lambda x: (x[0], x[1]))
    return events


def _run(method_options, events, method="pairwise"):
    """(share of the last 15 s tagged right, each track's evidence for its own watch over the other's)."""
    m = make_matcher(method, **method_options)
    late = []
    for t, kind, x in events:
        if kind == 0:
            m.add_watch(x)
        else:
            tags = m.add_video_step(t, x)
            if t > 25.0:
                late += [tags[o.track_id].watch_id == o.track_id[1:] for o in x]
    margin = min(m.evidence("va", "a") - m.evidence("va", "b"), m.evidence("vb", "b") - m.evidence("vb", "a"))
    return np.mean(late), margin


@pytest.mark.parametrize("method", ["pairwise", "aerotag"])
def test_the_turn_term_tells_two_walkers_apart_where_postures_and_walking_cannot(method):
    events = _stream({"a": 25.0, "b": -25.0})
    terms = MotionTerms((_turn_table(np.random.default_rng(3)),), span_s=2.0)
    right, margin = _run({"motion_terms": terms}, events, method)
    assert right > 0.9 and margin > 3.0
    _, margin = _run({}, events, method)
    assert abs(margin) < 1.0  # the same walk and energy: without the turn, nothing to tell them apart


def test_pairwise_loads_terms_from_a_file_and_refuses_a_bad_yaw_rate(tmp_path):
    path = tmp_path / "terms.json"
    MotionTerms((_turn_table(np.random.default_rng(4)),), span_s=2.0).save(path)
    m = make_matcher("pairwise", motion_terms=str(path))
    with pytest.raises(ValueError, match="yaw_rate_deg_s must be finite"):
        m.add_watch(WatchObs(0.0, "w1", "walk", yaw_rate_deg_s=math.nan))
    path.write_text("{}")
    with pytest.raises((ValueError, KeyError)):
        make_matcher("pairwise", motion_terms=str(path))


def test_the_station_s_posture_engine_reports_a_turning_wrist_s_yaw_rate():
    from fusion.types import ImuBatch
    from gcs.stages.posture import load_engine

    rng = np.random.default_rng(5)
    r = _rotation(rng)
    rate, per = 50.0, 25
    engine = load_engine({})
    said = []
    for k in range(16):  # 8 s turning clockwise at 30 deg/s, the watch tilted anyhow
        n = per
        acc = np.tile(r.T @ np.array([0.0, 0.0, 9.81]), (n, 1)) + rng.normal(0, 0.2, (n, 3))
        gyro = np.tile(r.T @ np.array([0.0, 0.0, -math.radians(30.0)]), (n, 1))
        engine.add_imu(ImuBatch("w01", k, k * per / rate, rate, acc.astype(np.float32), gyro.astype(np.float32)))
        if k % 2:
            said += [e.yaw_rate_deg_s for e in engine.estimate() if e.src == "watch"]
    assert said and all(y == pytest.approx(30.0, abs=1.5) for y in said if y is not None)
    assert sum(y is not None for y in said) >= len(said) // 2


def test_the_eval_refuses_to_measure_on_the_seeds_it_learns_on(capsys, tmp_path):
    import argparse

    from drivers.datasets import PETS_GT
    from gcs.lab.evals import motion_terms

    p = argparse.ArgumentParser()
    motion_terms.add_arguments(p)
    assert motion_terms.run(p.parse_args(["--tracks", str(PETS_GT), "--train-seeds", "1,9"])) == 2
    assert "must differ" in capsys.readouterr().out
    assert motion_terms.run(p.parse_args(["--tracks", str(PETS_GT), "--variants", "gait"])) == 2
    assert "--variants from" in capsys.readouterr().out
    assert motion_terms.run(p.parse_args(["--tracks", str(PETS_GT), "--variants", "nosuch:turn"])) == 2
    assert "nosuch" in capsys.readouterr().out
    assert motion_terms.run(p.parse_args(["--tracks", str(PETS_GT) + ".missing"])) == 1
    assert "no tracks" in capsys.readouterr().out
    (tmp_path / "bad.txt").write_text("frame id\n1 2\n")
    assert motion_terms.run(p.parse_args(["--tracks", str(tmp_path / "bad.txt")])) == 2
    assert "not a MOTChallenge file" in capsys.readouterr().out
    (tmp_path / "short.txt").write_text("1,2,3\n")
    assert motion_terms.run(p.parse_args(["--tracks", str(tmp_path / "short.txt")])) == 2
    assert "3 columns" in capsys.readouterr().out
    assert motion_terms.run(p.parse_args(["--scenario", "no-such-scenario"])) == 2
    assert "no-such-scenario.toml" in capsys.readouterr().out
    assert motion_terms.run(p.parse_args(["--scenario", "demo"])) == 2
    assert "not a replay scenario" in capsys.readouterr().out
