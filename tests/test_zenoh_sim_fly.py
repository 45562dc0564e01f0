"""`gcs sim --zenoh` as its own process, the station built as `gcs fly --zenoh` builds it (bootstrap):
the simulated people reach the station's pipeline with no other video path."""
import asyncio
import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.zenoh_session import free_tcp_endpoint
from gcs.bootstrap import bootstrap
from gcs.config import load_config

ROOT = Path(__file__).resolve().parents[1]


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_gcs_sim_world_reaches_the_flying_station_over_zenoh_only():
    endpoint, port = free_tcp_endpoint(), free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "gcs.cli", "sim", "--zenoh", endpoint, "--mavlink",
                            f"udpout://127.0.0.1:{port}", "--duration", "120", "--quiet"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [sim.stdout.readline(), sim.stdout.readline()]
        assert "world 'demo' on Zenoh" in lines[1], (lines, sim.stderr.read() if sim.poll() is not None else "")
        cfg = load_config(None, [f'zenoh.connect=["{endpoint}"]', f"vehicle.connect=udpin://127.0.0.1:{port}"])
        station = bootstrap(cfg)
        assert not cfg["video"]["source"]  # no other video path
        truth = []
        frames = []

        async def scenario():
            from drivers.zenoh_video import ZenohVideoSource  # noqa: F401  (the stage's source)

            sub = station.bus.subscribe("frame", policy="latest")
            run = asyncio.create_task(station.run())
            session = None
            for _ in range(600):
                await asyncio.sleep(0.1)
                session = session or station.ctx.zenoh
                if session is not None and not truth:
                    truth.append(session.declare_subscriber(
                        "aerotag/sim/drone1/truth", lambda s: truth.append(json.loads(s.payload.to_bytes()))))
                if not sub._sub.queue.empty():
                    frames.append(sub.get_nowait())
                # a frame gets its camera pose once the vehicle's telemetry has arrived over MAVLink
                if (len(frames) >= 3 and frames[-1].camera is not None and len(station.state.profiles) == 3
                        and len(truth) > 3 and all(w.online for w in station.state.watches.values())):
                    break
            truth[0].undeclare()
            station.stop()
            await run

        asyncio.run(scenario())
    finally:
        sim.terminate()
        sim.wait(timeout=20)
    assert len(frames) >= 3, station.state.stats.get("video")
    f = frames[-1]
    assert f.image.shape == (720, 1280, 3) and f.camera is not None
    assert f.camera.up_m == pytest.approx(0.2, abs=0.5)  # the landed vehicle's camera, from its true pose
    assert set(station.state.watches) == {"w01", "w02", "w03"}
    assert station.state.profiles["w03"].name is None  # no consent in the scenario
    people = {p["person_id"] for t in truth[1:] for p in t["people"]}
    assert people, "the simulated camera saw nobody"
    watched = {p["watch_id"] for t in truth[1:] for p in t["people"]} - {None}
    assert watched <= {"w01", "w02", "w03"}
