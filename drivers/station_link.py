"""Several stations over Zenoh: each publishes what it sees, a supervisor floor merges them.

Zenoh is the distributed engine (peer-to-peer or through routers); there is no AeroTag broker.

The wire protocol and the floor's Zenoh client; the station's side is the stage
gcs/stages/station_link.py. A station publishes under `aerotag/station/<id>/`:
  people   JSON, at most `people_hz` a second: the station's tracks with their tags and ground
           positions, and the ENU origin those positions are measured from (so another station or
           the floor can place them on its own map). Ids and confidences only, never profile data.
  alerts   JSON, one message per alert (and again when acknowledged).
  alive    a liveliness token: the floor knows when a station is gone.
(`aerotag/station/<id>/tags` is published by the watches stage, drivers.zenoh_watch.)

The floor (`Floor`, used by `gcs watch-floor`) subscribes to `aerotag/station/*/…` and keeps the latest
picture of every station; `people()` merges them on one map: a watch seen by two drones is one person
(its position the confidence-weighted mean of what the stations measured, `seen_by` naming them), and
a person nobody has tagged stays one *unknown* per station and track.

Names: the stations' messages carry ids only, so the floor asks each identified watch for its profile
itself, as a station does (`aerotag/watch/<id>/profile` queryable, decoded by
drivers.watch_protocol.decode_profile, which drops every personal field without `"consent": true`),
and follows the profile puts a watch sends when its wearer changes consent. A person gets a name and
age on the floor only while the watch's latest profile says they consented. Unanswered watches are
asked again after `profile_retry_s`. Nothing of a profile is logged.
"""
from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from drivers.watch_protocol import PROFILE_KEY, WATCH_ID_RE, ProtocolError, decode_profile, watch_id_from_key
from drivers.zenoh_session import undeclare_all
from fusion.geodesy import geo_to_enu
from fusion.types import Alert, GeoPoint, Tag, TrackSnapshot, WatchProfile

log = logging.getLogger("gcs.stages.station_link")

PEOPLE_KEY = "aerotag/station/{station_id}/people"
ALERTS_KEY = "aerotag/station/{station_id}/alerts"
ALIVE_KEY = "aerotag/station/{station_id}/alive"
PEOPLE_ALL = "aerotag/station/*/people"
ALERTS_ALL = "aerotag/station/*/alerts"
ALIVE_ALL = "aerotag/station/*/alive"
MAX_PAYLOAD = 256 * 1024


class StationLinkError(ValueError):
    """A station message that does not follow the format above."""


@dataclass(frozen=True, slots=True)
class SeenPerson:
    station_id: str
    track_id: str
    watch_id: str | None
    confidence: float
    state: str
    en_m: tuple[float, float] | None  # in the sending station's frame


@dataclass(frozen=True, slots=True)
class StationPicture:
    station_id: str
    t_s: float  # the sender's station clock
    origin: GeoPoint | None
    people: tuple[SeenPerson, ...]
    drone: GeoPoint | None = None
    received_s: float = 0.0  # the receiver's monotonic clock


@dataclass(frozen=True, slots=True)
class FloorPerson:
    """One person on the floor's map."""
    key: str  # "watch:<id>" for an identified person, "<station>/<track>" otherwise
    watch_id: str | None
    confidence: float
    state: str
    en_m: tuple[float, float] | None  # floor frame
    seen_by: tuple[str, ...]  # "<station>/<track>" for each sighting
    spread_m: float = 0.0  # how far apart the stations put them (0 for one sighting)
    name: str | None = None  # from the watch's profile, only while it says the wearer consented
    age: int | None = None  # likewise


# ------------------------------------------------------------------ wire format

def _finite(x: Any, what: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise StationLinkError(f"{what} must be a number, got {x!r}") from None
    if not math.isfinite(v):
        raise StationLinkError(f"{what} must be finite, got {x!r}")
    return v


def _geo(d: Any, what: str) -> GeoPoint | None:
    if d is None:
        return None
    if not isinstance(d, dict):
        raise StationLinkError(f"{what} must be an object with lat, lon, alt")
    lat, lon = _finite(d.get("lat"), f"{what}.lat"), _finite(d.get("lon"), f"{what}.lon")
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise StationLinkError(f"{what} is not a position on Earth ({lat}, {lon})")
    return GeoPoint(lat, lon, _finite(d.get("alt", 0.0), f"{what}.alt"))


def _geo_json(g: GeoPoint | None) -> dict | None:
    if g is None:
        return None
    return {"lat": g.latitude_deg, "lon": g.longitude_deg, "alt": g.absolute_altitude_m}


def encode_people(station_id: str, t_s: float, tracks: Iterable[TrackSnapshot], tags: dict[str, Tag],
                  origin: GeoPoint | None, drone: GeoPoint | None = None) -> bytes:
    people = []
    for tr in tracks:
        tag = tags.get(tr.track_id)
        en = tr.ground_en_m
        people.append({"track": tr.track_id,
                       "watch": tag.watch_id if tag is not None and tag.state != "unknown" else None,
                       "confidence": round(float(tag.confidence), 3) if tag is not None else 0.0,
                       "state": tag.state if tag is not None else "unknown",
                       "en": [round(float(en[0]), 3), round(float(en[1]), 3)] if en is not None else None})
    return json.dumps({"v": 1, "station_id": station_id, "t_s": round(float(t_s), 3),
                       "origin": _geo_json(origin), "drone": _geo_json(drone), "people": people},
                      separators=(",", ":")).encode()


def decode_people(payload: bytes | bytearray | memoryview, *, received_s: float = 0.0) -> StationPicture:
    if len(payload) > MAX_PAYLOAD:
        raise StationLinkError(f"people message of {len(payload)} bytes (limit {MAX_PAYLOAD})")
    try:
        d = json.loads(bytes(payload))
    except (ValueError, UnicodeDecodeError) as e:
        raise StationLinkError(f"people message is not JSON ({e})") from None
    if not isinstance(d, dict) or d.get("v") != 1:
        raise StationLinkError("people message: not a version 1 object")
    sid = d.get("station_id")
    if not isinstance(sid, str) or not sid:
        raise StationLinkError("people message: station_id must be a non-empty string")
    people = d.get("people")
    if not isinstance(people, list):
        raise StationLinkError("people message: people must be a list")
    out = []
    for i, p in enumerate(people):
        if not isinstance(p, dict) or not isinstance(p.get("track"), str):
            raise StationLinkError(f"people[{i}]: needs a track id")
        watch = p.get("watch")
        if watch is not None and not isinstance(watch, str):
            raise StationLinkError(f"people[{i}].watch must be a string or null")
        en = p.get("en")
        if en is not None:
            if not isinstance(en, list) or len(en) != 2:
                raise StationLinkError(f"people[{i}].en must be [east_m, north_m]")
            en = (_finite(en[0], f"people[{i}].en"), _finite(en[1], f"people[{i}].en"))
        state = p.get("state", "unknown")
        if state not in ("tagged", "tentative", "unknown"):
            raise StationLinkError(f"people[{i}].state {state!r} is not tagged, tentative or unknown")
        out.append(SeenPerson(sid, p["track"], watch, _finite(p.get("confidence", 0.0), f"people[{i}].confidence"),
                              state, en))
    return StationPicture(sid, _finite(d.get("t_s"), "t_s"), _geo(d.get("origin"), "origin"), tuple(out),
                          _geo(d.get("drone"), "drone"), received_s)


def encode_alert(station_id: str, a: Alert) -> bytes:
    return json.dumps({"v": 1, "station_id": station_id, "id": a.id, "t_s": a.t_s, "kind": a.kind,
                       "message": a.message, "subject": a.subject, "severity": a.severity,
                       "en": list(a.position_en_m) if a.position_en_m is not None else None,
                       "acknowledged_s": a.acknowledged_s, "acknowledged_by": a.acknowledged_by},
                      separators=(",", ":")).encode()


def decode_alert(payload: bytes | bytearray | memoryview) -> tuple[str, Alert]:
    if len(payload) > MAX_PAYLOAD:
        raise StationLinkError("alert message too large")
    try:
        d = json.loads(bytes(payload))
        sid = d["station_id"]
        if not isinstance(sid, str) or d.get("v") != 1:
            raise TypeError("station_id")
        en = d.get("en")
        a = Alert(t_s=_finite(d["t_s"], "t_s"), kind=str(d["kind"]), message=str(d.get("message", "")),
                  subject=str(d.get("subject", "")),
                  position_en_m=(_finite(en[0], "en"), _finite(en[1], "en")) if en is not None else None,
                  id=int(d.get("id", 0)), severity=d.get("severity", "warning"),
                  acknowledged_s=None if d.get("acknowledged_s") is None else _finite(d["acknowledged_s"], "ack"),
                  acknowledged_by=str(d.get("acknowledged_by", "")))
    except StationLinkError:
        raise
    except (ValueError, UnicodeDecodeError, KeyError, TypeError, IndexError) as e:
        raise StationLinkError(f"alert message is malformed ({type(e).__name__}: {e})") from None
    return sid, a


# ------------------------------------------------------------------ geometry

def en_between(en: tuple[float, float], src: GeoPoint | None, dst: GeoPoint | None) -> tuple[float, float]:
    """A ground point from one station's local ENU (origin `src`) to another's (origin `dst`)."""
    if src is None or dst is None:
        return en
    de, dn = geo_to_enu(dst, src.latitude_deg, src.longitude_deg)
    return en[0] + de, en[1] + dn


# ------------------------------------------------------------------ the floor

class Floor:
    """The merged picture of every station heard on a Zenoh session (thread-safe).

    `stale_s`: a station not heard from for this long is left off the map (its token gone: at once).
    `origin`: the floor's map origin; default: the first station's.
    `fetch_profiles`: ask identified watches for their profiles (names with consent); needs a session.
    """

    def __init__(self, session: Any = None, *, stale_s: float = 3.0, origin: GeoPoint | None = None,
                 clock=time.monotonic, fetch_profiles: bool = True, profile_timeout_s: float = 2.0,
                 profile_retry_s: float = 10.0) -> None:
        self.session = session
        self.stale_s = stale_s
        self.origin = origin
        self.clock = clock
        self._lock = threading.Lock()
        self.pictures: dict[str, StationPicture] = {}
        self.alerts: dict[tuple[str, int], Alert] = {}
        self.alive: set[str] = set()
        self.errors = 0
        self._handles: list[Any] = []
        self.fetch_profiles = fetch_profiles
        self.profile_timeout_s = profile_timeout_s
        self.profile_retry_s = profile_retry_s
        self.profiles: dict[str, WatchProfile] = {}  # as the watches answered (personal fields only with consent)
        self._asked: dict[str, float] = {}  # watch id -> when its profile was last asked for
        self._pending: set[str] = set()  # watch ids with a query in flight (one at a time per watch)
        self._pool = None
        self._closed = False

    def start(self) -> "Floor":
        s = self.session
        self._handles = [s.declare_subscriber(PEOPLE_ALL, self._on_people),
                         s.declare_subscriber(ALERTS_ALL, self._on_alert),
                         s.liveliness().declare_subscriber(ALIVE_ALL, self._on_alive, history=True)]
        if self.fetch_profiles:
            self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="floor-profile")
            self._handles.append(s.declare_subscriber(PROFILE_KEY.format(watch_id="*"), self._on_profile_put))
        return self

    def close(self) -> None:
        self._closed = True
        undeclare_all(self._handles)
        self._handles = []
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    # ---- profiles: names with consent

    def profile(self, watch_id: str) -> WatchProfile | None:
        with self._lock:
            return self.profiles.get(watch_id)

    def _want_profile(self, watch_id: str) -> None:
        if self._pool is None or self._closed or not WATCH_ID_RE.match(watch_id):
            return  # an id that is no valid watch id never goes into a key expression
        now = self.clock()
        with self._lock:
            if (watch_id in self.profiles or watch_id in self._pending
                    or now - self._asked.get(watch_id, -1e18) < self.profile_retry_s):
                return
            self._asked[watch_id] = now
            self._pending.add(watch_id)
        try:
            self._pool.submit(self._fetch_profile, watch_id)
        except RuntimeError:  # shut down meanwhile
            pass

    def _fetch_profile(self, watch_id: str) -> None:
        try:
            for reply in self.session.get(PROFILE_KEY.format(watch_id=watch_id), timeout=self.profile_timeout_s):
                if reply.ok is not None:
                    self._accept_profile(watch_id, reply.ok.payload.to_bytes())
                    return
        except Exception as e:  # noqa: BLE001  the session closing, a refused query: asked again later
            if not self._closed:
                log.debug("floor: profile query for %s failed: %s", watch_id, type(e).__name__)
        finally:
            with self._lock:
                self._pending.discard(watch_id)

    def _on_profile_put(self, sample: Any) -> None:
        wid = watch_id_from_key(str(sample.key_expr))
        if wid is not None:
            self._accept_profile(wid, sample.payload.to_bytes())

    def _accept_profile(self, watch_id: str, payload: bytes) -> None:
        try:
            p = decode_profile(payload, expected_id=watch_id)
        except ProtocolError as e:
            self._bad(f"aerotag/watch/{watch_id}/profile", StationLinkError(e.kind))  # no payload in the log
            return
        with self._lock:
            self.profiles[watch_id] = p

    def _on_people(self, sample: Any) -> None:
        try:
            pic = decode_people(sample.payload.to_bytes(), received_s=self.clock())
        except StationLinkError as e:
            self._bad(str(sample.key_expr), e)
            return
        if str(sample.key_expr) != PEOPLE_KEY.format(station_id=pic.station_id):
            self._bad(str(sample.key_expr), StationLinkError(f"station_id {pic.station_id!r} does not match the key"))
            return
        self.add(pic)

    def _on_alert(self, sample: Any) -> None:
        try:
            sid, a = decode_alert(sample.payload.to_bytes())
        except StationLinkError as e:
            self._bad(str(sample.key_expr), e)
            return
        with self._lock:
            self.alerts[(sid, a.id)] = a

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        parts = str(sample.key_expr).split("/")
        if len(parts) != 4:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(parts[2])
            else:
                self.alive.discard(parts[2])
                self.pictures.pop(parts[2], None)

    def _bad(self, key: str, e: Exception) -> None:
        with self._lock:
            self.errors += 1
            first = self.errors <= 5
        if first:
            log.warning("floor: bad message on %s: %s", key, e)

    def add(self, pic: StationPicture) -> None:
        with self._lock:
            if self.origin is None and pic.origin is not None:
                self.origin = pic.origin
            self.pictures[pic.station_id] = pic
        for sp in pic.people:
            if sp.watch_id is not None and sp.state != "unknown":
                self._want_profile(sp.watch_id)

    def stations(self) -> list[str]:
        now = self.clock()
        with self._lock:
            return sorted(s for s, p in self.pictures.items() if now - p.received_s <= self.stale_s)

    def open_alerts(self) -> list[tuple[str, Alert]]:
        with self._lock:
            return sorted(((s, a) for (s, _), a in self.alerts.items() if a.acknowledged_s is None),
                          key=lambda x: x[1].t_s)

    def people(self) -> list[FloorPerson]:
        """Everyone on one map: one entry per watch however many stations see it."""
        now = self.clock()
        with self._lock:
            pics = [p for p in self.pictures.values() if now - p.received_s <= self.stale_s]
            origin = self.origin
            profiles = dict(self.profiles)
        by_watch: dict[str, list[tuple[SeenPerson, tuple[float, float] | None]]] = {}
        out: list[FloorPerson] = []
        for pic in pics:
            for sp in pic.people:
                en = en_between(sp.en_m, pic.origin, origin) if sp.en_m is not None else None
                if sp.watch_id is not None and sp.state != "unknown":
                    by_watch.setdefault(sp.watch_id, []).append((sp, en))
                else:
                    out.append(FloorPerson(f"{sp.station_id}/{sp.track_id}", None, sp.confidence, "unknown", en,
                                           (f"{sp.station_id}/{sp.track_id}",)))
        for wid, seen in by_watch.items():
            placed = [(sp.confidence, en) for sp, en in seen if en is not None]
            en = None
            spread = 0.0
            if placed:
                w = sum(max(c, 1e-3) for c, _ in placed)
                en = (sum(max(c, 1e-3) * p[0] for c, p in placed) / w, sum(max(c, 1e-3) * p[1] for c, p in placed) / w)
                spread = max(math.dist(p, en) for _, p in placed)
            best = max(seen, key=lambda x: x[0].confidence)[0]
            state = "tagged" if any(sp.state == "tagged" for sp, _ in seen) else "tentative"
            prof = profiles.get(wid)
            consented = prof is not None and prof.consent
            out.append(FloorPerson(f"watch:{wid}", wid, best.confidence, state, en,
                                   tuple(sorted(f"{sp.station_id}/{sp.track_id}" for sp, _ in seen)), spread,
                                   prof.name if consented else None, prof.age if consented else None))
        return sorted(out, key=lambda p: p.key)


def people_message(station_id: str, t_s: float, people: Sequence[tuple[str, str | None, float, tuple[float, float] | None]],
                   origin: GeoPoint | None) -> bytes:
    """A people message from (track, watch, confidence, en) tuples (for simulators and tests)."""
    tracks = [TrackSnapshot(t, (0, 0, 1, 1), 1.0, 10, 10, 0, None, en) for t, _, _, en in people]
    tags = {t: Tag(t_s, t, w, c, "tagged" if w else "unknown") for t, w, c, _ in people}
    return encode_people(station_id, t_s, tracks, tags, origin)


__all__ = ["Floor", "FloorPerson", "StationPicture", "SeenPerson", "StationLinkError", "encode_people",
           "decode_people", "encode_alert", "decode_alert", "en_between", "people_message", "PEOPLE_KEY",
           "ALERTS_KEY", "ALIVE_KEY"]
