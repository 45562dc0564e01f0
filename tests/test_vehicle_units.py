"""Fast checks of the drone-link parts that need no MAVSDK: plan files, tlog framing and reading (the
real ArduCopter flight.tlog included), the sim's physics and gimbal, fault parsing, URLs, plugins."""
from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from drivers.mavlink_transport import TransportError, parse_url
from drivers.qgc_plan import PlanError, load_plan, plan_from_dict, plan_to_dict, save_plan
from drivers.sim.vehicle import DEFAULT_HOME, SimVehicle, command_id, enu_to_geo, geo_to_enu
from drivers.tlog import TlogError, TlogWriter, read_tlog, split_packets
from drivers.vehicle import NAV_TAKEOFF, PluginError, load_vehicle_plugin, open_vehicle, vehicle_plugins
from fusion.types import VehicleState
from gcs.commands.sim import parse_fault
from gcs.stages.vehicle import status_line

REPO_PLAN = "missions/demo_square.plan"


# ---------------------------------------------------------------- plans

def test_demo_plan_loads_near_the_scenario_origin():
    plan = load_plan(REPO_PLAN)
    assert plan.items[0].command == NAV_TAKEOFF
    assert plan.home == DEFAULT_HOME
    for wp in plan.waypoints():
        e, n = geo_to_enu(DEFAULT_HOME, wp.latitude_deg, wp.longitude_deg)
        assert math.hypot(e, n) < 100


def test_plan_round_trips_through_qgc_json(tmp_path):
    plan = load_plan(REPO_PLAN)
    out = save_plan(plan, tmp_path / "copy.plan")
    again = load_plan(out)
    assert len(again.items) == len(plan.items)
    for a, b in zip(again.items, plan.items):
        assert (a.command, a.frame, a.latitude_deg, a.longitude_deg) == (b.command, b.frame, b.latitude_deg,
                                                                         b.longitude_deg)
        assert all((x == y) or (math.isnan(x) and math.isnan(y)) for x, y in zip(a.params, b.params))
    doc = json.loads(out.read_text())
    assert doc["fileType"] == "Plan" and doc["mission"]["items"][0]["params"][3] is None  # NaN as null


def test_qgc_complex_survey_item_is_flattened():
    doc = plan_to_dict(load_plan(REPO_PLAN))
    inner = doc["mission"]["items"][2:4]
    doc["mission"]["items"][2:4] = [{"type": "ComplexItem", "complexItemType": "survey",
                                     "TransectStyleComplexItem": {"Items": inner}}]
    plan = plan_from_dict(doc)
    assert len(plan.items) == len(load_plan(REPO_PLAN).items)


@pytest.mark.parametrize("doc, match", [
    ({"fileType": "Mission"}, "not a QGroundControl plan"),
    ({"fileType": "Plan"}, "no mission.items"),
    ({"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16, "params": [0, 0]}]}},
     "7 entries"),
    ({"fileType": "Plan", "mission": {"items": [{"type": "Weird"}]}}, "unknown item type"),
    ({"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem", "complexItemType": "survey"}]}},
     "no stored items"),
])
def test_bad_plans_are_refused_with_the_reason(doc, match):
    with pytest.raises(PlanError, match=match):
        plan_from_dict(doc)


def test_missing_or_broken_plan_file(tmp_path):
    with pytest.raises(PlanError, match="not found"):
        load_plan(tmp_path / "none.plan")
    (tmp_path / "bad.plan").write_text("{not json")
    with pytest.raises(PlanError, match="not JSON"):
        load_plan(tmp_path / "bad.plan")


# ---------------------------------------------------------------- tlog

def _heartbeat_bytes(seq_start=0, n=3) -> bytes:
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return b"".join(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav) for _ in range(n))


def test_split_packets_keeps_partial_packets_for_later():
    data = _heartbeat_bytes(n=3)
    packets, rest = split_packets(b"\x00junk" + data[:-5])
    assert len(packets) == 2 and len(rest) == len(data) // 3 - 5
    packets2, rest2 = split_packets(rest + data[-5:])
    assert len(packets2) == 1 and rest2 == b""


def test_tlog_writer_output_reads_in_pymavlink(tmp_path):
    w = TlogWriter(tmp_path / "x.tlog")
    data = _heartbeat_bytes(n=4)
    w.write(data[:30], "in", t_unix_s=1000.0)  # a packet split across two datagrams
    w.write(data[30:], "in", t_unix_s=1000.5)
    w.write(_heartbeat_bytes(n=1), "out", t_unix_s=1001.0)
    w.close()
    raw = (tmp_path / "x.tlog").read_bytes()
    size = len(data) // 4
    assert struct.unpack(">Q", raw[:8])[0] == 1_000_000_000
    assert struct.unpack(">Q", raw[8 + size:16 + size])[0] == 1_000_500_000  # the split one: when complete
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tmp_path / "x.tlog"))
    msgs = []
    while (msg := m.recv_match()) is not None:
        msgs.append(msg)
    assert [x.get_type() for x in msgs] == ["HEARTBEAT"] * 5
    assert w.packets == 5


def test_read_tlog_errors_are_clear(tmp_path):
    with pytest.raises(TlogError, match="no such tlog"):
        read_tlog(tmp_path / "missing.tlog")
    (tmp_path / "empty.tlog").write_bytes(b"")
    with pytest.raises(TlogError, match="no MAVLink"):
        read_tlog(tmp_path / "empty.tlog")
    (tmp_path / "noise.bin").write_bytes(np.random.default_rng(1).integers(0, 256, 100_000, np.uint8).tobytes())
    with pytest.raises(TlogError, match="no (MAVLink|vehicle heartbeat)"):
        read_tlog(tmp_path / "noise.bin")  # any extension is read as a tlog, noise is refused


@pytest.fixture(scope="module")
def real_timeline():
    from drivers.datasets import flight_tlog

    return read_tlog(flight_tlog())


def test_real_arducopter_flight_tlog_timeline(real_timeline):
    tl = real_timeline
    assert tl.autopilot == "ArduPilot" and tl.vehicle_sysid == 1
    assert 2400 < tl.duration_s < 2500  # ~40 min
    assert len(tl.arm_cycles) == 11 and all(c.t_disarm_s is not None for c in tl.arm_cycles)
    assert {"STABILIZE", "LOITER", "AUTO", "RTL"} <= set(tl.mode_totals())
    ext = tl.extent()
    assert -35.21 < ext["lat_min"] < ext["lat_max"] < -35.20 and 149.04 < ext["lon_min"] < 149.05
    assert 50 < ext["north_south_m"] < 150 and 10 < ext["rel_alt_max_m"] < 30
    # in the air only while armed
    armed = [(c.t_arm_s, c.t_disarm_s) for c in tl.arm_cycles]
    high = tl.t_s[tl.rel_alt_m > 5.0]
    assert all(any(a - 1 <= t <= d + 10 for a, d in armed) for t in high)


def test_gcs_tlog_command_on_the_real_log(real_timeline, capsys):
    from gcs.cli import main

    assert main(["tlog", str(real_timeline.path)]) == 0
    out = capsys.readouterr().out
    assert "arm cycles 11" in out and "ArduPilot" in out and "STABILIZE" in out and "m N-S" in out
    assert main(["tlog", "/nonexistent.tlog"]) == 1
    assert "no such tlog" in capsys.readouterr().out


# ---------------------------------------------------------------- the sim without a network

def test_geo_round_trip():
    g = enu_to_geo(DEFAULT_HOME, 120.0, -45.0, 10.0)
    e, n = geo_to_enu(DEFAULT_HOME, g.latitude_deg, g.longitude_deg)
    assert e == pytest.approx(120.0, abs=1e-6) and n == pytest.approx(-45.0, abs=1e-6)
    assert g.absolute_altitude_m == pytest.approx(DEFAULT_HOME.absolute_altitude_m + 10.0)


@pytest.fixture
def sim():
    s = SimVehicle("udpin://127.0.0.1:0")  # not started: stepped by hand
    yield s
    s.stop()


def test_gimbal_slews_at_its_rate_limit(sim):
    sim._gimbal_setpoint(-90.0, 0.0, 0)
    sim._gimbal_step(0.5)
    assert sim.g_pitch == pytest.approx(-30.0)  # 60 deg/s
    for _ in range(20):
        sim._gimbal_step(0.1)
    assert sim.g_pitch == pytest.approx(-90.0)
    sim._gimbal_setpoint(30.0 + 50, 0.0, 0)  # beyond the mechanical limit
    for _ in range(40):
        sim._gimbal_step(0.1)
    assert sim.g_pitch == pytest.approx(30.0)


def test_roi_angles_come_from_the_vehicle_pose(sim):
    sim.e, sim.n, sim.u, sim.yaw = 0.0, 0.0, 20.0, 90.0  # 20 m up, facing east
    sim.roi = (20.0, 0.0, 0.0)  # a ground point 20 m east
    for _ in range(50):
        sim._gimbal_step(0.1)
    assert sim.g_pitch == pytest.approx(-45.0, abs=0.1) and sim.g_yaw == pytest.approx(0.0, abs=0.1)
    sim.yaw = 0.0  # the vehicle turns north: the gimbal must look right
    for _ in range(50):
        sim._gimbal_step(0.1)
    assert sim.g_yaw == pytest.approx(90.0, abs=0.1)
    pose = sim.true_pose()
    assert pose.camera_yaw_deg == pytest.approx(90.0, abs=0.1) and pose.up_m == 20.0
    cam = pose.camera_pose()
    assert (cam.east_m, cam.north_m, cam.up_m) == (0.0, 0.0, 20.0)
    assert cam.yaw_deg == pytest.approx(90.0, abs=0.1) and cam.pitch_deg == pytest.approx(-45.0, abs=0.1)
    assert cam.origin == DEFAULT_HOME


def test_kinematic_takeoff_and_battery_drain(sim):
    sim.armed, sim.armed_at = True, 0.0
    sim.target = (0.0, 0.0, 10.0)
    sim._set_mode(4, 2)  # AUTO.TAKEOFF
    for _ in range(200):
        sim._step(0.05)
    assert sim.u == pytest.approx(10.0, abs=0.5) and sim.flight_mode == "HOLD" and not sim.landed
    assert sim.battery_remaining_pct() < 100.0


def test_sim_refuses_bad_urls_and_params():
    with pytest.raises(ValueError, match="udpin"):
        SimVehicle("tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match="unknown sim parameters"):
        SimVehicle("udpin://127.0.0.1:0", params={"NOPE": 1})


@pytest.mark.parametrize("text, kind, value, at", [
    ("deny=takeoff", "deny", "takeoff", 0.0), ("drop-acks=all", "drop-acks", "all", 0.0),
    ("silence=5@20", "silence", "5", 20.0), ("gps-loss@30", "gps-loss", "", 30.0),
    ("heartbeat-stop=4@2", "heartbeat-stop", "4", 2.0),
    ("low-battery=12@40", "low-battery", "12", 40.0), ("deny=arm,22", "deny", "arm,22", 0.0),
])
def test_fault_specs_parse(text, kind, value, at):
    f = parse_fault(text)
    assert (f.kind, f.value, f.at_s) == (kind, value, at)


@pytest.mark.parametrize("text, match", [
    ("explode", "unknown fault"), ("deny", "needs a command"), ("deny=fly", "unknown command 'fly'"),
    ("silence=long", "needs a number"), ("gps-loss@soon", "seconds after start"),
])
def test_bad_fault_specs_say_why(text, match):
    with pytest.raises(ValueError, match=match):
        parse_fault(text)


def test_command_names():
    assert command_id("takeoff") == 22 and command_id("400") == 400
    with pytest.raises(ValueError, match="known: arm"):
        command_id("jump")


# ---------------------------------------------------------------- URLs, plugins, status line

@pytest.mark.parametrize("url, want", [
    ("udpin://0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)), ("udpout://127.0.0.1:14550", ("udpout", "127.0.0.1", 14550)),
    ("tcpout://10.0.0.2:5760", ("tcpout", "10.0.0.2", 5760)), ("serial:///dev/ttyUSB0:57600", ("serial", "/dev/ttyUSB0", 57600)),
])
def test_connection_urls(url, want):
    assert parse_url(url) == want


@pytest.mark.parametrize("url", ["udp://:14540", "udpin://0.0.0.0", "serial:///dev/ttyUSB0", "14540"])
def test_bad_connection_urls(url):
    with pytest.raises(TransportError):
        parse_url(url)


def test_mavlink_plugin_is_installed_by_entry_point():
    assert "mavlink" in vehicle_plugins()
    from drivers.mavsdk_vehicle import MavsdkVehicle

    assert load_vehicle_plugin("mavlink") is MavsdkVehicle
    link = open_vehicle("mavlink", "udpin://127.0.0.1:0")
    assert isinstance(link, MavsdkVehicle) and not link.connected


def test_unknown_or_broken_plugins_fail_clearly():
    with pytest.raises(PluginError, match="no vehicle plugin 'dji'.*installed: .*mavlink"):
        load_vehicle_plugin("dji")
    with pytest.raises(PluginError, match="failed to load"):
        load_vehicle_plugin("no_such_module:Thing")
    with pytest.raises(PluginError, match="lacks"):
        open_vehicle("builtins:str", "udpin://127.0.0.1:0")
    with pytest.raises(PluginError, match="could not open 'udp://x'"):
        open_vehicle("mavlink", "udp://x")


def test_status_line_says_what_a_pilot_needs():
    s = VehicleState(connected=False, link_lost_s=2.5, armed=True, flight_mode="MISSION", relative_altitude_m=12.3,
                     battery_remaining_pct=55.0, gps_fix="FIX_3D", gps_satellites=12, mission_current=2,
                     mission_total=7)
    line = status_line(s, 10.0)
    assert "LINK LOST  2.5s" in line and "ARMED" in line and "MISSION" in line and "12.3 m" in line
    assert "55%" in line and "wp 2/7" in line
    assert "CONNECTING" in status_line(VehicleState(), 0.0)
