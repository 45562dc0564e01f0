"""Geofences as a plan holds them (QGroundControl's `geoFence`: inclusion/exclusion polygons and
circles) and rally points, checked before anything goes to a vehicle.

A polygon must close: at least three distinct vertices, an area, and edges that do not cross one
another (a bow tie has no inside a pilot can reason about, and PX4 would test it differently from
what the map shows). A fence that breaks any of these raises `FenceError` naming the polygon.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6378137.0


class FenceError(ValueError):
    """A geofence that cannot be uploaded; nothing was sent."""


@dataclass(frozen=True, slots=True)
class FencePolygon:
    points: tuple[tuple[float, float], ...]  # (latitude_deg, longitude_deg), not repeated at the end
    inclusion: bool = True


@dataclass(frozen=True, slots=True)
class FenceCircle:
    latitude_deg: float
    longitude_deg: float
    radius_m: float
    inclusion: bool = True


@dataclass(frozen=True, slots=True)
class RallyPoint:
    latitude_deg: float
    longitude_deg: float
    altitude_m: float  # relative to home


@dataclass(frozen=True, slots=True)
class Geofence:
    polygons: tuple[FencePolygon, ...] = ()
    circles: tuple[FenceCircle, ...] = ()
    rally: tuple[RallyPoint, ...] = ()

    @property
    def empty(self) -> bool:
        return not (self.polygons or self.circles)


def _local(points, lat0: float, lon0: float) -> list[tuple[float, float]]:
    c = math.cos(math.radians(lat0))
    return [(math.radians(lon - lon0) * EARTH_RADIUS_M * c, math.radians(lat - lat0) * EARTH_RADIUS_M)
            for lat, lon in points]


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _segments_cross(p1, p2, p3, p4) -> bool:
    d1, d2, d3, d4 = _cross(p3, p4, p1), _cross(p3, p4, p2), _cross(p1, p2, p3), _cross(p1, p2, p4)
    return (d1 > 0) != (d2 > 0) and (d3 > 0) != (d4 > 0) and 0 not in (d1, d2, d3, d4)


def check_polygon(points, *, label: str = "polygon") -> tuple[tuple[float, float], ...]:
    """The polygon's vertices (a repeated closing vertex dropped); FenceError when it does not close."""
    pts = [(float(la), float(lo)) for la, lo in points]
    if len(pts) >= 2 and pts[0] == pts[-1]:
        pts = pts[:-1]
    for la, lo in pts:
        if not (-90 <= la <= 90 and -180 <= lo <= 180) or la != la or lo != lo:
            raise FenceError(f"{label}: vertex ({la}, {lo}) is not a latitude/longitude")
    distinct = list(dict.fromkeys(pts))
    if len(distinct) < 3:
        raise FenceError(f"{label} does not close: it has {len(distinct)} distinct vertices, a fence needs at least 3")
    xy = _local(pts, *pts[0])
    n = len(xy)
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbouring edges share a vertex
            if _segments_cross(xy[i], xy[(i + 1) % n], xy[j], xy[(j + 1) % n]):
                raise FenceError(f"{label} does not close into one area: edge {i + 1} crosses edge {j + 1}")
    area = 0.5 * abs(sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(xy, xy[1:] + xy[:1])))
    if area < 1.0:
        raise FenceError(f"{label} does not close: its vertices lie on one line (area {area:.2f} m²)")
    return tuple(pts)


def fence_from_plan(doc: dict) -> Geofence:
    """The `geoFence` and `rallyPoints` of a QGroundControl plan (the whole plan dict, or its extra)."""
    gf = doc.get("geoFence") or {}
    polys, circles = [], []
    for k, p in enumerate(gf.get("polygons") or [], 1):
        label = f"{'inclusion' if p.get('inclusion', True) else 'exclusion'} polygon {k}"
        polys.append(FencePolygon(check_polygon(p.get("polygon") or [], label=label), bool(p.get("inclusion", True))))
    for k, c in enumerate(gf.get("circles") or [], 1):
        circ = c.get("circle") or {}
        center, radius = circ.get("center") or [None, None], circ.get("radius")
        try:
            lat, lon, r = float(center[0]), float(center[1]), float(radius)
        except (TypeError, ValueError, IndexError):
            raise FenceError(f"circle {k}: needs a center [lat, lon] and a radius") from None
        if not r > 0 or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise FenceError(f"circle {k}: radius {r} m or center ({lat}, {lon}) out of range")
        circles.append(FenceCircle(lat, lon, r, bool(c.get("inclusion", True))))
    rally = []
    for pt in (doc.get("rallyPoints") or {}).get("points") or []:
        rally.append(RallyPoint(float(pt[0]), float(pt[1]), float(pt[2]) if len(pt) > 2 else 0.0))
    return Geofence(tuple(polys), tuple(circles), tuple(rally))


def fence_to_plan(fence: Geofence) -> dict:
    """QGroundControl's `geoFence` and `rallyPoints` for a plan file."""
    return {"geoFence": {"version": 2,
                         "polygons": [{"inclusion": p.inclusion, "polygon": [list(v) for v in p.points], "version": 1}
                                      for p in fence.polygons],
                         "circles": [{"inclusion": c.inclusion, "version": 1,
                                      "circle": {"center": [c.latitude_deg, c.longitude_deg], "radius": c.radius_m}}
                                     for c in fence.circles]},
            "rallyPoints": {"version": 2,
                            "points": [[r.latitude_deg, r.longitude_deg, r.altitude_m] for r in fence.rally]}}
