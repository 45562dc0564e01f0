"""`gcs watch-bridge`: phone sensor apps as watches, over real HTTP twins and real Zenoh on loopback.

Each source's twin speaks the app's own API (a phyphox-like remote-access server, a Sensor Logger-like
client POSTing pushes); a station WatchLink on a fresh tcp/127.0.0.1 port checks what arrives.
"""
import json
import logging
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from drivers import watch_bridge as wb
from drivers.sim.phone_apps import PhyphoxServer, push, sensor_logger_messages
from drivers.zenoh_session import free_tcp_endpoint, make_config, open_session
from drivers.zenoh_watch import WatchLink
from fusion.types import ImuBatch, WatchProfile
from conftest import wait_until

ROOT = Path(__file__).resolve().parents[1]
G = 9.80665


def acc_true(t):
    """A wrist swinging at 0.9 Hz with gravity on z, m/s^2."""
    return np.stack([2.0 * np.sin(2 * np.pi * 0.9 * t), 0.5 * np.cos(2 * np.pi * 0.9 * t), G + 0.3 * np.sin(t)], 1)


def gyro_true(t):
    return np.stack([0.2 * np.cos(t), 1.1 * np.sin(2 * np.pi * 0.9 * t), -0.1 + 0.0 * t], 1)


class Station:
    def __init__(self):
        self.endpoint = free_tcp_endpoint()
        self.session = open_session(make_config(listen=[self.endpoint]))
        self.events = queue.Queue()
        self.link = WatchLink(self.session)
        self.link.add_listener(self.events.put)
        self.link.start()
        self.seen = []

    def batches(self, watch_id):
        while True:
            try:
                self.seen.append(self.events.get_nowait())
            except queue.Empty:
                break
        return [e for e in self.seen if isinstance(e, ImuBatch) and e.watch_id == watch_id]

    def close(self):
        self.link.close()
        self.session.close()


@pytest.fixture
def station():
    s = Station()
    yield s
    s.close()


@pytest.fixture
def bridge_for(station):
    made = []

    def make(watch_id, *, consent=True, name="Ana", rate_hz=50.0, use_mag=False):
        sess = open_session(make_config(mode="client", connect=[station.endpoint]))
        pub = wb.WatchPublisher(sess, WatchProfile(watch_id, consent, name if consent else None),
                                rate_hz=rate_hz).start()
        made.append((pub, sess))
        wait_until(lambda: watch_id in station.link.statuses)
        return wb.Bridge(pub, wb.Resampler(rate_hz, use_mag=use_mag), what=watch_id)

    yield make
    for pub, sess in made:
        pub.close()
        sess.close()


def samples_of(batches):
    """(t (n,), acc (n,3), gyro (n,3)) of the batches in order, each sample at its batch's t + k/rate."""
    t = np.concatenate([b.t_watch_s + np.arange(b.n) / b.rate_hz for b in batches])
    return t, np.vstack([b.acc_m_s2 for b in batches]), np.vstack([b.gyro_rad_s for b in batches])


# ---------------------------------------------------------------- recorded CSV


def write_csv(path, t, acc, gyro, header="t_s,ax,ay,az,gx,gy,gz", extra_lines=()):
    lines = [header] + [",".join(f"{v:.6f}" for v in (tt, *a, *g)) for tt, a, g in zip(t, acc, gyro)]
    lines[5:5] = list(extra_lines)
    path.write_text("\n".join(lines) + "\n")


def test_a_csv_in_g_and_deg_per_s_arrives_in_si_units_at_a_steady_rate_with_its_gap_kept(tmp_path, station,
                                                                                       bridge_for, caplog):
    rng = np.random.default_rng(1)
    # About 100 Hz with jitter, and the phone silent from 2.0 s to 3.0 s.
    t = np.cumsum(rng.uniform(0.006, 0.014, 600))
    t = t[(t < 2.0) | (t > 3.0)]
    path = tmp_path / "rec.csv"
    write_csv(path, t, acc_true(t) / G, np.degrees(gyro_true(t)),
              extra_lines=["1.0,not-a-number,0,1,0,0,0", "1.0,2,3"])
    with caplog.at_level(logging.WARNING, logger="aerotag.watch_bridge"):
        readings = wb.read_csv(path, units=wb.CsvUnits("s", "g", "deg/s"))
    assert "bad_value" in caplog.text and "malformed" in caplog.text  # one line each, no crash
    bridge = bridge_for("phone1")
    t0 = 1765630000.0
    sent = wb.replay(bridge, readings, speed=0, t0_unix=t0)
    batches = wait_until(lambda: (b := station.batches("phone1")) and len(b) >= sent and b)
    assert len(batches) == sent
    assert [b.seq for b in batches] == list(range(sent))
    assert all(b.rate_hz == 50.0 and b.mag_ut is None for b in batches)
    ts, acc, gyro = samples_of(batches)
    rec = ts - (t0 - t[0])  # back onto the recording's clock
    assert np.allclose(np.diff(rec)[np.diff(rec) < 0.5], 0.02, atol=1e-4)  # steady 50 Hz inside each run
    assert not ((rec > 2.0 + 0.02) & (rec < 3.0 - 0.02)).any()  # nothing invented in the gap
    assert rec.min() >= t[0] - 1e-6 and rec.max() <= t[-1] + 1e-6
    assert np.abs(acc - acc_true(rec)).max() < 0.05  # g -> m/s^2, interpolated
    assert np.abs(gyro - gyro_true(rec)).max() < 0.01  # deg/s -> rad/s
    assert len(rec) > 0.9 * 50 * (t[-1] - t[0] - 1.0)
    assert station.link.stats["errors"] == {}
    assert wait_until(lambda: station.link.profiles.get("phone1")) == WatchProfile("phone1", True, "Ana")


def test_a_csv_whose_unit_is_wrong_or_column_missing_is_refused_with_a_clear_message(tmp_path, station,
                                                                                 bridge_for):
    t = np.arange(0, 2, 0.01)
    path = tmp_path / "in_g.csv"
    write_csv(path, t, acc_true(t) / G, gyro_true(t))
    readings = wb.read_csv(path)  # says m/s^2 (the default) but holds g
    bridge = bridge_for("phone2")
    with pytest.raises(wb.BridgeError, match="looks like g"):
        wb.replay(bridge, readings, speed=0)
    with pytest.raises(wb.BridgeError, match="looks like g"):
        bridge.feed(readings)  # and it stays refused
    nograv = tmp_path / "linear.csv"
    write_csv(nograv, t, acc_true(t) - [0, 0, G], gyro_true(t))
    with pytest.raises(wb.BridgeError, match="without gravity"):
        wb.replay(bridge_for("phone3"), wb.read_csv(nograv), speed=0)
    time.sleep(0.3)
    assert station.batches("phone2") == station.batches("phone3") == []  # nothing sent wrong
    bad = tmp_path / "bad.csv"
    bad.write_text("time,ax,ay,az\n0,0,0,9.8\n")
    with pytest.raises(wb.BridgeError, match="gyro"):
        wb.read_csv(bad)


def test_phyphox_and_sensor_logger_csv_exports_are_read_with_their_units(tmp_path):
    t = np.arange(0, 1, 0.01)
    phy = tmp_path / "Raw Data.csv"
    rows = ['"Time (s)","Acceleration x (m/s^2)","Acceleration y (m/s^2)","Acceleration z (m/s^2)",'
            '"Gyroscope x (rad/s)","Gyroscope y (rad/s)","Gyroscope z (rad/s)"']
    rows += [",".join(f"{v:.6f}" for v in (tt, *a, *g)) for tt, a, g in zip(t, acc_true(t), gyro_true(t))]
    phy.write_text("\n".join(rows) + "\n")
    got = {r.channel: r for r in wb.read_csv(phy)}
    assert np.allclose(got["acc"].values, acc_true(t), atol=1e-5)
    assert np.allclose(got["gyro"].values, gyro_true(t), atol=1e-5)
    sl = tmp_path / "export"
    sl.mkdir()
    ns = (1765630000 + t) * 1e9
    for name, v in (("TotalAcceleration.csv", acc_true(t)), ("Gyroscope.csv", gyro_true(t))):
        (sl / name).write_text("time,seconds_elapsed,z,y,x\n" + "".join(
            f"{int(n)},{tt},{z},{y},{x}\n" for n, tt, (x, y, z) in zip(ns, t, v)))
    got = {r.channel: r for r in wb.read_csv(sl)}
    assert np.allclose(got["acc"].t_s, 1765630000 + t, atol=1e-6)
    assert np.allclose(got["gyro"].values, gyro_true(t), atol=1e-6)
    (sl / "TotalAcceleration.csv").unlink()
    with pytest.raises(wb.BridgeError, match="TotalAcceleration"):
        wb.read_csv(sl)


# ---------------------------------------------------------------- phyphox remote access


SYSTEM_T0 = 1765630000.0


def phone_series(seconds, acc_gap=(1.0, 1.8)):
    """acc at 100 Hz (silent inside acc_gap) and gyro at 80 Hz, on experiment time."""
    ta = np.arange(0, seconds, 0.01)
    ta = ta[(ta < acc_gap[0]) | (ta > acc_gap[1])]
    tg = np.arange(0, seconds, 1 / 80)
    return (ta, acc_true(ta)), (tg, gyro_true(tg))


def test_phyphox_remote_access_is_polled_into_steady_batches_on_the_phone_clock(station, bridge_for, caplog):
    twin = PhyphoxServer(*phone_series(60.0), system_t0_s=SYSTEM_T0)
    twin.faults = [b"{not json", json.dumps({"status": {}}).encode(),
                   json.dumps({"buffer": {"accX": {"buffer": [1]}}, "status": {}}).encode()]
    try:
        src = wb.PhyphoxSource(twin.url)
        bridge = bridge_for("phy1")
        with caplog.at_level(logging.WARNING, logger="aerotag.watch_bridge"):
            wb.run_phyphox(bridge, src, interval_s=0.05, start=True, duration_s=2.6)
        bridge.flush()
    finally:
        twin.close()
    assert "/control" in twin.requests and "/time" in twin.requests
    for kind in ("malformed", "missing_buffer"):
        assert kind in caplog.text  # each fault: one clear line, the bridge went on
    batches = wait_until(lambda: (b := station.batches("phy1")) and b[-1].seq == bridge.publisher.seq - 1 and b)
    assert [b.seq for b in batches] == list(range(len(batches)))
    ts, acc, gyro = samples_of(batches)
    start = twin.events[0]
    assert start["event"] == "START" and start["systemTime"] >= SYSTEM_T0
    exp = ts - start["systemTime"]  # the phone clock, back to experiment time
    assert exp.min() >= 0 and exp.max() < 3.0
    assert not ((exp > 1.0 + 0.02) & (exp < 1.8 - 0.02)).any()  # the acc gap is not filled in
    assert (exp < 1.0).sum() > 40 and (exp > 1.8).sum() > 20
    assert np.abs(acc - acc_true(exp)).max() < 0.05
    assert np.abs(gyro - gyro_true(exp)).max() < 0.01
    assert station.link.stats["errors"] == {}


def test_a_paused_phyphox_run_resumes_on_the_phone_clock_with_the_pause_left_out(station, bridge_for):
    twin = PhyphoxServer(*phone_series(60.0, acc_gap=(99, 99)), system_t0_s=SYSTEM_T0)
    bridge = bridge_for("phy3")
    src = wb.PhyphoxSource(twin.url)
    stop = threading.Event()
    runner = threading.Thread(target=wb.run_phyphox, args=(bridge, src),
                              kwargs={"interval_s": 0.05, "start": True, "stop": stop})
    runner.start()
    try:
        assert wait_until(lambda: twin.experiment_time() > 1.2)
        twin.control("stop")  # the user taps pause ...
        time.sleep(1.0)
        twin.control("start")  # ... and play again: experiment time goes on from where it stopped
        assert wait_until(lambda: twin.experiment_time() > 2.6)
    finally:
        stop.set()
        runner.join(10)
        twin.close()
    bridge.flush()
    batches = wait_until(lambda: (b := station.batches("phy3")) and b[-1].seq == bridge.publisher.seq - 1 and b)
    ts, acc, gyro = samples_of(batches)
    starts = [e for e in twin.events if e["event"] == "START"]
    pause = next(e for e in twin.events if e["event"] == "PAUSE")
    assert len(starts) == 2
    # Each sample's phone time, back to experiment time with the offset of the run it belongs to.
    second = ts >= starts[1]["systemTime"]
    exp = np.where(second, ts - (starts[1]["systemTime"] - starts[1]["experimentTime"]),
                   ts - (starts[0]["systemTime"] - starts[0]["experimentTime"]))
    assert not ((ts > pause["systemTime"] + 0.05) & (ts < starts[1]["systemTime"] - 0.05)).any()
    assert second.sum() > 40 and (~second).sum() > 40
    assert np.abs(acc - acc_true(exp)).max() < 0.05  # right values at the right phone times, both runs
    assert np.abs(gyro - gyro_true(exp)).max() < 0.01


def test_an_unreachable_phyphox_is_reported_and_nothing_is_sent(station, bridge_for, caplog):
    bridge = bridge_for("phy2")
    src = wb.PhyphoxSource(free_tcp_endpoint().replace("tcp/", "http://"), timeout_s=0.5)
    with caplog.at_level(logging.WARNING, logger="aerotag.watch_bridge"):
        assert wb.run_phyphox(bridge, src, interval_s=0.05, duration_s=0.3) == 0
    assert "unreachable" in caplog.text
    assert station.batches("phy2") == []
    with pytest.raises(wb.BridgeError):
        wb.PhyphoxSource("ftp://x")


# ---------------------------------------------------------------- Sensor Logger HTTP push


def post(url, body):
    return push(url, body if isinstance(body, bytes) else json.dumps(body).encode())


def sensor_logger_pushes(t0_unix, seconds):
    """Sensor Logger's pushes every 0.2 s: acc 100 Hz, gyro 90 Hz, a location entry in each."""
    ta, tg = np.arange(0, seconds, 0.01), np.arange(0, seconds, 1 / 90)
    return sensor_logger_messages((ta, acc_true(ta)), (tg, gyro_true(tg)), t0_unix_s=t0_unix)


def test_sensor_logger_pushes_become_batches_and_bad_pushes_are_refused(station, bridge_for, caplog):
    bridge = bridge_for("sl1")
    rx = wb.SensorLoggerReceiver(bridge).start()
    try:
        assert rx.url.startswith("http://127.0.0.1:")
        t0 = 1765630000.0
        msgs = sensor_logger_pushes(t0, 2.0)
        with caplog.at_level(logging.WARNING, logger="aerotag.watch_bridge"):
            assert post(rx.url, b"{oops") == 400
            assert post(rx.url, json.dumps({"messageId": 0}).encode()) == 400
            broken = json.loads(json.dumps(msgs[0]))
            del broken["payload"][3]["values"]
            broken["payload"][4]["values"]["x"] = None
            assert post(rx.url, json.dumps(broken).encode()) == 200  # the good entries of it count
            for m in msgs[1:]:
                assert post(rx.url, json.dumps(m).encode()) == 200
        assert "missing_field" in caplog.text and "not JSON" in caplog.text
        bridge.flush()
        batches = wait_until(lambda: (b := station.batches("sl1")) and b[-1].seq == bridge.publisher.seq - 1 and b)
    finally:
        rx.close()
    ts, acc, gyro = samples_of(batches)
    rel = ts - t0  # Sensor Logger's Unix ns, kept as the watch clock
    assert np.allclose(np.diff(rel), 0.02, atol=1e-4)
    assert rel.min() >= 0 and rel.max() < 2.0
    assert len(rel) > 0.9 * 50 * 1.9
    assert np.abs(acc - acc_true(rel)).max() < 0.05
    assert np.abs(gyro - gyro_true(rel)).max() < 0.01
    assert rx.pushes == {"refused": 2, "accepted": len(msgs)}
    assert station.link.stats["errors"] == {}


def test_pushes_without_gravity_or_in_g_are_refused_and_nothing_is_sent(station, bridge_for, caplog):
    bridge = bridge_for("sl2")
    rx = wb.SensorLoggerReceiver(bridge).start()
    try:
        msg = sensor_logger_pushes(1765620000.0, 0.4)[0]
        for item in msg["payload"]:
            if item["name"] == "totalacceleration":
                item["name"] = "accelerometer"  # Android's acceleration without gravity, and no Gravity entry
                item["values"]["z"] -= G
        with caplog.at_level(logging.WARNING, logger="aerotag.watch_bridge"):
            assert post(rx.url, json.dumps(msg).encode()) == 200
        assert "no_gravity" in caplog.text
        codes = []
        for m in sensor_logger_pushes(1765630000.0, 2.4):
            for item in m["payload"]:
                if item["name"] == "totalacceleration":
                    item["values"] = {k: v / G for k, v in item["values"].items()}  # g, sent as m/s^2
            codes.append(post(rx.url, json.dumps(m).encode()))
    finally:
        rx.close()
    first = codes.index(422)  # once the unit check has seen enough, the stream is refused, and stays so
    assert set(codes[first:]) == {422} and set(codes[:first]) <= {200}
    assert "looks like g" in str(bridge.error)
    time.sleep(0.3)
    assert station.batches("sl2") == []


def test_a_gap_found_before_the_samples_after_it_come_still_starts_a_new_run():
    """The first readings after a pause may be too few to resample (one each); the run they begin
    comes out on a later call, and must still say it begins a run, or the bridge glues it onto the
    samples before the pause and its times fall inside the pause (CI saw this once with phyphox)."""
    r = wb.Resampler(50.0)
    t = np.arange(0.0, 1.0, 0.01)
    r.add(wb.Readings("acc", t, acc_true(t)))
    r.add(wb.Readings("gyro", t, gyro_true(t)))
    first = r.take()
    assert first and first[0][2] is True and all(not new for _, _, new in first[1:])
    r.add(wb.Readings("acc", np.array([2.0]), acc_true(np.array([2.0]))))
    r.add(wb.Readings("gyro", np.array([2.005]), gyro_true(np.array([2.005]))))
    during = r.take()
    assert all(t0 + len(s) / 50.0 <= 1.0 + 1e-9 for t0, s, _ in during)  # nothing invented in the gap
    t = np.arange(2.01, 3.0, 0.01)
    r.add(wb.Readings("acc", t, acc_true(t)))
    r.add(wb.Readings("gyro", t, gyro_true(t)))
    after = r.take()
    assert after and after[0][0] >= 2.0 and after[0][2] is True
    assert r.runs == 2


def test_a_stream_without_a_gyroscope_sends_nothing_says_why_and_stays_bounded(caplog):
    r = wb.Resampler(50.0)
    with caplog.at_level(logging.WARNING, logger="aerotag.watch_bridge"):
        for k in range(40):
            t = np.arange(k, k + 1, 0.01)
            r.add(wb.Readings("acc", t, acc_true(t)))
            assert r.take() == []
    assert "no gyro" in caplog.text
    assert len(r._t["acc"]) <= 100 * wb.UNMATCHED_S + 2  # 10 s of readings, not 40


# ---------------------------------------------------------------- profile and the command line


def test_profile_from_a_file_with_flags_overriding_and_consent_never_assumed(tmp_path):
    f = tmp_path / "me.toml"
    f.write_text('watch_id = "ana-phone"\nname = "Ana"\nage = 34\n')
    assert wb.load_profile(f, watch_id=None, name=None, consent=None).consent is False
    p = wb.load_profile(f, watch_id=None, name="Ana B", consent=True)
    assert p == WatchProfile("ana-phone", True, "Ana B", 34)
    j = tmp_path / "me.json"
    j.write_text('{"watch_id": "x", "consent": "yes"}')
    with pytest.raises(wb.BridgeError, match="consent"):
        wb.load_profile(j, watch_id=None, name=None, consent=None)
    with pytest.raises(wb.BridgeError, match="watch id"):
        wb.load_profile(None, watch_id="bad id!", name=None, consent=True)


def test_the_command_replays_a_csv_to_a_station(tmp_path, station):
    t = np.arange(0, 1.5, 0.01)
    path = tmp_path / "rec.csv"
    write_csv(path, t, acc_true(t), gyro_true(t))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "watch-bridge", "--csv", str(path), "--connect",
                        station.endpoint, "--watch-id", "cli1", "--consent", "--name", "Bo", "--speed", "0"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    batches = wait_until(lambda: len(station.batches("cli1")) >= 10 and station.batches("cli1"))
    assert batches and batches[0].n == 5 and batches[0].rate_hz == 50.0
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "watch-bridge", "--csv", str(path), "--connect",
                        station.endpoint, "--watch-id", "cli2", "--acc-unit", "g"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not about 9.81" in r.stderr


def test_a_real_hapt_recording_served_as_phyphox_serves_it_keeps_its_samples_and_postures(tmp_path):
    """Real data: a held-out HAPT subject's phone, acc and gyro on their own jittered timelines."""
    import argparse

    from gcs.lab.evals import watch_bridge as ev

    out = tmp_path / "eval.json"
    args = argparse.Namespace(subjects=[5], seconds=40.0, jitter_ms=1.0, gyro_offset_ms=10.0, seed=0, output=out)
    assert ev.run(args) == 0
    s = json.loads(out.read_text())["summary"]
    assert s["samples_received_pct"] == pytest.approx(100.0, abs=0.1)
    assert s["rms_acc_m_s2"] < 0.05 and s["rms_gyro_rad_s"] < 0.02
    assert s["windows"] >= 60 and s["posture_agreement_pct"] >= 95.0
