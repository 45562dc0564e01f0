"""A real phone recording through `gcs watch-bridge`: does the station get what the phone measured?

Real data: the UCI HAPT recordings (a smartphone on the waist, 50 Hz) of the subjects the watch
posture model never trained on (5, 10, 15, 20, 25, 30). Each recording is served the way phyphox
serves a run (drivers/sim/phone_apps.PhyphoxServer over real HTTP): acceleration with g in m/s^2 and
the gyroscope on their own timelines (gyro `--gyro-offset-ms` later, both with `--jitter-ms` of
timestamp jitter, as phones stamp sensor events apart). The bridge polls it, resamples to 50 Hz and
publishes over real Zenoh (loopback) to a station WatchLink. Reported per recording and overall:
  samples   received / expected at 50 Hz over the recording
  rms       bridged minus recorded (interpolated at the same instants), acc m/s^2 and gyro rad/s
  agree     the committed posture_watch.onnx on 6 s windows (hop 1 s) of the bridged stream vs of the
            recording itself: the fraction of windows labelled the same
  acc       accuracy of both against HAPT's labels (walking, stairs = walk; sit, stand, lie = stand,
            as the model is trained; windows with >= 90 % one posture; "unknown" counts as wrong)
Nothing here is tuned: the bridge's settings are its defaults.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HELD_OUT = (5, 10, 15, 20, 25, 30)
# The network says still for a resting wrist wherever it rests; fall needs an impact (docs/posture.md),
# so HAPT's lying is still here: walk, upstairs, downstairs -> walk; sit, stand, lie -> stand.
STILL_AS_STAND = {1: "walk", 2: "walk", 3: "walk", 4: "stand", 5: "stand", 6: "stand"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--subjects", type=int, nargs="*", default=list(HELD_OUT),
                   help="HAPT subjects (default: the watch model's held-out ones)")
    p.add_argument("--seconds", type=float, default=None, help="use only the first S s of each recording")
    p.add_argument("--jitter-ms", type=float, default=1.0, help="timestamp jitter, sd in ms (default 1)")
    p.add_argument("--gyro-offset-ms", type=float, default=10.0, help="gyro timeline after acc's (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", type=Path, default=None, help="results JSON")


def _bridge_one(rec, *, station, link_batches, bridge_session, watch_id, seconds, jitter_s, offset_s, rng):
    from drivers import watch_bridge as wb
    from drivers.sim.phone_apps import PhyphoxServer
    from fusion.types import WatchProfile

    n = len(rec.activity) if seconds is None else min(len(rec.activity), int(seconds * rec.rate_hz))
    t = np.arange(n) / rec.rate_hz
    ta = t + rng.normal(0, jitter_s, n).clip(-0.004, 0.004)
    tg = t + offset_s + rng.normal(0, jitter_s, n).clip(-0.004, 0.004)
    acc, gyro = rec.acc_m_s2[:n].astype(np.float64), rec.gyro_rad_s[:n].astype(np.float64)
    system_t0 = 1765630000.0
    twin = PhyphoxServer((ta, acc), (tg, gyro), system_t0_s=system_t0, live=False)
    pub = wb.WatchPublisher(bridge_session, WatchProfile(watch_id, False), rate_hz=50.0).start()
    try:
        if not pub.wait_for_station(10.0):
            raise RuntimeError("the station did not subscribe to the bridged watch within 10 s")
        bridge = wb.Bridge(pub, wb.Resampler(50.0), what=watch_id)
        source = wb.PhyphoxSource(twin.url, timeout_s=30.0)
        for _ in range(3):  # the first poll takes the whole run; the next find nothing new
            bridge.feed(source.poll())
        bridge.flush()
        end = time.monotonic() + 60
        while time.monotonic() < end:
            got = link_batches(watch_id)
            if got and got[-1].seq == pub.seq - 1:
                break
            time.sleep(0.05)
        got = link_batches(watch_id)
    finally:
        pub.close()
        twin.close()
    if not got or got[-1].seq != pub.seq - 1 or [b.seq for b in got] != list(range(len(got))):
        raise RuntimeError(f"{watch_id}: {len(got)} of {pub.seq} batches reached the station")
    # Back from the phone's clock to experiment time, with the offset phyphox's /time states.
    start = twin.events[0]
    ts = np.concatenate([b.t_watch_s + np.arange(b.n) / b.rate_hz for b in got]) - (
        start["systemTime"] - start["experimentTime"])
    return t, acc, gyro, rec.activity[:n], ts, np.vstack([b.acc_m_s2 for b in got]), \
        np.vstack([b.gyro_rad_s for b in got])


def _windows(t, acc, gyro, ends, need):
    out_a, out_g, ok = [], [], []
    for e in ends:
        j = int(np.searchsorted(t, e + 1e-6, side="right"))
        ok.append(j >= need and t[j - 1] > e - 0.05 and t[j - need] > e - 6.05)
        s = max(0, j - need)
        a, g = acc[s:j], gyro[s:j]
        if len(a) < need:
            a = np.concatenate([np.repeat(a[:1], need - len(a), 0), a]) if len(a) else np.zeros((need, 3))
            g = np.concatenate([np.repeat(g[:1], need - len(g), 0), g]) if len(g) else np.zeros((need, 3))
        out_a.append(a)
        out_g.append(g)
    return np.array(out_a, np.float32), np.array(out_g, np.float32), np.array(ok)


def run(args: argparse.Namespace) -> int:
    import queue

    from drivers.zenoh_session import free_tcp_endpoint, make_config, open_session
    from drivers.zenoh_watch import WatchLink
    from fusion.types import POSTURES, ImuBatch
    from fusion.watch_posture import WatchPostureModel, windows_at_20hz
    from gcs.lab.hapt import HaptError, load_recordings

    try:
        recs = [r for r in load_recordings() if r.subject in set(args.subjects)]
    except HaptError as e:
        print(f"gcs eval watch-bridge: {e}", file=sys.stderr)
        return 2
    if not recs:
        print(f"gcs eval watch-bridge: no HAPT recording of subjects {args.subjects}", file=sys.stderr)
        return 2
    model = WatchPostureModel(threads=1)
    rng = np.random.default_rng(args.seed)
    endpoint = free_tcp_endpoint()
    station = open_session(make_config(listen=[endpoint]))
    events: queue.Queue = queue.Queue()
    link = WatchLink(station, fetch_profiles=False)
    link.add_listener(events.put)
    link.start()
    bridge_session = open_session(make_config(mode="client", connect=[endpoint]))
    seen: dict[str, list] = {}

    def link_batches(wid):
        while True:
            try:
                e = events.get_nowait()
            except queue.Empty:
                break
            if isinstance(e, ImuBatch):
                seen.setdefault(e.watch_id, []).append(e)
        return seen.get(wid, [])

    rows = []
    totals = {"windows": 0, "agree": 0, "labelled": 0, "right_direct": 0, "right_bridged": 0,
              "samples": 0, "expected": 0, "sq_acc": 0.0, "sq_gyro": 0.0}
    need = 300  # 6 s at 50 Hz
    try:
        for rec in recs:
            wid = f"hapt-s{rec.subject:02d}-e{rec.experiment}"
            t, acc, gyro, act, ts, bacc, bgyro = _bridge_one(
                rec, station=station, link_batches=link_batches, bridge_session=bridge_session, watch_id=wid,
                seconds=args.seconds, jitter_s=args.jitter_ms / 1000, offset_s=args.gyro_offset_ms / 1000, rng=rng)
            # What the phone measured at the bridged instants (gyro measured offset_s after acc).
            ref_acc = np.stack([np.interp(ts, t, acc[:, j]) for j in range(3)], 1)
            ref_gyro = np.stack([np.interp(ts - args.gyro_offset_ms / 1000, t, gyro[:, j]) for j in range(3)], 1)
            inside = (ts >= t[0]) & (ts <= t[-1])
            err_a = (bacc - ref_acc)[inside]
            err_g = (bgyro - ref_gyro)[inside]
            ends = np.arange(6.0, t[-1], 1.0)
            da, dg, _ = _windows(t, acc, gyro, ends, need)
            ba, bg, ok = _windows(ts, bacc, bgyro, ends, need)
            d_lab, _ = model.classify(*windows_at_20hz(da, dg, 50.0))
            b_lab, _ = model.classify(*windows_at_20hz(ba, bg, 50.0))
            post = np.full(len(act), -1)
            for a, p in STILL_AS_STAND.items():
                post[act == a] = POSTURES.index(p)
            truth = []
            for e in ends:
                j = int(np.searchsorted(t, e, side="right"))
                c = np.bincount(post[max(0, j - need):j][post[max(0, j - need):j] >= 0], minlength=len(POSTURES))
                truth.append(POSTURES[int(c.argmax())] if c.max() >= 0.9 * need else None)
            agree = sum(int(x == y) for x, y, k in zip(d_lab, b_lab, ok) if k)
            lab = [(x, y, tr) for x, y, tr, k in zip(d_lab, b_lab, truth, ok) if tr is not None and k]
            row = {"recording": wid, "seconds": round(float(t[-1]), 1), "samples": int(len(ts)),
                   "expected": int(round((t[-1] - t[0] - args.gyro_offset_ms / 1000) * 50)) + 1,
                   "rms_acc_m_s2": float(np.sqrt((err_a ** 2).mean())), "rms_gyro_rad_s": float(np.sqrt((err_g ** 2).mean())),
                   "windows": int(ok.sum()), "agree": agree, "labelled": len(lab),
                   "right_direct": sum(int(x == tr) for x, _, tr in lab),
                   "right_bridged": sum(int(y == tr) for _, y, tr in lab)}
            rows.append(row)
            for k in ("windows", "agree", "labelled", "right_direct", "right_bridged", "samples", "expected"):
                totals[k] += row[k]
            totals["sq_acc"] += float((err_a ** 2).sum())
            totals["sq_gyro"] += float((err_g ** 2).sum())
            totals.setdefault("n_err", 0)
            totals["n_err"] += err_a.size
            print(f"{wid:16s} {row['seconds']:6.1f} s  samples {row['samples']}/{row['expected']}  "
                  f"rms acc {row['rms_acc_m_s2']:.3f} m/s2 gyro {row['rms_gyro_rad_s']:.4f} rad/s  "
                  f"agree {agree}/{row['windows']}  acc direct {row['right_direct']}/{len(lab)} "
                  f"bridged {row['right_bridged']}/{len(lab)}", flush=True)
    finally:
        link.close()
        bridge_session.close()
        station.close()
    summary = {
        "data": f"UCI HAPT subjects {sorted(set(args.subjects))}, {len(rows)} recordings",
        "samples_received_pct": 100.0 * totals["samples"] / max(1, totals["expected"]),
        "rms_acc_m_s2": float(np.sqrt(totals["sq_acc"] / max(1, totals["n_err"]))),
        "rms_gyro_rad_s": float(np.sqrt(totals["sq_gyro"] / max(1, totals["n_err"]))),
        "posture_agreement_pct": 100.0 * totals["agree"] / max(1, totals["windows"]),
        "windows": totals["windows"],
        "accuracy_direct_pct": 100.0 * totals["right_direct"] / max(1, totals["labelled"]),
        "accuracy_bridged_pct": 100.0 * totals["right_bridged"] / max(1, totals["labelled"]),
        "labelled_windows": totals["labelled"],
        "jitter_ms": args.jitter_ms, "gyro_offset_ms": args.gyro_offset_ms, "seed": args.seed,
    }
    print(json.dumps(summary, indent=1))
    if args.output:
        args.output.write_text(json.dumps({"summary": summary, "recordings": rows}, indent=1))
    return 0
