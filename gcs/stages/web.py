"""The web stage: serves the pilot's and the supervisor's pages and keeps them current.

Whenever a frame or a tracked frame arrives (and at least `web.rate_hz` times a second) it turns
`station.state` (plus the latest posture per track from the bus "posture") into one `ui.web.ViewState`
and hands it to both views off the event loop (overlay drawing and JPEG encoding take milliseconds).
Clicks come back from viser's threads as Intents and are published on the bus "intent" from the loop
thread.

The picture and its boxes come from one bus message: "tracks" carries each frame perception worked on
together with that frame's tracks, so a box is always drawn on the picture it was found in
(`ShownFrame`). The bare video ("frame") is shown, without boxes, only while no tracked frame comes:
no perception runs, or it is still loading its models, or it has stopped.

What it draws when present (the vehicle stage fills them):
  station.ctx.mission_plan   a drivers.vehicle.MissionPlan: its path, and its geofence's exclusion
                             polygons as no-go zones (a "mission_upload" intent seen on the bus sets it too)
  station.ctx.mission_enu_m  list of (east, north, up) waypoints, when there is no plan
It sets station.ctx.web = {"pilot": WebView, "supervisor": WebView} once serving.
"""
from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import sys
import time
from collections import deque

from fusion.geodesy import geo_to_enu
from fusion.types import Frame, PostureEstimate, StationState, TrackSnapshot
from gcs.stages.pilot_commands import board as vehicle_board
from ui.map import MapLayer
from ui.model import camera_from_vehicle, drone_pose_en, people_rows, plan_geometry, watches_online
from ui.roles import ControlLease, ExposureError, Presence, role_secrets
from ui.scene import SceneInput, TrailBook
from ui.tls import TlsError, TlsFiles
from ui.web import FrameEncoder, ViewState, WebView

log = logging.getLogger("gcs.stages.web")


class ShownFrame:
    """Which picture the video panel shows, and whose boxes are drawn on it.

    The newest tracked frame (bus "tracks": a frame with its own tracks) is shown while tracked frames
    keep coming, however late perception is; when none has come for `stale_s` on the station clock, the
    newest bare frame (bus "frame") is shown with no boxes, so the pilot never looks at a frozen picture
    nor at boxes drawn on a picture they were not found in.
    """

    def __init__(self, *, stale_s: float = 2.0) -> None:
        self.stale_s = stale_s
        self._bare: Frame | None = None
        self._tracked: tuple[Frame, list[TrackSnapshot]] | None = None
        self._tracked_at_s = -math.inf

    def bare(self, frame: Frame) -> None:
        self._bare = frame

    def tracked(self, pair: tuple[Frame, list[TrackSnapshot]], *, now_s: float) -> None:
        frame, tracks = pair
        if not isinstance(frame, Frame):
            raise TypeError(f"a tracked frame is a (Frame, [TrackSnapshot]) pair, got {type(frame).__name__}")
        self._tracked, self._tracked_at_s = (frame, list(tracks)), now_s

    def tracking(self, now_s: float) -> bool:
        """Tracked frames are what is shown (a new bare frame changes nothing on the page)."""
        return self._tracked is not None and now_s - self._tracked_at_s <= self.stale_s

    def now(self, now_s: float) -> tuple[Frame | None, list[TrackSnapshot]]:
        return self._tracked if self.tracking(now_s) else (self._bare, [])


class ViewStateBuilder:
    """Station state → ViewState, remembering what a single snapshot cannot say (trails, fps, last seen).

    `build` draws `st.tracks` on `st.frame`: give it a state whose tracks are that frame's (the web
    stage puts in the pair `ShownFrame` chose; the review, a recorded frame with its recorded tracks).
    """

    def __init__(self, *, hfov_deg: float = 70.0) -> None:
        self.hfov_deg = hfov_deg
        self.postures: dict[str, PostureEstimate] = {}
        self.trails = TrailBook()
        self.watch_last_seen_s: dict[str, float] = {}
        self._frame_times: deque[float] = deque(maxlen=64)
        self._last_seq: int | None = None
        self._last_tracks_id: int | None = None
        self._last_rows: list = []

    def add_posture(self, p: PostureEstimate) -> None:
        self.postures[p.subject_id] = p

    def build(self, st: StationState, *, now_s: float, wall_offset_s: float,
              mission_enu_m=(), no_go_zones_en_m=()) -> ViewState:
        frame = st.frame
        if frame is not None and frame.seq != self._last_seq:
            self._last_seq = frame.seq
            self._frame_times.append(now_s)
        while self._frame_times and now_s - self._frame_times[0] > 2.0:
            self._frame_times.popleft()
        fps = 0.0
        if len(self._frame_times) >= 2:
            span = self._frame_times[-1] - self._frame_times[0]
            fps = (len(self._frame_times) - 1) / span if span > 0 else 0.0
        if frame is None or now_s - frame.arrival_s > 2.0:
            fps = 0.0

        rows = people_rows(st.tracks, st.tags, self.postures, st.watches, st.profiles, now_s=now_s,
                           frame_arrival_s=frame.arrival_s if frame is not None else None,
                           watch_last_seen_s=self.watch_last_seen_s)
        if id(st.tracks) != self._last_tracks_id:  # a new tracker output: extend trails once per update
            self._last_tracks_id = id(st.tracks)
            self.trails.add(rows)
        for r in rows:
            if r.track_id is not None and r.watch_id is not None and r.state != "unknown":
                self.watch_last_seen_s[r.watch_id] = now_s

        v = st.vehicle
        camera = frame.camera if frame is not None else None
        origin = camera.origin if camera is not None and camera.origin is not None else v.home
        if camera is not None:
            ypr = (camera.yaw_deg, camera.pitch_deg, camera.roll_deg)
            intr = camera.intrinsics
            aspect = intr.width_px / intr.height_px if intr else 16 / 9
            hfov = self.hfov_deg
            if intr is not None:
                hfov = math.degrees(2 * math.atan(intr.width_px / 2 / intr.fx_px))
        else:
            ypr = camera_from_vehicle(v)
            aspect, hfov = 16 / 9, self.hfov_deg
        home_en = geo_to_enu(origin, v.home.latitude_deg, v.home.longitude_deg) if v.home is not None and origin is not None else None
        keys_now = {TrailBook.key_of(r) for r in rows}
        trails = {k: self.trails.get(k) for k in self.trails.keys() if k in keys_now}
        falls = [(a.id, a.position_en_m[0], a.position_en_m[1], a.subject or "", a.acknowledged_s is None)
                 for a in st.alerts if a.kind == "fall" and a.position_en_m is not None]
        scene = SceneInput(
            drone_enu_m=drone_pose_en(v, camera), camera_ypr_deg=ypr, hfov_deg=hfov, aspect=aspect,
            people=rows, trails=trails, falls=falls, home_en_m=home_en,
            mission_enu_m=list(mission_enu_m), no_go_zones_en_m=[list(z) for z in no_go_zones_en_m])
        clock = time.strftime("%H:%M:%S", time.localtime(now_s + wall_offset_s))
        hud = f"{clock}  {v.flight_mode}{'  ARMED' if v.armed else ''}  alt {v.relative_altitude_m:.1f} m"
        if frame is not None:
            hud += f"  frame {frame.seq}"
            if camera is None:  # said on the picture: no ground positions, fusion on postures alone
                hud += "  NO CAMERA GEOMETRY (postures only)"
        overlay_key = tuple((r.key, r.state, r.watch_id, round(r.confidence, 2), r.posture, r.box_xyxy, r.name)
                            for r in rows if r.box_xyxy is not None)
        return ViewState(now_s=now_s, wall_offset_s=wall_offset_s, vehicle=v, frame=frame, rows=rows,
                         overlay_key=hash(overlay_key),
                         alerts=list(st.alerts), video_fps=fps, watches_online=watches_online(st.watches),
                         scene=scene, origin=origin, hud=hud)


def _origin(frame: Frame | None, st: StationState):
    cam = frame.camera if frame is not None else None
    return cam.origin if cam is not None and cam.origin is not None else st.vehicle.home


def _plan_of(args: dict):
    if args.get("plan") is not None:
        return args["plan"]
    if args.get("path"):
        try:
            from drivers.qgc_plan import load_plan

            return load_plan(args["path"])
        except Exception as e:  # the vehicle stage reports the upload's own failure
            log.warning("cannot read mission plan %s: %s", args["path"], e)
    return None


def supervisor_port(cfg_web: dict, pilot_port: int) -> int:
    p = int(cfg_web.get("supervisor_port", -1))
    return pilot_port + 1 if p < 0 else p


def start_views(cfg_web: dict, emit, on_audit=None, cfg_map: dict | None = None) -> tuple[WebView, WebView]:
    """Start the pilot's and the supervisor's servers (raises ui.roles.ExposureError on unsafe settings,
    ui.tls.TlsError on an unusable certificate)."""
    presence, control = Presence(), ControlLease()  # both pages list the same people and holder
    encoder = FrameEncoder(width_px=int(cfg_web.get("video_width_px", 800)),
                           quality=int(cfg_web.get("jpeg_quality", 75)))
    secrets = role_secrets(cfg_web)  # each role its own secret; HTTPS beyond this machine
    tls = TlsFiles(secrets.tls_cert, secrets.tls_key) if secrets.tls else None
    host = str(cfg_web.get("host", "127.0.0.1"))
    scene_hz = float(cfg_web.get("scene_hz", 1.0))
    cfg_map = cfg_map or {}
    layer = MapLayer([str(p) for p in cfg_map.get("sources", [])], half_m=float(cfg_map.get("half_extent_m", 150.0)),
                     size_px=int(cfg_map.get("size_px", 1024)))
    pilot = WebView(role="pilot", host=host, port=int(cfg_web.get("port", 8080)), token=secrets.pilot, emit=emit,
                    presence=presence, encoder=encoder, scene_hz=scene_hz, control=control, tls=tls,
                    on_audit=on_audit, map_layer=layer, plans_dir=str(cfg_web.get("plans_dir", "missions/plans")),
                    gamepad_port=int(cfg_web.get("gamepad_port", 0)),
                    video_link=bool(cfg_web.get("video_link", True)), video_port=int(cfg_web.get("video_port", 0)))
    # validate both before binding anything
    supervisor = WebView(role="supervisor", host=host, port=0, token=secrets.supervisor, emit=emit,
                         presence=presence, encoder=encoder, scene_hz=scene_hz, control=control, tls=tls,
                         on_audit=on_audit, map_layer=layer, video_link=bool(cfg_web.get("video_link", True)),
                         video_port=int(cfg_web.get("supervisor_video_port", 0)))
    pilot.start()
    supervisor.requested_port = supervisor_port(cfg_web, pilot.port)
    try:
        supervisor.start()
    except BaseException:
        pilot.stop()
        raise
    return pilot, supervisor


async def _next_arrival(subs, timeout_s: float) -> None:
    """Until one of `subs` has an item (left queued for the caller) or `timeout_s` passes."""
    if any(not s.empty() for s in subs):
        return
    waits = [asyncio.ensure_future(s.wait()) for s in subs]
    try:
        await asyncio.wait(waits, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waits:
            w.cancel()


def _render_all(views: tuple[WebView, ...], vs: ViewState) -> None:
    for v in views:
        v.render(vs)


async def web_stage(station) -> None:
    cfg_web = station.cfg["web"]
    loop = asyncio.get_running_loop()

    def emit(intent) -> None:  # called from viser's threads
        log.info("intent %s %s from %s", intent.name, intent.args, intent.origin)
        loop.call_soon_threadsafe(station.bus.publish, "intent", intent)

    def on_audit(line: str) -> None:  # control changes and refusals: into the mission (record stage)
        loop.call_soon_threadsafe(station.bus.publish, "control", line)

    try:
        views = await asyncio.to_thread(start_views, cfg_web, emit, on_audit, station.cfg.get("map"))
    except (ExposureError, TlsError) as e:
        # a configuration error, not a crash to retry: say what to set and stop the station
        log.error("web view not started: %s", e)
        print(f"gcs: web view not started: {e}", file=sys.stderr)
        station.stop()
        return
    station.ctx.web = {"pilot": views[0], "supervisor": views[1]}
    views[0].vehicle_board = vehicle_board(station)
    builder = ViewStateBuilder(hfov_deg=float(station.cfg.get("video", {}).get("hfov_deg", 70.0)))
    postures = station.bus.subscribe("posture")
    frames = station.bus.subscribe("frame", policy="latest")
    tracked = station.bus.subscribe("tracks", policy="latest")
    intents = station.bus.subscribe("intent")
    shown = ShownFrame()
    plan_seen = None
    plan_path: list = []
    plan_zones: list = []
    period = 1.0 / max(1.0, float(cfg_web.get("rate_hz", 20.0)))
    zones_cfg = [list(map(tuple, z)) for z in station.cfg.get("alerts", {}).get("no_go_zones", [])]
    try:
        while not station.stopping:
            t0 = loop.time()
            for p in postures.drain():
                builder.add_posture(p)
            for f in frames.drain():
                shown.bare(f)
            for pair in tracked.drain():
                try:
                    shown.tracked(pair, now_s=station.clock.now())
                except (TypeError, ValueError):
                    log.warning("web: not a (frame, tracks) pair on bus \"tracks\": %r", type(pair).__name__)
            frame, tracks = shown.now(station.clock.now())
            for intent in intents.drain():
                if intent.name == "mission_upload":
                    station.ctx.mission_plan = _plan_of(intent.args) or station.ctx.mission_plan
            plan = station.ctx.mission_plan
            origin = _origin(frame, station.state)
            if plan is not None and origin is not None and plan is not plan_seen:
                try:
                    plan_path, plan_zones = plan_geometry(plan, origin)
                    plan_seen = plan
                except Exception:
                    log.exception("cannot draw the mission plan")
                    plan_seen = plan
            now = station.clock.now()
            vs = builder.build(dataclasses.replace(station.state, frame=frame, tracks=tracks),
                               now_s=now, wall_offset_s=time.time() - now,
                               mission_enu_m=plan_path or station.ctx.mission_enu_m,
                               no_go_zones_en_m=zones_cfg + plan_zones)
            await asyncio.to_thread(_render_all, views, vs)
            # next round: as soon as what is shown has a newer frame (video latency), at least every `period`
            await _next_arrival((tracked,) if shown.tracking(now) else (frames, tracked),
                                max(0.0, period - (loop.time() - t0)))
    finally:
        intents.close()
        tracked.close()
        frames.close()
        postures.close()
        station.ctx.web = None
        for v in views:
            await asyncio.to_thread(v.stop)
