"""`gcs watch-floor`: the supervisor station. Subscribes to every station's people and alerts over Zenoh
(aerotag/station/*/people, …/alerts, …/alive; drivers/station_link.py) and shows them on one map in
the read-only web view (ui/, role supervisor), or as a line a second with --headless.

A watch seen by two drones is one person (placed at the confidence-weighted mean of the two
stations' ground positions); untagged people stay one *unknown* per station and track. The web view
names a person when their watch's profile (asked for over Zenoh, as a station does) says the wearer
consented; the --headless lines show watch ids only (stdout ends up in log files, profiles must not).
Peer-to-peer: `--zenoh` names the stations' endpoints (or `--listen` one for them to connect to);
through a router: `--zenoh` names the router, `--mode client`.
"""
from __future__ import annotations

import argparse
import sys
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--zenoh", metavar="ENDPOINTS", default=None,
                   help="Zenoh endpoints to connect to, comma-separated (stations or a router)")
    p.add_argument("--listen", metavar="ENDPOINTS", default=None,
                   help="Zenoh endpoints to listen on, comma-separated (stations connect here)")
    p.add_argument("--mode", choices=("peer", "client", "router"), default="peer",
                   help="Zenoh mode of this session (default peer; router makes it the stations' router)")
    p.add_argument("--port", type=int, default=None, help="web view port (default: config web.supervisor_port, or 8081; 0 = any free port)")
    p.add_argument("--headless", action="store_true", help="no web view; print the merged picture each second")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="exit 0 after S seconds")
    p.add_argument("--stale", type=float, default=3.0, metavar="S",
                   help="leave a station off the map after S seconds of silence (default 3)")
    p.add_argument("--no-profiles", action="store_true",
                   help="do not ask the watches for their profiles (show watch ids, never names)")


def describe(floor) -> str:
    people = floor.people()
    ids = [p for p in people if p.watch_id]
    parts = [f"{p.watch_id}@{'+'.join(p.seen_by)}" for p in ids]
    return (f"stations {','.join(floor.stations()) or '-'}  people {len(people)} "
            f"({len(ids)} identified, {len(people) - len(ids)} unknown)  alerts {len(floor.open_alerts())}  "
            + " ".join(parts))


def view_state(floor, now_s: float):
    """The floor's picture as the web view's ViewState (people rows and their 3D positions, alerts)."""
    from dataclasses import replace

    from ui.model import PersonRow
    from ui.scene import SceneInput
    from ui.web import ViewState

    rows = []
    for p in floor.people():
        state = p.state if p.state in ("tagged", "tentative") else "unknown"
        prof = floor.profile(p.watch_id) if p.watch_id else None
        consent = bool(prof is not None and prof.consent)
        rows.append(PersonRow(key=p.key, track_id=p.seen_by[0] if p.seen_by else None, state=state,
                              watch_id=p.watch_id, confidence=p.confidence, name=p.name if consent else None,
                              age=p.age if consent else None, consent=consent,
                              posture="unknown", posture_conf=0.0, box_xyxy=None, keypoints=None,
                              ground_en_m=p.en_m, last_seen_s=now_s, watch_online=None,
                              watch_battery_pct=float("nan")))
    alerts = [replace(a, subject=f"{sid}:{a.subject}" if a.subject else sid, message=f"[{sid}] {a.message}")
              for sid, a in floor.open_alerts()]
    hud = f"watch floor  stations {', '.join(floor.stations()) or 'none yet'}  people {len(rows)}"
    return ViewState(now_s=now_s, rows=rows, alerts=alerts, scene=SceneInput(people=rows),
                     origin=floor.origin, hud=hud, overlay_key=hash(tuple((r.key, r.state) for r in rows)))


def run(args: argparse.Namespace) -> int:
    from drivers.zenoh_session import ZenohConfigError, endpoint_from_cli, make_config, open_session
    from drivers.station_link import Floor

    try:
        connect, listen = endpoint_from_cli(args.zenoh), endpoint_from_cli(args.listen)
        if not connect and not listen:
            print("gcs watch-floor: give --zenoh (stations or a router to connect to) or --listen", file=sys.stderr)
            return 2
        zcfg = (args.cfg or {}).get("zenoh", {}) if hasattr(args, "cfg") else {}
        session = open_session(make_config(mode=args.mode, connect=connect, listen=listen,
                                           tls=zcfg.get("tls") or None))
    except ZenohConfigError as e:
        print(f"gcs watch-floor: {e}", file=sys.stderr)
        return 2
    if args.duration is not None and args.duration <= 0:
        print("gcs watch-floor: --duration must be positive", file=sys.stderr)
        return 2
    floor = Floor(session, stale_s=args.stale, fetch_profiles=not args.no_profiles).start()
    view = None
    try:
        if not args.headless:
            from ui.roles import ExposureError
            from ui.web import WebView

            web = (args.cfg or {}).get("web", {}) if hasattr(args, "cfg") else {}
            configured = int(web.get("supervisor_port", -1))  # -1: the station's "next to the pilot's"
            port = args.port if args.port is not None else (configured if configured >= 0 else 8081)
            from ui.roles import role_secrets
            from ui.tls import TlsError, TlsFiles

            try:
                secrets = role_secrets(web)  # the floor is read-only: the supervisor's secret
                view = WebView(role="supervisor", host=str(web.get("host", "127.0.0.1")), port=port,
                               token=secrets.supervisor or secrets.pilot, title="AeroTag watch floor",
                               tls=TlsFiles(secrets.tls_cert, secrets.tls_key) if secrets.tls else None).start()
            except (ExposureError, TlsError) as e:
                print(f"gcs watch-floor: {e}", file=sys.stderr)
                return 2
            print(f"gcs watch-floor: {view.url}", flush=True)
        t0 = time.monotonic()
        next_line = t0
        while args.duration is None or time.monotonic() - t0 < args.duration:
            now = time.monotonic()
            if view is not None:
                view.render(view_state(floor, now))
            if now >= next_line:
                if args.headless:
                    print(f"t={now - t0:6.1f}s  {describe(floor)}", flush=True)
                next_line = now + 1.0
            time.sleep(0.25)
    except KeyboardInterrupt:
        pass
    finally:
        floor.close()
        if view is not None:
            view.stop()
        session.close()
    return 0
