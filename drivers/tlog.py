"""MAVLink telemetry logs (.tlog): writing both directions of a live link, and reading a log back
into a telemetry timeline.

The format is QGroundControl's and MAVProxy's: each MAVLink packet prefixed by its receive time as an
8-byte big-endian count of microseconds since the Unix epoch. pymavlink (`mavutil.mavlink_connection`,
`mavlogdump.py`) reads it. A UDP datagram may carry several packets, so the writer splits them: each
packet gets its own timestamp, or readers lose sync.
"""
from __future__ import annotations

import math
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusion.geodesy import EARTH_RADIUS_M
from fusion.types import GeoPoint

_MAGIC_V1, _MAGIC_V2 = 0xFE, 0xFD


def split_packets(buf: bytes) -> tuple[list[bytes], bytes]:
    """Whole MAVLink v1/v2 packets at the front of `buf`, and the remainder (an incomplete packet).

    Bytes before a start marker are skipped; framing only, the CRC is not checked (readers do)."""
    out: list[bytes] = []
    i, n = 0, len(buf)
    while i < n:
        b = buf[i]
        if b == _MAGIC_V2:
            if n - i < 3:
                break
            size = 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
        elif b == _MAGIC_V1:
            if n - i < 2:
                break
            size = 8 + buf[i + 1]
        else:
            i += 1
            continue
        if n - i < size:
            break
        out.append(bytes(buf[i:i + size]))
        i += size
    return out, bytes(buf[i:])


class TlogWriter:
    """Appends packets of both directions to one .tlog file; safe to call from several threads."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab")
        self._lock = threading.Lock()
        self._rest = {"in": b"", "out": b""}
        self.packets = 0
        self._last_flush = time.monotonic()

    def write(self, data: bytes, direction: str = "in", t_unix_s: float | None = None) -> None:
        stamp = struct.pack(">Q", int((t_unix_s if t_unix_s is not None else time.time()) * 1e6))
        with self._lock:
            if self._f.closed:
                return
            packets, self._rest[direction] = split_packets(self._rest[direction] + data)
            for p in packets:
                self._f.write(stamp + p)
            self.packets += len(packets)
            if time.monotonic() - self._last_flush > 1.0:
                self._f.flush()
                self._last_flush = time.monotonic()

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.close()


# ---------------------------------------------------------------- reading

@dataclass(frozen=True, slots=True)
class ModeSpan:
    mode: str
    t_start_s: float
    t_end_s: float

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s


@dataclass(frozen=True, slots=True)
class ArmCycle:
    t_arm_s: float
    t_disarm_s: float | None  # None: still armed when the log ends

    @property
    def duration_s(self) -> float | None:
        return None if self.t_disarm_s is None else self.t_disarm_s - self.t_arm_s


@dataclass
class Timeline:
    """A flight read from a tlog. Times are seconds since the first packet (`t0_unix_s`)."""

    path: Path
    t0_unix_s: float = 0.0
    duration_s: float = 0.0
    messages: int = 0
    autopilot: str = "unknown"
    vehicle_sysid: int = 0
    modes: list[ModeSpan] = field(default_factory=list)
    arm_cycles: list[ArmCycle] = field(default_factory=list)
    # position samples from GLOBAL_POSITION_INT: t, lat, lon, amsl, relative altitude
    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lat_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lon_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    alt_amsl_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rel_alt_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    status_texts: list[tuple[float, str]] = field(default_factory=list)

    def position_at(self, t_s: float) -> GeoPoint | None:
        if not len(self.t_s):
            return None
        i = int(np.clip(np.searchsorted(self.t_s, t_s), 0, len(self.t_s) - 1))
        return GeoPoint(float(self.lat_deg[i]), float(self.lon_deg[i]), float(self.alt_amsl_m[i]))

    def extent(self) -> dict:
        """Bounding box of the positions, and its size in metres (north-south, east-west)."""
        if not len(self.t_s):
            return {}
        lat0 = float(np.median(self.lat_deg))
        ns = math.radians(float(self.lat_deg.max() - self.lat_deg.min())) * EARTH_RADIUS_M
        ew = math.radians(float(self.lon_deg.max() - self.lon_deg.min())) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return {"lat_min": float(self.lat_deg.min()), "lat_max": float(self.lat_deg.max()),
                "lon_min": float(self.lon_deg.min()), "lon_max": float(self.lon_deg.max()),
                "north_south_m": ns, "east_west_m": ew,
                "rel_alt_max_m": float(self.rel_alt_m.max()), "alt_amsl_min_m": float(self.alt_amsl_m.min()),
                "alt_amsl_max_m": float(self.alt_amsl_m.max())}

    def mode_totals(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for s in self.modes:
            out[s.mode] = out.get(s.mode, 0.0) + s.duration_s
        return out

    def summary(self) -> dict:
        return {"file": str(self.path), "duration_s": round(self.duration_s, 1), "messages": self.messages,
                "autopilot": self.autopilot, "vehicle_sysid": self.vehicle_sysid,
                "arm_cycles": [{"arm_s": round(c.t_arm_s, 1),
                                "disarm_s": None if c.t_disarm_s is None else round(c.t_disarm_s, 1),
                                "duration_s": None if c.duration_s is None else round(c.duration_s, 1)}
                               for c in self.arm_cycles],
                "modes": [{"mode": s.mode, "start_s": round(s.t_start_s, 1), "duration_s": round(s.duration_s, 1)}
                          for s in self.modes],
                "mode_totals_s": {k: round(v, 1) for k, v in self.mode_totals().items()},
                "extent": {k: round(v, 7 if "lat" in k or "lon" in k else 1) for k, v in self.extent().items()}}


class TlogError(ValueError):
    pass


_AUTOPILOTS = {3: "ArduPilot", 12: "PX4"}
_GCS_TYPE = 6  # MAV_TYPE_GCS


def read_tlog(path: str | Path) -> Timeline:
    """Read a .tlog into a Timeline: modes and arm cycles from the vehicle's heartbeats, positions from
    GLOBAL_POSITION_INT. Raises TlogError for a missing file or one with no MAVLink in it."""
    from pymavlink import mavutil

    p = Path(path)
    if not p.is_file():
        raise TlogError(f"no such tlog: {p}")
    try:
        conn = mavutil.mavlogfile(str(p), robust_parsing=True)  # a tlog whatever its extension
    except Exception as e:
        raise TlogError(f"{p}: not readable as a tlog: {e}") from e
    tl = Timeline(path=p)
    _read_into(tl, conn)
    return tl


def _read_into(tl: Timeline, conn) -> None:
    from pymavlink import mavutil

    p = tl.path
    pos: list[tuple[float, float, float, float, float]] = []
    t0 = None
    t_last = 0.0
    cur_mode, mode_start = None, 0.0
    armed, arm_t = False, 0.0
    gps_fix = 3  # logs without GPS_RAW_INT: trust the positions
    try:
        while True:
            msg = conn.recv_match()
            if msg is None:
                break
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                continue
            ts = getattr(msg, "_timestamp", 0.0)
            if t0 is None:
                t0 = ts
            t = ts - t0
            t_last = max(t_last, t)
            tl.messages += 1
            if mtype == "HEARTBEAT":
                if msg.type == _GCS_TYPE or msg.autopilot == 8:  # MAV_AUTOPILOT_INVALID: not a flight controller
                    continue
                if not tl.vehicle_sysid:
                    tl.vehicle_sysid = msg.get_srcSystem()
                    tl.autopilot = _AUTOPILOTS.get(msg.autopilot, f"autopilot {msg.autopilot}")
                if msg.get_srcSystem() != tl.vehicle_sysid:
                    continue
                mode = mavutil.mode_string_v10(msg)
                if mode != cur_mode:
                    if cur_mode is not None:
                        tl.modes.append(ModeSpan(cur_mode, mode_start, t))
                    cur_mode, mode_start = mode, t
                is_armed = bool(msg.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
                if is_armed and not armed:
                    arm_t = t
                elif armed and not is_armed:
                    tl.arm_cycles.append(ArmCycle(arm_t, t))
                armed = is_armed
            elif mtype == "GLOBAL_POSITION_INT":
                if tl.vehicle_sysid and msg.get_srcSystem() != tl.vehicle_sysid:
                    continue
                if (msg.lat == 0 and msg.lon == 0) or gps_fix < 3:  # no 3D fix: the EKF's guess
                    continue
                pos.append((t, msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0, msg.relative_alt / 1000.0))
            elif mtype == "GPS_RAW_INT":
                if not tl.vehicle_sysid or msg.get_srcSystem() == tl.vehicle_sysid:
                    gps_fix = msg.fix_type
            elif mtype == "STATUSTEXT":
                tl.status_texts.append((t, str(msg.text)))
    finally:
        conn.close()
    if t0 is None:
        raise TlogError(f"{p}: no MAVLink messages in it")
    if not tl.vehicle_sysid:
        raise TlogError(f"{p}: no vehicle heartbeat among its {tl.messages} messages (not a tlog of a vehicle?)")
    if cur_mode is not None:
        tl.modes.append(ModeSpan(cur_mode, mode_start, t_last))
    if armed:
        tl.arm_cycles.append(ArmCycle(arm_t, None))
    tl.t0_unix_s, tl.duration_s = t0, t_last
    if pos:
        a = np.array(pos)
        tl.t_s, tl.lat_deg, tl.lon_deg, tl.alt_amsl_m, tl.rel_alt_m = (a[:, k].copy() for k in range(5))
