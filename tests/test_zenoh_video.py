"""The drone's video over Zenoh across two processes on a fresh tcp/127.0.0.1:<port> per test."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers import video_protocol as vp
from drivers.sim.video_feed import pattern_source, read_pattern_index
from drivers.zenoh_session import free_tcp_endpoint, make_config, open_session
from drivers.zenoh_video import H264Decoder, H264Encoder, ZenohVideoSource
from conftest import wait_until

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


@pytest.fixture
def station():
    endpoint = free_tcp_endpoint()
    session = open_session(make_config(listen=[endpoint]))
    source = ZenohVideoSource(session, "d1").start()
    source.endpoint = endpoint
    yield source
    source.close()
    session.close()


def spawn_feed(endpoint, *extra, width=320, height=240, fps=15):
    p = subprocess.Popen([sys.executable, "-m", "drivers.sim.video_feed", "--connect", endpoint, "--drone-id", "d1",
                          "--width", str(width), "--height", str(height), "--fps", str(fps), *extra],
                         cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    if not line.startswith("READY"):
        p.kill()
        raise AssertionError(f"video feed did not start: {line!r} {p.stderr.read()}")
    return p


def stop(p):
    if p.poll() is None:
        p.kill()
    p.wait(timeout=10)


def read_frames(source, n, timeout_s=15.0):
    frames, end = [], time.monotonic() + timeout_s
    while len(frames) < n and time.monotonic() < end:
        f = source.read(0.5)
        if f is not None:
            frames.append(f)
    return frames


@pytest.mark.parametrize("codec", ["jpeg", "h264"])
def test_frames_arrive_in_order_with_their_timestamps_and_camera_pose(station, codec):
    p = spawn_feed(station.endpoint, "--codec", codec)
    try:
        frames = read_frames(station, 20)
    finally:
        stop(p)
    assert len(frames) == 20
    seqs = [f.seq for f in frames]
    assert seqs == sorted(set(seqs))
    assert all(b.t_capture_s > a.t_capture_s for a, b in zip(frames, frames[1:]))
    for f in frames:
        assert f.image.shape == (240, 320, 3)
        assert read_pattern_index(f.image) == f.seq  # the picture is the one the header names
        assert abs(f.t_capture_s - time.time()) < 30  # drone clock = UTC here
        cam = f.camera
        assert cam is not None and cam.t_s == f.t_capture_s
        assert cam.up_m == 30.0 and cam.pitch_deg == -60.0
        assert cam.intrinsics is not None and cam.intrinsics.width_px == 320
    yaws = [f.camera.yaw_deg for f in frames]
    assert yaws[-1] != yaws[0]  # the drone is moving: each frame has its own pose
    stats = station.link_stats
    assert stats["corrupt"] == 0 and stats["fps"] > 0 and stats["latency_p50_ms"] is not None


def test_a_killed_publisher_is_reported_and_the_stream_resumes_after_restart(station):
    p = spawn_feed(station.endpoint, "--codec", "h264")
    try:
        first = read_frames(station, 5)
        assert len(first) == 5 and station.stats.connected
        old_stream = station.stream_id
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=5)
        assert wait_until(lambda: not station.online, timeout_s=3.0)
        assert station.stats.lost == 1 and not station.stats.connected
        assert wait_until(lambda: station.stalled, timeout_s=3.0)
        p = spawn_feed(station.endpoint, "--codec", "h264")
        again = read_frames(station, 5)
        assert len(again) == 5 and station.online
        assert station.stream_id != old_stream and station.stats.reconnects == 1
        assert again[0].seq < 30  # the new stream's own numbering, not mistaken for old frames
        assert all(read_pattern_index(f.image) == f.seq for f in again)
    finally:
        stop(p)


def test_corrupt_and_truncated_frames_are_dropped_and_counted(station):
    p = spawn_feed(station.endpoint, "--codec", "jpeg")
    vandal = open_session(make_config(connect=[station.endpoint]))
    try:
        assert len(read_frames(station, 3)) == 3
        key = vp.VIDEO_KEY.format(drone_id="d1")
        good = vp.encode_frame(vp.EncodedFrame("jpeg", True, True, station.stream_id, 0, time.time(), 320, 240,
                                               b"\xff\xd8" + b"\x00" * 100))
        bad = [b"", b"AVFR", good[:40], good[:-3], good[:-1] + bytes([good[-1] ^ 0xFF]),
               b"AVFR\x05" + good[5:], os.urandom(5000)]
        for payload in bad:
            vandal.put(key, payload)
        assert wait_until(lambda: station.link_stats["corrupt"] == len(bad), timeout_s=5)
        more = read_frames(station, 5)  # and the real stream goes on
        assert len(more) == 5 and all(read_pattern_index(f.image) == f.seq for f in more)
    finally:
        vandal.close()
        stop(p)
    assert {"truncated", "bad_checksum", "wrong_version", "bad_magic"} <= set(station.link_stats["errors"])


def test_frames_that_pass_the_checksum_but_do_not_decode_are_skipped(station):
    """A publisher whose encoder produced garbage: counted as undecodable, the next good one shows."""
    pub = open_session(make_config(connect=[station.endpoint]))
    try:
        import cv2

        ok, jpeg = cv2.imencode(".jpg", pattern_source(64, 48)(0))
        key = vp.VIDEO_KEY.format(drone_id="d1")
        for seq in range(6):
            data = jpeg.tobytes() if seq % 3 else b"\xff\xd8 not a jpeg at all"
            pub.put(key, vp.encode_frame(vp.EncodedFrame("jpeg", True, True, 77, seq, time.time(), 64, 48, data)))
            # one at a time: none superseded before it is decoded
            assert wait_until(lambda: station.link_stats["decoded"] + station.link_stats["corrupt"] == seq + 1,
                            timeout_s=5)
        assert wait_until(lambda: station.link_stats.get("decoded", 0) == 4, timeout_s=5)
        assert station.link_stats["errors"] == {"undecodable": 2}
    finally:
        pub.close()


def test_a_slow_reader_gets_the_newest_frame_never_a_queue_of_stale_ones(station):
    p = spawn_feed(station.endpoint, "--codec", "jpeg", fps=30)
    try:
        assert read_frames(station, 2)
        time.sleep(1.0)  # the station is busy: ~30 frames go by
        f = station.read(1.0)
        newest = (station._next_seq - 1) % (1 << 32)
        assert f is not None and newest - f.seq <= 5  # the newest, give or take the one being decoded
        s = station.link_stats
        assert s.get("superseded", 0) + s.get("unread", 0) >= 20
        nxt = station.read(1.0)
        assert nxt is not None and nxt.seq > f.seq
    finally:
        stop(p)


def test_h264_waits_for_a_keyframe_after_lost_frames():
    rng = np.random.default_rng(1)
    enc = H264Encoder(320, 240, 15, gop_s=1.0)
    src = pattern_source(320, 240)
    packets = [pkt for i in range(40) for pkt in enc.encode(src(i))]
    keys = [i for i, (_, k) in enumerate(packets) if k]
    assert keys[:3] == [0, 15, 30]
    dec = H264Decoder()
    assert dec.decode(packets[3][0], packets[3][1]) is None  # joined mid-GOP: nothing until a keyframe
    img = dec.decode(*packets[15])
    assert img is not None and read_pattern_index(img) == 15
    assert sum(len(d) for d, _ in packets) / 40 < 60_000 and rng is not None


def test_gcs_relay_republishes_a_video_file_over_zenoh(station):
    from drivers.datasets import vtest_avi

    video = vtest_avi()
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "relay", "--rtsp", str(video), "--connect", station.endpoint,
                          "--drone-id", "d1", "--codec", "jpeg", "--width", "384", "--height", "288",
                          "--duration", "20"], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        frames = read_frames(station, 8, timeout_s=20)
    finally:
        stop(p)
    assert len(frames) == 8 and frames[0].image.shape == (288, 384, 3)
    assert [f.seq for f in frames] == sorted(f.seq for f in frames)
    assert float(frames[-1].image.std()) > 10  # real pictures, not blank ones


def test_gcs_relay_says_what_is_wrong_with_bad_input():
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "relay", "--rtsp", "/no/such.avi", "--zenoh",
                        "tcp/127.0.0.1:0"], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "/no/such.avi" in r.stderr
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "relay", "--rtsp", "x.avi", "--zenoh", "7447"],
                       cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "PROTOCOL/ADDRESS" in r.stderr


def test_gcs_relay_republishes_a_live_network_camera_stream(station):
    """A camera streaming H.264 in MPEG-TS over UDP (as many gimbal cameras do) -> relay -> station."""
    import socket
    import threading

    import av

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    relay = subprocess.Popen([sys.executable, "-m", "gcs.cli", "relay", "--rtsp", f"udp://127.0.0.1:{port}",
                              "--connect", station.endpoint, "--drone-id", "d1", "--codec", "h264",
                              "--duration", "40"], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stop_camera = threading.Event()

    def camera():
        out = av.open(f"udp://127.0.0.1:{port}?pkt_size=1316", mode="w", format="mpegts")
        vs = out.add_stream("libx264", rate=15)
        vs.width, vs.height, vs.pix_fmt = 320, 240, "yuv420p"
        vs.options = {"preset": "ultrafast", "tune": "zerolatency", "g": "15"}
        pattern, i, t0 = pattern_source(320, 240), 0, time.monotonic()
        while not stop_camera.is_set():
            for pkt in vs.encode(av.VideoFrame.from_ndarray(pattern(i), format="bgr24")):
                out.mux(pkt)
            i += 1
            time.sleep(max(0.0, t0 + i / 15 - time.monotonic()))
        out.close()

    cam = threading.Thread(target=camera, daemon=True)
    cam.start()
    try:
        frames = read_frames(station, 6, timeout_s=30)
    finally:
        stop_camera.set()
        cam.join(timeout=5)
        stop(relay)
    assert len(frames) == 6 and frames[0].image.shape == (240, 320, 3)
    numbers = [read_pattern_index(f.image) for f in frames]  # the camera's own frame numbers
    assert numbers == sorted(numbers) and len(set(numbers)) == 6
    assert [f.seq for f in frames] == sorted(f.seq for f in frames)
