"""Mission recording and replay: round trip through the real station, crash, full disk, purge, import."""
from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from fusion.types import Alert, Frame, ImuBatch, Intent, PostureEstimate, Tag, WatchProfile, WatchStatus
from gcs.lab.benchmarks.recording import record_crowd
from gcs.recording.recorder import (DB_NAME, LOCK_NAME, SCHEMA_VERSION, STATUS_CLOSED, STATUS_CRASHED, STATUS_DISK_FULL,
                          MIGRATIONS, Recorder, RecorderError, connect)
from gcs.recording.missions import apply_retention
from gcs.recording.replay import Mission

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def crowd_mission(tmp_path_factory):
    """A 7 s crowd (8 people, 6 watches) recorded through Station + record stage."""
    root = tmp_path_factory.mktemp("missions")
    log, rec, _, _, station = record_crowd(root, duration_s=7.0, people=8, watches=6, width_px=640, height_px=360,
                                           tag_hz=2.0)  # 0.5 s between tag sets: margin for a slow machine
    return log, rec.path


def test_round_trip_tags_at_t_are_what_the_station_had(crowd_mission):
    log, path = crowd_mission
    with Mission.open(path) as m:
        assert m.meta("status") == STATUS_CLOSED
        assert len(log.tags) >= 12
        # between two publications the station had set k: replay must show exactly set k
        for (t_k, tags_k), (t_next, _) in zip(log.tags, log.tags[1:]):
            shown = m.tags_at((t_k + t_next) / 2)
            assert {k: (v.watch_id, v.state) for k, v in shown.items()} == \
                   {k: (v.watch_id, v.state) for k, v in tags_k.items()}
        assert m.tags_at(log.tags[0][0] - 0.05) == {}  # before the first tags the station had none


def test_replayed_state_has_frame_tracks_telemetry_alerts(crowd_mission):
    log, path = crowd_mission
    with Mission.open(path) as m:
        info = m.info()
        assert info.frames == log.frames and info.telemetry == log.vehicle
        mid = (m.t0_s + m.t1_s) / 2
        st = m.state_at(m.t1_s)
        assert st.frame is not None and st.frame.image.shape == (360, 640, 3)
        assert st.frame.camera is not None and st.frame.camera.intrinsics.width_px == 640
        assert sorted(t.track_id for t in st.tracks) == sorted(f"v{i}" for i in range(8))
        assert all(t.keypoints.shape == (17, 3) for t in st.tracks)
        assert st.vehicle.flight_mode == "MISSION" and st.vehicle.armed
        assert [a.kind for a in st.alerts] == ["fall"]
        assert m.state_at(m.t0_s + 0.5).alerts == []
        # profiles: a consented one has the name, a refused one (w04) only its flag
        assert st.profiles["w00"].name == "Person 0"
        assert st.profiles["w04"].consent is False and st.profiles["w04"].name is None
        # recorded IMU samples decode back to what was published
        acc = np.frombuffer(m.con.execute("SELECT acc FROM imu LIMIT 1").fetchone()[0], "<f4").reshape(-1, 3)
        assert acc.shape == (5, 3) and abs(acc[0, 2] - 9.81) < 1e-5
        # a frame in the middle matches the nearest earlier frame time
        f = m.frame_at(mid)
        times = m.frame_times()
        assert f is not None and f.arrival_s <= mid + 1e-6 or times[0] > mid


def test_timeline_events_search_and_person_intervals(crowd_mission):
    _, path = crowd_mission
    with Mission.open(path) as m:
        events = m.events()
        kinds = [e.kind for e in events]
        assert "alert" in kinds and "mode" in kinds
        fall = next(e for e in events if e.kind == "alert")
        assert m.next_event(m.t0_s, kinds=("alert",)).t_s == fall.t_s
        assert m.next_event(fall.t_s, kinds=("alert",)) is None
        assert m.find_watch("person 3") == ["w03"]
        assert m.find_watch("PERSON 4") == []  # w04 refused consent: its name was never stored
        spans = m.intervals("w03")
        assert len(spans) == 1 and spans[0].track_ids == ("v3",)
        assert spans[0].t0_s - m.t0_s > 4.0  # tagged only after ~5 s (2 + 3 % 4)
        assert m.posture_timeline("v1")[0][1] == "walk"


def test_schema_migrates_an_old_mission_and_refuses_a_newer_one(tmp_path):
    db = tmp_path / "m" / DB_NAME
    db.parent.mkdir()
    con = sqlite3.connect(db)
    con.executescript(MIGRATIONS[0] + "PRAGMA user_version=1;")
    con.execute("INSERT INTO alerts (id, t_s, kind, message) VALUES (1, 2.0, 'fall', 'x')")
    con.commit()
    con.close()
    with Mission.open(db.parent) as m:  # migrated on open: the old alert reads with the new columns
        assert m.con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert m.alerts_until(5.0)[0].severity == "warning"
    con = sqlite3.connect(db)
    con.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    con.commit()
    con.close()
    with pytest.raises(RecorderError, match="newer than this gcs knows"):
        Mission.open(db.parent)
    with pytest.raises(RecorderError, match="not a mission folder"):
        Mission.open(tmp_path)


def test_malformed_items_are_skipped_not_fatal(tmp_path):
    rec = Recorder.create(tmp_path, station_id="t")
    rec.put_imu(1.0, "not a batch")  # type: ignore[arg-type]
    rec.put_tags(1.0, [Tag(1.0, "v1", "w1", 0.9, "tagged")])
    assert rec.flush()
    rec.close()
    assert rec.stats.bad_items == 1 and rec.stats.status == STATUS_CLOSED
    with Mission.open(rec.path) as m:
        assert m.tags_at(2.0)["v1"].watch_id == "w1"


# ---------------------------------------------------------------- crash: a real process, SIGKILL

CRASH_SCRIPT = textwrap.dedent("""
    import sys, time, numpy as np
    sys.path.insert(0, {repo!r})
    from fusion.types import Frame, ImuBatch, VehicleState
    from gcs.recording.recorder import Recorder
    rec = Recorder.create({root!r}, station_id="crash")
    print(rec.path, flush=True)
    t0 = time.monotonic(); k = 0
    img = np.full((240, 320, 3), 90, np.uint8)
    while True:
        t = time.monotonic() - t0
        rec.put_imu(t, ImuBatch("w01", k, t, 50.0, np.zeros((5, 3)), np.zeros((5, 3))))
        rec.put_vehicle(t, VehicleState(arrival_s=t, flight_mode="MISSION"))
        if k % 3 == 0:
            rec.put_frame(t, Frame(k, t, t, img))
        print(f"{{k}} {{t:.4f}}", flush=True)
        k += 1
        time.sleep(0.02)
""")


def test_sigkill_mid_flight_loses_at_most_a_second_and_next_start_recovers(tmp_path):
    root = tmp_path / "missions"
    proc = subprocess.Popen([sys.executable, "-c", CRASH_SCRIPT.format(repo=str(REPO), root=str(root))],
                            stdout=subprocess.PIPE, text=True)
    try:
        path = Path(proc.stdout.readline().strip())
        last = None
        while True:
            line = proc.stdout.readline()
            k, t = line.split()
            last = (int(k), float(t))
            if last[1] > 3.0:
                break
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        for line in proc.stdout.read().splitlines():  # what it printed before the kill, still in the pipe
            parts = line.split()
            if len(parts) == 2:
                last = (int(parts[0]), float(parts[1]))
    finally:
        proc.kill()
        proc.wait()
    assert (path / LOCK_NAME).exists()  # it never closed
    # the next station start on the same root notes the crash and recovers the mission
    rec = Recorder.create(root, station_id="next")
    rec.close()
    assert [r.path for r in rec.recovered] == [path]
    with Mission.open(rec.path) as nxt:
        assert any(e.kind == "event" and "previous_crash" in e.text for e in nxt.events())
    with Mission.open(path) as m:
        assert m.meta("status") == STATUS_CRASHED
        assert not (path / LOCK_NAME).exists()
        crash = [e for e in m.events() if e.text.startswith("crash")]
        assert len(crash) == 1
        last_imu = m.con.execute("SELECT max(t_s), max(seq) FROM imu").fetchone()
        assert last_imu[0] >= last[1] - 1.0, f"lost {last[1] - last_imu[0]:.2f} s"
        assert last_imu[1] >= last[0] - 50
        # every indexed frame decodes; no bytes after the last indexed one remain in the segment
        seq = m.con.execute("SELECT max(seq) FROM frames").fetchone()[0]
        assert m.frame_by_seq(seq).image.shape == (240, 320, 3)
        seg, end = m.con.execute("SELECT segment, max(offset + length) FROM frames GROUP BY segment "
                                 "ORDER BY segment DESC LIMIT 1").fetchone()
        assert (path / "video" / f"{seg:06d}.mjpg").stat().st_size == end
    # opening it again is a no-op: one crash note, not two
    with Mission.open(path) as m:
        assert len([e for e in m.events() if e.text.startswith("crash")]) == 1


# ---------------------------------------------------------------- full disk

@pytest.fixture
def small_disk(tmp_path):
    """An 8 MB ext4 filesystem on a loop device (root), else None."""
    img, mnt = tmp_path / "disk.img", tmp_path / "mnt"
    mnt.mkdir()
    subprocess.run(["truncate", "-s", "8M", str(img)], check=True)
    ok = subprocess.run(["mkfs.ext4", "-q", "-F", str(img)], capture_output=True).returncode == 0
    ok = ok and subprocess.run(["mount", "-o", "loop", str(img), str(mnt)], capture_output=True).returncode == 0
    if not ok:
        pytest.skip("cannot loop-mount a small filesystem here (needs root); see RLIMIT test")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_full_disk_stops_recording_with_an_alert_while_the_station_goes_on(small_disk):
    from gcs.config import load_config
    from gcs.stages import record as record_stage
    from gcs.station import Station

    cfg = load_config(None, [f"record.dir={json.dumps(str(small_disk))}"])
    alerts, frames_seen = [], []
    rng = np.random.default_rng(0)
    noise = [rng.integers(0, 255, (240, 320, 3), np.uint8) for _ in range(4)]  # ~60 kB JPEGs: fills fast

    async def video(station):
        for k in range(400):
            station.bus.publish("frame", Frame(k, k / 15, station.clock.now(), noise[k % 4]))
            station.bus.publish("imu", ImuBatch("w01", k, k / 15, 50.0, np.zeros((5, 3)), np.zeros((5, 3))))
            await asyncio.sleep(1 / 60)
        station.stop()

    async def live(station):  # the live view: keeps getting frames after the recorder stopped
        async for f in station.bus.subscribe("frame", policy="latest"):
            frames_seen.append((station.clock.now(), f.seq))

    async def watch_alerts(station):
        async for a in station.bus.subscribe("alert"):
            alerts.append((station.clock.now(), a))

    async def main():
        station = Station(cfg)
        rec = record_stage.open_recorder(station)
        for name, st in (("record", record_stage.stage), ("video", video), ("live", live), ("alerts", watch_alerts)):
            station.add_stage(name, st)
        await station.run(60)
        return rec

    rec = asyncio.run(main())
    assert not rec.active and rec.stats.status == STATUS_DISK_FULL and rec.stop_reason == "disk full"
    stops = [(t, a) for t, a in alerts if a.kind == "recording_stopped"]
    assert len(stops) == 1 and "disk full" in stops[0][1].message
    assert rec.stats.dropped_after_stop > 0
    with Mission.open(rec.path) as m:  # what was recorded before is intact and readable (no SIGBUS)
        n = m.info().frames
        assert 0 < n < 400
        last_recorded = m.con.execute("SELECT max(seq) FROM frames").fetchone()[0]
        assert m.frame_by_seq(last_recorded) is not None
    # the live view went on: it kept getting frames well after the recording had stopped
    assert frames_seen[-1][0] > stops[0][0] and frames_seen[-1][1] > last_recorded + 50
    # a station started on the still-full disk flies without recording, and says so
    station2 = Station(cfg)
    assert record_stage.open_recorder(station2) is None and station2.ctx.record_error


# ---------------------------------------------------------------- privacy

def _all_bytes(folder: Path) -> bytes:
    return b"".join(p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file())


def test_purge_leaves_no_trace_of_one_watch(tmp_path, caplog):
    from gcs.recording.missions import purge_watch

    secret_id, secret_name = "watch-QX93-alice", "Alice Quennell-Zybrowski"
    other_id, other_name = "watch-KB11-bob", "Bob Tamberlane"
    caplog.set_level(logging.DEBUG)
    rec = Recorder.create(tmp_path, station_id="p", max_pending_frames=10 ** 6)  # faster than real time
    for k in range(200):
        t = k * 0.05
        for wid in (secret_id, other_id):
            rec.put_imu(t, ImuBatch(wid, k, t, 50.0, np.full((5, 3), k, np.float32), np.zeros((5, 3))))
            rec.put_posture(t, PostureEstimate(t, "watch", wid, "walk"))
        rec.put_tags(t, [Tag(t, "v1", secret_id, 0.9, "tagged"), Tag(t, "v2", other_id, 0.8, "tagged")])
        rec.put_frame(t, Frame(k, t, t, np.full((120, 160, 3), k % 250, np.uint8)))
    rec.put_profile(0.1, WatchProfile(secret_id, True, secret_name, 31, "medic"))
    rec.put_profile(0.1, WatchProfile(other_id, True, other_name, 40))
    rec.put_watch_status(0.2, WatchStatus(secret_id, False, 0.2))
    rec.put_alert(3.0, Alert(3.0, "watch_offline", f"watch {secret_id} went silent", secret_id))
    rec.put_alert(4.0, Alert(4.0, "fall", "a person fell", "v2"))
    rec.put_ack(5.0, Alert(3.0, "watch_offline", "", secret_id, id=1, acknowledged_s=5.0, acknowledged_by="pilot"))
    rec.put_action(6.0, Intent("follow", {"track": "v1", "watch": secret_id}))
    rec.put_event(7.0, "note", f"{secret_name} left the area")
    rec.close()
    (rec.path / "exports").mkdir()
    (rec.path / "exports" / "tags.csv").write_text(f"1.0,v1,{secret_id}\n")
    blob = _all_bytes(rec.path)
    assert secret_id.encode() in blob and secret_name.encode() in blob  # the search below can find them

    report = purge_watch(rec.path, secret_id)
    assert report.rows_deleted > 600 and report.files_deleted == 1
    blob = _all_bytes(rec.path)
    assert secret_id.encode() not in blob and secret_name.encode() not in blob
    assert b"QX93" not in blob and b"Quennell" not in blob
    with Mission.open(rec.path) as m:  # the other person is untouched, the mission still reviews
        assert m.find_watch("bob") == [other_id] and m.find_watch("alice") == []
        assert set(m.tags_at(9.0)) == {"v2"}
        assert [a.kind for a in m.alerts_until(10)] == ["fall"]
        assert m.con.execute("SELECT count(*) FROM imu").fetchone()[0] == 200
        assert m.info().frames == 200
    logged = "\n".join(r.getMessage() for r in caplog.records)
    assert secret_name not in logged and other_name not in logged


def test_retention_deletes_old_missions_only(tmp_path):
    from gcs.recording.missions import apply_retention, list_missions

    old = Recorder.create(tmp_path, station_id="a", name="old")
    old.close()
    new = Recorder.create(tmp_path, station_id="a", name="new")
    new.close()
    con = connect(old.path / DB_NAME)
    con.execute("UPDATE meta SET value = ? WHERE key = 'started_unix'", (str(time.time() - 40 * 86400),))
    con.close()
    assert apply_retention(tmp_path, 30, dry_run=True) == [old.path] and old.path.exists()
    assert apply_retention(tmp_path, 30) == [old.path]
    assert [i.mission_id for i in list_missions(tmp_path)] == ["new"]
    with pytest.raises(ValueError):
        apply_retention(tmp_path, 0)


def _gcs(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True, cwd=cwd or REPO)


@pytest.mark.slow
def test_real_flight_tlog_imports_as_a_telemetry_only_mission(tmp_path):
    from drivers.datasets import flight_tlog

    r = _gcs("missions", "--dir", str(tmp_path), "import-tlog", str(flight_tlog()))
    assert r.returncode == 0, r.stderr
    path = Path(r.stdout.strip().splitlines()[-1])
    with Mission.open(path) as m:
        info = m.info()
        assert info.frames == 0 and 30 * 60 < info.duration_s < 45 * 60 and info.telemetry > 10_000
        modes = {e.text for e in m.events() if e.kind == "mode"}
        assert any("LOITER" in x for x in modes) and any("RTL" in x for x in modes)
        assert any(e.kind == "armed" for e in m.events())
        v = m.vehicle_at(m.t0_s + 600)
        assert v.position is not None and -36 < v.position.latitude_deg < -35  # the log flew near Canberra
        assert (path / "flight.tlog").stat().st_size == flight_tlog().stat().st_size
    r = _gcs("missions", "--dir", str(tmp_path), "list")
    assert r.returncode == 0 and path.name in r.stdout and "imported" in r.stdout
    r = _gcs("review", str(path), "--port", "0", "--duration", "2", "--play", "--speed", "32")
    assert r.returncode == 0 and "review of tlog-flight" in r.stdout and "0 frames" in r.stdout, r.stderr[-2000:]
    # dated by the flight (2015-07-18, the log's own clock), not by the import: retention goes by it
    with Mission.open(path) as m:
        assert m.info().started_utc.startswith("2015-07-18"), m.info().started_utc
    flown_then = datetime(2015, 7, 18, 5, 5, tzinfo=timezone.utc).timestamp()
    assert apply_retention(tmp_path, 1, now_unix=flown_then + 3 * 3600, dry_run=True) == []
    assert apply_retention(tmp_path, 365, dry_run=True) == [path]


def test_a_tlog_without_a_utc_clock_is_dated_by_its_import(tmp_path):
    import struct

    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1)
    tlog = tmp_path / "noclock.tlog"
    with open(tlog, "wb") as f:
        for i in range(20):  # a logger that counted microseconds from boot
            for m in (mavlink2.MAVLink_heartbeat_message(2, 3, 128, 0, 4, 3),
                      mavlink2.MAVLink_global_position_int_message(i, -353_000_000, 1_491_000_000, 5000, 1000, 0, 0, 0, 0)):
                f.write(struct.pack(">Q", (5 + i) * 1_000_000) + m.pack(mav))
    before = time.time()
    r = _gcs("missions", "--dir", str(tmp_path), "import-tlog", str(tlog))
    assert r.returncode == 0, r.stderr
    assert "not a UTC time" in r.stderr
    with Mission.open(Path(r.stdout.strip().splitlines()[-1])) as m:
        assert m.info().started_unix >= before - 5


def test_missions_search_cli_lists_where_and_when(crowd_mission):
    _, path = crowd_mission
    r = _gcs("missions", "search", str(path), "Person 2")
    assert r.returncode == 0, r.stderr
    assert "w02: 1 interval(s)" in r.stdout and "tracks v2" in r.stdout
    r = _gcs("missions", "search", str(path), "Nobody Atall")
    assert r.returncode == 1 and "nobody matching" in r.stdout


def test_missions_cli_reports_bad_input_clearly(tmp_path):
    r = _gcs("missions", "--dir", str(tmp_path / "nope"), "list")
    assert r.returncode == 1 and "no such folder" in r.stderr
    r = _gcs("missions", "--dir", str(tmp_path), "import-tlog", str(tmp_path / "missing.tlog"))
    assert r.returncode == 1 and "no such tlog" in r.stderr
    r = _gcs("missions", "purge", str(tmp_path), "--watch", "w1")
    assert r.returncode == 1 and "not a mission folder" in r.stderr


def test_alerts_are_recorded_as_the_station_had_them_with_acknowledgements(tmp_path):
    from gcs.config import load_config
    from gcs.stages import record as record_stage
    from gcs.stages.alerts import alerts_stage
    from gcs.station import Station

    cfg = load_config(None, [f"record.dir={json.dumps(str(tmp_path))}"])
    at_end: list = []  # the station's alerts at the end, as it had them

    async def pilot(station):
        bus = station.bus
        await asyncio.sleep(0.3)
        for _ in range(3):  # the same alert three times in a second: the alerts stage keeps one
            bus.publish("alert", Alert(station.clock.now(), "link_lost", "drone link lost"))
            await asyncio.sleep(0.3)
        await asyncio.sleep(0.5)
        live = list(station.state.alerts)
        bus.publish("intent", Intent("ack_alert", {"id": live[0].id}, origin="pilot@127.0.0.1"))
        await asyncio.sleep(1.0)
        at_end.extend(station.state.alerts)
        station.stop()

    async def main():
        station = Station(cfg)
        rec = record_stage.open_recorder(station)
        station.add_stage("record", record_stage.stage)
        station.add_stage("alerts", alerts_stage)
        station.add_stage("pilot", pilot)
        await station.run(30)
        return rec, station

    rec, station = asyncio.run(main())
    live = at_end
    assert len(live) == 1 and live[0].acknowledged_s is not None
    with Mission.open(rec.path) as m:
        recorded = m.alerts_until(m.t1_s + 10)
        assert [(a.kind, a.id) for a in recorded] == [("link_lost", 1)]
        assert recorded[0].acknowledged_by == "pilot@127.0.0.1"
        assert m.alerts_until(live[0].acknowledged_s - 0.05)[0].acknowledged_s is None  # not yet acked then


RLIMIT_SCRIPT = textwrap.dedent("""
    import json, resource, signal, sys, numpy as np
    sys.path.insert(0, {repo!r})
    from fusion.types import Frame, ImuBatch
    from gcs.recording.recorder import Recorder
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (2_000_000, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
    stops = []
    rec = Recorder.create({root!r}, station_id="fsize", on_stop=stops.append, max_pending_frames=10 ** 6)
    noise = np.random.default_rng(0).integers(0, 255, (240, 320, 3), np.uint8)
    for k in range(200):
        rec.put_frame(k / 15, Frame(k, k / 15, k / 15, noise))
        rec.put_imu(k / 15, ImuBatch("w01", k, k / 15, 50.0, np.zeros((5, 3)), np.zeros((5, 3))))
        if k % 10 == 0:
            rec.flush()
    rec.close()
    print(json.dumps({{"status": rec.stats.status, "reason": rec.stop_reason, "stops": stops,
                      "frames": rec.stats.frames, "dropped": rec.stats.dropped_after_stop, "path": str(rec.path)}}))
""")


def test_file_size_limit_stops_recording_cleanly(tmp_path):
    """The same full-disk path without root: RLIMIT_FSIZE makes writes past 2 MB fail with EFBIG."""
    r = subprocess.run([sys.executable, "-c", RLIMIT_SCRIPT.format(repo=str(REPO), root=str(tmp_path))],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["status"] == STATUS_DISK_FULL and out["stops"] == ["disk full"] and out["dropped"] > 0
    assert 0 < out["frames"] < 200
    with Mission.open(out["path"]) as m:
        assert m.meta("status") == STATUS_DISK_FULL
        assert any(e.text.startswith("recording_stopped") for e in m.events())
        seq = m.con.execute("SELECT max(seq) FROM frames").fetchone()[0]
        assert m.frame_by_seq(seq).image.shape == (240, 320, 3)  # every indexed frame is whole


def _rerun_tag_sets(m: Mission, method: str = "paper-posture") -> list[tuple[float, list]]:
    sets = m.con.execute("SELECT id, t_s FROM tag_sets WHERE method = ? ORDER BY t_s", (method,)).fetchall()
    return [(t, sorted(m.con.execute("SELECT track_id, watch_id FROM tags WHERE set_id = ?", (sid,)).fetchall()))
            for sid, t in sets]


def test_rerun_fusion_is_stored_beside_live_and_causal(crowd_mission, tmp_path):
    import shutil

    from gcs.recording.replay import rerun_fusion

    _, path = crowd_mission
    copy = tmp_path / "copy"
    shutil.copytree(path, copy)
    with Mission.open(copy) as m:
        live_before = {k: v.watch_id for k, v in m.tags_at(m.t1_s).items()}
    r = _gcs("missions", "rerun", str(copy), "--method", "paper-posture")
    assert r.returncode == 0 and "steps re-computed" in r.stdout, r.stderr
    r = _gcs("missions", "rerun", str(copy), "--method", "no-such-method")
    assert r.returncode == 1 and "valid: aerotag" in r.stderr
    with Mission.open(copy) as m:
        assert m.methods() == ["live", "paper-posture"]
        assert {k: v.watch_id for k, v in m.tags_at(m.t1_s).items()} == live_before  # live untouched
        rerun = m.tags_at(m.t1_s, method="paper-posture")
        assert set(rerun) == {f"v{i}" for i in range(8)}
        full = _rerun_tag_sets(m)
        cut = (m.t0_s + m.t1_s) / 2
        # causal: the same re-run on the mission cut at `cut` gives the same tags up to the cut
        m.con.execute("DELETE FROM postures WHERE t_s > ?", (cut,))
        m.con.execute("DELETE FROM imu WHERE t_s > ?", (cut,))
        rerun_fusion(m, "paper-posture")
        part = _rerun_tag_sets(m)
    before_cut = [x for x in full if x[0] <= cut - 0.5]
    assert len(before_cut) >= 3
    assert part[:len(before_cut)] == before_cut


def test_a_hindsight_rerun_gives_each_track_the_tag_it_ended_with_over_its_whole_length(crowd_mission, tmp_path):
    import shutil

    _, path = crowd_mission
    copy = tmp_path / "copy"
    shutil.copytree(path, copy)
    for extra in ([], ["--hindsight"]):
        r = _gcs("missions", "rerun", str(copy), "--method", "paper-posture", *extra)
        assert r.returncode == 0 and "steps re-computed" in r.stdout, r.stderr
    assert "paper-posture+hindsight" in r.stdout
    with Mission.open(copy) as m:
        assert m.methods() == ["live", "paper-posture", "paper-posture+hindsight"]
        causal = _rerun_tag_sets(m)
        seen = _rerun_tag_sets(m, "paper-posture+hindsight")
    assert [t for t, _ in seen] == [t for t, _ in causal]  # the same steps at the same times
    final = {tr: w for _, tags in causal for tr, w in tags}
    assert len(set(final.values()) - {None}) >= 3, final  # the causal run ended with tags to carry
    changed = 0
    for (_, before), (_, after) in zip(causal, seen):
        assert [tr for tr, _ in after] == [tr for tr, _ in before]
        assert all(w == final[tr] for tr, w in after)
        changed += sum(a != b for a, b in zip(after, before))
    assert changed > 0  # early steps, before the causal run knew, now carry the final tag


def test_a_busy_database_delays_the_recording_but_does_not_stop_it(tmp_path):
    from gcs.recording.replay import rerun_fusion

    rec = Recorder.create(tmp_path, station_id="busy")
    other = sqlite3.connect(rec.path / DB_NAME, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")  # another process holds the write lock (longer than busy_timeout)
    for k in range(50):
        rec.put_imu(k * 0.02, ImuBatch("w01", k, k * 0.02, 50.0, np.zeros((5, 3)), np.zeros((5, 3))))
    time.sleep(6.0)
    assert rec.active
    other.execute("ROLLBACK")
    other.close()
    assert rec.flush(30)
    with pytest.raises(RecorderError, match="being recorded right now"):
        rerun_fusion(rec.path, "paper-posture")
    rec.close()
    assert rec.stats.status == STATUS_CLOSED
    with Mission.open(rec.path) as m:
        assert m.con.execute("SELECT count(*), max(seq) FROM imu").fetchone() == (50, 49)


def test_read_only_review_changes_no_byte_of_the_mission(crowd_mission, tmp_path):
    import hashlib
    import shutil

    from gcs.recording.replay import rerun_fusion

    _, path = crowd_mission
    copy = tmp_path / "evidence"
    shutil.copytree(path, copy)

    def digest() -> dict[str, str]:
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(copy.rglob("*")) if p.is_file()}

    before = digest()
    with Mission.open(copy, read_only=True) as m:
        st = m.state_at((m.t0_s + m.t1_s) / 2)
        assert st.frame is not None and st.tags and m.read_only
        assert m.find_watch("person 1") == ["w01"]
        with pytest.raises(RecorderError, match="read-only"):
            rerun_fusion(m, "paper-posture")
    assert digest() == before
    (copy / (DB_NAME + "-wal")).write_bytes(b"x" * 100)  # a mission that was not closed: refused, not misread
    with pytest.raises(RecorderError, match="was not closed"):
        Mission.open(copy, read_only=True)


def test_frames_stored_smaller_replay_at_the_size_boxes_are_measured_in(tmp_path):
    import cv2

    rec = Recorder.create(tmp_path, station_id="small", video_width_px=320, max_pending_frames=10 ** 6)
    img = np.zeros((360, 640, 3), np.uint8)
    img[100:200, 400:500] = (0, 0, 255)  # a red person-sized block
    rec.put_frame(1.0, Frame(1, 1.0, 1.0, img))
    rec.close()
    with Mission.open(rec.path) as m:
        seq, _, jpeg = m.jpeg_at(2.0)
        stored = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert stored.shape == (180, 320, 3)  # half the bytes on disk
        frame = m.frame_at(2.0)
        assert frame.image.shape == (360, 640, 3)
        assert frame.image[150, 450, 2] > 200 and frame.image[150, 300, 2] < 50  # where the box says


def test_station_start_applies_retention_and_reports_recording_state(tmp_path):
    from gcs.config import load_config
    from gcs.stages import record as record_stage
    from gcs.station import Station

    old = Recorder.create(tmp_path, station_id="a", name="old-flight")
    old.close()
    con = connect(old.path / DB_NAME)
    con.execute("UPDATE meta SET value = ? WHERE key = 'started_unix'", (str(time.time() - 10 * 86400),))
    con.close()
    cfg = load_config(None, [f"record.dir={json.dumps(str(tmp_path))}", "record.retention_days=7"])
    seen: dict = {}  # the recording's status as the station showed it

    async def main():
        station = Station(cfg)
        rec = record_stage.open_recorder(station)
        station.add_stage("record", record_stage.stage)

        async def stop_soon(st):
            await asyncio.sleep(0.8)
            seen.update(st.state.stats.get("recording", {}))
            st.stop()

        station.add_stage("stop", stop_soon)
        await station.run(10)
        return rec, station

    rec, station = asyncio.run(main())
    assert not old.path.exists() and rec.path.exists()
    assert seen["mission"] == rec.path.name and seen["active"] and seen["status"] == "recording"


def test_rerun_with_another_watch_posture_model_reclassifies_the_recorded_imu(crowd_mission, tmp_path):
    import shutil

    _, path = crowd_mission
    copy = tmp_path / "copy"
    shutil.copytree(path, copy)
    model = REPO / "fusion" / "models" / "posture_watch.onnx"
    r = _gcs("missions", "rerun", str(copy), "--method", "aerotag", "--watch-model", str(model))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "aerotag+posture_watch.onnx:" in r.stdout
    from fusion.types import POSTURE_LABELS
    from gcs.recording.replay import _recorded_estimates, _with_watch_postures_from_imu

    with Mission.open(copy) as m:
        assert "aerotag+posture_watch.onnx" in m.methods()
        assert set(m.tags_at(m.t1_s, method="aerotag+posture_watch.onnx")) == {f"v{i}" for i in range(8)}
        stream = _with_watch_postures_from_imu(m.con, _recorded_estimates(m.con), model)
        first_watch_t = m.con.execute("SELECT min(t_watch_s) FROM imu WHERE watch_id = 'w00'").fetchone()[0]
        w00 = [(t, e) for t, e in stream if e.subject_id == "w00" and e.probs]
        assert len(w00) >= 1 and all(e.posture in POSTURE_LABELS and len(e.probs) == 4 for _, e in w00)
        assert w00[0][1].t_s >= first_watch_t + 6.0 - 0.1  # a window needs 6 s of the watch's samples
        assert np.allclose(np.diff([e.t_s for _, e in w00]), 0.5, atol=0.25)  # one per live emission (2 Hz)
        for t_station, e in w00:  # made no earlier than the station had that window's end
            had = m.con.execute("SELECT min(t_s) FROM imu WHERE watch_id = 'w00' AND t_watch_s + (n - 1) / rate_hz "
                                ">= ? - 1e-6", (e.t_s,)).fetchone()[0]
            assert t_station >= had - 1e-9
            assert e.acc_lin_m_s2 is not None  # with the motion of its IMU, as live
    r = _gcs("missions", "rerun", str(copy), "--method", "aerotag", "--watch-model", str(tmp_path / "none.onnx"))
    assert r.returncode == 1 and "no watch posture model" in r.stderr


def test_simulator_truth_is_matched_to_tracks_and_unbindable_rows_are_skipped(tmp_path):
    from fusion.types import TrackSnapshot
    from gcs.recording.export import accuracy_over_time

    rec = Recorder.create(tmp_path, station_id="truth", max_pending_frames=10 ** 6)
    img = np.zeros((120, 160, 3), np.uint8)
    for k in range(10):
        t = 1.0 + k * 0.1
        f = Frame(k, t, t, img)
        rec.put_tracks(t, f, [TrackSnapshot("v1", (10, 10, 30, 60), 0.9, k, k, 0),
                              TrackSnapshot("v2", (100, 10, 120, 60), 0.9, k, k, 0)])
        rec.put_truth(t, {"seq": k, "t_capture_s": t, "people": [  # as gcs/stages/sim_truth.py publishes it
            {"person_id": "p1", "watch_id": "w1", "box_xyxy": [11, 11, 31, 61], "ground_en_m": [1.0, 2.0],
             "visible_fraction": 1.0},
            {"person_id": "p2", "watch_id": None, "box_xyxy": [99, 9, 119, 59], "ground_en_m": None,
             "visible_fraction": 0.8}]})
        rec.put_tags(t, [Tag(t, "v1", "w1", 0.9, "tagged"), Tag(t, "v2", None, 0.1, "unknown")])
    rec.put_event(2.0, "note", ["a list SQLite cannot bind"])  # type: ignore[arg-type]
    rec.put_event(2.1, "note", "fine")
    rec.close()
    assert rec.stats.status == STATUS_CLOSED and rec.stats.bad_items == 1
    with Mission.open(rec.path) as m:
        truth = m.truth_by_time()
        assert len(truth) == 10 and truth[0][1] == {"v1": "w1", "v2": None}
        assert [x[1] for x in accuracy_over_time(m, bin_s=10.0)] == [1.0]
        assert [e.text for e in m.events() if e.text.startswith("note")] == ["note: fine"]
