"""`gcs fly` with no --video: the stream the vehicle's MAVLink camera names (VIDEO_STREAM_INFORMATION) is
opened by default and perception starts with it; a camera whose stream this station cannot open
leaves it without video and without perception (no models loaded), saying why."""
from __future__ import annotations

import asyncio
import socket
import threading

from _vehicle_harness import wait_until
from drivers.sim.vehicle import SimVehicle
from gcs.config import load_config
from test_geometry_field import _camera


def _run(station, seconds: float) -> threading.Thread:
    t = threading.Thread(target=lambda: asyncio.run(station.run(duration_s=seconds)), daemon=True)
    t.start()
    return t


def _started_perception(monkeypatch) -> list:
    """Stand-in perception stages that only record that they ran (what the test checks is when the
    station starts them, not the models, which other tests run)."""
    import gcs.bootstrap

    ran = []

    async def seen(station):
        ran.append(station.cfg["video"]["source"])
        while not station.stopping:
            await asyncio.sleep(0.1)

    monkeypatch.setattr(gcs.bootstrap, "_perception_stages",
                        lambda mode: [] if mode == "none" else [("perception", seen)])
    return ran


def test_no_video_given_opens_the_cameras_stream_and_then_perception(monkeypatch):
    from gcs.bootstrap import bootstrap

    ran = _started_perception(monkeypatch)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        url = f"udp://127.0.0.1:{s.getsockname()[1]}"
    sim = SimVehicle("udpin://127.0.0.1:0").start()
    sim.video_uri = url
    stop_camera = threading.Event()
    cam = threading.Thread(target=_camera, args=(url, stop_camera), daemon=True)
    cam.start()
    station = bootstrap(load_config(overrides=[f"vehicle.connect=udpout://127.0.0.1:{sim.port}"]), zenoh=False,
                        discover_video=True)
    assert station.ctx.perception_mode == "none"  # nothing to perceive yet
    runner = _run(station, 40)
    try:
        frame = wait_until(lambda: (f := station.state.frame) is not None and f.camera is not None and f,
                           "a frame of the camera's own stream, with a pose", timeout_s=35,
                           show=lambda: station.state.stats.get("video"))
        assert frame.image.shape == (240, 320, 3)
        assert station.state.stats["video"]["source"] == url
        wait_until(lambda: ran, "perception started on the stream")
        assert ran == [url] and station.ctx.perception_mode == "real"
    finally:
        station.stop()
        runner.join(timeout=30)
        stop_camera.set()
        cam.join(timeout=5)
        sim.stop()


def test_a_stream_this_station_cannot_open_leaves_no_video_and_no_perception(monkeypatch):
    from gcs.bootstrap import bootstrap

    ran = _started_perception(monkeypatch)
    sim = SimVehicle("udpin://127.0.0.1:0").start()  # its camera names a Zenoh key, no URL
    station = bootstrap(load_config(overrides=[f"vehicle.connect=udpout://127.0.0.1:{sim.port}"]), zenoh=False,
                        discover_video=True)
    runner = _run(station, 30)
    try:
        video = wait_until(lambda: station.state.stats.get("video"), "the station's word on video", timeout_s=25)
        assert video["source"] == "" and "zenoh:aerotag/drone/1/video" in video["reason"]
        assert "use --zenoh" in video["reason"]
        assert ran == [] and station.ctx.perception_mode == "none" and station.state.frame is None
        assert not station._late  # no video stage, no perception stage started
    finally:
        station.stop()
        runner.join(timeout=30)
        sim.stop()
