"""What the web view shows, computed from the station's state: pure functions, no viser, no OpenCV.

`people_rows()` joins tracks, tags, postures, watch status and profiles into one row per person the
pilot can see (plus one per online watch whose wearer is out of view). Profile fields (name, age,
role) are copied only when the watch's profile says the wearer consented; otherwise the row carries
the watch ID alone.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from fusion.geodesy import geo_to_enu
from fusion.types import (
    CameraPose,
    GeoPoint,
    PostureEstimate,
    Tag,
    TrackSnapshot,
    VehicleState,
    WatchProfile,
    WatchStatus,
)

TagState = Literal["tagged", "tentative", "unknown", "out_of_view"]


@dataclass(frozen=True, slots=True, eq=False)
class PersonRow:
    """One person as the pilot sees them."""

    key: str  # the track id, or "watch:<id>" for a watch whose wearer is not in view
    track_id: str | None
    state: TagState
    watch_id: str | None
    confidence: float
    name: str | None  # only with consent
    age: int | None  # only with consent
    consent: bool
    posture: str  # one of POSTURE_LABELS
    posture_conf: float
    box_xyxy: tuple[float, float, float, float] | None
    keypoints: np.ndarray | None
    ground_en_m: tuple[float, float] | None
    last_seen_s: float | None  # station clock
    watch_online: bool | None
    watch_battery_pct: float

    @property
    def label(self) -> str:
        """The short text drawn next to a person: who the station believes this is."""
        if self.state == "unknown" or self.watch_id is None:
            return "UNKNOWN"
        who = self.name if self.name else self.watch_id
        if self.state == "tentative":
            return f"{who}?"
        return who


def _posture_of(est: PostureEstimate | None) -> tuple[str, float]:
    if est is None:
        return "unknown", 0.0
    conf = max(est.probs) if est.probs else (1.0 if est.posture != "unknown" else 0.0)
    return est.posture, float(conf)


def people_rows(
    tracks: Sequence[TrackSnapshot],
    tags: Mapping[str, Tag],
    postures: Mapping[str, PostureEstimate],
    watches: Mapping[str, WatchStatus],
    profiles: Mapping[str, WatchProfile],
    *,
    now_s: float,
    frame_arrival_s: float | None = None,
    watch_last_seen_s: Mapping[str, float] | None = None,
) -> list[PersonRow]:
    """Rows for the people table, overlays and 3D: visible tracks first (by id), then watches out of view.

    `postures` is keyed by video track id (and by watch id for watch-side postures, used for people
    out of view). `watch_last_seen_s` is when each watch was last tagged to a visible track.
    """
    rows: list[PersonRow] = []
    in_view: set[str] = set()
    seen_at = frame_arrival_s if frame_arrival_s is not None else now_s
    for tr in sorted(tracks, key=lambda t: _natural_key(t.track_id)):
        tag = tags.get(tr.track_id)
        state: TagState = tag.state if tag is not None else "unknown"
        watch_id = tag.watch_id if tag is not None and state != "unknown" else None
        if watch_id is None:
            state = "unknown"
        if watch_id is not None:
            in_view.add(watch_id)
        prof = profiles.get(watch_id) if watch_id else None
        consent = bool(prof and prof.consent)
        ws = watches.get(watch_id) if watch_id else None
        posture, pconf = _posture_of(postures.get(tr.track_id))
        rows.append(PersonRow(
            key=tr.track_id, track_id=tr.track_id, state=state, watch_id=watch_id,
            confidence=float(tag.confidence) if tag is not None else 0.0,
            name=prof.name if consent else None, age=prof.age if consent else None, consent=consent,
            posture=posture, posture_conf=pconf, box_xyxy=tr.box_xyxy, keypoints=tr.keypoints,
            ground_en_m=tr.ground_en_m,
            last_seen_s=seen_at,
            watch_online=ws.online if ws else None,
            watch_battery_pct=ws.battery_pct if ws else float("nan"),
        ))
    last_seen = watch_last_seen_s or {}
    for wid in sorted(watches, key=_natural_key):
        ws = watches[wid]
        if wid in in_view or not ws.online:
            continue
        prof = profiles.get(wid)
        consent = bool(prof and prof.consent)
        posture, pconf = _posture_of(postures.get(wid))
        rows.append(PersonRow(
            key=f"watch:{wid}", track_id=None, state="out_of_view", watch_id=wid, confidence=0.0,
            name=prof.name if consent else None, age=prof.age if consent else None, consent=consent,
            posture=posture, posture_conf=pconf, box_xyxy=None, keypoints=None, ground_en_m=None,
            last_seen_s=last_seen.get(wid), watch_online=ws.online, watch_battery_pct=ws.battery_pct,
        ))
    return rows


def _natural_key(s: str) -> tuple:
    """Sort "v2" before "v10"."""
    digits = "".join(ch for ch in s if ch.isdigit())
    return (s.rstrip("0123456789"), int(digits) if digits else -1, s)


def watches_online(watches: Mapping[str, WatchStatus]) -> tuple[int, int]:
    return sum(1 for w in watches.values() if w.online), len(watches)


# ------------------------------------------------------------------ geometry for the 3D scene


def drone_pose_en(vehicle: VehicleState, camera: CameraPose | None) -> tuple[float, float, float] | None:
    """Where to draw the drone: the camera pose when the frame has one, else telemetry relative to home."""
    if camera is not None:
        return camera.east_m, camera.north_m, camera.up_m
    if vehicle.position is not None and vehicle.home is not None:
        e, n = geo_to_enu(vehicle.home, vehicle.position.latitude_deg, vehicle.position.longitude_deg)
        return e, n, vehicle.relative_altitude_m
    return None


def camera_from_vehicle(vehicle: VehicleState, hfov_deg: float = 70.0) -> tuple[float, float, float]:
    """Camera yaw/pitch/roll from telemetry and gimbal when no frame carries a camera pose."""
    return (vehicle.yaw_deg + vehicle.gimbal_yaw_deg) % 360.0, vehicle.gimbal_pitch_deg, 0.0


def point_in_polygon(p: tuple[float, float], poly: Sequence[Sequence[float]]) -> bool:
    """Even-odd rule; `poly` is a list of (east, north) vertices."""
    x, y = p
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i][0], poly[i][1]
        x2, y2 = poly[(i + 1) % n][0], poly[(i + 1) % n][1]
        if (y1 > y) != (y2 > y):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if x < xc:
                inside = not inside
    return inside


def plan_geometry(plan, origin: GeoPoint) -> tuple[list[tuple[float, float, float]], list[list[tuple[float, float]]]]:
    """A mission plan's path (ENU waypoints) and no-go zones (its geofence's exclusion polygons).

    Duck-typed on drivers.vehicle.MissionPlan: `waypoints()` items with latitude_deg, longitude_deg,
    altitude_m (relative to home), and `extra["geoFence"]` as QGroundControl writes it.
    """
    path: list[tuple[float, float, float]] = []
    for item in plan.waypoints():
        if not (math.isfinite(item.latitude_deg) and math.isfinite(item.longitude_deg)):
            continue
        if item.latitude_deg == 0.0 and item.longitude_deg == 0.0:
            continue  # items without a position (takeoff at the current place, ...)
        e, n = geo_to_enu(origin, item.latitude_deg, item.longitude_deg)
        path.append((e, n, float(item.altitude_m)))
    zones: list[list[tuple[float, float]]] = []
    fence = (getattr(plan, "extra", None) or {}).get("geoFence") or {}
    for poly in fence.get("polygons", []) or []:
        if poly.get("inclusion", True):
            continue
        pts = [geo_to_enu(origin, float(lat), float(lon)) for lat, lon in poly.get("polygon", [])]
        if len(pts) >= 3:
            zones.append(pts)
    return path, zones
