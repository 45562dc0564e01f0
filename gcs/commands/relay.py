"""`gcs relay --rtsp URL --zenoh ENDPOINT`: republish a camera stream over Zenoh, as a companion computer.

It reads the camera (RTSP, UDP, HTTP or a video file looped in real time) and publishes each frame on
`aerotag/drone/<drone_id>/video` with its camera message, JPEG or H.264 (docs/protocol.md). It
listens on the Zenoh endpoint (the station connects with `gcs fly --zenoh ENDPOINT`), or connects to
one with `--connect`. Loopback only unless you name another address. With `--mavlink URL` (the
vehicle's MAVLink, e.g. a MAVLink router's UDP port) each frame's camera message carries the camera's
pose at its capture time, from the vehicle's position, attitude and gimbal (drivers/vehicle_pose.py).
"""
from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rtsp", required=True, metavar="URL",
                   help="camera stream: rtsp://…, udp://…, http://… or a video file (looped)")
    p.add_argument("--zenoh", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7447)")
    p.add_argument("--connect", default="", metavar="ENDPOINT",
                   help="connect to this Zenoh endpoint (a router or the station) instead of listening")
    p.add_argument("--drone-id", default="drone1", help="drone id in the key expressions (default drone1)")
    p.add_argument("--codec", default="h264", choices=("h264", "jpeg"), help="encoding (default h264)")
    p.add_argument("--width", type=int, default=None, help="scale to this width (default: the stream's)")
    p.add_argument("--height", type=int, default=None, help="scale to this height")
    p.add_argument("--fps", type=float, default=None, help="frame rate the encoder assumes (default 25)")
    p.add_argument("--bitrate", type=int, default=2_500_000, help="H.264 bits/s (default 2500000)")
    p.add_argument("--quality", type=int, default=80, help="JPEG quality 1-100 (default 80)")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: run until stopped)")
    p.add_argument("--mavlink", default="", metavar="URL",
                   help="the vehicle's MAVLink (udpin://0.0.0.0:14550, udpout://…, tcpout://…, serial://…): "
                        "attach the camera pose it gives to each frame")
    p.add_argument("--latency", type=float, default=0.12, metavar="S",
                   help="the camera's shutter-to-read latency, for the pose's time (default 0.12 s)")


def run(args: argparse.Namespace) -> int:
    from drivers.video import VideoError
    from drivers.zenoh_session import ZenohConfigError, config_from_settings, endpoint_from_cli, open_session
    from drivers.zenoh_video import relay

    try:
        connect = endpoint_from_cli(args.connect)
        listen = [] if connect else endpoint_from_cli(args.zenoh)
        session = open_session(config_from_settings(args.cfg["zenoh"], listen=listen, connect=connect))
    except ZenohConfigError as e:
        print(f"gcs relay: {e}", file=sys.stderr)
        return 2
    listener = None
    try:
        if args.mavlink:
            from drivers.vehicle_pose import MavlinkPoseListener, geometry_from_config

            if not 0.0 <= args.latency <= 5.0:
                raise ValueError(f"--latency must be between 0 and 5 s, got {args.latency:g}")
            listener = MavlinkPoseListener(args.mavlink, geometry_from_config(args.cfg)).start()
        n = relay(args.rtsp, session, args.drone_id, codec=args.codec, width=args.width, height=args.height,
                  fps=args.fps, duration_s=args.duration, bitrate_bps=args.bitrate, jpeg_quality=args.quality,
                  pose=listener, latency_s=args.latency)
    except (VideoError, FileNotFoundError, ValueError) as e:  # TransportError is a ValueError
        print(f"gcs relay: {e}", file=sys.stderr)
        return 2
    finally:
        if listener is not None:
            listener.close()
        session.close()
    print(f"relayed {n} frames", file=sys.stderr)
    return 0
