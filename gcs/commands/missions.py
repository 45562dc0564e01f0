"""`gcs missions list|purge|retention|import-tlog|export|rerun|search`: manage recorded missions."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dir", metavar="ROOT", default=None,
                   help="the missions folder (default: config record.dir)")
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    sub.add_parser("list", help="one line per mission: id, start, duration, status, frames, watches, size")
    pp = sub.add_parser("purge", help="remove one person's data (profile, IMU, tags, postures) from missions "
                                      "and blur them in the stored video")
    pp.add_argument("mission", nargs="?", help="one mission folder (default: every mission under --dir)")
    pp.add_argument("--watch", metavar="ID", required=True, help="the watch whose data goes")
    pp.add_argument("--video", choices=("blur", "black"), default="blur",
                    help="how the wearer's boxes (every track tagged with the watch) are obscured in the "
                         "stored video frames (default: blur)")
    rp = sub.add_parser("retention", help="delete missions older than the retention period")
    rp.add_argument("--days", type=float, default=None, help="default: config record.retention_days")
    rp.add_argument("--dry-run", action="store_true", help="list what would go, delete nothing")
    ip = sub.add_parser("import-tlog", help="a telemetry-only mission from a MAVLink tlog")
    ip.add_argument("tlog", nargs="?", help="default: the real ArduCopter flight.tlog (fetched if needed)")
    ip.add_argument("--name", default=None, help="mission folder name")
    ep = sub.add_parser("export", help="exports of one mission (MOT tracks, CSV, GeoJSON, clip, HTML report)")
    ep.add_argument("mission")
    ep.add_argument("-o", "--out", default=None, help="output folder (default: MISSION/exports)")
    ep.add_argument("--what", nargs="*", default=None,
                    help="mot tags postures geojson clip report (default: all that apply)")
    ep.add_argument("--clip", nargs=2, type=float, metavar=("T0", "T1"), default=None,
                    help="time span of the annotated clip, mission seconds (default: the first 30 s of video)")
    fp = sub.add_parser("rerun", help="re-compute a mission's tags with a fusion method (stored beside the live ones)")
    fp.add_argument("mission")
    fp.add_argument("--method", required=True, help="a fusion method name (fusion.identity.METHODS)")
    fp.add_argument("--watch-model", metavar="ONNX", default=None,
                    help="re-classify the watch postures from the recorded IMU with this watch posture model first")
    fp.add_argument("--hindsight", action="store_true",
                    help="every tag of a track carries the tag the track ended with (what the whole track showed; "
                         "stored as METHOD+hindsight)")
    sp = sub.add_parser("search", help="where was a person, and when: intervals by watch id or name")
    sp.add_argument("mission")
    sp.add_argument("who", help="watch id or (consented) name")


def _root(args: argparse.Namespace) -> str:
    root = args.dir or args.cfg["record"]["dir"]
    if not root:
        raise SystemExit("gcs missions: give --dir ROOT or set record.dir in the configuration")
    return root


def _human_size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def run(args: argparse.Namespace) -> int:
    from gcs.recording.recorder import RecorderError

    try:
        return _run(args)
    except (RecorderError, ValueError, OSError) as e:
        print(f"gcs missions: {e}", file=sys.stderr)
        return 1


def _run(args: argparse.Namespace) -> int:
    from gcs.recording import missions

    if args.action == "list":
        infos = missions.list_missions(_root(args))
        if not infos:
            print("no missions")
        for i in infos:
            print(f"{i.mission_id:32s} {i.started_utc[:19]:19s} {i.duration_s / 60:6.1f} min  {i.status:18s} "
                  f"{i.frames:7d} frames  {len(i.watches):3d} watches  {i.alerts:4d} alerts  "
                  f"{_human_size(i.size_bytes):>9s}")
        return 0
    if args.action == "purge":
        targets = [args.mission] if args.mission else missions.mission_dirs(_root(args))
        for t in targets:
            r = missions.purge_watch(t, args.watch, video=args.video)
            print(f"{r.mission.name}: {r.rows_deleted} rows deleted, {r.rows_redacted} redacted, "
                  f"{r.files_deleted} export files deleted, {r.frames_obscured} video frames "
                  f"{'blurred' if args.video == 'blur' else 'blacked out'}")
        return 0
    if args.action == "retention":
        days = args.days if args.days is not None else float(args.cfg["record"]["retention_days"] or 0)
        if days <= 0:
            print("gcs missions: no retention period (give --days N or set record.retention_days)", file=sys.stderr)
            return 2
        gone = missions.apply_retention(_root(args), days, dry_run=args.dry_run)
        for p in gone:
            print(f"{'would delete' if args.dry_run else 'deleted'} {p.name}")
        print(f"{len(gone)} mission(s) older than {days:g} days")
        return 0
    if args.action == "import-tlog":
        tlog = args.tlog
        if tlog is None:
            from drivers.datasets import flight_tlog

            tlog = flight_tlog()
        print(missions.import_tlog(tlog, _root(args), name=args.name))
        return 0
    if args.action == "export":
        from gcs.recording.export import export_all

        for kind, path in export_all(args.mission, args.out, what=args.what, clip=args.clip).items():
            print(f"{kind}: {path}")
        return 0
    if args.action == "rerun":
        from gcs.recording.replay import rerun_fusion

        label = args.method if not args.watch_model else f"{args.method}+{Path(args.watch_model).name}"
        label += "+hindsight" if args.hindsight else ""
        if args.watch_model and not Path(args.watch_model).is_file():
            raise ValueError(f"no watch posture model at {args.watch_model}")
        steps = rerun_fusion(args.mission, args.method, watch_model=args.watch_model, hindsight=args.hindsight)
        print(f"{label}: {steps} steps re-computed; review with --method {label}")
        return 0
    if args.action == "search":
        from gcs.recording.replay import Mission

        with Mission.open(args.mission) as m:
            ids = m.find_watch(args.who)
            if not ids:
                print(f"nobody matching '{args.who}' in {m.path.name}")
                return 1
            for w in ids:
                spans = m.intervals(w)
                print(f"{w}: {len(spans)} interval(s)")
                for s in spans:
                    print(f"  {s.t0_s - m.t0_s:8.1f} s .. {s.t1_s - m.t0_s:8.1f} s  tracks {', '.join(s.track_ids)}")
        return 0
    return 2
