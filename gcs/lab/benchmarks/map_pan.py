"""Map panning: frames a second of the 2D map panel while the pilot pans, with 100 people on the map
and a 1-hour drone trail (7200 points), drawn and JPEG-encoded as the web view sends them
(ui.map.MapRenderer over the demo's orthophoto). Goal: >= 30 fps on one core.

    gcs bench map-pan [--seconds 5] [--people 100] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--people", type=int, default=100)
    p.add_argument("--out", default=None, help="write the figures as JSON here")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from fusion.types import GeoPoint
    from ui import overlay
    from ui.map import MapRenderer, camera_footprint, load_base
    from ui.model import PersonRow
    from ui.scene import SceneInput

    origin = GeoPoint(47.3977, 8.5456, 488.0)
    from missions import MAP_DIR

    ortho = MAP_DIR / "demo_field.jpg"
    base = load_base([str(ortho)] if ortho.is_file() else [], origin, half_m=150.0, size_px=1024)
    rng = np.random.default_rng(3)
    states = ("tagged", "tentative", "unknown")
    people = [PersonRow(key=f"v{i}", track_id=f"v{i}", state=states[i % 3], watch_id=f"w{i:02d}" if i % 3 != 2 else None,
                        confidence=0.9, name=None, age=None, consent=False, posture="walk", posture_conf=0.8,
                        box_xyxy=None, keypoints=None, ground_en_m=tuple(rng.uniform(-60, 60, 2)), last_seen_s=0.0,
                        watch_online=True, watch_battery_pct=80.0) for i in range(args.people)]
    trails = {p.key: [tuple(rng.uniform(-60, 60, 2)) for _ in range(50)] for p in people}
    t = np.arange(7200) * 0.5  # one hour at the layer's 0.5 s
    drone_trail = list(zip(80 * np.cos(t / 60), 80 * np.sin(t / 90)))
    s = SceneInput(drone_enu_m=(0.0, -20.0, 30.0), camera_ypr_deg=(10.0, -40.0, 0.0), people=people, trails=trails,
                   home_en_m=(0.0, 0.0), mission_enu_m=[(0, 0, 20), (40, 40, 20), (-40, 40, 20)],
                   no_go_zones_en_m=[[(-50, -50), (-30, -50), (-30, -30)]])
    r = MapRenderer((640, 480))
    fp = camera_footprint(s)
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < args.seconds:
        a = n * 0.05  # the pilot drags the map around in a circle
        img = r.render(base, s, center_en=(40 * math.cos(a), 40 * math.sin(a)), span_m=200.0, heading_deg=10.0,
                       drone_trail=drone_trail, footprint=fp)
        overlay.encode_jpeg(img[:, :, ::-1], 80)
        n += 1
    el, cpu = time.perf_counter() - t0, time.process_time() - c0
    # CPU seconds too: on a shared machine the wall clock counts the time others held the cores
    res = {"frames": n, "seconds": round(el, 2), "fps": round(n / el, 1), "cpu_s": round(cpu, 2),
           "fps_per_cpu_s": round(n / max(cpu, 1e-9), 1), "people": args.people,
           "trail_points": len(drone_trail), "size_px": [640, 480], "goal_fps": 30.0,
           "meets_goal": n / el >= 30.0}
    print(f"map panning: {res['fps']} fps ({n} frames drawn + JPEG-encoded in {res['seconds']} s; "
          f"{res['fps_per_cpu_s']} frames per CPU second), "
          f"{args.people} people, {len(drone_trail)}-point trail; goal >= 30 fps: "
          f"{'met' if res['meets_goal'] else 'NOT met'}")
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1))
    return 0
