"""The simulated vehicle's geofence and rally points: stored as the mission protocol carries them
(mission types FENCE and RALLY, items NAV_FENCE_* and NAV_RALLY_POINT) and enforced as PX4 does.

Enforcement (PX4's geofence, `GF_ACTION`): once the vehicle is flying and leaves every inclusion
area, enters an exclusion area, or goes further from home than `GF_MAX_HOR_DIST` / higher than
`GF_MAX_VER_DIST` (0 = no limit), it says so (STATUSTEXT "Geofence breached: ...", critical) and
acts: 0 none, 1 warning only, 2 Hold, 3 Return, 4 terminate (taken as Land here: the sim has no
free fall), 5 Land. It acts once per breach; back inside, a new breach acts again.

Return (PX4's `RTL_TYPE`, `rtl_destination`): where RTL and a mission's RTL item fly to and land,
chosen once when the return starts: 0 (PX4's default) and 3 the closest of home and the rally points,
1 the closest rally point (home when there is none), 2 home (PX4 then flies a mission's landing,
which the sim has not: home).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

MISSION_TYPE_FENCE, MISSION_TYPE_RALLY = 1, 2
NAV_FENCE_POLYGON_VERTEX_INCLUSION, NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5001, 5002
NAV_FENCE_CIRCLE_INCLUSION, NAV_FENCE_CIRCLE_EXCLUSION = 5003, 5004
GF_ACTIONS = {0: "none", 1: "warning", 2: "hold", 3: "return", 4: "terminate", 5: "land"}
RTL_TYPES = {0: "closest of home and rally points", 1: "closest rally point", 2: "home",
             3: "closest of home and rally points"}


def rtl_destination(e: float, n: float, rally_en: list[tuple[float, float]],
                    rtl_type: int) -> tuple[str, tuple[float, float]]:
    """(what it is, (east, north)) of the place a return from (e, n) goes to, home being (0, 0)."""
    spots = [(f"rally point {k}", p) for k, p in enumerate(rally_en, 1)]
    if rtl_type == 2 or not spots:
        return "home", (0.0, 0.0)
    if rtl_type != 1:
        spots.append(("home", (0.0, 0.0)))
    return min(spots, key=lambda s: math.hypot(s[1][0] - e, s[1][1] - n))


def _inside(poly: list[tuple[float, float]], e: float, n: float) -> bool:
    inside = False
    for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]):
        if (y0 > n) != (y1 > n) and e < x0 + (n - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


@dataclass
class FenceStore:
    """Items by mission type, as uploaded (each item: an object with command, params, x, y, z)."""

    items: dict[int, list] = field(default_factory=lambda: {MISSION_TYPE_FENCE: [], MISSION_TYPE_RALLY: []})
    breached: str | None = None  # why the vehicle is outside now, None while inside
    breaches: int = 0

    def shapes(self, to_enu) -> tuple[list, list]:
        """(polygons, circles) in local metres: polygons as (inclusion, [(e, n)]), circles (inclusion, e, n, r)."""
        polys, circles, i, fence = [], [], 0, self.items[MISSION_TYPE_FENCE]
        while i < len(fence):
            it = fence[i]
            if it.command in (NAV_FENCE_POLYGON_VERTEX_INCLUSION, NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
                count = max(int(it.params[0]), 1)
                verts = [to_enu(v.x / 1e7, v.y / 1e7) for v in fence[i:i + count]]
                polys.append((it.command == NAV_FENCE_POLYGON_VERTEX_INCLUSION, verts))
                i += count
                continue
            if it.command in (NAV_FENCE_CIRCLE_INCLUSION, NAV_FENCE_CIRCLE_EXCLUSION):
                e, n = to_enu(it.x / 1e7, it.y / 1e7)
                circles.append((it.command == NAV_FENCE_CIRCLE_INCLUSION, e, n, float(it.params[0])))
            i += 1
        return polys, circles

    def rally_en(self, to_enu) -> list[tuple[float, float]]:
        """The rally points in local metres, in upload order."""
        return [to_enu(it.x / 1e7, it.y / 1e7) for it in self.items[MISSION_TYPE_RALLY]]

    def violation(self, e: float, n: float, u: float, to_enu, max_hor_m: float, max_ver_m: float) -> str | None:
        """Why (e, n, u) breaks the fence, or None."""
        if max_hor_m > 0 and math.hypot(e, n) > max_hor_m:
            return f"{math.hypot(e, n):.0f} m from home, more than GF_MAX_HOR_DIST {max_hor_m:.0f} m"
        if max_ver_m > 0 and u > max_ver_m:
            return f"{u:.0f} m up, more than GF_MAX_VER_DIST {max_ver_m:.0f} m"
        polys, circles = self.shapes(to_enu)
        inclusions = ([(p, True) for inc, p in polys if inc]
                      + [((ce, cn, r), False) for inc, ce, cn, r in circles if inc])
        if inclusions and not any(_inside(s, e, n) if poly else math.hypot(e - s[0], n - s[1]) <= s[2]
                                  for s, poly in inclusions):
            return "outside the inclusion fence"
        for k, (inc, p) in enumerate(polys, 1):
            if not inc and _inside(p, e, n):
                return f"inside exclusion polygon {k}"
        for k, (inc, ce, cn, r) in enumerate(circles, 1):
            if not inc and math.hypot(e - ce, n - cn) <= r:
                return f"inside exclusion circle {k}"
        return None

    def check(self, e: float, n: float, u: float, to_enu, max_hor_m: float, max_ver_m: float) -> str | None:
        """The reason when the vehicle has just left the fence (once per breach), else None."""
        why = self.violation(e, n, u, to_enu, max_hor_m, max_ver_m)
        new = why is not None and self.breached is None
        self.breached = why
        if new:
            self.breaches += 1
        return why if new else None
