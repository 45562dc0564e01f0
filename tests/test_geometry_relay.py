"""`gcs relay --mavlink URL`: a companion computer attaches the camera pose from the vehicle's MAVLink to
each frame it republishes; the station receives frames that carry it (docs/protocol.md's camera field)."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drivers.sim.vehicle import SimVehicle
from drivers.zenoh_session import free_tcp_endpoint, make_config, open_session
from drivers.zenoh_video import ZenohVideoSource

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def test_relay_attaches_the_pose_from_the_vehicles_mavlink():
    from drivers.datasets import vtest_avi

    sim = SimVehicle("udpin://127.0.0.1:0").start()
    with sim._lock:
        sim.g_pitch = sim.g_sp_pitch = -60.0
        sim.g_yaw = sim.g_sp_yaw = 25.0
    sim.set_camera(1280, 720, 70.0)
    endpoint = free_tcp_endpoint()
    session = open_session(make_config(listen=[endpoint]))
    source = ZenohVideoSource(session, "d1").start()
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "relay", "--rtsp", str(vtest_avi()), "--connect", endpoint,
                          "--drone-id", "d1", "--codec", "jpeg", "--width", "384", "--height", "216",
                          "--duration", "30", "--mavlink", f"udpout://127.0.0.1:{sim.port}"],
                         cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        posed, end = None, time.monotonic() + 25
        while posed is None and time.monotonic() < end:
            f = source.read(0.5)
            if f is not None and f.camera is not None:
                posed = f
        assert p.poll() is None, p.stderr.read().decode()
    finally:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10)
        source.close()
        session.close()
        sim.stop()
    assert posed is not None, "no frame came with a camera pose"
    cam = posed.camera
    assert (cam.east_m, cam.north_m) == (pytest.approx(0.0, abs=0.05), pytest.approx(0.0, abs=0.05))
    assert cam.up_m == pytest.approx(0.2, abs=0.05)  # on the ground, the camera camera.mount_up_m above it
    assert cam.pitch_deg == pytest.approx(-60.0, abs=0.5) and cam.yaw_deg == pytest.approx(25.0, abs=0.5)
    k = cam.intrinsics
    assert (k.width_px, k.height_px) == (384, 216)  # CAMERA_INFORMATION's lens scaled to the relayed size
    assert math.degrees(2 * math.atan(192 / k.fx_px)) == pytest.approx(70.0, abs=0.2)
    assert cam.origin is not None and cam.origin.latitude_deg == pytest.approx(sim.home.latitude_deg)


def test_relay_refuses_a_bad_mavlink_url():
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "relay", "--rtsp", "x.avi", "--mavlink", "bogus://1",
                        "--zenoh", free_tcp_endpoint()], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unsupported connection URL 'bogus://1'" in r.stderr


def test_the_relays_listener_asks_for_the_rates_and_the_vehicle_honours_them():
    from _vehicle_harness import wait_until
    from drivers.vehicle_pose import MavlinkPoseListener

    sim = SimVehicle("udpin://127.0.0.1:0").start()
    listener = MavlinkPoseListener(f"udpout://127.0.0.1:{sim.port}").start()
    try:
        answers = wait_until(lambda: len(listener.rate_requests.answers) == 3 and listener.rate_requests.answers,
                             "the answers to the listener's SET_MESSAGE_INTERVAL")
        assert set(answers.values()) == {"accepted"}
        assert sim.intervals.requested_s == {31: pytest.approx(0.02), 33: pytest.approx(0.1), 285: pytest.approx(0.1)}
    finally:
        listener.close()
        sim.stop()
