"""Replay a recorded mission: the station's state as of any time t, from the mission database.

`Mission.open(path)` (recovers a mission a crash left open); `mission.state_at(t)` gives a
`fusion.types.StationState` — the frame shown at t, its tracks, the tags the station had, the latest
telemetry, the alerts raised so far, watches and profiles — the same type the live web view renders.
Every lookup is an indexed `ORDER BY t_s DESC LIMIT 1` (or a frame's rows), so seeking anywhere in a
long mission costs a few milliseconds plus one JPEG decode.
"""
from __future__ import annotations

import json
import os
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fusion.detect import box_iou
from fusion.types import (Alert, CameraIntrinsics, CameraPose, Frame, GeoPoint, ImuBatch, PostureEstimate,
                          StationState, Tag, TrackSnapshot, VehicleState, WatchProfile, WatchStatus)
from gcs.recording.recorder import (DB_NAME, LOCK_NAME, SCHEMA_VERSION, STATUS_RECORDING, VIDEO_DIR, MissionNotFound,
                          RecorderError, _meta_get, connect, is_live, recover)

# events a reviewer can jump between, besides alerts
EVENT_KINDS = ("alert", "mode", "armed", "event", "action")


@dataclass(frozen=True)
class MissionInfo:
    path: Path
    mission_id: str
    station_id: str
    status: str
    source: str
    started_utc: str
    started_unix: float
    t0_s: float
    t1_s: float
    frames: int
    telemetry: int
    watches: tuple[str, ...]
    alerts: int
    size_bytes: int

    @property
    def duration_s(self) -> float:
        return max(0.0, self.t1_s - self.t0_s)


@dataclass(frozen=True)
class Interval:
    t0_s: float
    t1_s: float
    track_ids: tuple[str, ...]


@dataclass(frozen=True)
class TimelineEvent:
    t_s: float
    kind: str
    text: str


def mission_span(con: sqlite3.Connection) -> tuple[float, float]:
    """(first, last) station time of anything a reviewer sees in the mission (0, 0 when empty)."""
    lo, hi = None, None
    for table in ("telemetry", "frames", "imu", "tag_sets", "postures", "alerts", "tracks"):
        a, b = con.execute(f"SELECT min(t_s), max(t_s) FROM {table}").fetchone()
        if a is not None:
            lo = a if lo is None else min(lo, a)
            hi = b if hi is None else max(hi, b)
    return (float(lo or 0.0), float(hi or 0.0))


def folder_size(path: Path) -> int:
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


class Mission:
    def __init__(self, path: Path, con: sqlite3.Connection) -> None:
        self.path = path
        self.con = con
        self._segments: dict[int, Any] = {}
        self.read_only = False
        self._t0, self._t1 = self._span()

    @classmethod
    def open(cls, path: str | Path, *, read_only: bool = False) -> "Mission":
        """Open a mission for review. `read_only` (automatic on a folder that cannot be written, e.g. an
        evidence copy on read-only media) changes no byte of it: no recovery, no migration, no re-run;
        SQLite opens the file as immutable, which is exact for a mission that was closed (its WAL is
        empty) and refused for one that was not."""
        path = Path(path)
        if not (path / DB_NAME).is_file():
            raise MissionNotFound(f"{path}: not a mission folder (no {DB_NAME})")
        if read_only or not os.access(path, os.W_OK):
            wal = path / (DB_NAME + "-wal")
            if wal.exists() and wal.stat().st_size > 0:
                raise RecorderError(f"{path.name} was not closed (its journal holds data): open it writable once "
                                    "to recover it, or review a copy")
            con = sqlite3.connect(f"file:{path / DB_NAME}?mode=ro&immutable=1", uri=True, check_same_thread=False)
            version = con.execute("PRAGMA user_version").fetchone()[0]
            if version != SCHEMA_VERSION:
                con.close()
                raise RecorderError(f"{path.name} has schema version {version}, this gcs reads {SCHEMA_VERSION} "
                                    "read-only; open a writable copy to migrate it")
            m = cls(path, con)
            m.read_only = True
            return m
        recover(path)  # a no-op unless a crash left it open
        return cls(path, connect(path / DB_NAME))

    def close(self) -> None:
        for f in self._segments.values():
            f.close()
        self._segments.clear()
        self.con.close()

    def __enter__(self) -> "Mission":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the whole mission

    def _span(self) -> tuple[float, float]:
        return mission_span(self.con)

    @property
    def t0_s(self) -> float:
        return self._t0

    @property
    def t1_s(self) -> float:
        return self._t1

    def meta(self, key: str, default: str = "") -> str:
        return _meta_get(self.con, key, default) or default

    def info(self) -> MissionInfo:
        q = self.con.execute
        watches = tuple(r[0] for r in q("SELECT DISTINCT watch_id FROM imu UNION SELECT DISTINCT watch_id FROM "
                                        "watch_status UNION SELECT DISTINCT watch_id FROM profiles ORDER BY 1"))
        status = self.meta("status")
        if status == STATUS_RECORDING and (self.path / LOCK_NAME).exists():
            status = "recording (live)"
        return MissionInfo(
            self.path, self.meta("mission_id", self.path.name), self.meta("station_id"), status,
            self.meta("source"), self.meta("started_utc"), float(self.meta("started_unix", "0") or 0),
            self._t0, self._t1, q("SELECT count(*) FROM frames").fetchone()[0],
            q("SELECT count(*) FROM telemetry").fetchone()[0], watches,
            q("SELECT count(*) FROM alerts").fetchone()[0], folder_size(self.path))

    def config(self) -> dict[str, Any]:
        return {k: json.loads(v) for k, v in self.con.execute("SELECT section, value FROM config")}

    def models(self) -> dict[str, tuple[str, str]]:
        return {n: (v, s) for n, v, s in self.con.execute("SELECT name, version, sha256 FROM models")}

    def methods(self) -> list[str]:
        return [r[0] for r in self.con.execute("SELECT DISTINCT method FROM tag_sets ORDER BY method != 'live', 1")]

    # ---- state at t

    def state_at(self, t_s: float, *, method: str = "live", decode: bool = True) -> StationState:
        st = StationState()
        st.vehicle = self.vehicle_at(t_s) or VehicleState()
        frame_row = self._frame_row(t_s)
        if frame_row is not None:
            st.frame = self._frame(frame_row, decode=decode)
            st.tracks = self.tracks_of_frame(frame_row[0])
        st.tags = self.tags_at(t_s, method=method)
        st.alerts = self.alerts_until(t_s)
        st.watches = self.watches_at(t_s)
        st.profiles = self.profiles_at(t_s)
        st.stats = {"t_s": t_s, "postures": self.postures_at(t_s),
                    "method": method, "mission": self.path.name}
        return st

    def vehicle_at(self, t_s: float) -> VehicleState | None:
        row = self.con.execute("SELECT * FROM telemetry WHERE t_s <= ? ORDER BY t_s DESC LIMIT 1",
                               (t_s,)).fetchone()
        return None if row is None else _vehicle(row)

    _FRAME_COLUMNS = "seq, t_s, t_capture_s, arrival_s, segment, offset, length, camera, width_px, height_px"

    def _frame_row(self, t_s: float):
        return self.con.execute(f"SELECT {self._FRAME_COLUMNS} FROM frames WHERE t_s <= ? ORDER BY t_s DESC LIMIT 1",
                                (t_s,)).fetchone()

    def frame_at(self, t_s: float) -> Frame | None:
        row = self._frame_row(t_s)
        return None if row is None else self._frame(row)

    def frame_by_seq(self, seq: int) -> Frame | None:
        row = self.con.execute(f"SELECT {self._FRAME_COLUMNS} FROM frames WHERE seq = ?", (seq,)).fetchone()
        return None if row is None else self._frame(row)

    def jpeg_at(self, t_s: float) -> tuple[int, float, bytes] | None:
        row = self._frame_row(t_s)
        return None if row is None else (row[0], row[1], self._read(row[4], row[5], row[6]))

    def _read(self, segment: int, offset: int, length: int) -> bytes:
        f = self._segments.get(segment)
        if f is None:
            f = self._segments[segment] = open(self.path / VIDEO_DIR / f"{segment:06d}.mjpg", "rb")
        f.seek(offset)
        return f.read(length)

    def _frame(self, row, *, decode: bool = True) -> Frame:
        seq, t_s, t_cap, arrival, segment, offset, length, camera, w, h = row
        data = self._read(segment, offset, length)
        if decode:
            import cv2

            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise RecorderError(f"{self.path.name}: frame {seq} does not decode (segment {segment} damaged?)")
            if w and h and image.shape[:2] != (h, w):  # stored smaller: back to the size boxes are measured in
                image = cv2.resize(image, (w, h), interpolation=cv2.INTER_LINEAR)
        else:
            image = np.frombuffer(data, np.uint8)
        return Frame(seq, t_cap or 0.0, arrival or t_s, image, _camera(camera))

    def frames_between(self, t0_s: float, t1_s: float, *, step_s: float = 0.0) -> list[tuple[int, float]]:
        """(seq, t_s) of the frames in [t0, t1], at most one per `step_s`."""
        out: list[tuple[int, float]] = []
        for seq, t in self.con.execute("SELECT seq, t_s FROM frames WHERE t_s >= ? AND t_s <= ? ORDER BY t_s",
                                       (t0_s, t1_s)):
            if not out or t - out[-1][1] >= step_s:
                out.append((seq, t))
        return out

    def frame_times(self) -> np.ndarray:
        return np.array([r[0] for r in self.con.execute("SELECT t_s FROM frames ORDER BY t_s")], float)

    def tracks_of_frame(self, seq: int) -> list[TrackSnapshot]:
        kps = {tid: np.frombuffer(b, "<f4").reshape(-1, 3).copy()
               for tid, b in self.con.execute("SELECT track_id, keypoints FROM skeletons WHERE frame_seq = ?",
                                              (seq,))}
        out = []
        for tid, x1, y1, x2, y2, score, age, hits, tsu, e, n in self.con.execute(
                "SELECT track_id, x1, y1, x2, y2, score, age_frames, hits, time_since_update, east_m, north_m "
                "FROM tracks WHERE frame_seq = ?", (seq,)):
            out.append(TrackSnapshot(tid, (x1, y1, x2, y2), score, age, hits, tsu, kps.get(tid),
                                     None if e is None else (e, n)))
        return out

    def tags_at(self, t_s: float, *, method: str = "live") -> dict[str, Tag]:
        row = self.con.execute("SELECT id FROM tag_sets WHERE method = ? AND t_s <= ? ORDER BY t_s DESC LIMIT 1",
                               (method, t_s)).fetchone()
        if row is None:
            return {}
        return {tr: Tag(tt, tr, w, c, st) for tt, tr, w, c, st in self.con.execute(
            "SELECT t_s, track_id, watch_id, confidence, state FROM tags WHERE set_id = ?", (row[0],))}

    def alerts_until(self, t_s: float) -> list[Alert]:
        """The alerts raised up to t, each with its acknowledgement if it was acknowledged by t."""
        acks = {(round(ta or 0.0, 6), k, s or ""): (t, by) for t, by, ta, k, s in self.con.execute(
            "SELECT t_s, origin, t_alert_s, kind, subject FROM acks WHERE t_s <= ? ORDER BY t_s DESC", (t_s,))}
        out = []
        for i, t, ta, k, m, s, e, n, sev in self.con.execute(
                "SELECT CASE WHEN live_id > 0 THEN live_id ELSE id END, t_s, t_alert_s, kind, message, subject, "
                "east_m, north_m, severity FROM alerts "
                "WHERE t_s <= ? ORDER BY t_s", (t_s,)):
            t_alert = ta if ta is not None else t
            ack = acks.get((round(t_alert, 6), k, s or ""))
            out.append(Alert(t_alert, k, m or "", s or "", None if e is None else (e, n), i or 0, sev or "warning",
                             ack[0] if ack else None, ack[1] if ack else ""))
        return out

    def watches_at(self, t_s: float) -> dict[str, WatchStatus]:
        out = {}
        for w, on, seen, bat in self.con.execute(
                "SELECT watch_id, online, last_seen_s, battery_pct FROM watch_status AS a WHERE t_s = "
                "(SELECT max(t_s) FROM watch_status AS b WHERE b.watch_id = a.watch_id AND b.t_s <= ?)", (t_s,)):
            out[w] = WatchStatus(w, bool(on), seen or 0.0, float("nan") if bat is None else bat)
        return out

    def profiles_at(self, t_s: float) -> dict[str, WatchProfile]:
        out = {}
        for w, c, name, age, role in self.con.execute(
                "SELECT watch_id, consent, name, age, role FROM profiles AS a WHERE t_s = "
                "(SELECT max(t_s) FROM profiles AS b WHERE b.watch_id = a.watch_id AND b.t_s <= ?)", (t_s,)):
            out[w] = WatchProfile(w, bool(c), name, age, role)
        return out

    def posture_estimates_at(self, t_s: float, *, horizon_s: float = 5.0) -> dict[str, PostureEstimate]:
        """Latest PostureEstimate of each subject in the last `horizon_s` seconds (what the web view draws)."""
        out = {}
        for subj, src, tsrc, post, probs, _ in self.con.execute(
                "SELECT subject_id, src, t_source_s, posture, probs, max(t_s) FROM postures WHERE t_s <= ? AND "
                "t_s > ? GROUP BY subject_id", (t_s, t_s - horizon_s)):
            out[subj] = PostureEstimate(tsrc if tsrc is not None else t_s, src, subj, post,
                                        tuple(json.loads(probs)) if probs else ())
        return out

    def postures_at(self, t_s: float, *, horizon_s: float = 5.0) -> dict[str, str]:
        """Latest posture of each subject (track or watch) in the last `horizon_s` seconds."""
        rows = self.con.execute(
            "SELECT subject_id, posture, max(t_s) FROM postures WHERE t_s <= ? AND t_s > ? GROUP BY subject_id",
            (t_s, t_s - horizon_s))
        return {s: p for s, p, _ in rows}

    # ---- timelines and search

    def events(self) -> list[TimelineEvent]:
        """Everything a reviewer may jump to, in time order: alerts, mode and arming changes, recorder
        events (start, crash, disk full), operator actions."""
        out = [TimelineEvent(t, "alert", f"{k}: {m}") for t, k, m in
               self.con.execute("SELECT t_s, kind, message FROM alerts")]
        out += [TimelineEvent(t, "event", f"{k}: {d}") for t, k, d in
                self.con.execute("SELECT t_s, kind, detail FROM events")]
        out += [TimelineEvent(t, "action", f"{n} {a}") for t, n, a in
                self.con.execute("SELECT t_s, name, args FROM actions")]
        prev_mode = prev_armed = None
        for t, mode, armed in self.con.execute("SELECT t_s, flight_mode, armed FROM telemetry ORDER BY t_s"):
            if mode != prev_mode:
                if prev_mode is not None:
                    out.append(TimelineEvent(t, "mode", f"mode {prev_mode} -> {mode}"))
                prev_mode = mode
            if armed != prev_armed:
                if prev_armed is not None:
                    out.append(TimelineEvent(t, "armed", "armed" if armed else "disarmed"))
                prev_armed = armed
        return sorted(out, key=lambda e: e.t_s)

    def next_event(self, t_s: float, *, kinds: tuple[str, ...] = EVENT_KINDS,
                   events: list[TimelineEvent] | None = None) -> TimelineEvent | None:
        for e in events if events is not None else self.events():
            if e.t_s > t_s + 1e-6 and e.kind in kinds:
                return e
        return None

    def purges(self) -> list[str]:
        """The audit lines of the privacy purges done on this mission (gcs/recording/missions.py), oldest first."""
        return [r[0] for r in self.con.execute("SELECT detail FROM events WHERE kind = 'purge' ORDER BY id")]

    def find_watch(self, query: str) -> list[str]:
        """Watch ids whose id, or profile name (consented profiles only), matches `query` (case-insensitive)."""
        q = query.strip().lower()
        ids = {r[0] for r in self.con.execute(
            "SELECT DISTINCT watch_id FROM profiles WHERE consent = 1 AND lower(name) LIKE ?", (f"%{q}%",))}
        ids |= {r[0] for r in self.con.execute(
            "SELECT DISTINCT watch_id FROM tags WHERE lower(watch_id) = ?", (q,))}
        ids |= {r[0] for r in self.con.execute("SELECT DISTINCT watch_id FROM imu WHERE lower(watch_id) = ?", (q,))}
        return sorted(ids)

    def intervals(self, watch_id: str, *, method: str = "live", gap_s: float = 2.0,
                  states: tuple[str, ...] = ("tagged",)) -> list[Interval]:
        """When the station had `watch_id` tagged on someone in view: merged intervals (gaps under
        `gap_s` closed) with the track ids it was on."""
        marks = ",".join("?" * len(states))
        rows = self.con.execute(
            f"SELECT s.t_s, t.track_id FROM tags AS t JOIN tag_sets AS s ON s.id = t.set_id WHERE t.watch_id = ? "
            f"AND s.method = ? AND t.state IN ({marks}) ORDER BY s.t_s", (watch_id, method, *states)).fetchall()
        out: list[Interval] = []
        cur: list[Any] | None = None
        for t, tr in rows:
            if cur is not None and t - cur[1] <= gap_s:
                cur[1] = t
                cur[2].add(tr)
            else:
                if cur is not None:
                    out.append(Interval(cur[0], cur[1], tuple(sorted(cur[2]))))
                cur = [t, t, {tr}]
        if cur is not None:
            out.append(Interval(cur[0], cur[1], tuple(sorted(cur[2]))))
        return out

    def posture_timeline(self, subject_id: str) -> list[tuple[float, str]]:
        return [(t, p) for t, p in self.con.execute(
            "SELECT t_s, posture FROM postures WHERE subject_id = ? ORDER BY t_s", (subject_id,))]

    def truth_by_time(self, *, min_iou: float = 0.3) -> list[tuple[float, dict[str, str | None]]]:
        """Ground truth as (t_s, {track: watch or None}) in time order: the recorded pairs, or else the
        simulator's per-frame people matched to that frame's tracks (box IoU >= min_iou, greedy)."""
        pairs = self.con.execute("SELECT t_s, track_id, watch_id FROM truth ORDER BY t_s").fetchall()
        if pairs:
            out: dict[float, dict] = {}
            for t, tr, w in pairs:
                out.setdefault(t, {})[tr] = w
            return sorted(out.items())
        result = []
        seqs = self.con.execute("SELECT DISTINCT p.frame_seq, f.t_s FROM truth_people AS p JOIN frames AS f ON "
                                "f.seq = p.frame_seq ORDER BY f.t_s").fetchall()
        for seq, t in seqs:
            people = self.con.execute("SELECT watch_id, x1, y1, x2, y2 FROM truth_people WHERE frame_seq = ? AND "
                                      "x1 IS NOT NULL", (seq,)).fetchall()
            tracks = self.con.execute("SELECT track_id, x1, y1, x2, y2 FROM tracks WHERE frame_seq = ?",
                                      (seq,)).fetchall()
            cand = sorted(((box_iou(tr[1:], p[1:]), i, j) for i, tr in enumerate(tracks) for j, p in enumerate(people)),
                          reverse=True)
            used_t, used_p, match = set(), set(), {}
            for iou, i, j in cand:
                if iou < min_iou:
                    break
                if i not in used_t and j not in used_p:
                    used_t.add(i)
                    used_p.add(j)
                    match[tracks[i][0]] = people[j][0]
            if match:
                result.append((t, match))
        return result



def _vehicle(row) -> VehicleState:
    (t_s, arrival, connected, armed, mode, landed, in_air, lat, lon, alt, rel, roll, pitch, yaw, vn, ve, vd,
     heading, bat, volt, fix, sats, hlat, hlon, halt, mcur, mtot, gp, gy, lost) = row
    return VehicleState(
        arrival_s=arrival if arrival is not None else t_s, connected=bool(connected), armed=bool(armed),
        flight_mode=mode or "UNKNOWN", landed_state=landed or "unknown", in_air=bool(in_air),
        position=None if lat is None else GeoPoint(lat, lon, alt or 0.0), relative_altitude_m=rel or 0.0,
        roll_deg=roll or 0.0, pitch_deg=pitch or 0.0, yaw_deg=yaw or 0.0,
        velocity_ned_m_s=(vn or 0.0, ve or 0.0, vd or 0.0), heading_deg=heading or 0.0,
        battery_remaining_pct=float("nan") if bat is None else bat,
        battery_voltage_v=float("nan") if volt is None else volt, gps_fix=fix or "NO_GPS",
        gps_satellites=sats or 0, home=None if hlat is None else GeoPoint(hlat, hlon, halt or 0.0),
        mission_current=mcur or 0, mission_total=mtot or 0, gimbal_pitch_deg=gp or 0.0, gimbal_yaw_deg=gy or 0.0,
        link_lost_s=lost or 0.0)


def _camera(text: str | None) -> CameraPose | None:
    if not text:
        return None
    d = json.loads(text)
    intr = CameraIntrinsics(*d["intrinsics"]) if d.get("intrinsics") else None
    origin = GeoPoint(*d["origin"]) if d.get("origin") else None
    return CameraPose(d["t_s"], d["east_m"], d["north_m"], d["up_m"], d["yaw_deg"], d["pitch_deg"],
                      d.get("roll_deg", 0.0), intr, origin)


# ---------------------------------------------------------------- re-run fusion

def rerun_fusion(mission: "Mission | str | Path", method: str, *, watch_model: str | Path | None = None,
                 name: str | None = None, hindsight: bool = False, **options) -> int:
    """Re-compute the mission's tags with a fusion method (`fusion.identity` registry). The recorded
    posture stream goes, emission by emission in the order the live fusion stage read it, through the
    same engine (fusion.identity_engine) with the live settings (the mission's `fusion` config), so a
    re-run with the live method reproduces the live tags. With `watch_model` (an ONNX watch posture
    model) the watch postures are first re-classified from the recorded IMU by the posture engine
    itself (fusion.posture_engine), each emission made when the live one was, from the batches the
    station had by then. The tags are stored as tag sets under `name` (default: the method, plus
    "+<model file>"), replacing an earlier re-run of that name, so review and exports can show them
    beside the live ones. With `hindsight`, every tag of a track carries the tag the track ended
    with (fusion.steps.in_hindsight; stored as "<label>+hindsight"): what the whole track showed,
    for review, not what the station knew at the time. Returns the number of steps."""
    from fusion.identity_engine import FusionEngine
    from fusion.steps import in_hindsight

    if method == "live":
        raise ValueError("'live' is what the station had; pick a fusion method to re-run")
    label = name or (method if watch_model is None else f"{method}+{Path(watch_model).name}")
    if hindsight and name is None:
        label += "+hindsight"
    if is_live(mission.path if isinstance(mission, Mission) else mission):
        raise RecorderError("this mission is being recorded right now; re-run fusion after the flight")
    own = not isinstance(mission, Mission)
    m = Mission.open(mission) if own else mission
    if m.read_only:
        if own:
            m.close()
        raise RecorderError("the mission is open read-only: re-run fusion on a writable copy")
    try:
        live = m.config().get("fusion")
        engine = FusionEngine.from_settings({**(live if isinstance(live, dict) else {}), "method": method}, **options)
        con = m.con
        stream = _recorded_estimates(con)
        if watch_model is not None:
            stream = _with_watch_postures_from_imu(con, stream, Path(watch_model))
        con.execute("BEGIN IMMEDIATE")
        con.execute("DELETE FROM tags WHERE set_id IN (SELECT id FROM tag_sets WHERE method = ?)", (label,))
        con.execute("DELETE FROM tag_sets WHERE method = ?", (label,))
        done: list[tuple[float, list[Tag]]] = []  # (station time the live station had them, the step's tags)
        last_t = None
        for t_s, est in stream:
            tags = engine.push(est)  # tags of the step this estimate closed: live had them by the last one
            if tags:
                done.append((last_t, tags))
            last_t = t_s
        tags = engine.flush()
        if tags:
            done.append((last_t, tags))
        if hindsight:
            done = list(zip([t for t, _ in done], in_hindsight([tags for _, tags in done])))
        for t_s, tags in done:  # as the live station stored each step's tags
            sid = con.execute("INSERT INTO tag_sets (t_s, method) VALUES (?, ?)", (t_s, label)).lastrowid
            con.executemany("INSERT INTO tags VALUES (?,?,?,?,?,?)",
                            [(sid, float(tg.t_s), tg.track_id, tg.watch_id, float(tg.confidence), tg.state)
                             for tg in tags])
        con.execute("COMMIT")
        return len(done)
    except BaseException:
        if m.con.in_transaction:
            m.con.execute("ROLLBACK")
        raise
    finally:
        if own:
            m.close()


def _recorded_estimates(con: sqlite3.Connection) -> list[tuple[float, PostureEstimate]]:
    """The posture stream as the live fusion stage read it: (station time, estimate), in the order
    published. Missions recorded before the estimates carried what fusion needs get their tracks'
    ground positions from the tracks table, and a step per capture time."""
    out: list[tuple[float, PostureEstimate]] = []
    for (t_s, src, subj, t_src, post, probs, emission, t_step, east, north, acc_lin, heading,
         arrival) in con.execute("SELECT t_s, src, subject_id, t_source_s, posture, probs, emission, t_step_s, "
                                 "east_m, north_m, acc_lin_m_s2, heading_deg, arrival_s FROM postures ORDER BY rowid"):
        old = emission is None
        en = (east, north) if east is not None else (_ground_at(con, subj, t_s) if old and src == "video" else None)
        out.append((t_s, PostureEstimate(t_src if t_src is not None else t_s, src, subj, post,
                                         tuple(json.loads(probs)) if probs else (), en_m=en, t_step_s=t_step,
                                         acc_lin_m_s2=acc_lin, heading_deg=heading, arrival_s=arrival,
                                         emission=0 if old else int(emission))))
    return out


def _with_watch_postures_from_imu(con: sqlite3.Connection, stream: list, model_path: Path) -> list:
    """The recorded video estimates with watch estimates made again from the recorded IMU by a posture
    engine with the watch model at `model_path`: at each recorded emission, from the batches the
    station had by then, placed after that emission's video estimates as the live engine places them."""
    import dataclasses

    from fusion.identity_engine import step_key
    from fusion.posture_engine import PostureEngine
    from fusion.watch_posture import WatchPostureModel

    engine = PostureEngine(None, WatchPostureModel(model_path))
    imu = con.execute("SELECT t_s, watch_id, seq, t_watch_s, arrival_s, rate_hz, n, acc, gyro, mag FROM imu "
                      "ORDER BY rowid").fetchall()
    k, out = 0, []

    def emit(t_s: float, emission: int) -> None:
        nonlocal k
        while k < len(imu) and imu[k][0] <= t_s:
            _, w, seq, t_watch, arrival, rate, n, acc, gyro, mag = imu[k]
            engine.add_imu(ImuBatch(w, int(seq or 0), float(t_watch), float(rate),
                                    np.frombuffer(acc, "<f4").reshape(-1, 3), np.frombuffer(gyro, "<f4").reshape(-1, 3),
                                    np.frombuffer(mag, "<f4").reshape(-1, 3) if mag else None,
                                    arrival_s=float(arrival or 0.0)))
            k += 1
        out.extend((t_s, dataclasses.replace(e, emission=emission)) for e in engine.estimate() if e.src == "watch")

    video = [(t_s, e) for t_s, e in stream if e.src == "video"]
    for i, (t_s, e) in enumerate(video):
        out.append((t_s, e))
        if i + 1 == len(video) or step_key(video[i + 1][1]) != step_key(e):
            emit(t_s, e.emission)  # after the last video estimate of its emission
    return out


def _ground_at(con: sqlite3.Connection, track_id: str, t_s: float) -> tuple[float, float] | None:
    row = con.execute("SELECT east_m, north_m FROM tracks WHERE track_id = ? AND t_s <= ? ORDER BY t_s DESC LIMIT 1",
                      (track_id, t_s)).fetchone()
    return None if row is None or row[0] is None else (row[0], row[1])
