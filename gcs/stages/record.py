"""The record stage: every bus topic into the mission recorder, stamped with the station clock.

Wiring (gcs/bootstrap.py): call `open_recorder(station, root)` before the stages start (it puts the
`Recorder` in `station.ctx.recorder` and the drone link's log path in
`station.ctx.tlog_path`), then `station.add_stage("record", stage)`. The stage only queues
items (the writer thread does the work), so it never slows the pipeline. When the recorder stops on a
full disk, an Alert `recording_stopped` goes on the bus and the live station carries on.
"""
from __future__ import annotations

import asyncio
import errno
import logging
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fusion.types import Alert

if TYPE_CHECKING:
    from gcs.recording.recorder import Recorder
    from gcs.station import Station

log = logging.getLogger("gcs.stages.record")

# topic -> how the record stage subscribes to it on the bus. Every video frame comes in once, on
# "frame" (fifo: perception's frames are among them, so its tracks and detections are recorded by the
# frame's number); a fifo of frames stays short because recording one only queues it for the writer.
TOPICS: dict[str, str] = {
    "vehicle": "fifo", "frame": "fifo", "tracks": "fifo", "detections": "fifo", "imu": "fifo",
    "watch_status": "fifo", "profile": "fifo", "posture": "fifo", "tags": "fifo", "truth": "fifo",
    "alert": "fifo", "alert_ack": "fifo", "intent": "fifo", "control": "fifo", "camera": "fifo",
}

FRAMES_QUEUED = 32  # the bus's bound on frames waiting for this stage (images: memory), beyond it dropped and reported

# topic -> how one of its items goes to the recorder (alerts go through _AlertLog, which dedupes them)
Writer = Callable[["Recorder", float, Any], None]
WRITERS: dict[str, Writer] = {
    "vehicle": lambda rec, t, v: rec.put_vehicle(t, v),
    "frame": lambda rec, t, f: rec.put_frame(t, f),
    "tracks": lambda rec, t, ft: rec.put_tracks(t, _seq(ft[0]), ft[1]),
    "detections": lambda rec, t, fd: rec.put_detections(t, _seq(fd[0]), fd[1]),
    "imu": lambda rec, t, b: rec.put_imu(t, b),
    "watch_status": lambda rec, t, s: rec.put_watch_status(t, s),
    "profile": lambda rec, t, p: rec.put_profile(t, p),
    "posture": lambda rec, t, p: rec.put_posture(t, p),
    "tags": lambda rec, t, tags: rec.put_tags(t, tags.values() if isinstance(tags, dict) else tags),
    "truth": lambda rec, t, x: rec.put_truth(t, x),
    "alert_ack": lambda rec, t, a: rec.put_ack(t, a),
    "intent": lambda rec, t, i: rec.put_action(t, i),
    "control": lambda rec, t, line: rec.put_event(t, "control", line),  # who holds control, refusals
    "camera": lambda rec, t, ev: rec.put_event(t, ev.kind, ev.describe()),  # photos taken, video on/off
}


def _seq(frame) -> int:
    """The number of the frame a (frame, ...) message is about (the frame itself came on "frame")."""
    seq = getattr(frame, "seq", frame)
    if isinstance(seq, bool) or not isinstance(seq, (int, np.integer)):
        raise TypeError(f"not a frame or a frame number: {type(frame).__name__}")
    return int(seq)


def model_versions() -> dict[str, tuple[str, str]]:
    """Name -> (version, sha256) of the model files shipped in fusion/models (MODELS.md lists them)."""
    import hashlib

    out: dict[str, tuple[str, str]] = {}
    models = Path(__file__).resolve().parent.parent.parent / "fusion" / "models"
    for f in sorted(models.glob("*.onnx")) if models.is_dir() else []:
        h = hashlib.sha256(f.read_bytes()).hexdigest()
        out[f.name] = (h[:12], h)
    return out


def open_recorder(station: "Station", root: str | Path | None = None) -> "Recorder | None":
    """Create this flight's mission folder under `root` (default: config `record.dir`); None when
    recording is off. Missions a crashed station left open there are recovered and reported."""
    from gcs.recording.recorder import Recorder

    rcfg = station.cfg.get("record", {})
    root = root or rcfg.get("dir")
    if not root:
        return None
    loop = None
    try:
        loop = asyncio.get_running_loop()
    except RuntimeError:
        pass

    def stopped(reason: str) -> None:
        alert = Alert(station.clock.now(), "recording_stopped",
                      f"recording stopped ({reason}); the live view goes on, nothing more is recorded")
        target = loop or station.ctx.loop
        if target is not None and target.is_running():
            target.call_soon_threadsafe(station.bus.publish, "alert", alert)

    from gcs.recording.recorder import RecorderError

    try:
        rec = Recorder.create(root, station_id=station.cfg.get("station", {}).get("id", "gcs1"),
                              config=station.cfg, models=model_versions(), on_stop=stopped,
                              clock=station.clock.now, jpeg_quality=int(rcfg.get("jpeg_quality", 85)),
                              video_width_px=int(rcfg.get("video_width_px", 0)))
    except (OSError, sqlite3.Error, RecorderError) as e:  # a full or read-only disk: fly without recording
        reason = "disk full" if getattr(e, "errno", None) in (errno.ENOSPC, errno.EDQUOT) else str(e)
        log.error("recording not started under %s: %s", root, reason)
        station.ctx.record_error = reason
        return None
    station.ctx.recorder = rec
    station.ctx.tlog_path = rec.tlog_path
    for r in rec.recovered:
        log.warning("previous mission %s had crashed: recovered up to t=%.1f s", r.path.name, r.last_t_s)
    _apply_retention(station, Path(root), keep=rec.path)
    log.info("recording mission %s", rec.path)
    return rec


def _apply_retention(station: "Station", root: Path, keep: Path) -> None:
    days = float(station.cfg.get("record", {}).get("retention_days") or 0)
    if days > 0:
        from gcs.recording.missions import apply_retention

        for p in apply_retention(root, days, keep=[keep]):
            log.info("retention: deleted mission %s (older than %g days)", p.name, days)


async def stage(station: "Station") -> None:
    rec: Recorder | None = station.ctx.recorder
    if rec is None and station.ctx.record_error is None:
        rec = open_recorder(station)
    if rec is None:
        if station.ctx.record_error is not None:
            station.bus.publish("alert", Alert(station.clock.now(), "recording_stopped",
                                               f"recording could not start ({station.ctx.record_error}); "
                                               "the live view goes on, nothing is recorded"))
        return
    station.ctx.loop = station.ctx.loop or asyncio.get_running_loop()
    clock = station.clock.now
    subs = {topic: station.bus.subscribe(topic, policy=policy, maxsize=FRAMES_QUEUED if topic == "frame" else 100_000)
            for topic, policy in TOPICS.items()}
    rec.put_event(clock(), "recording_started", rec.path.name)
    for r in getattr(rec, "recovered", []):
        station.bus.publish("alert", Alert(clock(), "previous_crash",
                                           f"the previous mission ({r.path.name}) ended in a crash; "
                                           f"recovered up to t={r.last_t_s:.1f} s"))

    def feed(topic: str, item) -> None:
        if topic == "alert":
            alerts.seen(clock(), item)
        else:
            WRITERS[topic](rec, clock(), item)

    alerts = _AlertLog(rec, station)

    async def poll_alerts() -> None:
        while True:
            await asyncio.sleep(0.25)
            alerts.poll(clock())
            st = rec.stats  # for status lines and the web view: is the flight being recorded?
            station.state.stats["recording"] = {
                "mission": rec.path.name, "status": st.status, "active": rec.active, "frames": st.frames,
                "frames_skipped": st.frames_skipped, "written": st.written, "behind": st.queued - st.written,
                "stop_reason": rec.stop_reason}

    async def pump(topic: str) -> None:
        async for item in subs[topic]:
            try:
                feed(topic, item)
            except Exception:  # noqa: BLE001  one malformed item must not stop the recording
                log.exception("record: cannot record an item of topic %s", topic)

    try:
        await asyncio.gather(poll_alerts(), *(pump(t) for t in subs))
    finally:
        for s in subs.values():
            s.close()
        # what is still queued on the bus was had by the station: record it before closing
        for topic, s in subs.items():
            for item in s.drain():
                try:
                    feed(topic, item)
                except Exception:  # noqa: BLE001
                    pass
        alerts.poll(clock(), final=True)
        rec.put_event(clock(), "recording_stopped", "station stopped")
        await asyncio.to_thread(rec.close)


class _AlertLog:
    """Records the alerts the station had, each once.

    The alerts stage numbers alerts, drops duplicates and keeps them in `station.state.alerts`; what it
    raises itself it publishes numbered, what other stages raise arrives with id 0 and may be dropped
    as a duplicate. So: numbered alerts (bus or state) are recorded by their id; an id-0 alert is
    recorded as it came only when no alerts stage runs to number it.
    """

    def __init__(self, rec: "Recorder", station: "Station") -> None:
        self.rec, self.station = rec, station
        self.ids: set[int] = set()
        self.pending: list[tuple[float, Alert]] = []
        self.numbering = station.has_stage("alerts")

    def seen(self, t: float, a: Alert) -> None:
        if a.id:
            if a.id not in self.ids:
                self.ids.add(a.id)
                self.rec.put_alert(t, a)
        elif self.numbering:
            self.pending.append((t, a))
        else:
            self.rec.put_alert(t, a)

    def poll(self, t: float, *, final: bool = False) -> None:
        for a in list(self.station.state.alerts):
            if a.id and a.id not in self.ids:
                self.ids.add(a.id)
                self.rec.put_alert(t, a)
        # id-0 alerts the alerts stage has not numbered within a second were duplicates it dropped
        self.pending = [(tp, a) for tp, a in self.pending if t - tp < 1.0 and not final]
