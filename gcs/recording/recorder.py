"""Mission recording: one folder per flight, one SQLite database, the video as segment files.

A mission folder holds

    mission.db        SQLite (WAL), schema versioned by `PRAGMA user_version`, migrated on open
    video/NNNNNN.mjpg the frames as concatenated JPEGs; the `frames` table indexes (segment, offset, length)
    flight.tlog       the drone link's MAVLink log (written there by drivers/tlog.py, see `Recorder.tlog_path`)
    RECORDING         present while a station writes; holds its pid (a crash leaves it behind)

Every row carries `t_s`: the station clock when the station had the item. Replay shows the state as of a
`t_s`, so what a reviewer sees is what the station knew then. Source times (watch clock, capture time) are
kept beside it.

Recording never runs on the event loop: `Recorder.put_*` only appends to a queue; one writer thread turns
items into rows, encodes JPEGs, and commits every `commit_interval_s` (0.25 s), so a SIGKILL loses at most
that plus what was queued. A full disk (ENOSPC, EFBIG, SQLITE_FULL) stops the recorder cleanly: it
rolls back, marks the mission `stopped_disk_full` if it still can, calls `on_stop(reason)` once, and drops
everything after; the live station goes on. Profiles are stored only as seen with their consent flag:
name, age and role are written only when consent is given, and nothing of a profile goes into a log line.
"""
from __future__ import annotations

import errno
import json
import logging
import os
import queue
import shutil
import socket
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from fusion.types import (Alert, Detection, Frame, ImuBatch, Intent, PostureEstimate, Tag, TrackSnapshot,
                          VehicleState, WatchProfile, WatchStatus)

log = logging.getLogger("gcs.recording.recorder")

DB_NAME = "mission.db"
VIDEO_DIR = "video"
TLOG_NAME = "flight.tlog"
LOCK_NAME = "RECORDING"
SEGMENT_S = 60.0  # one video segment file per minute of frames
SEGMENT_MAX_BYTES = 256 << 20

STATUS_RECORDING = "recording"
STATUS_CLOSED = "closed"
STATUS_CRASHED = "crashed_recovered"
STATUS_DISK_FULL = "stopped_disk_full"
STATUS_IMPORTED = "imported"


class RecorderError(RuntimeError):
    pass


class MissionNotFound(RecorderError):
    pass


# ---------------------------------------------------------------- schema and migrations

# MIGRATIONS[i] takes a database from user_version i to i + 1. Never edit a released step; append one.
MIGRATIONS: list[str] = [
    # 0 -> 1: the first schema
    """
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
    CREATE TABLE events (id INTEGER PRIMARY KEY, t_s REAL NOT NULL, kind TEXT NOT NULL, detail TEXT NOT NULL);
    CREATE INDEX events_t ON events (t_s);
    CREATE TABLE config (section TEXT PRIMARY KEY, value TEXT NOT NULL);
    CREATE TABLE models (name TEXT PRIMARY KEY, version TEXT NOT NULL, sha256 TEXT NOT NULL DEFAULT '');
    CREATE TABLE telemetry (
        t_s REAL NOT NULL, arrival_s REAL, connected INTEGER, armed INTEGER, flight_mode TEXT,
        landed_state TEXT, in_air INTEGER, latitude_deg REAL, longitude_deg REAL, absolute_altitude_m REAL,
        relative_altitude_m REAL, roll_deg REAL, pitch_deg REAL, yaw_deg REAL,
        vn_m_s REAL, ve_m_s REAL, vd_m_s REAL, heading_deg REAL, battery_remaining_pct REAL,
        battery_voltage_v REAL, gps_fix TEXT, gps_satellites INTEGER, home_latitude_deg REAL,
        home_longitude_deg REAL, home_altitude_m REAL, mission_current INTEGER, mission_total INTEGER,
        gimbal_pitch_deg REAL, gimbal_yaw_deg REAL, link_lost_s REAL);
    CREATE INDEX telemetry_t ON telemetry (t_s);
    CREATE TABLE frames (
        seq INTEGER PRIMARY KEY, t_s REAL NOT NULL, t_capture_s REAL, arrival_s REAL,
        segment INTEGER NOT NULL, offset INTEGER NOT NULL, length INTEGER NOT NULL,
        width_px INTEGER, height_px INTEGER, camera TEXT);
    CREATE INDEX frames_t ON frames (t_s);
    CREATE TABLE detections (
        t_s REAL NOT NULL, frame_seq INTEGER NOT NULL, x1 REAL, y1 REAL, x2 REAL, y2 REAL, score REAL);
    CREATE INDEX detections_frame ON detections (frame_seq);
    CREATE TABLE tracks (
        t_s REAL NOT NULL, frame_seq INTEGER NOT NULL, track_id TEXT NOT NULL, x1 REAL, y1 REAL, x2 REAL,
        y2 REAL, score REAL, age_frames INTEGER, hits INTEGER, time_since_update INTEGER,
        east_m REAL, north_m REAL);
    CREATE INDEX tracks_frame ON tracks (frame_seq);
    CREATE INDEX tracks_id ON tracks (track_id, t_s);
    CREATE TABLE skeletons (frame_seq INTEGER NOT NULL, track_id TEXT NOT NULL, keypoints BLOB NOT NULL);
    CREATE INDEX skeletons_frame ON skeletons (frame_seq);
    CREATE TABLE imu (
        t_s REAL NOT NULL, watch_id TEXT NOT NULL, seq INTEGER, t_watch_s REAL, arrival_s REAL,
        rate_hz REAL, n INTEGER NOT NULL, acc BLOB NOT NULL, gyro BLOB NOT NULL, mag BLOB,
        battery_pct REAL);
    CREATE INDEX imu_watch ON imu (watch_id, t_s);
    CREATE TABLE watch_status (t_s REAL NOT NULL, watch_id TEXT NOT NULL, online INTEGER,
        last_seen_s REAL, battery_pct REAL);
    CREATE INDEX watch_status_t ON watch_status (t_s);
    CREATE TABLE profiles (t_s REAL NOT NULL, watch_id TEXT NOT NULL, consent INTEGER NOT NULL,
        name TEXT, age INTEGER, role TEXT);
    CREATE INDEX profiles_watch ON profiles (watch_id, t_s);
    CREATE TABLE postures (t_s REAL NOT NULL, src TEXT NOT NULL, subject_id TEXT NOT NULL,
        t_source_s REAL, posture TEXT NOT NULL, probs TEXT);
    CREATE INDEX postures_subject ON postures (subject_id, t_s);
    CREATE INDEX postures_t ON postures (t_s);
    CREATE TABLE tag_sets (id INTEGER PRIMARY KEY, t_s REAL NOT NULL, method TEXT NOT NULL DEFAULT 'live');
    CREATE INDEX tag_sets_t ON tag_sets (method, t_s);
    CREATE TABLE tags (set_id INTEGER NOT NULL, t_s REAL, track_id TEXT NOT NULL, watch_id TEXT,
        confidence REAL, state TEXT);
    CREATE INDEX tags_set ON tags (set_id);
    CREATE INDEX tags_watch ON tags (watch_id);
    CREATE TABLE truth (t_s REAL NOT NULL, track_id TEXT NOT NULL, watch_id TEXT);
    CREATE INDEX truth_t ON truth (t_s);
    CREATE TABLE alerts (id INTEGER PRIMARY KEY, live_id INTEGER, t_s REAL NOT NULL, t_alert_s REAL, kind TEXT NOT NULL, message TEXT,
        subject TEXT, east_m REAL, north_m REAL);
    CREATE INDEX alerts_t ON alerts (t_s);
    CREATE TABLE acks (t_s REAL NOT NULL, alert_id INTEGER NOT NULL, origin TEXT);
    CREATE TABLE actions (t_s REAL NOT NULL, name TEXT NOT NULL, args TEXT, origin TEXT);
    CREATE INDEX actions_t ON actions (t_s);
    """,
    # 1 -> 2: alert severity; acks name the alert they acknowledge by its own time, kind and subject
    # (the live alerts stage numbers alerts after the recorder has seen them)
    """
    ALTER TABLE alerts ADD COLUMN severity TEXT NOT NULL DEFAULT 'warning';
    ALTER TABLE acks ADD COLUMN t_alert_s REAL;
    ALTER TABLE acks ADD COLUMN kind TEXT;
    ALTER TABLE acks ADD COLUMN subject TEXT;
    """,
    # 2 -> 3: the simulator's per-frame ground truth (people with their watch and box), matched to
    # tracks when reviewed (gcs/stages/sim_truth.py publishes it on bus "truth")
    """
    CREATE TABLE truth_people (t_s REAL NOT NULL, frame_seq INTEGER, t_capture_s REAL, person_id TEXT NOT NULL,
        watch_id TEXT, x1 REAL, y1 REAL, x2 REAL, y2 REAL, east_m REAL, north_m REAL, visible REAL);
    CREATE INDEX truth_people_frame ON truth_people (frame_seq);
    CREATE INDEX truth_people_watch ON truth_people (watch_id);
    """,
    # 3 -> 4: what identity fusion reads besides the posture (fusion/posture_engine.py), so that a
    # re-run of fusion reads the very stream the live fusion did
    """
    ALTER TABLE postures ADD COLUMN emission INTEGER;
    ALTER TABLE postures ADD COLUMN t_step_s REAL;
    ALTER TABLE postures ADD COLUMN east_m REAL;
    ALTER TABLE postures ADD COLUMN north_m REAL;
    ALTER TABLE postures ADD COLUMN acc_lin_m_s2 REAL;
    ALTER TABLE postures ADD COLUMN heading_deg REAL;
    ALTER TABLE postures ADD COLUMN arrival_s REAL;
    """,
]
SCHEMA_VERSION = len(MIGRATIONS)


LOW_SPACE_BYTES = 8 << 20


def _low_space(folder: Path) -> bool:
    try:
        return shutil.disk_usage(folder).free < LOW_SPACE_BYTES
    except OSError:
        return True


def connect(db_path: Path, *, readonly: bool = False) -> sqlite3.Connection:
    """Open a mission database and bring its schema up to date (migrations run in one transaction).

    On a (nearly) full filesystem the connection takes SQLite's EXCLUSIVE locking mode before its first
    access: WAL then keeps its index in heap memory instead of a memory-mapped `-shm` file, whose
    pages a full disk cannot back (touching them raises SIGBUS, which would kill the station).
    """
    low = _low_space(Path(db_path).parent)
    if readonly and not low:
        con = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True, check_same_thread=False)
    else:
        con = sqlite3.connect(db_path, check_same_thread=False, isolation_level=None)
        if low:
            con.execute("PRAGMA locking_mode=EXCLUSIVE")
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=NORMAL")  # durable against a killed process; fsync at checkpoints
    con.execute("PRAGMA busy_timeout=5000")
    version = con.execute("PRAGMA user_version").fetchone()[0]
    if version > SCHEMA_VERSION:
        con.close()
        raise RecorderError(f"{db_path}: schema version {version} is newer than this gcs knows "
                            f"({SCHEMA_VERSION}); upgrade AeroTag to read it")
    if version < SCHEMA_VERSION:
        if readonly:
            con.close()
            con = connect(db_path)  # migrate once, then reopen read-only
            con.close()
            return connect(db_path, readonly=True)
        con.execute("BEGIN IMMEDIATE")
        try:
            for step in range(version, SCHEMA_VERSION):
                for stmt in MIGRATIONS[step].split(";"):
                    if stmt.strip():
                        con.execute(stmt)
            con.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            con.execute("COMMIT")
        except Exception:
            con.execute("ROLLBACK")
            raise
    return con


def _meta_get(con: sqlite3.Connection, key: str, default: str | None = None) -> str | None:
    row = con.execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
    return row[0] if row else default


def _meta_set(con: sqlite3.Connection, key: str, value: Any) -> None:
    con.execute("INSERT INTO meta (key, value) VALUES (?, ?) ON CONFLICT(key) DO UPDATE SET value=excluded.value",
                (key, str(value)))


def is_mission(path: Path) -> bool:
    return (Path(path) / DB_NAME).is_file()


def _is_disk_full(e: BaseException) -> bool:
    if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        return True
    if isinstance(e, sqlite3.Error):
        text = str(e).lower()
        code = getattr(e, "sqlite_errorcode", None)
        return code in (13,) or "full" in text or "disk i/o" in text or "too large" in text
    return False


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def is_live(path: str | Path) -> bool:
    """A station is recording this mission right now (its lock names a live process)."""
    lock = Path(path) / LOCK_NAME
    try:
        return _pid_alive(int(lock.read_text().split()[0]))
    except (OSError, ValueError, IndexError):
        return False


# ---------------------------------------------------------------- crash recovery

@dataclass(frozen=True)
class Recovery:
    path: Path
    last_t_s: float
    frames_kept: int
    bytes_cut: int


def _last_t(con: sqlite3.Connection) -> float:
    last = 0.0
    for table in ("telemetry", "frames", "imu", "tags", "postures", "alerts", "events", "tracks"):
        v = con.execute(f"SELECT max(t_s) FROM {table}").fetchone()[0]
        if v is not None:
            last = max(last, float(v))
    return last


def recover(path: str | Path) -> Recovery | None:
    """Close a mission a crashed station left open: keep every committed row, cut the video tail that
    no index row points at, note the crash in `events`. Returns None when there was nothing to do
    (closed cleanly, or still being written by a live station)."""
    path = Path(path)
    lock = path / LOCK_NAME
    if not is_mission(path):
        raise MissionNotFound(f"{path}: no {DB_NAME} here")
    con = connect(path / DB_NAME)
    try:
        status = _meta_get(con, "status", STATUS_CLOSED)
        if lock.exists():
            try:
                owner = int(lock.read_text().split()[0])
            except (ValueError, IndexError):
                owner = -1
            if owner > 0 and _pid_alive(owner):
                return None  # a live station is recording it
        elif status != STATUS_RECORDING:
            return None
        if status != STATUS_RECORDING:  # e.g. stopped on a full disk, then killed: keep its status
            lock.unlink(missing_ok=True)
            return None
        ok = con.execute("PRAGMA quick_check").fetchone()[0]
        cut = _truncate_video_tail(con, path)
        last = _last_t(con)
        frames = con.execute("SELECT count(*) FROM frames").fetchone()[0]
        con.execute("BEGIN")
        con.execute("INSERT INTO events (t_s, kind, detail) VALUES (?, 'crash', ?)",
                    (last, f"the station stopped without closing the mission; recovered up to t={last:.2f} s "
                           f"({frames} frames; integrity: {ok})"))
        _meta_set(con, "status", STATUS_CRASHED)
        _meta_set(con, "ended_s", f"{last:.3f}")
        con.execute("COMMIT")
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        lock.unlink(missing_ok=True)
        log.warning("mission %s: recovered after a crash, data up to t=%.2f s", path.name, last)
        return Recovery(path, last, frames, cut)
    finally:
        con.close()


def _truncate_video_tail(con: sqlite3.Connection, path: Path) -> int:
    cut = 0
    vdir = path / VIDEO_DIR
    if not vdir.is_dir():
        return 0
    ends = dict(con.execute("SELECT segment, max(offset + length) FROM frames GROUP BY segment").fetchall())
    for seg in sorted(vdir.glob("*.mjpg")):
        try:
            n = int(seg.stem)
        except ValueError:
            continue
        keep = int(ends.get(n, 0))
        size = seg.stat().st_size
        if size > keep:
            with open(seg, "r+b") as f:
                f.truncate(keep)
            cut += size - keep
        if keep == 0:
            seg.unlink()
    return cut


def recover_all(root: str | Path) -> list[Recovery]:
    root = Path(root)
    out = []
    if not root.is_dir():
        return out
    for p in sorted(root.iterdir()):
        if is_mission(p):
            try:
                r = recover(p)
            except (sqlite3.Error, RecorderError) as e:
                log.error("mission %s: cannot recover: %s", p.name, e)
                continue
            if r:
                out.append(r)
    return out


# ---------------------------------------------------------------- the recorder

@dataclass
class RecorderStats:
    queued: int = 0
    written: int = 0
    frames: int = 0
    frames_skipped: int = 0  # frames not recorded because the writer fell behind (samples never are)
    dropped_after_stop: int = 0
    bad_items: int = 0  # items that could not be turned into rows (wrong types): skipped and logged
    commits: int = 0
    writer_cpu_s: float = 0.0  # CPU time the writer thread used so far
    max_lag_s: float = 0.0
    status: str = STATUS_RECORDING
    by_kind: dict[str, int] = field(default_factory=dict)


_STOP = object()


class Recorder:
    """Writes one mission. Create with `Recorder.create(root, ...)`; `put_*` from the event loop;
    `close()` at the end (idempotent)."""

    def __init__(self, path: Path, *, commit_interval_s: float = 0.25, jpeg_quality: int = 85,
                 max_pending_frames: int = 45, on_stop: Callable[[str], None] | None = None,
                 clock: Callable[[], float] | None = None, writer_nice: int = 5, video_width_px: int = 0) -> None:
        self.path = Path(path)
        self.video_width_px = int(video_width_px)  # store frames at most this wide (0: as received)
        self.writer_nice = writer_nice
        self.commit_interval_s = commit_interval_s
        self.jpeg_quality = jpeg_quality
        self.max_pending_frames = max_pending_frames
        self.on_stop = on_stop
        self.stats = RecorderStats()
        self._clock = clock or time.monotonic
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._frames_queued = 0  # written by the producer only
        self._frames_done = 0  # written by the writer thread only
        self._stopped = threading.Event()
        self._closed = False
        self._seen_frames: set[int] = set()  # writer thread
        self._queued_seqs: set[int] = set()  # producer
        self._thread: threading.Thread | None = None
        self._con: sqlite3.Connection | None = None
        self._segment = -1
        self._segment_file = None
        self._segment_t0 = 0.0
        self._segment_bytes = 0
        self.stop_reason = ""

    # ---- creation

    @classmethod
    def create(cls, root: str | Path, *, station_id: str = "gcs1", name: str | None = None,
               config: dict | None = None, models: dict[str, tuple[str, str]] | None = None,
               source: str = "live", **kw: Any) -> "Recorder":
        """Make a new mission folder under `root` (missions left open by a crashed station there are
        recovered first) and start its writer thread."""
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        recovered = recover_all(root)
        now = datetime.now(timezone.utc)
        base = name or f"{now:%Y%m%d-%H%M%S}-{station_id}"
        path = root / base
        k = 1
        while path.exists():
            k += 1
            path = root / f"{base}-{k}"
        path.mkdir()
        (path / VIDEO_DIR).mkdir()
        (path / LOCK_NAME).write_text(f"{os.getpid()} {socket.gethostname()}\n")
        con = connect(path / DB_NAME)
        con.execute("BEGIN")
        for key, value in (("mission_id", path.name), ("station_id", station_id), ("status", STATUS_RECORDING),
                           ("source", source), ("started_utc", now.isoformat(timespec="milliseconds")),
                           ("started_unix", f"{now.timestamp():.3f}"), ("ended_s", ""),
                           ("started_clock_s", f"{(kw.get('clock') or time.monotonic)():.3f}")):
            _meta_set(con, key, value)
        for section, value in (config or {}).items():
            con.execute("INSERT OR REPLACE INTO config VALUES (?, ?)", (section, json.dumps(value, default=str)))
        for mname, (version, sha) in (models or {}).items():
            con.execute("INSERT OR REPLACE INTO models VALUES (?, ?, ?)", (mname, version, sha))
        for r in recovered:
            con.execute("INSERT INTO events (t_s, kind, detail) VALUES (0, 'previous_crash', ?)",
                        (f"mission {r.path.name} was left open by a crash; recovered up to t={r.last_t_s:.2f} s",))
        con.execute("COMMIT")
        rec = cls(path, **kw)
        rec._con = con
        rec.recovered = recovered
        rec._start()
        return rec

    @property
    def tlog_path(self) -> Path:
        """Where the drone link writes its MAVLink log for this mission."""
        return self.path / TLOG_NAME

    @property
    def active(self) -> bool:
        return not self._stopped.is_set()

    def _start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=f"recorder-{self.path.name}", daemon=True)
        self._thread.start()

    # ---- the producer side: cheap, never blocks, safe from the event loop

    def _put(self, kind: str, t_s: float, obj: Any) -> None:
        if self._stopped.is_set():
            self.stats.dropped_after_stop += 1
            return
        self.stats.queued += 1
        self._q.put((kind, t_s, obj, self._clock()))

    def put_vehicle(self, t_s: float, v: VehicleState) -> None:
        self._put("vehicle", t_s, v)

    def put_frame(self, t_s: float, frame: Frame) -> None:
        """Queue one frame for JPEG encoding. Skipped (and counted) when the writer is this far behind
        on video; telemetry, IMU, tags and the rest are never skipped."""
        if frame.seq in self._queued_seqs:
            return
        if self._frames_queued - self._frames_done >= self.max_pending_frames:
            self.stats.frames_skipped += 1
            return
        self._queued_seqs.add(frame.seq)
        self._frames_queued += 1
        self._put("frame", t_s, frame)

    def put_frame_jpeg(self, t_s: float, seq: int, jpeg: bytes, *, t_capture_s: float = 0.0,
                       arrival_s: float = 0.0, width_px: int = 0, height_px: int = 0,
                       camera: dict | None = None) -> None:
        """A frame already encoded (a relayed stream, an import)."""
        self._frames_queued += 1
        self._put("jpeg", t_s, (seq, jpeg, t_capture_s, arrival_s, width_px, height_px, camera))

    def put_tracks(self, t_s: float, frame: Frame | int, tracks: list[TrackSnapshot]) -> None:
        """The tracks of one frame (the Frame itself, or its seq when it was recorded already)."""
        if isinstance(frame, Frame):
            self.put_frame(t_s, frame)  # the frame perception worked on, if the video topic dropped it
            frame = frame.seq
        self._put("tracks", t_s, (int(frame), list(tracks)))

    def put_detections(self, t_s: float, frame_seq: int, detections: list[Detection]) -> None:
        self._put("detections", t_s, (frame_seq, list(detections)))

    def put_imu(self, t_s: float, batch: ImuBatch) -> None:
        self._put("imu", t_s, batch)

    def put_watch_status(self, t_s: float, s: WatchStatus) -> None:
        self._put("watch_status", t_s, s)

    def put_profile(self, t_s: float, p: WatchProfile) -> None:
        self._put("profile", t_s, p)

    def put_posture(self, t_s: float, p: PostureEstimate) -> None:
        self._put("posture", t_s, p)

    def put_tags(self, t_s: float, tags: Iterable[Tag], *, method: str = "live") -> None:
        self._put("tags", t_s, (method, list(tags)))

    def put_truth(self, t_s: float, truth: Iterable[tuple[str, str | None]] | dict) -> None:
        """Ground truth where it is known (simulation): (track_id, watch_id or None) pairs at t_s, or one
        frame's people as gcs/stages/sim_truth.py publishes them ({seq, t_capture_s, people: [...]})."""
        self._put("truth", t_s, truth if isinstance(truth, dict) else list(truth))

    def put_alert(self, t_s: float, a: Alert) -> None:
        self._put("alert", t_s, a)

    def put_ack(self, t_s: float, alert: Alert) -> None:
        """An alert as acknowledged (bus topic `alert_ack`)."""
        self._put("ack", t_s, alert)

    def put_action(self, t_s: float, intent: Intent) -> None:
        self._put("action", t_s, intent)

    def put_event(self, t_s: float, kind: str, detail: str = "") -> None:
        self._put("event", t_s, (kind, detail))

    def flush(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything queued so far is committed (tests, benchmarks, close)."""
        if self._stopped.is_set():
            return False
        done = threading.Event()
        self._q.put(("flush", 0.0, done, self._clock()))
        return done.wait(timeout_s)

    def close(self, t_s: float | None = None) -> None:
        if self._closed:
            return
        self._closed = True
        if not self._stopped.is_set():
            self._q.put((_STOP, t_s, None, self._clock()))
        if self._thread:
            self._thread.join(timeout=120)  # a writer far behind still gets to commit its backlog

    # ---- the writer thread

    def _run(self) -> None:
        con = self._con
        assert con is not None
        batch: list[tuple] = []
        if self.writer_nice:
            try:  # Linux schedules threads as tasks: only this thread yields the CPU to the live loop
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(),
                               min(19, os.getpriority(os.PRIO_PROCESS, 0) + self.writer_nice))
            except (OSError, AttributeError):
                pass
        try:
            while True:
                self.stats.writer_cpu_s = time.thread_time()
                try:
                    item = self._q.get(timeout=self.commit_interval_s)
                except queue.Empty:
                    continue
                batch.append(item)
                deadline = time.monotonic() + self.commit_interval_s
                stop = item[0] is _STOP
                while not stop and len(batch) < 20_000 and time.monotonic() < deadline:
                    try:
                        nxt = self._q.get(timeout=max(0.0, deadline - time.monotonic()))
                    except queue.Empty:
                        break
                    batch.append(nxt)
                    stop = nxt[0] is _STOP
                self._write_retrying(con, batch)
                batch = []
                if stop:
                    self._finish(con)
                    return
        except Exception as e:  # noqa: BLE001  the writer must never take the station down
            self._fail(con, e, batch)

    def _finish(self, con: sqlite3.Connection) -> None:
        self.stats.writer_cpu_s = time.thread_time()
        self._close_segment()
        last = _last_t(con)
        con.execute("BEGIN")
        _meta_set(con, "status", STATUS_CLOSED)
        _meta_set(con, "ended_s", f"{last:.3f}")
        con.execute("COMMIT")
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        con.close()
        (self.path / LOCK_NAME).unlink(missing_ok=True)
        self.stats.status = STATUS_CLOSED
        self._stopped.set()

    def _fail(self, con: sqlite3.Connection, e: BaseException, batch: list[tuple] = ()) -> None:
        full = _is_disk_full(e)
        self.stop_reason = "disk full" if full else f"{type(e).__name__}: {e}"
        self._stopped.set()
        self.stats.status = STATUS_DISK_FULL if full else "failed"
        log.error("recording of %s stopped: %s", self.path.name, self.stop_reason)
        try:
            if con.in_transaction:
                con.execute("ROLLBACK")
        except sqlite3.Error:
            pass
        try:
            self._close_segment()
        except OSError:
            pass
        try:
            con.execute("BEGIN")
            _meta_set(con, "status", self.stats.status)
            con.execute("INSERT INTO events (t_s, kind, detail) VALUES ((SELECT coalesce(max(t_s), 0) FROM "
                        "telemetry), 'recording_stopped', ?)", (self.stop_reason,))
            con.execute("COMMIT")
            (self.path / LOCK_NAME).unlink(missing_ok=True)
        except (sqlite3.Error, OSError):
            try:
                con.execute("ROLLBACK")
            except sqlite3.Error:
                pass  # the disk is full: the lock stays, the next start notes it as not closed cleanly
        try:
            con.close()
        except sqlite3.Error:
            pass
        for item in batch:  # nobody waits on a flush that will never come
            if item[0] == "flush":
                item[2].set()
        # drain what is left so memory is given back
        while True:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                break
            if item[0] == "flush":
                item[2].set()
        if self.on_stop:
            try:
                self.on_stop(self.stop_reason)
            except Exception:  # noqa: BLE001
                log.exception("recorder on_stop callback failed")

    def _write_retrying(self, con: sqlite3.Connection, batch: list[tuple], give_up_s: float = 30.0) -> None:
        """Another process holding the database (a purge or re-run started by mistake during the flight)
        only delays the batch; the recorder waits for it rather than stopping."""
        t0 = time.monotonic()
        while True:
            try:
                return self._write(con, batch)
            except sqlite3.OperationalError as e:
                text = str(e).lower()
                if ("locked" not in text and "busy" not in text) or time.monotonic() - t0 > give_up_s:
                    raise
                log.warning("mission database busy (%s): retrying the batch", e)
                time.sleep(0.2)

    def _write(self, con: sqlite3.Connection, batch: list[tuple]) -> None:
        rows: dict[str, list[tuple]] = {}
        flushes = []
        now = self._clock()
        con.execute("BEGIN")
        try:
            for kind, t_s, obj, queued_at in batch:
                if kind is _STOP:
                    continue
                if kind == "flush":
                    flushes.append(obj)
                    continue
                self.stats.max_lag_s = max(self.stats.max_lag_s, now - queued_at)
                self.stats.by_kind[kind] = self.stats.by_kind.get(kind, 0) + 1
                if kind == "frame":
                    self._write_frame(rows, t_s, obj)
                elif kind == "jpeg":
                    self._write_jpeg(rows, t_s, *obj)
                elif kind == "tags":
                    method, tags = obj
                    cur = con.execute("INSERT INTO tag_sets (t_s, method) VALUES (?, ?)", (t_s, method))
                    sid = cur.lastrowid
                    rows.setdefault("tags", []).extend(
                        (sid, float(tg.t_s), str(tg.track_id), None if tg.watch_id is None else str(tg.watch_id),
                         float(tg.confidence), str(tg.state)) for tg in tags)
                else:
                    try:
                        _ROWS[kind](rows, t_s, obj)
                    except (TypeError, ValueError, AttributeError) as e:
                        self.stats.bad_items += 1
                        if self.stats.bad_items == 1 or self.stats.bad_items % 1000 == 0:
                            log.error("recorder: %d malformed %s items skipped (%s)", self.stats.bad_items, kind, e)
            if self._segment_file is not None:
                self._segment_file.flush()  # the bytes are in the file before their index rows commit
            for table, rs in rows.items():
                if rs:
                    try:
                        con.executemany(_INSERTS[table], rs)
                    except (sqlite3.InterfaceError, sqlite3.ProgrammingError, OverflowError):
                        self._insert_one_by_one(con, table, rs)
            con.execute("COMMIT")
        except BaseException:
            if con.in_transaction:
                con.execute("ROLLBACK")
            # frames of this batch are not indexed: a retry writes them again (the orphan bytes stay unused)
            self._seen_frames.difference_update(r[0] for r in rows.get("frames", ()))
            raise
        self._frames_done += sum(1 for b in batch if b[0] in ("frame", "jpeg"))
        self.stats.written += sum(1 for b in batch if b[0] not in ("flush", _STOP))
        self.stats.commits += 1
        for f in flushes:
            f.set()

    def _insert_one_by_one(self, con: sqlite3.Connection, table: str, rs: list[tuple]) -> None:
        for r in rs:
            try:
                con.execute(_INSERTS[table], r)
            except (sqlite3.InterfaceError, sqlite3.ProgrammingError, OverflowError) as e:
                self.stats.bad_items += 1
                if self.stats.bad_items == 1 or self.stats.bad_items % 1000 == 0:
                    log.error("recorder: %d rows SQLite cannot store skipped (%s: %s)", self.stats.bad_items,
                              table, e)

    # ---- video segments

    def _segment_for(self, t_s: float, nbytes: int):
        if (self._segment_file is None or t_s - self._segment_t0 >= SEGMENT_S
                or self._segment_bytes + nbytes > SEGMENT_MAX_BYTES):
            self._close_segment()
            self._segment += 1
            self._segment_file = open(self.path / VIDEO_DIR / f"{self._segment:06d}.mjpg", "ab")
            self._segment_t0 = t_s
            self._segment_bytes = 0
        return self._segment_file

    def _close_segment(self) -> None:
        if self._segment_file is not None:
            self._segment_file.flush()
            os.fsync(self._segment_file.fileno())
            self._segment_file.close()
            self._segment_file = None

    def _write_frame(self, rows: dict, t_s: float, frame: Frame) -> None:
        if frame.seq in self._seen_frames:
            return
        import cv2

        image = frame.image
        h, w = image.shape[:2]
        if 0 < self.video_width_px < w:  # stored smaller; the index keeps the size boxes are measured in
            image = cv2.resize(image, (self.video_width_px, max(1, round(h * self.video_width_px / w))),
                               interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise RecorderError(f"JPEG encoding failed for frame {frame.seq}")
        self._write_jpeg(rows, t_s, frame.seq, buf.tobytes(), frame.t_capture_s, frame.arrival_s, w, h,
                         _camera_json(frame))

    def _write_jpeg(self, rows: dict, t_s: float, seq: int, jpeg: bytes, t_capture_s: float, arrival_s: float,
                    width_px: int, height_px: int, camera: Any) -> None:
        if seq in self._seen_frames:
            return
        self._seen_frames.add(seq)
        f = self._segment_for(t_s, len(jpeg))
        offset = self._segment_bytes
        f.write(jpeg)
        self._segment_bytes += len(jpeg)
        self.stats.frames += 1
        cam = camera if (camera is None or isinstance(camera, str)) else json.dumps(camera)
        rows.setdefault("frames", []).append(
            (seq, t_s, t_capture_s, arrival_s, self._segment, offset, len(jpeg), width_px, height_px, cam))


def _camera_json(frame: Frame) -> str | None:
    c = frame.camera
    if c is None:
        return None
    d: dict[str, Any] = {"t_s": c.t_s, "east_m": c.east_m, "north_m": c.north_m, "up_m": c.up_m,
                         "yaw_deg": c.yaw_deg, "pitch_deg": c.pitch_deg, "roll_deg": c.roll_deg}
    if c.intrinsics is not None:
        i = c.intrinsics
        d["intrinsics"] = [i.width_px, i.height_px, i.fx_px, i.fy_px, i.cx_px, i.cy_px]
    if c.origin is not None:
        d["origin"] = [c.origin.latitude_deg, c.origin.longitude_deg, c.origin.absolute_altitude_m]
    return json.dumps(d)


def _f32(a: np.ndarray | None) -> bytes | None:
    return None if a is None else np.ascontiguousarray(a, dtype="<f4").tobytes()


def _nan_none(x: float) -> float | None:
    return None if x is None or (isinstance(x, float) and x != x) else float(x)


def _row_vehicle(rows: dict, t_s: float, v: VehicleState) -> None:
    p, h = v.position, v.home
    vn, ve, vd = v.velocity_ned_m_s
    f = float
    rows.setdefault("telemetry", []).append((
        t_s, f(v.arrival_s), int(v.connected), int(v.armed), str(v.flight_mode), str(v.landed_state), int(v.in_air),
        f(p.latitude_deg) if p else None, f(p.longitude_deg) if p else None, f(p.absolute_altitude_m) if p else None,
        f(v.relative_altitude_m), f(v.roll_deg), f(v.pitch_deg), f(v.yaw_deg), f(vn), f(ve), f(vd), f(v.heading_deg),
        _nan_none(v.battery_remaining_pct), _nan_none(v.battery_voltage_v), str(v.gps_fix), int(v.gps_satellites),
        f(h.latitude_deg) if h else None, f(h.longitude_deg) if h else None, f(h.absolute_altitude_m) if h else None,
        int(v.mission_current), int(v.mission_total), f(v.gimbal_pitch_deg), f(v.gimbal_yaw_deg), f(v.link_lost_s)))


def _row_tracks(rows: dict, t_s: float, obj: tuple) -> None:
    seq, tracks = obj
    out = rows.setdefault("tracks", [])
    sk = rows.setdefault("skeletons", [])
    for tr in tracks:
        e, n = tr.ground_en_m if tr.ground_en_m is not None else (None, None)
        x1, y1, x2, y2 = tr.box_xyxy
        out.append((t_s, int(seq), str(tr.track_id), float(x1), float(y1), float(x2), float(y2), float(tr.score),
                    int(tr.age_frames), int(tr.hits), int(tr.time_since_update),
                    None if e is None else float(e), None if n is None else float(n)))
        if tr.keypoints is not None:
            sk.append((seq, tr.track_id, _f32(tr.keypoints)))


def _row_detections(rows: dict, t_s: float, obj: tuple) -> None:
    seq, dets = obj
    rows.setdefault("detections", []).extend((t_s, seq, *map(float, d.box_xyxy), float(d.score)) for d in dets)


def _row_imu(rows: dict, t_s: float, b: ImuBatch) -> None:
    rows.setdefault("imu", []).append((t_s, str(b.watch_id), int(b.seq), float(b.t_watch_s), float(b.arrival_s),
                                       float(b.rate_hz), b.n,
                                       _f32(b.acc_m_s2), _f32(b.gyro_rad_s), _f32(b.mag_ut),
                                       _nan_none(b.battery_pct)))


def _row_watch_status(rows: dict, t_s: float, s: WatchStatus) -> None:
    rows.setdefault("watch_status", []).append((t_s, str(s.watch_id), int(s.online), float(s.last_seen_s),
                                                _nan_none(s.battery_pct)))


def _row_profile(rows: dict, t_s: float, p: WatchProfile) -> None:
    if p.consent:
        rows.setdefault("profiles", []).append((t_s, str(p.watch_id), 1, p.name, None if p.age is None else int(p.age),
                                                p.role))
    else:  # the watch said no: remember only that it did
        rows.setdefault("profiles", []).append((t_s, p.watch_id, 0, None, None, None))


def _row_posture(rows: dict, t_s: float, p: PostureEstimate) -> None:
    en = p.en_m or (None, None)
    rows.setdefault("postures", []).append((t_s, str(p.src), str(p.subject_id), float(p.t_s), str(p.posture),
                                            json.dumps([round(float(x), 4) for x in p.probs]) if p.probs else None,
                                            int(p.emission), _opt_float(p.t_step_s), _opt_float(en[0]),
                                            _opt_float(en[1]), _opt_float(p.acc_lin_m_s2), _opt_float(p.heading_deg),
                                            _opt_float(p.arrival_s)))


def _opt_float(x: Any) -> float | None:
    return None if x is None else float(x)


def _opt_str(x: Any) -> str | None:
    return None if x is None else str(x)


def _row_truth(rows: dict, t_s: float, obj: Any) -> None:
    if isinstance(obj, dict):  # one frame's people as the simulator knows them
        seq = obj.get("seq")
        for p in obj.get("people", ()):
            box = p.get("box_xyxy") or (None, None, None, None)
            en = p.get("ground_en_m") or (None, None)
            rows.setdefault("truth_people", []).append((
                t_s, None if seq is None else int(seq), obj.get("t_capture_s"), str(p["person_id"]),
                _opt_str(p.get("watch_id")), *[None if v is None else float(v) for v in box],
                *[None if v is None else float(v) for v in en], p.get("visible_fraction")))
        return
    rows.setdefault("truth", []).extend((t_s, str(tr), _opt_str(w)) for tr, w in obj)


def _row_alert(rows: dict, t_s: float, a: Alert) -> None:
    e, n = a.position_en_m if a.position_en_m is not None else (None, None)
    rows.setdefault("alerts", []).append((int(a.id), t_s, a.t_s, a.kind, a.message, a.subject, e, n,
                                          getattr(a, "severity", "warning")))


def _row_ack(rows: dict, t_s: float, a: Alert) -> None:
    rows.setdefault("acks", []).append((t_s, a.id, getattr(a, "acknowledged_by", "") or "", a.t_s, a.kind,
                                        a.subject))


def _row_action(rows: dict, t_s: float, i: Intent) -> None:
    rows.setdefault("actions", []).append((t_s, i.name, json.dumps(i.args, default=str), i.origin))


def _row_event(rows: dict, t_s: float, obj: tuple) -> None:
    rows.setdefault("events", []).append((t_s, obj[0], obj[1]))


_ROWS: dict[str, Callable[[dict, float, Any], None]] = {
    "vehicle": _row_vehicle, "tracks": _row_tracks, "detections": _row_detections, "imu": _row_imu,
    "watch_status": _row_watch_status, "profile": _row_profile, "posture": _row_posture,
    "truth": _row_truth, "alert": _row_alert, "ack": _row_ack, "action": _row_action, "event": _row_event,
}

_INSERTS = {
    "telemetry": f"INSERT INTO telemetry VALUES ({','.join('?' * 30)})",
    "frames": "INSERT OR IGNORE INTO frames VALUES (?,?,?,?,?,?,?,?,?,?)",
    "detections": "INSERT INTO detections VALUES (?,?,?,?,?,?,?)",
    "tracks": "INSERT INTO tracks VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)",
    "skeletons": "INSERT INTO skeletons VALUES (?,?,?)",
    "imu": "INSERT INTO imu VALUES (?,?,?,?,?,?,?,?,?,?,?)",
    "watch_status": "INSERT INTO watch_status VALUES (?,?,?,?,?)",
    "profiles": "INSERT INTO profiles VALUES (?,?,?,?,?,?)",
    "postures": f"INSERT INTO postures VALUES ({','.join('?' * 13)})",
    "tags": "INSERT INTO tags VALUES (?,?,?,?,?,?)",
    "truth": "INSERT INTO truth VALUES (?,?,?)",
    "truth_people": "INSERT INTO truth_people VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
    "alerts": "INSERT INTO alerts (live_id, t_s, t_alert_s, kind, message, subject, east_m, north_m, "
              "severity) VALUES (?,?,?,?,?,?,?,?,?)",
    "acks": "INSERT INTO acks VALUES (?,?,?,?,?,?)",
    "actions": "INSERT INTO actions VALUES (?,?,?,?)",
    "events": "INSERT INTO events (t_s, kind, detail) VALUES (?,?,?)",
}
