"""Zenoh watch ingest: N simulated watches at 50 Hz in one process, the station's ingest in another.

The station's side is what the watches stage runs: the WatchLink (`merge=True`, channel receive)
handing its events to an event loop through the stage's Handoff, which publishes them on a Bus
whose "imu" subscriber drains every 0.5 s as the posture stage does (`--link-only`: the link and a
listener, nothing after it). Reports, per N: batches/s and samples/s delivered, p50/p99 latency
(last sample's watch time to the batch reaching the bus on the loop, or the link's listener with
`--link-only`; both on this host's clock), the station process's CPU (every thread of it: Zenoh's,
the link's decoder, the loop; the watches run in a child process, not counted), the watches' CPU,
and loss (sent minus what the consumer got, after a drain). Goal (issue 3): 1000 watches at 50 Hz
with zero loss on under one core; issue 18: in <= 0.5 core with p99 <= 500 ms.

Watches batch their samples as a Wear OS app does (`--batch-hz`, default 10: 5 samples a batch);
`--batch-hz 50` is the worst case of one sample per message.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import threading
import time
import zlib

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--watches", type=int, nargs="+", default=[100, 300, 1000], help="N values (default 100 300 1000)")
    p.add_argument("--rate", type=float, default=50.0, help="samples/s per watch (default 50)")
    p.add_argument("--batch-hz", type=float, nargs="+", default=[10.0], help="batches/s per watch (default 10)")
    p.add_argument("--duration", type=float, default=5.0, help="seconds of load per run (default 5)")
    p.add_argument("--json", metavar="FILE", help="also write the results here")
    p.add_argument("--no-merge", action="store_true",
                   help="deliver one ImuBatch per wire batch (the library default) instead of merging "
                        "a watch's batches of a decode window (the station's way)")
    p.add_argument("--receive", choices=("channel", "callback"), default="channel",
                   help="how the link takes samples from Zenoh (default channel, the station's)")
    p.add_argument("--link-only", action="store_true",
                   help="measure the WatchLink alone, without the stage's hand-off and the bus")


# ---------------------------------------------------------------- the watches' process

def _publisher(endpoint: str, n_watches: int, rate_hz: float, batch_hz: float, duration_s: float) -> None:
    import zenoh

    from drivers import watch_protocol as wp
    from drivers.zenoh_session import make_config, open_session
    from fusion.types import ImuBatch

    session = open_session(make_config(connect=[endpoint], listen=["tcp/127.0.0.1:0"]))
    k = max(1, int(round(rate_hz / batch_hz)))
    rng = np.random.default_rng(0)
    acc = (rng.normal(0, 0.3, (k, 3)) + [0, 0, 9.81]).astype(np.float32)
    gyro = rng.normal(0, 0.05, (k, 3)).astype(np.float32)
    mag = rng.normal(20, 2, (k, 3)).astype(np.float32)
    watches = []
    for i in range(n_watches):
        wid = f"b{i:04d}"
        template = bytearray(wp.encode_imu(ImuBatch(wid, 0, 0.0, rate_hz, acc, gyro, mag, battery_pct=90.0)))
        pub = session.declare_publisher(wp.IMU_KEY.format(watch_id=wid), congestion_control=zenoh.CongestionControl.BLOCK)
        watches.append((pub, template))
    tokens = [session.liveliness().declare_token(wp.ALIVE_KEY.format(watch_id=f"b{i:04d}")) for i in range(n_watches)]
    print("READY", flush=True)
    sys.stdin.readline()  # the station says go once it sees every watch
    cpu0, t0 = time.process_time(), time.monotonic()
    sent, tick = 0, 0
    while time.monotonic() - t0 < duration_s:
        for pub, buf in watches:
            t_first = time.time() - (k - 1) / rate_hz  # the batch's last sample is "now"
            struct.pack_into("<Id", buf, 8, tick, t_first)
            struct.pack_into("<I", buf, len(buf) - 4, zlib.crc32(memoryview(buf)[:-4]))
            pub.put(bytes(buf))
            sent += 1
        tick += 1
        delay = t0 + tick / batch_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    wall = time.monotonic() - t0
    print(json.dumps({"sent": sent, "wall_s": wall, "cpu_s": time.process_time() - cpu0,
                      "ticks": tick}), flush=True)
    sys.stdin.readline()
    del tokens
    session.close()


# ---------------------------------------------------------------- the station's side

class _StationSide:
    """The watches stage's path after the link: Handoff -> event loop -> Bus "imu" -> a consumer
    draining every CONSUMER_PERIOD_S (the posture stage's period), counting the samples it gets."""

    def __init__(self, on_batch) -> None:
        import asyncio

        from gcs.bus import Bus
        from gcs.stages._handoff import Handoff

        self.loop = asyncio.new_event_loop()
        self.bus = Bus()
        self.samples = 0
        self._stop = False

        def deliver(item) -> None:
            if hasattr(item, "acc_m_s2"):
                on_batch(item)
                self.bus.publish("imu", item)

        self.handoff = Handoff(self.loop, deliver)
        self._thread = threading.Thread(target=self._run, name="bench-loop", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import asyncio

        async def consume() -> None:
            sub = self.bus.subscribe("imu")
            while not self._stop:
                await asyncio.sleep(CONSUMER_PERIOD_S)
                self.samples += sum(b.n for b in sub.drain())

        self.loop.run_until_complete(consume())

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=5)


CONSUMER_PERIOD_S = 0.5
STUCK_S = 10.0  # the drain ends when nothing more is delivered for this long


def _one_run(n: int, rate_hz: float, batch_hz: float, duration_s: float, merge: bool = True,
             receive: str = "channel", link_only: bool = False) -> dict:
    from drivers.zenoh_session import free_tcp_endpoint, make_config, open_session
    from drivers.zenoh_watch import WatchLink

    endpoint = free_tcp_endpoint()
    session = open_session(make_config(listen=[endpoint]))
    link = WatchLink(session, fetch_profiles=False, merge=merge, receive=receive)  # as the station runs it
    lat: list[float] = []
    measuring = threading.Event()
    k = max(1, int(round(rate_hz / batch_hz)))

    def on_batch(item) -> None:
        # a merged batch's first wire batch waited longest: its last sample is at t_watch + (k-1)/rate
        if measuring.is_set():
            lat.append(time.time() - (item.t_watch_s + (k - 1) / item.rate_hz))

    station = None if link_only else _StationSide(on_batch)
    if station is None:
        link.add_listener(lambda item: hasattr(item, "acc_m_s2") and on_batch(item))
    else:
        link.add_many_listener(station.handoff.put_many)  # as the watches stage does
    link.start()
    proc = subprocess.Popen([sys.executable, "-m", "gcs.lab.benchmarks.zenoh_ingest", "--role-publisher", endpoint,
                             str(n), str(rate_hz), str(batch_hz), str(duration_s)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    try:
        assert proc.stdout.readline().strip() == "READY"
        end = time.monotonic() + 30
        while (link.stats["online"] < n or link.stats["subscribed"] < n) and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.0)  # let the subscriptions reach the watches' side
        online = link.stats["online"]

        def delivered_now() -> int:  # wire batches: what the consumer got, in samples / k
            return link.counts["delivered"] if station is None else station.samples // k

        delivered0 = delivered_now()
        measuring.set()
        cpu0, t0 = time.process_time(), time.monotonic()
        proc.stdin.write("go\n")
        proc.stdin.flush()
        pub = json.loads(proc.stdout.readline())
        t_sent = time.monotonic()
        last, stuck_since = -1, time.monotonic()
        while time.monotonic() - stuck_since < STUCK_S:  # drain the backlog until nothing more comes
            delivered = delivered_now() - delivered0
            if delivered >= pub["sent"]:
                break
            if delivered != last:
                last, stuck_since = delivered, time.monotonic()
            time.sleep(0.05)
        link.poll(time.monotonic() + 10)
        drain_s = time.monotonic() - t_sent
        wall = time.monotonic() - t0
        cpu = time.process_time() - cpu0
        delivered = delivered_now() - delivered0
        proc.stdin.write("done\n")
        proc.stdin.flush()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        link.close()
        if station is not None:
            station.close()
        session.close()
    lat_ms = np.array(lat) * 1000 if lat else np.array([np.nan])
    return {
        "watches": n, "merge": merge, "receive": receive, "path": "link" if link_only else "station",
        "online": online, "rate_hz": rate_hz, "batch_hz": batch_hz, "samples_per_batch": k,
        "sent": pub["sent"], "delivered": delivered, "lost": pub["sent"] - delivered,
        "send_rate_msgs_s": round(pub["sent"] / pub["wall_s"]), "target_msgs_s": round(n * batch_hz),
        "msgs_s": round(delivered / pub["wall_s"]), "samples_s": round(delivered * k / pub["wall_s"]),
        "latency_p50_ms": round(float(np.percentile(lat_ms, 50)), 2),
        "latency_p99_ms": round(float(np.percentile(lat_ms, 99)), 2),
        "station_cpu_core": round(cpu / wall, 3), "station_cpu_us_per_msg": round(cpu / max(delivered, 1) * 1e6, 1),
        "drain_s": round(drain_s, 2), "watches_cpu_core": round(pub["cpu_s"] / pub["wall_s"], 3),
        "errors": link.stats["errors"],
    }


def run(args: argparse.Namespace) -> int:
    results = []
    print(f"{'watches':>7} {'batch/s':>7} {'target/s':>8} {'sent/s':>7} {'got/s':>7} {'samples/s':>9} "
          f"{'p50 ms':>7} {'p99 ms':>7} {'station':>8} {'us/msg':>7} {'watches':>8} {'drain s':>7} {'lost':>5}")
    for batch_hz in args.batch_hz:
        for n in args.watches:
            r = _one_run(n, args.rate, batch_hz, args.duration, merge=not args.no_merge, receive=args.receive,
                         link_only=args.link_only)
            results.append(r)
            print(f"{r['watches']:>7} {batch_hz:>7.0f} {r['target_msgs_s']:>8} {r['send_rate_msgs_s']:>7} "
                  f"{r['msgs_s']:>7} {r['samples_s']:>9} {r['latency_p50_ms']:>7} {r['latency_p99_ms']:>7} "
                  f"{r['station_cpu_core']:>8.0%} {r['station_cpu_us_per_msg']:>7} {r['watches_cpu_core']:>8.0%} "
                  f"{r['drain_s']:>7} {r['lost']:>5}", flush=True)
    print("station/watches: CPU as a share of one core over the run; us/msg: station CPU per delivered batch\n"
          "(what one core can take: 1e6 / us/msg batches/s); latency: last sample's time to decoded batch;\n"
          "drain s: time after the last send until every batch was delivered; lost: never delivered")
    print(f"cores on this machine: {os.cpu_count()}; load average {os.getloadavg()[0]:.1f} (shared machine)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 7 and sys.argv[1] == "--role-publisher":
        _publisher(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]), float(sys.argv[6]))
    else:
        print("run it as: gcs bench zenoh-ingest", file=sys.stderr)
        sys.exit(2)
