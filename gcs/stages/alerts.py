"""The alerts stage: what the pilot must not miss, raised once, numbered, acknowledged, logged.

Rules (`AlertRules`, evaluated a few times a second on the station's state and the posture stream):
  fall           a person's video posture (or their watch's) turns to "fall": who (name only with
                 consent), where (local metres and lat/lon), when. One alert per incident: not again
                 for the same person until they have been up for 30 s, not from the watch when the
                 video already raised it (and back), not again within 5 m and 30 s under a new track id.
  unknown_person a track with no watch match for `alerts.unknown_person_s` (default 10 s, longer than
                 the matcher needs to make up its mind); once per person, not again for the same
                 spot within 30 s (a tracker ID switch is not a second intruder).
  watch_offline  a watch that was online goes offline.
  link_lost      the drone link goes down (the vehicle stage may raise it too: deduplicated).
  no_go_zone     a person's ground position enters a polygon of `alerts.no_go_zones` (local ENU metres),
                 or an exclusion polygon of the geofence of station.ctx.mission_plan; re-armed when
                 they leave it.

`AlertBook` numbers every alert (its own and those other stages publish on "alert" with id 0),
drops duplicates (same kind and subject within `alerts.dedupe_s`), keeps `station.state.alerts`,
and applies "ack_alert" intents: the acknowledged Alert replaces the open one in the state, is
published on "alert_ack" and logged.
"""
from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence

from fusion.geodesy import enu_to_geo
from fusion.types import Alert, GeoPoint, Intent, PostureEstimate, StationState
from ui.model import plan_geometry, point_in_polygon

log = logging.getLogger("gcs.alerts")

MAX_ALERTS = 500
FALL_REARM_S = 30.0  # up again for less than this and down again: the same incident
FALL_SAME_SPOT_M = 5.0
UNKNOWN_SAME_SPOT_M = 5.0
UNKNOWN_SAME_SPOT_S = 30.0


class AlertBook:
    def __init__(self, alerts: list[Alert], *, dedupe_s: float = 5.0) -> None:
        self.alerts = alerts  # the station's list, kept in place
        self.dedupe_s = dedupe_s
        self._next_id = max((a.id for a in alerts), default=0) + 1
        self._last_by_key: dict[tuple[str, str], float] = {}

    @staticmethod
    def _key(a: Alert) -> tuple[str, str]:
        return (a.kind, "" if a.kind == "link_lost" else a.subject)

    def register(self, alert: Alert) -> Alert | None:
        """Number and keep `alert`; None when it duplicates a recent one."""
        key = self._key(alert)
        last = self._last_by_key.get(key)
        if last is not None and alert.t_s - last < self.dedupe_s:
            return None
        self._last_by_key[key] = alert.t_s
        numbered = dataclasses.replace(alert, id=self._next_id)
        self._next_id += 1
        self.alerts.append(numbered)
        if len(self.alerts) > MAX_ALERTS:  # drop the oldest acknowledged first
            acked = [i for i, a in enumerate(self.alerts) if a.acknowledged_s is not None]
            del self.alerts[acked[0] if acked else 0]
        log.warning("alert #%d %s: %s", numbered.id, numbered.kind, numbered.message)
        return numbered

    def acknowledge(self, alert_id: int, *, by: str, now_s: float) -> Alert | None:
        for i, a in enumerate(self.alerts):
            if a.id == alert_id:
                if a.acknowledged_s is not None:
                    return None
                acked = dataclasses.replace(a, acknowledged_s=now_s, acknowledged_by=by)
                self.alerts[i] = acked
                log.info("alert #%d %s acknowledged by %s", a.id, a.kind, by)
                return acked
        log.warning("ack for unknown alert #%s from %s", alert_id, by)
        return None


def _where(e: float, n: float, origin: GeoPoint | None) -> str:
    text = f"at E {e:.1f} m N {n:.1f} m"
    if origin is not None:
        g = enu_to_geo(origin, e, n)
        text += f" ({g.latitude_deg:.6f}, {g.longitude_deg:.6f})"
    return text


class AlertRules:
    def __init__(self, cfg_alerts: Mapping, *, no_go_zones: Sequence[Sequence[tuple[float, float]]] = ()) -> None:
        self.unknown_after_s = float(cfg_alerts.get("unknown_person_s", 10.0))
        self.fall_on = bool(cfg_alerts.get("fall", True))
        self.watch_offline_on = bool(cfg_alerts.get("watch_offline", True))
        self.zones = [list(map(tuple, z)) for z in cfg_alerts.get("no_go_zones", [])] + [list(z) for z in no_go_zones]
        self.postures: dict[str, PostureEstimate] = {}
        self._fallen: dict[str, float | None] = {}  # subject -> None while fallen, t when it stood up
        self._unknown_since: dict[str, float] = {}
        self._ever_tagged: set[str] = set()
        self._unknown_alerted: set[str] = set()
        self._unknown_spots: list[tuple[float, float, float]] = []
        self._fall_spots: list[tuple[float, float, float]] = []
        self._online: dict[str, bool] = {}
        self._connected: bool | None = None
        self._in_zone: set[tuple[str, int]] = set()

    def add_posture(self, p: PostureEstimate) -> None:
        self.postures[p.subject_id] = p

    def _who(self, st: StationState, watch_id: str | None, track_id: str | None) -> tuple[str, str]:
        """(subject, text) for a person: the name only when its wearer consented."""
        if watch_id:
            prof = st.profiles.get(watch_id)
            name = prof.name if prof is not None and prof.consent and prof.name else None
            return watch_id, f"{name} ({watch_id})" if name else f"wearer of {watch_id}"
        return track_id or "?", f"unknown person (track {track_id})"

    def step(self, st: StationState, now_s: float, *, extra_zones: Sequence = ()) -> list[Alert]:
        out: list[Alert] = []
        v = st.vehicle
        origin = (st.frame.camera.origin if st.frame is not None and st.frame.camera is not None
                  and st.frame.camera.origin is not None else v.home)
        # ---- link
        if self._connected is True and not v.connected:
            out.append(Alert(now_s, "link_lost", "Link to the drone lost", "vehicle", None, severity="critical"))
        if v.connected or self._connected is not None:  # armed once the link has been up
            self._connected = v.connected
        # ---- watches
        for wid, ws in st.watches.items():
            was = self._online.get(wid)
            if self.watch_offline_on and was is True and not ws.online:
                _, who = self._who(st, wid, None)
                out.append(Alert(now_s, "watch_offline", f"Watch {wid} went offline ({who})", wid))
            self._online[wid] = ws.online
        # ---- people
        zones = self.zones + [list(z) for z in extra_zones]
        visible = set()
        for tr in st.tracks:
            visible.add(tr.track_id)
            tag = st.tags.get(tr.track_id)
            wid = tag.watch_id if tag is not None and tag.state != "unknown" else None
            if wid is not None:
                self._ever_tagged.add(tr.track_id)
            subject, who = self._who(st, wid, tr.track_id)
            pos = tr.ground_en_m if tr.ground_en_m is not None and all(map(math.isfinite, tr.ground_en_m)) else None
            # fall (video side)
            if self.fall_on:
                p = self.postures.get(tr.track_id)
                fallen = p is not None and p.posture == "fall"
                out += self._fall_edge(subject, fallen, now_s, who, pos, origin,
                                       also=f"{wid}:watch" if wid else None)
            # unknown person
            if wid is None and tr.track_id not in self._ever_tagged:
                since = self._unknown_since.setdefault(tr.track_id, now_s)
                if now_s - since >= self.unknown_after_s and tr.track_id not in self._unknown_alerted:
                    self._unknown_alerted.add(tr.track_id)
                    if not self._recent_unknown_near(pos, now_s):
                        where = _where(*pos, origin) if pos else "in view"
                        out.append(Alert(now_s, "unknown_person",
                                         f"Person without a matched watch {where} (track {tr.track_id})",
                                         tr.track_id, pos))
                        if pos:
                            self._unknown_spots.append((now_s, pos[0], pos[1]))
            else:
                self._unknown_since.pop(tr.track_id, None)
            # no-go zones
            for zi, zone in enumerate(zones):
                if len(zone) < 3 or pos is None:
                    continue
                k = (subject, zi)
                if point_in_polygon(pos, zone):
                    if k not in self._in_zone:
                        self._in_zone.add(k)
                        out.append(Alert(now_s, "no_go_zone", f"{who} entered no-go zone {zi + 1} "
                                         f"{_where(*pos, origin)}", f"{subject}@zone{zi + 1}", pos,
                                         severity="critical"))
                else:
                    self._in_zone.discard(k)
        for tid in list(self._unknown_since):
            if tid not in visible:
                del self._unknown_since[tid]
        # ---- fall (watch side: the wearer may be out of view)
        if self.fall_on:
            for wid in st.watches:
                p = self.postures.get(wid)
                if p is None or p.src != "watch":
                    continue
                _, who = self._who(st, wid, None)
                out += self._fall_edge(f"{wid}:watch", p.posture == "fall", now_s, who + " (watch)", None, origin,
                                       also=wid)
        return out

    def _fall_edge(self, subject: str, fallen: bool, now_s: float, who: str, pos, origin,
                   *, also: str | None = None) -> list[Alert]:
        state = self._fallen.get(subject, now_s - FALL_REARM_S)
        if fallen:
            self._fallen[subject] = None
            if state is not None and now_s - state >= FALL_REARM_S - 1e-9:
                if also is not None and self._fallen.get(also, 0.0) is None:
                    return []  # the same person's fall already raised from the other side (video / watch)
                if self._recent_fall_near(pos, now_s):
                    return []  # the same fall under a new track id
                where = _where(*pos, origin) if pos else "(position unknown)"
                if pos:
                    self._fall_spots.append((now_s, pos[0], pos[1]))
                return [Alert(now_s, "fall", f"{who} fell {where}", subject, pos, severity="critical")]
            return []
        if state is None:
            self._fallen[subject] = now_s  # stood up: re-arms FALL_REARM_S later
        return []

    def _recent_fall_near(self, pos, now_s: float) -> bool:
        self._fall_spots = [s for s in self._fall_spots if now_s - s[0] < FALL_REARM_S]
        if pos is None:
            return False
        return any(math.hypot(pos[0] - e, pos[1] - n) < FALL_SAME_SPOT_M for _, e, n in self._fall_spots)

    def _recent_unknown_near(self, pos, now_s: float) -> bool:
        self._unknown_spots = [s for s in self._unknown_spots if now_s - s[0] < UNKNOWN_SAME_SPOT_S]
        if pos is None:
            return False
        return any(math.hypot(pos[0] - e, pos[1] - n) < UNKNOWN_SAME_SPOT_M for _, e, n in self._unknown_spots)


async def alerts_stage(station) -> None:
    cfg = station.cfg.get("alerts", {})
    book = AlertBook(station.state.alerts, dedupe_s=float(cfg.get("dedupe_s", 5.0)))
    rules = AlertRules(cfg)
    bus = station.bus
    alerts_in = bus.subscribe("alert")
    intents = bus.subscribe("intent")
    postures = bus.subscribe("posture")
    plan_seen, plan_zones = None, []
    try:
        while not station.stopping:
            now = station.clock.now()
            for a in alerts_in.drain():
                if a.id == 0:  # raised by another stage: number it
                    book.register(a)
            for p in postures.drain():
                rules.add_posture(p)
            for intent in intents.drain():
                if isinstance(intent, Intent) and intent.name == "ack_alert":
                    try:
                        aid = int(intent.args.get("id"))
                    except (TypeError, ValueError):
                        log.warning("ack_alert without a valid id from %s: %r", intent.origin, intent.args)
                        continue
                    acked = book.acknowledge(aid, by=intent.origin, now_s=now)
                    if acked is not None:
                        bus.publish("alert_ack", acked)
            extra = []
            plan = station.ctx.mission_plan
            origin = station.state.vehicle.home
            if plan is not None and origin is not None:
                if plan is not plan_seen:
                    try:
                        plan_zones = plan_geometry(plan, origin)[1]
                    except Exception:
                        log.exception("cannot read the mission plan's geofence")
                        plan_zones = []
                    plan_seen = plan
                extra += plan_zones
            for a in rules.step(station.state, now, extra_zones=extra):
                numbered = book.register(a)
                if numbered is not None:
                    bus.publish("alert", numbered)
            await asyncio.sleep(0.2)
    finally:
        alerts_in.close()
        intents.close()
        postures.close()
