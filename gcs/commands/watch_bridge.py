"""`gcs watch-bridge`: a phone or watch sensor app republished as an AeroTag watch over Zenoh.

One source per run: `--csv FILE|DIR` (a recording, replayed in real time from now), `--phyphox URL`
(phyphox's remote access, polled), or `--sensor-logger-port PORT` (serves the endpoint Sensor Logger's
HTTP Push posts to). The watch's profile comes from `--profile FILE` (JSON or TOML) and/or the flags.
It connects to the station (or a router) as a Zenoh client: `--connect tcp/127.0.0.1:7447`.
Step by step: docs/protocol.md, "Real sensors: a phone as a watch".
"""
from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--csv", metavar="FILE|DIR",
                     help="a recorded CSV (t_s, ax, ay, az, gx, gy, gz [, mx, my, mz], or phyphox's export), "
                          "or a Sensor Logger export folder")
    src.add_argument("--phyphox", metavar="URL", help="phyphox remote access, e.g. http://192.168.0.42:8080")
    src.add_argument("--sensor-logger-port", type=int, metavar="PORT",
                     help="serve Sensor Logger's HTTP Push on this port (0: any free port)")
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                   help="Zenoh endpoint of the station or router (default tcp/127.0.0.1:7447)")
    p.add_argument("--profile", metavar="FILE", help="profile JSON/TOML: watch_id, consent, name, age, role")
    p.add_argument("--watch-id", help="watch id, 1-32 of A-Z a-z 0-9 _ . -")
    p.add_argument("--name")
    p.add_argument("--age", type=int)
    p.add_argument("--role")
    consent = p.add_mutually_exclusive_group()
    consent.add_argument("--consent", dest="consent", action="store_true", default=None,
                         help="the wearer consents to sharing name, age and role")
    consent.add_argument("--no-consent", dest="consent", action="store_false")
    p.add_argument("--rate", type=float, default=50.0, help="output sample rate, Hz (default 50)")
    p.add_argument("--batch", type=int, default=5, help="samples per batch (default 5: 10 batches/s at 50 Hz)")
    p.add_argument("--max-gap", type=float, default=0.25,
                   help="seconds without a reading after which the stream breaks instead of interpolating")
    p.add_argument("--mag", action="store_true", help="send the magnetometer too (the source must have it)")
    p.add_argument("--acc-unit", default="m/s2", choices=("m/s2", "g"), help="--csv with our columns: acc unit")
    p.add_argument("--gyro-unit", default="rad/s", choices=("rad/s", "deg/s"),
                   help="--csv with our columns: gyro unit")
    p.add_argument("--time-unit", default="s", choices=("s", "ms", "us", "ns"), help="--csv with our columns")
    p.add_argument("--speed", type=float, default=1.0, help="--csv replay speed (0: as fast as possible)")
    p.add_argument("--phyphox-acc", default="accX,accY,accZ,acc_time", metavar="X,Y,Z,T",
                   help="phyphox buffers of the acceleration including g")
    p.add_argument("--phyphox-gyro", default="gyrX,gyrY,gyrZ,gyr_time", metavar="X,Y,Z,T",
                   help="phyphox buffers of the gyroscope")
    p.add_argument("--phyphox-start", action="store_true", help="send /control?cmd=start first")
    p.add_argument("--poll", type=float, default=0.1, help="phyphox poll interval, s (default 0.1)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address the Sensor Logger endpoint binds (default 127.0.0.1; a phone on the LAN "
                        "needs this host's LAN address)")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: until stopped)")
    p.add_argument("--wait-station", type=float, default=10.0,
                   help="--csv: seconds to wait for a station to subscribe before replaying (default 10)")


def run(args: argparse.Namespace) -> int:
    import threading

    from drivers import watch_bridge as wb
    from drivers.zenoh_session import ZenohConfigError, config_from_settings, endpoint_from_cli, open_session

    try:
        profile = wb.load_profile(args.profile, watch_id=args.watch_id, name=args.name, consent=args.consent,
                                  age=args.age, role=args.role)
        if not 1 <= args.batch <= 1000:
            raise wb.BridgeError("--batch must be 1..1000")
        readings = None
        if args.csv:
            readings = wb.read_csv(args.csv, units=wb.CsvUnits(args.time_unit, args.acc_unit, args.gyro_unit))
            wb.check_gravity(next((r.values for r in readings if r.channel == "acc"), [[0, 0, 0]] * 10), args.csv)
        resampler = wb.Resampler(args.rate, use_mag=args.mag, max_gap_s=args.max_gap)
        settings = {**args.cfg["zenoh"], "mode": "client"}
        session = open_session(config_from_settings(settings, listen=[], connect=endpoint_from_cli(args.connect)))
    except (wb.BridgeError, ZenohConfigError) as e:
        print(f"gcs watch-bridge: {e}", file=sys.stderr)
        return 2
    publisher = wb.WatchPublisher(session, profile, rate_hz=args.rate, batch_n=args.batch).start()
    bridge = wb.Bridge(publisher, resampler, what=args.csv or args.phyphox or "sensor logger push")
    stop = threading.Event()
    code = 0
    try:
        if readings is not None:
            print(f"READY {profile.watch_id} csv", file=sys.stderr, flush=True)
            if not publisher.wait_for_station(args.wait_station):
                print(f"gcs watch-bridge: no station subscribed within {args.wait_station:g} s; replaying anyway",
                      file=sys.stderr)
            if args.duration is not None:
                threading.Timer(args.duration, stop.set).start()
            n = wb.replay(bridge, readings, speed=args.speed, stop=stop)
        elif args.phyphox:
            source = wb.PhyphoxSource(args.phyphox, buffers=wb.PhyphoxBuffers(
                wb.PhyphoxBuffers.parse(args.phyphox_acc, "--phyphox-acc"),
                wb.PhyphoxBuffers.parse(args.phyphox_gyro, "--phyphox-gyro")))
            print(f"READY {profile.watch_id} phyphox {source.base}", file=sys.stderr, flush=True)
            n = wb.run_phyphox(bridge, source, interval_s=args.poll, start=args.phyphox_start,
                               duration_s=args.duration, stop=stop)
        else:
            receiver = wb.SensorLoggerReceiver(bridge, host=args.host, port=args.sensor_logger_port).start()
            print(f"READY {profile.watch_id} sensor-logger {receiver.url}", file=sys.stderr, flush=True)
            try:
                stop.wait(args.duration)
            finally:
                receiver.close()
            n = publisher.seq
            if bridge.error is not None:
                raise bridge.error
        print(f"watch {profile.watch_id}: {n} batches, {publisher.samples_sent} samples", file=sys.stderr)
    except wb.BridgeError as e:
        print(f"gcs watch-bridge: {e}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        publisher.close()
        session.close()
    return code
