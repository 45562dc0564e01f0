"""`gcs fly`: the live station against a real or simulated drone.

With `--plan FILE` (a QGroundControl .plan) it uploads the plan, arms, flies it to completion, returns
to launch if the plan does not end on the ground, and exits 0 once landed and disarmed. Without a
plan it runs until stopped, the pilot flying from the web view. The plan flight never fights the
pilot: a flight or gimbal intent from the web view, or a flight mode it did not set, stops it for good
(docs/vehicle.md); the station then stays up until the vehicle has landed and disarmed. `--record DIR` writes the mission
folder there, the tlog of the MAVLink link (both directions) included.
"""
from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", required=True, metavar="URL",
                   help="vehicle link: udpin://0.0.0.0:14540, udpout://HOST:PORT, tcpout://HOST:PORT, "
                        "serial:///dev/ttyUSB0:57600")
    p.add_argument("--plan", metavar="FILE", help="QGroundControl .plan to upload and fly to completion")
    p.add_argument("--video", metavar="URL", help="video source, a URL or file (sets video.source); 'mavlink': "
                                                  "the stream the vehicle's camera names (VIDEO_STREAM_INFORMATION), "
                                                  "asked again until it answers; default (no --video, no Zenoh video): "
                                                  "that stream if the camera names one, else no video and no perception "
                                                  "models; 'none': do not ask the camera")
    p.add_argument("--zenoh", metavar="ENDPOINT", help="Zenoh endpoint for watches and video")
    p.add_argument("--port", type=int, default=None, help="web view port (default: config web.port, 8080)")
    p.add_argument("--record", metavar="DIR", help="write the mission folder (with the tlog) under DIR")
    p.add_argument("--tlog", metavar="FILE", help="write the MAVLink tlog to FILE (default: in the mission folder)")
    p.add_argument("--save-plan", metavar="FILE",
                   help="download the vehicle's mission (after the --plan upload, if any) into a QGroundControl .plan")
    p.add_argument("--headless", action="store_true", help="no web view; print a status line per second")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop the station after S seconds and print a pipeline summary (frames, tracks, tags); "
                        "not while a pilot who took control is flying: then once landed and disarmed")
    p.add_argument("--sim-truth", action="store_true",
                   help="score tracks and tags against a simulated world's ground truth (gcs sim --zenoh only)")
    p.add_argument("--timeout", type=float, default=900.0, metavar="S",
                   help="give up on a --plan flight after S seconds (default 900)")


def run(args: argparse.Namespace) -> int:
    import asyncio

    return asyncio.run(_main(args))


async def _main(args: argparse.Namespace) -> int:
    import functools

    from drivers.mavlink_transport import TransportError, parse_url
    from drivers.qgc_plan import PlanError, load_plan
    from gcs.bootstrap import bootstrap

    cfg = args.cfg
    try:
        parse_url(args.connect)
    except TransportError as e:
        print(f"gcs fly: {e}")
        return 2
    if not args.headless:  # an unsafe web exposure is a usage error: refuse before starting anything
        from ui.roles import exposure_problem

        if (why := exposure_problem(cfg["web"])) is not None:
            print(f"gcs fly: {why}")
            return 2
    plan = None
    if args.plan:
        try:
            plan = load_plan(args.plan)
        except PlanError as e:
            print(f"gcs fly: {e}")
            return 2
        if not plan.items:
            print(f"gcs fly: {args.plan} has no mission items")
            return 2
    cfg["vehicle"]["connect"] = args.connect
    if args.port is not None:
        cfg["web"]["port"] = args.port
    if args.record:
        cfg["record"]["dir"] = args.record
    discover = not args.video and not cfg["video"].get("source")
    if args.video and args.video != "none":
        cfg["video"]["source"] = args.video
    if args.zenoh:
        cfg["zenoh"]["connect"] = [args.zenoh]
    extra = []
    outcome: dict = {}
    if plan is not None:
        from gcs.commands._fly_plan import fly_plan_stage

        extra.append(("plan", functools.partial(fly_plan_stage, plan=plan, outcome=outcome,
                                                timeout_s=args.timeout)))
    if args.save_plan:
        from gcs.commands._fly_plan import save_plan_stage

        extra.insert(0, ("save_plan", functools.partial(save_plan_stage, path=args.save_plan,
                                                        after_upload=plan is not None)))
    if args.duration is not None and args.duration <= 0:
        print("gcs fly: --duration must be positive")
        return 2
    if args.duration is not None:
        from gcs.stages.vehicle import duration_stage

        extra.append(("duration", functools.partial(duration_stage, duration_s=args.duration)))
    station = bootstrap(cfg, status_line=True, tlog_path=args.tlog, web=not args.headless, extra_stages=extra,
                        discover_video=discover,
                        truth=args.sim_truth)
    tlog = station.ctx.tlog_path or args.tlog
    await station.run()  # until Ctrl-C, the plan's end or the duration stage
    if station.ctx.perception_mode != "none":
        from gcs.commands.demo import summary_line

        print(summary_line(station, None).replace("gcs demo:", "gcs fly:", 1), flush=True)
    if tlog:
        print(f"gcs fly: MAVLink log in {tlog}")
    if plan is None:
        return 0
    if outcome.get("ok"):
        print(f"gcs fly: mission flown to completion ({outcome.get('items')} items, {outcome.get('flight_s', 0):.0f} s)")
        return 0
    if outcome.get("pilot"):
        print(f"gcs fly: the pilot took control ({outcome['pilot']}); the station flew no more of the mission")
        return 1
    print(f"gcs fly: mission not completed: {outcome.get('error')}")
    return 1
