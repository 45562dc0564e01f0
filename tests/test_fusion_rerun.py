"""A recorded mission re-run through fusion with the live settings gives the live tags, step for step."""
import asyncio

import numpy as np

from drivers.sim.scenario import load_scenario
from drivers.sim.world import World
from fusion.types import Frame, ImuBatch
from gcs.config import load_config
from gcs.recording.replay import Mission, rerun_fusion
from gcs.stages import record as record_stage
from gcs.stages.fusion import fusion_stage
from gcs.stages.posture import posture_stage
from gcs.station import Station


def _tag_sets(m: Mission, method: str) -> list[list[tuple]]:
    sets = m.con.execute("SELECT id FROM tag_sets WHERE method = ? ORDER BY id", (method,)).fetchall()
    return [m.con.execute("SELECT t_s, track_id, watch_id, round(confidence, 9), state FROM tags WHERE set_id = ? "
                          "ORDER BY track_id", (sid,)).fetchall() for (sid,) in sets]


async def world_stage(station, *, steps: int, max_s: float = 120.0, fps: float = 10.0) -> None:
    """The demo world's tracks (simulated perception, no rendering: the posture models read skeletons)
    and its watches' IMU, on the bus in real time, until fusion has made `steps` steps since it first
    named a watch (however long the models take to load on a busy machine)."""
    world = World(load_scenario("demo"))
    perception = world.perception()
    batches = sorted(((t, b) for w in world.watches for t, b in world.imu_batches(w.watch_id, 0.0, max_s)),
                     key=lambda x: x[0])
    tags = station.bus.subscribe("tags")
    image = np.zeros((36, 64, 3), np.uint8)
    t0, k, seq, fused, named = station.clock.now(), 0, 0, 0, False
    while (t := station.clock.now() - t0) < max_s and fused < steps:
        for step in tags.drain():
            named = named or any(tg.watch_id is not None for tg in step)
            fused += named
        while k < len(batches) and batches[k][0] <= t:
            b = batches[k][1]
            station.bus.publish("imu", ImuBatch(b.watch_id, b.seq, b.t_watch_s, b.rate_hz, b.acc_m_s2, b.gyro_rad_s,
                                                b.mag_ut, station.clock.now(), b.battery_pct))
            k += 1
        if seq <= t * fps:
            truth = world.truth(None, seq / fps)
            frame = Frame(seq, truth.t_s, station.clock.now(), image, truth.camera)
            station.bus.publish("tracks", (frame, perception.update(truth)))
            seq += 1
        await asyncio.sleep(0.01)
    station.stop()


def test_rerun_with_the_live_settings_reproduces_the_live_tags(tmp_path):
    # the demo's world through the real posture models and the live fusion stage, recorded
    cfg = load_config(None, [f'record.dir="{tmp_path}"', "fusion.tag_ttl_s=3.0"])

    async def main():
        station = Station(cfg)
        rec = record_stage.open_recorder(station)
        station.add_stage("record", record_stage.stage)
        station.add_stage("world", lambda s: world_stage(s, steps=10))
        station.add_stage("posture", posture_stage)
        station.add_stage("fusion", fusion_stage)
        await station.run(180)
        return rec

    rec = asyncio.run(main())
    with Mission.open(rec.path) as m:
        live = _tag_sets(m, "live")
        assert sum(1 for s in live for _, _, w, _, _ in s if w is not None) > 0, "the live station tagged nobody"
        steps = rerun_fusion(m, cfg["fusion"]["method"])
        again = _tag_sets(m, cfg["fusion"]["method"])
    assert steps == len(live)
    assert again == live
