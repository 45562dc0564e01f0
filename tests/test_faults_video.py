"""Fault: the video stalls (the drone's camera process freezes but its Zenoh session is not gone yet):
the station reports the stall within a second or two while the publisher still counts as online, and
the same stream resumes, frames in order, when it thaws."""
from __future__ import annotations

import signal

import pytest

from drivers.sim.video_feed import read_pattern_index
from conftest import wait_until
from tests.test_zenoh_video import read_frames, spawn_feed, station, stop  # noqa: F401  (fixture)


@pytest.mark.slow
def test_a_frozen_camera_is_reported_stalled_and_the_stream_resumes(station):  # noqa: F811
    p = spawn_feed(station.endpoint, "--codec", "jpeg")
    try:
        first = read_frames(station, 5)
        assert len(first) == 5 and not station.stalled
        stream = station.stream_id
        p.send_signal(signal.SIGSTOP)
        wait_until(lambda: station.stalled, "a frozen camera reported stalled", timeout_s=5.0)
        assert station.online  # frozen, not gone: its liveliness has not lapsed yet
        p.send_signal(signal.SIGCONT)
        again = read_frames(station, 5)
        assert len(again) == 5 and not station.stalled
        assert station.stream_id == stream  # the same stream carries on, not a restart
        assert again[0].seq > first[-1].seq and all(read_pattern_index(f.image) == f.seq for f in again)
    finally:
        p.send_signal(signal.SIGCONT)
        stop(p)
