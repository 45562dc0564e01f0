"""The station's Zenoh stages with real peer processes: watches and drone video reach the bus and state."""
import asyncio
import os
import queue
import subprocess
import sys
from pathlib import Path

from drivers import watch_protocol as wp
from drivers.zenoh_session import free_tcp_endpoint, make_config, open_session
from fusion.types import ImuBatch, Tag, WatchProfile
from gcs.config import load_config
from gcs.stages.watches import watches_stage
from gcs.stages.zenoh_video import zenoh_video_stage
from gcs.station import Station

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def spawn(*args):
    p = subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().startswith("READY"), p.stderr.read()
    return p


def test_station_stages_take_watches_and_video_from_other_processes():
    endpoint = free_tcp_endpoint()
    cfg = load_config(None, [f'zenoh.listen=["{endpoint}"]', "zenoh.drone_id=d7", "station.id=alpha"])
    station = Station(cfg)
    station.add_stage("watches", watches_stage)
    station.add_stage("zenoh_video", zenoh_video_stage)
    got_tags = queue.Queue()

    async def scenario():
        imu = station.bus.subscribe("imu")
        frames = station.bus.subscribe("frame", policy="latest")
        run = asyncio.create_task(station.run())
        await asyncio.sleep(0.5)
        watch = spawn("drivers.sim.watch", "--connect", endpoint, "--id", "w01", "--consent", "--name", "Ana")
        feed = spawn("drivers.sim.video_feed", "--connect", endpoint, "--drone-id", "d7", "--width", "320",
                     "--height", "240", "--fps", "10")
        listener = open_session(make_config(connect=[endpoint]))
        sub = listener.declare_subscriber(wp.TAGS_KEY.format(station_id="alpha"),
                                          lambda s: got_tags.put(s.payload.to_bytes()))
        try:
            batches = [await asyncio.wait_for(imu.get(), 10) for _ in range(10)]
            frame = await asyncio.wait_for(frames.get(), 10)
            for _ in range(100):
                if station.state.profiles.get("w01") and station.state.stats.get("video", {}).get("decoded"):
                    break
                await asyncio.sleep(0.1)
            for _ in range(50):  # until the listener's subscription has reached the station
                station.bus.publish("tags", [Tag(1.0, "v1", "w01", 0.8, "tagged")])
                await asyncio.sleep(0.3)
                if not got_tags.empty():
                    break
            return batches, frame
        finally:
            sub.undeclare()
            listener.close()
            for p in (watch, feed):
                p.kill()
                p.wait()
            station.stop()
            await run

    batches, frame = asyncio.run(scenario())
    assert all(isinstance(b, ImuBatch) and b.watch_id == "w01" for b in batches)
    # in order and without a gap (the link merges a watch's batches of a decode window into one)
    assert all(later.seq > earlier.seq for earlier, later in zip(batches, batches[1:]))
    for earlier, later in zip(batches, batches[1:]):
        expected = earlier.t_watch_s + earlier.n / earlier.rate_hz
        assert abs(later.t_watch_s - expected) < 0.5 * later.n / later.rate_hz, (earlier, later)
    assert 0 < batches[0].arrival_s < 30  # stamped on the station clock, not the watch's
    assert station.state.watches["w01"].watch_id == "w01"
    assert station.state.profiles["w01"] == WatchProfile("w01", True, "Ana")
    assert frame.image.shape == (240, 320, 3) and frame.camera is not None
    assert station.state.frame is not None and station.state.stats["video"]["decoded"] >= 1
    assert station.state.stats["watches"]["delivered"] >= 10
    sid, _, tags = wp.decode_tags(got_tags.get(timeout=5))
    assert sid == "alpha" and tags[0].watch_id == "w01"
    assert station.ctx.zenoh is None  # the shared session was closed with the last stage
