"""Bounded queues between stages.

Each subscriber has its own queue, so one slow stage never holds up another. A topic is either
`latest` (queue of one, newest wins: video frames) or `fifo` (telemetry, watch data, tags).

A `fifo` queue is bounded by `maxsize` items; an item that does not fit is dropped, counted and
reported (a warning in the log and the bus's drop listeners, which the Station turns into an alert).

A topic with a `Coalescing` (by default "imu", see `IMU_COALESCING`) is never bounded by a count:
a slow consumer costs latency, not data. While a subscriber's queue is longer than
`Coalescing.soft_items`, a new item is merged into the queued item of the same key (one watch's
consecutive batches become one batch, `max_merge` at most) instead of taking a new slot, so the
queue's length stays near the number of watches however long the consumer stalls. Only when the
queued data pass `Coalescing.hard_bytes` (a memory bound: 128 MiB = about 100 s of 1000 watches at
50 Hz) are the oldest items dropped — counted in items and samples, logged, and reported.

`Bus.stats()` reports per topic what was published, queued, coalesced and dropped, the deepest
queue (entries, bytes) and the longest an item waited for its consumer (`wait_max_s`).
"""
from __future__ import annotations

import asyncio
import logging
import time
from collections import defaultdict, deque
from collections.abc import AsyncIterator, Callable, Hashable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from fusion.types import ImuBatch

log = logging.getLogger("gcs.bus")

Policy = Literal["fifo", "latest"]
DropListener = Callable[[str, int, int], None]  # (topic, items dropped so far, units dropped so far)
DROP_REPORT_S = 5.0  # drop listeners hear of a topic's drops at once, then at most this often


@dataclass(frozen=True)
class Coalescing:
    """How a topic's queued items may be merged when a consumer falls behind."""

    key: Callable[[Any], Hashable | None]  # items of one key may merge; None: never
    can_merge: Callable[[Any, int, Any], bool]  # (entry's first item, its units so far, new item): contiguous?
    merge: Callable[[list], Any]  # items of one key, in order -> one item
    cost: Callable[[Any], int]  # bytes the item holds (for the hard bound)
    units: Callable[[Any], int] = lambda item: 1  # what a drop is counted in besides items (IMU: samples)
    soft_items: int = 1000  # merge only while the queue is at least this long
    hard_bytes: int = 128 * 2 ** 20  # drop the oldest beyond this
    max_merge: int = 10  # items in one merged entry at most


# ---------------------------------------------------------------- IMU batches
def _imu_key(b) -> Hashable | None:
    return getattr(b, "watch_id", None)


def _imu_can_merge(a, queued_n: int, b) -> bool:
    """b continues the queued batches: same rate and sensors, and b starts where the merged batch's next
    sample would be (sample k of a merged batch is at first.t_watch_s + k / rate) within half of b's
    length — a watch's batch-time jitter passes, a lost batch (a gap of a whole batch) does not."""
    try:
        if a.rate_hz != b.rate_hz or not a.rate_hz > 0 or (a.mag_ut is None) != (b.mag_ut is None):
            return False
        gap = (b.t_watch_s - a.t_watch_s) * a.rate_hz - queued_n
        return abs(gap) < 0.5 * b.n and a.acc_m_s2.shape[1:] == b.acc_m_s2.shape[1:]
    except (AttributeError, TypeError, IndexError):
        return False


def merge_imu(batches: list):
    """Consecutive batches of one watch -> one batch: the first's seq and start time, every sample in
    order, the last's arrival time and battery (what the station knew when the newest came in)."""
    first, last = batches[0], batches[-1]
    mag = None if first.mag_ut is None else np.concatenate([b.mag_ut for b in batches])
    return ImuBatch(first.watch_id, first.seq, first.t_watch_s, first.rate_hz,
                    np.concatenate([b.acc_m_s2 for b in batches]), np.concatenate([b.gyro_rad_s for b in batches]),
                    mag, last.arrival_s, last.battery_pct)


def _imu_cost(b) -> int:
    n = 400  # the batch object, its arrays' headers, the queue entry
    for a in (getattr(b, "acc_m_s2", None), getattr(b, "gyro_rad_s", None), getattr(b, "mag_ut", None)):
        n += int(getattr(a, "nbytes", 0))
    return n


def _imu_units(b) -> int:
    try:
        return int(b.n)
    except (AttributeError, TypeError, IndexError):
        return 1


IMU_COALESCING = Coalescing(_imu_key, _imu_can_merge, merge_imu, _imu_cost, _imu_units)


# ---------------------------------------------------------------- the queue
class _Entry:
    __slots__ = ("key", "items", "cost", "units", "t_enq")

    def __init__(self, key, item, cost: int, units: int, t_enq: float) -> None:
        self.key, self.items, self.cost, self.units, self.t_enq = key, [item], cost, units, t_enq


class _Queue:
    """A subscriber's queue (the asyncio.Queue subset the stages use: get, get_nowait, empty, qsize,
    full); entries can take in later items of their key while they wait."""

    def __init__(self, maxsize: int, coalescing: Coalescing | None) -> None:
        self.maxsize = maxsize
        self.co = coalescing
        self._q: deque[_Entry] = deque()
        self._tail: dict[Hashable, _Entry] = {}  # each key's last queued entry
        self._ready = asyncio.Event()
        self.bytes = 0
        self.wait_max_s = 0.0

    def qsize(self) -> int:
        return len(self._q)

    def empty(self) -> bool:
        return not self._q

    def full(self) -> bool:
        return self.co is None and len(self._q) >= self.maxsize

    def put(self, item, now: float, key=None, cost: int = 0, units: int = 1) -> bool:
        """Queue item (key and cost as the topic's Coalescing gives them); True when it was merged
        into a waiting entry of its key."""
        q = self._q
        if key is not None:
            self.bytes += cost
            co = self.co
            if len(q) >= co.soft_items:
                e = self._tail.get(key)
                if e is not None and len(e.items) < co.max_merge and co.can_merge(e.items[0], e.units, item):
                    e.items.append(item)
                    e.cost += cost
                    e.units += units
                    return True
            e = _Entry(key, item, cost, units, now)
            self._tail[key] = e
        else:
            self.bytes += cost
            e = _Entry(None, item, cost, units, now)
        if not q:
            self._ready.set()
        q.append(e)
        return False

    def pop_oldest(self) -> _Entry:
        e = self._q.popleft()
        if e.key is not None and self._tail.get(e.key) is e:
            del self._tail[e.key]
        self.bytes -= e.cost
        if not self._q:
            self._ready.clear()
        return e

    def get_nowait(self, now: float | None = None):
        if not self._q:
            raise asyncio.QueueEmpty
        e = self.pop_oldest()
        wait = (time.monotonic() if now is None else now) - e.t_enq
        if wait > self.wait_max_s:
            self.wait_max_s = wait
        return e.items[0] if len(e.items) == 1 else self.co.merge(e.items)

    async def get(self):
        while not self._q:
            await self._ready.wait()
        return self.get_nowait()


@dataclass
class _Sub:
    queue: _Queue
    policy: Policy
    dropped: int = 0  # items
    dropped_units: int = 0  # samples, for a coalescing topic
    coalesced: int = 0
    queued_max: int = 0
    bytes_max: int = 0


class Bus:
    def __init__(self, coalescing: dict[str, Coalescing] | None = None) -> None:
        self._subs: dict[str, list[_Sub]] = defaultdict(list)
        self.published: dict[str, int] = defaultdict(int)
        self.coalescing: dict[str, Coalescing] = {"imu": IMU_COALESCING} if coalescing is None else dict(coalescing)
        self._drop_listeners: list[DropListener] = []
        self._reported: dict[str, float] = {}  # topic -> when listeners last heard
        self._reporting = False

    def subscribe(self, topic: str, *, policy: Policy = "fifo", maxsize: int = 10_000) -> "Subscription":
        """A queue for this subscriber. `maxsize` bounds a fifo (ignored on a coalescing topic, which
        is bounded by its Coalescing.hard_bytes instead)."""
        co = self.coalescing.get(topic) if policy == "fifo" else None
        sub = _Sub(_Queue(1 if policy == "latest" else maxsize, co), policy)
        self._subs[topic].append(sub)
        return Subscription(self, topic, sub)

    def on_drop(self, listener: DropListener) -> None:
        """listener(topic, items dropped, units dropped) — totals over the topic's fifo subscribers —
        when a fifo topic first drops, then at most every DROP_REPORT_S seconds while it goes on."""
        self._drop_listeners.append(listener)

    def publish(self, topic: str, item: Any) -> None:
        """Never blocks: called from the event loop thread only."""
        self.published[topic] += 1
        subs = self._subs.get(topic)
        if not subs:
            return
        now = time.monotonic()
        dropped = False
        co = self.coalescing.get(topic)
        key, cost, units = (None, 0, 1) if co is None else (co.key(item), co.cost(item), co.units(item))
        for sub in subs:
            q = sub.queue
            if sub.policy == "latest":
                if q._q:
                    q.pop_oldest()
                    sub.dropped += 1
                q.put(item, now)
                continue
            if q.co is None:
                if len(q._q) >= q.maxsize:
                    sub.dropped += 1
                    if sub.dropped == 1 or sub.dropped % 1000 == 0:
                        log.warning("queue full on %s: %d items dropped", topic, sub.dropped)
                    dropped = True
                    continue
                q.put(item, now)
            else:
                if q.put(item, now, key, cost, units):
                    sub.coalesced += 1
                if q.bytes > q.co.hard_bytes:
                    self._shed(topic, sub)
                    dropped = True
                if q.bytes > sub.bytes_max:
                    sub.bytes_max = q.bytes
            if len(q._q) > sub.queued_max:
                sub.queued_max = len(q._q)
        if dropped:
            self._report(topic, now)

    def _shed(self, topic: str, sub: _Sub) -> None:
        """The hard bound: drop the oldest entries until the queue holds no more than 90 % of it."""
        q = sub.queue
        before = sub.dropped
        while q.qsize() > 1 and q.bytes > 0.9 * q.co.hard_bytes:
            e = q.pop_oldest()
            sub.dropped += len(e.items)
            sub.dropped_units += e.units
        if sub.dropped // 1000 > before // 1000 or before == 0:
            log.warning("queue on %s over its memory bound (%d bytes): %d items (%d samples) dropped so far",
                        topic, q.co.hard_bytes, sub.dropped, sub.dropped_units)

    def _report(self, topic: str, now: float) -> None:
        last = self._reported.get(topic)
        if self._reporting or (last is not None and now - last < DROP_REPORT_S):
            return
        self._reported[topic] = now
        items, units = self.dropped(topic), self.dropped_units(topic)
        self._reporting = True  # a listener that publishes (an alert) cannot recurse into here
        try:
            for listener in self._drop_listeners:
                try:
                    listener(topic, items, units)
                except Exception:
                    log.exception("bus drop listener failed")
        finally:
            self._reporting = False

    def dropped(self, topic: str) -> int:
        return sum(s.dropped for s in self._subs.get(topic, ()) if s.policy == "fifo")

    def dropped_units(self, topic: str) -> int:
        return sum(s.dropped_units if s.queue.co else s.dropped for s in self._subs.get(topic, ())
                   if s.policy == "fifo")

    def stats(self) -> dict[str, dict]:
        """Per topic with fifo subscribers: published, queued (entries now), queued_max, bytes (now),
        bytes_max, coalesced, dropped (items), dropped_units (samples on a coalescing topic), wait_max_s."""
        out = {}
        for topic, subs in self._subs.items():
            fifo = [s for s in subs if s.policy == "fifo"]
            if not fifo:
                continue
            out[topic] = {
                "published": self.published.get(topic, 0),
                "subscribers": len(fifo),
                "queued": max(s.queue.qsize() for s in fifo),
                "queued_max": max(s.queued_max for s in fifo),
                "bytes": max(s.queue.bytes for s in fifo),
                "bytes_max": max(s.bytes_max for s in fifo),
                "coalesced": sum(s.coalesced for s in fifo),
                "dropped": self.dropped(topic),
                "dropped_units": self.dropped_units(topic),
                "wait_max_s": round(max(s.queue.wait_max_s for s in fifo), 4),
            }
        return out

    def _unsubscribe(self, topic: str, sub: _Sub) -> None:
        if sub in self._subs.get(topic, []):
            self._subs[topic].remove(sub)


class Subscription:
    def __init__(self, bus: Bus, topic: str, sub: _Sub) -> None:
        self._bus, self.topic, self._sub = bus, topic, sub

    async def get(self) -> Any:
        return await self._sub.queue.get()

    def get_nowait(self) -> Any:
        return self._sub.queue.get_nowait()

    def empty(self) -> bool:
        return self._sub.queue.empty()

    async def wait(self) -> None:
        """Until an item is queued; it stays queued (a stage waiting on several topics at once)."""
        q = self._sub.queue
        while q.empty():
            await q._ready.wait()

    def drain(self) -> list[Any]:
        q = self._sub.queue
        now = time.monotonic()
        return [q.get_nowait(now) for _ in range(len(q._q))]

    @property
    def dropped(self) -> int:
        return self._sub.dropped

    @property
    def dropped_units(self) -> int:
        return self._sub.dropped_units

    def close(self) -> None:
        self._bus._unsubscribe(self.topic, self._sub)

    async def __aiter__(self) -> AsyncIterator[Any]:
        try:
            while True:
                yield await self._sub.queue.get()
        finally:
            self.close()
