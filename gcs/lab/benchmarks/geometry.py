"""Camera geometry: ground-position error of people in view, the pose derived from MAVLink vs the truth.

The vehicle flies a 40 m circle at 5 m/s (heading along the path, banking, with turbulence on its
attitude) while the operator pans the gimbal (+-15 deg at 0.1 Hz). Its telemetry is what the
simulated PX4 sends - GLOBAL_POSITION_INT and the gimbal's GIMBAL_DEVICE_ATTITUDE_STATUS at 10 Hz,
ATTITUDE_QUATERNION at 10 or 50 Hz - packed and parsed by pymavlink and fed through the station's
own code (drivers/vehicle_pose.py, fusion/camera_pose.py) with 2-20 ms of link jitter. The camera
captures at 15 fps; each frame reaches the station `latency` later plus 5-60 ms of decoding, and the
station dates it by its capture stamp and `video.latency_s` (gcs/stages/geometry.py). People stand
at random ground points in view (slant range <= 120 m); each one's foot pixel through the true
pose, back through the derived pose, gives the ground error. Time is simulated: no sockets, no
wall clock, so it runs in seconds and any grid is cheap; the UDP/MAVSDK path is covered by
tests/test_geometry_link.py. What it leaves out: GPS and attitude-sensor error (the simulated
autopilot reports its state exactly), lens distortion, a non-flat ground.
"""
from __future__ import annotations

import argparse
import math

GOAL = {"median_m": 0.5, "p95_m": 1.5}  # at 30 m, -45 deg, default rates (issue 15)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=40.0, metavar="S", help="simulated seconds per case")
    p.add_argument("--people", type=int, default=12, help="people in view per frame")
    p.add_argument("--seed", type=int, default=1)


def _trajectory(t: float, alt_m: float):
    """(east, north, up, roll, pitch, yaw) rad of the vehicle at t, and the gimbal's yaw (rad)."""
    r, v = 40.0, 5.0
    w = v / r
    a = w * t
    e, n = r * math.sin(a), r * (1 - math.cos(a))  # clockwise seen from above, starting north-bound
    yaw = a + math.radians(3.0) * math.sin(2 * math.pi * 1.0 * t)  # along the path, with turbulence
    roll = math.atan2(v * w, 9.81) + math.radians(2.0) * math.sin(2 * math.pi * 1.3 * t + 1.0)
    pitch = math.radians(-4.0) + math.radians(1.5) * math.sin(2 * math.pi * 0.9 * t + 2.0)
    gimbal_yaw = math.radians(15.0) * math.sin(2 * math.pi * 0.1 * t)
    return e, n, alt_m, roll, pitch, yaw, gimbal_yaw


def run_case(*, alt_m: float, pitch_deg: float, attitude_hz: float, latency_s: float, configured_s: float,
             duration_s: float, people: int, seed: int) -> list[float]:
    import numpy as np
    from pymavlink.dialects.v20 import common as mavlink

    from drivers.sim.vehicle import enu_to_geo
    from drivers.vehicle_pose import TelemetryGeometry
    from fusion.camera_pose import quat_from_euler
    from fusion.ground import ground_to_pixel, pixel_to_ground
    from fusion.types import CameraIntrinsics, CameraPose, Frame, GeoPoint
    from gcs.stages.geometry import FramePoser

    rng = np.random.default_rng(seed)
    home = GeoPoint(47.397742, 8.545594, 488.0)
    geo = TelemetryGeometry()
    senders = {c: mavlink.MAVLink(None, srcSystem=1, srcComponent=c) for c in (1, 100, 154)}
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    sensor_w, hfov = 6.17, 70.0
    focal = sensor_w / 2 / math.tan(math.radians(hfov) / 2)
    k = CameraIntrinsics.from_hfov(1280, 720, hfov)
    boot0 = 1000.0  # the autopilot booted before the station: its clock is not the station's

    events = []  # (arrival, message) on the station clock
    def send(t_sent: float, comp: int, msg) -> None:
        events.append((t_sent + rng.uniform(0.002, 0.020), msg.pack(senders[comp])))

    events.append((0.0, mavlink.MAVLink_home_position_message(
        int(home.latitude_deg * 1e7), int(home.longitude_deg * 1e7), int(home.absolute_altitude_m * 1000),
        0, 0, 0, [1, 0, 0, 0], 0, 0, 0).pack(senders[1])))
    events.append((0.0, mavlink.MAVLink_camera_information_message(
        0, [0] * 32, [0] * 32, 1, focal, sensor_w, sensor_w * 9 / 16, 1280, 720, 0, 0, 0, b"", 154).pack(senders[100])))

    def ms(t: float) -> int:
        return int((t + boot0) * 1000)

    for i in range(int(duration_s * 10)):
        t = i / 10
        e, n, u, roll, pitch, yaw, g_yaw = _trajectory(t, alt_m)
        p = enu_to_geo(home, e, n, u)
        send(t, 1, mavlink.MAVLink_global_position_int_message(
            ms(t), int(p.latitude_deg * 1e7), int(p.longitude_deg * 1e7), int(p.absolute_altitude_m * 1000),
            int(u * 1000), 0, 0, 0, int(math.degrees(yaw) % 360 * 100)))
        q = quat_from_euler(0.0, math.radians(pitch_deg), g_yaw)
        send(t, 154, mavlink.MAVLink_gimbal_device_attitude_status_message(
            0, 0, ms(t), 4 | 8 | 32, list(q), 0, 0, 0, 0, yaw, float("nan"), 0))
    for i in range(int(duration_s * attitude_hz)):
        t = i / attitude_hz
        _, _, _, roll, pitch, yaw, _ = _trajectory(t, alt_m)
        send(t, 1, mavlink.MAVLink_attitude_quaternion_message(
            ms(t), *quat_from_euler(roll, pitch, yaw), 0, 0, 0))

    frames = []  # (arrival, capture) of each frame
    fps = 15.0
    for i in range(int(2 * fps), int((duration_s - 1) * fps)):
        t_cap = i / fps
        frames.append((t_cap + latency_s + rng.exponential(0.015) + 0.005, t_cap))
    events.sort(key=lambda x: x[0])
    poser = FramePoser(configured_s)
    image = np.zeros((720, 1280, 3), np.uint8)
    errors, j = [], 0
    for arrival, t_cap in frames:
        while j < len(events) and events[j][0] <= arrival:
            for m in parser.parse_buffer(events[j][1]) or []:
                geo.on_message(m, events[j][0])
            j += 1
        e, n, u, roll, pitch, yaw, g_yaw = _trajectory(t_cap, alt_m)
        true = CameraPose(t_cap, e, n, u, math.degrees(yaw + g_yaw) % 360, pitch_deg, 0.0, k)
        frame = poser.pose(geo, Frame(0, t_cap + 5000.0, arrival, image))  # the camera's stamps: its own clock
        if frame.camera is None:
            continue
        # people: random foot pixels on the ground within 120 m of the camera
        uv = np.stack([rng.uniform(0, 1280, people * 4), rng.uniform(0, 720, people * 4)], axis=1)
        where = pixel_to_ground(true, uv)
        ok = np.isfinite(where).all(axis=1)
        ok &= np.hypot(where[:, 0] - e, where[:, 1] - n) ** 2 + u ** 2 <= 120.0 ** 2
        where = where[ok][:people]
        if not len(where):
            continue
        seen = pixel_to_ground(frame.camera, ground_to_pixel(true, where))
        d = np.hypot(*(seen - where).T)
        errors.extend(float(x) for x in d[np.isfinite(d)])
    return errors


def run(args: argparse.Namespace) -> int:
    import numpy as np

    cases = []
    for alt in (10.0, 30.0, 60.0):
        for pitch in (-30.0, -45.0, -60.0, -90.0):
            cases.append(("altitude x pitch", alt, pitch, 50.0, 0.12, 0.12))
    for hz in (10.0, 50.0):
        cases.append(("attitude rate", 30.0, -45.0, hz, 0.12, 0.12))
    for lat in (0.0, 0.12, 0.25):
        cases.append(("latency, configured", 30.0, -45.0, 50.0, lat, lat))
        cases.append(("latency, left at 0.12", 30.0, -45.0, 50.0, lat, 0.12))
    print(f"gcs bench geometry: {args.duration:g} simulated s per case, {args.people} people in view per frame, "
          "15 fps; position + gimbal 10 Hz")
    print(f"{'case':<22} {'alt m':>5} {'pitch':>6} {'att Hz':>6} {'lat s':>6} {'set s':>6} "
          f"{'n':>6} {'median m':>9} {'p95 m':>7}")
    verdict = 0
    for name, alt, pitch, hz, lat, conf in cases:
        err = run_case(alt_m=alt, pitch_deg=pitch, attitude_hz=hz, latency_s=lat, configured_s=conf,
                       duration_s=args.duration, people=args.people, seed=args.seed)
        if not err:
            print(f"{name:<22} {alt:5.0f} {pitch:6.0f} {hz:6.0f} {lat:6.2f} {conf:6.2f}  no pose")
            verdict = 1
            continue
        med, p95 = float(np.median(err)), float(np.percentile(err, 95))
        goal = ""
        if (alt, pitch, hz, lat, conf) == (30.0, -45.0, 50.0, 0.12, 0.12) and name == "altitude x pitch":
            ok = med <= GOAL["median_m"] and p95 <= GOAL["p95_m"]
            goal = f"  goal median <= {GOAL['median_m']}, p95 <= {GOAL['p95_m']}: {'met' if ok else 'MISSED'}"
            verdict |= 0 if ok else 1
        print(f"{name:<22} {alt:5.0f} {pitch:6.0f} {hz:6.0f} {lat:6.2f} {conf:6.2f} {len(err):6d} "
              f"{med:9.3f} {p95:7.3f}{goal}", flush=True)
    return verdict
