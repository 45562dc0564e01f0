"""Recording: the crowd load with no dropped samples, overhead on the live pipeline, seek latency.

Three parts (all by default):
  load   30 people with watches at 50 Hz, 15 fps video, tracks with skeletons, postures, tags and
         telemetry published on the station bus in real time for `--duration` seconds with the record
         stage on; every published sample must be in the database afterwards.
  overhead  the same load without and with recording: event-loop lag (how late a 5 ms timer fires)
         and the latency of a live consumer stage, p50 / p99 / max.
  seek   a one-hour mission (`--hours`) written through the recorder, then `Mission.state_at(t)` with the
         frame decoded at 200 random times: p50 / p99 / max (goal: <= 200 ms).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import math
import random
import shutil
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusion.types import (POSTURES, Alert, CameraIntrinsics, CameraPose, Frame, GeoPoint, ImuBatch,
                          PostureEstimate, Tag, TrackSnapshot, VehicleState, WatchProfile, WatchStatus)


# ---------------------------------------------------------------- a synthetic crowd through the real types

@dataclass
class CrowdLog:
    """What the load stage published, for checking the recording against it."""

    imu_batches: int = 0
    imu_samples: int = 0
    frames: int = 0
    tags: list[tuple[float, dict[str, Tag]]] = field(default_factory=list)  # (station t published, tags)
    alerts: int = 0
    vehicle: int = 0
    postures: int = 0


def _image(w: int, h: int, k: int, boxes: list[tuple[float, float, float, float]]) -> np.ndarray:
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (70, 110, 60)
    yy = (np.arange(h) // 40 % 2).astype(np.uint8)[:, None] * 20
    img[..., 1] += yy
    for x1, y1, x2, y2 in boxes:
        img[int(y1):int(y2), int(x1):int(x2)] = (40 + k % 150, 40, 160)
    return img


async def crowd_stage(station, *, people: int = 30, watches: int | None = None, imu_hz: float = 50.0,
                      batch: int = 5, fps: float = 15.0, duration_s: float = 10.0, width_px: int = 1280,
                      height_px: int = 720, tag_hz: float = 2.0, out: CrowdLog | None = None,
                      names: dict[str, str] | None = None, seed: int = 0) -> None:
    """Publish a crowd's worth of station traffic on the bus in real time, then stop the station.

    Person i walks a circle; watch i (for i < `watches`) is worn by person i and tagged on track
    `v{i}` after a few seconds; a fall alert is raised for person 0 half way through.
    """
    rng = random.Random(seed)
    log = out or CrowdLog()
    watches = people if watches is None else watches
    bus, clock = station.bus, station.clock
    intr = CameraIntrinsics.from_hfov(width_px, height_px, 70.0)
    origin = GeoPoint(47.3977, 8.5456, 488.0)
    wids = [f"w{i:02d}" for i in range(watches)]
    for i, w in enumerate(wids):
        bus.publish("watch_status", WatchStatus(w, True, clock.now(), 90.0))
        name = (names or {}).get(w, f"Person {i}")
        bus.publish("profile", WatchProfile(w, consent=i % 5 != 4, name=name, age=20 + i, role="crew"))
    t0 = clock.now()
    next_imu = next_frame = next_tag = next_veh = t0
    seq_imu = [0] * watches
    frame_seq = 0
    fell = False
    period_imu = batch / imu_hz
    while (now := clock.now()) - t0 < duration_s:
        t = now - t0
        if now >= next_imu:
            for i, w in enumerate(wids):
                k = np.arange(batch)
                acc = np.stack([np.sin(t + k * 0.02 + i), np.cos(t + k * 0.02), 9.81 + 0 * k], 1).astype(np.float32)
                gyro = (acc[:, ::-1] * 0.1).astype(np.float32)
                bus.publish("imu", ImuBatch(w, seq_imu[i], 1000.0 + t, imu_hz, acc, gyro, None, now, 90.0))
                seq_imu[i] += 1
                log.imu_batches += 1
                log.imu_samples += batch
            next_imu += period_imu
        if now >= next_frame:
            boxes, tracks = [], []
            for i in range(people):
                a = t * 0.2 + i * 2 * math.pi / people
                cx = width_px / 2 + 0.35 * width_px * math.cos(a)
                cy = height_px / 2 + 0.35 * height_px * math.sin(a)
                box = (cx - 15, cy - 40, cx + 15, cy + 40)
                boxes.append(box)
                kp = np.zeros((17, 3), np.float32)
                kp[:, 0], kp[:, 1], kp[:, 2] = cx, np.linspace(cy - 40, cy + 40, 17), 0.9
                tracks.append(TrackSnapshot(f"v{i}", box, 0.9, frame_seq, frame_seq, 0, kp,
                                            (10 * math.cos(a), 10 * math.sin(a))))
            cam = CameraPose(t, 0.0, 0.0, 30.0, 0.0, -90.0, 0.0, intr, origin)
            frame = Frame(frame_seq, t, now, _image(width_px, height_px, frame_seq, boxes), cam)
            bus.publish("frame", frame)
            bus.publish("tracks", (frame, tracks))
            log.frames += 1
            frame_seq += 1
            next_frame += 1.0 / fps
        if now >= next_tag:
            tags = {}
            for i in range(people):
                known = i < watches and t > 2.0 + (i % 4)
                tags[f"v{i}"] = Tag(t, f"v{i}", wids[i] if known else None, 0.9 if known else 0.2,
                                    "tagged" if known else "unknown")
                bus.publish("posture", PostureEstimate(t, "video", f"v{i}", "walk" if i % 3 else "stand",
                                                       (0.1, 0.8, 0.05, 0.05)))
                log.postures += 1
            for i, w in enumerate(wids):
                bus.publish("posture", PostureEstimate(1000.0 + t, "watch", w, rng.choice(POSTURES)))
                log.postures += 1
            bus.publish("tags", list(tags.values()))
            bus.publish("truth", [(f"v{i}", wids[i] if i < watches else None) for i in range(people)])
            log.tags.append((clock.now(), tags))
            next_tag += 1.0 / tag_hz
        if now >= next_veh:
            bus.publish("vehicle", VehicleState(now, True, True, "HOLD" if t < duration_s / 2 else "MISSION",
                                                "in_air", True, GeoPoint(47.3977 + t * 1e-6, 8.5456, 518.0), 30.0,
                                                battery_remaining_pct=90 - t * 0.01))
            log.vehicle += 1
            next_veh += 0.1
        if not fell and t > duration_s / 2:
            bus.publish("alert", Alert(now, "fall", "a person fell", "v0", (10.0, 0.0)))
            log.alerts += 1
            fell = True
        wake = min(next_imu, next_frame, next_tag, next_veh)
        await asyncio.sleep(max(0.0, wake - clock.now()))
    station.stop()


async def scenario_stage(station, *, scenario: str = "crowd", duration_s: float = 10.0, fps: float = 15.0,
                         out: CrowdLog | None = None, **_ignored) -> None:
    """The simulated world's scenario (drivers/sim/world.py: people, watches with their impairments, the
    drone camera's frames, simulated perception with ground truth) published on the bus in real time."""
    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World

    log = out or CrowdLog()
    bus, clock = station.bus, station.clock
    world = World(load_scenario(scenario))
    wearer_watch = {p.person_id: (p.watch.watch_id if p.watch else None) for p in world.people}
    batches = sorted(((t, b) for w in world.watches for t, b in world.imu_batches(w.watch_id, 0.0, duration_s)),
                     key=lambda x: x[0])  # computed before the clock starts: the watches' side of the link
    for w in world.watches:
        bus.publish("watch_status", WatchStatus(w.watch_id, True, clock.now(), 90.0))
        bus.publish("profile", world.watch_profile(w.watch_id))
    perception = world.perception()
    t0 = clock.now()
    k = 0
    frame_seq = 0
    next_frame = 0.0
    render = None
    while (t := clock.now() - t0) < duration_s:
        while k < len(batches) and batches[k][0] <= t:
            b = batches[k][1]
            bus.publish("imu", ImuBatch(b.watch_id, b.seq, b.t_watch_s, b.rate_hz, b.acc_m_s2, b.gyro_rad_s,
                                        b.mag_ut, clock.now(), b.battery_pct))
            log.imu_batches += 1
            log.imu_samples += b.n
            k += 1
        if render is None and t >= next_frame:  # the camera renders off the loop, as a capture thread would
            render = asyncio.ensure_future(asyncio.to_thread(world.render, None, next_frame))
            next_frame += 1.0 / fps
        if render is not None and render.done():
            image, truth = render.result()
            render = None
            now = clock.now()
            frame = Frame(frame_seq, truth.t_s, now, image, truth.camera)
            tracks = perception.update(truth)
            bus.publish("frame", frame)
            bus.publish("tracks", (frame, tracks))
            assign = getattr(perception, "last_assignment", {}) or {}
            bus.publish("truth", [(tid, wearer_watch.get(pid)) for tid, pid in assign.items()])
            log.frames += 1
            frame_seq += 1
            if frame_seq % 2 == 0:
                bus.publish("vehicle", VehicleState(now, True, True, "HOLD", "in_air", True,
                                                    GeoPoint(47.3977, 8.5456, 513.0), 25.0))
                log.vehicle += 1
        await asyncio.sleep(0.002)
    if render is not None:
        await render
    station.stop()


def record_crowd(root: Path, *, duration_s: float, record: bool = True, people: int = 30,
                 source: str = "synthetic", **kw):
    """Run a station with the crowd load (and the record stage when `record`). Returns (log, recorder,
    loop lags in s, live consumer latencies in s)."""
    from gcs.config import load_config
    from gcs.stages import record as record_stage
    from gcs.station import Station

    cfg = load_config(None, [f"record.dir={json.dumps(str(root))}"] if record else None)
    log = CrowdLog()
    lags: list[float] = []
    latencies: list[float] = []

    async def probe(station) -> None:  # how late does a 5 ms timer fire: the loop's responsiveness
        while not station.stopping:
            t = time.perf_counter()
            await asyncio.sleep(0.005)
            lags.append(time.perf_counter() - t - 0.005)

    async def consumer(station) -> None:  # a live stage: how long from publish to its hands
        sub = station.bus.subscribe("imu")
        async for b in sub:
            latencies.append(station.clock.now() - b.arrival_s)

    async def main():
        station = Station(cfg)
        station.ctx.loop = asyncio.get_running_loop()
        rec = record_stage.open_recorder(station) if record else None
        if record:
            station.add_stage("record", record_stage.stage)
        station.add_stage("probe", probe)
        station.add_stage("consumer", consumer)
        if source == "synthetic":
            station.add_stage("crowd", lambda s: crowd_stage(s, people=people, duration_s=duration_s, out=log, **kw))
        else:
            station.add_stage("crowd", lambda s: scenario_stage(s, scenario=source, duration_s=duration_s, out=log))
        await station.run(duration_s + 30)
        return rec, station

    rec, station = asyncio.run(main())
    return log, rec, lags, latencies, station


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def _put_cost_us(root: Path, n: int = 20_000) -> dict[str, float]:
    """The loop thread's whole share of recording: one `put_*` call per bus item (median of 5 runs)."""
    from gcs.recording.recorder import Recorder

    rec = Recorder.create(root, station_id="put", max_pending_frames=10 ** 9)
    acc = np.zeros((5, 3), np.float32)
    batch = ImuBatch("w01", 0, 0.0, 50.0, acc, acc)
    tags = [Tag(0.0, f"v{i}", f"w{i}", 0.9, "tagged") for i in range(30)]
    img = np.zeros((72, 128, 3), np.uint8)
    out = {}
    for name, call in (("imu", lambda k: rec.put_imu(k, batch)), ("tags", lambda k: rec.put_tags(k, tags)),
                       ("frame", lambda k: rec.put_frame(k, Frame(k, k, k, img)))):
        runs = []
        for r in range(5):
            t = time.perf_counter()
            for k in range(r * n, (r + 1) * n):
                call(k)
            runs.append((time.perf_counter() - t) / n * 1e6)
            rec.flush(120)
        out[name] = round(statistics.median(runs), 2)
    rec.close()
    return out


# counts frames and reads the seq each JPEG carries in its COM segment (ui/overlay.encode_jpeg)
_SEQ_HOOK = """
window.__seq = -1;
const orig = URL.createObjectURL;
URL.createObjectURL = function (b) {
  if (b && b.slice) b.slice(0, 64).arrayBuffer().then(buf => {
    const m = new TextDecoder('latin1').decode(buf).match(/aerotag seq=(-?\\d+)/);
    if (m) window.__seq = parseInt(m[1]);
  });
  return orig.call(URL, b);
};
"""


def _seek_in_browser(mission: Path, *, n: int = 20) -> dict:
    import re
    import subprocess
    import sys

    from playwright.sync_api import sync_playwright

    from gcs.recording.replay import Mission

    proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", "review", str(mission), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        url = None
        while url is None:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError("gcs review did not start")
            m = re.search(r"review of .* on (http://\S+)", line)
            url = m.group(1) if m else None
        rng = random.Random(7)
        times = []
        with Mission.open(mission) as mi, sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=shutil.which("chromium") or "/usr/bin/chromium",
                                         args=["--no-sandbox", "--enable-unsafe-swiftshader"])
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.add_init_script(_SEQ_HOOK)
            page.goto(url)
            page.wait_for_function("window.__seq >= 0", timeout=60_000)
            box = page.locator("xpath=//*[text()='Time (s)']/following::input[not(@type='hidden')][1]")
            for k in range(n + 2):  # the first two warm the page up (fonts, layout), not counted
                t_rel = round(rng.uniform(1.0, mi.t1_s - mi.t0_s - 1.0), 1)
                want = mi.frame_at(mi.t0_s + t_rel).seq
                t0 = time.perf_counter()
                box.fill(str(t_rel))
                box.press("Enter")
                page.wait_for_function(f"window.__seq === {want}", timeout=10_000, polling=5)
                if k >= 2:
                    times.append(time.perf_counter() - t0)
            browser.close()
        print("view seeks (ms):", " ".join(f"{1000 * x:.0f}" for x in times))
        return {"n": n, "ms": [round(1000 * _pct(times, q), 1) for q in (0.5, 0.9, 1.0)]}
    finally:
        proc.terminate()
        proc.wait(10)


# ---------------------------------------------------------------- the one-hour mission for seeking

def write_long_mission(root: Path, *, hours: float, people: int = 30, fps: float = 15.0, width_px: int = 640,
                       height_px: int = 360, watches: int = 30, imu_hz: float = 50.0, tag_hz: float = 2.0) -> Path:
    """A mission of `hours` written through the Recorder at full rate (as fast as it goes, not in real
    time): frames (a few pre-encoded JPEGs), 30 tracks per frame, tags and postures at 2 Hz, telemetry
    and IMU at 10 Hz."""
    import cv2

    from gcs.recording.recorder import Recorder

    jpegs = []
    for k in range(8):
        img = _image(width_px, height_px, k * 20, [(50 + 60 * j, 100, 80 + 60 * j, 180) for j in range(8)])
        jpegs.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())
    rec = Recorder.create(root, station_id="bench", name="one-hour", max_pending_frames=10 ** 9)
    n_frames = int(hours * 3600 * fps)
    wids = [f"w{i:02d}" for i in range(watches)]
    acc = np.zeros((int(imu_hz / 10), 3), np.float32)
    kp = np.zeros((17, 3), np.float32)
    tag_every = max(1, int(fps / tag_hz))
    for f in range(n_frames):
        t = f / fps
        rec.put_frame_jpeg(t, f, jpegs[f % len(jpegs)], t_capture_s=t, arrival_s=t, width_px=width_px,
                           height_px=height_px)
        tracks = [TrackSnapshot(f"v{i}", (10.0 + i, 20.0, 40.0 + i, 90.0), 0.9, f, f, 0, kp, (float(i), 0.0))
                  for i in range(people)]
        rec.put_tracks(t, f, tracks)
        if f % tag_every == 0:
            rec.put_tags(t, [Tag(t, f"v{i}", wids[i] if i < watches else None, 0.9, "tagged") for i in range(people)])
        if f % max(1, int(fps / 10)) == 0:
            rec.put_vehicle(t, VehicleState(t, True, True, "MISSION", "in_air", True, GeoPoint(47.39, 8.54, 500)))
        if f % max(1, int(fps / 10)) == 0:
            for w in wids:
                rec.put_imu(t, ImuBatch(w, f, t, imu_hz, acc, acc))
        if f % tag_every == 0:  # postures of every track and watch at the tag rate
            for i in range(people):
                rec.put_posture(t, PostureEstimate(t, "video", f"v{i}", "walk", (0.1, 0.7, 0.1, 0.1)))
            for w in wids:
                rec.put_posture(t, PostureEstimate(t + 100.0, "watch", w, "walk"))
        if f % 3000 == 0:
            rec.flush(120)
    rec.close()
    return rec.path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--part", nargs="*", default=["load", "overhead", "seek", "view"],
                   choices=["load", "overhead", "seek", "view"],
                   help="view: seeks in `gcs review` of the one-hour mission in headless chromium, timed until "
                        "the page has the frame of the new time (needs the seek part's mission)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds of crowd load (load, overhead)")
    p.add_argument("--people", type=int, default=30)
    p.add_argument("--source", default="synthetic",
                   help="'synthetic' (30 people, 30 watches at 50 Hz, 15 fps, every rate exact) or a scenario name "
                        "of the simulated world, e.g. 'crowd' (its watches, impairments, rendered frames)")
    p.add_argument("--hours", type=float, default=1.0, help="length of the mission to seek in")
    p.add_argument("--seeks", type=int, default=200)
    p.add_argument("--dir", default=None, help="where to write (default: a temporary folder, deleted after)")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")


def run(args: argparse.Namespace) -> int:
    import sqlite3

    from gcs.recording.recorder import DB_NAME
    from gcs.recording.replay import Mission

    base = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="aerotag-bench-rec-"))
    results: dict = {}
    ok = True
    try:
        if "load" in args.part:
            log, rec, lags, lat, station = record_crowd(base / "load", duration_s=args.duration, people=args.people,
                                                        source=args.source)
            con = sqlite3.connect(rec.path / DB_NAME)
            rows = {t: con.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
                    for t in ("imu", "frames", "tag_sets", "telemetry", "postures", "alerts")}
            samples = con.execute("SELECT coalesce(sum(n), 0) FROM imu").fetchone()[0]
            con.close()
            missing = log.imu_samples - samples
            results["load"] = {
                "source": args.source, "duration_s": args.duration, "people": args.people, "imu_samples_published": log.imu_samples,
                "imu_samples_recorded": samples, "imu_batches": log.imu_batches, "frames_published": log.frames,
                "frames_recorded": rows["frames"], "frames_skipped": rec.stats.frames_skipped,
                "tag_sets": (len(log.tags), rows["tag_sets"]), "telemetry": (log.vehicle, rows["telemetry"]),
                "postures": (log.postures, rows["postures"]), "bus_dropped_imu": station.bus.dropped("imu"),
                "writer_max_lag_s": round(rec.stats.max_lag_s, 3), "commits": rec.stats.commits,
            }
            print(f"load ({args.source}): {log.imu_samples} IMU samples published, {samples} recorded (missing {missing}); "
                  f"frames {rows['frames']}/{log.frames} (skipped {rec.stats.frames_skipped}); tag sets "
                  f"{rows['tag_sets']}/{len(log.tags)}; postures {rows['postures']}/{log.postures}; telemetry "
                  f"{rows['telemetry']}/{log.vehicle}; writer lag max {rec.stats.max_lag_s * 1000:.0f} ms")
            ok &= missing == 0 and rows["frames"] == log.frames and rows["tag_sets"] == len(log.tags)
        if "overhead" in args.part:
            # alternate runs without and with recording, so that the (shared) machine's load hits both
            pooled: dict[bool, tuple[list, list]] = {False: ([], []), True: ([], [])}
            cpu = []
            for k, record in enumerate((False, True, False, True)):
                _, rec, lags, lat, _ = record_crowd(base / f"ovh{k}", duration_s=args.duration / 2, record=record,
                                                    people=args.people)
                pooled[record][0].extend(lags)
                pooled[record][1].extend(lat)
                if rec is not None:
                    cpu.append(rec.stats.writer_cpu_s / (args.duration / 2))
            out = {}
            for record, (lags, lat) in pooled.items():
                key = "with_recording" if record else "without_recording"
                out[key] = {"loop_lag_ms": [round(1000 * _pct(lags, q), 2) for q in (0.5, 0.99, 1.0)],
                            "consumer_latency_ms": [round(1000 * _pct(lat, q), 2) for q in (0.5, 0.99, 1.0)]}
                print(f"overhead {key}: loop lag p50/p99/max {out[key]['loop_lag_ms']} ms; live consumer "
                      f"latency p50/p99/max {out[key]['consumer_latency_ms']} ms")
            out["writer_cpu_per_s"] = round(statistics.mean(cpu), 3)
            out["put_us"] = _put_cost_us(base / "put")
            print(f"overhead: what recording costs the loop thread itself, per item: "
                  + ", ".join(f"{k} {v:.1f} us" for k, v in out["put_us"].items()))
            print(f"overhead: the writer thread (niced) used {out['writer_cpu_per_s']:.2f} CPU-s per second of "
                  f"crowd recording; the loop's own share is the put() calls")
            results["overhead"] = out
        if "seek" in args.part:
            t = time.perf_counter()
            path = write_long_mission(base / "seek", hours=args.hours)
            t_write = time.perf_counter() - t
            with Mission.open(path) as m:
                rng = random.Random(1)
                times = []
                for _ in range(args.seeks):
                    ts = rng.uniform(m.t0_s, m.t1_s)
                    t = time.perf_counter()
                    st = m.state_at(ts)
                    times.append(time.perf_counter() - t)
                    assert st.frame is not None and len(st.tracks) == 30 and st.tags
                size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
                results["seek"] = {"hours": args.hours, "write_s": round(t_write, 1), "size_mb": round(size / 1e6),
                                   "frames": m.info().frames,
                                   "state_at_ms": [round(1000 * _pct(times, q), 1) for q in (0.5, 0.99, 1.0)]}
            print(f"seek: {args.hours:g} h mission ({results['seek']['frames']} frames, {size / 1e6:.0f} MB, written "
                  f"in {t_write:.0f} s); state_at(t) with frame decode p50/p99/max "
                  f"{results['seek']['state_at_ms']} ms over {args.seeks} random seeks (goal <= 200 ms)")
            ok &= _pct(times, 1.0) <= 0.2
            if "view" in args.part and not (shutil.which("chromium") or Path("/usr/bin/chromium").exists()):
                print("view: skipped (no chromium; `make test` installs Debian's as root)")
            elif "view" in args.part:
                view = _seek_in_browser(path, n=max(10, args.seeks // 10))
                results["view"] = view
                print(f"view: {view['n']} seeks typed into the review page's time box until that frame reached the "
                      f"browser: p50/p90/max {view['ms']} ms (goal <= 200 ms; the page renders at 15 Hz)")
                ok &= view["ms"][1] <= 200
    finally:
        if not args.dir:
            shutil.rmtree(base, ignore_errors=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0 if ok else 1
