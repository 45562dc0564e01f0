"""The field path end to end: `video.source = "mavlink"` (gcs fly --video mavlink) opens the stream the
vehicle's camera names in VIDEO_STREAM_INFORMATION (a plain H.264 camera over UDP that knows nothing of
its pose), and each of its frames gets its camera pose from the vehicle's MAVLink."""
from __future__ import annotations

import asyncio
import socket
import threading
import time

import pytest

from _vehicle_harness import wait_until
from drivers.sim.video_feed import pattern_source
from drivers.sim.vehicle import SimVehicle
from gcs.bootstrap import bootstrap
from gcs.config import load_config


def _camera(url: str, stop: threading.Event) -> None:
    import av

    out = av.open(url + "?pkt_size=1316", mode="w", format="mpegts")
    vs = out.add_stream("libx264", rate=15)
    vs.width, vs.height, vs.pix_fmt = 320, 240, "yuv420p"
    vs.options = {"preset": "ultrafast", "tune": "zerolatency", "g": "15"}
    pattern, i, t0 = pattern_source(320, 240), 0, time.monotonic()
    while not stop.is_set():
        for pkt in vs.encode(av.VideoFrame.from_ndarray(pattern(i), format="bgr24")):
            out.mux(pkt)
        i += 1
        time.sleep(max(0.0, t0 + i / 15 - time.monotonic()))
    out.close()


def test_the_cameras_own_stream_with_the_pose_from_mavlink():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"udp://127.0.0.1:{port}"
    sim = SimVehicle("udpin://127.0.0.1:0").start()
    sim.video_uri = url
    sim.set_camera(1280, 720, 70.0)
    with sim._lock:
        sim.g_pitch = sim.g_sp_pitch = -45.0
    cfg = load_config(overrides=[f"vehicle.connect=udpout://127.0.0.1:{sim.port}", "video.source=mavlink"])
    station = bootstrap(cfg, perception="none", zenoh=False)
    stop_camera = threading.Event()
    cam = threading.Thread(target=_camera, args=(url, stop_camera), daemon=True)
    cam.start()
    runner = threading.Thread(target=lambda: asyncio.run(station.run(duration_s=40)), daemon=True)
    runner.start()
    try:
        frame = wait_until(lambda: (f := station.state.frame) is not None and f.camera is not None and f,
                           "a frame of the camera's stream with a pose", timeout_s=35,
                           show=lambda: (station.state.stats.get("video"), station.state.stats.get("geometry")))
        assert station.state.stats["video"]["source"] == url  # the URI the camera gave
        assert frame.image.shape == (240, 320, 3)
        cam_pose = frame.camera
        assert cam_pose.pitch_deg == pytest.approx(-45.0, abs=0.5)
        assert cam_pose.up_m == pytest.approx(0.2, abs=0.05)  # landed: the mount above the ground
        k = cam_pose.intrinsics
        assert (k.width_px, k.height_px) == (320, 240) and k.fx_px == pytest.approx(160 / 0.7002, rel=0.01)
    finally:
        station.stop()
        runner.join(timeout=30)
        stop_camera.set()
        cam.join(timeout=5)
        sim.stop()
