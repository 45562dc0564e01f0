"""`gcs demo`: the station on the embedded simulated world, no hardware, no arguments needed.

An in-process simulated vehicle at the scenario's origin on a free UDP port, the station connected to
it through MAVSDK, and a flight script: take off, fly to where the scenario puts the drone (position,
yaw, gimbal pitch) and land within --duration.

The simulated world runs in this process exactly as `gcs sim --zenoh` serves it: a Zenoh router on a
free loopback port (tcp/127.0.0.1:P) publishing the drone camera's frames (rendered at the vehicle's
true pose) and the watches' IMU, the station's Zenoh session connecting to it like any station. The
world loops (people start their scripts over), so the demo runs as long as you like. The station's
pipeline: Zenoh video -> perception (`--perception real`: ONNX detector + tracker + MoveNet;
`--perception sim`: the simulated perception from the world's truth, for crowds) -> posture ->
fusion -> tags, scored against the world's ground truth (bus "truth", state.stats["truth"]); a
summary line at exit gives frames, tracks and tags correct/total.
"""
from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=int, default=None, help="web view port (default: config web.port, 8080)")
    p.add_argument("--headless", action="store_true", help="no web view; print a status line per second")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="exit after S seconds (0 when the simulated flight took off and landed in time, or "
                        "when the pilot took control; a piloted drone is never landed by the script: the "
                        "station then stays up until it has landed and disarmed)")
    p.add_argument("--record", metavar="DIR", default=None, help="write the mission folder (tlog included) under DIR")
    p.add_argument("--scenario", default="default", help="simulation scenario name")
    p.add_argument("--perception", choices=("real", "sim"), default="real",
                   help="real: the ONNX detector + tracker + MoveNet on the rendered frames (default); "
                        "sim: simulated perception from the world's ground truth (for crowds; no CNN)")
    p.add_argument("--fps", type=float, default=None, metavar="FPS",
                   help="simulated camera frame rate (default: config video.fps, 15)")
    p.add_argument("--camera-pose", choices=("derived", "true"), default="derived",
                   help="derived (default): the station derives each frame's pose from the vehicle's MAVLink, "
                        "as in the field; true: the world hands its true pose with each frame (a baseline "
                        "for benchmarks only)")
    p.add_argument("--latency", type=float, default=0.12, metavar="S",
                   help="the simulated camera's capture-to-wire latency (default 0.12 s); the station's "
                        "video.latency_s should match it")
    p.add_argument("--size", default="640x360", metavar="WxH",
                   help="simulated camera resolution (default 640x360: rendering 1280x720 at 15 fps alone "
                        "takes about two CPU cores; the station's detector sees 320x320 either way)")


def run(args: argparse.Namespace) -> int:
    import asyncio

    return asyncio.run(_main(args))


async def _main(args: argparse.Namespace) -> int:
    import functools

    from drivers.sim.vehicle import SimVehicle
    from gcs.bootstrap import bootstrap
    from gcs.stages.vehicle import duration_stage

    cfg = args.cfg
    if args.port is not None:
        cfg["web"]["port"] = args.port
    if args.record:
        cfg["record"]["dir"] = args.record
    if args.duration is not None and args.duration <= 0:
        print("gcs demo: --duration must be positive")
        return 2
    if not args.headless:  # an unsafe web exposure is a usage error: refuse before starting anything
        from ui.roles import exposure_problem

        if (why := exposure_problem(cfg["web"])) is not None:
            print(f"gcs demo: {why}")
            return 2
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
        if not (64 <= width <= 4096 and 64 <= height <= 4096):
            raise ValueError
    except ValueError:
        print(f"gcs demo: --size expects WxH between 64 and 4096, e.g. 640x360, got '{args.size}'")
        return 2
    if args.fps is not None and not 1.0 <= args.fps <= 60.0:
        print(f"gcs demo: --fps must be between 1 and 60, got {args.fps:g}")
        return 2
    try:
        from drivers.sim.scenario import load_scenario

        scenario = load_scenario(args.scenario)
    except (ValueError, OSError, KeyError) as e:
        print(f"gcs demo: {e}")
        return 2
    # the map under the demo: its field's generated orthophoto (scripts/make_demo_orthophoto.py)
    from missions import MAP_DIR  # package data: an installed wheel has the maps too

    demo_map = MAP_DIR / f"{scenario.name}_field.jpg"
    if not cfg.get("map", {}).get("sources") and demo_map.is_file():
        cfg.setdefault("map", {})["sources"] = [str(demo_map)]
    # The vehicle starts at the scenario's origin and flies where the scenario puts the drone.
    from drivers.sim.vehicle import Wind

    sim = SimVehicle("udpin://127.0.0.1:0", home=scenario.origin,  # the scenario's [vehicle] wind_* too
                     wind=Wind.from_settings(scenario.wind, seed=scenario.seed)).start()
    world = None
    try:
        from drivers.sim.zenoh_world import ZenohWorld
        from drivers.zenoh_session import free_tcp_endpoint

        endpoint = free_tcp_endpoint()
        vcfg = cfg.get("video", {})
        world = ZenohWorld(args.scenario, endpoint, pose_source=sim.true_pose, watches="thread", loop=True,
                           drone_id=cfg["zenoh"].get("drone_id", "drone1"),
                           fps=float(args.fps or vcfg.get("fps", 15.0)),
                           width=width, height=height, latency_s=args.latency)
        world.sends_pose = args.camera_pose == "true"
        world.start()
        sim.video_uri = f"zenoh:aerotag/drone/{world.drone_id}/video"
        sim.set_camera(world.width, world.height, world.hfov_deg)  # its CAMERA_INFORMATION
        cfg["zenoh"]["connect"] = [endpoint]
        cfg["zenoh"]["listen"] = []
        cfg["video"]["source"] = ""
        cfg["vehicle"]["connect"] = f"udpout://127.0.0.1:{sim.port}"
        extra = [] if args.duration is None else [("duration", functools.partial(duration_stage,
                                                                                  duration_s=args.duration))]
        station = bootstrap(cfg, sim=sim, status_line=True, flight_script=True, duration_s=args.duration,
                            flight_path=scenario.drone_at, web=not args.headless, zenoh=True,
                            perception=args.perception, truth=True, extra_stages=extra)
        station.ctx.sim_world = world
        print(f"gcs demo: world '{world.scenario_name}' on Zenoh {endpoint} ({world.width}x{world.height} at "
              f"{world.fps:g} fps), perception {args.perception}", flush=True)
        await station.run()  # until Ctrl-C, or the duration stage stops it
    finally:
        if world is not None:
            world.stop()
        sim.stop()
    print(summary_line(station, world), flush=True)
    result = station.ctx.flight_script or {}
    if result.get("pilot"):
        print(f"gcs demo: the pilot took control ({result['pilot']}); the flight script stood down")
        return 0
    if args.duration is None:
        return 0
    if result.get("took_off") and result.get("landed"):
        print(f"gcs demo: took off and landed within {args.duration:.0f} s")
        return 0
    print(f"gcs demo: the simulated flight did not complete (took off: {result.get('took_off')}, "
          f"landed: {result.get('landed')}, error: {result.get('error')})")
    return 1


def summary_line(station, world) -> str:
    """One line: what the camera sent, what the station's pipeline made of it, and the tags' score."""
    st = station.state.stats
    video, perc, truth = st.get("video", {}), st.get("perception", {}), st.get("truth", {})
    acc = truth.get("accuracy")
    first = truth.get("first_correct_tag_s")
    camera = f"camera {world.frames} frames; " if world is not None else ""
    return (f"gcs demo: summary: {camera}station received "
            f"{video.get('decoded', 0)} ({video.get('fps', 0.0):.1f} fps); perception {perc.get('frames', 0)} frames "
            f"({perc.get('fps', 0.0):.1f} fps); tracks {truth.get('tracks', len(station.state.tracks))} "
            f"({truth.get('tracks_matched', 0)} matched to people); tags correct "
            f"{truth.get('tags_correct', 0)}/{truth.get('tags_tagged', 0)}"
            f"{f' ({acc:.0%})' if acc is not None else ''}, correct (track, watch) pairs "
            f"{len(truth.get('correct_pairs', []))}, wrong {len(truth.get('wrong_pairs', []))}; first correct tag "
            f"{'never' if first is None else f'at {first:.1f} s'}{ground_text(truth, st.get('geometry', {}))}")


def ground_text(truth: dict, geometry: dict) -> str:
    """The people's ground positions through the derived camera pose, against the world's truth."""
    g = truth.get("ground", {})
    pose, total = g.get("pose_error_m", {}), g.get("error_m", {})
    frames = (f"; camera pose derived on {geometry.get('with_pose', 0)} frames, with the frame on "
              f"{geometry.get('from_frame', 0)}, none on {geometry.get('without_pose', 0)}")
    if not pose.get("n"):
        return frames
    return (f"{frames}; people's ground error median {total['median']:.2f} m, p95 {total['p95']:.2f} m "
            f"(the pose's part: median {pose['median']:.2f} m, p95 {pose['p95']:.2f} m; n {pose['n']})")
