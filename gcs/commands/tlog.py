"""`gcs tlog FILE`: a MAVLink telemetry log read into a timeline: duration, arm cycles, flight modes,
position extent. `gcs tlog --real` reads the real ArduCopter flight.tlog from the data cache."""
from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", nargs="?", help="a .tlog file (QGroundControl/MAVProxy/gcs fly --record)")
    p.add_argument("--real", action="store_true", help="the real ArduCopter flight.tlog (fetched into the cache)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--modes", action="store_true", help="list every mode change, not only the totals")


def _fmt_s(s: float | None) -> str:
    if s is None:
        return "   --   "
    m, sec = divmod(s, 60)
    return f"{int(m):3d}:{sec:04.1f}"


def run(args: argparse.Namespace) -> int:
    import json

    from drivers.tlog import TlogError, read_tlog

    if args.real:
        from drivers.datasets import DataError, flight_tlog

        try:
            path = flight_tlog()
        except DataError as e:
            print(f"gcs tlog: {e}")
            return 1
    elif args.file:
        path = args.file
    else:
        print("gcs tlog: name a .tlog file (or --real)")
        return 2
    try:
        tl = read_tlog(path)
    except TlogError as e:
        print(f"gcs tlog: {e}")
        return 1
    s = tl.summary()
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"{s['file']}")
    print(f"  duration   {_fmt_s(tl.duration_s)} (mm:ss)   {tl.messages} messages   {tl.autopilot}, "
          f"system {tl.vehicle_sysid}")
    print(f"  arm cycles {len(tl.arm_cycles)}")
    for i, c in enumerate(tl.arm_cycles, 1):
        print(f"    {i:2d}. armed {_fmt_s(c.t_arm_s)}  disarmed {_fmt_s(c.t_disarm_s)}  "
              f"({c.duration_s:.1f} s)" if c.duration_s is not None else f"    {i:2d}. armed {_fmt_s(c.t_arm_s)}  "
              f"(still armed at the end)")
    print(f"  modes      {len(tl.modes)} spans: " + ", ".join(f"{m} {v:.0f} s" for m, v in
                                                              sorted(tl.mode_totals().items(), key=lambda kv: -kv[1])))
    if args.modes:
        for m in tl.modes:
            print(f"    {_fmt_s(m.t_start_s)}  {m.mode:<12} {m.duration_s:7.1f} s")
    ext = tl.extent()
    if ext:
        print(f"  positions  {len(tl.t_s)} samples, lat {ext['lat_min']:.6f}..{ext['lat_max']:.6f}, "
              f"lon {ext['lon_min']:.6f}..{ext['lon_max']:.6f}")
        print(f"             extent {ext['north_south_m']:.0f} m N-S x {ext['east_west_m']:.0f} m E-W, "
              f"max {ext['rel_alt_max_m']:.1f} m above home")
    else:
        print("  positions  none (no GLOBAL_POSITION_INT with a 3D fix)")
    return 0
