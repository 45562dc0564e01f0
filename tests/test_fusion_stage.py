"""The fusion stage on a real Station bus: postures (with ground position and watch motion) in, tags out."""
import asyncio

import numpy as np
import pytest

from fusion.identity import VideoObs, WatchObs
from fusion.identity_sim import SimSetting, simulate
from fusion.motion import imu_motion
from fusion.identity_engine import FusionEngine
from fusion.types import POSTURES, PostureEstimate
from gcs.stages.fusion import fusion_stage
from gcs.station import Station


def _estimates(run):
    for e in run.events:
        if isinstance(e, WatchObs):
            yield PostureEstimate(e.t_s, "watch", e.watch_id, e.posture, e.probs, acc_lin_m_s2=e.acc_lin_m_s2,
                                  heading_deg=e.heading_deg, arrival_s=e.arrival_s)
        else:
            yield PostureEstimate(e.t_s, "video", e.track_id, e.posture, e.probs, en_m=e.en_m)


def test_engine_tags_people_from_posture_estimates():
    run = simulate(SimSetting(n_persons=4, noise=0.1, duration_s=90, soft=True), seed=21)
    eng = FusionEngine("aerotag")
    for est in _estimates(run):
        eng.add_posture(est)
    eng.flush()
    assert len(eng.tags) == 4
    for tag in eng.tags.values():
        assert tag.watch_id == run.person_watch[run.truth_person[(tag.t_s, tag.track_id)]]
        assert tag.state == "tagged" and tag.confidence > 0.8


def test_engine_drops_tags_of_tracks_gone_for_long():
    eng = FusionEngine("aerotag", tag_ttl_s=2.0)
    eng.add_posture(PostureEstimate(0.0, "video", "v1", "walk"))
    eng.flush()
    for k in range(1, 6):
        eng.add_posture(PostureEstimate(float(k), "video", "v2", "walk"))
        eng.flush()
    assert set(eng.tags) == {"v2"}


def test_imu_motion_gives_linear_acceleration_and_compass_heading():
    rng = np.random.default_rng(0)
    still = np.tile([0.0, 0.0, 9.81], (50, 1)) + rng.normal(0, 0.02, (50, 3))
    lin, heading = imu_motion(still, np.tile([0.0, 20.0, -40.0], (50, 1)))  # x axis points east
    assert lin < 0.1 and heading == pytest.approx(90.0, abs=1.0)
    shaking = still + rng.normal(0, 2.0, (50, 3))
    assert imu_motion(shaking, None)[0] > 1.5
    with pytest.raises(ValueError):
        imu_motion(np.zeros((0, 3)), None)


def test_stage_publishes_tags_on_the_bus_and_keeps_station_state():
    run = simulate(SimSetting(n_persons=3, noise=0.0, duration_s=40), seed=2)

    async def go():
        station = Station({"fusion": {"method": "aerotag"}})
        got = station.bus.subscribe("tags")
        task = asyncio.create_task(fusion_stage(station))
        await asyncio.sleep(0)
        ests = list(_estimates(run))
        step_t = None
        for est in ests:
            if est.src == "video" and est.t_s != step_t:
                step_t = est.t_s
                await asyncio.sleep(0.001)  # one posture emission at a time, as the posture stage does
            station.bus.publish("posture", est)
        await asyncio.sleep(0.5)
        station.stop()
        await asyncio.wait_for(task, 5)
        batches = got.drain()
        return station, batches

    station, batches = asyncio.run(go())
    assert batches and all(isinstance(b, list) for b in batches)
    final = station.state.tags
    assert len(final) == 3
    for tag in final.values():
        assert tag.watch_id == run.person_watch[run.truth_person[(tag.t_s, tag.track_id)]]


def test_stage_survives_a_bad_estimate():
    async def go():
        station = Station({"fusion": {"method": "aerotag"}})
        task = asyncio.create_task(fusion_stage(station))
        await asyncio.sleep(0)
        station.bus.publish("posture", PostureEstimate(0.0, "video", "v1", "sprint"))
        station.bus.publish("posture", PostureEstimate(0.0, "watch", "w1", "walk"))
        await asyncio.sleep(0.05)
        station.bus.publish("posture", PostureEstimate(1.0, "video", "v1", "walk"))
        await asyncio.sleep(0.3)
        station.stop()
        await asyncio.wait_for(task, 5)
        return station

    station = asyncio.run(go())
    assert station.ctx.fusion.errors == 1
    assert "v1" in station.state.tags


def test_a_track_that_takes_over_a_lost_track_s_person_keeps_the_tag_while_the_old_one_lingers():
    # The posture engine re-emits a lost track's last window for up to a second (same frame time,
    # later steps). Those copies say nothing new: the engine leaves them out, so the track that took
    # over the person in the meantime succeeds the lost one and keeps its tag from its first step.
    run = simulate(SimSetting(n_persons=3, noise=0.05, duration_s=80, soft=True), seed=5)
    steps = sorted({e.t_s for e in run.events if isinstance(e, VideoObs)})
    emission = {t: k + 1 for k, t in enumerate(steps)}
    handover = next(t for t in steps if t >= 60.0)
    victim = next(e.track_id for e in run.events if isinstance(e, VideoObs))
    eng = FusionEngine("aerotag")
    last, stale, first_tag, old_tag = None, 0, None, None
    for e in run.events:
        if isinstance(e, WatchObs):
            eng.add_posture(PostureEstimate(e.t_s, "watch", e.watch_id, e.posture, e.probs))
            continue
        k = emission[e.t_s]
        if e.track_id == victim and e.t_s >= handover:
            if stale < 2:  # the old track's last window, again, in the next two emissions
                stale += 1
                eng.add_posture(PostureEstimate(last.t_s, "video", victim, last.posture, last.probs,
                                                en_m=last.en_m, t_step_s=e.t_s, emission=k))
            e = VideoObs(e.t_s, victim + "-b", e.posture, e.probs, e.en_m)
        elif e.track_id == victim:
            last = e
        for tag in eng.add_posture(PostureEstimate(e.t_s, "video", e.track_id, e.posture, e.probs,
                                                   en_m=e.en_m, t_step_s=e.t_s, emission=k)):
            if tag.track_id == victim + "-b" and first_tag is None:
                first_tag = tag
            if tag.track_id == victim and e.t_s < handover:
                old_tag = tag
    want = run.person_watch[run.truth_person[(last.t_s, victim)]]
    assert old_tag.watch_id == want and old_tag.state == "tagged"
    assert first_tag is not None and first_tag.watch_id == want and first_tag.state == "tagged"
