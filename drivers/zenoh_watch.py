"""The station side of the smartwatch link over Zenoh.

`WatchLink` subscribes to every watch's IMU batches, liveliness token and profile, and turns them into
fusion.types: `ImuBatch` (decoded, de-duplicated, in sequence order), `WatchStatus` (online/offline
from liveliness, late joiners included through liveliness history) and `WatchProfile` (personal
fields only with the wearer's consent). It also publishes the station's tags. Bad payloads are
counted per kind and dropped, with one log line per kind; nothing a watch sends can stop the link.

The link subscribes to a watch's IMU key when the watch's liveliness token appears (one exact
subscriber per watch: far cheaper in Zenoh than a wildcard once there are many watches);
`subscribe="wildcard"` hears token-less watches too.

IMU payloads are decoded in windows (`window_s`, 0.1 s), not one by one. With `receive="channel"`
(the default) each watch's subscriber queues inside Zenoh (a FIFO channel: no Python call per
message; a full channel blocks Zenoh's receiving thread, i.e. back-pressure on the whole session,
nothing lost) and the link's decoder thread pulls every channel each window, a bounded number of
batches per watch and per window (a backlog drains as a run of windows, each delivered at once).
With `receive="callback"` (always for the wildcard subscriber) Zenoh's callback files each payload
in an inbox bounded by `inbox_bytes` (what does not fit is counted as `dropped_overload`, never
silently lost), and the callback that finds the window due decodes the whole inbox. zenoh-python
runs each subscriber's Python callback on a thread of its own, so with one subscriber per watch
the callback path costs a thread per watch and a GIL hand-off per message (measured in
docs/zenoh.md, "Ingest cost").
Each window is decoded with numpy over all its payloads at once (watch_protocol.decode_imu_many).
With `merge=True` (the station's choice) one watch's consecutive batches of a window are
delivered as one ImuBatch (the bus's merge rule: the first's seq and start time, every sample in
order), sliced from the window's array without an object per wire batch, so what follows handles
one object per watch and window instead of one per message; `counts["delivered"]` still counts
wire batches.

Events go to listeners, called on the link's threads (its decoder, Zenoh's for liveliness and
profiles) with the link's lock held: a listener must be quick and never block (put on a queue,
`loop.call_soon_threadsafe`). `add_many_listener` hands over a window's events in one call.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, Union

import numpy as np

from drivers import watch_protocol as wp
from drivers.wire import ProtocolError
from drivers.zenoh_session import undeclare_all
from fusion.types import ImuBatch, Tag, WatchProfile, WatchStatus

log = logging.getLogger("drivers.zenoh_watch")

WatchEvent = Union[ImuBatch, WatchStatus, WatchProfile]
Listener = Callable[[WatchEvent], None]
_SEQ_MOD = 1 << 32
RESTART_JUMP = 10_000  # a seq this far behind (or ahead of) the expected one is a restarted app


@dataclass
class _WatchSeq:
    """Per-watch sequence state: what comes next, what waits for a gap to fill."""

    next: int | None = None
    pending: dict[int, ImuBatch] = field(default_factory=dict)
    gap_since_s: float | None = None
    recent: deque = field(default_factory=lambda: deque(maxlen=64))


def _seq_delta(seq: int, ref: int) -> int:
    """seq - ref on the 32-bit circle, in [-2**31, 2**31)."""
    return (seq - ref + (1 << 31)) % _SEQ_MOD - (1 << 31)


class WatchLink:
    def __init__(self, session: Any, *, station_id: str = "gcs1", clock: Callable[[], float] | None = None,
                 fetch_profiles: bool = True, reorder_window: int = 8, hold_s: float = 0.3,
                 silence_s: float = 3.0, profile_timeout_s: float = 2.0, profile_tries: int = 3,
                 subscribe: str = "per_watch", merge: bool = False, window_s: float = 0.1,
                 inbox_bytes: int = 64 * 2 ** 20, receive: str = "channel") -> None:
        if receive not in ("callback", "channel"):
            raise ValueError(f"receive '{receive}' is not one of callback, channel")
        self.receive = receive
        if subscribe not in ("per_watch", "wildcard"):
            raise ValueError(f"subscribe '{subscribe}' is not one of per_watch, wildcard")
        self.subscribe = subscribe
        self._imu_subs: dict[str, Any] = {}
        self.session = session
        self.station_id = station_id
        self.clock = clock or time.monotonic
        self.fetch_profiles = fetch_profiles
        self.reorder_window = reorder_window
        self.hold_s = hold_s
        self.silence_s = silence_s
        self.profile_timeout_s = profile_timeout_s
        self.profile_tries = profile_tries
        self._statuses: dict[str, WatchStatus] = {}  # as of the last change; last_seen kept apart
        self._last_seen: dict[str, float] = {}
        self.profiles: dict[str, WatchProfile] = {}
        self.counts: Counter[str] = Counter()  # received, delivered, duplicate, late, lost, restart, ...
        self.errors: Counter[str] = Counter()  # per ProtocolError kind (+ id_mismatch, bad_key)
        self._alive: set[str] = set()  # watches whose liveliness token is up
        self._tokened: set[str] = set()  # watches that ever declared a token
        self._seq: dict[str, _WatchSeq] = {}
        self._key_ids: dict[str, str | None] = {}
        self._listeners: list[Listener] = []
        self._many_listeners: list[Callable[[list[WatchEvent]], None]] = []
        self._window_events: list[WatchEvent] | None = None  # a window's events, for _many_listeners
        self._lock = threading.RLock()
        self._logged: set[str] = set()
        self._handles: list[Any] = []
        self._tags_pub: Any = None
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="watch-profile")
        self._closed = False
        self.merge = merge
        self.window_s = float(window_s)
        self.inbox_bytes = int(inbox_bytes)
        self._inbox: list[tuple[str, bytes, float]] = []
        self._inbox_size = 0
        self._inbox_overflow = 0
        self._inbox_lock = threading.Lock()
        self._stop_decoding = threading.Event()
        self._drain_lock = threading.Lock()  # one window decoded at a time, in arrival order
        self._last_drain_s = -1e18
        self._window: dict[str, list[ImuBatch]] | None = None  # batches of the window being decoded (merge)
        self._decoder: threading.Thread | None = None
        self._pull_from = 0  # the watch the next pull starts with (fair when a window's budget runs out)

    # ------------------------------------------------------------ lifecycle

    def start(self) -> "WatchLink":
        s = self.session
        # Per-watch IMU subscribers by default, declared when a watch's token appears: with a wildcard
        # subscriber, Zenoh 1.10 spends several times more per message once 1000 tokens live next to
        # the data keys than with exact ones (docs/zenoh.md). "wildcard" also hears watches that hold no token.
        self._handles = [
            *([s.declare_subscriber(wp.IMU_ALL, self._on_imu)] if self.subscribe == "wildcard" else []),
            s.declare_subscriber("aerotag/watch/*/profile", self._on_profile_put),
            s.liveliness().declare_subscriber(wp.ALIVE_ALL, self._on_alive, history=True),
        ]
        self._tags_pub = s.declare_publisher(wp.TAGS_KEY.format(station_id=self.station_id))
        self._decoder = threading.Thread(target=self._decode_loop, name="watch-decode", daemon=True)
        self._decoder.start()
        return self

    def close(self) -> None:
        with self._lock:
            self._closed = True
        self._stop_decoding.set()  # before undeclaring: the decoder pulls from the subscribers
        if self._decoder is not None and self._decoder is not threading.current_thread():
            self._decoder.join(timeout=2.0)
        subs = [h for h in self._imu_subs.values() if h is not None]
        self._imu_subs = {}
        undeclare_all([*self._handles, *subs, self._tags_pub])
        self._handles, self._tags_pub = [], None
        self._pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> "WatchLink":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def statuses(self) -> dict[str, WatchStatus]:
        """Every watch seen, with when it was last heard from (station clock)."""
        with self._lock:
            out = {}
            for wid, st in self._statuses.items():
                seen = self._last_seen.get(wid, st.last_seen_s)
                out[wid] = st if seen <= st.last_seen_s else replace(st, last_seen_s=seen)
            return out

    def add_listener(self, fn: Listener) -> None:
        with self._lock:
            self._listeners.append(fn)

    def add_many_listener(self, fn: Callable[[list[WatchEvent]], None]) -> None:
        """fn(events) with a decode window's events at once, in order (and any event outside a window
        alone in its list): one call per window instead of one per event."""
        with self._lock:
            self._many_listeners.append(fn)

    @property
    def stats(self) -> dict[str, Any]:
        with self._lock:
            return {**self.counts, "errors": dict(self.errors),
                    "online": sum(1 for st in self._statuses.values() if st.online),
                    "subscribed": sum(1 for h in self._imu_subs.values() if h is not None),
                    "known": len(self._statuses)}

    # ------------------------------------------------------------ outgoing

    def publish_tags(self, t_s: float, tags: list[Tag]) -> None:
        if self._tags_pub is not None:
            self._tags_pub.put(wp.encode_tags(self.station_id, t_s, tags))

    def refresh_profile(self, watch_id: str) -> None:
        """Ask a watch for its profile again (e.g. after the operator asked for it)."""
        if self.fetch_profiles and not self._closed:
            self._pool.submit(self._fetch_profile, watch_id)

    # ------------------------------------------------------------ incoming

    def _emit(self, item: WatchEvent) -> None:
        for fn in self._listeners:
            try:
                fn(item)
            except Exception:
                log.exception("watch link listener failed")
        if self._many_listeners:
            if self._window_events is not None:
                self._window_events.append(item)
            else:
                self._emit_many([item])

    def _emit_many(self, items: list[WatchEvent]) -> None:
        for fn in self._many_listeners:
            try:
                fn(items)
            except Exception:
                log.exception("watch link listener failed")

    def _bad(self, kind: str, watch_id: str | None, message: str) -> None:
        self.errors[kind] += 1
        if kind not in self._logged:
            self._logged.add(kind)
            log.warning("dropping %s payload from watch %s: %s (further ones are counted, not logged)",
                        kind, watch_id or "?", message)

    def _on_imu(self, sample: Any) -> None:
        """On Zenoh's thread: file the payload, nothing more (the decoder thread does the rest)."""
        now = self.clock()
        payload = sample.payload.to_bytes()
        key = str(sample.key_expr)
        with self._inbox_lock:
            if self._inbox_size + len(payload) > self.inbox_bytes:
                self._inbox_overflow += 1
                return
            self._inbox.append((key, payload, now))
            self._inbox_size += len(payload)
            due = now - self._last_drain_s >= self.window_s
        # the window is due: this thread decodes it (one at a time; the others just file), so the
        # work runs on Zenoh's threads and gets their share of a busy machine's CPU
        if due and self._drain_lock.acquire(blocking=False):
            try:
                self._drain_window()
            except Exception:  # noqa: BLE001  never raise into Zenoh
                log.exception("watch link: decoding a window of IMU batches failed")
            finally:
                self._drain_lock.release()

    def _decode_loop(self) -> None:
        """Pulls the channels every `window_s` (the channel path) and drains what a quiet link leaves
        in the inbox; with a backlog, window after window without waiting."""
        while not self._stop_decoding.wait(self.window_s):
            try:
                while self.drain() and not self._stop_decoding.is_set():
                    pass
            except Exception:  # noqa: BLE001  the link must outlive any one bad window
                log.exception("watch link: decoding a window of IMU batches failed")

    def drain(self) -> bool:
        """Decode and deliver what waits now (the link does it every `window_s` by itself). True when
        the channels hold more than one window takes (a backlog): call again."""
        with self._drain_lock:
            return self._drain_window()

    def _drain_window(self) -> bool:
        with self._inbox_lock:
            items, self._inbox = self._inbox, []
            overflow, self._inbox_overflow = self._inbox_overflow, 0
            self._inbox_size = 0
            self._last_drain_s = self.clock()
        ids: list[str] = []
        payloads: list[bytes] = []
        arrivals: list[float] = []
        for key, payload, now in items:
            key_id = self._key_id(key)
            if key_id is None:
                self._bad("bad_key", None, f"key {key!r}")
                continue
            ids.append(key_id)
            payloads.append(payload)
            arrivals.append(now)
        pulled, more = self._pull_channels(ids, payloads, arrivals) if self.receive == "channel" else (0, False)
        if not items and not pulled and not overflow:
            return False
        with self._lock:
            if self._closed:
                return False
            self.counts["received"] += len(items) + pulled + overflow
            if overflow:
                self.counts["dropped_overload"] += overflow
                if "overload" not in self._logged:
                    self._logged.add("overload")
                    log.warning("watch link: the inbox is full (%d bytes): IMU batches are dropped and "
                                "counted (stats dropped_overload); the station cannot keep up", self.inbox_bytes)
            self._window = {} if self.merge else None
            self._window_events = [] if self._many_listeners else None
            try:
                self._ingest(ids, payloads, arrivals)
            finally:
                self._emit_window()
                events, self._window_events = self._window_events, None
                if events:
                    self._emit_many(events)
        return more

    def _pull_channels(self, ids: list[str], payloads: list[bytes], arrivals: list[float]) -> tuple[int, bool]:
        """Append what Zenoh queued per watch since the last window: (how many, whether more waits).

        A window takes at most PULL_PER_WATCH batches of a watch and PULL_PER_WINDOW in all (or
        `inbox_bytes`), starting where the last one stopped: a backlog drains as a run of bounded
        windows, each delivered as it is decoded, every watch served in turn, instead of one window
        so long that nothing is delivered until it ends. What is not taken stays queued in Zenoh
        (back-pressure to the watches, nothing lost). Arrival is stamped at the pull (to within
        `window_s`: the matcher's arrival-based clock estimate is coarse anyway)."""
        now = self.clock()
        # list() copies at once: Zenoh's liveliness callbacks add subscribers while this runs
        subs = [(wid, sub) for wid, sub in list(self._imu_subs.items()) if sub is not None]
        if not subs:
            return 0, False
        first = self._pull_from % len(subs)
        size = 0
        start = len(payloads)
        more = False
        for j in range(len(subs)):
            wid, sub = subs[(first + j) % len(subs)]
            recv = sub.try_recv
            for _ in range(PULL_PER_WATCH):
                smp = recv()
                if smp is None:
                    break
                payload = smp.payload.to_bytes()
                ids.append(wid)
                payloads.append(payload)
                size += len(payload)
            else:
                more = True  # this watch has more queued
            if size > self.inbox_bytes or len(payloads) - start >= PULL_PER_WINDOW:
                more = True
                self._pull_from = first + j + 1
                break
        pulled = len(payloads) - start
        arrivals.extend([now] * pulled)
        return pulled, more

    def _key_id(self, key: str) -> str | None:
        key_id = self._key_ids.get(key, "")
        if key_id == "":
            key_id = self._key_ids[key] = wp.watch_id_from_key(key)
            if len(self._key_ids) > 100_000:  # someone sprays keys: forget them
                self._key_ids.clear()
        return key_id

    def _ingest(self, ids: list[str], payloads: list[bytes], arrivals: list[float]) -> None:
        groups, rejected = wp.decode_imu_many(payloads, ids)
        for i in rejected:  # one by one, for decode_imu to say what is wrong
            self._ingest_one(ids[i], payloads[i], arrivals[i])
        if self.merge:
            # a watch whose layout changed within the window (its rows in two groups) goes row by row
            mixed: set[str] = set()
            if len(groups) > 1:
                seen: set[str] = set()
                for g in groups:
                    mine = {ids[i] for i in g.index.tolist()}
                    mixed |= mine & seen
                    seen |= mine
            rows = [row for g in groups for row in self._ingest_runs(g, ids, arrivals, mixed)]
        else:
            rows = [(i, g, r) for g in groups for r, i in enumerate(g.index.tolist())]
        if len(groups) > 1:
            rows.sort(key=lambda x: x[0])  # arrival order, as one by one
        self._ingest_rows(rows, ids, arrivals)

    def _ingest_rows(self, rows: list[tuple[int, wp.ImuRows, int]], ids: list[str], arrivals: list[float]) -> None:
        """Row by row: status, sequence, delivery of one wire batch at a time."""
        seq_state, counts = self._seq, self.counts
        for i, g, r in rows:
            wid, now = ids[i], arrivals[i]
            self._see(wid, now, battery_pct=float(g.battery_pct[r]))
            batch = _batch_of(wid, (g, r), now)
            st = seq_state.get(wid)
            if st is None:
                st = seq_state[wid] = _WatchSeq()
            if st.next == batch.seq and not st.pending:  # the usual case, _sequence's d == 0 without gaps
                st.recent.append(batch.seq)
                st.next = (batch.seq + 1) % _SEQ_MOD
                counts["delivered"] += 1
                self._out(batch)
            else:
                self._sequence(wid, batch, now)

    def _ingest_runs(self, g: wp.ImuRows, ids: list[str], arrivals: list[float],
                     mixed: set[str]) -> list[tuple[int, wp.ImuRows, int]]:
        """The merged delivery of one window's rows of one layout, per watch rather than per wire
        batch: each watch's rows that simply continue it (online, the expected seq next, nothing
        pending, contiguous in time, as `_continues` merges) become ImuBatches sliced from one array
        without a per-batch object. Returns the other rows (and those of `mixed` watches), for
        `_ingest_rows`."""
        index = g.index.tolist()
        runs: dict[str, list[int]] = {}
        for r, i in enumerate(index):
            runs.setdefault(ids[i], []).append(r)
        lens = [len(v) for v in runs.values()]
        m = len(index)
        order = np.fromiter((r for v in runs.values() for r in v), np.int64, m)
        starts = np.cumsum([0, *lens[:-1]])
        pos = np.arange(m) - np.repeat(starts, lens)  # place in the watch's run
        head = np.arange(m) - pos % MAX_MERGE  # first row of its merged batch
        seq, t, rate = g.seq[order], g.t_watch_s[order], g.rate_hz[order]
        n = g.samples.shape[1]
        with np.errstate(invalid="ignore"):
            fits = (((seq - np.repeat(seq[starts], lens)) % _SEQ_MOD == pos) & (rate == rate[head])
                    & (np.abs((t - t[head]) * rate[head] - (pos % MAX_MERGE) * n) < 0.5 * n))
        run_fits = (np.add.reduceat(~fits, starts) == 0).tolist()
        samples = g.samples[order]
        battery = g.battery_pct[order].tolist()
        arrival = [arrivals[index[r]] for r in order.tolist()]
        seq_l = seq.tolist()
        seq_state, statuses, counts = self._seq, self._statuses, self.counts
        mag = samples.shape[2] == 9
        slow: list[tuple[int, wp.ImuRows, int]] = []
        for (wid, rows), start, length, ok in zip(runs.items(), starts.tolist(), lens, run_fits):
            st, status = seq_state.get(wid), statuses.get(wid)
            if not (ok and st is not None and st.next == seq_l[start] and not st.pending
                    and status is not None and status.online and wid not in mixed):
                slow.extend((index[r], g, r) for r in rows)
                continue
            end = start + length
            for a in range(start, end, MAX_MERGE):
                b = min(a + MAX_MERGE, end)
                s = samples[a:b].reshape(-1, samples.shape[2])
                self._emit(ImuBatch(wid, seq_l[a], float(t[a]), float(rate[a]), s[:, 0:3], s[:, 3:6],
                                    s[:, 6:9] if mag else None, arrival[b - 1], battery[b - 1]))
            st.recent.extend(seq_l[start:end])
            st.next = (seq_l[end - 1] + 1) % _SEQ_MOD
            counts["delivered"] += length
            bat = battery[end - 1]
            if bat == bat and bat != status.battery_pct:
                statuses[wid] = WatchStatus(wid, True, arrival[end - 1], bat)
            else:
                self._last_seen[wid] = arrival[end - 1]
        return slow

    def _ingest_one(self, key_id: str, payload: bytes, now: float) -> None:
        try:
            batch = wp.decode_imu(payload, arrival_s=now)
        except ProtocolError as e:
            self._bad(e.kind, key_id, str(e))
            return
        if batch.watch_id != key_id:
            self._bad("id_mismatch", key_id, f"payload says {batch.watch_id!r}")
            return
        self._see(key_id, now, battery_pct=batch.battery_pct)
        self._sequence(key_id, batch, now)

    def _out(self, batch: ImuBatch) -> None:
        if self._window is None:
            self._emit(batch)
        else:
            self._window.setdefault(batch.watch_id, []).append(batch)

    def _emit_window(self) -> None:
        """Each watch's batches of the window, merged into contiguous runs."""
        window, self._window = self._window or {}, None
        for batches in window.values():
            run = [batches[0]]
            units = batches[0].n
            for b in batches[1:]:
                if len(run) < MAX_MERGE and _continues(run[0], units, b):
                    run.append(b)
                    units += b.n
                else:
                    self._emit(_merged(run))
                    run, units = [b], b.n
            self._emit(_merged(run))

    def _see(self, watch_id: str, now: float, *, battery_pct: float = float("nan"), alive: bool | None = None) -> None:
        """Update a watch's status; emit a WatchStatus when it comes online or goes offline."""
        old = self._statuses.get(watch_id)
        if alive is None and old is not None and old.online:  # the common case: one more batch
            if battery_pct == battery_pct and battery_pct != old.battery_pct:
                self._statuses[watch_id] = WatchStatus(watch_id, True, now, battery_pct)
            else:
                self._last_seen[watch_id] = now
            return
        if alive is None:  # data: watches with a token are online by their token alone
            online = old is None or old.online or watch_id not in self._tokened
        else:
            online = alive
        battery = battery_pct if battery_pct == battery_pct else (old.battery_pct if old else float("nan"))
        new = WatchStatus(watch_id=watch_id, online=online, last_seen_s=now, battery_pct=battery)
        self._statuses[watch_id] = new
        if old is None or old.online != online:
            self.counts["went_online" if online else "went_offline"] += 1
            self._emit(new)
            if online and self.fetch_profiles:
                self._pool.submit(self._fetch_profile, watch_id)

    def _sequence(self, wid: str, batch: ImuBatch, now: float) -> None:
        st = self._seq.get(wid)
        if st is None:
            st = self._seq[wid] = _WatchSeq()
        if st.next is None:
            st.next = batch.seq
        d = _seq_delta(batch.seq, st.next)
        if abs(d) > RESTART_JUMP:  # the app restarted (or its counter jumped): start over
            self.counts["restart"] += 1
            self._flush(wid, st)
            st.next, d = batch.seq, 0
        if d < 0:
            self.counts["duplicate" if batch.seq in st.recent else "late"] += 1
            return
        if d == 0:
            self._deliver(st, batch)
            while st.next in st.pending:
                self._deliver(st, st.pending.pop(st.next))
            if not st.pending:
                st.gap_since_s = None
            return
        if batch.seq in st.pending:
            self.counts["duplicate"] += 1
            return
        st.pending[batch.seq] = batch
        if st.gap_since_s is None:
            st.gap_since_s = now
        if len(st.pending) > self.reorder_window or now - st.gap_since_s >= self.hold_s:
            self._flush(wid, st)

    def _deliver(self, st: _WatchSeq, batch: ImuBatch) -> None:
        st.recent.append(batch.seq)
        st.next = (batch.seq + 1) % _SEQ_MOD
        self.counts["delivered"] += 1
        self._out(batch)

    def _flush(self, wid: str, st: _WatchSeq) -> None:
        """Give up waiting for a gap: deliver what is pending in order, counting what never came."""
        for seq in sorted(st.pending, key=lambda s: _seq_delta(s, st.next or 0)):
            gap = _seq_delta(seq, st.next) if st.next is not None else 0
            if gap > 0:
                self.counts["lost"] += gap
            self._deliver(st, st.pending.pop(seq))
        st.gap_since_s = None

    def poll(self, now_s: float | None = None) -> None:
        """Release batches held for a gap longer than `hold_s`; mark token-less silent watches offline.
        Call it a few times a second."""
        now = self.clock() if now_s is None else now_s
        with self._lock:
            for wid, st in self._seq.items():
                if st.pending and st.gap_since_s is not None and now - st.gap_since_s >= self.hold_s:
                    self._flush(wid, st)
            for wid, status in list(self.statuses.items()):
                if status.online and wid not in self._alive and now - status.last_seen_s > self.silence_s:
                    self._see(wid, status.last_seen_s, alive=False)

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        now = self.clock()
        key_id = wp.watch_id_from_key(str(sample.key_expr))
        with self._lock:
            if self._closed:
                return
            if key_id is None:
                self._bad("bad_key", None, f"liveliness key {str(sample.key_expr)!r}")
                return
            up = sample.kind == zenoh.SampleKind.PUT
            subscribe = up and self.subscribe == "per_watch" and key_id not in self._imu_subs
            if subscribe:
                self._imu_subs[key_id] = None
            if up:
                self._alive.add(key_id)
                self._tokened.add(key_id)
                st = self._seq.pop(key_id, None)  # a new app run may restart its seq
                if st is not None and st.pending:
                    self._flush(key_id, st)
            else:
                self._alive.discard(key_id)
            self._see(key_id, now, alive=up)
        if subscribe:  # at once (the watch publishes right after its token), outside our lock
            self._subscribe_imu(key_id)

    def _subscribe_imu(self, watch_id: str) -> None:
        try:
            if self.receive == "channel":  # Zenoh queues without Python; the decoder pulls each window
                import zenoh

                handler: Any = zenoh.handlers.FifoChannel(CHANNEL_BATCHES)
            else:
                handler = self._on_imu
            sub = self.session.declare_subscriber(wp.IMU_KEY.format(watch_id=watch_id), handler)
        except Exception as e:  # the session closing under us
            log.debug("cannot subscribe to %s: %s", watch_id, e)
            return
        with self._lock:
            if self._closed:
                sub.undeclare()
            else:
                self._imu_subs[watch_id] = sub

    # ------------------------------------------------------------ profiles

    def _fetch_profile(self, watch_id: str) -> None:
        key = wp.PROFILE_KEY.format(watch_id=watch_id)
        for attempt in range(self.profile_tries):
            if self._closed:
                return
            try:
                replies = self.session.get(key, timeout=self.profile_timeout_s)
                for reply in replies:
                    if reply.ok is None:
                        continue
                    self._accept_profile(watch_id, reply.ok.payload.to_bytes())
                    return
            except Exception as e:  # the session closing under us, a watch answering garbage
                if self._closed:
                    return
                log.debug("profile query for %s failed: %s", watch_id, e)
            with self._lock:
                self.counts["profile_retry"] += 1
            time.sleep(min(0.5 * (attempt + 1), 2.0))
        with self._lock:
            self.counts["profile_unanswered"] += 1
        log.warning("watch %s did not answer its profile query", watch_id)

    def _on_profile_put(self, sample: Any) -> None:
        """A watch may push its profile when the wearer changes consent."""
        key_id = wp.watch_id_from_key(str(sample.key_expr))
        if key_id is not None:
            self._accept_profile(key_id, sample.payload.to_bytes())

    def _accept_profile(self, watch_id: str, payload: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            try:
                profile = wp.decode_profile(payload, expected_id=watch_id)
            except ProtocolError as e:
                self._bad(f"profile_{e.kind}", watch_id, str(e))
                return
            if self.profiles.get(watch_id) != profile:
                self.profiles[watch_id] = profile
                self.counts["profiles"] += 1
                self._emit(profile)


ImuRowsRef = tuple[wp.ImuRows, int]  # (decoded rows, row)


def _batch_of(wid: str, ref: ImuRowsRef, arrival_s: float) -> ImuBatch:
    g, r = ref
    s = g.samples[r]
    return ImuBatch(wid, int(g.seq[r]), float(g.t_watch_s[r]), float(g.rate_hz[r]), s[:, 0:3], s[:, 3:6],
                    s[:, 6:9] if s.shape[1] == 9 else None, arrival_s, float(g.battery_pct[r]))


def _continues(first: ImuBatch, queued_n: int, b: ImuBatch) -> bool:
    """The bus's merge rule (gcs.bus._imu_can_merge): same rate and sensors, and b starts where the
    run's next sample would be, within half b's length (a lost batch's gap does not pass)."""
    if b.rate_hz != first.rate_hz or (b.mag_ut is None) != (first.mag_ut is None):
        return False
    return abs((b.t_watch_s - first.t_watch_s) * first.rate_hz - queued_n) < 0.5 * b.n


def _merged(run: list[ImuBatch]) -> ImuBatch:
    if len(run) == 1:
        return run[0]
    first, last = run[0], run[-1]
    mag = None if first.mag_ut is None else np.concatenate([b.mag_ut for b in run])
    return ImuBatch(first.watch_id, first.seq, first.t_watch_s, first.rate_hz,
                    np.concatenate([b.acc_m_s2 for b in run]), np.concatenate([b.gyro_rad_s for b in run]),
                    mag, last.arrival_s, last.battery_pct)


# receive="channel": batches Zenoh holds per watch (25 s of a watch's 10 batches/s). A full FIFO
# channel blocks Zenoh's receiving thread (back-pressure to the watches' publishers, nothing lost
# here), so it is sized for a stall of the station, not for steady state.
CHANNEL_BATCHES = 256
PULL_PER_WATCH = 16  # a watch's batches taken in one window at most (1.6 s of a 10 Hz watch)
PULL_PER_WINDOW = 4096  # batches decoded in one window at most (~0.4 s of 1000 watches)
MAX_MERGE = 10  # batches in one merged ImuBatch at most (the bus's max_merge)


def with_arrival(batch: ImuBatch, arrival_s: float) -> ImuBatch:
    """The same batch stamped on another clock (the station's, when the link used its own)."""
    return replace(batch, arrival_s=arrival_s)
