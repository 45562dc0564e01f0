"""The watch link across two processes over real Zenoh on a fresh tcp/127.0.0.1:<port> per test."""
import os
import queue
import struct
import zlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers import watch_protocol as wp
from drivers.sim.watch import SimWatch, wrist_model
from drivers.zenoh_session import free_tcp_endpoint, make_config, open_session
from drivers.zenoh_watch import WatchLink
from fusion.types import ImuBatch, WatchProfile, WatchStatus
from conftest import wait_until

ROOT = Path(__file__).resolve().parents[1]


class Station:
    """A station session listening on a fresh loopback port, with a WatchLink collecting events."""

    def __init__(self, **link_kw):
        self.endpoint = free_tcp_endpoint()
        self.session = open_session(make_config(listen=[self.endpoint]))
        self.events = queue.Queue()
        self.link = WatchLink(self.session, **link_kw)
        self.link.add_listener(self.events.put)
        self.seen = []

    def start(self):
        self.link.start()
        return self

    def collect(self):
        while True:
            try:
                self.seen.append(self.events.get_nowait())
            except queue.Empty:
                return self.seen

    def batches(self, watch_id=None):
        return [e for e in self.collect() if isinstance(e, ImuBatch) and watch_id in (None, e.watch_id)]

    def statuses(self, watch_id):
        return [e for e in self.collect() if isinstance(e, WatchStatus) and e.watch_id == watch_id]

    def close(self):
        self.link.close()
        self.session.close()


@pytest.fixture
def station():
    s = Station().start()
    yield s
    s.close()


def spawn_watch(endpoint, watch_id, *extra):
    p = subprocess.Popen([sys.executable, "-m", "drivers.sim.watch", "--connect", endpoint, "--id", watch_id,
                          *extra], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    line = p.stdout.readline()
    if not line.startswith("READY"):
        p.kill()
        raise AssertionError(f"watch process did not start: {line!r} {p.stderr.read()}")
    return p


def stop(p):
    if p.poll() is None:
        p.kill()
    p.wait(timeout=10)


def test_imu_batches_arrive_decoded_in_order_with_profile(station):
    p = spawn_watch(station.endpoint, "w01", "--consent", "--name", "Ana", "--age", "34", "--role", "medic",
                    "--motion", "still", "--battery", "71")
    try:
        assert wait_until(lambda: len(station.batches("w01")) >= 15)
        assert wait_until(lambda: "w01" in station.link.profiles)
    finally:
        stop(p)
    batches = station.batches("w01")
    seqs = [b.seq for b in batches]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # consecutive, no duplicates
    b = batches[-1]
    assert b.n == 5 and b.rate_hz == 50.0 and b.battery_pct == 71.0 and b.mag_ut.shape == (5, 3)
    assert np.linalg.norm(b.acc_m_s2, axis=1).mean() == pytest.approx(9.81, abs=0.2)  # a still wrist
    assert abs(b.t_watch_s - time.time()) < 30  # the watch clock is the host's here
    assert all(later.t_watch_s > earlier.t_watch_s for earlier, later in zip(batches, batches[1:]))
    assert station.link.profiles["w01"] == WatchProfile("w01", True, "Ana", 34, "medic")
    assert station.statuses("w01")[0].online
    assert station.link.stats["errors"] == {}


def test_consent_is_respected_even_when_the_watch_leaks(station):
    p1 = spawn_watch(station.endpoint, "w02", "--name", "Bo", "--age", "51")  # no consent
    p2 = spawn_watch(station.endpoint, "w03", "--name", "Cy", "--age", "22", "--leak-profile")
    try:
        assert wait_until(lambda: {"w02", "w03"} <= set(station.link.profiles))
    finally:
        stop(p1)
        stop(p2)
    for wid in ("w02", "w03"):
        prof = station.link.profiles[wid]
        assert prof == WatchProfile(wid, consent=False)
        assert prof.name is None and prof.age is None


def test_profiles_are_not_fetched_when_the_station_does_not_ask():
    s = Station(fetch_profiles=False).start()
    watch_session = open_session(make_config(connect=[s.endpoint]))
    try:
        w = SimWatch(watch_session, "w04", profile=WatchProfile("w04", True, "Di", 40)).start()
        assert wait_until(lambda: s.statuses("w04"))
        time.sleep(0.5)
        assert w.queries == 0 and "w04" not in s.link.profiles
        w.close()
    finally:
        watch_session.close()
        s.close()


def test_a_watch_killed_with_sigkill_goes_offline_and_comes_back(station):
    # how fast is a figure for `gcs bench`, not a test: here only that it happens
    p = spawn_watch(station.endpoint, "w05", "--consent", "--name", "Ed")
    try:
        assert wait_until(lambda: len(station.batches("w05")) >= 5)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=5)
        assert wait_until(lambda: any(not s.online for s in station.statuses("w05")), timeout_s=30.0)
        assert not station.link.statuses["w05"].online
        before = len(station.batches("w05"))
        p = spawn_watch(station.endpoint, "w05", "--consent", "--name", "Ed")  # seq starts from 0 again
        assert wait_until(lambda: station.statuses("w05")[-1].online)
        assert wait_until(lambda: len(station.batches("w05")) >= before + 5)
        assert station.batches("w05")[-1].seq < 50
        assert station.link.counts["duplicate"] == 0
    finally:
        stop(p)


def test_a_station_that_joins_late_sees_watches_already_online():
    endpoint = free_tcp_endpoint()
    watch_session = open_session(make_config(listen=[endpoint]))  # the watch side listens here
    w = SimWatch(watch_session, "w06", profile=WatchProfile("w06", True, "Fa")).start()
    try:
        time.sleep(0.3)
        station_session = open_session(make_config(connect=[endpoint]))
        link = WatchLink(station_session)
        events = queue.Queue()
        link.add_listener(events.put)
        link.start()
        try:
            assert wait_until(lambda: link.statuses.get("w06") and link.statuses["w06"].online)
            assert wait_until(lambda: link.profiles.get("w06") == WatchProfile("w06", True, "Fa"))
        finally:
            link.close()
            station_session.close()
    finally:
        w.close()
        watch_session.close()


def test_bad_duplicate_and_reordered_batches_are_counted_never_fatal(station, caplog):
    sess = open_session(make_config(connect=[station.endpoint]))
    try:
        w = SimWatch(sess, "w08").start()
        src = wrist_model("walk", seed=3)
        assert wait_until(lambda: station.statuses("w08"))
        payloads = {}
        for seq in range(8):
            acc, gyro, mag = src(seq * 0.1, 5, 50.0)
            payloads[seq] = wp.encode_imu(ImuBatch("w08", seq, seq * 0.1, 50.0, acc, gyro, mag))
        good = payloads[0]
        order = [0, 1, 1, 3, 2, 4, 0, 6, 7]  # a duplicate, a swap, a stale one, a gap (5 never comes)
        wrong_id = good[:32] + b"w09" + good[35:-4]
        wrong_id += struct.pack("<I", zlib.crc32(wrong_id))  # a valid batch of w09 on w08's key
        garbage = [b"", b"\x00" * 10, good[:50], b"AWIM\x09" + good[5:], good[:-1] + bytes([good[-1] ^ 1]),
                   b"\x17" * 2000, wrong_id]
        w.send_raw(payloads[0])  # once this arrives, the station's subscription has reached the watch
        assert wait_until(lambda: station.link.counts["delivered"] == 1)
        for i, seq in enumerate(order[1:]):
            w.send_raw(payloads[seq])
            if i < len(garbage):
                w.send_raw(garbage[i])
        assert wait_until(lambda: station.link.counts["received"] == len(order) + len(garbage), timeout_s=5)
        station.link.poll(time.monotonic() + 1.0)  # 5 never comes: release 6 and 7
        w.close()
    finally:
        sess.close()
    assert [b.seq for b in station.batches("w08")] == [0, 1, 2, 3, 4, 6, 7]
    c = station.link.counts
    assert c["duplicate"] == 2 and c["lost"] == 1
    errors = station.link.stats["errors"]
    assert sum(errors.values()) == len(garbage)
    assert set(errors) == {"truncated", "wrong_version", "bad_checksum", "bad_magic", "id_mismatch"}
    lines = [r for r in caplog.records if "dropping" in r.getMessage()]
    assert len(lines) == len(errors)  # one log line per kind


def test_station_tags_reach_another_process_session(station):
    from fusion.types import Tag

    other = open_session(make_config(connect=[station.endpoint]))
    got = queue.Queue()
    sub = other.declare_subscriber("aerotag/station/*/tags", lambda s: got.put(s.payload.to_bytes()))
    try:
        payload = None
        for _ in range(50):  # until the subscription has reached the station
            station.link.publish_tags(12.0, [Tag(12.0, "v3", "w07", 0.9, "tagged")])
            try:
                payload = got.get(timeout=0.2)
                break
            except queue.Empty:
                pass
        sid, t, tags = wp.decode_tags(payload)
        assert sid == "gcs1" and tags[0].track_id == "v3" and tags[0].watch_id == "w07"
    finally:
        sub.undeclare()
        other.close()


def test_consent_withdrawn_on_the_watch_reaches_the_station(station):
    sess = open_session(make_config(connect=[station.endpoint]))
    try:
        w = SimWatch(sess, "w10", profile=WatchProfile("w10", True, "Gus", 29)).start()
        assert wait_until(lambda: station.link.profiles.get("w10", WatchProfile("w10", False)).name == "Gus")
        w.set_consent(False)
        assert wait_until(lambda: station.link.profiles["w10"] == WatchProfile("w10", False))
        w.close()
    finally:
        sess.close()


def test_a_scenario_s_watches_stream_the_simulated_wrists_with_their_profiles(station):
    p = spawn_watch(station.endpoint, "w01", "--scenario", "demo", "--id", "w02", "--id", "w03")
    try:
        assert wait_until(lambda: len(station.batches("w01")) >= 10 and len(station.batches("w02")) >= 5
                        and len(station.batches("w03")) >= 5)
        assert wait_until(lambda: {"w01", "w02", "w03"} <= set(station.link.profiles))
    finally:
        stop(p)
    profiles = station.link.profiles
    assert profiles["w01"].consent and profiles["w01"].name == "Ana"
    assert profiles["w03"] == WatchProfile("w03", consent=False)  # the scenario says no consent
    assert station.batches("w02")[0].rate_hz == 25.0 and station.batches("w01")[0].rate_hz == 50.0
    acc = np.concatenate([b.acc_m_s2 for b in station.batches("w01")])
    assert 7.0 < float(np.linalg.norm(acc, axis=1).mean()) < 13.0  # a moving wrist, gravity included
    assert abs(station.batches("w01")[0].t_watch_s - time.time()) < 60  # watch clock: near UTC, not equal


def test_a_hung_watch_goes_offline_after_its_lease_and_back_when_it_resumes(station):
    p = spawn_watch(station.endpoint, "w11", "--lease", "2")
    try:
        assert wait_until(lambda: len(station.batches("w11")) >= 3)
        p.send_signal(signal.SIGSTOP)  # alive but silent: no socket closes, only the lease can tell
        assert wait_until(lambda: any(not s.online for s in station.statuses("w11")), timeout_s=10)
        before = len(station.batches("w11"))
        p.send_signal(signal.SIGCONT)
        assert wait_until(lambda: station.statuses("w11")[-1].online and len(station.batches("w11")) > before + 2)
    finally:
        p.send_signal(signal.SIGCONT)
        stop(p)


def test_wildcard_mode_hears_a_watch_without_a_token_and_times_it_out():
    s = Station(subscribe="wildcard", silence_s=1.0).start()
    sess = open_session(make_config(connect=[s.endpoint]))
    try:
        time.sleep(0.3)
        src = wrist_model("still")
        for seq in range(3):
            acc, gyro, mag = src(seq * 0.1, 5, 50.0)
            sess.put(wp.IMU_KEY.format(watch_id="w12"), wp.encode_imu(ImuBatch("w12", seq, seq * 0.1, 50.0, acc, gyro)))
        assert wait_until(lambda: len(s.batches("w12")) == 3)
        assert s.link.statuses["w12"].online
        s.link.poll(time.monotonic() + 2.0)  # silent for longer than silence_s, and no token to ask
        assert not s.link.statuses["w12"].online and not s.statuses("w12")[-1].online
    finally:
        sess.close()
        s.close()


def test_per_watch_mode_ignores_keys_of_watches_that_never_declared_a_token(station):
    sess = open_session(make_config(connect=[station.endpoint]))
    try:
        time.sleep(0.3)
        acc = np.zeros((5, 3), np.float32)
        sess.put(wp.IMU_KEY.format(watch_id="ghost"), wp.encode_imu(ImuBatch("ghost", 0, 0.0, 50.0, acc, acc)))
        time.sleep(0.5)
        assert station.link.counts["received"] == 0 and "ghost" not in station.link.statuses
    finally:
        sess.close()


def test_a_full_inbox_drops_and_counts_batches_it_cannot_hold_never_silently():
    # a decoder that wakes only every 30 s and an inbox of ~3 batches: a stalled station (the callback
    # path drops and counts; the channel path holds the rest in Zenoh, back-pressuring the watches)
    s = Station(window_s=30.0, inbox_bytes=3 * 400, receive="callback").start()
    sess = open_session(make_config(connect=[s.endpoint]))
    try:
        w = SimWatch(sess, "w13").start()
        assert wait_until(lambda: "w13" in s.link.statuses)
        src = wrist_model("still")
        warm = wp.encode_imu(ImuBatch("w13", 999, 99.9, 50.0, *src(0.0, 5, 50.0)))

        def heard():  # until the station's subscription has reached the watch
            w.send_raw(warm)
            time.sleep(0.1)
            s.link.drain()
            return s.link.counts["received"]
        assert wait_until(heard)
        sent = 0
        for seq in range(20):
            acc, gyro, mag = src(seq * 0.1, 5, 50.0)
            w.send_raw(wp.encode_imu(ImuBatch("w13", 1000 + seq, 100 + seq * 0.1, 50.0, acc, gyro, mag)))
            sent += 1
        time.sleep(1.0)
        s.link.drain()
        w.close()
    finally:
        sess.close()
    c = s.link.counts
    got = [b for b in s.batches("w13") if b.seq >= 1000]
    assert c["dropped_overload"] > 0 and got, dict(c)
    assert c["dropped_overload"] + len(got) + c["duplicate"] + c["late"] <= c["received"]
    s.close()


def test_merged_delivery_keeps_every_sample_in_order_and_counts_wire_batches():
    s = Station(merge=True, window_s=0.5).start()
    sess = open_session(make_config(connect=[s.endpoint]))
    try:
        w = SimWatch(sess, "w14").start()
        assert wait_until(lambda: "w14" in s.link.statuses)
        warm = wp.encode_imu(ImuBatch("w14", 499, 199.9, 50.0, *wrist_model("still")(0.0, 5, 50.0)))
        assert wait_until(lambda: w.send_raw(warm) or s.link.counts["delivered"], period_s=0.2)
        before = s.link.counts["delivered"]
        src = wrist_model("walk", seed=5)
        acc_all = []
        for seq in range(10):
            acc, gyro, mag = src(seq * 0.1, 5, 50.0)
            acc_all.append(acc)
            w.send_raw(wp.encode_imu(ImuBatch("w14", 500 + seq, 200 + seq * 0.1, 50.0, acc, gyro, mag)))
        assert wait_until(lambda: s.link.counts["delivered"] - before >= 10)
        w.close()
    finally:
        sess.close()
        s.close()
    got = [b for b in s.batches("w14") if b.seq >= 500]
    assert len(got) < 10  # merged: fewer objects than wire batches
    assert got[0].seq == 500 and got[0].t_watch_s == pytest.approx(200.0)
    np.testing.assert_allclose(np.concatenate([b.acc_m_s2 for b in got]), np.concatenate(acc_all), rtol=1e-6)


def test_merged_delivery_of_many_watches_keeps_every_sample_in_order_through_disorder():
    """Twelve watches' batches queued, then decoded in windows (the station's merged delivery, runs
    longer than a merged batch may hold): in-order watches, a swapped pair, a duplicate, a lost batch
    and a watch that starts sending its magnetometer mid-stream. Every watch's samples come out once
    each, in seq order, merged into fewer batches than were sent, each starting at its first wire
    batch."""
    # the decoder wakes only every 30 s: the test drains, so a window holds what has queued whatever
    # the machine's load
    s = Station(merge=True, window_s=30.0)
    windows = []  # what a listener of whole windows gets: the same events, in the same order
    s.link.add_many_listener(windows.append)
    s.start()
    sess = open_session(make_config(connect=[s.endpoint]))
    ids = [f"m{i:02d}" for i in range(12)]

    def payload(wid, seq, mag=False):
        v = np.arange(5, dtype=np.float32) + seq * 10 + ids.index(wid) * 1000  # says which sample it is
        acc = np.stack([v, v, v], axis=1)
        return wp.encode_imu(ImuBatch(wid, seq, seq * 0.1, 50.0, acc, -acc, acc * 0.5 if mag else None,
                                      battery_pct=80.0 - seq * 0.1))

    orders = {wid: list(range(100, 125)) for wid in ids}
    orders["m08"][3], orders["m08"][4] = orders["m08"][4], orders["m08"][3]
    orders["m09"].insert(6, 105)
    orders["m10"].remove(107)
    try:
        watches = [SimWatch(sess, wid).start() for wid in ids]
        assert wait_until(lambda: all(wid in s.link.statuses for wid in ids))
        def heard(w, wid):  # the watch's subscription is up: 100 comes next
            w.send_raw(payload(wid, 99))
            while s.link.drain():
                pass
            return any(b.seq == 99 for b in s.batches(wid))

        for w, wid in zip(watches, ids):
            assert wait_until(lambda: heard(w, wid), period_s=0.2)
        before = s.link.counts["delivered"]
        for k in range(26):  # round robin, as fast as the sessions take them
            for w, wid in zip(watches, ids):
                if k < len(orders[wid]):
                    seq = orders[wid][k]
                    w.send_raw(payload(wid, seq, mag=wid == "m11" and seq >= 112))
        unique = sum(len(set(o)) for o in orders.values())
        time.sleep(1.0)  # let them queue in Zenoh's channels

        def all_delivered():
            while s.link.drain():
                pass
            s.link.poll(time.monotonic() + 1.0)  # the lost one is not waited for
            return s.link.counts["delivered"] - before == unique
        assert wait_until(all_delivered, timeout_s=10)
        for w in watches:
            w.close()
    finally:
        sess.close()
        s.close()
    got = [b for b in s.batches() if b.seq >= 100]
    assert len(got) < unique
    for wid in ids:
        mine = [b for b in got if b.watch_id == wid]
        want = sorted(set(orders[wid]))
        expect = np.concatenate([np.arange(5) + q * 10 + ids.index(wid) * 1000 for q in want])
        np.testing.assert_array_equal(np.concatenate([b.acc_m_s2[:, 0] for b in mine]), expect, err_msg=wid)
        starts = [b.seq for b in mine]
        assert starts == sorted(starts) and set(starts) <= set(want), wid
        for b in mine:
            assert b.t_watch_s == pytest.approx(b.seq * 0.1) and b.n <= 50, wid
        assert all((b.mag_ut is not None) == (b.seq >= 112) for b in mine) if wid == "m11" else True
    assert s.link.counts["duplicate"] >= 1 and s.link.counts["lost"] == 1
    assert [e for w in windows for e in w] == s.seen and any(len(w) > 12 for w in windows)


def test_a_backlog_drains_in_bounded_windows_in_order_with_nothing_lost():
    # a decoder that wakes only every 30 s: 40 batches wait in the watch's channel; each drain takes a
    # bounded share of them (and says more waits), and every one comes out once, in order
    from drivers.zenoh_watch import PULL_PER_WATCH

    s = Station(merge=True, window_s=30.0).start()
    sess = open_session(make_config(connect=[s.endpoint]))
    try:
        w = SimWatch(sess, "w15").start()
        assert wait_until(lambda: "w15" in s.link.statuses)
        src = wrist_model("walk", seed=7)

        sent = {}

        def batch(seq):
            acc, gyro, mag = sent[seq] = src(seq * 0.1, 5, 50.0)
            return wp.encode_imu(ImuBatch("w15", seq, seq * 0.1, 50.0, acc, gyro, mag))
        assert wait_until(lambda: w.send_raw(batch(99)) or s.link.drain() or s.link.counts["delivered"], period_s=0.2)
        s.link.drain()
        s.collect()
        s.seen.clear()
        for seq in range(100, 140):
            w.send_raw(batch(seq))
        received = s.link.counts["received"]
        assert wait_until(lambda: s.link.stats["subscribed"] == 1)
        time.sleep(1.0)  # let them queue in Zenoh's channel
        more, per_drain = [], []

        def drained_all():
            before = s.link.counts["delivered"]
            more.append(s.link.drain())
            per_drain.append(s.link.counts["delivered"] - before)
            return s.link.counts["received"] - received >= 40 and not more[-1]
        assert wait_until(drained_all, period_s=0.05)
        w.close()
    finally:
        sess.close()
        s.close()
    assert any(more) and max(per_drain) <= PULL_PER_WATCH  # a backlog, taken a bounded share at a time
    got = [b for b in s.batches("w15") if b.seq >= 100]
    assert s.link.counts["received"] - received >= 40 > PULL_PER_WATCH
    seqs = [q for b in got for q in range(b.seq, b.seq + b.n // 5)]
    assert seqs == list(range(100, 140))
    expect = np.concatenate([sent[q][0] for q in range(100, 140)])
    np.testing.assert_allclose(np.concatenate([b.acc_m_s2 for b in got]), expect, rtol=1e-6)
