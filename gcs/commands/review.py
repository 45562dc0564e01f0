"""`gcs review MISSION [--port 8080]`: post-flight review in the web view, with a timeline.

The page is the live web view (read-only: the supervisor's page, no controls) showing the station's
state as recorded at the playhead — the frame, tracks, the tags the station had then, telemetry,
alerts — plus the timeline panel (ui/review.py): play, pause, speed, scrub, jump to the previous or
next event or alert, find a person ("where was Alice, and when"), and re-run fusion with another
method from the fusion registry.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

log = logging.getLogger("gcs.review")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", help="a mission folder (one with mission.db)")
    p.add_argument("--port", type=int, default=None, help="web view port (default: config web.port; 0 = any free)")
    p.add_argument("--host", default=None, help="address to bind (default: config web.host, 127.0.0.1)")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="start at S seconds into the mission")
    p.add_argument("--play", action="store_true", help="start playing at once")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (0.25 .. 32)")
    p.add_argument("--method", default="live",
                   help="tags to show: 'live' (what the station had) or a method re-run earlier")
    p.add_argument("--rate", type=float, default=15.0, help="render rate, Hz")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="exit after S seconds")
    p.add_argument("--read-only", action="store_true",
                   help="change no byte of the mission (evidence): no recovery, migration or re-run; automatic when "
                        "the folder cannot be written")


def _found(path, query: str, read_only: bool = False):
    from gcs.recording.replay import Mission
    from ui.review import Found

    out = []
    with Mission.open(path, read_only=read_only) as m:  # its own connection: called from the web server's threads
        for w in m.find_watch(query):
            prof = m.profiles_at(m.t1_s).get(w)
            label = prof.name if prof is not None and prof.consent and prof.name else w
            spans = [(s.t0_s, s.t1_s, s.track_ids) for s in m.intervals(w)]
            out.append(Found(w, label, spans, m.posture_timeline(w)))
    return out


TRAIL_S = 30.0


def _refill_trails(builder, mission, t_s: float, method: str) -> None:
    """The people's ground trails up to t, as if the review had played the last TRAIL_S seconds."""
    from ui.model import people_rows

    for seq, ft in mission.frames_between(t_s - TRAIL_S, t_s, step_s=0.5):
        rows = people_rows(mission.tracks_of_frame(seq), mission.tags_at(ft, method=method), {}, {}, {}, now_s=ft)
        builder.trails.add(rows)


def run(args: argparse.Namespace) -> int:
    from gcs.recording.recorder import RecorderError
    from gcs.recording.replay import Mission, rerun_fusion

    try:
        mission = Mission.open(args.mission, read_only=args.read_only)
    except RecorderError as e:
        print(f"gcs review: {e}", file=sys.stderr)
        return 1
    if args.method not in mission.methods() and args.method != "live":
        print(f"gcs review: no tags from method '{args.method}' in this mission (have: "
              f"{', '.join(mission.methods()) or 'none'}); re-run it from the review page", file=sys.stderr)
        return 2
    from fusion.identity import METHODS
    from gcs.stages.web import ViewStateBuilder
    from ui.roles import ExposureError
    from ui.review import Event, Timeline
    from ui.web import FrameEncoder, WebView

    cfg_web = args.cfg["web"]
    info = mission.info()
    started_unix = info.started_unix
    clock0 = float(mission.meta("started_clock_s", "0") or 0)
    wall_offset = started_unix - clock0 if started_unix else 0.0
    encoder = FrameEncoder(width_px=int(cfg_web.get("video_width_px", 960)),
                           quality=int(cfg_web.get("jpeg_quality", 75)))
    from ui.roles import role_secrets
    from ui.tls import TlsError, TlsFiles

    try:
        host = args.host or cfg_web["host"]
        secrets = role_secrets({**cfg_web, "host": host})  # a reviewer is a supervisor: their secret
        view = WebView(role="supervisor", host=host,
                       port=int(cfg_web["port"] if args.port is None else args.port),
                       token=secrets.supervisor or secrets.pilot, encoder=encoder,
                       title=f"AeroTag review {info.mission_id}",
                       tls=TlsFiles(secrets.tls_cert, secrets.tls_key) if secrets.tls else None)
        view.start()
    except (ExposureError, TlsError, OSError) as e:
        print(f"gcs review: {e}", file=sys.stderr)
        return 2
    path = mission.path

    def rerun(method: str) -> str:
        t = time.monotonic()
        if mission.read_only:
            raise RuntimeError("read-only review: re-run fusion on a writable copy")
        steps = rerun_fusion(path, method)
        return f"{method}: {steps} steps re-computed in {time.monotonic() - t:.1f} s"

    def wall_of(t: float) -> str:
        return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(t + wall_offset)) if started_unix else ""

    events = [Event(e.t_s, e.kind, e.text) for e in mission.events()]
    methods = mission.methods() or ["live"]
    if args.method in methods:
        methods = [args.method] + [m for m in methods if m != args.method]
    timeline = Timeline(view.server.gui, t0_s=mission.t0_s, t1_s=mission.t1_s, events=events, methods=methods,
                        rerun_methods=tuple(METHODS), find=lambda q: _found(path, q, mission.read_only), rerun=rerun, wall_of=wall_of,
                        notes=[f"Privacy purge: {d}" for d in mission.purges()])
    from ui.raw_video_panel import add_raw_video

    add_raw_video(view.server.gui, path)  # the drone's own H.264, when the mission recorded it
    timeline.speed = max(0.25, min(32.0, args.speed))
    first = mission.frame_times()[:1]
    start = args.start if args.start else (float(first[0]) - mission.t0_s if len(first) else 0.0)
    timeline.seek(mission.t0_s + start)  # by default at the first frame: the video is what a reviewer wants
    if args.play:
        timeline.toggle()
    print(f"review of {info.mission_id} ({info.duration_s:.0f} s, {info.frames} frames, status {info.status}) "
          f"on {view.url}", flush=True)
    builder = ViewStateBuilder(hfov_deg=float(args.cfg["video"]["hfov_deg"]))
    seeks = -1
    refill_at = None  # after a jump: rebuild the 3D trails of the last TRAIL_S seconds, once the frame is out
    period = 1.0 / max(1.0, args.rate)
    t_end = time.monotonic() + args.duration if args.duration else None
    try:
        while t_end is None or time.monotonic() < t_end:
            t0 = time.monotonic()
            t = timeline.tick()
            if timeline.seeks != seeks:  # a jump: trails and fps counters start afresh
                seeks = timeline.seeks
                builder = ViewStateBuilder(hfov_deg=builder.hfov_deg)
                refill_at = t
            elif refill_at is not None:
                _refill_trails(builder, mission, refill_at, timeline.method)
                refill_at = None
            st = mission.state_at(t, method=timeline.method)
            builder.postures = mission.posture_estimates_at(t)
            vs = builder.build(st, now_s=t, wall_offset_s=wall_offset)
            vs.hud = f"REVIEW {vs.hud}  tags: {timeline.method}"
            view.render(vs)
            # sleep until the next frame is due, or until the reviewer jumps somewhere
            if timeline.changed.wait(max(0.0, period - (time.monotonic() - t0))):
                timeline.changed.clear()
    except KeyboardInterrupt:
        pass
    finally:
        view.stop()
        mission.close()
    return 0
