"""The smartwatch wire protocol: binary IMU batches, the JSON profile, the station's JSON tags.

Byte layouts, key expressions and a worked example are in docs/protocol.md; this module is the
reference implementation. It is pure (bytes in, fusion.types out) so a Wear OS app can be checked
against it byte for byte.

IMU batch, version 1, little-endian, fixed 32-byte header:

    off  size  type   field
      0     4  bytes  magic b"AWIM"
      4     1  u8     version (1)
      5     1  u8     flags: bit0 HAS_MAG, bit1 HAS_BATTERY, bit2 CLOCK_UTC; other bits 0
      6     2  u16    n, samples in this batch (1..1000)
      8     4  u32    seq, +1 per batch from 0 when the app starts (wraps at 2**32)
     12     8  f64    t_watch_s, time of sample 0 on the watch's clock
     20     4  f32    rate_hz, sample rate (0 < rate <= 1000); sample k is at t_watch_s + k / rate_hz
     24     4  f32    battery_pct (0..100), meaningful only with HAS_BATTERY
     28     1  u8     id_len (1..32)
     29     3  -      reserved, zero
     32 id_len ascii  watch id, [A-Za-z0-9_.-]; must equal the <watch_id> of the key expression
      .  4*k*n f32    samples, sample-major: ax ay az gx gy gz [mx my mz] (k = 6, or 9 with HAS_MAG)
    end     4  u32    CRC-32 (IEEE, as zlib.crc32 / java.util.zip.CRC32) of every byte before it

Units: acceleration is specific force including gravity in m/s^2 in the watch frame (a watch at rest
reads |a| = 9.81), gyro rad/s, magnetometer microtesla.
"""
from __future__ import annotations

import json
import math
import re
import struct
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.wire import check_length_and_crc, OversizedPayload, ProtocolError, TruncatedPayload, WrongVersion
from fusion.types import ImuBatch, Tag, WatchProfile

MAGIC = b"AWIM"
VERSION = 1
HEADER = struct.Struct("<4sBBHIdffB3x")
HEADER_SIZE = HEADER.size  # 32
CRC_SIZE = 4
FLAG_MAG = 0x01
FLAG_BATTERY = 0x02
FLAG_CLOCK_UTC = 0x04
KNOWN_FLAGS = FLAG_MAG | FLAG_BATTERY | FLAG_CLOCK_UTC
MAX_SAMPLES = 1000
MAX_ID_LEN = 32
MAX_RATE_HZ = 1000.0
MAX_PAYLOAD = 64 * 1024  # anything bigger is refused before it is parsed
MAX_JSON = 4096
WATCH_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,32}$")

# Key expressions (ARCHITECTURE.md).
IMU_KEY = "aerotag/watch/{watch_id}/imu"
ALIVE_KEY = "aerotag/watch/{watch_id}/alive"
PROFILE_KEY = "aerotag/watch/{watch_id}/profile"
TAGS_KEY = "aerotag/station/{station_id}/tags"
IMU_ALL = "aerotag/watch/*/imu"
ALIVE_ALL = "aerotag/watch/*/alive"


def watch_id_from_key(key: str) -> str | None:
    """`aerotag/watch/<id>/...` -> `<id>`, or None for a key that is not a watch's."""
    parts = str(key).split("/")
    if len(parts) == 4 and parts[0] == "aerotag" and parts[1] == "watch" and WATCH_ID_RE.match(parts[2]):
        return parts[2]
    return None


def check_watch_id(watch_id: str) -> str:
    if not isinstance(watch_id, str) or not WATCH_ID_RE.match(watch_id):
        raise ValueError(f"watch id {watch_id!r} must be 1-32 characters of A-Z a-z 0-9 _ . -")
    return watch_id


# ---------------------------------------------------------------- IMU batches

def encode_imu(batch: ImuBatch, *, clock_utc: bool = False) -> bytes:
    """One ImuBatch as a version-1 payload. Raises ValueError for a batch the protocol cannot carry."""
    wid = check_watch_id(batch.watch_id).encode("ascii")
    acc = np.asarray(batch.acc_m_s2, dtype="<f4")
    gyro = np.asarray(batch.gyro_rad_s, dtype="<f4")
    n = acc.shape[0] if acc.ndim == 2 else -1
    if acc.shape != (n, 3) or gyro.shape != (n, 3) or not 1 <= n <= MAX_SAMPLES:
        raise ValueError(f"acc and gyro must both be (n, 3) with 1 <= n <= {MAX_SAMPLES}; "
                         f"got {acc.shape} and {gyro.shape}")
    cols = [acc, gyro]
    flags = 0
    if batch.mag_ut is not None:
        mag = np.asarray(batch.mag_ut, dtype="<f4")
        if mag.shape != (n, 3):
            raise ValueError(f"mag must be (n, 3) like acc; got {mag.shape}")
        cols.append(mag)
        flags |= FLAG_MAG
    battery = float(batch.battery_pct)
    if math.isfinite(battery):
        if not 0.0 <= battery <= 100.0:
            raise ValueError(f"battery_pct {battery} outside 0..100")
        flags |= FLAG_BATTERY
    else:
        battery = 0.0
    if clock_utc:
        flags |= FLAG_CLOCK_UTC
    rate = float(batch.rate_hz)
    if not (0.0 < rate <= MAX_RATE_HZ) or not math.isfinite(float(batch.t_watch_s)):
        raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ}] and t_watch_s finite")
    samples = np.hstack(cols).astype("<f4", copy=False)
    if not np.isfinite(samples).all():
        raise ValueError("samples must be finite (drop or repair NaN readings before sending)")
    head = HEADER.pack(MAGIC, VERSION, flags, n, int(batch.seq) & 0xFFFFFFFF, float(batch.t_watch_s),
                       rate, battery, len(wid))
    body = head + wid + samples.tobytes()
    return body + struct.pack("<I", zlib.crc32(body))


def decode_imu(payload: bytes | bytearray | memoryview, *, arrival_s: float = 0.0) -> ImuBatch:
    """A version-1 payload as an ImuBatch; ProtocolError (with `.kind`) for anything else."""
    size = len(payload)
    if size > MAX_PAYLOAD:
        raise OversizedPayload(f"{size} bytes, the limit is {MAX_PAYLOAD}")
    if size < HEADER_SIZE + 1 + CRC_SIZE:
        if size >= 5 and bytes(payload[:4]) == MAGIC and payload[4] != VERSION:
            raise WrongVersion(f"version {payload[4]}, this station reads version {VERSION}")
        raise TruncatedPayload(f"{size} bytes is shorter than the smallest batch")
    magic, version, flags, n, seq, t_watch, rate, battery, id_len = HEADER.unpack_from(payload, 0)
    if magic != MAGIC:
        raise ProtocolError("bad_magic", f"magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise WrongVersion(f"version {version}, this station reads version {VERSION}")
    if flags & ~KNOWN_FLAGS:
        raise ProtocolError("malformed", f"unknown flag bits 0x{flags & ~KNOWN_FLAGS:02x}")
    if bytes(payload[29:32]) != b"\0\0\0":
        raise ProtocolError("malformed", "reserved header bytes are not zero")
    if n == 0:
        raise ProtocolError("malformed", "a batch must hold at least one sample")
    if n > MAX_SAMPLES:
        raise OversizedPayload(f"{n} samples, the limit is {MAX_SAMPLES}")
    if not 1 <= id_len <= MAX_ID_LEN:
        raise ProtocolError("malformed", f"watch id length {id_len} outside 1..{MAX_ID_LEN}")
    k = 9 if flags & FLAG_MAG else 6
    expected = HEADER_SIZE + id_len + 4 * k * n + CRC_SIZE
    check_length_and_crc(payload, expected)
    try:
        watch_id = bytes(payload[HEADER_SIZE:HEADER_SIZE + id_len]).decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError("malformed", "watch id is not ASCII") from None
    if not WATCH_ID_RE.match(watch_id):
        raise ProtocolError("malformed", f"watch id {watch_id!r} has characters outside A-Z a-z 0-9 _ . -")
    if not (math.isfinite(t_watch) and math.isfinite(rate) and 0.0 < rate <= MAX_RATE_HZ):
        raise ProtocolError("bad_value", f"t_watch_s {t_watch} / rate_hz {rate} out of range")
    if flags & FLAG_BATTERY:
        if not (math.isfinite(battery) and 0.0 <= battery <= 100.0):
            raise ProtocolError("bad_value", f"battery_pct {battery} outside 0..100")
    else:
        battery = float("nan")
    samples = np.frombuffer(payload, dtype="<f4", count=k * n, offset=HEADER_SIZE + id_len).reshape(n, k)
    if not math.isfinite(samples.sum(dtype=np.float64)):  # NaN and inf survive a float64 sum, cheaper than isfinite over every sample
        raise ProtocolError("bad_value", "samples are not all finite")
    samples = samples.astype(np.float32)  # native order, writable copy owned by the batch
    return ImuBatch(
        watch_id=watch_id, seq=int(seq), t_watch_s=float(t_watch), rate_hz=float(rate),
        acc_m_s2=samples[:, 0:3], gyro_rad_s=samples[:, 3:6],
        mag_ut=samples[:, 6:9] if k == 9 else None,
        arrival_s=float(arrival_s), battery_pct=float(battery))


# ---------------------------------------------------------------- profile (JSON)

def encode_profile(profile: WatchProfile) -> bytes:
    """The watch's answer on its profile queryable. Without consent it carries no personal field."""
    out: dict[str, Any] = {"v": 1, "watch_id": check_watch_id(profile.watch_id), "consent": bool(profile.consent)}
    if profile.consent:
        for key in ("name", "age", "role"):
            value = getattr(profile, key)
            if value is not None:
                out[key] = value
    return json.dumps(out, separators=(",", ":")).encode()


def _json_object(payload: bytes | bytearray | memoryview, what: str) -> dict:
    if len(payload) > MAX_JSON:
        raise OversizedPayload(f"{what}: {len(payload)} bytes, the limit is {MAX_JSON}")
    try:
        obj = json.loads(bytes(payload).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ProtocolError("malformed", f"{what} is not UTF-8 JSON: {e}") from None
    if not isinstance(obj, dict):
        raise ProtocolError("malformed", f"{what} must be a JSON object")
    if obj.get("v") != 1:
        raise WrongVersion(f"{what} version {obj.get('v')!r}, this station reads 1")
    return obj


def decode_profile(payload: bytes | bytearray | memoryview, *, expected_id: str | None = None) -> WatchProfile:
    """A profile reply as a WatchProfile. Without `"consent": true` every personal field is dropped,
    whatever the watch sent."""
    obj = _json_object(payload, "profile")
    wid = obj.get("watch_id")
    if not isinstance(wid, str) or not WATCH_ID_RE.match(wid):
        raise ProtocolError("malformed", "profile needs a valid watch_id")
    if expected_id is not None and wid != expected_id:
        raise ProtocolError("malformed", f"profile of {wid!r} answered for {expected_id!r}")
    consent = obj.get("consent")
    if not isinstance(consent, bool):
        raise ProtocolError("malformed", "profile needs an explicit boolean consent")
    if not consent:
        return WatchProfile(watch_id=wid, consent=False)
    name, age, role = obj.get("name"), obj.get("age"), obj.get("role")
    if name is not None and not (isinstance(name, str) and 0 < len(name) <= 64):
        raise ProtocolError("bad_value", "profile name must be a string of 1-64 characters")
    if role is not None and not (isinstance(role, str) and 0 < len(role) <= 64):
        raise ProtocolError("bad_value", "profile role must be a string of 1-64 characters")
    if age is not None and not (isinstance(age, int) and not isinstance(age, bool) and 0 <= age <= 130):
        raise ProtocolError("bad_value", "profile age must be an integer 0-130")
    return WatchProfile(watch_id=wid, consent=True, name=name, age=age, role=role)


# ---------------------------------------------------------------- the station's tags (JSON)

def encode_tags(station_id: str, t_s: float, tags: Iterable[Tag]) -> bytes:
    """The station's current tags: ids and confidences only, never profile data."""
    return json.dumps({
        "v": 1, "station_id": station_id, "t_s": round(float(t_s), 3),
        "tags": [{"track": t.track_id, "watch": t.watch_id, "confidence": round(float(t.confidence), 3),
                  "state": t.state} for t in tags],
    }, separators=(",", ":")).encode()


def decode_tags(payload: bytes | bytearray | memoryview) -> tuple[str, float, list[Tag]]:
    obj = _json_object(payload, "tags")
    try:
        t_s = float(obj["t_s"])
        tags = [Tag(t_s=t_s, track_id=str(d["track"]), watch_id=d["watch"], confidence=float(d["confidence"]),
                    state=d.get("state", "unknown")) for d in obj["tags"]]
        return str(obj["station_id"]), t_s, tags
    except (KeyError, TypeError, ValueError) as e:
        raise ProtocolError("malformed", f"tags: {e}") from None


def profile_from_mapping(watch_id: str, data: Mapping[str, Any]) -> WatchProfile:
    """A WatchProfile from a scenario's table (`consent`, `name`, `age`, `role`)."""
    return WatchProfile(watch_id=check_watch_id(watch_id), consent=bool(data.get("consent", False)),
                        name=data.get("name"), age=data.get("age"), role=data.get("role"))


# ---------------------------------------------------------------- many IMU batches at once

_HEADER_DTYPE = np.dtype({"names": ["magic", "version", "flags", "n", "seq", "t_watch", "rate", "battery", "id_len"],
                          "formats": ["S4", "u1", "u1", "<u2", "<u4", "<f8", "<f4", "<f4", "u1"],
                          "offsets": [0, 4, 5, 6, 8, 12, 20, 24, 28], "itemsize": HEADER_SIZE})


@dataclass(frozen=True)
class ImuRows:
    """Batches of one layout (samples per batch, magnetometer or not), decoded together: row r came
    from payload `index[r]`; `samples[r]` is (n, 6) or (n, 9): acc, gyro[, mag]."""

    index: np.ndarray  # (m,) positions in the list given to decode_imu_many
    seq: np.ndarray  # (m,) int64
    t_watch_s: np.ndarray  # (m,) float64
    rate_hz: np.ndarray  # (m,) float64
    battery_pct: np.ndarray  # (m,) float64, NaN where the watch sent none
    samples: np.ndarray  # (m, n, 6 | 9) float32


def decode_imu_many(payloads: list[bytes], watch_ids: list[str]) -> tuple[list[ImuRows], list[int]]:
    """Decode many IMU payloads with numpy over all of them instead of Python per payload.

    `watch_ids[i]` is the id payload i must carry (its key's). Returns the rows that decode_imu would
    accept with that id, grouped by layout, and the positions of the others (to pass one by one to
    decode_imu, which names what is wrong). The checks are decode_imu's, applied to every row at once.
    """
    by_len: dict[int, list[int]] = {}
    for i, p in enumerate(payloads):
        by_len.setdefault(len(p), []).append(i)
    out: list[ImuRows] = []
    rejected: list[int] = []
    for size, idx in by_len.items():
        if size > MAX_PAYLOAD or size < HEADER_SIZE + 1 + CRC_SIZE:
            rejected.extend(idx)
            continue
        m = len(idx)
        idx_a = np.array(idx, np.int64)
        buf = b"".join([payloads[i] for i in idx])
        a = np.frombuffer(buf, np.uint8).reshape(m, size)
        h = np.frombuffer(a[:, :HEADER_SIZE].tobytes(), _HEADER_DTYPE)
        flags = h["flags"].astype(np.int64)
        n = h["n"].astype(np.int64)
        id_len = h["id_len"].astype(np.int64)
        k = np.where(flags & FLAG_MAG, 9, 6)
        rate = h["rate"].astype(np.float64)
        battery = h["battery"].astype(np.float64)
        has_battery = (flags & FLAG_BATTERY) != 0
        with np.errstate(invalid="ignore"):
            ok = ((h["magic"] == MAGIC) & (h["version"] == VERSION) & ((flags & ~KNOWN_FLAGS) == 0)
                  & ~a[:, 29:32].any(axis=1) & (n >= 1) & (n <= MAX_SAMPLES)
                  & (id_len >= 1) & (id_len <= MAX_ID_LEN)
                  & (HEADER_SIZE + id_len + 4 * k * n + CRC_SIZE == size)
                  & np.isfinite(h["t_watch"]) & np.isfinite(rate) & (rate > 0.0) & (rate <= MAX_RATE_HZ)
                  & (~has_battery | (np.isfinite(battery) & (battery >= 0.0) & (battery <= 100.0))))
        crc = np.frombuffer(a[:, size - CRC_SIZE:].tobytes(), "<u4")
        view = memoryview(buf)
        body = size - CRC_SIZE
        ok &= np.array([zlib.crc32(view[s:s + body]) for s in range(0, m * size, size)], np.uint32) == crc
        wids = [watch_ids[i].encode("ascii", "replace") for i in idx]
        ok &= id_len == np.array([len(w) for w in wids])
        for li in np.unique(id_len[ok]).tolist():  # one id length per watch fleet in practice
            sel = np.flatnonzero(ok & (id_len == li))
            want = np.frombuffer(b"".join([wids[int(r)] for r in sel]), np.uint8).reshape(len(sel), li)
            ok[sel] &= (a[sel, HEADER_SIZE:HEADER_SIZE + li] == want).all(axis=1)
        rows = np.flatnonzero(ok)
        rejected.extend(idx[int(r)] for r in np.flatnonzero(~ok))
        if not len(rows):
            continue
        # one size and one id length per watch in practice; split by layout otherwise
        layout = id_len[rows] * 100_000 + k[rows] * 10_000 + n[rows]
        for lay in np.unique(layout):
            sel = rows[layout == lay]
            li, kk, nn = int(id_len[sel[0]]), int(k[sel[0]]), int(n[sel[0]])
            off = HEADER_SIZE + li
            samples = np.ascontiguousarray(a[sel, off:off + 4 * kk * nn]).view("<f4").reshape(len(sel), nn, kk)
            finite = np.isfinite(samples.sum(axis=(1, 2), dtype=np.float64))
            if not finite.all():
                rejected.extend(idx[int(r)] for r in sel[~finite])
                sel, samples = sel[finite], samples[finite]
                if not len(sel):
                    continue
            out.append(ImuRows(
                index=idx_a[sel], seq=h["seq"][sel].astype(np.int64),
                t_watch_s=h["t_watch"][sel].astype(np.float64), rate_hz=rate[sel],
                battery_pct=np.where(has_battery[sel], battery[sel], np.nan),
                samples=samples.astype(np.float32, copy=False)))
    return out, rejected
