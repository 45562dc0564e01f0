"""The camera pose the station derives from the simulated vehicle's MAVLink, over MAVSDK and UDP, against
the vehicle's true pose: at hover, in a turn, during a gimbal slew; without a gimbal; with stale and with
malformed telemetry (no pose rather than a wrong one)."""
from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np
import pytest

from _vehicle_harness import FAST, Pair, take_off, wait_until
from drivers.sim.vehicle import enu_to_geo
from drivers.vehicle_pose import TelemetryGeometry
from fusion.camera_pose import GeometrySettings
from fusion.ground import camera_rotation

SIM = {**FAST, "MPC_YAWRAUTO_MAX": 45.0}  # a brisk but real turn rate


class TruthLog:
    """The sim's true camera pose, sampled every 5 ms on the station's (the link's) clock."""

    def __init__(self, sim) -> None:
        self.sim, self.rows, self._stop = sim, [], threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.rows.append((time.monotonic(), self.sim.true_pose().camera_pose()))
            time.sleep(0.005)

    def stop(self) -> list:
        self._stop.set()
        self._t.join()
        return self.rows


@pytest.fixture(scope="module")
def pair():
    p = Pair(sim_params=SIM)
    yield p
    p.close()


@pytest.fixture
def v(pair):
    pair.reset()
    fresh_geometry(pair)
    wait_until(lambda: pair.link.camera_geometry.locate(time.monotonic() - 0.2)[0] is not None,
               "a camera pose from telemetry", show=lambda: pair.link.camera_geometry.locate(time.monotonic() - 0.2))
    return pair


def fresh_geometry(v, settings: GeometrySettings | None = None) -> TelemetryGeometry:
    """A new geometry on the link, with the intrinsics the camera reported at discovery."""
    k = v.link.camera_geometry.geometry.intrinsics
    g = v.link.camera_geometry = TelemetryGeometry(settings, intrinsics=k)
    wait_until(lambda: g.geometry.origin is not None, "HOME_POSITION")
    return g


def rotation_error_deg(a, b) -> float:
    r = camera_rotation(a).T @ camera_rotation(b)
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2))))


def compare(v, rows, *, fresh_only: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
    """Position and rotation errors of the derived pose at each logged instant that telemetry brackets.

    fresh_only: only where the truth has just changed. The sim moves in steps of its loop (20 ms, but
    more when the machine is loaded), so between steps the truth is a staircase that interpolated
    telemetry cuts through; just after a step the truth is what the telemetry sent."""
    pos, rot, missing = [], [], 0
    newest = time.monotonic() - 0.3
    last = None
    for t, true in rows:
        if t > newest:
            break
        changed = last is not None and (true.yaw_deg, true.pitch_deg, true.east_m) != last
        last = (true.yaw_deg, true.pitch_deg, true.east_m)
        if fresh_only and not changed:
            continue
        got = v.link.camera_geometry.pose_at(t)
        if got is None:
            missing += 1
            continue
        pos.append(math.dist((got.east_m, got.north_m, got.up_m), (true.east_m, true.north_m, true.up_m)))
        rot.append(rotation_error_deg(got, true))
    return np.array(pos), np.array(rot), missing


def test_intrinsics_come_from_camera_information(v):
    k = wait_until(lambda: v.link.camera_geometry.geometry.intrinsics, "CAMERA_INFORMATION")
    hfov = math.degrees(2 * math.atan(k.width_px / 2 / k.fx_px))
    assert hfov == pytest.approx(70.0, abs=0.1)  # the lens the simulated camera reports
    assert (k.width_px, k.height_px) == (1280, 720)


def test_pose_at_hover_and_in_a_turn_matches_the_truth(v):
    take_off(v, 8.0, within_m=0.3)
    v.run(v.link.set_gimbal(-45.0, 0.0))
    wait_until(lambda: abs(v.sim.true_pose().gimbal_pitch_deg + 45.0) < 0.1, "gimbal at -45")
    time.sleep(0.5)  # past the slew's last telemetry
    log = TruthLog(v.sim)
    time.sleep(1.5)
    hover = log.stop()
    pos, rot, missing = compare(v, hover)
    assert missing == 0 and len(pos) > 30
    assert np.max(pos) < 0.05 and np.max(rot) < 0.3
    here = enu_to_geo(v.sim.home, 0.0, 0.0, 8.0)
    log = TruthLog(v.sim)
    v.run(v.link.goto(here.latitude_deg, here.longitude_deg, here.absolute_altitude_m, 120.0))
    wait_until(lambda: abs(v.sim.true_pose().yaw_deg - 120.0) < 1.0, "the turn to 120 deg", timeout_s=10)
    time.sleep(0.4)
    turn = log.stop()
    yaws = [p.yaw_deg for _, p in turn]
    assert max(yaws) - min(yaws) > 100  # it did turn while we watched
    pos, rot, missing = compare(v, turn, fresh_only=True)
    assert missing == 0 and len(rot) > 20
    assert np.median(rot) < 0.5 and np.percentile(rot, 95) < 1.5
    assert np.max(pos) < 0.1


def test_pose_during_a_gimbal_slew_matches_the_truth(v):
    take_off(v, 6.0, within_m=0.3)
    log = TruthLog(v.sim)
    v.run(v.link.set_gimbal(-90.0, 40.0))
    wait_until(lambda: abs(v.sim.true_pose().gimbal_pitch_deg + 90.0) < 0.1, "the slew to the nadir")
    time.sleep(0.4)
    slew = log.stop()
    pitches = [p.pitch_deg for _, p in slew]
    assert max(pitches) - min(pitches) > 40
    pos, rot, missing = compare(v, slew, fresh_only=True)
    assert missing == 0 and len(rot) > 20
    # the gimbal reports at 10 Hz (every 5th step) while slewing at 60 deg/s: slerp between reports
    assert np.median(rot) < 1.0 and np.percentile(rot, 95) < 2.5


def test_no_gimbal_gives_no_pose_unless_the_camera_is_fixed(v, monkeypatch):
    monkeypatch.setattr(v.sim, "_gimbal_status", lambda ms: None)  # a vehicle without a gimbal device
    fresh_geometry(v)
    wait_until(lambda: v.link.camera_geometry.counts.get("attitude", 0) > 20, "attitude")
    time.sleep(0.5)
    pose, why = v.link.camera_geometry.locate(time.monotonic() - 0.2)
    assert pose is None and "no gimbal" in why
    fresh_geometry(v, GeometrySettings(mount=(-90.0, 0.0)))
    wait_until(lambda: v.link.camera_geometry.pose_at(time.monotonic() - 0.2), "a pose from the fixed mount",
               show=lambda: v.link.camera_geometry.locate(time.monotonic() - 0.2))
    pose = v.link.camera_geometry.pose_at(time.monotonic() - 0.2)
    assert pose.pitch_deg == pytest.approx(-90.0, abs=0.5)  # level on the ground: the nadir


def test_stale_telemetry_gives_no_pose_then_recovers(v):
    v.sim.silence(2.0)
    time.sleep(1.0)
    pose, why = v.link.camera_geometry.locate(time.monotonic())
    assert pose is None and "stale" in why
    wait_until(lambda: v.link.camera_geometry.pose_at(time.monotonic() - 0.2), "the pose after the silence",
               timeout_s=6)


def test_malformed_values_are_refused_with_a_log_line(v, monkeypatch, caplog):
    sim = v.sim
    caplog.set_level(logging.WARNING, logger="drivers.vehicle_pose")

    def bad_gimbal(ms: int) -> None:  # a gimbal that streams garbage: NaN, then a zero quaternion
        g = sim._gimbal
        q = [float("nan")] * 4 if ms % 2 else [0.0, 0.0, 0.0, 0.0]
        sim._send(g, g.mav.gimbal_device_attitude_status_encode(0, 0, ms, 32, q, 0, 0, 0, 0, 0, 0, 0))

    monkeypatch.setattr(sim, "_gimbal_status", bad_gimbal)
    ap = sim._ap
    with sim._lock:
        ms = sim._boot_ms()
        sim._send(ap, ap.mav.global_position_int_encode(ms, 91 * 10**7, 0, 0, 0, 0, 0, 0, 0))
        sim._send(ap, ap.mav.attitude_encode(ms, 0.0, 7.0, 0.0, 0, 0, 0))
        sim._send(sim._gimbal, sim._gimbal.mav.gimbal_device_attitude_status_encode(
            0, 0, ms, 32 | 64, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0))
    wait_until(lambda: v.link.camera_geometry.refused.get("GIMBAL_DEVICE_ATTITUDE_STATUS", 0) > 5,
               "the garbage refused", show=lambda: v.link.camera_geometry.refused)
    time.sleep(0.6)
    pose, why = v.link.camera_geometry.locate(time.monotonic() - 0.1)
    assert pose is None and why.startswith("gimbal")
    refused = v.link.camera_geometry.refused
    assert refused.get("GLOBAL_POSITION_INT") == 1
    text = caplog.text
    assert "GIMBAL_DEVICE_ATTITUDE_STATUS from 1/154 refused (not a unit quaternion" in text
    assert "both vehicle and earth frame" in text and "91.0000000" in text
    assert text.count("GIMBAL_DEVICE_ATTITUDE_STATUS from 1/154 refused (not a unit") == 1  # not one per message
    assert v.link.connected
    monkeypatch.undo()
    fresh_geometry(v)
    wait_until(lambda: v.link.camera_geometry.pose_at(time.monotonic() - 0.2), "the pose once the gimbal is sane")
