"""The offline map: MBTiles, XYZ folders and orthophotos land where they belong on the ground, bad
files give a clear message (and the view goes on with a plain grid), the 2D map draws what a pilot
looks for, a click on the ground becomes the right intent, only from the page in control."""
from __future__ import annotations

import math
import sqlite3
import time

import cv2
import numpy as np
import pytest

from drivers.maptiles import MapError, MBTiles, Orthophoto, XYZFolder, mercator_px, open_source
from fusion.types import GeoPoint
from ui.map import MapLayer, MapRenderer, camera_footprint, load_base
from ui.map_panel import ground_hit
from fusion.geodesy import enu_to_geo
from ui.model import PersonRow
from ui.scene import SceneInput

ORIGIN = GeoPoint(47.3977, 8.5456, 488.0)


def _marker_tiles(z: int, origin: GeoPoint):
    """Tiles around the origin, plain grey with one red pixel block exactly where the origin is."""
    gx, gy = mercator_px(np.array(origin.longitude_deg), np.array(origin.latitude_deg), z)
    gx, gy = float(gx), float(gy)
    tx, ty = int(gx // 256), int(gy // 256)
    tiles = {}
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            t = np.full((256, 256, 3), 120, np.uint8)
            if (dx, dy) == (0, 0):
                x, y = int(gx - tx * 256), int(gy - ty * 256)
                t[max(0, y - 2):y + 3, max(0, x - 2):x + 3] = (0, 0, 255)  # BGR red
            tiles[(z, tx + dx, ty + dy)] = cv2.imencode(".png", t)[1].tobytes()
    return tiles


def _red_at_centre(img: np.ndarray) -> tuple[float, float]:
    red = (img[:, :, 0] > 150) & (img[:, :, 1] < 80)
    ys, xs = np.nonzero(red)
    assert len(xs), "the marker is not on the ground image"
    return float(xs.mean()), float(ys.mean())


def test_mbtiles_tiles_land_where_they_belong(tmp_path):
    p = tmp_path / "field.mbtiles"
    con = sqlite3.connect(p)
    con.execute("CREATE TABLE metadata (name text, value text)")
    con.execute("CREATE TABLE tiles (zoom_level integer, tile_column integer, tile_row integer, tile_data blob)")
    con.execute("INSERT INTO metadata VALUES ('format', 'png')")
    for (z, x, y), data in _marker_tiles(19, ORIGIN).items():
        con.execute("INSERT INTO tiles VALUES (?, ?, ?, ?)", (z, x, (2 ** z - 1) - y, data))  # TMS rows
    con.commit()
    con.close()
    img = MBTiles(p).ground(ORIGIN.latitude_deg, ORIGIN.longitude_deg, 50.0, 500)
    x, y = _red_at_centre(img)
    assert abs(x - 250) < 3 and abs(y - 250) < 3  # 0.2 m a pixel: within 0.6 m


def test_xyz_folder_is_read_with_rows_from_the_north(tmp_path):
    for (z, x, y), data in _marker_tiles(19, ORIGIN).items():
        d = tmp_path / str(z) / str(x)
        d.mkdir(parents=True, exist_ok=True)
        (d / f"{y}.png").write_bytes(data)
    img = open_source(tmp_path).ground(ORIGIN.latitude_deg, ORIGIN.longitude_deg, 50.0, 500)
    x, y = _red_at_centre(img)
    assert abs(x - 250) < 3 and abs(y - 250) < 3
    assert isinstance(open_source(tmp_path), XYZFolder)


def test_png_with_world_file_is_placed_by_it(tmp_path):
    # 200 x 200 px at 0.5 m, a red dot 10 m east and 20 m north of the origin
    img = np.full((200, 200, 3), 90, np.uint8)
    lat0 = math.radians(ORIGIN.latitude_deg)
    deg_e, deg_n = math.degrees(0.5 / (6378137.0 * math.cos(lat0))), math.degrees(0.5 / 6378137.0)
    west, north = ORIGIN.longitude_deg - 100 * deg_e, ORIGIN.latitude_deg + 100 * deg_n
    cv2.circle(img, (100 + 20, 100 - 40), 2, (0, 0, 255), -1)
    cv2.imwrite(str(tmp_path / "o.png"), img)
    (tmp_path / "o.pgw").write_text(f"{deg_e}\n0\n0\n{-deg_n}\n{west + deg_e / 2}\n{north - deg_n / 2}\n")
    g = Orthophoto.load(tmp_path / "o.png").ground(ORIGIN.latitude_deg, ORIGIN.longitude_deg, 50.0, 200)
    x, y = _red_at_centre(g)  # 0.5 m a pixel, origin at (100, 100)
    assert abs((x - 100) * 0.5 - 10) < 1.0 and abs((100 - y) * 0.5 - 20) < 1.0


def test_demo_orthophoto_covers_the_demo_field():
    from pathlib import Path

    p = Path(__file__).resolve().parent.parent / "missions" / "maps" / "demo_field.jpg"
    base = load_base([str(p)], ORIGIN, half_m=40.0, size_px=400)
    assert base.error is None
    # the field's white boundary (22 x 14 m) is on the ground image: bright pixels along x = +-11 m
    col = int(200 + 11 * 5)
    strip = base.image[200 - 30:200 + 30, col - 4:col + 5].min(axis=2).astype(float).mean(axis=0)
    assert abs(int(np.argmax(strip)) - 4) <= 1  # within a pixel (0.2 m) of where the scenario puts it
    assert strip.max() > strip.min() + 50  # a white line on grass


@pytest.mark.parametrize("content,msg", [
    (b"this is not a database at all, just text" * 100, "not a readable MBTiles"),
    (b"", "not a readable MBTiles|no tiles"),
])
def test_a_corrupt_mbtiles_file_is_a_clear_message_and_the_map_goes_on(tmp_path, content, msg):
    p = tmp_path / "broken.mbtiles"
    p.write_bytes(content)
    with pytest.raises(MapError, match=msg):
        MBTiles(p).ground(ORIGIN.latitude_deg, ORIGIN.longitude_deg, 50, 100)
    base = load_base([str(p)], ORIGIN, half_m=50.0, size_px=128)
    assert base.error and "broken.mbtiles" in base.error
    assert base.image.shape == (512, 512, 3)  # the plain grid: overlays still drawn


def test_other_bad_sources(tmp_path):
    with pytest.raises(MapError, match="no such"):
        open_source(tmp_path / "nope.mbtiles")
    (tmp_path / "a.png").write_bytes(cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))[1].tobytes())
    with pytest.raises(MapError, match="no world file"):
        open_source(tmp_path / "a.png")
    (tmp_path / "a.pgw").write_text("1\n0\nzero\n")
    with pytest.raises(MapError, match="six numbers"):
        open_source(tmp_path / "a.png")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(MapError, match="not a map source"):
        open_source(tmp_path / "x.txt")


def _row(key, state, e, n, watch=None):
    return PersonRow(key=key, track_id=key, state=state, watch_id=watch, confidence=0.9, name=None, age=None,
                     consent=False, posture="walk", posture_conf=0.8, box_xyxy=None, keypoints=None,
                     ground_en_m=(e, n), last_seen_s=0.0, watch_online=True, watch_battery_pct=80.0)


def test_the_2d_map_draws_people_drone_home_fence_and_footprint():
    base = load_base([], ORIGIN, half_m=100.0)
    s = SceneInput(drone_enu_m=(0.0, -20.0, 30.0), camera_ypr_deg=(0.0, -45.0, 0.0),
                   people=[_row("t1", "tagged", 10.0, 10.0, "w01"), _row("t2", "unknown", -10.0, 10.0)],
                   home_en_m=(0.0, 0.0), mission_enu_m=[(0, 0, 10), (20, 20, 10)],
                   no_go_zones_en_m=[[(-30, -30), (-20, -30), (-20, -20)]])
    fp = camera_footprint(s)
    assert fp is not None and all(n > -20 for _e, n in fp)  # a camera looking north sees ground north of it
    img = MapRenderer((400, 400)).render(base, s, center_en=(0.0, 0.0), span_m=100.0, heading_deg=0.0,
                                         footprint=fp)
    at = lambda e, n: img[int(200 - n * 4), int(200 + e * 4)]  # noqa: E731  (4 px a metre)
    assert tuple(at(10, 10)) == (60, 190, 60)      # tagged: green
    assert tuple(at(-10, 10)) == (230, 50, 50)     # unknown: red
    assert tuple(at(0, -18)) == (30, 140, 255)     # the drone's arrow


def test_a_click_on_the_ground_is_placed_there_and_the_sky_is_no_target():
    assert ground_hit((0, 0, 10), (0.6, 0.8, -1.0)) == pytest.approx((6.0, 8.0))
    assert ground_hit((0, 0, 10), (0, 1, 0.1)) is None
    assert ground_hit(None, None) is None


def test_click_to_act_goes_through_only_for_the_page_in_control():
    from fusion.types import Intent
    from ui.roles import ControlLease
    from ui.web import ViewState, WebView

    intents = []
    control = ControlLease()
    view = WebView(role="pilot", port=0, emit=intents.append, control=control).start()
    try:
        from test_security_web import RawViserClient

        a, b = RawViserClient(view.port), RawViserClient(view.port)
        try:
            end = time.monotonic() + 20
            while len(view.pages) < 2 and time.monotonic() < end:
                a.pump(0.2), b.pump(0.2)
            view.render(ViewState(origin=ORIGIN))
            pages = sorted(view.pages.values(), key=lambda p: p.client.client_id)
            holder = next(p for p in pages if control.holds(p.client.client_id))
            other = next(p for p in pages if p is not holder)
            for page in (holder, other):
                page.map.ask(12.0, -5.0)
            # the dialog's buttons, as a page would click them
            holder_client = a if holder.client.client_id == pages[0].client.client_id else b
            other_client = b if holder_client is a else a
            for c in (holder_client, other_client):
                c.click(c.wait_for_label("Go here"))
            end = time.monotonic() + 10
            while not intents and time.monotonic() < end:
                time.sleep(0.05)
            time.sleep(0.5)
            assert [i.name for i in intents] == ["goto"]
            g = enu_to_geo(ORIGIN, 12.0, -5.0)
            args = intents[0].args
            assert args["latitude_deg"] == pytest.approx(g.latitude_deg)
            assert args["longitude_deg"] == pytest.approx(g.longitude_deg)
            assert args["relative_altitude_m"] == 10.0 and intents[0].origin.startswith("pilot@")
            assert isinstance(intents[0], Intent)
        finally:
            a.close(), b.close()
    finally:
        view.stop()


def test_map_layer_keeps_an_hour_of_drone_trail():
    layer = MapLayer()
    for k in range(8000):
        layer.note_drone((k * 0.6, 0.0, 10.0))
    assert len(layer.trail()) == 7200
