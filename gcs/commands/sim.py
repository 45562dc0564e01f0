"""`gcs sim`: only the simulated drone, as its own process, talking MAVLink to a station.

The vehicle is PX4-flavoured (drivers/sim/vehicle/). Faults can be injected at start or after a
delay: `--fault deny=takeoff`, `--fault drop-acks=arm`, `--fault drop-acks=all`,
`--fault silence=5@20` (no MAVLink at all for 5 s from t=20 s), `--fault heartbeat-stop=5` (only the
autopilot's heartbeats stop), `--fault gps-loss@30`,
`--fault low-battery=12@40` (battery forced to 12 % from t=40 s). The camera frames and watches on
`--zenoh` come with the simulated world.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass


@dataclass(frozen=True)
class FaultSpec:
    kind: str  # deny, drop-acks, silence, gps-loss, low-battery
    value: str
    at_s: float


FAULT_KINDS = ("deny", "drop-acks", "silence", "heartbeat-stop", "gps-loss", "low-battery")


def parse_fault(text: str) -> FaultSpec:
    """`KIND[=VALUE][@T]` -> FaultSpec; ValueError with the accepted forms otherwise."""
    body, _, at = text.partition("@")
    kind, _, value = body.partition("=")
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault '{kind}' (known: {', '.join(FAULT_KINDS)})")
    try:
        at_s = float(at) if at else 0.0
    except ValueError:
        raise ValueError(f"fault time must be seconds after start, got '@{at}'") from None
    if kind in ("deny", "drop-acks") and not value:
        raise ValueError(f"fault {kind} needs a command: {kind}=takeoff (or a number, or 'all' for drop-acks)")
    if kind in ("silence", "heartbeat-stop", "low-battery"):
        try:
            float(value)
        except ValueError:
            raise ValueError(f"fault {kind} needs a number: {kind}=5") from None
    if kind in ("deny", "drop-acks") and value != "all":
        from drivers.sim.vehicle import command_id

        for c in value.split(","):
            command_id(c)  # raises with the known names
    return FaultSpec(kind, value, at_s)


def apply_fault(sim, f: FaultSpec) -> None:
    if f.kind == "deny":
        sim.deny(*f.value.split(","))
    elif f.kind == "drop-acks":
        sim.drop_acks(*([] if f.value == "all" else f.value.split(",")))
    elif f.kind == "silence":
        sim.silence(float(f.value))
    elif f.kind == "heartbeat-stop":
        sim.stop_heartbeats(float(f.value))
    elif f.kind == "gps-loss":
        sim.lose_gps(f.value not in ("off", "0", "false"))
    elif f.kind == "low-battery":
        sim.set_battery(float(f.value))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="default", help="simulation scenario name")
    p.add_argument("--mavlink", default="udpout://127.0.0.1:14540", metavar="URL",
                   help="where the vehicle talks MAVLink: udpout://HOST:PORT (send to a station listening "
                        "there, as PX4 SITL does) or udpin://HOST:PORT (listen)")
    p.add_argument("--signing-key", default=None, metavar="KEY",
                   help="MAVLink 2 signing: sign everything and refuse unsigned commands (64 hex digits or a "
                        "passphrase; the station sets the same in vehicle.signing_key)")
    p.add_argument("--secure-link", action="store_true",
                   help="treat this link as a secure one (a USB or bench cable): an unsigned SETUP_SIGNING may set "
                        "the first key (`gcs signing provision`)")
    p.add_argument("--zenoh", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint for the camera frames and watches (with the simulated world)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND[=VALUE][@T]",
                   help="inject a fault: deny=CMD, drop-acks=CMD|all, silence=S, heartbeat-stop=S, gps-loss, low-battery=PCT; "
                        "@T delays it T seconds (repeatable)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a vehicle parameter at start, e.g. MIS_TAKEOFF_ALT=5 or MPC_XY_CRUISE=12 (repeatable)")
    p.add_argument("--size", default="1280x720", metavar="WxH",
                   help="camera resolution on --zenoh (default 1280x720; rendering it at 15 fps takes about two cores)")
    p.add_argument("--fps", type=float, default=15.0, help="camera frame rate on --zenoh (default 15)")
    p.add_argument("--latency", type=float, default=0.12, metavar="S",
                   help="the camera's capture-to-wire latency on --zenoh (default 0.12 s)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--quiet", action="store_true", help="no status line every 5 s")


def run(args: argparse.Namespace) -> int:
    import time

    from drivers.sim.vehicle import SimVehicle

    try:
        faults = [parse_fault(f) for f in args.fault]
    except ValueError as e:
        print(f"gcs sim: {e}")
        return 2
    params = {}
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params[name] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            print(f"gcs sim: --param expects NAME=NUMBER, got '{item}'")
            return 2
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
        if not (64 <= width <= 4096 and 64 <= height <= 4096) or not 1.0 <= args.fps <= 60.0:
            raise ValueError
    except ValueError:
        print(f"gcs sim: --size expects WxH between 64 and 4096 (e.g. 640x360) and --fps 1..60, "
              f"got '{args.size}' at {args.fps:g} fps")
        return 2
    try:
        from drivers.sim.scenario import load_scenario

        from drivers.sim.vehicle import Wind

        scenario = load_scenario(args.scenario)
        home = scenario.origin  # the vehicle starts where the scenario's world is
        sim = SimVehicle(args.mavlink, params=params, home=home, signing_key=args.signing_key,
                         secure_link=args.secure_link,
                         wind=Wind.from_settings(scenario.wind, seed=scenario.seed))  # its [vehicle] wind_*
    except (ValueError, OSError) as e:
        print(f"gcs sim: {e}")
        return 2
    sim.start()
    print(f"gcs sim: simulated PX4 vehicle on {args.mavlink} (local port {sim.port}), home "
          f"{sim.home.latitude_deg:.6f}, {sim.home.longitude_deg:.6f}; Ctrl-C stops", flush=True)
    world = None
    if args.zenoh:  # the world: drone camera frames from here, the watches in their own process
        from drivers.sim.zenoh_world import ZenohWorld

        try:
            world = ZenohWorld(args.scenario, args.zenoh, pose_source=sim.true_pose, width=width, height=height,
                               fps=args.fps, latency_s=args.latency).start()
            sim.set_camera(world.width, world.height, world.hfov_deg)  # its CAMERA_INFORMATION
        except (ValueError, RuntimeError) as e:
            sim.stop()
            print(f"gcs sim: {e}")
            return 2
        sim.video_uri = f"zenoh:aerotag/drone/{world.drone_id}/video"  # what the camera reports to MAVSDK
        print(f"gcs sim: world '{world.scenario_name}' on Zenoh {args.zenoh}: camera on "
              f"aerotag/drone/{world.drone_id}/video, watches {', '.join(w.watch_id for w in world.world.watches)}",
              flush=True)
    t0 = time.monotonic()
    pending = sorted(faults, key=lambda f: f.at_s)
    next_status = 5.0
    try:
        while args.duration is None or time.monotonic() - t0 < args.duration:
            t = time.monotonic() - t0
            while pending and pending[0].at_s <= t:
                f = pending.pop(0)
                apply_fault(sim, f)
                print(f"gcs sim: t={t:.1f}s fault {f.kind}{'=' + f.value if f.value else ''}", flush=True)
            if not args.quiet and t >= next_status:
                p = sim.true_pose()
                print(f"gcs sim: t={t:6.1f}s {'ARMED' if sim.armed else 'disarmed'} {sim.flight_mode:<8} "
                      f"E {p.east_m:6.1f} N {p.north_m:6.1f} U {p.up_m:5.1f} m  bat {sim.battery_remaining_pct():.0f}%  "
                      f"mission {sim.mission_current}/{len(sim.mission)}", flush=True)
                next_status += 5.0
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        if world is not None:
            world.stop()
        sim.stop()
    return 0
