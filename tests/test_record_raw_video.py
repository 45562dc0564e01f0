"""The drone's raw H.264 into the mission folder as MP4 without re-encoding: what was sent is what
plays back (same decoded pixels, same frame count and timing), starting at a keyframe, a restarted
stream in a new file, and garbage does not stop the recording."""
from __future__ import annotations

import numpy as np
import pytest

from drivers import video_protocol as vp
from drivers.zenoh_video import H264Decoder, H264Encoder
from gcs.recording.raw_video import RawVideoRecorder

av = pytest.importorskip("av")  # a declared dependency: present wherever the suite runs


def _stream(n: int, stream_id: int = 7, w: int = 160, h: int = 96, t0: float = 100.0):
    enc = H264Encoder(w, h, 15.0, gop_s=1.0)
    out = []
    for k in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[:, (k * 3) % w: (k * 3) % w + 20] = (40, 200, 255)  # a moving bar
        img[(k * 2) % h, :] = 255
        for data, key in enc.encode(img):
            out.append(vp.EncodedFrame("h264", key, True, stream_id, len(out), t0 + len(out) / 15.0, w, h, data))
    return out


def test_the_stream_is_remuxed_not_reencoded(tmp_path):
    frames = _stream(40)
    rec = RawVideoRecorder(tmp_path)
    for f in frames:
        rec.put(f)
    rec.close()
    assert rec.paths == [tmp_path / "video_raw.mp4"] and rec.packets == len(frames)
    dec = H264Decoder()
    sent = [img for f in frames if (img := dec.decode(f.data, f.keyframe)) is not None]
    with av.open(str(rec.paths[0])) as c:
        st = c.streams.video[0]
        assert st.codec_context.name == "h264"
        got = [fr.to_ndarray(format="bgr24") for fr in c.decode(st)]
    assert len(got) == len(sent) == 40
    # identical pixels: the file holds the drone's own packets (a re-encode would change them)
    assert all(np.array_equal(a, b) for a, b in zip(sent, got))
    with av.open(str(rec.paths[0])) as c:
        pts = [p.pts * p.time_base for p in c.demux(c.streams.video[0]) if p.pts is not None]
    assert float(max(pts)) == pytest.approx(39 / 15.0, abs=0.01)  # the capture times, kept


def test_recording_starts_at_a_keyframe_and_a_restart_makes_a_new_file(tmp_path):
    first = _stream(30)
    rec = RawVideoRecorder(tmp_path)
    for f in first[3:]:  # joined mid-GOP: the frames before the next keyframe cannot be decoded
        rec.put(f)
    rec.put(vp.EncodedFrame("h264", False, True, 7, 99, 200.0, 160, 96, b"\x00\x00\x00\x01garbage"))
    for f in _stream(20, stream_id=8):
        rec.put(f)
    rec.close()
    assert [p.name for p in rec.paths] == ["video_raw.mp4", "video_raw-2.mp4"]
    next_key = next(i for i, f in enumerate(first) if f.keyframe and i >= 3)
    assert rec.skipped >= next_key - 3  # everything before that keyframe
    for p, n_min in zip(rec.paths, (10, 20)):
        n = 0
        with av.open(str(p)) as c:
            for pkt in c.demux(c.streams.video[0]):
                try:
                    n += len(pkt.decode())
                except av.error.FFmpegError:
                    pass  # the damaged packet, kept as it arrived; the player skips it
        assert n >= n_min


def test_jpeg_frames_are_not_written(tmp_path):
    rec = RawVideoRecorder(tmp_path)
    rec.put(vp.EncodedFrame("jpeg", True, True, 1, 0, 0.0, 16, 16, b"\xff\xd8\xff\xd9"))
    rec.close()
    assert rec.paths == [] and rec.skipped == 1


def test_the_station_records_the_drones_h264_into_the_mission_folder(tmp_path):
    """A drone video feed in another process, H.264 over real Zenoh, the station's video stage and
    recorder: video_raw.mp4 lands in the mission folder and decodes at the drone's size."""
    import asyncio

    from gcs.config import load_config
    from gcs.stages import record as record_stage
    from gcs.stages.zenoh_video import zenoh_video_stage
    from gcs.station import Station
    from drivers.zenoh_session import free_tcp_endpoint

    from test_zenoh_stages import spawn

    endpoint = free_tcp_endpoint()
    cfg = load_config(None, [f'zenoh.listen=["{endpoint}"]', "zenoh.drone_id=d9", f"record.dir={tmp_path}"])
    station = Station(cfg)
    rec = record_stage.open_recorder(station)
    station.add_stage("zenoh_video", zenoh_video_stage)

    async def scenario():
        run = asyncio.create_task(station.run())
        await asyncio.sleep(0.5)
        feed = spawn("drivers.sim.video_feed", "--connect", endpoint, "--drone-id", "d9", "--width", "320",
                     "--height", "240", "--fps", "10", "--codec", "h264")
        try:
            for _ in range(300):
                if station.state.stats.get("video", {}).get("decoded", 0) >= 25:
                    break
                await asyncio.sleep(0.1)
        finally:
            feed.kill()
            feed.wait()
            station.stop()
            await run

    asyncio.run(scenario())
    rec.close()
    path = rec.path / "video_raw.mp4"
    assert path.is_file()
    with av.open(str(path)) as c:
        st = c.streams.video[0]
        assert (st.codec_context.name, st.codec_context.width, st.codec_context.height) == ("h264", 320, 240)
        assert sum(1 for _ in c.decode(st)) >= 10


@pytest.mark.browser
def test_chromium_plays_the_recorded_mp4(tmp_path):
    from gcs.lab.benchmarks import _browser as B

    if not B.chromium_available():
        pytest.skip("needs Debian chromium (make sysdeps)")
    rec = RawVideoRecorder(tmp_path)
    for f in _stream(45):
        rec.put(f)
    rec.close()
    (tmp_path / "play.html").write_text("<video id=v src='video_raw.mp4' muted autoplay></video>")
    with B.browser() as ctx:
        page = ctx.new_page()
        page.goto((tmp_path / "play.html").as_uri())
        page.wait_for_function("() => { const v = document.getElementById('v');"
                               " return v.readyState >= 2 && v.currentTime > 0.5 || v.ended; }", timeout=60_000)
        w, h, err = page.evaluate("() => { const v = document.getElementById('v');"
                                  " return [v.videoWidth, v.videoHeight, v.error && v.error.code]; }")
    assert (w, h, err) == (160, 96, None)
