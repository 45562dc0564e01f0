"""What the station's stages share besides the bus and `station.state`: the services one stage opens
and others use, and the few flags the vehicle stage, the flight script and the web view agree on.

Each is a typed field, None (or empty) until the stage that owns it sets it; the owner is named in
the comment. A field nobody reads or writes shows as dead.
"""
from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    from drivers.sim.vehicle import SimVehicle
    from drivers.vehicle import MissionPlan, VehicleLink
    from fusion.identity_engine import FusionEngine
    from gcs.perception import Perception
    from gcs.recording.recorder import Recorder
    from gcs.stages.geometry import FramePoser
    from gcs.stages.sim_truth import TruthScore
    from gcs.vehicle_board import VehicleBoard
    from ui.web import WebView

PerceptionMode = Literal["real", "sim", "none"]


@dataclass
class StationContext:
    # services
    vehicle: VehicleLink | None = None  # bootstrap: the drone link the vehicle stage drives
    sim_vehicle: SimVehicle | None = None  # bootstrap: the in-process simulated vehicle, if any
    sim_world: Any = None  # gcs demo: the in-process ZenohWorld (simulated perception and truth use it)
    perception: Perception | None = None  # perception stage, while it runs (models loaded, subscribed)
    perception_mode: PerceptionMode = "none"  # bootstrap: which perception runs
    fusion: FusionEngine | None = None  # fusion stage
    web: dict[str, WebView] | None = None  # web stage, once serving: "pilot" and "supervisor" views
    truth_score: TruthScore | None = None  # truth stage (simulation only)
    frame_poser: FramePoser | None = None  # geometry: each frame's camera pose from the vehicle's telemetry
    zenoh: Any = None  # the station's shared Zenoh session (gcs/stages/_zenoh.py), or one a test opened
    zenoh_owned: bool = False  # _zenoh.py opened it, so closes it with its last user
    zenoh_users: int = 0
    # recording
    recorder: Recorder | None = None  # record.open_recorder
    record_error: str | None = None  # why recording could not start
    tlog_path: Path | None = None  # the mission folder's flight.tlog, for the drone link
    loop: asyncio.AbstractEventLoop | None = None  # the station's loop, for the recorder's callbacks
    # the mission and the pilot (vehicle stage, flight script, web view, alerts)
    mission_plan: MissionPlan | None = None  # the uploaded plan (its path and geofence are drawn)
    mission_enu_m: list[tuple[float, float, float]] = field(default_factory=list)  # its waypoints from home
    mission_uploaded: bool = False  # gcs fly --plan: the upload is done
    pilot_control: dict[str, Any] | None = None  # set once the pilot took over: t_s, reason, script
    script_name: str | None = None  # the flight script flying now
    flight_script: dict[str, Any] | None = None  # the flight script's outcome (took_off, landed, error, ...)
    flight_script_lock: asyncio.Lock | None = None
    follow: str | None = None  # the person (tag key or track id) the gimbal follows
    vehicle_board: VehicleBoard | None = None  # pilot commands: each page's latest command outcomes
    gimbal_controlled: bool = False  # the station took gimbal control (DO_GIMBAL_MANAGER_CONFIGURE)
