"""The camera's feedback, MAVSDK against the simulated vehicle's camera component: each photo comes back
as CAMERA_IMAGE_CAPTURED with the camera's position, index and result (MAVSDK's capture-info stream),
and while video records CAMERA_CAPTURE_STATUS gives the recording time; through the station's drone-link
stage each photo reaches the pilot pages' board ("photo N taken at lat, lon") and the mission's events,
and so do the starts and stops of recording."""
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
    assert re.fullmatch(rf"photo {photo.index + 1} taken at 47\.39\d+, 8\.54\d+ \(\d\.\d m above home\)", photo.describe())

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
    assert any(d.startswith("video: not recording video (1 photos taken)") for d in details), details
