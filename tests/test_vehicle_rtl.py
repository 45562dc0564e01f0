"""Return to launch with rally points, PX4's way, on the simulated vehicle driven by MAVSDK: rally points
uploaded through MAVSDK (mission type RALLY), then RTL flies to the closest of home and the rally points
(RTL_TYPE 0) or to the closest rally point even when home is nearer (RTL_TYPE 1) and lands there; a
fence uploaded without rally points leaves none on board (a stale one would take the next RTL)."""
from __future__ import annotations

import math

import pytest

from _vehicle_harness import Pair, wait_until
from drivers.geofence import Geofence, RallyPoint
from drivers.params_file import ParamValue
from drivers.sim.fence import rtl_destination
from drivers.sim.vehicle import enu_to_geo, geo_to_enu


@pytest.fixture(scope="module")
def pair():
    p = Pair()
    yield p
    p.close()


@pytest.fixture
def v(pair):
    pair.reset()
    return pair


def local(v) -> tuple[float, float]:
    pos = v.state.position
    return geo_to_enu(v.sim.home, pos.latitude_deg, pos.longitude_deg)


def fly_to(v, e: float, n: float, alt: float = 5.0) -> None:
    v.run(v.link.arm())
    v.run(v.link.takeoff(alt))
    wait_until(lambda: v.state.relative_altitude_m > alt - 0.4 and v.state.flight_mode == "HOLD",
               f"hovering at {alt} m", show=lambda: v.state)
    to = enu_to_geo(v.sim.home, e, n, alt)
    v.run(v.link.goto(to.latitude_deg, to.longitude_deg, to.absolute_altitude_m))
    wait_until(lambda: math.dist(local(v), (e, n)) < 2.0, f"at ({e}, {n})", 30.0, show=lambda: local(v))


def rally_at(v, e: float, n: float) -> RallyPoint:
    g = enu_to_geo(v.sim.home, e, n, 0.0)
    return RallyPoint(g.latitude_deg, g.longitude_deg, 15.0)


def rtl_and_land(v) -> tuple[float, float]:
    v.run(v.link.return_to_launch())
    wait_until(lambda: v.sim.flight_mode == "RTL", "RTL")
    wait_until(lambda: v.sim.landed and v.state.landed_state == "on_ground", "landed after RTL", 60.0,
               show=lambda: (local(v), v.state.relative_altitude_m))
    return v.sim.e, v.sim.n  # the vehicle's own position, from home (it re-homes on the next arm only)


def test_rtl_lands_at_the_rally_point_when_it_is_closer_than_home(v):
    v.run(v.link.upload_geofence(Geofence(rally=(rally_at(v, 40.0, 0.0),))))
    assert len(v.sim.fence.items[2]) == 1  # the vehicle holds it (mission type RALLY)
    fly_to(v, 30.0, 10.0)
    e, n = rtl_and_land(v)
    assert math.dist((e, n), (40.0, 0.0)) < 2.0, (e, n)


def test_rtl_type_1_takes_a_rally_point_even_when_home_is_closer(v):
    v.run(v.link.upload_geofence(Geofence(rally=(rally_at(v, 0.0, 40.0),))))
    v.run(v.link.set_param_value(ParamValue("RTL_TYPE", 1, True)))
    assert v.sim.params["RTL_TYPE"][0] == 1
    fly_to(v, 0.0, -10.0)
    e, n = rtl_and_land(v)
    assert math.dist((e, n), (0.0, 40.0)) < 2.0, (e, n)


def test_a_fence_without_rally_points_clears_those_on_board(v):
    v.run(v.link.upload_geofence(Geofence(rally=(rally_at(v, 40.0, 0.0),))))
    v.run(v.link.upload_geofence(Geofence()))
    assert v.sim.fence.items[2] == []
    assert v.run(v.link.download_geofence()).rally == ()


@pytest.mark.parametrize("at, rally, rtl_type, goes_to", [
    ((-10.0, 0.0), [(40.0, 0.0)], 0, "home"),  # home is closer
    ((30.0, 0.0), [(40.0, 0.0), (-40.0, 0.0)], 0, "rally point 1"),
    ((-30.0, 0.0), [(40.0, 0.0), (-40.0, 0.0)], 3, "rally point 2"),
    ((-10.0, 0.0), [(40.0, 0.0)], 1, "rally point 1"),
    ((30.0, 0.0), [(40.0, 0.0)], 2, "home"),  # 2: rally points are not considered
    ((30.0, 0.0), [], 1, "home"),  # no rally point: home
])
def test_rtl_destination_follows_rtl_type(at, rally, rtl_type, goes_to):
    name, _ = rtl_destination(*at, rally, rtl_type)
    assert name == goes_to
