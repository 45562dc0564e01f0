"""Profiles are never logged: `gcs sim` (the world and its watches) and `gcs fly` (the station) as the
field runs them, both at debug level, with personal names nobody would log by accident; every line
they print and every text file the mission folder holds is searched for them. The recording, where the
review needs the consenting profile, is the positive control: the profile did reach the station."""
from __future__ import annotations

import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drivers.zenoh_session import free_tcp_endpoint

ROOT = Path(__file__).resolve().parents[1]
NAMES = {"Ana": "Zephyrine Quartermaine-Oyelaran", "Ben": "Bartholomew Vuorinen-Achebe",
         "Chen": "Chen Xiaoyu-Fairweather"}
ROLE = "Rescuer-Kestrel-Unit"


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _recorded_names(rec: Path) -> set[str]:
    names: set[str] = set()
    for db in rec.rglob("mission.db"):
        try:
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1) as con:
                names |= {r[0] for r in con.execute("SELECT name FROM profiles") if r[0]}
        except sqlite3.Error:
            pass
    return names


@pytest.mark.slow
def test_a_flight_at_debug_level_logs_no_profile(tmp_path):
    text = (ROOT / "missions" / "scenarios" / "demo.toml").read_text()
    for short, long in NAMES.items():
        assert f'name = "{short}"' in text, f"demo scenario changed: no watch named {short}"
        text = text.replace(f'name = "{short}"', f'name = "{long}"')
    assert 'role = "rescuer"' in text
    text = text.replace('role = "rescuer"', f'role = "{ROLE}"')
    scenario = tmp_path / "private.toml"
    scenario.write_text(text)
    rec, endpoint, port = tmp_path / "rec", free_tcp_endpoint(), _free_udp()
    gcs = [sys.executable, "-m", "gcs.cli", "--log-level", "debug"]
    sim_log, fly_log = open(tmp_path / "sim.out", "w+"), open(tmp_path / "fly.out", "w+")
    sim = subprocess.Popen(gcs + ["sim", "--scenario", str(scenario), "--zenoh", endpoint, "--mavlink",
                                  f"udpout://127.0.0.1:{port}", "--duration", "120"],
                           cwd=ROOT, stdout=sim_log, stderr=subprocess.STDOUT)
    fly = None
    try:
        time.sleep(2.0)
        # Ctrl-C as a terminal delivers it, even when this test run was started in the background
        # (`cmd &` ignores SIGINT, and children inherit that)
        fly = subprocess.Popen(gcs + ["--set", "web.supervisor_port=0", "fly", "--connect", f"udpin://127.0.0.1:{port}",
                                      "--zenoh", endpoint, "--record", str(rec), "--headless"],
                               cwd=ROOT, stdout=fly_log, stderr=subprocess.STDOUT,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        deadline = time.monotonic() + 90
        while NAMES["Ana"] not in _recorded_names(rec):
            assert fly.poll() is None and sim.poll() is None, "a process ended early"
            assert time.monotonic() < deadline, "the consenting profile never reached the recording"
            time.sleep(1.0)
        time.sleep(3.0)  # a few more seconds of profiles refreshed, tags, alerts
        fly.send_signal(signal.SIGINT)
        try:
            fly.wait(timeout=30)
        except subprocess.TimeoutExpired:
            fly_log.seek(0)
            raise AssertionError("gcs fly did not stop within 30 s of Ctrl-C; its last output:\n"
                                 + fly_log.read()[-3000:]) from None
    finally:
        for p in (fly, sim):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=20)
    texts = []
    for f in (sim_log, fly_log):
        f.seek(0)
        texts.append(f.read())
        f.close()
    assert " D " in texts[1] or "DEBUG" in texts[1], "the station did not log at debug level"
    texts += [p.read_text(errors="replace") for p in rec.rglob("*")
              if p.is_file() and p.suffix in (".log", ".txt", ".json", ".jsonl", ".csv")]
    for secret in list(NAMES.values()) + [ROLE]:
        for part in secret.replace("-", " ").split():
            if len(part) > 4:
                hits = [t for t in texts if part in t]
                assert not hits, f"{part!r} appears in the logs: ...{hits[0][max(0, hits[0].find(part) - 200):][:400]}"
    names = _recorded_names(rec)
    assert NAMES["Ana"] in names and NAMES["Chen"] not in names  # no consent: not even recorded
