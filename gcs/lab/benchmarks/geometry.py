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
tests/test_geometry_link.py. The "roof" cases take off from 3 m above the field: home's plane is then
3 m above the people unless a downward rangefinder (DISTANCE_SENSOR at 10 Hz, +-2 cm noise, cm
steps, tilt-corrected by the station) says the height above the field. What it leaves out: GPS and
attitude-sensor error (the simulated autopilot reports its state exactly), lens distortion, a
non-flat ground.
"""
from __future__ import annotations

import argparse
import math

GOAL = {"median_m": 0.5, "p95_m": 1.5}  # at 30 m, -45 deg, default rates (issue 15)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=40.0, metavar="S", help="simulated seconds per case")
    p.add_argument("--people", type=int, default=12, help="people in view per frame")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--no-tlog", dest="tlog", action="store_false",
                   help="skip the real flight.tlog's attitude interpolation check")
    p.add_argument("--latency-frames", type=int, default=60,
                   help="rendered frames per latency for the latency estimate (0: skip it)")


def _circle(t: float, alt_m: float):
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


def _scan(t: float, alt_m: float):
    """Hovering south of the field, yawing +-20 deg at 0.25 Hz while the gimbal pans: the field in view."""
    yaw = math.radians(20.0) * math.sin(2 * math.pi * 0.25 * t)
    gimbal_yaw = math.radians(10.0) * math.sin(2 * math.pi * 0.4 * t + 1.0)
    roll = math.radians(1.5) * math.sin(2 * math.pi * 1.3 * t)
    return 0.0, -alt_m, alt_m, roll, math.radians(-2.0), yaw, gimbal_yaw


class _Drone:
    """The simulated autopilot's telemetry along a path, as MAVLink bytes with their arrival times."""

    def __init__(self, path, *, alt_m: float, pitch_deg: float, attitude_hz: float, duration_s: float, rng,
                 width_px: int = 1280, height_px: int = 720, field_below_home_m: float = 0.0,
                 rangefinder: bool = False) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        from drivers.sim.vehicle import enu_to_geo
        from fusion.camera_pose import quat_from_euler
        from fusion.types import CameraIntrinsics, GeoPoint

        self.path, self.alt_m, self.pitch_deg = path, alt_m, pitch_deg
        self.field_below_home_m = field_below_home_m
        home = GeoPoint(47.397742, 8.545594, 488.0)
        senders = {c: mavlink.MAVLink(None, srcSystem=1, srcComponent=c) for c in (1, 100, 154)}
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        sensor_w, hfov = 6.17, 70.0
        self.intrinsics = CameraIntrinsics.from_hfov(width_px, height_px, hfov)
        boot0 = 1000.0  # the autopilot booted before the station: its clock is not the station's
        ev = []

        def send(t_sent: float, comp: int, msg) -> None:
            ev.append((t_sent + rng.uniform(0.002, 0.020), msg.pack(senders[comp])))

        def ms(t: float) -> int:
            return int((t + boot0) * 1000)

        ev.append((0.0, mavlink.MAVLink_home_position_message(
            int(home.latitude_deg * 1e7), int(home.longitude_deg * 1e7), int(home.absolute_altitude_m * 1000),
            0, 0, 0, [1, 0, 0, 0], 0, 0, 0).pack(senders[1])))
        ev.append((0.0, mavlink.MAVLink_camera_information_message(
            0, [0] * 32, [0] * 32, 1, sensor_w / 2 / math.tan(math.radians(hfov) / 2), sensor_w,
            sensor_w * height_px / width_px, width_px, height_px, 0, 0, 0, b"", 154).pack(senders[100])))
        for i in range(int(duration_s * 10)):
            t = i / 10
            e, n, u, roll, pitch, yaw, g_yaw = path(t, alt_m)
            p = enu_to_geo(home, e, n, u)
            send(t, 1, mavlink.MAVLink_global_position_int_message(
                ms(t), int(p.latitude_deg * 1e7), int(p.longitude_deg * 1e7), int(p.absolute_altitude_m * 1000),
                int(u * 1000), 0, 0, 0, int(math.degrees(yaw) % 360 * 100)))
            q = quat_from_euler(0.0, math.radians(pitch_deg), g_yaw)
            send(t, 154, mavlink.MAVLink_gimbal_device_attitude_status_message(
                0, 0, ms(t), 4 | 8 | 32, list(q), 0, 0, 0, 0, yaw, float("nan"), 0))
            if rangefinder:
                d = (u + field_below_home_m) / (math.cos(roll) * math.cos(pitch)) + rng.normal(0, 0.02)
                send(t, 1, mavlink.MAVLink_distance_sensor_message(
                    ms(t), 20, 4000, int(round(d * 100)), 0, 0, 25, 255, 0.05, 0.05, [0, 0, 0, 0], 100))
        for i in range(int(duration_s * attitude_hz)):
            t = i / attitude_hz
            _, _, _, roll, pitch, yaw, _ = path(t, alt_m)
            send(t, 1, mavlink.MAVLink_attitude_quaternion_message(ms(t), *quat_from_euler(roll, pitch, yaw), 0, 0, 0))
        ev.sort(key=lambda x: x[0])
        self.events, self._next = ev, 0

    def feed(self, geo, until_s: float) -> None:
        """Hand the station's geometry every message that has arrived by `until_s`."""
        while self._next < len(self.events) and self.events[self._next][0] <= until_s:
            t, data = self.events[self._next]
            for m in self._parser.parse_buffer(data) or []:
                geo.on_message(m, t)
            self._next += 1

    def true_camera(self, t_s: float):
        from fusion.types import CameraPose

        e, n, u, _, _, yaw, g_yaw = self.path(t_s, self.alt_m)
        return CameraPose(t_s, e, n, u, math.degrees(yaw + g_yaw) % 360, self.pitch_deg, 0.0, self.intrinsics,
                          None, -self.field_below_home_m)


def _frames(latency_s: float, duration_s: float, rng, fps: float = 15.0, start_s: float = 2.0):
    """(arrival, capture) of each frame: the capture latency plus 5-60 ms of decoding."""
    return [(i / fps + latency_s + rng.exponential(0.015) + 0.005, i / fps)
            for i in range(int(start_s * fps), int((duration_s - 1) * fps))]


def run_case(*, alt_m: float, pitch_deg: float, attitude_hz: float, latency_s: float, configured_s: float,
             duration_s: float, people: int, seed: int, field_below_home_m: float = 0.0,
             rangefinder: bool = False) -> list[float]:
    import numpy as np

    from drivers.vehicle_pose import TelemetryGeometry
    from fusion.ground import ground_to_pixel, pixel_to_ground
    from fusion.types import Frame
    from gcs.stages.geometry import FramePoser

    rng = np.random.default_rng(seed)
    drone = _Drone(_circle, alt_m=alt_m, pitch_deg=pitch_deg, attitude_hz=attitude_hz, duration_s=duration_s, rng=rng,
                   field_below_home_m=field_below_home_m, rangefinder=rangefinder)
    geo, poser = TelemetryGeometry(), FramePoser(configured_s)
    image = np.zeros((720, 1280, 3), np.uint8)
    errors = []
    for arrival, t_cap in _frames(latency_s, duration_s, rng):
        drone.feed(geo, arrival)
        true = drone.true_camera(t_cap)
        frame = poser.pose(geo, Frame(0, t_cap + 5000.0, arrival, image))  # the camera's stamps: its own clock
        if frame.camera is None:
            continue
        # people: random foot pixels on the ground within 120 m of the camera
        uv = np.stack([rng.uniform(0, 1280, people * 4), rng.uniform(0, 720, people * 4)], axis=1)
        where = pixel_to_ground(true, uv)
        ok = np.isfinite(where).all(axis=1)
        ok &= (np.hypot(where[:, 0] - true.east_m, where[:, 1] - true.north_m) ** 2
               + (true.up_m - true.ground_up_m) ** 2 <= 120.0 ** 2)
        where = where[ok][:people]
        if not len(where):
            continue
        seen = pixel_to_ground(frame.camera, ground_to_pixel(true, where))
        d = np.hypot(*(seen - where).T)
        errors.extend(float(x) for x in d[np.isfinite(d)])
    return errors


def estimate_latency(latency_s: float, *, frames: int, seed: int):
    """The latency the station estimates from rendered frames of the simulated field (fusion/ego_motion.py)."""
    import numpy as np

    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World
    from drivers.vehicle_pose import TelemetryGeometry
    from fusion.ego_motion import LatencyEstimator, image_motion
    from fusion.types import Frame
    from gcs.stages.geometry import FramePoser

    rng = np.random.default_rng(seed)
    duration = 2.0 + frames / 15.0 + 1.5
    drone = _Drone(_scan, alt_m=30.0, pitch_deg=-45.0, attitude_hz=50.0, duration_s=duration, rng=rng,
                   width_px=640, height_px=360)
    world = World(load_scenario("demo"), seed=seed)
    geo, poser = TelemetryGeometry(), FramePoser(0.0)  # capture times before any latency is taken off
    estimator = LatencyEstimator(geo.pose_at, min_pairs=10)
    drone.feed(geo, duration + 1.0)  # each pair is scored once its telemetry is in: here, all of it
    prev = None
    for arrival, t_cap in _frames(latency_s, duration, rng)[:frames]:
        image, truth = world.render(drone.true_camera(t_cap), t_cap)
        tau = poser.capture_time(Frame(0, t_cap + 5000.0, arrival, image))
        if prev is not None:
            h = image_motion(prev[1], image, exclude_boxes=[p.box_xyxy for p in truth.people])
            if h is not None:
                estimator.add(prev[0], tau, h, 640, 360)
        prev = (tau, image)
    return estimator.estimate()


def real_attitude(path) -> dict:
    """The real ArduCopter flight.tlog through the station's telemetry code: what it refuses, the attitude
    rate in the air, and the slerp error at a sample held out between its two neighbours (every other one)."""
    import numpy as np
    from pymavlink import mavutil

    from drivers.vehicle_pose import TelemetryGeometry
    from fusion.camera_pose import quat_from_euler, quat_to_matrix, slerp

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    geo, ts, qs, in_air = TelemetryGeometry(), [], [], False
    while (m := log.recv_match()) is not None:
        geo.on_message(m, getattr(m, "_timestamp", 0.0))
        if m.get_type() == "VFR_HUD":
            in_air = m.throttle > 10  # the motors up: a flight, not the bench
        elif m.get_type() == "ATTITUDE" and in_air:
            ts.append(m.time_boot_ms / 1000.0)
            qs.append(quat_from_euler(m.roll, m.pitch, m.yaw))
    ts = np.array(ts)
    err = []
    for i in range(1, len(ts) - 1, 2):
        if not 0 < ts[i + 1] - ts[i - 1] <= 1.0:
            continue
        f = (ts[i] - ts[i - 1]) / (ts[i + 1] - ts[i - 1])
        r = quat_to_matrix(slerp(qs[i - 1], qs[i + 1], f)).T @ quat_to_matrix(qs[i])
        err.append(math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))))
    dt = np.diff(ts)
    return {"refused": dict(geo.refused), "attitude_hz": float(1 / np.median(dt[dt > 0])) if len(dt) else 0.0,
            "held_out": len(err), "median_deg": float(np.median(err)) if err else float("nan"),
            "p95_deg": float(np.percentile(err, 95)) if err else float("nan")}


def run(args: argparse.Namespace) -> int:
    import numpy as np

    if args.tlog:
        from drivers.datasets import flight_tlog

        r = real_attitude(flight_tlog())
        print(f"real flight.tlog (ArduCopter, in the air): ATTITUDE at {r['attitude_hz']:.1f} Hz; every other sample "
              f"held out and slerped from its neighbours: error median {r['median_deg']:.2f} deg, p95 "
              f"{r['p95_deg']:.2f} deg (n {r['held_out']}); refused by the station: {r['refused'] or 'nothing'}",
              flush=True)

    cases = []
    for alt in (10.0, 30.0, 60.0):
        for pitch in (-30.0, -45.0, -60.0, -90.0):
            cases.append(("altitude x pitch", alt, pitch, 50.0, 0.12, 0.12))
    for hz in (10.0, 50.0):
        cases.append(("attitude rate", 30.0, -45.0, hz, 0.12, 0.12))
    estimates = {}
    if args.latency_frames:
        print(f"latency estimated from {args.latency_frames} rendered 640x360 frames of the simulated field "
              "(hovering at 30 m, -45 deg, yawing +-20 deg at 0.25 Hz), image motion vs telemetry:")
        for lat in (0.0, 0.12, 0.25):
            est = estimate_latency(lat, frames=args.latency_frames, seed=args.seed)
            estimates[lat] = est
            print(f"  true {lat:.3f} s (+ 0.005 s least decoding): " + (
                "no estimate" if est is None else
                f"estimated {est.latency_s:.3f} s, spread +-{est.spread_s:.3f} s, {est.pairs} frame pairs"), flush=True)
    for lat in (0.0, 0.12, 0.25):
        cases.append(("latency, configured", 30.0, -45.0, 50.0, lat, lat))
        cases.append(("latency, left at 0.12", 30.0, -45.0, 50.0, lat, 0.12))
        if estimates.get(lat) is not None:
            cases.append(("latency, estimated", 30.0, -45.0, 50.0, lat, max(0.0, estimates[lat].latency_s)))
    ground = {"flat, rangefinder": (0.0, True), "roof 3 m, home plane": (3.0, False),
              "roof 3 m, rangefinder": (3.0, True)}
    for name in ground:
        for alt in (10.0, 30.0):
            cases.append((name, alt, -45.0, 50.0, 0.12, 0.12))
    print(f"gcs bench geometry: {args.duration:g} simulated s per case, {args.people} people in view per frame, "
          "15 fps; position + gimbal 10 Hz")
    print(f"{'case':<22} {'alt m':>5} {'pitch':>6} {'att Hz':>6} {'lat s':>6} {'set s':>6} "
          f"{'n':>6} {'median m':>9} {'p95 m':>7}")
    verdict = 0
    for name, alt, pitch, hz, lat, conf in cases:
        below, rf = ground.get(name, (0.0, False))
        err = run_case(alt_m=alt, pitch_deg=pitch, attitude_hz=hz, latency_s=lat, configured_s=conf,
                       duration_s=args.duration, people=args.people, seed=args.seed, field_below_home_m=below,
                       rangefinder=rf)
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
