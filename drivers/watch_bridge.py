"""A phone or watch sensor app as an AeroTag watch: readings in, IMU batches out on the Zenoh protocol.

Three sources feed one `Resampler`:
  - `read_csv`: a recorded CSV (our columns, phyphox's export, or a Sensor Logger export folder);
  - `PhyphoxSource`: phyphox's remote-access REST interface (`/get`, `/time`, `/control`), polled;
  - `SensorLoggerReceiver`: an HTTP endpoint on 127.0.0.1 that Sensor Logger's "HTTP Push" POSTs to.
Each source translates its app's units and clock at the border into `Readings` (seconds, m/s^2 including
gravity, rad/s, microtesla); the `Resampler` puts acc, gyro and mag, which apps sample on separate
timelines, onto one steady grid and never interpolates across a gap; `WatchPublisher` declares the
profile queryable, the liveliness token and the IMU publisher as a watch app does (docs/protocol.md) and
puts `ImuBatch`es through `drivers.watch_protocol.encode_imu`.

Bad input is counted per kind, logged once per kind, and dropped: nothing malformed is ever sent.
"""
from __future__ import annotations

import csv
import json
import logging
import math
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np

from drivers import watch_protocol as wp
from drivers.zenoh_session import undeclare_all
from fusion.types import ImuBatch, WatchProfile

log = logging.getLogger("aerotag.watch_bridge")

G_M_S2 = 9.80665
CHANNELS = ("acc", "gyro", "mag")
ACC_UNITS = {"m/s2": 1.0, "m/s^2": 1.0, "m/s²": 1.0, "g": G_M_S2}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "°/s": math.pi / 180.0}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
# A resting or walking wearer's mean |specific force| is g; far from it the unit (or the sensor: an
# acceleration *without* gravity) is wrong, and the posture models would be fed nonsense.
GRAVITY_BAND_M_S2 = (6.0, 14.0)
UNMATCHED_S = 10.0  # readings kept of one channel while another has none
CHECK_SPAN_S = 1.5  # seconds of acceleration the unit check looks at before anything is sent


class BridgeError(ValueError):
    """Input the bridge cannot turn into a watch stream; the message says what and how to fix it."""


class Problems:
    """Per-kind counts of dropped input, each kind logged once (a stream of bad readings is one line)."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()

    def __call__(self, kind: str, message: str, n: int = 1) -> None:
        with self._lock:
            first = kind not in self.counts
            self.counts[kind] += n
        if first:
            log.warning("%s: %s: %s (further ones are counted, not logged)", self.source, kind, message)


@dataclass(frozen=True, slots=True)
class Readings:
    """One channel's readings: t_s (n,) on the source's clock mapped to seconds, values (n, 3) in SI units."""

    channel: str  # acc (m/s^2 incl. gravity), gyro (rad/s), mag (uT)
    t_s: np.ndarray
    values: np.ndarray


def _clean(channel: str, t_s: Any, values: Any, problems: Problems) -> Readings | None:
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    v = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    ok = np.isfinite(t) & np.isfinite(v).all(axis=1)
    if not ok.all():
        bad = int((~ok).sum())
        problems("bad_value", f"{bad} {channel} readings with a missing or non-finite value", bad)
        t, v = t[ok], v[ok]
    return Readings(channel, t, v) if len(t) else None


# ---------------------------------------------------------------- resampling


class Resampler:
    """Readings of acc, gyro (and optionally mag) -> samples on one steady grid at `rate_hz`.

    A grid point is emitted once every channel has a reading at or after it; its value is the linear
    interpolation between the channel's readings around it. Where two consecutive readings of a
    channel are more than `max_gap_s` apart, nothing inside is invented: the run ends, and the grid
    starts again at the next time every channel has data. Readings that go back in time are dropped.
    """

    def __init__(self, rate_hz: float = 50.0, *, use_mag: bool = False, max_gap_s: float = 0.25,
                 problems: Problems | None = None) -> None:
        if not 0 < rate_hz <= wp.MAX_RATE_HZ:
            raise BridgeError(f"rate {rate_hz} Hz outside (0, {wp.MAX_RATE_HZ:g}]")
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.channels = ("acc", "gyro", "mag") if use_mag else ("acc", "gyro")
        self.max_gap_s = float(max_gap_s)
        self.problems = problems or Problems("resampler")
        self._t = {c: np.empty(0) for c in self.channels}
        self._v = {c: np.empty((0, 3)) for c in self.channels}
        self._next: float | None = None  # next grid time; None = start a run when all channels have data
        # the next samples out begin a run: kept across calls, since a gap may be found in one call
        # and the first samples after it come out only in a later one
        self._run_starts = True
        self.runs = 0  # runs of steady samples started (1 + gaps)
        self._lock = threading.Lock()

    def add(self, readings: Readings | None) -> None:
        if readings is None or readings.channel not in self.channels:
            return
        c = readings.channel
        with self._lock:
            t, v = readings.t_s, readings.values
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
            if not len(t):
                return
            last = self._t[c][-1] if len(self._t[c]) else -math.inf
            keep = (t > last) & np.concatenate([[True], np.diff(t) > 0])  # sorted: drops repeats, old ones
            if not keep.all():
                self.problems("out_of_order", f"{int((~keep).sum())} {c} readings not after the previous one",
                              int((~keep).sum()))
                t, v = t[keep], v[keep]
            self._t[c] = np.concatenate([self._t[c], t])
            self._v[c] = np.concatenate([self._v[c], v])

    def take(self) -> list[tuple[float, np.ndarray, bool]]:
        """Samples ready now: [(t of the first, samples (n, 6 or 9), whether a new run starts here)]."""
        out: list[tuple[float, np.ndarray, bool]] = []
        with self._lock:
            while all(len(self._t[c]) >= 2 for c in self.channels):
                if self._next is None:
                    self._next = max(float(self._t[c][0]) for c in self.channels)
                    self._run_starts = True
                    self.runs += 1
                end = min(float(self._t[c][-1]) for c in self.channels)
                if self._next > end:
                    break
                n = int(math.floor((end - self._next) / self.dt + 1e-9)) + 1
                grid = self._next + self.dt * np.arange(n)
                right, ok = {}, np.ones(n, bool)
                for c in self.channels:
                    tc = self._t[c]
                    i = np.clip(np.searchsorted(tc, grid, side="right"), 1, len(tc) - 1)
                    right[c] = i
                    # A grid point on a reading needs no neighbour: it may sit right at a gap's edge.
                    ok &= ((tc[i] - tc[i - 1]) <= self.max_gap_s) | (grid == tc[i - 1]) | (grid == tc[i])
                k = n if ok.all() else int(np.argmin(ok))
                if k:
                    cols = []
                    for c in self.channels:
                        tc, vc, i = self._t[c], self._v[c], right[c][:k]
                        w = ((grid[:k] - tc[i - 1]) / (tc[i] - tc[i - 1]))[:, None]
                        cols.append(vc[i - 1] * (1 - w) + vc[i] * w)
                    out.append((float(grid[0]), np.hstack(cols), self._run_starts))
                    self._run_starts = False
                    self._next = float(grid[k - 1] + self.dt)
                if k == n:
                    break
                # A gap in some channel: nothing inside it is invented; a new run starts once every
                # channel has a reading again after it.
                self.problems("gap", f"a sensor went silent for more than {self.max_gap_s:g} s; the stream "
                                     "goes on after it as a new run (no samples invented)")
                restart = max(float(self._t[c][min(np.searchsorted(self._t[c], grid[k], side="left"),
                                                   len(self._t[c]) - 1)]) for c in self.channels)
                if restart <= grid[k]:  # cannot happen (the silent channel's next reading is later); never spin
                    self._next = float(grid[k])
                    break
                self._next = restart
                self._run_starts = True
                self.runs += 1
                self._trim(self._next)
            if self._next is not None:
                self._trim(self._next)
            self._forget_unmatched()
        return out

    def _forget_unmatched(self) -> None:
        """A channel that never comes (a source without a gyroscope) must not make the others pile up."""
        silent = [c for c in self.channels if len(self._t[c]) < 2]
        if not silent:
            return
        for c in self.channels:
            if len(self._t[c]) and self._t[c][-1] - self._t[c][0] > UNMATCHED_S:
                self.problems("missing_channel", f"{c} readings but no {', '.join(silent)} for "
                                                 f"{UNMATCHED_S:g} s: nothing can be sent without it")
                self._trim(self._t[c][-1] - UNMATCHED_S)

    def take_nothing_yet(self) -> None:
        """Waiting (for the unit check): bound what is kept, as `take` does."""
        with self._lock:
            self._forget_unmatched()

    def _trim(self, before: float) -> None:
        """Forget readings no longer needed: all but the last one at or before `before`."""
        for c in self.channels:
            k = max(0, int(np.searchsorted(self._t[c], before, side="right")) - 1)
            if k:
                self._t[c], self._v[c] = self._t[c][k:], self._v[c][k:]


# ---------------------------------------------------------------- publishing


class WatchPublisher:
    """One watch on a Zenoh session: profile queryable, then liveliness token, then IMU batches."""

    def __init__(self, session: Any, profile: WatchProfile, *, rate_hz: float, batch_n: int = 5) -> None:
        self.session = session
        self.profile = profile
        self.watch_id = wp.check_watch_id(profile.watch_id)
        self.rate_hz = float(rate_hz)
        self.batch_n = int(batch_n)
        self.seq = 0
        self.samples_sent = 0
        self._handles: tuple = ()
        self._pub = None

    def start(self) -> "WatchPublisher":
        import zenoh

        q = self.session.declare_queryable(wp.PROFILE_KEY.format(watch_id=self.watch_id), self._answer)
        self._pub = self.session.declare_publisher(wp.IMU_KEY.format(watch_id=self.watch_id),
                                                   congestion_control=zenoh.CongestionControl.BLOCK)
        token = self.session.liveliness().declare_token(wp.ALIVE_KEY.format(watch_id=self.watch_id))
        self._handles = (token, self._pub, q)
        return self

    def wait_for_station(self, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Wait until some station subscribes to this watch's IMU (it does once it sees the token), so
        that a recording replayed fast is not put into the void. False after `timeout_s`."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not (stop and stop.is_set()):
            if self._pub is not None and self._pub.matching_status.matching:
                return True
            time.sleep(0.02)
        return self._pub is not None and self._pub.matching_status.matching

    def _answer(self, query: Any) -> None:
        query.reply(wp.PROFILE_KEY.format(watch_id=self.watch_id), wp.encode_profile(self.profile))

    def publish_run(self, t0_s: float, samples: np.ndarray) -> int:
        """Put a run of steady samples as consecutive batches of `batch_n`; returns batches put."""
        k = samples.shape[1]
        put = 0
        for s in range(0, len(samples), self.batch_n):
            part = samples[s:s + self.batch_n].astype(np.float32)
            batch = ImuBatch(self.watch_id, self.seq, t0_s + s / self.rate_hz, self.rate_hz,
                             part[:, 0:3], part[:, 3:6], part[:, 6:9] if k == 9 else None)
            self._pub.put(wp.encode_imu(batch))
            self.seq = (self.seq + 1) % (1 << 32)
            self.samples_sent += len(part)
            put += 1
        return put

    def close(self) -> None:
        undeclare_all(self._handles)
        self._handles, self._pub = (), None


def check_gravity(acc_m_s2: np.ndarray, what: str) -> None:
    """Refuse an acceleration stream whose mean magnitude is not about g (a wrong unit, or no gravity)."""
    if len(acc_m_s2) < 10:
        return
    mean = float(np.linalg.norm(acc_m_s2, axis=1).mean())
    lo, hi = GRAVITY_BAND_M_S2
    if lo <= mean <= hi:
        return
    # Gravity is a steady part of the signal: over a second or so its mean vector stays near it,
    # while the wearer's own acceleration averages out.
    steady = float(np.linalg.norm(acc_m_s2.mean(axis=0)))
    if steady < 0.3 * mean:
        hint = ("it looks like acceleration without gravity: use the accelerometer *including* gravity "
                "(Android TYPE_ACCELEROMETER; Sensor Logger's TotalAcceleration; phyphox 'Acceleration with g')")
    elif 0.6 <= mean <= 1.4:
        hint = "it looks like g: give the unit as g"
    else:
        hint = "check the unit"
    raise BridgeError(f"{what}: mean |acceleration| is {mean:.2f} m/s^2, not about 9.81; {hint}")


class Bridge:
    """Readings from a source -> resampled -> batches on Zenoh. `feed` may be called from any thread.

    Batches hold `publisher.batch_n` samples; the rest of a run waits for the next readings, and is
    sent short only when a gap ends the run or the bridge is flushed."""

    def __init__(self, publisher: WatchPublisher, resampler: Resampler, *, check_units: bool = True,
                 what: str = "source") -> None:
        self.publisher = publisher
        self.resampler = resampler
        self.what = what
        self._unchecked = check_units
        self._lock = threading.Lock()
        self._pending: tuple[float, np.ndarray] | None = None
        self._first_acc: list[Readings] = []
        self.error: BridgeError | None = None

    def feed(self, readings: Iterable[Readings | None]) -> int:
        """Add readings, publish what is ready; returns batches put. Raises BridgeError on wrong units."""
        with self._lock:
            if self.error is not None:
                raise self.error  # a stream found wrong stays refused: nothing of it is ever sent
            for r in readings:
                if r is not None and r.channel == "acc" and self._unchecked:
                    self._first_acc.append(r)
                self.resampler.add(r)
            if self._unchecked:
                # Nothing goes out before the unit check has seen enough of the stream to judge it.
                if not self._first_acc:
                    self.resampler.take_nothing_yet()
                    return 0
                span = self._first_acc[-1].t_s[-1] - self._first_acc[0].t_s[0]
                if span < CHECK_SPAN_S:
                    return 0
                self._check()
            return sum(self._add_run(*run) for run in self.resampler.take())

    def _check(self) -> None:
        try:
            check_gravity(np.vstack([r.values for r in self._first_acc]), self.what)
        except BridgeError as e:
            self.error = e
            log.error("%s refused, nothing of it is sent: %s", self.what, e)
            raise
        self._unchecked, self._first_acc = False, []

    def _add_run(self, t0: float, samples: np.ndarray, new_run: bool) -> int:
        put = 0
        if new_run or self._pending is None:
            put += self._flush()
            self._pending = (t0, samples)
        else:
            p0, ps = self._pending
            self._pending = (p0, np.vstack([ps, samples]))
        p0, ps = self._pending
        full = len(ps) - len(ps) % self.publisher.batch_n
        if full:
            put += self.publisher.publish_run(p0, ps[:full])
            self._pending = (p0 + full / self.publisher.rate_hz, ps[full:]) if full < len(ps) else None
        return put

    def flush(self) -> int:
        """Send what waits (a short last batch). A stream too short for the unit check is checked now."""
        with self._lock:
            if self.error is not None:
                return 0
            if self._unchecked and self._first_acc:
                self._check()
                put = sum(self._add_run(*run) for run in self.resampler.take())
                return put + self._flush()
            return self._flush()

    def _flush(self) -> int:
        if self._pending is None or not len(self._pending[1]):
            self._pending = None
            return 0
        t0, ps = self._pending
        self._pending = None
        return self.publisher.publish_run(t0, ps)


# ---------------------------------------------------------------- source: a recorded CSV


CSV_COLUMNS = {  # our own columns (docs/protocol.md "Real sensors: a phone as a watch")
    "time": ("t_s", "time_s", "time", "t"),
    "acc": (("ax", "ay", "az"), ("acc_x", "acc_y", "acc_z")),
    "gyro": (("gx", "gy", "gz"), ("gyro_x", "gyro_y", "gyro_z")),
    "mag": (("mx", "my", "mz"), ("mag_x", "mag_y", "mag_z")),
}
# phyphox's CSV export: "Time (s)", "Acceleration x (m/s^2)", "Gyroscope x (rad/s)", "Magnetic field x (µT)".
PHYPHOX_CSV = {"acc": "Acceleration", "gyro": "Gyroscope", "mag": "Magnetic field"}


@dataclass(frozen=True, slots=True)
class CsvUnits:
    time: str = "s"
    acc: str = "m/s2"
    gyro: str = "rad/s"


def _unit(table: dict[str, float], unit: str, what: str) -> float:
    if unit not in table:
        raise BridgeError(f"{what} unit '{unit}' is not one of {', '.join(table)}")
    return table[unit]


def _phyphox_header(name: str) -> tuple[str, str, str] | None:
    """'Acceleration x (m/s^2)' -> ('acc', 'x', 'm/s^2'); 'Time (s)' -> ('time', '', 's')."""
    head, _, rest = name.strip().partition("(")
    unit = rest.rstrip(")").strip()
    head = head.strip()
    if head == "Time":
        return "time", "", unit
    for ch, label in PHYPHOX_CSV.items():
        if head.startswith(label + " ") and head[len(label) + 1:] in ("x", "y", "z"):
            return ch, head[-1], unit
    return None


def read_csv(path: str | Path, *, units: CsvUnits = CsvUnits(), problems: Problems | None = None
             ) -> list[Readings]:
    """A recorded CSV as readings of acc, gyro (and mag). Columns: see docs/protocol.md.

    A folder is read as a Sensor Logger export (TotalAcceleration.csv, Gyroscope.csv, Magnetometer.csv).
    """
    p = Path(path)
    problems = problems or Problems(p.name)
    if p.is_dir():
        return _read_sensor_logger_dir(p, problems)
    if not p.is_file():
        raise BridgeError(f"{p}: no such file")
    with open(p, newline="", encoding="utf-8-sig") as f:
        sample = f.read(4096)
        f.seek(0)
        try:
            dialect = csv.Sniffer().sniff(sample, delimiters=",;\t")
        except csv.Error:
            dialect = csv.excel
        rows = list(csv.reader(f, dialect))
    if not rows:
        raise BridgeError(f"{p}: empty file")
    header = [h.strip().strip('"') for h in rows[0]]
    body = rows[1:]
    phy = {i: _phyphox_header(h) for i, h in enumerate(header)}
    if any(v and v[0] == "acc" for v in phy.values()):
        cols: dict[str, list[int]] = {}
        scale: dict[str, float] = {}
        for i, v in phy.items():
            if v is None:
                continue
            ch, axis, unit = v
            if ch == "time":
                cols["time"] = [i]
                scale["time"] = _unit(TIME_UNITS, unit or "s", "time")
            else:
                cols.setdefault(ch, [0, 0, 0])[" xyz".index(axis) - 1] = i
                table = {"acc": ACC_UNITS, "gyro": GYRO_UNITS, "mag": {"µT": 1.0, "uT": 1.0}}[ch]
                scale[ch] = _unit(table, unit, f"{header[i]}:")
    else:
        low = [h.lower() for h in header]
        cols, scale = {}, {"time": _unit(TIME_UNITS, units.time, "time"),
                           "acc": _unit(ACC_UNITS, units.acc, "acc"),
                           "gyro": _unit(GYRO_UNITS, units.gyro, "gyro"), "mag": 1.0}
        for name in CSV_COLUMNS["time"]:
            if name in low:
                cols["time"] = [low.index(name)]
                break
        for ch in CHANNELS:
            for names in CSV_COLUMNS[ch]:
                if all(n in low for n in names):
                    cols[ch] = [low.index(n) for n in names]
                    break
    missing = [c for c in ("time", "acc", "gyro") if c not in cols]
    if missing:
        raise BridgeError(f"{p}: no column(s) for {', '.join(missing)}; the header is {header}. Expected "
                          "t_s, ax, ay, az, gx, gy, gz [, mx, my, mz] or a phyphox export")
    n_cols = len(header)
    good = []
    for k, row in enumerate(body, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < n_cols:
            problems("malformed", f"line {k} has {len(row)} fields, the header {n_cols}")
            continue
        good.append(row)
    def column(idx: list[int]) -> np.ndarray:
        out = np.full((len(good), len(idx)), np.nan)
        for r, row in enumerate(good):
            for j, i in enumerate(idx):
                try:
                    out[r, j] = float(row[i])
                except ValueError:
                    pass
        return out
    t = column(cols["time"])[:, 0] * scale["time"]
    data = {ch: column(cols[ch]) * scale[ch] for ch in CHANNELS if ch in cols}
    # A row with one unreadable field is suspect as a whole: none of its values is used.
    ok = np.isfinite(t) & np.all([np.isfinite(v).all(axis=1) for v in data.values()], axis=0)
    if not ok.all():
        problems("bad_value", f"{int((~ok).sum())} rows with a missing or non-numeric value", int((~ok).sum()))
    order = np.argsort(t[ok], kind="stable")  # a recording is replayed in time order
    return [Readings(ch, t[ok][order], v[ok][order]) for ch, v in data.items() if ok.any()]


def _read_sensor_logger_dir(p: Path, problems: Problems) -> list[Readings]:
    files = {"acc": "TotalAcceleration.csv", "gyro": "Gyroscope.csv", "mag": "Magnetometer.csv"}
    if not (p / files["acc"]).is_file():
        raise BridgeError(f"{p}: a Sensor Logger export needs TotalAcceleration.csv (acceleration including "
                          "gravity; Accelerometer.csv excludes it)")
    out = []
    for ch, name in files.items():
        f = p / name
        if not f.is_file():
            if ch == "gyro":
                raise BridgeError(f"{p}: {name} missing (enable the gyroscope in Sensor Logger)")
            continue
        with open(f, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.DictReader(fh))
        vals = np.full((len(rows), 4), np.nan)
        for r, row in enumerate(rows):
            for j, key in enumerate(("time", "x", "y", "z")):
                try:
                    vals[r, j] = float(row.get(key) or "nan")
                except ValueError:
                    pass
        r = _clean(ch, vals[:, 0] * 1e-9, vals[:, 1:], problems)
        if r is not None:
            order = np.argsort(r.t_s, kind="stable")
            out.append(Readings(ch, r.t_s[order], r.values[order]))
    return out


def replay(bridge: Bridge, readings: Sequence[Readings], *, speed: float = 1.0, chunk_s: float = 0.1,
           t0_unix: float | None = None, stop: threading.Event | None = None) -> int:
    """Send recorded readings as a live watch would: the recording's clock shifted so that it starts at
    `t0_unix` (default now), in chunks of `chunk_s`, paced at `speed` x real time (0 = no pacing)."""
    stop = stop or threading.Event()
    if not readings:
        raise BridgeError("the recording holds no readings")
    start = min(float(r.t_s[0]) for r in readings)
    end = max(float(r.t_s[-1]) for r in readings)
    shift = (time.time() if t0_unix is None else t0_unix) - start
    wall0 = time.monotonic()
    sent = 0
    t = start
    while t <= end and not stop.is_set():
        hi = t + chunk_s
        part = []
        for r in readings:
            i, j = np.searchsorted(r.t_s, [t, hi], side="left")
            if j > i:
                part.append(Readings(r.channel, r.t_s[i:j] + shift, r.values[i:j]))
        sent += bridge.feed(part)
        t = hi
        if speed > 0:
            delay = wall0 + (t - start) / speed - time.monotonic()
            if delay > 0:
                stop.wait(delay)
    return sent + bridge.flush()


# ---------------------------------------------------------------- source: phyphox remote access


@dataclass(frozen=True, slots=True)
class PhyphoxBuffers:
    """Buffer names of the phyphox experiment: x, y, z, t per sensor (defaults: its raw-sensor experiments)."""

    acc: tuple[str, str, str, str] = ("accX", "accY", "accZ", "acc_time")
    gyro: tuple[str, str, str, str] = ("gyrX", "gyrY", "gyrZ", "gyr_time")

    @staticmethod
    def parse(text: str, what: str) -> tuple[str, str, str, str]:
        names = tuple(s.strip() for s in text.split(","))
        if len(names) != 4 or not all(names):
            raise BridgeError(f"{what}: give four phyphox buffer names X,Y,Z,TIME; got '{text}'")
        return names  # type: ignore[return-value]


class PhyphoxSource:
    """Polls phyphox's remote-access interface (phyphox wiki, "Remote-interface communication").

    `/get?X=T|TIME&...&TIME=T` returns `{"buffer": {name: {"buffer": [...], ...}}, "status": {...}}`
    holding only the values whose TIME is after T; `/time` lists START/PAUSE events with the experiment
    time and the phone's system time (Unix s) of each, which maps experiment time onto the phone clock;
    `/control?cmd=start` starts the experiment. Experiment time is seconds since the first start.
    """

    def __init__(self, url: str, *, buffers: PhyphoxBuffers = PhyphoxBuffers(), timeout_s: float = 2.0,
                 problems: Problems | None = None) -> None:
        u = urllib.parse.urlparse(url if "//" in url else "http://" + url)
        if u.scheme not in ("http", "https") or not u.netloc:
            raise BridgeError(f"phyphox URL '{url}' is not http://HOST:PORT")
        self.base = f"{u.scheme}://{u.netloc}"
        self.buffers = buffers
        self.timeout_s = timeout_s
        self.problems = problems or Problems("phyphox")
        self._since = {"acc": -math.inf, "gyro": -math.inf}
        self._session: str | None = None
        self._events: list[tuple[float, float]] = []  # (experiment time, system time) of START events
        self.polls = 0

    def _json(self, path: str) -> Any:
        # One connection per request: phyphox's small web server does not cope with keep-alive.
        try:
            with urllib.request.urlopen(self.base + path, timeout=self.timeout_s) as r:
                body = r.read(8 << 20)
        except urllib.error.HTTPError as e:
            self.problems(f"http_{e.code}", f"{path.split('?')[0]} answered HTTP {e.code}")
            return None
        except (urllib.error.URLError, OSError) as e:
            self.problems("unreachable", f"{self.base}{path.split('?')[0]}: {e}")
            return None
        try:
            return json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            self.problems("malformed", f"{path.split('?')[0]} answered something that is not JSON ({e})")
            return None

    def control(self, cmd: str) -> bool:
        if cmd not in ("start", "stop", "clear"):
            raise BridgeError(f"phyphox command '{cmd}' is not one of start, stop, clear")
        obj = self._json(f"/control?cmd={cmd}")
        return isinstance(obj, dict) and obj.get("result") is True

    def _refresh_time(self) -> None:
        obj = self._json("/time")
        events = []
        if isinstance(obj, list):
            for e in obj:
                try:
                    if e["event"] == "START":
                        events.append((float(e["experimentTime"]), float(e["systemTime"])))
                except (KeyError, TypeError, ValueError):
                    self.problems("malformed_time", f"/time event {str(e)[:80]} lacks event/experimentTime/systemTime")
        if events:
            self._events = sorted(events)

    def _to_phone_clock(self, t_exp: np.ndarray) -> np.ndarray:
        if not self._events:
            # phyphox before 1.1.8 has no /time: anchor the newest reading to this host's clock instead.
            self._events = [(float(t_exp.max()), time.time())]
            self.problems("no_time", "no /time events; experiment time is mapped onto this host's clock")
        starts = np.array([e[0] for e in self._events])
        offsets = np.array([e[1] - e[0] for e in self._events])
        k = np.clip(np.searchsorted(starts, t_exp, side="right") - 1, 0, len(starts) - 1)
        return t_exp + offsets[k]

    def poll(self) -> list[Readings]:
        """New readings since the last poll (empty when there are none or the answer was bad)."""
        self.polls += 1
        query = []
        for ch in ("acc", "gyro"):
            x, y, z, t = getattr(self.buffers, ch)
            since = self._since[ch]
            if math.isfinite(since):
                q = f"{since!r}|{t}"
                query += [f"{x}={q}", f"{y}={q}", f"{z}={q}", f"{t}={since!r}"]
            else:
                query += [f"{x}=full", f"{y}=full", f"{z}=full", f"{t}=full"]
        obj = self._json("/get?" + "&".join(urllib.parse.quote(s, safe="=|&") for s in query))
        if obj is None:
            return []
        if not isinstance(obj, dict) or not isinstance(obj.get("buffer"), dict):
            self.problems("malformed", "/get answer has no \"buffer\" object")
            return []
        status = obj.get("status") if isinstance(obj.get("status"), dict) else {}
        session = status.get("session")
        if session is not None and session != self._session:
            if self._session is not None:
                log.info("phyphox: a new session (the experiment was reloaded); reading it from its start")
                self._since = {"acc": -math.inf, "gyro": -math.inf}
                self._events = []
                self._session = session
                return []
            self._session = session
        out = []
        for ch in ("acc", "gyro"):
            names = getattr(self.buffers, ch)
            try:
                cols = [obj["buffer"][n]["buffer"] for n in names]
            except (KeyError, TypeError):
                self.problems("missing_buffer", f"/get answer lacks buffer(s) {', '.join(names)} "
                                                "(is the right experiment open? see --phyphox-acc/--phyphox-gyro)")
                return []
            n = min(len(c) for c in cols)
            if any(len(c) != n for c in cols):
                self.problems("ragged", f"{ch} buffers of unequal length; using the first {n} values")
            if n == 0:
                continue
            try:
                arr = np.array([[np.nan if v is None else float(v) for v in c[:n]] for c in cols], dtype=np.float64)
            except (TypeError, ValueError):
                self.problems("bad_value", f"{ch} buffer holds a value that is not a number")
                continue
            t_exp = arr[3]
            if np.isfinite(t_exp).any():
                self._since[ch] = max(self._since[ch], float(np.nanmax(t_exp)))
            r = _clean(ch, t_exp, arr[:3].T, self.problems)
            if r is not None:
                out.append(r)
        if out:
            # Each resume adds a START event with a new offset. /time read after /get lists every
            # START that came before these readings, however briefly the pause lasted.
            self._refresh_time()
        return [Readings(r.channel, self._to_phone_clock(r.t_s), r.values) for r in out]


def run_phyphox(bridge: Bridge, source: PhyphoxSource, *, interval_s: float = 0.1, start: bool = False,
                duration_s: float | None = None, stop: threading.Event | None = None) -> int:
    stop = stop or threading.Event()
    if start and not source.control("start"):
        log.warning("phyphox: /control?cmd=start was not accepted (is remote access on and an experiment open?)")
    t_end = None if duration_s is None else time.monotonic() + duration_s
    sent = 0
    while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
        sent += bridge.feed(source.poll())
        stop.wait(interval_s)
    return sent


# ---------------------------------------------------------------- source: Sensor Logger HTTP push


SENSOR_LOGGER_ACC = ("totalacceleration",)  # Android: with gravity; iOS: accelerometer + gravity (below)
MAX_POST = 4 << 20


def parse_sensor_logger(body: bytes, problems: Problems) -> tuple[list[Readings], str]:
    """One Sensor Logger push (`{"messageId", "sessionId", "deviceId", "payload": [{"name", "time" (ns,
    Unix), "values": {"x", "y", "z"}}]}`) as readings; returns (readings, "" or why it was refused)."""
    try:
        obj = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        problems("malformed", f"a push that is not JSON ({e})")
        return [], "not JSON"
    if not isinstance(obj, dict) or not isinstance(obj.get("payload"), list):
        problems("malformed", "a push without a \"payload\" list")
        return [], "no payload list"
    rows: dict[str, list[tuple[float, float, float, float]]] = {}
    for item in obj["payload"]:
        if not isinstance(item, dict):
            problems("malformed_item", "a payload entry that is not an object")
            continue
        name = str(item.get("name", "")).lower()
        if name not in ("totalacceleration", "accelerometer", "gravity", "gyroscope", "magnetometer"):
            continue  # location, battery, ... are not IMU channels
        try:
            v = item["values"]
            rows.setdefault(name, []).append((float(item["time"]) * 1e-9, float(v["x"]), float(v["y"]), float(v["z"])))
        except (KeyError, TypeError, ValueError):
            problems("missing_field", f"a {name} entry without time or values x, y, z")
    out = []

    def readings(ch: str, name: str) -> Readings | None:
        a = np.array(rows[name], dtype=np.float64)
        return _clean(ch, a[:, 0], a[:, 1:], problems)

    if "totalacceleration" in rows:
        out.append(readings("acc", "totalacceleration"))
    elif "accelerometer" in rows and "gravity" in rows:
        # iOS logs the wearer's acceleration and gravity apart; their sum is the specific force.
        a, g = readings("acc", "accelerometer"), readings("acc", "gravity")
        if a is not None and g is not None and len(g.t_s) >= 1:
            gi = np.stack([np.interp(a.t_s, g.t_s, g.values[:, j]) for j in range(3)], 1)
            out.append(Readings("acc", a.t_s, a.values + gi))
    elif "accelerometer" in rows:
        problems("no_gravity", "only 'accelerometer' (without gravity) is pushed: enable TotalAcceleration "
                               "(Android) or Gravity (iOS) in Sensor Logger")
    if "gyroscope" in rows:
        out.append(readings("gyro", "gyroscope"))
    if "magnetometer" in rows:
        out.append(readings("mag", "magnetometer"))
    return [r for r in out if r is not None], ""


class SensorLoggerReceiver:
    """The HTTP endpoint Sensor Logger pushes to: POST `path` with one JSON message per batch period.

    Binds 127.0.0.1 unless told otherwise (a phone on the LAN needs the host's LAN address: `host`).
    Answers 200 to a push it took, 400 (with why) to one it refused; a refused push changes nothing."""

    def __init__(self, bridge: Bridge, *, host: str = "127.0.0.1", port: int = 0, path: str = "/data") -> None:
        self.bridge = bridge
        self.path = path
        self.problems = Problems("sensor-logger push")
        self.pushes = Counter()
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 (http.server's name)
                if self.path.split("?")[0] != receiver.path:
                    self._reply(404, f"push to {receiver.path}")
                    return
                try:
                    n = int(self.headers.get("Content-Length", "0"))
                except ValueError:
                    n = -1
                if not 0 < n <= MAX_POST:
                    receiver.problems("malformed", f"a push of {n} bytes (1..{MAX_POST} accepted)")
                    receiver.pushes["refused"] += 1
                    self._reply(400 if n <= 0 else 413, "bad length")
                    return
                readings, why = parse_sensor_logger(self.rfile.read(n), receiver.problems)
                if why:
                    receiver.pushes["refused"] += 1
                    self._reply(400, why)
                    return
                try:
                    receiver.bridge.feed(readings)
                except BridgeError as e:
                    receiver.pushes["refused"] += 1
                    self._reply(422, str(e))
                    return
                except Exception:  # a bug here must not take the endpoint down with it
                    log.exception("sensor-logger push: failed to bridge a push")
                    receiver.pushes["failed"] += 1
                    self._reply(500, "internal error")
                    return
                receiver.pushes["accepted"] += 1
                self._reply(200, "ok")

            def _reply(self, code: int, text: str) -> None:
                data = text.encode()
                self.send_response(code)
                self.send_header("Content-Type", "text/plain; charset=utf-8")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, fmt: str, *args: Any) -> None:
                log.debug("sensor-logger push: " + fmt, *args)

        self.server = ThreadingHTTPServer((host, port), Handler)
        self.server.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self.server.server_address[:2]
        return f"http://{host}:{port}{self.path}"

    def start(self) -> "SensorLoggerReceiver":
        self._thread = threading.Thread(target=self.server.serve_forever, name="sensor-logger-push", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def load_profile(path: str | Path | None, *, watch_id: str | None, name: str | None, consent: bool | None,
                 age: int | None = None, role: str | None = None) -> WatchProfile:
    """The watch's profile from a JSON or TOML file, flags overriding it. Consent defaults to false."""
    data: dict[str, Any] = {}
    if path:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as e:
            raise BridgeError(f"profile {p}: {e}") from None
        try:
            if p.suffix.lower() == ".toml":
                import tomllib
                data = tomllib.loads(text)
            else:
                data = json.loads(text)
        except ValueError as e:
            kind = "TOML" if p.suffix.lower() == ".toml" else "JSON"
            raise BridgeError(f"profile {p}: not valid {kind} ({e})") from None
        if not isinstance(data, dict):
            raise BridgeError(f"profile {p}: expected an object with watch_id, consent, name, age, role")
    for key, value in (("watch_id", watch_id), ("name", name), ("consent", consent), ("age", age), ("role", role)):
        if value is not None:
            data[key] = value
    wid = data.get("watch_id")
    if not wid:
        raise BridgeError("give a watch id (--watch-id, or watch_id in the profile file)")
    if not isinstance(data.get("consent", False), bool):
        raise BridgeError("consent must be true or false")
    try:
        profile = wp.profile_from_mapping(str(wid), data)
        wp.decode_profile(wp.encode_profile(profile), expected_id=profile.watch_id)  # the station's own checks
    except (ValueError, wp.ProtocolError) as e:
        raise BridgeError(f"profile: {e}") from None
    return profile
