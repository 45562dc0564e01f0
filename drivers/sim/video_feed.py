"""A simulated drone camera feed over Zenoh: what a companion computer on the drone publishes.

Images come from a `FrameSource`: the real PETS09 video (`vtest`), or a test pattern (`pattern`)
whose top band encodes the frame number as 16 black/white blocks so a receiver can check that the
picture it decoded is the one the header names. The camera pose is a drone circling the field at
30 m with the gimbal at -60 deg, so every frame carries a pose that changes.

    python -m drivers.sim.video_feed --listen tcp/127.0.0.1:7448 --codec h264 --fps 15

prints `READY <drone_id> <stream_id>` once it publishes, and runs until killed or `--duration` ends.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np

from fusion.types import CameraIntrinsics, CameraPose

FrameSource = Callable[[int], np.ndarray]  # frame index -> BGR image
BLOCK_BITS = 16


def pattern_source(width: int = 1280, height: int = 720) -> FrameSource:
    """A moving gradient with the frame index in the top band (JPEG- and H.264-proof)."""
    yy, xx = np.mgrid[0:height, 0:width]
    base = np.stack([(xx * 255 // max(1, width - 1)), (yy * 255 // max(1, height - 1)),
                     ((xx + yy) % 256)], axis=2).astype(np.uint8)

    def source(i: int) -> np.ndarray:
        img = np.roll(base, 8 * i, axis=1)
        img[: height // 18] = 0
        bw = width // BLOCK_BITS
        for b in range(BLOCK_BITS):
            if (i >> b) & 1:
                img[: height // 18, b * bw:(b + 1) * bw] = 255
        return img

    return source


def read_pattern_index(image: np.ndarray) -> int:
    """The frame index a `pattern_source` image carries."""
    h, w = image.shape[:2]
    band = image[2: h // 18 - 2].mean(axis=(0, 2))
    bw = w // BLOCK_BITS
    return sum(1 << b for b in range(BLOCK_BITS) if band[b * bw + 4:(b + 1) * bw - 4].mean() > 127)


def vtest_source(width: int = 1280, height: int = 720, *, max_frames: int = 300) -> FrameSource:
    """The first `max_frames` of PETS09-S2L1 (vtest.avi), scaled to width x height, looped."""
    import cv2

    from drivers.datasets import vtest_avi

    cap = cv2.VideoCapture(str(vtest_avi()))
    frames = []
    while len(frames) < max_frames:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(cv2.resize(img, (width, height), interpolation=cv2.INTER_LINEAR))
    cap.release()
    if not frames:
        raise RuntimeError("vtest.avi gave no frames")
    return lambda i: frames[i % len(frames)]


def orbit_pose(t_s: float, intrinsics: CameraIntrinsics, *, radius_m: float = 20.0, up_m: float = 30.0,
               period_s: float = 120.0) -> CameraPose:
    """The camera of a drone circling the origin, looking at it from -60 deg."""
    a = 2 * math.pi * t_s / period_s
    yaw = (math.degrees(a) + 180.0) % 360.0  # facing the centre
    return CameraPose(t_s, radius_m * math.sin(a), radius_m * math.cos(a), up_m, yaw, -60.0, 0.0,
                      intrinsics=intrinsics)


def run_feed(publisher, source: FrameSource, *, fps: float, duration_s: float | None = None,
             stop: threading.Event | None = None, hfov_deg: float = 70.0) -> Iterator[int]:
    """Publish frames at `fps` in real time; yields each frame's index after it is sent."""
    stop = stop or threading.Event()
    intr = CameraIntrinsics.from_hfov(publisher.width, publisher.height, hfov_deg)
    t_start = time.monotonic()
    i = 0
    while not stop.is_set() and (duration_s is None or time.monotonic() - t_start < duration_s):
        t_cap = publisher.clock()
        pose = orbit_pose(time.monotonic() - t_start, intr)
        publisher.publish(source(i), t_capture_s=t_cap, camera=pose,
                          vehicle={"east_m": pose.east_m, "north_m": pose.north_m, "up_m": pose.up_m,
                                   "yaw_deg": pose.yaw_deg, "pitch_deg": 0.0, "roll_deg": 0.0},
                          gimbal={"pitch_deg": -60.0, "yaw_deg": 0.0, "roll_deg": 0.0})
        yield i
        i += 1
        delay = t_start + i / fps - time.monotonic()
        if delay > 0:
            stop.wait(delay)


def main(argv: list[str] | None = None) -> int:
    from drivers.zenoh_session import endpoint_from_cli, make_config, open_session
    from drivers.zenoh_video import VideoPublisher

    p = argparse.ArgumentParser(prog="python -m drivers.sim.video_feed", description=__doc__.splitlines()[0])
    p.add_argument("--listen", default="", help="Zenoh endpoint(s) to listen on")
    p.add_argument("--connect", default="", help="Zenoh endpoint(s) to connect to")
    p.add_argument("--drone-id", default="drone1")
    p.add_argument("--codec", default="jpeg", choices=("jpeg", "h264"))
    p.add_argument("--fps", type=float, default=15.0)
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--source", default="pattern", choices=("pattern", "vtest"))
    p.add_argument("--bitrate", type=int, default=2_500_000, help="H.264 bits/s (default 2.5 M)")
    p.add_argument("--quality", type=int, default=80, help="JPEG quality (default 80)")
    p.add_argument("--duration", type=float, default=None)
    a = p.parse_args(argv)
    try:
        session = open_session(make_config(listen=endpoint_from_cli(a.listen), connect=endpoint_from_cli(a.connect)))
        pub = VideoPublisher(session, a.drone_id, codec=a.codec, width=a.width, height=a.height, fps=a.fps,
                             jpeg_quality=a.quality, bitrate_bps=a.bitrate)
        source = pattern_source(a.width, a.height) if a.source == "pattern" else vtest_source(a.width, a.height)
    except ValueError as e:
        print(f"video feed: {e}", file=sys.stderr)
        return 2
    print(f"READY {a.drone_id} {pub.stream_id:08x}", flush=True)
    cpu0, t0, frames = time.process_time(), time.monotonic(), 0
    try:
        for _ in run_feed(pub, source, fps=a.fps, duration_s=a.duration):
            frames += 1
    except KeyboardInterrupt:
        pass
    finally:
        pub.close()
        session.close()
    wall = time.monotonic() - t0
    print("STATS " + json.dumps({"frames": frames, "wall_s": wall, "cpu_s": time.process_time() - cpu0,
                                 "bytes": pub.bytes_sent}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
