"""Recorded missions as a collection: list, purge one person's data, retention, tlog import.

A missions root is a folder of mission folders (what `--record DIR` writes into). Purging a watch
removes its profile, IMU, watch status, postures, tags, ground truth and every alert, action or event
that names it or its wearer, blurs (or blacks out) the wearer in the stored video and drops the
skeletons of their tracks (gcs/recording/redaction.py), then VACUUMs and truncates the WAL so no deleted page
keeps a copy; derived exports in the mission folder are deleted too. Log lines name missions and
counts only; the mission's `events` table keeps an audit row of each purge (when, by whom, what).
"""
from __future__ import annotations

import getpass
import logging
import math
import shutil
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from fusion.types import GeoPoint, VehicleState
from gcs.recording.recorder import (DB_NAME, STATUS_IMPORTED, Recorder, RecorderError, _meta_get, _meta_set, connect,
                          is_live, is_mission, recover)
from gcs.recording.replay import Mission, MissionInfo, mission_span

log = logging.getLogger("gcs.recording.missions")

EXPORTS_DIR = "exports"


def mission_dirs(root: str | Path) -> list[Path]:
    root = Path(root)
    if is_mission(root):
        return [root]
    if not root.is_dir():
        raise RecorderError(f"{root}: no such folder")
    return sorted(p for p in root.iterdir() if is_mission(p))


def list_missions(root: str | Path) -> list[MissionInfo]:
    out = []
    for p in mission_dirs(root):
        with Mission.open(p) as m:
            out.append(m.info())
    return out


# ---------------------------------------------------------------- privacy

@dataclass(frozen=True)
class PurgeReport:
    mission: Path
    rows_deleted: int
    rows_redacted: int
    files_deleted: int
    frames_obscured: int = 0  # stored video frames in which the wearer was blurred or blacked out
    tracks_obscured: tuple[str, ...] = ()  # the tracks taken as the wearer's (tagged with the watch, or truth)
    segments_rewritten: int = 0


def purge_watch(mission: str | Path, watch_id: str, *, video: str = "blur") -> PurgeReport:
    """Remove everything one watch (and its wearer's profile) left in a mission, and the wearer's
    image from its stored video (`video`: "blur" or "black"; gcs/recording/redaction.py says which boxes)."""
    from gcs.recording.redaction import VIDEO_MODES, drop_unindexed_segments, prepare_rewrite

    path = Path(mission)
    if not watch_id:
        raise ValueError("purge needs a watch id")
    if video not in VIDEO_MODES:
        raise ValueError(f"unknown video mode '{video}' (known: {', '.join(VIDEO_MODES)})")
    if not is_mission(path):
        raise RecorderError(f"{path}: not a mission folder")
    if is_live(path):
        raise RecorderError(f"{path.name} is being recorded right now; purge it after the flight")
    recover(path)  # a crash left it open: cut the unindexed video tail first
    con = connect(path / DB_NAME)
    rewrite = None
    try:
        leftovers = drop_unindexed_segments(con, path)  # an interrupted purge's old or new segments
        rewrite = prepare_rewrite(con, path, watch_id, mode=video)
        names = [r[0] for r in con.execute("SELECT DISTINCT name FROM profiles WHERE watch_id = ? AND name IS NOT "
                                           "NULL AND name != ''", (watch_id,))]
        needles = [watch_id] + names
        deleted = redacted = 0
        con.execute("BEGIN IMMEDIATE")
        rewrite.apply(con)
        for tid in rewrite.tracks:  # a skeleton sequence is a gait: biometric, so it goes with the image
            deleted += con.execute("DELETE FROM skeletons WHERE track_id = ?", (tid,)).rowcount
        for table, column in (("imu", "watch_id"), ("watch_status", "watch_id"), ("profiles", "watch_id"),
                              ("postures", "subject_id"), ("tags", "watch_id"), ("truth", "watch_id"),
                              ("truth_people", "watch_id")):
            deleted += con.execute(f"DELETE FROM {table} WHERE {column} = ?", (watch_id,)).rowcount
        for n in needles:
            like = f"%{n}%"
            deleted += con.execute("DELETE FROM acks WHERE subject = ? OR EXISTS (SELECT 1 FROM alerts WHERE "
                                   "alerts.t_alert_s = acks.t_alert_s AND alerts.kind = acks.kind AND "
                                   "(alerts.subject = ? OR alerts.message LIKE ?))", (n, n, like)).rowcount
            deleted += con.execute("DELETE FROM alerts WHERE subject = ? OR message LIKE ?", (n, like)).rowcount
            deleted += con.execute("DELETE FROM actions WHERE args LIKE ?", (like,)).rowcount
            deleted += con.execute("DELETE FROM events WHERE detail LIKE ?", (like,)).rowcount
            for section, value in con.execute("SELECT section, value FROM config").fetchall():
                if n in value:
                    con.execute("UPDATE config SET value = ? WHERE section = ?",
                                (value.replace(n, "[purged]"), section))
                    redacted += 1
        when = datetime.now(timezone.utc).isoformat(timespec="seconds")
        # on the timeline at the mission's start (t_s is the station clock, not 0)
        con.execute("INSERT INTO events (t_s, kind, detail) VALUES (?, 'purge', ?)", (mission_span(con)[0],
                    f"one watch's data removed on request at {when} by {_operator()}: {deleted} rows; "
                    f"video: {rewrite.frames_changed} frames {'blurred' if video == 'blur' else 'blacked out'} "
                    f"({rewrite.boxes_obscured} boxes of tracks {', '.join(rewrite.tracks) or 'none'})"))
        _meta_set(con, "purges", int(_meta_get(con, "purges", "0") or 0) + 1)
        con.execute("COMMIT")
    except BaseException:
        if con.in_transaction:
            con.execute("ROLLBACK")
        if rewrite is not None:
            rewrite.abort()
        con.close()
        raise
    try:
        rewrite.finish()
        con.execute("VACUUM")
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    finally:
        con.close()
    files = 0
    exports = path / EXPORTS_DIR
    if exports.is_dir():
        files = sum(1 for p in exports.rglob("*") if p.is_file())
        shutil.rmtree(exports)
    log.info("purge: mission %s: %d rows deleted, %d redacted, %d export files deleted, %d video frames "
             "obscured in %d rewritten segments (%d left over by an interrupted purge removed)",
             path.name, deleted, redacted, files, rewrite.frames_changed, rewrite.segments_rewritten, leftovers)
    return PurgeReport(path, deleted, redacted, files, rewrite.frames_changed, rewrite.tracks,
                       rewrite.segments_rewritten)


def _operator() -> str:
    try:
        return getpass.getuser()
    except (OSError, KeyError):
        return "unknown user"


def apply_retention(root: str | Path, days: float, *, keep: list[Path] = (), dry_run: bool = False,
                    now_unix: float | None = None) -> list[Path]:
    """Delete missions under `root` that started more than `days` ago (never one being recorded)."""
    if days <= 0:
        raise ValueError("retention needs a positive number of days")
    limit = (now_unix if now_unix is not None else time.time()) - days * 86400
    keep_set = {Path(k).resolve() for k in keep}
    gone = []
    for p in mission_dirs(root):
        if p.resolve() in keep_set or is_live(p):
            continue
        con = connect(p / DB_NAME, readonly=True)
        try:
            started = float(_meta_get(con, "started_unix", "0") or 0)
        finally:
            con.close()
        if started and started < limit:
            if not dry_run:
                shutil.rmtree(p)
            gone.append(p)
    return gone


# ---------------------------------------------------------------- tlog import

def import_tlog(tlog: str | Path, root: str | Path, *, name: str | None = None, rate_hz: float = 10.0) -> Path:
    """A telemetry-only mission from a MAVLink telemetry log (e.g. the real ArduCopter flight.tlog).

    The log's own timestamps become the mission's `t_s` (seconds from the first message); vehicle
    state is sampled at `rate_hz`; STATUSTEXT messages become events; the log itself is copied into
    the mission folder as flight.tlog.
    """
    from pymavlink import mavutil

    tlog = Path(tlog)
    if not tlog.is_file():
        raise RecorderError(f"{tlog}: no such tlog")
    rec = Recorder.create(root, station_id="import", name=name or f"tlog-{tlog.stem}", source=STATUS_IMPORTED,
                          config={"import": {"tlog": tlog.name}})
    try:
        try:
            mlog = mavutil.mavlink_connection(str(tlog), robust_parsing=True)
        except Exception as e:  # noqa: BLE001  pymavlink raises what it likes on a garbled log
            raise RecorderError(f"{tlog}: not readable as a tlog: {e}") from None
        t0 = None
        last_emit = -1e9
        st: dict = {"connected": True}
        home = None
        n = 0
        while True:
            msg = mlog.recv_match(blocking=False)
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            ts = getattr(msg, "_timestamp", None)
            if ts is None:
                continue
            if t0 is None:
                t0 = ts
            t = ts - t0
            if kind == "HEARTBEAT":
                if msg.type in (6,) or msg.autopilot == 8:  # a GCS or an invalid autopilot: not the vehicle
                    continue
                st["armed"] = bool(msg.base_mode & 128)
                st["flight_mode"] = mavutil.mode_string_v10(msg)
            elif kind == "GLOBAL_POSITION_INT":
                st["position"] = GeoPoint(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000)
                st["relative_altitude_m"] = msg.relative_alt / 1000
                st["velocity_ned_m_s"] = (msg.vx / 100, msg.vy / 100, msg.vz / 100)
                if msg.hdg != 65535:
                    st["heading_deg"] = msg.hdg / 100
            elif kind == "ATTITUDE":
                st["roll_deg"], st["pitch_deg"] = _deg(msg.roll), _deg(msg.pitch)
                st["yaw_deg"] = _deg(msg.yaw) % 360
            elif kind == "SYS_STATUS":
                if msg.battery_remaining >= 0:
                    st["battery_remaining_pct"] = float(msg.battery_remaining)
                if msg.voltage_battery not in (0, 65535):
                    st["battery_voltage_v"] = msg.voltage_battery / 1000
            elif kind == "GPS_RAW_INT":
                st["gps_fix"] = _GPS_FIX.get(msg.fix_type, "NO_GPS")
                st["gps_satellites"] = int(msg.satellites_visible) if msg.satellites_visible != 255 else 0
            elif kind == "HOME_POSITION":
                home = GeoPoint(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000)
            elif kind == "EXTENDED_SYS_STATE":
                st["landed_state"] = _LANDED.get(msg.landed_state, "unknown")
                st["in_air"] = msg.landed_state in (2, 3, 4)
            elif kind == "MISSION_CURRENT":
                st["mission_current"] = int(msg.seq)
            elif kind == "STATUSTEXT":
                rec.put_event(t, "statustext", str(msg.text).strip("\x00 "))
            if "position" in st and home is None and st.get("armed"):
                home = st["position"]
            if t - last_emit >= 1.0 / rate_hz and "position" in st:
                if "in_air" not in st:
                    st["in_air"] = st.get("armed", False) and st.get("relative_altitude_m", 0) > 0.5
                rec.put_vehicle(t, VehicleState(arrival_s=t, home=home, **st))
                last_emit = t
                n += 1
                if n % 2000 == 0:
                    rec.flush()
        rec.flush()
        if n == 0:
            raise RecorderError(f"{tlog}: no vehicle position in this log")
    except BaseException:
        rec.close()
        shutil.rmtree(rec.path, ignore_errors=True)  # a log that cannot be imported leaves no mission
        raise
    rec.close()
    shutil.copyfile(tlog, rec.tlog_path)
    con = connect(rec.path / DB_NAME)
    try:
        _meta_set(con, "status", STATUS_IMPORTED)
        _stamp_flight_time(con, t0, tlog)
    finally:
        con.close()
    log.info("imported %s as mission %s (%d telemetry rows)", tlog.name, rec.path.name, n)
    return rec.path


def _stamp_flight_time(con, t0_unix_s: float | None, tlog: Path) -> None:
    """The mission starts when the flight did (a tlog stamps each packet with the UTC time it was
    logged), not when it was imported: retention and the review's clock go by this."""
    latest = time.time() + 86400.0
    if t0_unix_s is None or not (_EARLIEST_TLOG_UNIX_S <= t0_unix_s <= latest) or not math.isfinite(t0_unix_s):
        # a logger without a clock: keep the import time, and say so
        log.warning("%s: its timestamps (first %s) are not a UTC time; the mission is dated by its import",
                    tlog.name, t0_unix_s)
        return
    started = datetime.fromtimestamp(t0_unix_s, timezone.utc)
    _meta_set(con, "started_unix", f"{t0_unix_s:.3f}")
    _meta_set(con, "started_utc", started.isoformat(timespec="milliseconds"))


_EARLIEST_TLOG_UNIX_S = 946684800.0  # 2000-01-01: MAVLink (2009) logs nothing older


def _deg(rad: float) -> float:
    return float(rad) * 57.29577951308232


_GPS_FIX = {0: "NO_GPS", 1: "NO_FIX", 2: "FIX_2D", 3: "FIX_3D", 4: "FIX_DGPS", 5: "RTK_FLOAT", 6: "RTK_FIXED"}
_LANDED = {0: "unknown", 1: "on_ground", 2: "in_air", 3: "taking_off", 4: "landing"}
