"""From the watch link's threads to the event loop: one wake-up per burst, bounded by bytes.

While the loop is busy, a watch's IMU batches wait here merged per watch by the bus's rule
(gcs.bus.IMU_COALESCING: contiguous batches of one watch become one, `max_merge` at most), so the
backlog stays near one entry per watch however long the loop stalls. Past `max_bytes` a new batch is
dropped and counted (batches and samples); `dropped()` reports it so the stage can alert the pilot.
Status and profile events are never dropped (few, small) and keep their order with their watch's data.
"""
from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Iterable
from typing import Any

from fusion.types import ImuBatch
from gcs.bus import IMU_COALESCING, Coalescing


class _Imu:
    __slots__ = ("items", "units")

    def __init__(self, item: ImuBatch, units: int) -> None:
        self.items, self.units = [item], units


class Handoff:
    def __init__(self, loop: asyncio.AbstractEventLoop, deliver: Callable[[Any], None], *,
                 max_bytes: int = 64 * 2 ** 20, coalescing: Coalescing = IMU_COALESCING) -> None:
        self.loop, self.deliver, self.max_bytes, self.co = loop, deliver, int(max_bytes), coalescing
        self._lock = threading.Lock()
        self._entries: list[Any] = []
        self._tail: dict[str, _Imu] = {}
        self._scheduled = False
        self.bytes = 0
        # items_max: entries handed over at once (merged); batches_max: the batches they held
        self.stats = {"flushes": 0, "items_max": 0, "batches_max": 0, "bytes_max": 0, "merged": 0,
                      "dropped_items": 0, "dropped_samples": 0}

    def put(self, item: Any) -> None:
        """From any thread."""
        self.put_many((item,))

    def put_many(self, items: Iterable[Any]) -> None:
        """From any thread: items in order, under one lock and at most one loop wake-up."""
        with self._lock:
            for item in items:
                self._file(item)
            if self._scheduled:
                return
            self._scheduled = True
        self.loop.call_soon_threadsafe(self.flush)

    def _file(self, item: Any) -> None:
        """Queue one item; the caller holds the lock."""
        if isinstance(item, ImuBatch):
            cost = self.co.cost(item)
            if self.bytes + cost > self.max_bytes:
                self.stats["dropped_items"] += 1
                self.stats["dropped_samples"] += self.co.units(item)
            else:
                self.bytes += cost
                tail = self._tail.get(item.watch_id)
                if (tail is not None and len(tail.items) < self.co.max_merge
                        and self.co.can_merge(tail.items[0], tail.units, item)):
                    tail.items.append(item)
                    tail.units += self.co.units(item)
                    self.stats["merged"] += 1
                else:
                    entry = self._tail[item.watch_id] = _Imu(item, self.co.units(item))
                    self._entries.append(entry)
        else:
            # later data of this watch must not merge into an entry queued before this event
            self._tail.pop(getattr(item, "watch_id", None), None)
            self._entries.append(item)

    def flush(self) -> None:
        """On the loop: hand over everything queued, merged."""
        with self._lock:
            entries, self._entries = self._entries, []
            self._tail.clear()
            self.stats["flushes"] += 1
            self.stats["items_max"] = max(self.stats["items_max"], len(entries))
            batches = sum(len(e.items) if isinstance(e, _Imu) else 1 for e in entries)
            self.stats["batches_max"] = max(self.stats["batches_max"], batches)
            self.stats["bytes_max"] = max(self.stats["bytes_max"], self.bytes)
            self.bytes = 0
            self._scheduled = False
        for e in entries:
            if isinstance(e, _Imu):
                self.deliver(e.items[0] if len(e.items) == 1 else self.co.merge(e.items))
            else:
                self.deliver(e)

    def dropped(self) -> tuple[int, int]:
        """(batches, samples) dropped so far."""
        with self._lock:
            return self.stats["dropped_items"], self.stats["dropped_samples"]
