"""QGroundControl `.plan` files (JSON, plan version 1 / mission version 2): import and export.

A plan made in QGroundControl flies here, and a plan saved here opens in QGroundControl. Simple items
map one to one onto `MissionItem`s (params 5-7 are latitude, longitude, altitude; `null` is NaN).
Complex items (survey, corridor scan, structure scan) are flattened to the simple items QGroundControl
stores with them, so they fly. The geofence and rally points are kept as they are, for export, and so are
the file's own mission items: a plan saved again writes its complex items back verbatim (QGroundControl
opens them as the survey it made, not as a heap of waypoints), followed by any items added since.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from drivers.vehicle import MissionItem, MissionPlan
from fusion.types import GeoPoint


class PlanError(ValueError):
    pass


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _json_num(v: float) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else v


def _simple(item: dict, where: str) -> MissionItem:
    try:
        params = item["params"]
        if len(params) != 7:
            raise PlanError(f"{where}: 'params' must have 7 entries, has {len(params)}")
        p = [_num(v) for v in params]
        return MissionItem(command=int(item["command"]), frame=int(item.get("frame", 3)),
                           params=(p[0], p[1], p[2], p[3]),
                           latitude_deg=0.0 if math.isnan(p[4]) else p[4],
                           longitude_deg=0.0 if math.isnan(p[5]) else p[5],
                           altitude_m=p[6], autocontinue=bool(item.get("autoContinue", True)))
    except PlanError:
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise PlanError(f"{where}: not a valid SimpleItem ({e})") from None


def plan_from_dict(doc: dict, where: str = "plan") -> MissionPlan:
    """A MissionPlan from a parsed .plan document; PlanError (never another exception) when it is not one."""
    try:
        return _plan_from_dict(doc, where)
    except PlanError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
        raise PlanError(f"{where}: malformed plan ({type(e).__name__}: {e})") from None


def _plan_from_dict(doc: dict, where: str) -> MissionPlan:
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError(f"{where}: not a QGroundControl plan (fileType must be 'Plan')")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise PlanError(f"{where}: no mission.items list")
    items: list[MissionItem] = []
    for i, raw in enumerate(mission["items"]):
        here = f"{where}: mission item {i + 1}"
        kind = raw.get("type") if isinstance(raw, dict) else None
        if kind == "SimpleItem":
            items.append(_simple(raw, here))
        elif kind == "ComplexItem":
            inner = (raw.get("TransectStyleComplexItem") or {}).get("Items") or raw.get("Items")
            if not inner:
                raise PlanError(f"{here}: complex item '{raw.get('complexItemType')}' has no stored items; "
                                f"open and save it in QGroundControl first")
            items.extend(_simple(s, f"{here} (inner)") for s in inner if s.get("type") == "SimpleItem")
        else:
            raise PlanError(f"{here}: unknown item type {kind!r}")
    home = mission.get("plannedHomePosition")
    home_pt = None
    if isinstance(home, list) and len(home) >= 2 and home[0] is not None:
        home_pt = GeoPoint(float(home[0]), float(home[1]), float(home[2]) if len(home) > 2 and home[2] is not None
                           else 0.0)
    kept = {k: doc[k] for k in ("geoFence", "rallyPoints") if k in doc}
    kept["qgc_mission"] = mission  # verbatim, for plan_to_dict
    return MissionPlan(items=tuple(items), home=home_pt, cruise_speed_m_s=float(mission.get("cruiseSpeed", 8.0)),
                       hover_speed_m_s=float(mission.get("hoverSpeed", 5.0)),
                       vehicle_type=int(mission.get("vehicleType", 2)),
                       firmware_type=int(mission.get("firmwareType", 12)),
                       extra=kept)


def load_plan(path: str | Path) -> MissionPlan:
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise PlanError(f"plan file not found: {p}") from None
    except json.JSONDecodeError as e:
        raise PlanError(f"{p}: not JSON ({e})") from None
    except UnicodeDecodeError as e:
        raise PlanError(f"{p}: not a text file ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise PlanError(f"{p}: cannot read ({e.strerror})") from None
    return plan_from_dict(doc, str(p))


def _same(a: MissionItem, b: MissionItem) -> bool:
    """Equal as a .plan stores them (NaN equals NaN: QGroundControl's null)."""
    def key(it: MissionItem) -> tuple:
        return (it.command, it.frame, it.autocontinue,
                tuple(_json_num(float(v)) for v in (*it.params, it.latitude_deg, it.longitude_deg, it.altitude_m)))
    return key(a) == key(b)


def _verbatim_prefix(plan: MissionPlan) -> tuple[list, int]:
    """The imported file's items, as they were, when the plan still starts with what they fly
    ([], 0 when it does not: then every item is written as a simple one)."""
    mission = plan.extra.get("qgc_mission")
    if not isinstance(mission, dict):
        return [], 0
    raw = mission.get("items") or []
    try:
        flown = _plan_from_dict({"fileType": "Plan", "mission": {"items": raw}}, "kept").items
    except (PlanError, KeyError, TypeError, ValueError, AttributeError):
        return [], 0
    if len(flown) > len(plan.items) or not all(_same(a, b) for a, b in zip(flown, plan.items)):
        return [], 0
    return list(raw), len(flown)


def _max_jump_id(items: list) -> int:
    best = 0
    for it in items:
        if isinstance(it, dict):
            if isinstance(it.get("doJumpId"), int):
                best = max(best, it["doJumpId"])
            for inner in ((it.get("TransectStyleComplexItem") or {}).get("Items") or it.get("Items") or []):
                if isinstance(inner, dict) and isinstance(inner.get("doJumpId"), int):
                    best = max(best, inner["doJumpId"])
    return best


def plan_to_dict(plan: MissionPlan) -> dict:
    items, done = _verbatim_prefix(plan)
    first_id = _max_jump_id(items) + 1
    for i, it in enumerate(plan.items[done:]):
        items.append({
            "AMSLAltAboveTerrain": None, "Altitude": _json_num(it.altitude_m),
            "AltitudeMode": 1 if it.frame == 3 else 2, "autoContinue": it.autocontinue,
            "command": it.command, "doJumpId": first_id + i, "frame": it.frame,
            "params": [_json_num(v) for v in it.params] + [it.latitude_deg, it.longitude_deg,
                                                            _json_num(it.altitude_m)],
            "type": "SimpleItem"})
    home = plan.home
    kept = plan.extra.get("qgc_mission")
    extra_keys = {k: v for k, v in kept.items() if k not in ("items", "plannedHomePosition", "cruiseSpeed",
                                                                "hoverSpeed", "vehicleType", "firmwareType",
                                                                "version")} if isinstance(kept, dict) else {}
    return {
        "fileType": "Plan",
        "geoFence": plan.extra.get("geoFence", {"circles": [], "polygons": [], "version": 2}),
        "groundStation": "AeroTag",
        "mission": {"cruiseSpeed": plan.cruise_speed_m_s, "firmwareType": plan.firmware_type,
                    "globalPlanAltitudeMode": 1, "hoverSpeed": plan.hover_speed_m_s, "items": items,
                    "plannedHomePosition": [home.latitude_deg, home.longitude_deg, home.absolute_altitude_m]
                    if home else [None, None, None],
                    "vehicleType": plan.vehicle_type, "version": 2, **extra_keys},
        "rallyPoints": plan.extra.get("rallyPoints", {"points": [], "version": 2}),
        "version": 1,
    }


def save_plan(plan: MissionPlan, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(plan_to_dict(plan), indent=4) + "\n")
    return p
