"""The station's foundation: configuration, queues, the CLI surface."""
import asyncio
import signal
import subprocess
import sys
import time

import pytest

from gcs.bus import Bus
from gcs.config import ConfigError, load_config


def test_config_file_and_overrides(tmp_path):
    f = tmp_path / "station.toml"
    f.write_text('[web]\nport = 9000\n[station]\nid = "alpha"\n')
    cfg = load_config(f, ["web.port=9100", "fusion.method=paper-posture"])
    assert cfg["web"]["port"] == 9100
    assert cfg["station"]["id"] == "alpha"
    assert cfg["fusion"]["method"] == "paper-posture"
    assert cfg["web"]["host"] == "127.0.0.1"


def test_config_errors_name_the_problem(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[web]\nprot = 1\n")
    with pytest.raises(ConfigError, match="unknown setting 'web.prot'"):
        load_config(f)
    f.write_text("[web\n")
    with pytest.raises(ConfigError, match="bad.toml"):
        load_config(f)
    with pytest.raises(ConfigError, match="section.key=value"):
        load_config(None, ["port=1"])


def test_latest_topic_keeps_only_newest_while_fifo_keeps_all():
    async def go():
        bus = Bus()
        video = bus.subscribe("frames", policy="latest")
        telem = bus.subscribe("telemetry")
        for i in range(5):
            bus.publish("frames", i)
            bus.publish("telemetry", i)
        return video.drain(), telem.drain(), video.dropped

    frames, telem, dropped = asyncio.run(go())
    assert frames == [4] and dropped == 4
    assert telem == [0, 1, 2, 3, 4]


def test_waiting_on_a_subscription_leaves_the_item_for_its_reader():
    async def go():
        bus = Bus()
        a, b = bus.subscribe("a", policy="latest"), bus.subscribe("b")
        waiter = asyncio.ensure_future(asyncio.wait([asyncio.ensure_future(a.wait()),
                                                     asyncio.ensure_future(b.wait())],
                                                    return_when=asyncio.FIRST_COMPLETED))
        await asyncio.sleep(0)
        assert not waiter.done() and a.empty()  # nothing published: still waiting
        bus.publish("b", "x")
        await asyncio.wait_for(waiter, 5)
        return a.empty(), b.drain()

    a_empty, got = asyncio.run(go())
    assert a_empty and got == ["x"]


def test_fifo_overflow_is_counted_not_silent():
    async def go():
        bus = Bus()
        sub = bus.subscribe("t", maxsize=3)
        for i in range(10):
            bus.publish("t", i)
        return sub.drain(), bus.dropped("t")

    items, dropped = asyncio.run(go())
    assert items == [0, 1, 2] and dropped == 7


def test_gcs_help_lists_commands_fast():
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "--help"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0
    assert "data" in r.stdout
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "--set", "nodot=1", "data", "where"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "section.key=value" in r.stderr


HANGING_STATION = r'''
import asyncio, sys, threading, time
from gcs.station import Station

async def stuck_on_the_way_out(station):
    try:
        await asyncio.Event().wait()
    finally:  # a library thread that never returns keeps the interpreter from exiting
        threading.Thread(target=time.sleep, args=(600,)).start()

async def polite(station):
    try:
        await asyncio.Event().wait()
    finally:
        print("polite stage closed", flush=True)

async def main(stages):
    st = Station({"station": {"shutdown_grace_s": 2}})
    for s in stages:
        st.add_stage(s.__name__, s, restart=False)
    print("running", flush=True)
    await st.run()

asyncio.run(main([polite] + ([stuck_on_the_way_out] if sys.argv[1] == "hang" else [])))
'''


@pytest.mark.parametrize("case", ["hang", "clean"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_or_sigterm_ends_the_station_even_when_a_part_hangs_on_the_way_out(case, sig):

    # a test run started in the background (`cmd &`) ignores SIGINT, and children inherit that: the
    # station must see Ctrl-C as a terminal would deliver it
    p = subprocess.Popen([sys.executable, "-c", HANGING_STATION, case], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert p.stdout.readline().strip() == "running"
        time.sleep(0.3)
        p.send_signal(sig)
        out, err = p.communicate(timeout=60)  # a hang guard, not a timing figure
    finally:
        if p.poll() is None:
            p.kill()
    assert "polite stage closed" in out  # the stages' own clean-up ran first
    if case == "hang":  # the watchdog (grace 2 s) ended it: status 1, every thread's stack printed
        assert p.returncode == 1, (p.returncode, err[-800:])
        assert "stopping" in err and "Thread 0x" in err, err[-800:]
    elif sig == signal.SIGINT:  # nothing stuck: out as an interrupted Python program ends
        assert p.returncode == -signal.SIGINT, (p.returncode, err[-500:])
    else:  # SIGTERM: the station stopped in order and the program ended as at the end of its run
        assert p.returncode == 0 and "SIGTERM" in err and "stopping" in err, (p.returncode, err[-500:])


@pytest.mark.parametrize("setting, says", [
    ('web.port="abc"', ["web.port", "'abc'", "integer"]),
    ("station.shutdown_grace_s=oops", ["station.shutdown_grace_s", "'oops'", "number"]),
    ("web.port=70000", ["web.port", "70000", "<= 65535"]),
    ("station.log_level=loud", ["station.log_level", "'loud'", "'debug'"]),
    ("web.portt=1", ["unknown setting 'web.portt'", "web.port"]),
    ("stations.id=x", ["unknown setting 'stations'", "station"]),
    ("zenoh.connect=tcp/127.0.0.1:1", ["zenoh.connect", "list"]),
])
def test_a_bad_setting_is_refused_by_name_and_nothing_starts(tmp_path, setting, says):
    rec = tmp_path / "rec"
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "--set", setting, "demo", "--headless",
                        "--duration", "5", "--record", str(rec)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, (r.returncode, r.stderr[-500:])
    for word in says:
        assert word in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and r.stdout == "" and not rec.exists()


def test_a_bad_config_file_is_refused_with_its_name_and_the_key(tmp_path):
    f = tmp_path / "station.toml"
    f.write_text('[web]\nport = "8080"\n')
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "--config", str(f), "data", "where"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "station.toml" in r.stderr and "web.port" in r.stderr, r.stderr
    assert r.stdout == ""
    f.write_bytes(b"[web]\nhost = \"\xff\"\n")
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "--config", str(f), "data", "where"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "UTF-8" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_values_of_the_right_type_are_taken_as_given():
    cfg = load_config(None, ["web.port=0", "station.shutdown_grace_s=2", 'station.id="7"',
                             'alerts.no_go_zones=[[[0,0],[10,0],[10,10]]]', "zenoh.acl={\"watches\": [\"w1\"]}"])
    assert cfg["web"]["port"] == 0 and cfg["station"]["shutdown_grace_s"] == 2.0 and cfg["station"]["id"] == "7"
    assert [list(map(list, z)) for z in cfg["alerts"]["no_go_zones"]] == [[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]]
    assert cfg["zenoh"]["acl"] == {"watches": ["w1"]}


@pytest.mark.parametrize("argv, says", [
    (["--log-level", "bogus", "data", "where"], "'bogus' is not a log level"),
    (["data", "fetch", "nope"], "unknown data set"),
])
def test_cli_errors_go_to_stderr_without_a_traceback(argv, says):
    r = subprocess.run([sys.executable, "-m", "gcs.cli", *argv], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and says in r.stderr, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and r.stdout == ""


@pytest.mark.slow
def test_sigterm_stops_a_recording_station_in_order(tmp_path):
    import sqlite3

    from pymavlink import mavutil

    rec = tmp_path / "rec"
    # SIGINT ignored, as in a background job: SIGTERM must not lean on Ctrl-C's handler
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "--set", "web.supervisor_port=-1", "demo",
                          "--headless", "--perception", "sim", "--record", str(rec)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        lines = 0
        while lines < 3:  # a few status lines: the vehicle link and the recorder are up
            line = p.stdout.readline()
            assert line, f"the demo ended early: {p.stderr.read()[-1500:]}"
            lines += "LINK" in line
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err[-1500:]
    assert "SIGTERM" in err and "stopping (if this takes over" in err  # the watchdog was armed
    (db,) = rec.rglob("mission.db")
    with sqlite3.connect(db) as con:
        meta = dict(con.execute("SELECT key, value FROM meta"))
        events = [r[0] for r in con.execute("SELECT kind FROM events")]
    assert meta["status"] == "closed" and "recording_stopped" in events  # the recorder closed in order
    # the vehicle link closed in order: its tlog ends on a whole packet
    log = mavutil.mavlink_connection(str(db.parent / "flight.tlog"))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert "HEARTBEAT" in kinds and "BAD_DATA" not in kinds
