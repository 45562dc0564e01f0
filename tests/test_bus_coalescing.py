"""The bus under a slow consumer: IMU batches merge per watch instead of being dropped; only a hard
memory bound drops, and then it is counted, logged and turned into an alert by the Station."""
from __future__ import annotations

import asyncio
import logging

import numpy as np
import pytest

from fusion.types import Alert, ImuBatch
from gcs.bus import IMU_COALESCING, Bus, Coalescing, merge_imu
from gcs.station import Station

RATE = 50.0


def batches(watch: str, k0: int, count: int, n: int = 5, *, mag: bool = False, t0: float = 100.0):
    out = []
    for k in range(k0, k0 + count):
        s = np.arange(k * n, (k + 1) * n, dtype=np.float32)
        acc = np.stack([s, s + 0.5, s + 0.25], axis=1)
        out.append(ImuBatch(watch, k, t0 + k * n / RATE, RATE, acc, -acc, acc * 2 if mag else None,
                            arrival_s=float(k), battery_pct=90.0 - k * 0.01))
    return out


def samples(items: list[ImuBatch], watch: str) -> np.ndarray:
    got = [b.acc_m_s2 for b in items if b.watch_id == watch]
    return np.concatenate(got)[:, 0] if got else np.zeros(0)


def run(coro):
    return asyncio.run(coro)


def test_a_stalled_consumer_loses_no_imu_sample_of_1000_watches():
    """Three seconds of 1000 watches (30 000 batches, three times the old 10 000-item bound) while the
    consumer is stalled: every sample of every watch comes out, in order, in far fewer queue entries."""
    async def go():
        bus = Bus()
        sub = bus.subscribe("imu")
        for k in range(30):
            for w in range(1000):
                for b in batches(f"w{w:04d}", k, 1):
                    bus.publish("imu", b)
        depth = sub._sub.queue.qsize()
        return sub.drain(), depth, bus.stats()["imu"], sub.dropped

    items, depth, stats, dropped = run(go())
    assert dropped == 0 and stats["dropped"] == 0 and stats["dropped_units"] == 0
    assert depth < 5000  # 30 000 batches held in under 5000 entries
    assert stats["coalesced"] == 30_000 - len(items) and stats["queued_max"] == depth
    for w in (0, 1, 517, 999):
        assert np.array_equal(samples(items, f"w{w:04d}"), np.arange(150, dtype=np.float32))
    merged = [b for b in items if b.n > 5]
    assert merged and all(b.n <= 5 * IMU_COALESCING.max_merge for b in merged)


def test_merged_batch_keeps_time_seq_mag_and_the_newest_arrival():
    bs = batches("w01", 3, 4, mag=True)
    m = merge_imu(bs)
    assert (m.watch_id, m.seq, m.t_watch_s, m.rate_hz, m.n) == ("w01", 3, bs[0].t_watch_s, RATE, 20)
    assert m.arrival_s == bs[-1].arrival_s and m.battery_pct == bs[-1].battery_pct
    assert np.array_equal(m.gyro_rad_s, np.concatenate([b.gyro_rad_s for b in bs]))
    assert np.array_equal(m.mag_ut, np.concatenate([b.mag_ut for b in bs]))


def test_no_merge_below_the_soft_length_nor_across_a_gap_or_rate_change():
    """A keeping-up consumer sees the batches exactly as published; a lagging one never gets a gap
    (lost packets, a restarted watch) or a rate change hidden inside one batch."""
    co = Coalescing(IMU_COALESCING.key, IMU_COALESCING.can_merge, merge_imu, IMU_COALESCING.cost,
                    IMU_COALESCING.units, soft_items=2)

    async def go():
        bus = Bus({"imu": co})
        sub = bus.subscribe("imu")
        bus.publish("imu", batches("a", 0, 1)[0])
        first = sub.drain()
        for b in batches("b", 0, 1) + batches("c", 0, 1):  # two queued: the soft length
            bus.publish("imu", b)
        bus.publish("imu", batches("a", 1, 1)[0])  # a: new entry (no a queued)
        b2 = batches("a", 2, 1)[0]  # contiguous but for 40 ms of jitter in the watch's batch time: merged
        bus.publish("imu", ImuBatch("a", 2, b2.t_watch_s + 0.04, RATE, b2.acc_m_s2, b2.gyro_rad_s))
        bus.publish("imu", batches("a", 4, 1)[0])  # a gap of one batch: new entry
        b5 = batches("a", 5, 1)[0]
        bus.publish("imu", ImuBatch("a", 5, b5.t_watch_s, 25.0, b5.acc_m_s2, b5.gyro_rad_s))  # rate changed
        bus.publish("imu", batches("a", 6, 1, mag=True)[0])  # magnetometer appears
        return first, sub.drain()

    first, items = run(go())
    assert [b.n for b in first] == [5]
    assert [(b.watch_id, b.seq, b.n) for b in items] == [("b", 0, 5), ("c", 0, 5), ("a", 1, 10), ("a", 4, 5),
                                                          ("a", 5, 5), ("a", 6, 5)]


def test_hard_memory_bound_drops_oldest_counts_samples_and_alerts_the_pilot(caplog):
    """Past the memory bound the oldest data go — never silently: counted in items and samples, a
    warning in the log, and one critical `data_dropped` alert on the bus (not one per batch)."""
    small = Coalescing(IMU_COALESCING.key, IMU_COALESCING.can_merge, merge_imu, IMU_COALESCING.cost,
                       IMU_COALESCING.units, soft_items=10, hard_bytes=200_000)

    async def go():
        st = Station({"station": {"id": "t"}})
        st.bus.coalescing["imu"] = small
        alerts = st.bus.subscribe("alert")
        sub = st.bus.subscribe("imu")
        for k in range(100):
            for w in range(50):
                st.bus.publish("imu", batches(f"w{w:02d}", k, 1)[0])
        return sub.drain(), alerts.drain(), st.bus.stats()["imu"], sub

    with caplog.at_level(logging.WARNING, logger="gcs.bus"):
        items, alerts, stats, sub = run(go())
    kept = sum(b.n for b in items)
    assert stats["dropped"] > 0 and stats["dropped_units"] == sub.dropped_units == 100 * 50 * 5 - kept
    assert stats["bytes_max"] <= 200_000 + 1000 and stats["bytes"] == 0
    assert "over its memory bound" in caplog.text
    assert len(alerts) == 1 and isinstance(alerts[0], Alert)
    a = alerts[0]
    assert a.kind == "data_dropped" and a.severity == "critical" and a.subject == "imu"
    assert "samples" in a.message and str(a.message).count("imu") == 1
    # what survived is the newest, in order, per watch
    got = samples(items, "w07")
    assert len(got) and np.array_equal(got, np.arange(500 - len(got), 500, dtype=np.float32))


def test_count_bounded_fifo_drop_alerts_once_per_burst_then_reports_the_total(monkeypatch):
    async def go():
        st = Station({"station": {"id": "t"}})
        alerts = st.bus.subscribe("alert")
        st.bus.subscribe("tags", maxsize=3)
        for i in range(50):
            st.bus.publish("tags", [i])
        first = alerts.drain()
        monkeypatch.setattr("gcs.bus.DROP_REPORT_S", 0.0)  # the next report is due
        st.bus.publish("tags", [50])
        return first, alerts.drain(), st.bus.stats()["tags"]

    first, later, stats = run(go())
    assert stats["dropped"] == 48 and stats["queued"] == 3
    assert [a.kind for a in first] == ["data_dropped"] and "1 tags items dropped" in first[0].message
    assert len(later) == 1 and "48 tags items dropped" in later[0].message


def test_get_waits_for_items_and_the_queue_stays_an_asyncio_queue_to_its_users():
    async def go():
        bus = Bus()
        sub = bus.subscribe("imu")
        with pytest.raises(asyncio.QueueEmpty):
            sub.get_nowait()
        assert sub._sub.queue.empty()
        waiter = asyncio.create_task(sub.get())
        await asyncio.sleep(0.01)
        assert not waiter.done()
        b = batches("w1", 0, 1)[0]
        bus.publish("imu", b)
        return await asyncio.wait_for(waiter, 5)

    assert run(go()).seq == 0


def test_garbage_on_the_imu_topic_passes_through_unmerged():
    """Whatever a producer puts on "imu" the consumer gets (it reports the bad item), the bus never raises."""
    co = Coalescing(IMU_COALESCING.key, IMU_COALESCING.can_merge, merge_imu, IMU_COALESCING.cost,
                    IMU_COALESCING.units, soft_items=1)

    async def go():
        bus = Bus({"imu": co})
        sub = bus.subscribe("imu")
        for item in ["junk", None, 3, batches("w", 0, 1)[0], {"watch_id": "w"}]:
            bus.publish("imu", item)
        return sub.drain()

    items = run(go())
    assert items[:3] == ["junk", None, 3] and items[3].seq == 0 and items[4] == {"watch_id": "w"}


def test_merged_batch_time_never_drifts_more_than_half_a_batch_from_the_watch_stamps():
    """Jitter that adds up (each batch 30 ms later than the last) starts a new merged batch before the
    merged samples' times are off by half a batch (50 ms here)."""
    co = Coalescing(IMU_COALESCING.key, IMU_COALESCING.can_merge, merge_imu, IMU_COALESCING.cost,
                    IMU_COALESCING.units, soft_items=0)

    async def go():
        bus = Bus({"imu": co})
        sub = bus.subscribe("imu")
        for k, b in enumerate(batches("a", 0, 4)):
            bus.publish("imu", ImuBatch("a", k, b.t_watch_s + 0.03 * k, RATE, b.acc_m_s2, b.gyro_rad_s))
        return sub.drain()

    items = run(go())
    assert [(b.seq, b.n) for b in items] == [(0, 10), (2, 10)]
    assert items[1].t_watch_s == pytest.approx(100.0 + 10 / RATE + 0.06)


# ---------------------------------------------------------------- the watch link -> loop hand-off

@pytest.mark.parametrize("many", [False, True], ids=["put", "put_many"])
def test_handoff_from_threads_merges_per_watch_while_the_loop_is_busy_and_keeps_order(many):
    import threading

    from fusion.types import WatchStatus
    from gcs.stages._handoff import Handoff

    async def go():
        got = []
        h = Handoff(asyncio.get_running_loop(), got.append)
        feed = batches("w1", 0, 20) + batches("w2", 0, 20)

        def put(items):  # a link's window at once, or event by event
            if many:
                h.put_many(items)
            else:
                for item in items:
                    h.put(item)

        def producer():
            put(feed[:20])
            put([WatchStatus("w1", False, 1.0)] + feed[20:30])
            put(feed[30:] + batches("w1", 20, 5))

        t = threading.Thread(target=producer)
        t.start()
        t.join()  # the loop did not run meanwhile: everything waits in the hand-off
        await asyncio.sleep(0)
        return got, h.stats

    got, stats = run(go())
    imu = [x for x in got if isinstance(x, ImuBatch)]
    assert len(imu) < 45 and stats["merged"] > 0 and stats["dropped_items"] == 0
    np.testing.assert_array_equal(samples(imu, "w1"), np.arange(25 * 5, dtype=np.float32))
    np.testing.assert_array_equal(samples(imu, "w2"), np.arange(20 * 5, dtype=np.float32))
    status_at = next(i for i, x in enumerate(got) if not isinstance(x, ImuBatch))
    # w1's batches after its status change were not merged into an entry from before it
    assert all(b.seq >= 20 for b in got[status_at + 1:] if isinstance(b, ImuBatch) and b.watch_id == "w1")


def test_handoff_past_its_byte_bound_drops_counts_and_never_blocks():
    from gcs.stages._handoff import Handoff

    async def go():
        got = []
        h = Handoff(asyncio.get_running_loop(), got.append, max_bytes=3 * IMU_COALESCING.cost(batches("w", 0, 1)[0]))
        for b in batches("w1", 0, 3) + batches("w2", 0, 3):
            h.put(b)
        await asyncio.sleep(0)
        return got, h.dropped()

    got, (items, samples_) = run(go())
    assert len([b for b in got]) >= 1 and items == 3 and samples_ == 15
