"""The MAVSDK driver flying the simulated PX4 vehicle over real MAVLink/UDP: each action, the mission,
the gimbal, the camera, parameters and every fault-injection case. One sim+MAVSDK pair per module."""
from __future__ import annotations

import math

import pytest

from _vehicle_harness import local, take_off, wait_until
from drivers.sim.vehicle import enu_to_geo
from drivers.tlog import read_tlog
from drivers.vehicle import (DO_GIMBAL_MANAGER_PITCHYAW, FRAME_MISSION, NAV_LAND, NAV_TAKEOFF, NAV_WAYPOINT,
                             CommandDenied, CommandTimeout, MissionItem, MissionPlan, NotConnected,
                             VehicleError)

NAN = float("nan")


@pytest.fixture
def v(vehicle):  # conftest's: the module's pair, reset
    return vehicle


def test_telemetry_fills_the_vehicle_state(v):
    s = v.state
    assert s.connected and not s.armed and s.landed_state == "on_ground" and not s.in_air
    assert s.flight_mode == "HOLD"
    assert s.gps_fix == "FIX_3D" and s.gps_satellites > 5
    assert math.isclose(s.position.latitude_deg, v.sim.home.latitude_deg, abs_tol=1e-6)
    assert math.isclose(s.home.absolute_altitude_m, v.sim.home.absolute_altitude_m, abs_tol=0.1)
    assert 90 < s.battery_remaining_pct <= 100 and 14 < s.battery_voltage_v < 17
    assert s.link_lost_s == 0.0


def test_arm_takeoff_goto_point_gimbal_hold_land(v):
    take_off(v, 4.0)
    assert v.state.armed and v.state.in_air
    assert v.sim.params["MIS_TAKEOFF_ALT"][0] == pytest.approx(4.0)  # takeoff altitude went as a parameter
    target = enu_to_geo(v.sim.home, 0.0, 8.0, 4.0)
    v.run(v.link.goto(target.latitude_deg, target.longitude_deg, target.absolute_altitude_m))
    wait_until(lambda: abs(local(v)[1] - 8.0) < 1.5 and v.state.ground_speed_m_s < 0.5, "arrival 8 m north")
    assert v.sim.true_pose().north_m == pytest.approx(8.0, abs=1.5)
    assert min(v.state.heading_deg % 360, 360 - v.state.heading_deg % 360) < 5  # flew (and faces) north
    # Gimbal v2: take control, angles, then a region of interest the manager aims at from its own pose
    v.run(v.link.gimbal_take_control())
    wait_until(lambda: v.sim.g_primary[0] != 0, "the station as the gimbal's primary controller",
               show=lambda: v.sim.g_primary)
    v.run(v.link.set_gimbal(-45.0, 20.0))
    wait_until(lambda: abs(v.state.gimbal_pitch_deg + 45) < 0.5 and abs(v.state.gimbal_yaw_deg - 20) < 0.5,
               "gimbal at -45/20 in GIMBAL_DEVICE_ATTITUDE_STATUS", show=lambda: (v.state, v.sim.true_pose()))
    pose = v.sim.true_pose()
    roi_e, roi_n = pose.east_m + pose.up_m, pose.north_m  # on the ground, as far east as the drone is high
    roi = enu_to_geo(v.sim.home, roi_e, roi_n, 0.0)
    v.run(v.link.point_gimbal_at(roi.latitude_deg, roi.longitude_deg, roi.absolute_altitude_m))

    def on_roi():
        p = v.sim.true_pose()  # the manager aims from the vehicle's own, current pose
        want_pitch = math.degrees(math.atan2(-p.up_m, math.hypot(roi_e - p.east_m, roi_n - p.north_m)))
        want_yaw = (math.degrees(math.atan2(roi_e - p.east_m, roi_n - p.north_m)) - p.yaw_deg + 180) % 360 - 180
        ok = abs(v.state.gimbal_pitch_deg - want_pitch) < 1 and abs(v.state.gimbal_yaw_deg - want_yaw) < 1
        return (want_pitch, want_yaw) if ok else None

    want_pitch, want_yaw = wait_until(on_roi, "gimbal on the ROI", show=lambda: (v.state, v.sim.true_pose()))
    assert want_pitch == pytest.approx(-45, abs=3) and want_yaw == pytest.approx(90, abs=5)
    v.run(v.link.hold())
    assert v.state.flight_mode == "HOLD"
    v.run(v.link.land())
    wait_until(lambda: v.state.flight_mode == "LAND", "LAND mode")
    wait_until(lambda: v.state.landed_state == "on_ground" and not v.state.armed, "landed and auto-disarmed")
    assert local(v)[1] == pytest.approx(8.0, abs=1.5)  # landed where it was


def test_disarm_in_flight_is_refused_and_rtl_comes_home(v):
    v.run(v.link.set_param("RTL_RETURN_ALT", 4.0))
    assert v.run(v.link.get_param("RTL_RETURN_ALT")) == pytest.approx(4.0)
    take_off(v, 3.0)
    with pytest.raises(CommandDenied, match="disarm"):
        v.run(v.link.disarm())
    assert v.state.armed
    target = enu_to_geo(v.sim.home, 8.0, 0.0, 3.0)
    v.run(v.link.goto(target.latitude_deg, target.longitude_deg, target.absolute_altitude_m))
    wait_until(lambda: local(v)[0] > 6.5, "flying east")
    v.run(v.link.return_to_launch())
    wait_until(lambda: v.state.flight_mode == "RTL", "RTL mode")
    wait_until(lambda: v.state.landed_state == "on_ground" and not v.state.armed, "landed at home", 30)
    e, n = local(v)
    assert math.hypot(e, n) < 1.5


def test_bad_arguments_fail_before_reaching_the_vehicle(v):
    with pytest.raises(VehicleError, match="altitude"):
        v.run(v.link.takeoff(-5.0))
    with pytest.raises(VehicleError, match="invalid position"):
        v.run(v.link.goto(123.0, 8.0, 500.0))
    with pytest.raises(VehicleError, match="pitch"):
        v.run(v.link.set_gimbal(-120.0))
    with pytest.raises(VehicleError, match="no items"):
        v.run(v.link.upload_mission(MissionPlan(items=())))


def short_plan(home) -> MissionPlan:
    wp = enu_to_geo(home, 0.0, 10.0, 0.0)
    return MissionPlan(items=(
        MissionItem(NAV_TAKEOFF, 3, (0.0, 0.0, 0.0, NAN), home.latitude_deg, home.longitude_deg, 4.0),
        MissionItem(DO_GIMBAL_MANAGER_PITCHYAW, FRAME_MISSION, (-30.0, 0.0, NAN, NAN), 0.0, 0.0, 0.0),
        MissionItem(NAV_WAYPOINT, 3, (0.0, 0.0, 0.0, NAN), wp.latitude_deg, wp.longitude_deg, 4.0),
        MissionItem(NAV_LAND, 3, (0.0, 0.0, 0.0, NAN), wp.latitude_deg, wp.longitude_deg, 0.0),
    ), home=home)


def test_mission_upload_download_pause_resume_complete(v):
    plan = short_plan(v.sim.home)
    v.run(v.link.upload_mission(plan))
    back = v.run(v.link.download_mission())
    assert [i.command for i in back.items] == [i.command for i in plan.items]
    for a, b in zip(back.items, plan.items):
        assert a.latitude_deg == pytest.approx(b.latitude_deg, abs=1e-7)
        assert a.altitude_m == pytest.approx(b.altitude_m)
    v.run(v.link.arm())
    v.run(v.link.start_mission())
    wait_until(lambda: v.state.flight_mode == "MISSION" and v.state.relative_altitude_m > 1.0, "mission climbing")
    wait_until(lambda: v.state.mission_current >= 2, "past the takeoff item")
    v.run(v.link.pause_mission())
    wait_until(lambda: v.state.flight_mode == "HOLD", "paused (HOLD)")
    assert not v.run(v.link.mission_progress()).finished
    v.run(v.link.start_mission())
    wait_until(lambda: v.run(v.link.mission_progress()).finished, "mission finished", 30)
    wait_until(lambda: v.state.landed_state == "on_ground", "landed at the last item")
    assert local(v)[1] == pytest.approx(10.0, abs=1.5)
    assert v.sim.received.get("MISSION_ITEM_INT", 0) >= len(plan.items)
    assert v.sim.mission_reached == len(plan.items) - 1
    assert v.state.gimbal_pitch_deg == pytest.approx(-30.0, abs=1.0)  # the DO item aimed the gimbal
    p = v.run(v.link.mission_progress())
    assert p.total == len(plan.items)


def test_mission_start_without_mission_is_refused(v):
    v.run(v.link.clear_mission())
    with pytest.raises(VehicleError):
        v.run(v.link.start_mission())


def test_camera_photo_video_and_stream_uri(v):
    assert v.run(v.link.video_stream_uri()) == v.sim.video_uri
    before = v.sim.image_index
    v.run(v.link.take_photo())
    assert v.sim.image_index == before + 1
    v.run(v.link.start_video())
    assert v.sim.recording_since is not None
    v.run(v.link.stop_video())
    assert v.sim.recording_since is None


# ---------------------------------------------------------------- faults

def test_denied_command_raises_a_clear_error(v):
    v.sim.deny("takeoff")
    v.run(v.link.arm())
    with pytest.raises(CommandDenied, match="takeoff: refused by the vehicle"):
        v.run(v.link.takeoff())
    assert v.state.landed_state == "on_ground"
    v.run(v.link.disarm())


def test_unacknowledged_command_times_out_within_its_bound(v):
    v.sim.drop_acks("arm")
    with pytest.raises(CommandTimeout, match="arm"):
        v.run(v.link.arm(), timeout_s=v.link.command_timeout_s + 2.0)
    v.sim.faults.drop_acks.clear()
    v.run(v.link.arm())  # the link is still usable
    v.run(v.link.disarm())


def test_arm_refused_without_gps_and_fix_reported(v):
    v.sim.lose_gps()
    wait_until(lambda: v.state.gps_fix in ("NO_FIX", "NO_GPS"), "GPS loss in telemetry")
    with pytest.raises(CommandDenied):
        v.run(v.link.arm())
    v.sim.lose_gps(False)
    wait_until(lambda: v.state.gps_fix == "FIX_3D", "GPS back")


def test_gps_loss_in_flight_lands(v):
    take_off(v, 3.0)
    v.sim.lose_gps()
    wait_until(lambda: v.state.flight_mode == "LAND", "failsafe LAND on GPS loss")
    wait_until(lambda: v.state.landed_state == "on_ground", "landed")


def test_low_battery_is_reported(v):
    v.sim.set_battery(12.0)
    wait_until(lambda: v.state.battery_remaining_pct < 13, "low battery in telemetry")
    v.sim.set_battery(5.0)
    with pytest.raises(CommandDenied):  # below the critical threshold the vehicle refuses to arm
        v.run(v.link.arm())


def test_link_loss_detected_reported_and_recovered(v):
    v.sim.silence(4.0)
    # Declared lost 2.5 s after the last heartbeat; the exact latency is measured by
    # `gcs bench vehicle-link` (timing belongs in benchmarks), here only that it comes before the
    # vehicle speaks again.
    wait_until(lambda: not v.link.connected, "link loss detected", timeout_s=3.9)
    assert v.state.link_lost_s > 1.0 and not v.state.connected
    with pytest.raises(NotConnected, match="link to the vehicle is down"):
        v.run(v.link.arm(), timeout_s=1.0)  # fails at once, does not wait for a timeout
    reconnects = v.link.reconnects
    wait_until(lambda: v.link.connected, "automatic reconnection", timeout_s=8.0)
    assert v.link.reconnects == reconnects + 1
    v.run(v.link.arm())  # MAVSDK talks to it again
    v.run(v.link.disarm())


def test_tlog_holds_both_directions(vehicle_pair):
    pair = vehicle_pair
    pair.link._tlog._f.flush()
    tl = read_tlog(pair.link.tlog_path)
    assert tl.autopilot == "PX4" and tl.messages > 100
    assert len(tl.arm_cycles) >= 3
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(pair.link.tlog_path))
    seen = set()
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        seen.add((msg.get_type(), msg.get_srcSystem()))
    assert ("COMMAND_LONG", 245) in seen or any(t == "COMMAND_LONG" for t, _ in seen)  # the station's commands
    assert ("HEARTBEAT", 1) in seen and ("COMMAND_ACK", 1) in seen  # the vehicle's side
    assert ("MISSION_ITEM_REACHED", 1) in seen
