"""The record stage: every bus topic it subscribes to ends up in the mission, and a malformed item of
one topic is skipped without stopping the others."""
from __future__ import annotations

import asyncio
import json

import numpy as np

from fusion.types import (Alert, Detection, Frame, ImuBatch, Intent, PostureEstimate, Tag, TrackSnapshot,
                          VehicleState, WatchProfile, WatchStatus)
from drivers.vehicle import PhotoTaken
from gcs.recording.replay import Mission

# topic -> (an item as the station's stages publish it, the table it must land in)
ITEMS = {
    "vehicle": (VehicleState(1.0, True, True, "HOLD"), "telemetry"),
    "frame": (Frame(7, 1.0, 1.0, np.full((48, 64, 3), 90, np.uint8)), "frames"),
    "tracks": ((Frame(7, 1.0, 1.0, np.full((48, 64, 3), 90, np.uint8)),
                [TrackSnapshot("v1", (1.0, 2.0, 11.0, 30.0), 0.9, 3, 3, 0)]), "tracks"),
    "detections": ((Frame(7, 1.0, 1.0, np.zeros((2, 2, 3), np.uint8)), [Detection((1.0, 2.0, 11.0, 30.0), 0.8)]),
                   "detections"),
    "imu": (ImuBatch("w1", 0, 5.0, 50.0, np.zeros((5, 3), np.float32), np.zeros((5, 3), np.float32)), "imu"),
    "watch_status": (WatchStatus("w1", True, 1.0, 80.0), "watch_status"),
    "profile": (WatchProfile("w1", True, "Ann", 30), "profiles"),
    "posture": (PostureEstimate(1.0, "video", "v1", "walk"), "postures"),
    "tags": ({"v1": Tag(1.0, "v1", "w1", 0.9, "tagged")}, "tags"),
    "truth": ([("v1", "w1")], "truth"),
    "alert": (Alert(1.0, "fall", "a person fell", "v1"), "alerts"),
    "alert_ack": (Alert(1.0, "fall", "", "v1", id=1, acknowledged_s=2.0, acknowledged_by="pilot"), "acks"),
    "intent": (Intent("follow", {"track": "v1"}), "actions"),
    "control": ("control: REFUSED takeoff {} from pilot@127.0.0.1:5000: not in control", "events"),
    "camera": (PhotoTaken(0, 47.3977, 8.5456, 498.0, 10.0, True), "events"),
}


def _record(tmp_path, publish):
    from gcs.config import load_config
    from gcs.stages import record as record_stage
    from gcs.station import Station

    cfg = load_config(None, [f"record.dir={json.dumps(str(tmp_path))}"])

    async def source(station):
        await asyncio.sleep(0.3)
        publish(station.bus)
        await asyncio.sleep(0.5)
        station.stop()

    async def main():
        station = Station(cfg)
        rec = record_stage.open_recorder(station)
        station.add_stage("record", record_stage.stage)
        station.add_stage("source", source)
        await station.run(30)
        return rec

    return asyncio.run(main())


def test_every_subscribed_topic_is_recorded_in_its_table(tmp_path):
    from gcs.stages.record import TOPICS

    assert set(ITEMS) == set(TOPICS)  # a topic added to the stage needs a line here

    def publish(bus):
        for topic, (item, _) in ITEMS.items():
            bus.publish(topic, item)

    rec = _record(tmp_path, publish)
    with Mission.open(rec.path) as m:
        for topic, (_, table) in ITEMS.items():
            n = m.con.execute(f"SELECT count(*) FROM {table}").fetchone()[0]
            assert n >= 1, f"topic {topic}: nothing in table {table}"
        assert m.con.execute("SELECT frame_seq FROM detections").fetchone()[0] == 7  # a Frame's seq, not the Frame
        assert m.tags_at(m.t1_s + 1)["v1"].watch_id == "w1"  # a dict of tags is recorded as its values
        assert m.con.execute("SELECT detail FROM events WHERE kind = 'photo'").fetchone()[0] == \
            "photo 1 taken at 47.397700, 8.545600 (10.0 m above home)"


def test_a_malformed_item_is_skipped_and_the_others_are_recorded(tmp_path):
    def publish(bus):
        bus.publish("tracks", "not a (frame, tracks) pair")
        bus.publish("detections", 42)
        bus.publish("imu", ITEMS["imu"][0])

    rec = _record(tmp_path, publish)
    with Mission.open(rec.path) as m:
        assert m.con.execute("SELECT count(*) FROM imu").fetchone()[0] == 1
        assert m.con.execute("SELECT count(*) FROM tracks").fetchone()[0] == 0
        assert m.meta("status") == "closed"


def test_every_video_frame_is_recorded_once_with_the_tracks_of_the_frames_perception_worked_on(tmp_path):
    def publish(bus):
        frames = [Frame(k, k / 15, k / 15, np.full((48, 64, 3), 10 * k, np.uint8)) for k in range(1, 11)]
        for f in frames:  # a burst: the video stage published faster than the record stage ran
            bus.publish("frame", f)
        for f in frames[::3]:  # perception kept up with every third frame only
            bus.publish("tracks", (f, [TrackSnapshot("v1", (1.0, 2.0, 11.0, float(f.seq)), 0.9, 3, 3, 0)]))

    rec = _record(tmp_path, publish)
    with Mission.open(rec.path) as m:
        assert [r[0] for r in m.con.execute("SELECT seq FROM frames ORDER BY seq")] == list(range(1, 11))
        rows = m.con.execute("SELECT frame_seq, y2 FROM tracks ORDER BY frame_seq").fetchall()
        assert rows == [(1, 1.0), (4, 4.0), (7, 7.0), (10, 10.0)]  # each on its own frame
