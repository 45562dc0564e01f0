"""The camera's feedback, MAVSDK against the simulated vehicle's camera component: each photo comes back
as CAMERA_IMAGE_CAPTURED with the camera's position, index and result (MAVSDK's capture-info stream),
and while video records CAMERA_CAPTURE_STATUS gives the recording time; through the station's drone-link
stage each photo reaches the pilot pages' board ("photo N taken at lat, lon", or "photo N failed" when
the capture fails) and the mission's events, and so do the starts and stops of recording."""
from __future__ import annotations

import asyncio
import re

import pytest

from _vehicle_harness import Pair, wait_until
from drivers.vehicle import CaptureStatus, PhotoTaken
from gcs.recording.replay import Mission
from test_vehicle_station import Running


@pytest.fixture(scope="module")
def pair():
    p = Pair()
    yield p
    p.close()


def collect(pair):
    events: list = []

    async def run():
        async for ev in pair.link.camera_events():
            events.append(ev)

    return events, asyncio.run_coroutine_threadsafe(run(), pair.lt.loop)


def test_a_photo_comes_back_with_where_it_was_taken_and_video_with_its_recording_time(pair):
    pair.reset()
    events, listening = collect(pair)
    pair.run(pair.link.arm())
    pair.run(pair.link.takeoff(6.0))
    wait_until(lambda: pair.state.relative_altitude_m > 5.6 and pair.state.flight_mode == "HOLD", "hovering at 6 m")
    where = pair.sim.position()
    pair.run(pair.link.take_photo())
    wait_until(lambda: any(isinstance(e, PhotoTaken) for e in events), "the photo's CAMERA_IMAGE_CAPTURED")
    photo = next(e for e in events if isinstance(e, PhotoTaken))
    assert photo.index == pair.sim.image_index - 1 and photo.success
    assert photo.latitude_deg == pytest.approx(where.latitude_deg, abs=2e-6)
    assert photo.longitude_deg == pytest.approx(where.longitude_deg, abs=2e-6)
    assert photo.relative_altitude_m == pytest.approx(6.0, abs=0.6)
    assert re.fullmatch(rf"photo {photo.index + 1} taken at 47\.39\d+, 8\.54\d+ \(\d\.\d m above home\)",
                        photo.describe())

    pair.run(pair.link.start_video())
    wait_until(lambda: any(isinstance(e, CaptureStatus) and e.recording and e.recording_time_s >= 2.0 for e in events),
               "the recording time running past 2 s", 15)
    times = [e.recording_time_s for e in events if isinstance(e, CaptureStatus) and e.recording]
    assert times == sorted(times) and len(times) >= 2  # asked once a second while recording
    pair.run(pair.link.stop_video())
    wait_until(lambda: isinstance(events[-1], CaptureStatus) and not events[-1].recording, "recording stopped")
    assert events[-1].image_count == pair.sim.image_index
    pair.run(pair.link.land())
    listening.cancel()


def test_the_station_tells_every_pilot_page_and_records_the_photo_in_the_mission(tmp_path):
    r = Running(record_dir=tmp_path)
    try:
        board = lambda: r.station.ctx.vehicle_board  # noqa: E731
        r.intent("photo")
        wait_until(lambda: board() is not None and any(x.intent == "photo_taken" for x in board().results()),
                   "the photo on the board", 20)
        taken = next(x for x in board().results() if x.intent == "photo_taken")
        h = r.sim.home
        assert taken.ok and taken.message.startswith(f"photo 1 taken at {h.latitude_deg:.6f}, {h.longitude_deg:.6f}")
        assert taken in board().results("pilot@10.0.0.9")  # any pilot page shows it, not only the sender's
        r.sim.faults.photos_fail = True  # a full card: the command is accepted, the capture fails
        r.intent("photo")
        wait_until(lambda: any(x.intent == "photo_taken" and not x.ok for x in board().results()),
                   "the failed photo on the board", 20)
        failed = next(x for x in board().results() if x.intent == "photo_taken" and not x.ok)
        assert failed.message.startswith("photo 2 failed (camera at ")
        r.sim.faults.photos_fail = False
        r.intent("video_start")
        wait_until(lambda: board().capture is not None and board().capture.recording, "recording on the board", 20)
        r.intent("video_stop")
        wait_until(lambda: not board().capture.recording, "recording stopped on the board", 20)
        wait_until(lambda: r.station.bus.published["camera"] >= 3, "photo, start and stop on the bus", 20)
    finally:
        r.close()
    mission = next(p for p in tmp_path.iterdir() if p.is_dir())
    with Mission.open(mission) as m:
        events = [(e.kind, e.text) for e in m.events() if e.kind == "event"]
    details = [label for _, label in events]
    assert any(d.startswith("photo: photo 1 taken at ") for d in details), details
    assert any(d.startswith("video: recording video 0:0") for d in details), details
    assert any(d.startswith("photo: photo 2 failed") for d in details), details
    assert any(d.startswith("video: not recording video (photos taken: 2)") for d in details), details


def test_another_ground_station_gets_a_missed_photo_again_and_the_status_stream_it_asks_for():
    """pymavlink as a plain ground station: CAMERA_IMAGE_CAPTURED of an earlier photo on request
    (REQUEST_MESSAGE, param 2 = its index; a photo never taken is DENIED), and CAMERA_CAPTURE_STATUS
    streamed at the rate VIDEO_START_CAPTURE's param 2 asks for, until the stop."""
    import os
    import time

    from pymavlink import mavutil

    os.environ.setdefault("MAVLINK20", "1")
    from drivers.sim.vehicle import SimVehicle

    sim = SimVehicle("udpin://127.0.0.1:0").start()
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sim.port}", source_system=255, dialect="common")
    try:
        def send(cmd, *p):
            gcs.mav.command_long_send(1, 100, cmd, 0, *(list(p) + [0.0] * (7 - len(p))))

        def next_msg(kind, pred=lambda m: True, timeout_s=5.0):
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                m = gcs.recv_match(type=kind, blocking=True, timeout=0.2)
                if m is not None and pred(m):
                    return m
            raise AssertionError(f"no {kind} within {timeout_s} s")

        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        next_msg("HEARTBEAT")
        for _ in range(2):
            send(2000, 0, 0, 1, 0)  # IMAGE_START_CAPTURE, one image
        next_msg("CAMERA_IMAGE_CAPTURED", lambda m: m.image_index == 1)
        send(512, 263, 0)  # REQUEST_MESSAGE CAMERA_IMAGE_CAPTURED, image 0
        again = next_msg("CAMERA_IMAGE_CAPTURED", lambda m: m.image_index == 0)
        assert again.capture_result == 1 and again.lat == int(sim.home.latitude_deg * 1e7)
        assert next_msg("COMMAND_ACK", lambda m: m.command == 512).result == 0
        send(512, 263, 7)  # a photo never taken
        assert next_msg("COMMAND_ACK", lambda m: m.command == 512).result == 2  # DENIED
        send(2500, 0, 4)  # VIDEO_START_CAPTURE, status at 4 Hz
        first = next_msg("CAMERA_CAPTURE_STATUS", lambda m: m.video_status == 1)
        t0 = time.monotonic()
        later = next_msg("CAMERA_CAPTURE_STATUS", lambda m: m.recording_time_ms >= first.recording_time_ms + 500)
        assert later.video_status == 1 and time.monotonic() - t0 < 3.0  # unasked, while recording
        send(2501, 0)  # VIDEO_STOP_CAPTURE
        next_msg("COMMAND_ACK", lambda m: m.command == 2501)
        time.sleep(0.6)
        while gcs.recv_match(type="CAMERA_CAPTURE_STATUS", blocking=False) is not None:
            pass
        time.sleep(0.8)
        assert gcs.recv_match(type="CAMERA_CAPTURE_STATUS", blocking=True, timeout=0.3) is None  # stream stopped
    finally:
        gcs.close()
        sim.stop()
