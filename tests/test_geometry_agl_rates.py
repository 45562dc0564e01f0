"""Over MAVSDK with the simulated vehicle: the driver asks for the rates the camera pose needs and the
vehicle honours them (or refuses, and the station says so); a downward rangefinder over a field below
home sets the ground plane while it reads, home's plane when it does not; terrain and bad readings."""
from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from _vehicle_harness import Pair, wait_until
from drivers.message_rates import RateRequests
from drivers.sim.vehicle import SimVehicle
from drivers.vehicle_pose import TelemetryGeometry
from test_geometry_link import SIM, fresh_geometry, take_off

ATT_Q = 31


@pytest.fixture(scope="module")
def pair():
    p = Pair(sim_params=SIM)
    yield p
    p.close()


@pytest.fixture
def v(pair):
    pair.reset()
    pair.sim.rangefinder_max_m, pair.sim.field_below_home_m = None, 0.0
    return pair


def _attitude_spacing_s(v, n: int = 40) -> float:
    """Median spacing of ATTITUDE_QUATERNION's own time stamps (the autopilot's clock), as received."""
    seen = []
    orig = v.link.camera_geometry.on_message

    def tap(msg, t):
        if msg.get_type() == "ATTITUDE_QUATERNION":
            seen.append(msg.time_boot_ms / 1000.0)
        orig(msg, t)

    v.link.camera_geometry.on_message = tap
    try:
        wait_until(lambda: len(seen) >= n, f"{n} ATTITUDE_QUATERNION")
    finally:
        v.link.camera_geometry.on_message = orig
    return float(np.median(np.diff(seen)))


def test_the_driver_sets_the_rates_and_the_vehicle_honours_them(v):
    answers = wait_until(lambda: len(v.link.rate_requests.answers) == 3 and v.link.rate_requests.answers,
                         "answers to the three SET_MESSAGE_INTERVAL")
    assert answers == {"ATTITUDE_QUATERNION": "accepted", "GLOBAL_POSITION_INT": "accepted",
                       "GIMBAL_DEVICE_ATTITUDE_STATUS": "accepted"}
    assert v.sim.intervals.requested_s == {31: pytest.approx(0.02), 33: pytest.approx(0.1), 285: pytest.approx(0.1)}
    assert _attitude_spacing_s(v) == pytest.approx(0.02, abs=0.005)
    # another rate asked of the same vehicle is honoured too: a tenth of it
    slow = RateRequests(v.link._send_bytes, wanted={ATT_Q: ("ATTITUDE_QUATERNION", 5.0)})
    v.link.rate_requests, fast = slow, v.link.rate_requests
    try:
        assert v.run(slow.request((1, 1))) == {"ATTITUDE_QUATERNION": "accepted"}
        time.sleep(0.3)  # the faster stream's last samples are past
        assert _attitude_spacing_s(v, 8) == pytest.approx(0.2, abs=0.03)
        # and the pose still comes between two attitude samples 0.2 s apart (within the interpolation's
        # reach), asked at a time the samples hold rather than at the clock, which a loaded machine delays
        att = v.link.camera_geometry.geometry.attitude
        with v.link.camera_geometry._lock:
            t_mid = 0.5 * (att._t[-2] + att._t[-1])
            gap_s = att._t[-1] - att._t[-2]
        assert gap_s == pytest.approx(0.2, abs=0.05)
        pose, why = v.link.camera_geometry.locate(t_mid)
        assert pose is not None, why
    finally:
        v.run(fast.request((1, 1)))
        v.link.rate_requests = fast
    assert v.sim.intervals.period_s(ATT_Q) == pytest.approx(0.02)


def test_a_vehicle_that_refuses_is_reported_and_the_pose_still_comes(caplog):
    p = Pair(sim_params=SIM)
    try:
        p.sim.faults.deny.add(511)
        with caplog.at_level(logging.WARNING, logger="drivers.message_rates"):
            answers = p.run(p.link.rate_requests.request((1, 1), timeout_s=0.5))
        assert set(answers.values()) == {"denied"}
        assert "did not set ATTITUDE_QUATERNION to 50 Hz (denied)" in caplog.text
        fresh_geometry(p)
        wait_until(lambda: p.link.camera_geometry.locate(time.monotonic() - 0.2)[0] is not None,
                   "a camera pose at the vehicle's own rates")
    finally:
        p.close()


def test_sim_refuses_a_bad_interval_and_leaves_streams_it_lacks_alone():
    sim = SimVehicle("udpin://127.0.0.1:0")
    try:
        assert sim.intervals.set(0, 1e5) and 0 not in sim.intervals.requested_s  # HEARTBEAT: not set here
        assert not sim.intervals.set(ATT_Q, -5)
        assert not sim.intervals.set(float("nan"), 1e5)
        assert sim.intervals.set(ATT_Q, -1) and sim.intervals.period_s(ATT_Q) is None  # stopped
        assert sim.intervals.set(ATT_Q, 0) and sim.intervals.period_s(ATT_Q) == pytest.approx(0.02)  # default
    finally:
        sim._sock.close()


def test_rangefinder_sets_the_ground_plane_over_a_field_below_home(v):
    v.sim.rangefinder_max_m, v.sim.field_below_home_m = 12.0, 3.0  # took off from a 3 m roof
    geo = fresh_geometry(v)
    take_off(v, 6.0)
    v.run(v.link.set_gimbal(-45.0, 0.0))
    time.sleep(0.5)
    pose = wait_until(lambda: geo.locate(time.monotonic() - 0.2)[0], "a pose", show=lambda: geo.locate(time.monotonic() - 0.2))
    assert geo.geometry.ground_source == "rangefinder"
    assert pose.ground_up_m == pytest.approx(-3.0, abs=0.05)
    # a person on the field, seen through the pose: where the truth puts them, not 3/tan(45) m nearer
    from fusion.ground import ground_to_pixel, pixel_to_ground
    truth = v.sim.true_pose().camera_pose()
    person = np.array([[truth.east_m, truth.north_m + 9.0]])  # 9 m ahead: the camera's axis at -45 from 9 m up
    uv = ground_to_pixel(pose, person)
    assert np.linalg.norm(pixel_to_ground(pose, uv) - person) < 0.01
    import dataclasses
    home_plane = dataclasses.replace(pose, ground_up_m=0.0)
    assert np.linalg.norm(pixel_to_ground(home_plane, uv) - person) > 2.0  # what the home plane would say
    # out of the rangefinder's reach (it now reads 5 m at most): back to home's plane, said so
    v.sim.rangefinder_max_m = 5.0
    time.sleep(0.8)
    pose = wait_until(lambda: geo.locate(time.monotonic() - 0.2)[0], "a pose", show=lambda: geo.locate(time.monotonic() - 0.2))
    assert pose.ground_up_m == 0.0 and geo.geometry.ground_source == "home"
    assert geo.counts.get("range_out", 0) > 0


def _msg(name: str, *fields, sysid=1, comp=1):
    import os
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=comp)
    parser = mavlink.MAVLink(None)
    return parser.parse_buffer(getattr(mav, f"{name}_encode")(*fields).pack(mav))[0]


def _hovering_geometry(alt_m: float = 20.0) -> TelemetryGeometry:
    from fusion.types import CameraIntrinsics

    geo = TelemetryGeometry(intrinsics=CameraIntrinsics.from_hfov(1280, 720, 70.0))
    geo.on_message(_msg("home_position", 473977420, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0), 0.0)
    for i in range(50):
        t = i * 0.1
        geo.on_message(_msg("global_position_int", i * 100, 473977420, 85455940, 508000, int(alt_m * 1000),
                            0, 0, 0, 0), 1.0 + t)
        geo.on_message(_msg("attitude_quaternion", i * 100, 1.0, 0.0, 0.0, 0.0, 0, 0, 0), 1.0 + t)
        geo.on_message(_msg("gimbal_device_attitude_status", 0, 0, i * 100, 32, [0.924, 0, -0.383, 0],
                            0, 0, 0, 0, 0, float("nan"), 0, comp=154), 1.0 + t)
    return geo


def test_terrain_report_sets_the_ground_and_a_rangefinder_wins_over_it(caplog):
    geo = _hovering_geometry(20.0)
    geo.on_message(_msg("terrain_report", 473977420, 85455940, 30, 480.0, 24.0, 0, 9), 3.8)
    pose = geo.locate(3.85)[0]
    assert pose.ground_up_m == pytest.approx(-4.0) and geo.geometry.ground_source == "terrain"
    geo.on_message(_msg("distance_sensor", 2850, 20, 4000, 2150, 0, 0, 25, 255), 3.85)
    assert geo.locate(3.85)[0].ground_up_m == pytest.approx(-1.5, abs=0.01)
    assert geo.geometry.ground_source == "rangefinder"
    # more than half a second after both: home's plane, not an old height passed off as current
    pose = geo.locate(4.5)[0]
    assert pose is not None and pose.ground_up_m == 0.0 and geo.geometry.ground_source == "home"
    # bad readings give no height and no crash: out of its range, flagged invalid, sideways, limits absurd
    geo = _hovering_geometry(20.0)
    with caplog.at_level(logging.WARNING, logger="drivers.vehicle_pose"):
        geo.on_message(_msg("distance_sensor", 2850, 20, 4000, 4001, 0, 0, 25, 255), 3.85)
        geo.on_message(_msg("distance_sensor", 2850, 20, 4000, 2100, 0, 0, 25, 255, 0, 0, [0] * 4, 1), 3.85)
        geo.on_message(_msg("distance_sensor", 2850, 20, 4000, 300, 0, 0, 0, 255), 3.85)
        geo.on_message(_msg("distance_sensor", 2850, 500, 100, 300, 0, 0, 25, 255), 3.85)
        geo.on_message(_msg("terrain_report", 473977420, 85455940, 30, 480.0, float("nan"), 0, 9), 3.85)
    pose = geo.locate(3.85)[0]
    assert pose is not None and pose.ground_up_m == 0.0 and geo.geometry.ground_source == "home"
    assert geo.counts == {**geo.counts, "range_out": 2, "range_not_down": 1}
    assert geo.refused == {"DISTANCE_SENSOR": 1, "TERRAIN_REPORT": 1}
    assert "range limits 500..100 cm" in caplog.text and "height above terrain nan" in caplog.text


def test_zoom_from_camera_settings_scales_the_focal_length(caplog):
    import math

    geo = TelemetryGeometry(zoom_ratio=10.0)
    info = _msg("camera_information", 0, [0] * 32, [0] * 32, 1, 4.406, 6.17, 3.47, 1280, 720, 0, 0, 0, b"", 154,
                comp=100)
    geo.on_message(info, 0.0)
    wide = geo.geometry.intrinsics.fx_px
    geo.on_message(_msg("camera_settings", 0, 0, 50.0, float("nan"), comp=100), 0.1)
    assert geo.geometry.intrinsics.fx_px == pytest.approx(wide * 5.5)  # half way from 1x to 10x
    geo.on_message(_msg("camera_settings", 0, 0, float("nan"), float("nan"), comp=100), 0.2)
    assert geo.geometry.intrinsics.fx_px == pytest.approx(wide * 5.5)  # "not known": the last word holds
    with caplog.at_level(logging.WARNING, logger="drivers.vehicle_pose"):
        geo.on_message(_msg("camera_settings", 0, 0, 250.0, float("nan"), comp=100), 0.3)
    assert geo.refused == {"CAMERA_SETTINGS": 1} and "zoom level 250.0% out of range" in caplog.text
    # a camera that says its field of view: that wins over the zoom's guess
    geo.on_message(_msg("camera_fov_status", 0, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 20.0, 11.4, comp=100), 0.4)
    fov_fx = 640 / math.tan(math.radians(10.0))
    geo.on_message(_msg("camera_settings", 0, 0, 0.0, float("nan"), comp=100), 0.5)
    assert geo.geometry.intrinsics.fx_px == pytest.approx(fov_fx)
    # without a zoom ratio (the default) the zoom level is no focal length
    plain = TelemetryGeometry()
    plain.on_message(info, 0.0)
    plain.on_message(_msg("camera_settings", 0, 0, 50.0, float("nan"), comp=100), 0.1)
    assert plain.geometry.intrinsics.fx_px == pytest.approx(wide)
    with pytest.raises(ValueError, match="zoom_ratio must be between 1 and 200"):
        TelemetryGeometry(zoom_ratio=0.5)
