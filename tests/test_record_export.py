"""Exports of a recorded mission and the review timeline's behaviour (real viser server, no browser)."""
from __future__ import annotations

import csv
import json
import math
import time

import numpy as np
import pytest

from gcs.lab.benchmarks.recording import record_crowd
from gcs.recording.export import accuracy_over_time, export_all
from gcs.recording.replay import Mission


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    _, rec, *_ = record_crowd(root, duration_s=7.0, people=7, watches=5, width_px=480, height_px=270)
    return rec.path


@pytest.fixture(scope="module")
def exported(mission, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    return export_all(mission, out, clip=(1.0, 3.0))


def test_mot_tracks_are_valid_motchallenge(mission, exported):
    rows = [list(map(float, r)) for r in csv.reader(open(exported["mot"]))]
    with Mission.open(mission) as m:
        n_frames = m.info().frames
        n_tracks = m.con.execute("SELECT count(*) FROM tracks").fetchone()[0]
    assert len(rows) == n_tracks
    frames = sorted({int(r[0]) for r in rows})
    assert frames[0] == 1 and frames[-1] == n_frames  # 1-based, every recorded frame
    ids = {int(r[1]) for r in rows}
    assert len(ids) == 7 and min(ids) >= 1
    assert all(r[4] == 30.0 and r[5] == 80.0 and len(r) == 10 for r in rows)  # width, height, 10 columns
    assert all(abs(math.hypot(r[7], r[8]) - 10.0) < 1e-3 for r in rows)  # ground position on the 10 m circle


def test_tags_csv_names_only_the_consented(mission, exported):
    rows = list(csv.DictReader(open(exported["tags"])))
    live = [r for r in rows if r["method"] == "live"]
    with Mission.open(mission) as m:
        assert len(live) == m.con.execute("SELECT count(*) FROM tags").fetchone()[0]
    named = {r["watch_id"]: r["name"] for r in live if r["watch_id"]}
    assert named["w00"] == "Person 0"
    assert named["w04"] == ""  # w04 said no to sharing its profile
    assert all(r["utc"].endswith("Z") for r in live)
    postures = list(csv.DictReader(open(exported["postures"])))
    assert {p["src"] for p in postures} == {"video", "watch"}
    assert postures[0]["p_walk"] == "0.800"


def test_geojson_trails_of_people_and_drone(exported):
    gj = json.loads(exported["geojson"].read_text())
    kinds = [f["properties"]["kind"] for f in gj["features"]]
    assert kinds.count("drone") == 1 and kinds.count("person") == 7 and kinds.count("alert") == 1
    for f in gj["features"]:
        coords = f["geometry"]["coordinates"]
        pts = coords if f["geometry"]["type"] == "LineString" else [coords]
        for lon, lat, *_ in pts:  # all within ~50 m of the mission origin
            assert abs(lat - 47.3977) < 5e-4 and abs(lon - 8.5456) < 7e-4
    person = next(f for f in gj["features"] if f["properties"].get("track_id") == "v1")
    assert person["properties"]["watch_id"] == "w01" and person["properties"]["name"] == "Person 1"
    assert len(person["geometry"]["coordinates"]) == len(person["properties"]["t_s"]) > 50


def test_clip_has_the_frames_of_its_span_with_overlays(mission, exported):
    import cv2

    cap = cv2.VideoCapture(str(exported["clip"]))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    with Mission.open(mission) as m:
        want = m.con.execute("SELECT count(*) FROM frames WHERE t_s >= ? AND t_s <= ?",
                             (m.t0_s + 1.0, m.t0_s + 3.0)).fetchone()[0]
        raw = m.frame_at(m.t0_s + 2.0).image
    assert len(frames) == want and frames[0].shape == (270, 480, 3)
    # the overlay (labels, HUD) changes the picture: the clip is not the raw video
    assert float(np.abs(frames[len(frames) // 2].astype(int) - raw.astype(int)).mean()) > 2


def test_report_has_plots_and_accuracy_against_truth(mission, exported):
    text = exported["report"].read_text()
    for plot in ("accuracy", "postures", "tags", "flight"):
        assert f"data-plot='{plot}'" in text
    assert "Person 4" not in text  # no consent, no name
    with Mission.open(mission) as m:
        acc = accuracy_over_time(m, bin_s=2.0)
    assert acc[0][1] < 0.6 and acc[-1][1] == 1.0  # tags settle over the first seconds


def test_export_rejects_unknown_kinds_and_skips_video_without_video(mission, tmp_path):
    with pytest.raises(ValueError, match="unknown export"):
        export_all(mission, tmp_path, what=["mp4"])
    from gcs.recording.recorder import Recorder
    from fusion.types import VehicleState, GeoPoint

    rec = Recorder.create(tmp_path / "m", station_id="t")
    for k in range(20):
        rec.put_vehicle(k * 0.1, VehicleState(arrival_s=k * 0.1, position=GeoPoint(47.0, 8.0, 400.0 + k)))
    rec.close()
    done = export_all(rec.path, tmp_path / "o")
    assert set(done) == {"tags", "postures", "geojson", "report"}


# ---------------------------------------------------------------- the timeline, on a real viser server

@pytest.fixture
def timeline():
    import viser

    from ui.review import Event, Found, Timeline

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    found = [Found("w07", "Alice", [(30.0, 40.0, ("v3",)), (55.0, 60.0, ("v9",))], [(10.0, "walk"), (35.0, "fall")])]
    events = [Event(20.0, "mode", "HOLD -> MISSION"), Event(25.0, "alert", "fall: a person fell"),
              Event(50.0, "action", "rtl")]
    tl = Timeline(server.gui, t0_s=10.0, t1_s=70.0, events=events, methods=("live", "aerotag"),
                  find=lambda q: found if "ali" in q.lower() else [])
    yield tl
    server.stop()


def test_timeline_jumps_between_events_and_alerts(timeline):
    tl = timeline
    assert tl.t_s == 10.0
    tl._jump("event >")
    assert tl.t_s == 20.0
    tl._jump("alert >")
    assert tl.t_s == 25.0
    tl._jump("event >")
    assert tl.t_s == 50.0
    tl._jump("alert >")  # no alert after 50 s: stay
    assert tl.t_s == 50.0
    tl._jump("< event")
    assert tl.t_s == 25.0
    tl._jump(">|")
    assert tl.t_s == 70.0
    tl.seek(-5)
    assert tl.t_s == 10.0  # clamped to the mission
    assert tl.slider.value == 0.0


def test_timeline_plays_at_speed_pauses_and_stops_at_the_end(timeline):
    tl = timeline
    tl.tick()
    time.sleep(0.05)
    assert tl.tick() == 10.0  # paused: the playhead stays
    tl._set_speed("32x")
    tl.seek(68.0)
    tl.toggle()
    assert tl.playing and tl.play_button.label == "Pause"
    time.sleep(0.1)
    t = tl.tick()
    assert t == 70.0 and not tl.playing and tl.play_button.label == "Play"  # ran into the end and stopped
    tl.toggle()  # play again from the end: starts over
    assert tl.t_s == 10.0 and tl.playing
    time.sleep(0.05)
    assert tl.tick() > 10.0


def test_timeline_search_lists_intervals_and_jumps(timeline):
    tl = timeline
    assert tl.search("alice")[0].watch_id == "w07"
    assert tl.t_s == 30.0  # the first interval's start
    assert "Alice" in tl.results.content and "2 interval(s)" in tl.results.content
    assert len(tl.result_pick.options) == 2
    tl._go_found(tl.result_pick.options[1])
    assert tl.t_s == 55.0
    tl.search("nobody")
    assert "nobody matching" in tl.results.content and tl.t_s == 55.0


def test_timeline_scrub_from_the_browser_seeks_but_own_updates_do_not(timeline):
    tl = timeline

    class FromBrowser:
        client = object()

    tl.slider.value = 12.0  # our own update (client None): no seek
    assert tl.t_s == 10.0
    tl._scrubbed(FromBrowser())
    assert tl.t_s == 22.0
    seeks = tl.seeks
    tl._set_method("aerotag")
    assert tl.method == "aerotag" and tl.seeks == seeks + 1
