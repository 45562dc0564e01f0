"""The station's foundation: configuration, queues, the CLI surface."""
import asyncio
import subprocess
import sys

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
    with pytest.raises(ConfigError, match="unknown setting 'prot'"):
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
def test_ctrl_c_ends_the_station_even_when_a_part_hangs_on_the_way_out(case):
    import signal
    import time

    # a test run started in the background (`cmd &`) ignores SIGINT, and children inherit that: the
    # station must see Ctrl-C as a terminal would deliver it
    p = subprocess.Popen([sys.executable, "-c", HANGING_STATION, case], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert p.stdout.readline().strip() == "running"
        time.sleep(0.3)
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    took = time.monotonic() - t0
    assert "polite stage closed" in out  # the stages' own clean-up ran first
    if case == "hang":
        assert p.returncode == 1 and took < 20, (p.returncode, took)  # grace 2 s, then out
        assert "stopping" in err and "Thread 0x" in err, err[-800:]  # every thread's stack, printed
    else:  # nothing stuck: out at once, as an interrupted Python program ends
        assert p.returncode == -signal.SIGINT and took < 5, (p.returncode, took, err[-500:])
