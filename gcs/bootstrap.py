"""One place that wires a Station: `bootstrap(cfg, ...)` with overridable defaults (cosmicpython's way).

Each area adds its stages here; every collaborator can be passed in (a vehicle link, a simulated
vehicle, extra stages), so tests and the demo build the same station as the field does.
"""
from __future__ import annotations

import functools
import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from drivers.vehicle import VehicleLink, open_vehicle
from gcs.clock import StationClock
from gcs.station import Stage, Station

log = logging.getLogger("gcs.bootstrap")


def bootstrap(cfg: dict, *, vehicle: VehicleLink | None = None, sim: Any = None,
              clock: StationClock | None = None, status_line: bool = False, status_stream=None,
              flight_script: bool = False, duration_s: float | None = None, flight_path=None,
              record: bool | None = None, tlog_path: str | Path | None = None,
              web: bool = False, zenoh: bool | None = None, perception: str | None = None,
              discover_video: bool = False,
              truth: bool = False,
              extra_stages: Iterable[tuple[str, Stage]] = ()) -> Station:
    """Build the station.

    vehicle       the VehicleLink; default: the `vehicle.plugin` plugin on `vehicle.connect`
    sim           the in-process simulated vehicle, if any (station.ctx.sim_vehicle, for the world)
    status_line   print one status line a second (headless)
    flight_script fly take off - hover - land within `duration_s` (the demo's flight); with
                  `flight_path` (t -> point, e.g. a scenario's drone_at) fly that path meanwhile
    record        open a mission folder under `record.dir` (default: when `record.dir` is set); the
                  vehicle's tlog goes into it, unless `tlog_path` names one
    web           serve the pilot's and the supervisor's web views (`web.*` settings); the alerts
                  stage runs either way
    zenoh         the watch link and the drone's Zenoh video (`zenoh.*` settings; default: when
                  zenoh.connect or zenoh.listen names an endpoint; no Zenoh video when video.source is set)
    perception    "real" (the ONNX detector + tracker + MoveNet, gcs/stages/perception.py), "sim" (the
                  simulated perception on the in-process world, station.ctx.sim_world; `gcs demo
                  --perception sim` only) or "none"; default: "real" whenever there is a video path
                  (Zenoh video or video.source). With perception come the posture and fusion stages:
                  frame -> tracks -> posture -> tags
    discover_video with no video path: ask the vehicle's MAVLink camera for its stream
                  (VIDEO_STREAM_INFORMATION) and open it; perception then starts only once a stream
                  is found (gcs/stages/video_source.py default_video_stage; `gcs fly`'s default)
    truth         score tracks and tags against the simulated world's ground truth (Zenoh
                  aerotag/sim/<drone>/truth -> bus "truth", state.stats["truth"]; simulation only)
    extra_stages  (name, stage) pairs added last
    """
    from gcs.stages import vehicle as vehicle_stages

    station = Station(cfg, clock=clock)
    if sim is not None:
        station.ctx.sim_vehicle = sim
    if record is None:
        record = bool(cfg.get("record", {}).get("dir"))
    if record:
        from gcs.stages import record as record_stages

        record_stages.open_recorder(station)
        station.add_stage("record", record_stages.stage)
    if vehicle is None:
        v = cfg["vehicle"]
        vehicle = open_vehicle(v["plugin"], v["connect"],
                               tlog=tlog_path or station.ctx.tlog_path,
                               link_loss_s=float(v.get("link_loss_s", 3.0)),
                               command_timeout_s=float(v.get("command_timeout_s", 3.0)),
                               clock=station.clock.now,
                               **({"signing_key": v["signing_key"]} if v.get("signing_key") else {}))
    if hasattr(vehicle, "camera_geometry"):  # frames get their camera pose from this link's telemetry
        from drivers.vehicle_pose import geometry_from_config

        vehicle.camera_geometry = geometry_from_config(cfg)
    station.ctx.vehicle = vehicle
    station.add_stage("vehicle", vehicle_stages.stage)
    if status_line:
        station.add_stage("status", functools.partial(vehicle_stages.status_line_stage, stream=status_stream))
    if flight_script:
        station.add_stage("flight_script", functools.partial(vehicle_stages.flight_script_stage,
                                                             duration_s=duration_s, path=flight_path),
                          restart=False)
    from gcs.stages.alerts import alerts_stage

    station.add_stage("alerts", alerts_stage)
    if zenoh is None:
        zenoh = bool(cfg.get("zenoh", {}).get("connect") or cfg.get("zenoh", {}).get("listen"))
    video_path = bool(cfg.get("video", {}).get("source"))
    if video_path:
        from gcs.stages.video_source import DISCOVER, discovered_video_stage, video_source_stage

        station.add_stage("video_source", discovered_video_stage if cfg["video"]["source"] == DISCOVER
                          else video_source_stage)
    if zenoh:
        from gcs.stages.watches import watches_stage
        from gcs.stages.zenoh_video import zenoh_video_stage

        station.add_stage("watches", watches_stage)
        from gcs.stages.station_link import station_link_stage  # people and alerts for other stations

        station.add_stage("station_link", station_link_stage)
        if not cfg.get("video", {}).get("source"):
            station.add_stage("zenoh_video", zenoh_video_stage)
            video_path = True
    if discover_video and not video_path and hasattr(vehicle, "video_stream_uri"):
        # no video named: the vehicle's camera may name its stream; perception starts only if it does
        from gcs.stages.video_source import default_video_stage

        then = _perception_stages("real" if perception is None else perception)
        station.add_stage("video_discover", functools.partial(default_video_stage, then=then), restart=False)
        perception = "none"  # until the stream is found (default_video_stage says)
    if perception is None:
        perception = "real" if video_path else "none"
    for name, st in _perception_stages(perception):
        station.add_stage(name, st)
    station.ctx.perception_mode = perception
    if truth:
        from gcs.stages.sim_truth import truth_stage

        station.add_stage("truth", truth_stage)
    if web:
        from gcs.stages.web import web_stage

        station.add_stage("web", web_stage)
    for name, st in extra_stages:
        station.add_stage(name, st)
    return station


def _perception_stages(perception: str) -> list:
    if perception not in ("real", "sim", "none"):
        raise ValueError(f"perception '{perception}' is not one of real, sim, none")
    if perception == "none":
        return []
    from gcs.stages.fusion import fusion_stage
    from gcs.stages.posture import posture_stage

    if perception == "real":
        from gcs.stages.perception import perception_stage
    else:
        from gcs.stages.sim_truth import sim_perception_stage as perception_stage
    return [("perception", perception_stage), ("posture", posture_stage), ("fusion", fusion_stage)]
