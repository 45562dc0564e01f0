"""Pilot commands through the MAVSDK driver against the simulated PX4 vehicle over real MAVLink/UDP:
flight modes by name, speed, altitude, parameters (list, typed set, .params import/export), geofence
upload/download and the vehicle enforcing it, manual control flying the vehicle, the dead-man hold."""
from __future__ import annotations

import asyncio
import math
import time

import pytest

from _vehicle_harness import local, take_off, wait_until
from drivers import flight_modes
from drivers.geofence import FenceCircle, FenceError, FencePolygon, Geofence, RallyPoint, fence_from_plan
from drivers.params_file import ParamsFileError, ParamValue, check_against, format_qgc, parse_params
from drivers.sim.vehicle import enu_to_geo
from drivers.vehicle import CommandDenied, VehicleError


@pytest.fixture
def v(vehicle):
    """conftest's vehicle, with no geofence left from an earlier test."""
    vehicle.run(vehicle.link.upload_geofence(Geofence()))
    return vehicle


def last_command(v, cmd: int):
    return next((c for c in reversed(v.sim.commands_seen) if c[0] == cmd), None)


def test_modes_by_name_reach_the_vehicle_and_unknown_ones_are_refused(v):
    assert v.link.autopilot_family == "px4" and "POSCTL" in v.link.flight_mode_names()
    v.run(v.link.set_flight_mode("posctl"))
    wait_until(lambda: v.state.flight_mode == "POSCTL" and v.sim.flight_mode == "POSCTL", "POSCTL")
    assert last_command(v, flight_modes.MAV_CMD_DO_SET_MODE)[2] == 1.0  # CUSTOM_MODE_ENABLED
    with pytest.raises(VehicleError, match="unknown PX4 flight mode 'LOITER'.*POSCTL"):
        v.run(v.link.set_flight_mode("LOITER"))  # an ArduPilot word on a PX4 vehicle
    with pytest.raises(CommandDenied, match="set mode ACRO: refused by the vehicle \\(UNSUPPORTED\\)"):
        v.run(v.link.set_flight_mode("ACRO"))  # a PX4 mode this airframe does not fly
    assert v.sim.flight_mode == "POSCTL"


def test_ardupilot_names_encode_as_arducopter_numbers():
    assert flight_modes.family_of(3) == "ardupilot" and flight_modes.family_of(12) == "px4"
    assert flight_modes.set_mode_params("ardupilot", "loiter") == (1.0, 5.0, 0.0)
    assert flight_modes.set_mode_params("ardupilot", "GUIDED") == (1.0, 4.0, 0.0)
    assert flight_modes.set_mode_params("px4", "MISSION") == (1.0, 4.0, 4.0)
    with pytest.raises(ValueError, match="unknown ArduPilot flight mode 'POSCTL'"):
        flight_modes.set_mode_params("ardupilot", "POSCTL")


def test_speed_and_altitude_change_the_flight(v):
    take_off(v, 3.0)
    v.run(v.link.set_altitude(7.0))
    wait_until(lambda: abs(v.state.relative_altitude_m - 7.0) < 0.4, "7 m", show=lambda: v.state.relative_altitude_m)
    e, n = local(v)
    assert math.hypot(e, n) < 1.0  # it climbed where it was
    v.run(v.link.set_speed(3.0))
    assert last_command(v, 178)[0] == 178 and v.sim.speed_m_s == pytest.approx(3.0)
    target = enu_to_geo(v.sim.home, 0.0, 30.0, 7.0)
    v.run(v.link.goto(target.latitude_deg, target.longitude_deg, target.absolute_altitude_m))
    wait_until(lambda: math.hypot(*v.state.velocity_ned_m_s[:2]) > 2.5, "cruising")
    assert math.hypot(*v.state.velocity_ned_m_s[:2]) < 3.3
    for bad in (0.0, 99.0, float("nan")):
        with pytest.raises(VehicleError, match="out of range"):
            v.run(v.link.set_speed(bad))
    with pytest.raises(VehicleError, match="out of range"):
        v.run(v.link.set_altitude(-5))
    v.run(v.link.land())


def test_altitude_change_on_the_ground_is_refused_before_sending(v):
    n = len(v.sim.commands_seen)
    with pytest.raises(VehicleError, match="not flying"):
        v.run(v.link.set_altitude(10.0))
    assert len(v.sim.commands_seen) == n


def test_parameters_list_set_typed_export_import(v, tmp_path):
    params = v.run(v.link.list_params())
    assert set(params) == set(v.sim.params)
    assert params["COM_RC_IN_MODE"].is_int and not params["MPC_XY_CRUISE"].is_int
    v.run(v.link.set_param_value(ParamValue("GF_ACTION", 3, True)))
    v.run(v.link.set_param_value(ParamValue("MPC_XY_CRUISE", 6.5)))
    assert v.sim.params["GF_ACTION"][0] == 3 and v.sim.params["MPC_XY_CRUISE"][0] == pytest.approx(6.5)
    text = format_qgc(v.run(v.link.list_params()))
    assert "1\t1\tGF_ACTION\t3\t6" in text
    again = {p.name: p for p in parse_params(text)}
    assert again["MPC_XY_CRUISE"].value == pytest.approx(6.5) and again["GF_ACTION"].is_int
    # Mission Planner's format imports the same way
    mp = parse_params("# from Mission Planner\nMPC_XY_CRUISE,7.25\nGF_ACTION,5\n")
    check_against(mp, params)
    for p in mp:
        v.run(v.link.set_param_value(p))
    assert v.sim.params["MPC_XY_CRUISE"][0] == pytest.approx(7.25) and v.sim.params["GF_ACTION"][0] == 5


@pytest.mark.parametrize("text, message", [
    ("MPC_XY_CRUISE,8\nMPC_XY_CRUISE 8 9\n", "line 2: expected 'NAME,VALUE'"),
    ("1\t1\tMPC_XY_CRUISE\teight\t9\n", "line 1: value 'eight' of MPC_XY_CRUISE is not a number"),
    ("MPC-XY,3\n", "line 1: 'MPC-XY' is not a parameter name"),
    ("A,1\nA,2\n", "line 2: A is set twice"),
    ("# nothing\n", "no parameters"),
    ("X,inf\n", "not finite"),
])
def test_params_file_lines_that_do_not_parse_say_where(text, message):
    with pytest.raises(ParamsFileError, match=message):
        parse_params(text)


def test_params_for_another_vehicle_change_nothing(v):
    params = v.run(v.link.list_params())
    with pytest.raises(ParamsFileError, match="no parameter ARMING_CHECK: nothing was changed"):
        check_against(parse_params("MPC_XY_CRUISE,3\nARMING_CHECK,1\n"), params)


def square(half_m: float, centre=(0.0, 0.0), home=None):
    pts = [(centre[0] + dx, centre[1] + dy) for dx, dy in ((-half_m, -half_m), (half_m, -half_m),
                                                             (half_m, half_m), (-half_m, half_m))]
    g = [enu_to_geo(home, e, n, 0) for e, n in pts]
    return tuple((p.latitude_deg, p.longitude_deg) for p in g)


def test_geofence_round_trips_and_a_breach_holds_the_vehicle(v):
    home = v.sim.home
    keep_out = enu_to_geo(home, -20.0, 0.0, 0.0)
    fence = Geofence(polygons=(FencePolygon(square(15.0, home=home), True),),
                     circles=(FenceCircle(keep_out.latitude_deg, keep_out.longitude_deg, 3.0, False),),
                     rally=(RallyPoint(*square(5.0, home=home)[0], 12.0),))
    v.run(v.link.upload_geofence(fence))
    got = v.run(v.link.download_geofence())
    assert len(got.polygons) == 1 and got.polygons[0].inclusion and len(got.polygons[0].points) == 4
    assert got.circles[0].radius_m == pytest.approx(3.0) and not got.circles[0].inclusion
    assert len(got.rally) == 1 and got.rally[0].altitude_m == pytest.approx(12.0)
    texts = []

    async def collect():
        async for t in v.link.status_texts():
            texts.append(t)

    fut = asyncio.run_coroutine_threadsafe(collect(), v.lt.loop)
    try:
        take_off(v, 4.0)
        out = enu_to_geo(home, 0.0, 40.0, 4.0)
        v.run(v.link.goto(out.latitude_deg, out.longitude_deg, out.absolute_altitude_m))
        wait_until(lambda: v.sim.fence.breaches == 1, "the breach", show=lambda: local(v))
        wait_until(lambda: any("Geofence breached" in t for t in texts), "the breach's status text", show=lambda: texts)
        time.sleep(1.0)
        e, n = local(v)
        assert 14.0 < n < 18.0, n  # GF_ACTION 2 = Hold: stopped at the fence, not at the goto's 40 m
        assert v.state.flight_mode == "HOLD"
        v.run(v.link.land())
    finally:
        fut.cancel()


def test_fence_that_does_not_close_is_refused_before_upload(v):
    with pytest.raises(FenceError, match="inclusion polygon 1 does not close: it has 2 distinct vertices"):
        fence_from_plan({"geoFence": {"polygons": [{"inclusion": True, "polygon": [[47.39, 8.54], [47.40, 8.55]]}]}})
    with pytest.raises(FenceError, match="edge 1 crosses edge 3"):
        fence_from_plan({"geoFence": {"polygons": [{"inclusion": False, "polygon": [
            [47.0, 8.0], [47.001, 8.001], [47.0, 8.001], [47.001, 8.0]]}]}})
    with pytest.raises(FenceError, match="on one line"):
        fence_from_plan({"geoFence": {"polygons": [{"polygon": [[47.0, 8.0], [47.0005, 8.0], [47.001, 8.0]]}]}})


def test_manual_control_flies_the_vehicle_and_released_sticks_hold(v):
    take_off(v, 4.0)
    e0, n0 = local(v)
    for _ in range(30):  # 1.5 s of full forward stick at 20 Hz (heading north)
        v.run(v.link.manual_control(1.0, 0.0, 0.5, 0.0))
        time.sleep(0.05)
    assert v.sim.flight_mode == "POSCTL" and v.sim.sticks.count >= 25
    e1, n1 = local(v)
    assert n1 - n0 > 5.0, (n0, n1)
    time.sleep(1.0)  # no sticks any more: the vehicle holds where it is
    e2, n2 = local(v)
    time.sleep(1.0)
    e3, n3 = local(v)
    assert math.hypot(e3 - e2, n3 - n2) < 0.3
    v.run(v.link.stop_manual_control())
    wait_until(lambda: v.state.flight_mode == "HOLD", "Hold after the sticks are released")
    with pytest.raises(VehicleError, match="out of range"):
        v.run(v.link.manual_control(2.0, 0, 0.5, 0))
    v.run(v.link.land())


# ---------------------------------------------------------------- through the station's drone-link stage

@pytest.fixture(scope="module")
def station():
    from test_vehicle_station import Running
    r = Running()
    yield r
    r.close()


def test_station_sticks_fly_and_the_dead_man_holds_when_they_stop(station):
    r = station
    r.sim.reset()
    r.intent("arm")
    r.intent("takeoff", altitude_m=4.0)
    wait_until(lambda: r.sim.u > 3.6 and r.sim.flight_mode == "HOLD", "hovering")
    n0 = r.sim.sticks.count
    modes = set()
    for _ in range(30):  # 1.5 s of right stick at 20 Hz, as the page sends them
        r.intent("manual_control", x=0.0, y=1.0, z=0.5, r=0.0)
        time.sleep(0.05)
        modes.add(r.sim.flight_mode)
    wait_until(lambda: r.sim.sticks.count - n0 >= 20, "the sticks at the vehicle")
    assert "POSCTL" in modes and r.sim.e > 4.0  # heading north: right is east
    # the page stops sending (closed, crashed, hidden without saying so): the station holds
    wait_until(lambda: r.sim.flight_mode == "HOLD", "Hold after the sticks stopped", 5.0)
    board = r.station.ctx.vehicle_board
    assert any(x.intent == "manual_stop" and x.ok for x in board.results())
    r.intent("land")
    wait_until(lambda: r.sim.landed, "landed", 30.0)


def test_station_uploads_the_plans_fence_and_alerts_on_a_breach(station):
    r = station
    r.sim.reset()
    home = r.sim.home
    bad = {"geoFence": {"polygons": [{"inclusion": True, "polygon": [[home.latitude_deg, home.longitude_deg]] * 3}]}}
    r.intent("fence_upload", plan=bad)
    wait_until(lambda: "command_failed" in r.kinds(), "the refusal")
    assert "does not close" in [a for a in r.alerts if a.kind == "command_failed"][-1].message
    assert r.sim.fence.items[1] == []
    good = {"geoFence": {"polygons": [{"inclusion": True, "polygon": [list(p) for p in square(10.0, home=home)]}]}}
    r.intent("fence_upload", plan=good)
    wait_until(lambda: len(r.sim.fence.items[1]) == 4, "the fence on board")
    r.intent("arm")
    r.intent("takeoff", altitude_m=4.0)
    wait_until(lambda: r.sim.u > 3.6 and r.sim.flight_mode == "HOLD", "hovering")
    out = enu_to_geo(home, 25.0, 0.0, 4.0)
    r.intent("goto", latitude_deg=out.latitude_deg, longitude_deg=out.longitude_deg, altitude_m=4.0)
    wait_until(lambda: "geofence_breach" in r.kinds(), "the geofence_breach alert", 20.0, show=r.kinds)
    a = [a for a in r.alerts if a.kind == "geofence_breach"][-1]
    assert a.severity == "critical" and "outside the inclusion fence" in a.message
    r.intent("fence_upload", plan={})
    r.intent("land")
    wait_until(lambda: r.sim.landed, "landed", 30.0)
