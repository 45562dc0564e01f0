"""The HUD: what a pilot reads off it, and the warnings when a value crosses its threshold."""
from __future__ import annotations

import dataclasses
import math

import pytest

from fusion.types import GeoPoint, VehicleState
from ui.hud import HudModel, attitude_svg, distance_bearing, hud_html

HOME = GeoPoint(47.3977, 8.5456, 488.0)


def _v(**kw) -> VehicleState:
    base = VehicleState(connected=True, armed=True, flight_mode="HOLD", landed_state="in_air", in_air=True,
                        position=HOME, home=HOME, battery_remaining_pct=80.0, gps_fix="FIX_3D", gps_satellites=14)
    return dataclasses.replace(base, **kw)


def test_distance_and_bearing_to_home():
    north = GeoPoint(HOME.latitude_deg + 100 / 111_320, HOME.longitude_deg, 488.0)
    d, b = distance_bearing(north, HOME)  # 100 m north of home: home is due south
    assert d == pytest.approx(100, rel=0.01) and b == pytest.approx(180, abs=0.5)
    east = GeoPoint(HOME.latitude_deg, HOME.longitude_deg + 50 / (111_320 * math.cos(math.radians(47.3977))), 488)
    d, b = distance_bearing(east, HOME)
    assert d == pytest.approx(50, rel=0.01) and b == pytest.approx(270, abs=0.5)


def test_flight_time_runs_in_the_air_and_stays_after_landing():
    m = HudModel()
    assert m.update(_v(in_air=False, landed_state="on_ground", armed=False), 0.0).flight_time_s is None
    m.update(_v(), 10.0)
    assert m.update(_v(), 75.0).flight_time_s == pytest.approx(65.0)
    assert m.update(_v(in_air=False, landed_state="on_ground"), 80.0).flight_time_s == pytest.approx(65.0)
    m.update(_v(), 100.0)  # next take-off starts again
    assert m.update(_v(), 101.0).flight_time_s == pytest.approx(1.0)


def test_battery_remaining_time_from_the_drain_rate():
    m = HudModel()
    for t in range(0, 61, 5):  # 1 % every 10 s
        h = m.update(_v(battery_remaining_pct=80.0 - t / 10), float(t))
    assert h.battery_remaining_s == pytest.approx(74 * 10, rel=0.02)
    assert "~12:20" in hud_html(h)
    m.update(_v(battery_remaining_pct=100.0), 70.0)  # a fresh battery: no old slope
    assert m.update(_v(battery_remaining_pct=100.0), 71.0).battery_remaining_s is None


@pytest.mark.parametrize("change,severity,text", [
    ({"battery_remaining_pct": 25.0}, "warning", "BATTERY 25 %"),
    ({"battery_remaining_pct": 10.0}, "critical", "BATTERY 10 %"),
    ({"gps_fix": "FIX_2D"}, "critical", "GPS FIX 2D"),
    ({"gps_satellites": 6}, "warning", "GPS 6 satellites"),
    ({"velocity_ned_m_s": (0.0, 0.0, 4.0)}, "warning", "DESCENDING 4.0 m/s"),
    ({"connected": False}, "critical", "LINK LOST"),
    ({"position": GeoPoint(HOME.latitude_deg + 600 / 111_320, HOME.longitude_deg, 488)}, "warning", "FROM HOME"),
])
def test_a_value_past_its_threshold_warns(change, severity, text):
    ok = HudModel().update(_v(), 0.0)
    assert ok.warnings == ()
    h = HudModel().update(_v(**change), 0.0)
    assert any(sev == severity and text in t for sev, t in h.warnings), h.warnings
    assert text.split()[0] in hud_html(h)


def test_rssi_warns_when_low_and_shows_a_dash_when_not_reported():
    h = HudModel().update(_v(), 0.0, rssi_pct=15.0)
    assert ("critical", "RADIO RSSI 15 %") in h.warnings
    h = HudModel().update(_v(), 0.0)
    assert not any("RSSI" in t for _s, t in h.warnings)
    assert "data-aerotag='hud-rssi'" in hud_html(h)


def test_attitude_indicator_rolls_and_pitches():
    svg = attitude_svg(20.0, 10.0)
    assert "rotate(-20.0" in svg and "data-pitch='10.0'" in svg
    assert "rotate(0.0" in attitude_svg(float("nan"), float("nan"))  # no attitude yet: level, not a crash


def test_the_simulated_vehicle_reports_radio_rssi_and_the_link_reads_it():
    """RADIO_STATUS over real MAVLink: SimVehicle sends it, MAVSDK's link turns it into a percentage
    that fades with the distance from home."""
    from _vehicle_harness import Pair, wait_until

    pair = Pair()
    try:
        wait_until(lambda: math.isfinite(pair.link.state.radio_rssi_pct), "a radio RSSI from the vehicle",
                   timeout_s=20)
        assert pair.link.state.radio_rssi_pct == pytest.approx(100.0, abs=1.0)  # at home
        pair.sim.e, pair.sim.n = 1200.0, 0.0  # far out: 1.2 km of the ~2 km range
        wait_until(lambda: pair.link.state.radio_rssi_pct < 50, "the RSSI to fade", timeout_s=20)
        assert pair.link.state.radio_rssi_pct == pytest.approx(40.0, abs=2.0)
    finally:
        pair.close()
