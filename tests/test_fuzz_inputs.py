"""Fuzzing the station's parsers with hypothesis: the IMU payload decoder (and the other watch/video
payloads), the QGroundControl .plan reader, the scenario parser and the `gcs fuse` reader. Each input
must give a result or the parser's own clear error (a ValueError subclass with a message), never
another exception, never a hang (faulthandler aborts a test stuck for a minute).

Mutations start from valid inputs (with the IMU CRC recomputed, so the fuzzer gets past the checksum
into the header and sample checks). Example counts are bounded (AEROTAG_FUZZ_EXAMPLES, default 300
per target) so the suite stays fast; docs/security.md has the counts of a longer run.
"""
from __future__ import annotations

import faulthandler
import json
import math
import os
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import watch_protocol as wp
from drivers.qgc_plan import PlanError, load_plan, plan_from_dict
from drivers.sim.scenario import ScenarioError, parse_scenario
from drivers.wire import ProtocolError
from fusion.types import ImuBatch
from gcs.commands.fuse import ObsError, fuse_lines, parse_line

ROOT = Path(__file__).resolve().parents[1]
N = int(os.environ.get("AEROTAG_FUZZ_EXAMPLES", "300"))
FUZZ = settings(max_examples=N, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                       HealthCheck.data_too_large])
TRIED: dict[str, int] = {}


@pytest.fixture(autouse=True)
def no_hang():
    faulthandler.dump_traceback_later(60, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


def _count(name: str) -> None:
    TRIED[name] = TRIED.get(name, 0) + 1


def _valid_imu(n: int = 5, mag: bool = True, wid: str = "w07") -> bytes:
    acc = np.tile(np.array([0.1, 0.2, 9.8], np.float32), (n, 1))
    return wp.encode_imu(ImuBatch(wid, 3, 1000.0, 50.0, acc, acc * 0.01, acc if mag else None, battery_pct=55.0))


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


edits = st.lists(st.tuples(st.integers(0, 4096), st.integers(0, 255)), max_size=8)


def _mutate(data: bytes, edits_, cut: int | None, extra: bytes) -> bytes:
    b = bytearray(data)
    for pos, val in edits_:
        if b:
            b[pos % len(b)] = val
    if cut is not None:
        b = b[:cut]
    return bytes(b) + extra


def _check_imu(payload: bytes) -> None:
    try:
        batch = wp.decode_imu(payload, arrival_s=1.0)
    except ProtocolError as e:
        assert e.kind and str(e)
        return
    n = batch.acc_m_s2.shape[0]
    assert batch.acc_m_s2.shape == batch.gyro_rad_s.shape == (n, 3) and n >= 1
    assert np.isfinite(batch.acc_m_s2).all() and np.isfinite(batch.gyro_rad_s).all()
    assert math.isfinite(batch.t_watch_s) and batch.rate_hz > 0
    wp.check_watch_id(batch.watch_id)


@FUZZ
@given(st.binary(max_size=2048))
def test_imu_decoder_random_bytes(data):
    _count("imu random bytes")
    _check_imu(data)


@FUZZ
@given(st.integers(1, 40), st.booleans(), edits, st.one_of(st.none(), st.integers(0, 2000)),
       st.binary(max_size=16), st.booleans())
def test_imu_decoder_mutated_valid_payloads(n, mag, edits_, cut, extra, fix_crc):
    _count("imu mutated (CRC fixed half the time)")
    body = _valid_imu(n, mag)[:-4]
    mutated = _mutate(body, edits_, cut, extra)
    _check_imu(_with_crc(mutated) if fix_crc else mutated + _valid_imu(n, mag)[-4:])


@FUZZ
@given(st.binary(max_size=600))
def test_profile_and_tags_decoders(data):
    _count("profile/tags/video payloads")
    for decode in (wp.decode_profile, wp.decode_tags):
        try:
            decode(data)
        except ProtocolError:
            pass
    from drivers import video_protocol as vp

    for decode in (vp.decode_frame, vp.decode_camera):
        try:
            decode(data)
        except ProtocolError:
            pass


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10 ** 12, 10 ** 12) | st.floats(allow_nan=True)
    | st.text(max_size=12),
    lambda kids: st.lists(kids, max_size=6) | st.dictionaries(st.text(max_size=12), kids, max_size=6),
    max_leaves=25)
PLAN = json.loads((ROOT / "missions" / "demo_square.plan").read_text())


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


PLAN_PATHS = list(_paths(PLAN))


def _replace(doc, path, value):
    if not path:
        return value
    doc = json.loads(json.dumps(doc))
    node = doc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return doc


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(PLAN_PATHS), json_values), min_size=1, max_size=3))
def test_plan_reader_on_mutated_plans(changes):
    _count("plan (mutated demo_square.plan)")
    doc = PLAN
    for path, value in changes:
        try:
            doc = _replace(doc, path, value)
        except (KeyError, IndexError, TypeError):
            continue
    try:
        plan_from_dict(doc)
    except PlanError as e:
        assert str(e)


@settings(max_examples=max(20, N // 5), deadline=None)
@given(st.binary(max_size=400) | json_values.map(lambda v: json.dumps(v).encode()))
def test_plan_file_of_any_bytes(tmp_path_factory, data):
    _count("plan (random file bytes)")
    p = tmp_path_factory.mktemp("plan") / "x.plan"
    p.write_bytes(data)
    try:
        load_plan(p)
    except PlanError as e:
        assert str(e)


SCENARIO = (ROOT / "missions" / "scenarios" / "demo.toml").read_text()
SCENARIO_LINES = SCENARIO.splitlines()


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(["delete", "duplicate", "replace", "char"]),
                          st.integers(0, len(SCENARIO_LINES) - 1),
                          st.sampled_from(['"x"', "-1", "1e309", "nan", "[]", "{}", "true", "99999999",
                                           '"walk 1e9"', '"teleport 1,2"', "[[person]]", "[person.watch]",
                                           'id = "w01"', "", "= =", '"\\u0000"', "0.0", "-0"])),
                min_size=1, max_size=4))
def test_scenario_parser_on_mutated_scenarios(ops):
    _count("scenario (mutated demo.toml)")
    lines = list(SCENARIO_LINES)
    for op, i, token in ops:
        i %= max(1, len(lines))
        if not lines:
            break
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "replace" and "=" in lines[i]:
            key = lines[i].split("=", 1)[0]
            lines[i] = f"{key}= {token}"
        else:
            lines[i] = token
    try:
        parse_scenario("\n".join(lines), "fuzz.toml")
    except ScenarioError as e:
        assert str(e).startswith("fuzz.toml")


@FUZZ
@given(st.text(max_size=2000))
def test_scenario_parser_on_random_text(text):
    _count("scenario (random text)")
    try:
        parse_scenario(text, "fuzz.toml")
    except ScenarioError:
        pass


obs_line = st.fixed_dictionaries(
    {}, optional={"t": st.one_of(st.floats(allow_nan=True), st.integers(-5, 50), st.text(max_size=3)),
                  "src": st.sampled_from(["video", "watch", "radar", 3]),
                  "id": st.one_of(st.sampled_from(["v1", "v2", "w1", "w2", ""]), st.integers()),
                  "posture": st.sampled_from(["stand", "walk", "jump", "fall", "unknown", "dance", None]),
                  "probs": st.one_of(json_values, st.dictionaries(
                      st.sampled_from(["stand", "walk", "jump", "fall", "unknown", "x"]),
                      st.floats(allow_nan=True), max_size=5)),
                  "en": json_values}).map(json.dumps)


@FUZZ
@given(st.lists(obs_line | st.text(max_size=40), max_size=30))
def test_fuse_reader(lines):
    _count("gcs fuse input files")
    import io

    out = io.StringIO()
    try:
        fuse_lines(lines, "aerotag", out)
    except ValueError as e:  # ObsError and the matcher's own ValueErrors: what `gcs fuse` reports
        assert str(e)
    for text in lines:
        try:
            parse_line(text, 1)
        except ObsError as e:
            assert str(e).startswith("line 1")


# ---------------------------------------------------------------- many IMU payloads at once

@FUZZ
@given(st.lists(st.tuples(st.integers(1, 8), st.booleans(), edits, st.one_of(st.none(), st.integers(0, 400)),
                          st.booleans(), st.sampled_from(["w07", "w08"])), min_size=1, max_size=12))
def test_imu_batch_decoder_accepts_exactly_what_the_one_by_one_decoder_accepts(specs):
    _count("imu payload lists (decode_imu_many vs decode_imu)")
    payloads, ids = [], []
    for n, mag, edits_, cut, fix_crc, key_id in specs:
        body = _valid_imu(n, mag)[:-4]
        mutated = _mutate(body, edits_, cut, b"")
        payloads.append(_with_crc(mutated) if fix_crc else mutated + _valid_imu(n, mag)[-4:])
        ids.append(key_id)
    groups, rejected = wp.decode_imu_many(payloads, ids)
    accepted = {int(i): (g, r) for g in groups for r, i in enumerate(g.index)}
    assert sorted([*accepted, *rejected]) == list(range(len(payloads)))  # each payload once
    for i, p in enumerate(payloads):
        try:
            one = wp.decode_imu(p)
            ok = one.watch_id == ids[i]
        except ProtocolError:
            ok = False
        assert (i in accepted) == ok, (i, p)
        if ok:
            g, r = accepted[i]
            assert g.seq[r] == one.seq and g.t_watch_s[r] == one.t_watch_s and g.rate_hz[r] == one.rate_hz
            np.testing.assert_array_equal(g.samples[r][:, 0:3], one.acc_m_s2)
            np.testing.assert_array_equal(g.samples[r][:, 3:6], one.gyro_rad_s)
            assert (g.samples.shape[2] == 9) == (one.mag_ut is not None)
            assert g.battery_pct[r] == one.battery_pct or (math.isnan(g.battery_pct[r]) and math.isnan(one.battery_pct))


# ---------------------------------------------------------------- station configuration

def _config_values():
    from gcs.config import DEFAULTS

    return [(f"{sec}.{key}", value) for sec, table in DEFAULTS.items() for key, value in table.items()]


CONFIG_KEYS = [k for k, _ in _config_values()]
toml_scalars = (st.booleans() | st.integers(-10 ** 6, 10 ** 6) | st.floats(allow_nan=True, allow_infinity=True)
                | st.text(max_size=10))
toml_values = st.recursive(toml_scalars, lambda kids: st.lists(kids, max_size=4), max_leaves=8)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(v)


def _check_config(load) -> None:
    from gcs.config import ConfigError, typed_config

    try:
        cfg = load()
    except ConfigError as e:
        assert str(e) and "Traceback" not in str(e)
        return
    typed_config(cfg)  # what was accepted fits the typed sections


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(CONFIG_KEYS + ["web.prot", "nosection.x", "station"]),
                          toml_values), max_size=5))
def test_config_files_of_random_values(tmp_path_factory, changes):
    _count("config files (random values per key)")
    from gcs.config import load_config

    tables: dict[str, list[str]] = {}
    for key, value in changes:
        sec, _, leaf = key.partition(".")
        tables.setdefault(sec, []).append(f"{leaf or 'x'} = {_toml_value(value)}")
    text = "".join(f"[{sec}]\n" + "\n".join(dict.fromkeys(lines)) + "\n" for sec, lines in tables.items())
    p = tmp_path_factory.mktemp("cfg") / "station.toml"
    p.write_text(text)
    _check_config(lambda: load_config(p))


@settings(max_examples=max(20, N // 5), deadline=None)
@given(st.binary(max_size=300))
def test_config_file_of_any_bytes(tmp_path_factory, data):
    _count("config files (random bytes)")
    from gcs.config import load_config

    p = tmp_path_factory.mktemp("cfg") / "station.toml"
    p.write_bytes(data)
    _check_config(lambda: load_config(p))


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(CONFIG_KEYS + ["web.prot", "x", "web.", ".port", "a.b.c"]),
                          st.one_of(json_values.map(json.dumps), st.text(max_size=12))), max_size=4))
def test_set_overrides_of_random_values(items):
    _count("--set values")
    from gcs.config import load_config

    _check_config(lambda: load_config(None, [f"{k}={v}" for k, v in items]))


# ---------------------------------------------------------------- tlogs

def _valid_tlog() -> bytes:
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1)
    out = b""
    for i in range(6):
        for m in (mavlink2.MAVLink_heartbeat_message(2, 3, 128 if i > 2 else 0, 0, 4, 3),
                  mavlink2.MAVLink_global_position_int_message(i * 100, -353_000_000 + i, 1_491_000_000, 580_000,
                                                               5000 * i, 10, 0, 0, 9000),
                  mavlink2.MAVLink_statustext_message(6, f"step {i}".encode())):
            out += struct.pack(">Q", int((1_437_195_919 + i * 0.2) * 1e6)) + m.pack(mav)
    return out


TLOG = _valid_tlog()


@settings(max_examples=max(20, N // 5), deadline=None)
@given(edits, st.one_of(st.none(), st.integers(0, len(TLOG))), st.binary(max_size=64))
def test_tlog_import_and_timeline_on_mutated_logs(tmp_path_factory, edits_, cut, extra):
    _count("tlogs (mutated, import-tlog and read_tlog)")
    from drivers.tlog import TlogError, read_tlog
    from gcs.recording.missions import import_tlog
    from gcs.recording.recorder import RecorderError
    from gcs.recording.replay import Mission

    d = tmp_path_factory.mktemp("tlog")
    p = d / "f.tlog"
    p.write_bytes(_mutate(TLOG, edits_, cut, extra))
    try:
        read_tlog(p)
    except TlogError as e:
        assert str(e)
    try:
        path = import_tlog(p, d / "missions")
    except RecorderError as e:
        assert str(e)
        assert not list((d / "missions").glob("*/mission.db"))  # a refused log leaves no mission
        return
    with Mission.open(path) as m:  # what was imported opens as a mission, dated sensibly
        info = m.info()
        assert info.status == "imported" and math.isfinite(info.started_unix) and info.started_unix > 9e8


def test_zz_report_counts(capsys):
    """Not a check: prints how many inputs each target got in this run (pytest -s shows it)."""
    with capsys.disabled():
        print("\nfuzz inputs tried: " + ", ".join(f"{k}: {v}" for k, v in sorted(TRIED.items())))
