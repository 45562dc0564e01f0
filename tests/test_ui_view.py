"""The web view's pure parts: who is shown how (consent, unknown, tentative), overlays, panels, geometry."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion.types import GeoPoint, Tag, TrackSnapshot, VehicleState, WatchProfile, WatchStatus
from gcs.stages.web import ViewStateBuilder
from ui import overlay, panels
from fusion.geodesy import enu_to_geo, geo_to_enu
from fusion.ground import rotation_from_angles
from ui.model import people_rows, point_in_polygon
from ui.roles import ExposureError, Presence, check_exposure, is_loopback

import ui_synthetic as syn


def rows_of(state):
    postures = state.stats["postures"]
    return people_rows(state.tracks, state.tags, postures, state.watches, state.profiles, now_s=1.0)


def test_rows_follow_tags_and_respect_consent():
    rows = {r.key: r for r in rows_of(syn.people_state(1.0, 1))}
    assert rows["v1"].state == "tagged" and rows["v1"].name == "Alice Martin" and rows["v1"].age == 34
    # w02's wearer did not consent: the watch id is shown, never the name or age
    assert rows["v2"].watch_id == "w02" and rows["v2"].name is None and rows["v2"].age is None
    assert rows["v3"].state == "tentative" and rows["v3"].label == "Carol Diaz?"
    assert rows["v4"].state == "unknown" and rows["v4"].watch_id is None and rows["v4"].label == "UNKNOWN"
    # a watch online whose wearer is not in view still gets a row
    assert rows["watch:w04"].state == "out_of_view" and rows["watch:w04"].box_xyxy is None


def test_unknown_tag_with_a_watch_id_is_still_unknown():
    tr = TrackSnapshot("v9", (0, 0, 10, 10), 0.9, 5, 5, 0)
    rows = people_rows([tr], {"v9": Tag(0, "v9", "w01", 0.2, "unknown")}, {}, {}, {}, now_s=0)
    assert rows[0].state == "unknown" and rows[0].watch_id is None


def test_label_text_carries_identity_posture_and_confidence():
    rows = {r.key: r for r in rows_of(syn.people_state(1.0, 1))}
    assert overlay.person_lines(rows["v1"]) == ["w01 Alice Martin, 34", "walk 0.80 | tag 0.93"]
    assert overlay.person_lines(rows["v2"])[0] == "w02"  # no consent: no name
    assert overlay.person_lines(rows["v3"])[0].endswith("?")
    assert "tentative 0.52" in overlay.person_lines(rows["v3"])[1]
    assert overlay.person_lines(rows["v4"])[0].startswith("UNKNOWN")


def test_overlay_draws_each_state_in_its_colour():
    state = syn.people_state(1.0, 1)
    rows = rows_of(state)
    img = state.frame.image.copy()
    overlay.draw_people(img, rows)
    by_key = {r.key: r for r in rows}

    def has_colour(row, bgr):
        x1, y1, x2, y2 = (int(v) for v in row.box_xyxy)
        edge = img[y1:y2 + 1, max(0, x1 - 1):x1 + 2].reshape(-1, 3)
        return bool((np.abs(edge.astype(int) - bgr).sum(axis=1) < 40).any())

    assert has_colour(by_key["v1"], overlay.COLOURS["tagged"])
    assert has_colour(by_key["v3"], overlay.COLOURS["tentative"])
    assert has_colour(by_key["v4"], overlay.COLOURS["unknown"])
    assert not np.array_equal(img, state.frame.image)


def test_selected_person_is_highlighted_in_the_video():
    state = syn.people_state(1.0, 1)
    rows = rows_of(state)
    plain = overlay.draw_people(state.frame.image.copy(), rows)
    sel = overlay.draw_people(state.frame.image.copy(), rows, selected="v2")
    x1, y1, x2, y2 = (int(v) for v in next(r for r in rows if r.key == "v2").box_xyxy)
    diff = np.abs(sel.astype(int) - plain.astype(int)).sum(axis=2) > 0
    ys, xs = np.nonzero(diff)
    assert len(xs) > 50
    assert xs.min() >= x1 - 8 and xs.max() <= x2 + 8  # only around the selected person


def test_overlay_survives_bad_geometry():
    tr = TrackSnapshot("v1", (-50.0, -20.0, 5000.0, 9000.0), 0.5, 1, 1, 0,
                       np.full((17, 3), np.nan, np.float32))
    odd = TrackSnapshot("v2", (10, 10, 20, 20), 0.5, 1, 1, 0, np.zeros((5, 2), np.float32))
    rows = people_rows([tr, odd], {}, {}, {}, {}, now_s=0)
    img = np.zeros((100, 120, 3), np.uint8)
    overlay.draw_people(img, rows)  # no exception; boxes clipped, bad skeletons skipped
    assert img.any()


def test_jpeg_comment_round_trip_and_bad_input():
    img = np.zeros((48, 64, 3), np.uint8)
    data = overlay.encode_jpeg(img, 70, comment=b"aerotag seq=42")
    assert data[:2] == b"\xff\xd8" and overlay.jpeg_comment(data) == b"aerotag seq=42"
    import cv2

    assert cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR).shape == (48, 64, 3)
    assert overlay.jpeg_comment(overlay.encode_jpeg(img)) is None
    with pytest.raises(ValueError, match="BGR uint8"):
        overlay.encode_jpeg(np.zeros((4, 4), np.float32))


def test_fit_width_scales_down_only():
    img = np.zeros((720, 1280, 3), np.uint8)
    small, s = overlay.fit_width(img, 640)
    assert small.shape == (360, 640, 3) and s == 0.5
    same, s1 = overlay.fit_width(np.zeros((100, 200, 3), np.uint8), 640)
    assert same.shape == (100, 200, 3) and s1 == 1.0


def test_people_table_escapes_and_marks_states():
    state = syn.people_state(1.0, 1)
    state.profiles["w01"] = WatchProfile("w01", True, "<script>alert(1)</script>", 34)
    html = panels.people_html(rows_of(state), now_s=1.0, selected="v1")
    assert "<script>" not in html and "&lt;script&gt;" in html
    assert "no consent" in html and "Bob" not in html  # w02 withheld consent
    assert "UNKNOWN" in html and "tentative 0.52" in html and "not in view" in html
    assert "▶" in html  # selection marker


def test_telemetry_shows_link_loss_and_low_battery():
    v = VehicleState(connected=False, link_lost_s=4.0, battery_remaining_pct=12.0, flight_mode="RTL")
    html = panels.telemetry_html(v, video_fps=14.8, watches_online=(2, 3))
    assert "LOST 4 s" in html and "RTL" in html and "12 %" in html and "2 / 3" in html and "14.8 fps" in html
    stale = panels.telemetry_html(v, video_fps=0.0, watches_online=(0, 0), frame_age_s=5.0)
    assert "STALE 5 s" in stale


def test_alert_list_shows_open_and_acknowledged():
    a = syn.fall_alert(10.0, 1)
    import dataclasses

    b = dataclasses.replace(syn.fall_alert(12.0, 2), acknowledged_s=13.0, acknowledged_by="pilot@127.0.0.1")
    html = panels.alerts_html([a, b], now_s=14.0, wall_offset_s=1_700_000_000.0)
    assert html.index("#2") < html.index("#1")  # newest first
    assert "OPEN" in html and "ack pilot@127.0.0.1" in html and "E 4.0 m N 10.0 m" in html


def test_view_state_builder_counts_fps_and_keeps_trails():
    b = ViewStateBuilder()
    for k in range(30):
        s = syn.people_state(k / 15, k)
        s.frame = type(s.frame)(k, k / 15, k / 15, s.frame.image, s.frame.camera)
        for p in s.stats["postures"].values():
            b.add_posture(p)
        vs = b.build(s, now_s=k / 15, wall_offset_s=0.0)
    assert 14.0 < vs.video_fps < 16.0
    assert vs.scene.drone_enu_m == (0.0, -20.0, 30.0)
    assert vs.scene.home_en_m == pytest.approx((0.0, 0.0))
    assert any(len(t) >= 2 for t in vs.scene.trails.values())
    assert vs.watches_online == (4, 4)
    # the same frame again does not count as a new one, and a stale frame shows 0 fps
    vs2 = b.build(s, now_s=30 / 15 + 3.0, wall_offset_s=0.0)
    assert vs2.video_fps == 0.0


def test_exposure_rules():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    assert check_exposure("127.0.0.1", "") is False
    with pytest.raises(ExposureError, match="token"):
        check_exposure("0.0.0.0", "")
    with pytest.raises(ExposureError, match="at least 8"):
        check_exposure("10.0.0.2", "short")
    assert check_exposure("0.0.0.0", "a-long-token") is True


def test_presence_lists_everyone_in_role_order():
    p = Presence()
    p.join("supervisor", 3, "10.0.0.9:5000", authorised=False)
    p.join("pilot", 0, "127.0.0.1:4000", authorised=True)
    v0 = p.version
    p.authorise("supervisor", 3)
    assert p.version > v0
    assert [v.role for v in p.visitors()] == ["pilot", "supervisor"]
    assert all(v.authorised for v in p.visitors())
    p.leave("pilot", 0)
    assert [v.role for v in p.visitors()] == ["supervisor"]


def test_geo_round_trip_and_polygon():
    o = GeoPoint(47.3977, 8.5456, 488.0)
    g = enu_to_geo(o, 120.0, -35.0, up_m=30.0)
    e, n = geo_to_enu(o, g.latitude_deg, g.longitude_deg)
    assert e == pytest.approx(120.0, abs=1e-3) and n == pytest.approx(-35.0, abs=1e-3)
    assert g.absolute_altitude_m == pytest.approx(518.0)
    sq = [(0, 0), (10, 0), (10, 10), (0, 10)]
    assert point_in_polygon((5, 5), sq) and not point_in_polygon((15, 5), sq)


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 360), st.floats(-90, 30), st.floats(-30, 30))
def test_camera_rotation_is_proper_and_looks_where_the_angles_say(yaw, pitch, roll):
    R = rotation_from_angles(yaw, pitch, roll)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
    fwd = R[:, 2]
    assert fwd[2] == pytest.approx(math.sin(math.radians(pitch)), abs=1e-9)
    if abs(pitch) < 89:
        heading = math.degrees(math.atan2(fwd[0], fwd[1])) % 360
        assert min(abs(heading - yaw % 360), 360 - abs(heading - yaw % 360)) < 1e-6


def test_watch_status_offline_shows_in_table():
    state = syn.people_state(1.0, 1)
    state.watches["w01"] = WatchStatus("w01", False, 0.5, 50.0)
    html = panels.people_html(rows_of(state), now_s=1.0, selected=None)
    assert "offline" in html


def test_mission_plan_path_and_geofence_exclusions_become_scene_geometry():
    from drivers.vehicle import MissionItem, MissionPlan
    from ui.model import plan_geometry

    o = GeoPoint(47.3977, 8.5456, 488.0)
    wp = enu_to_geo(o, 30.0, 40.0)
    corners = [enu_to_geo(o, e, n) for e, n in ((10, 10), (20, 10), (20, 20))]
    plan = MissionPlan(items=(MissionItem(22, latitude_deg=0.0, longitude_deg=0.0, altitude_m=10.0),
                              MissionItem(16, latitude_deg=wp.latitude_deg, longitude_deg=wp.longitude_deg,
                                          altitude_m=15.0)),
                       extra={"geoFence": {"polygons": [
                           {"inclusion": False, "polygon": [[c.latitude_deg, c.longitude_deg] for c in corners]},
                           {"inclusion": True, "polygon": [[0, 0], [0, 1], [1, 1]]}]}})
    path, zones = plan_geometry(plan, o)
    assert len(path) == 1 and path[0] == pytest.approx((30.0, 40.0, 15.0), abs=1e-3)
    assert len(zones) == 1 and zones[0][1] == pytest.approx((20.0, 10.0), abs=1e-3)


def test_an_exposed_view_without_token_stops_the_station_with_a_clear_message(capsys):
    import asyncio

    from gcs.config import load_config
    from gcs.stages.web import web_stage
    from gcs.station import Station

    station = Station(load_config(None, ["web.host=0.0.0.0", "web.port=0"]))
    station.add_stage("web", web_stage)
    asyncio.run(station.run(20))  # returns at once: the stage stopped the station
    assert station.ctx.web is None
    assert "set a token" in capsys.readouterr().err


def test_frame_encoder_encodes_each_frame_once_per_selection():
    from ui.overlay import jpeg_comment
    from ui.web import FrameEncoder

    b = ViewStateBuilder()
    s = syn.people_state(1.0, 7)
    vs = b.build(s, now_s=1.0, wall_offset_s=0.0)
    enc = FrameEncoder(width_px=640)
    a1, a2 = enc.jpeg(vs, None), enc.jpeg(vs, None)
    assert a1 is a2 and enc.encoded == 1  # a page re-rendered without a new frame sends nothing new
    sel = enc.jpeg(vs, "v1")
    assert sel != a1 and enc.encoded == 2
    assert jpeg_comment(a1) == b"aerotag seq=7"
    vs2 = b.build(syn.people_state(1.1, 8), now_s=1.1, wall_offset_s=0.0)
    assert jpeg_comment(enc.jpeg(vs2, None)) == b"aerotag seq=8" and enc.encoded == 3
    from ui.web import ViewState

    assert jpeg_comment(enc.jpeg(ViewState(), None)) == b"aerotag seq=-1"  # no video: the placeholder
