"""The camera pose from telemetry samples (fusion/camera_pose.py): quaternion maths, buffers, composition."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion.camera_pose import (AttitudeSample, CameraGeometry, GeometrySettings, GimbalSample, PositionSample,
                                euler_from_quat, intrinsics_from_sensor, quat_from_euler, quat_multiply,
                                quat_normalized, quat_to_matrix, scaled_intrinsics, slerp)
from fusion.ground import camera_rotation, ground_to_pixel, pixel_to_ground
from fusion.types import CameraIntrinsics, CameraPose

K = CameraIntrinsics.from_hfov(1280, 720, 70.0)
R = math.radians
angle = st.floats(-179.0, 179.0)


def _enu_camera_axes(q) -> np.ndarray:
    """camera_rotation's layout (columns right, down, forward in ENU) from a camera-to-NED quaternion."""
    m = quat_to_matrix(q)  # columns: forward, right, down in NED
    ned_to_enu = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], float)
    return ned_to_enu @ m[:, [1, 2, 0]]


@settings(max_examples=200, deadline=None)
@given(angle, st.floats(-90.0, 90.0), angle)
def test_euler_angles_rebuild_the_rotation_the_ground_projection_uses(roll, pitch, yaw):
    q = quat_from_euler(R(roll), R(pitch), R(yaw))
    y, p, r = euler_from_quat(q)
    pose = CameraPose(0.0, 0, 0, 30, y, p, r, K)
    np.testing.assert_allclose(camera_rotation(pose), _enu_camera_axes(q), atol=1e-6)


def test_nadir_camera_keeps_its_heading():
    y, p, r = euler_from_quat(quat_from_euler(0.0, R(-90.0), R(30.0)))
    assert p == pytest.approx(-90.0)
    assert (y, r) == (pytest.approx(30.0), 0.0)


@settings(max_examples=100, deadline=None)
@given(angle, angle, st.floats(0.0, 1.0))
def test_slerp_of_yaws_is_the_yaw_in_between_the_short_way(y0, dy, f):
    dy = max(-170.0, min(170.0, dy))
    q = slerp(quat_from_euler(0, 0, R(y0)), quat_from_euler(0, 0, R(y0 + dy)), f)
    want = (y0 + f * dy) % 360.0
    got = euler_from_quat(q)[0]
    assert min(abs(got - want), 360 - abs(got - want)) < 1e-6


def test_not_a_rotation_is_refused():
    assert quat_normalized((0, 0, 0, 0)) is None
    assert quat_normalized((float("nan"), 0, 0, 1)) is None
    assert quat_normalized((2.0, 0, 0, 0)) is None
    assert quat_normalized("abcd") is None
    assert quat_normalized((1.0, 0, 0, 0.001)) is not None


def test_intrinsics_from_camera_information():
    k = intrinsics_from_sensor(4.5, 6.17, 4.55, 1280, 720)
    assert k.fx_px == pytest.approx(4.5 / 6.17 * 1280)
    assert (k.cx_px, k.cy_px) == (640, 360)
    assert intrinsics_from_sensor(0.0, 0.0, 0.0, 1280, 720) is None  # a camera that does not say
    assert intrinsics_from_sensor(float("nan"), 6.17, 4.55, 1280, 720) is None
    half = scaled_intrinsics(k, 640, 360)
    assert (half.fx_px, half.cx_px, half.cy_px) == (pytest.approx(k.fx_px / 2), 320, 180)


def _geometry(**kw) -> CameraGeometry:
    g = CameraGeometry(GeometrySettings(**kw))
    g.intrinsics = K
    return g


def _fill(g: CameraGeometry, t0: float, t1: float, *, rate_hz: float, yaw_rate_deg_s: float = 0.0,
          gimbal_pitch: float = -45.0, earth_frame: bool = False, gimbal: bool = True) -> None:
    for t in np.arange(t0, t1, 1.0 / rate_hz):
        g.add_position(PositionSample(t, 2.0 * t, 0.0, 30.0))
        g.add_attitude(AttitudeSample(t, quat_from_euler(R(3.0), R(-5.0), R(yaw_rate_deg_s * t))))
        if gimbal:
            yaw = R(yaw_rate_deg_s * t) if earth_frame else 0.0
            g.add_gimbal(GimbalSample(t, quat_from_euler(0.0, R(gimbal_pitch), yaw), earth_frame))


def test_pose_between_samples_is_interpolated():
    g = _geometry()
    _fill(g, 0.0, 2.0, rate_hz=10, yaw_rate_deg_s=20.0)
    pose, why = g.locate(1.05)
    assert why == ""
    assert pose.east_m == pytest.approx(2.1)
    assert pose.yaw_deg == pytest.approx(21.0, abs=1e-6)  # vehicle heading + gimbal yaw 0
    assert pose.pitch_deg == pytest.approx(-45.0, abs=1e-6)  # the gimbal holds pitch in the earth frame
    assert pose.roll_deg == pytest.approx(0.0, abs=1e-6)  # and roll: the vehicle's 3 deg do not reach it


def test_gimbal_frames_give_the_same_camera():
    vehicle_frame, earth_frame = _geometry(), _geometry()
    _fill(vehicle_frame, 0.0, 2.0, rate_hz=10, yaw_rate_deg_s=20.0)
    _fill(earth_frame, 0.0, 2.0, rate_hz=10, yaw_rate_deg_s=20.0, earth_frame=True)
    a, b = vehicle_frame.pose_at(1.0), earth_frame.pose_at(1.0)
    assert (a.yaw_deg, a.pitch_deg) == (pytest.approx(b.yaw_deg), pytest.approx(b.pitch_deg))


def test_no_gimbal_needs_a_mount_and_then_follows_the_body():
    g = _geometry()
    _fill(g, 0.0, 1.0, rate_hz=10, gimbal=False)
    pose, why = g.locate(0.5)
    assert pose is None and "no gimbal" in why
    fixed = _geometry(mount=(-90.0, 0.0))
    _fill(fixed, 0.0, 1.0, rate_hz=10, gimbal=False)
    pose = fixed.pose_at(0.5)
    # a nadir camera looks along the body's down axis, tilted with the body's roll and pitch
    body_down_ned = quat_to_matrix(quat_from_euler(R(3.0), R(-5.0), 0.0))[:, 2]
    want = np.array([body_down_ned[1], body_down_ned[0], -body_down_ned[2]])
    np.testing.assert_allclose(camera_rotation(pose)[:, 2], want, atol=1e-9)


def test_stale_or_gappy_telemetry_gives_no_pose():
    g = _geometry()
    _fill(g, 0.0, 1.0, rate_hz=10)
    assert g.pose_at(0.95 + 0.2) is not None  # within the hold
    pose, why = g.locate(3.0)
    assert pose is None and "stale" in why
    g.attitude.clear()
    _fill(g, 0.0, 0.3, rate_hz=10)
    _fill(g, 1.5, 2.0, rate_hz=10)
    pose, why = g.locate(1.0)
    assert pose is None and "gap" in why
    pose, why = _geometry().locate(1.0)
    assert pose is None and "position" in why


def test_projection_with_the_derived_pose_finds_the_person():
    g = _geometry(mount_up_m=0.2)
    _fill(g, 0.0, 2.0, rate_hz=10, yaw_rate_deg_s=20.0)
    true = CameraPose(1.0, 2.0, 0.0, 30.2, 20.0, -45.0, 0.0, K)
    person = np.array([[12.0, 28.0]])
    uv = ground_to_pixel(true, person)
    np.testing.assert_allclose(pixel_to_ground(g.pose_at(1.0), uv), person, atol=1e-6)


def test_out_of_order_and_repeated_samples():
    g = _geometry()
    for t in (0.2, 0.0, 0.1, 0.1):
        g.add_position(PositionSample(t, t, 0, 10))
        g.add_attitude(AttitudeSample(t, quat_from_euler(0, 0, 0)))
        g.add_gimbal(GimbalSample(t, quat_from_euler(0, R(-90), 0), False))
    assert len(g.position) == 3
    assert g.pose_at(0.15).east_m == pytest.approx(0.15)


def test_composition_order():
    yaw90 = quat_from_euler(0, 0, R(90))
    down = quat_from_euler(0, R(-90), 0)
    forward = quat_to_matrix(quat_multiply(yaw90, down))[:, 0]
    np.testing.assert_allclose(forward, [0, 0, 1], atol=1e-9)  # NED: straight down


def test_telemetry_of_another_system_on_the_link_is_kept_out():
    from pymavlink.dialects.v20 import common as mavlink

    from drivers.vehicle_pose import TelemetryGeometry

    geo = TelemetryGeometry(intrinsics=K)
    parser = mavlink.MAVLink(None)
    ours, theirs = mavlink.MAVLink(None, srcSystem=1, srcComponent=1), mavlink.MAVLink(None, srcSystem=2, srcComponent=1)

    def feed(mav, msg, t):
        for m in parser.parse_buffer(msg.pack(mav)) or []:
            geo.on_message(m, t)

    feed(ours, mavlink.MAVLink_home_position_message(473977420, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0), 0.0)
    for i in range(5):
        t = i * 0.1
        feed(ours, mavlink.MAVLink_global_position_int_message(int(t * 1000), 473977420, 85455940, 518000, 30000,
                                                               0, 0, 0, 0), t)
        feed(theirs, mavlink.MAVLink_global_position_int_message(int(t * 1000), 473987420, 85455940, 518000, 90000,
                                                                 0, 0, 0, 0), t + 0.01)
        feed(ours, mavlink.MAVLink_attitude_quaternion_message(int(t * 1000), 1, 0, 0, 0, 0, 0, 0), t)
        feed(ours, mavlink.MAVLink_gimbal_device_attitude_status_message(
            0, 0, int(t * 1000), 32, list(quat_from_euler(0, R(-90), 0)), 0, 0, 0, 0, 0, 0, 0), t)
    pose = geo.pose_at(0.25)
    assert pose.up_m == pytest.approx(30.0) and abs(pose.north_m) < 0.01
    assert geo.counts["other_system"] == 5
